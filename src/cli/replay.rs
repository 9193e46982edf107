//! `accom replay SESSION_DIR (--sim | --rig FILE)`: check a recorded session against a rig.

use std::path::PathBuf;

use clap::Args;

use accom::session::locate::simulated_rig_for_session;
use accom::session::replay::replay;

use super::CliError;
use super::run::session_error;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recorded session.
    session: PathBuf,
    /// Replay on the simulated rig, on a virtual clock: the one the session was recorded
    /// with if it was simulated, else as `accom run --sim` finds one.
    #[arg(long, conflicts_with = "rig", required_unless_present = "rig")]
    sim: bool,
    /// Replay on this rig: its lens in real time, with a headless presenter.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Replay a session that is not whole (trials missing, a damaged journal or frame
    /// index) instead of refusing it; each problem counts as a mismatch.
    #[arg(long)]
    allow_incomplete: bool,
}

pub fn run(args: ReplayArgs) -> Result<(), CliError> {
    let rig = match &args.rig {
        Some(rig) => rig.clone(),
        None => simulated_rig_for_session(&args.session).map_err(session_error)?,
    };
    // The replay writes into SESSION/derived: one writer at a time.
    let _lock = if args.session.join(accom::record::SESSION_TOML).is_file() {
        Some(
            accom::record::lock::SessionLock::acquire(&args.session, "replay")
                .map_err(|e| CliError::failed(e.to_string()))?,
        )
    } else {
        None
    };
    let report = replay(
        &args.session,
        &rig,
        args.allow_incomplete,
        super::interrupt_flag(),
    )
    .map_err(session_error)?;
    println!("{}", report.out_dir.join("report.md").display());
    let summary = format!(
        "{} trials in the schedule, {} events replayed, {} mismatches, largest flip deviation {:.3} ms",
        report.schedule_trials,
        report.events.len(),
        report.mismatches(),
        report.max_flip_deviation_ms
    );
    if report.mismatches() > 0 || report.interrupted {
        return Err(CliError::failed(format!(
            "replay found differences: {summary}; see the report"
        )));
    }
    eprintln!("replay matches the recording: {summary}");
    Ok(())
}

//! `accom replay SESSION_DIR (--sim | --rig FILE)`: check a recorded session against a rig.

use std::path::PathBuf;

use clap::Args;

use accom::session::replay::replay;

use super::CliError;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recorded session.
    session: PathBuf,
    /// Replay on the simulated rig (hardware/sim-rig.toml), on a virtual clock.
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
    let rig = args
        .rig
        .clone()
        .unwrap_or_else(|| PathBuf::from(super::run::SIM_RIG));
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
    .map_err(|e| {
        if e.is_bad_input() {
            CliError::bad_input(e.to_string())
        } else {
            CliError::failed(e.to_string())
        }
    })?;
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

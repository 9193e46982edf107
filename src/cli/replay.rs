//! `accom replay SESSION_DIR (--sim | --rig FILE) [--out DIR]`: check a recorded session
//! against a rig;
//! `accom replay SESSION_DIR --monitor [ADDR] [--speed X]`: show it on the live monitor.

use std::path::PathBuf;

use clap::Args;

use accom::session::live_feed::replay_to_monitor;
use accom::session::locate::simulated_rig_for_session;
use accom::session::replay::replay;

use super::CliError;
use super::run::session_error;

#[derive(Debug, Args)]
pub(super) struct ReplayArgs {
    /// The recorded session.
    session: PathBuf,
    /// Replay on the simulated rig, on a virtual clock: the one the session was recorded
    /// with if it was simulated, else as `accom run --sim` finds one.
    #[arg(long, conflicts_with = "rig", required_unless_present_any = ["rig", "monitor"])]
    sim: bool,
    /// Replay on this rig: its lens in real time, with a headless presenter.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Replay a session that is not whole (trials missing, a damaged journal or frame
    /// index) instead of refusing it; each problem counts as a mismatch.
    #[arg(long)]
    allow_incomplete: bool,
    /// Where the replay's results go (default SESSION/derived/replay-<UTC>); needed for a
    /// session on a medium accom cannot write.
    #[arg(long, value_name = "DIR", conflicts_with = "monitor")]
    out: Option<PathBuf>,
    /// Instead of driving a rig, play the recording (journal events and frames at their
    /// times) into the live monitor's page at ADDR (default 127.0.0.1:8750).
    #[arg(
        long,
        value_name = "ADDR",
        num_args = 0..=1,
        default_missing_value = accom::monitor::DEFAULT_ADDR,
        conflicts_with_all = ["sim", "rig", "allow_incomplete"]
    )]
    monitor: Option<String>,
    /// The monitor replay's speed in × real time (default 1).
    #[arg(long, value_name = "X", requires = "monitor", value_parser = super::within(0.01, 1000.0))]
    speed: Option<f64>,
    #[command(flatten)]
    alerts: super::monitor::AlertArgs,
}

pub(super) fn run(args: ReplayArgs) -> Result<(), CliError> {
    let session = accom::record::session_dir::SessionDir::at(&args.session);
    if let Some(addr) = &args.monitor {
        let (live, _server) = super::monitor::start(addr, None, &args.alerts)?;
        let done = replay_to_monitor(
            &session,
            &live,
            args.speed.unwrap_or(1.0),
            super::interrupt_flag(),
        )
        .map_err(session_error)?;
        let c = done.counts;
        say!(
            "monitor replay: {} events and {} frames over {:.1} s of session time in {:.1} s; \
             {} frames measured, {} skipped{}",
            done.events,
            done.frames,
            done.session_s,
            done.wall_s,
            c.measured,
            c.skipped,
            if done.interrupted {
                " (interrupted)"
            } else {
                ""
            }
        );
        return Ok(());
    }
    let rig = match &args.rig {
        Some(rig) => rig.clone(),
        None => simulated_rig_for_session(&session).map_err(session_error)?,
    };
    // The replay writes into SESSION/derived: one writer at a time.
    let _lock = if session.holds_session() {
        Some(super::read_access(&session, "replay", args.out.as_deref())?)
    } else {
        None
    };
    let report = replay(
        &session,
        args.out.as_deref(),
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
    say!("replay matches the recording: {summary}");
    Ok(())
}

//! `accom run PROTOCOL.toml (--sim | --rig FILE) --subject ID [--out DIR] [--seed N]`
//! and `accom run --resume SESSION_DIR [--force]`; `--monitor [ADDR] [--monitor-stay]`.

use std::path::PathBuf;

use clap::Args;

use accom::hardware::sim::Fault;
use accom::record::session_dir::SessionDir;
use accom::session::error::SessionError;
use accom::session::locate::simulated_rig;
use accom::session::runner::Outcome;
use accom::session::sim_rig::ScheduledFault;
use accom::session::start::{RunOptions, SessionReport, check_subject, prepare, resume, start};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct RunArgs {
    /// The protocol (protocols/*.toml).
    #[arg(required_unless_present = "resume", conflicts_with = "resume")]
    protocol: Option<PathBuf>,
    /// Run on the simulated rig: lens emulator, headless presenter, simulated
    /// autorefractor and subject, on a virtual clock. The rig file is
    /// $ACCOM_HOME/hardware/sim-rig.toml, else the rig the protocol's stimulus set names
    /// if it is simulated, else sim-rig.toml beside that rig.
    #[arg(long, conflicts_with = "rig")]
    sim: bool,
    /// The rig file.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Subject id (names the session's parent directory).
    #[arg(long, required_unless_present = "resume")]
    subject: Option<String>,
    /// Where sessions go: OUT/<subject>/<start>_<protocol>/.
    #[arg(long, default_value = "sessions")]
    out: PathBuf,
    /// Seed of the trial order (default: the protocol's).
    #[arg(long)]
    seed: Option<u64>,
    /// Continue a session at its first trial not completed.
    #[arg(long, value_name = "SESSION_DIR")]
    resume: Option<PathBuf>,
    /// Resume although the protocol, rig or stimuli changed since the session started.
    #[arg(long, requires = "resume")]
    force: bool,
    /// On the simulated rig, its clock's speed in × real time, as `replay --speed` (default:
    /// as fast as possible). `--sim-speed` is the old name.
    #[arg(long = "speed", alias = "sim-speed", value_name = "X", value_parser = super::within(0.01, 1000.0))]
    sim_speed: Option<f64>,
    /// Inject a lens fault at a session time: `lens-timeout@SECONDS` (the driver stops
    /// answering for a while) or `lens-disconnect@SECONDS`. For drills and tests.
    #[arg(long, value_name = "FAULT@S")]
    sim_fault: Vec<String>,
    /// Do not write the simulated subject's hidden state beside the session.
    #[arg(long)]
    no_sim_truth: bool,
    /// Measure frames live and serve the experimenter's page (trace, camera frame,
    /// counters, alerts) at ADDR (default 127.0.0.1:8750; port 0 takes a free port).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = accom::monitor::DEFAULT_ADDR)]
    monitor: Option<String>,
    /// Make live extraction this many times slower (1–10000): the overload drill, which
    /// shows that capture and flips never wait for it. Needs --monitor.
    #[arg(long, value_name = "X", requires = "monitor", value_parser = super::monitor::slowdown)]
    live_slowdown: Option<f64>,
    /// Keep serving the monitor's page, with the session's final state, after the session
    /// ends, until Ctrl-C (or another termination signal). Needs --monitor.
    #[arg(long, requires = "monitor")]
    monitor_stay: bool,
    /// Run on a window rig whose flips cannot be locked to the refresh (no X Present, a
    /// compositor): refused without it, since onset times are then only when the flip
    /// call returned; with it the session runs and journals a warning.
    #[arg(long)]
    allow_unsynced: bool,
    #[command(flatten)]
    alerts: super::monitor::AlertArgs,
}

fn parse_fault(spec: &str) -> Result<ScheduledFault, CliError> {
    let bad = || {
        CliError::bad_input(format!(
            "--sim-fault {spec:?}: use lens-timeout@SECONDS or lens-disconnect@SECONDS"
        ))
    };
    let (kind, at) = spec.split_once('@').ok_or_else(bad)?;
    let at_s: f64 = at.parse().map_err(|_| bad())?;
    if !(at_s.is_finite() && at_s >= 0.0) {
        return Err(bad());
    }
    let (fault, times) = match kind {
        // As many dropped replies as the driver's retries of one verified set: the set
        // fails, the line recovers, and the session must end with the lens safe.
        "lens-timeout" => (Fault::DropNextReply, 4),
        "lens-disconnect" => (Fault::Disconnect, 1),
        _ => return Err(bad()),
    };
    Ok(ScheduledFault {
        at_ns: (at_s * 1e9) as u64,
        fault,
        times,
    })
}

pub(super) fn session_error(e: impl Into<SessionError>) -> CliError {
    let e: SessionError = e.into();
    if e.is_bad_input() {
        CliError::bad_input(e.to_string())
    } else {
        CliError::failed(e.to_string())
    }
}

pub(super) fn run(args: RunArgs) -> Result<(), CliError> {
    let faults = args
        .sim_fault
        .iter()
        .map(|s| parse_fault(s))
        .collect::<Result<Vec<_>, _>>()?;
    let bar = super::count_bar(0, "trials");
    // The status line (trial, condition, phase, frames, drops) under the bar.
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} trials, {elapsed} ({eta} left)\n{wide_msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let progress_bar = bar.clone();
    let status_bar = bar.clone();
    let options_interrupt = super::interrupt_flag();
    let options = RunOptions {
        allow_unsynced: args.allow_unsynced,
        sim_speed: args.sim_speed,
        faults,
        sim_truth: !args.no_sim_truth,
        interrupt: options_interrupt.clone(),
        progress: Box::new(move |done, total| {
            progress_bar.set_length(total as u64);
            progress_bar.set_position(done as u64);
        }),
        status: Box::new(move |status| status_bar.set_message(status.line())),
        monitor: None,
    };
    let mut options = options;
    let _server = match &args.monitor {
        Some(addr) => {
            let (live, server) = super::monitor::start(addr, args.live_slowdown, &args.alerts)?;
            options.monitor = Some(live);
            Some(server)
        }
        None => None,
    };
    let report = if let Some(dir) = &args.resume {
        let dir = SessionDir::open(dir).map_err(session_error)?;
        say!("resuming {}", dir.root().display());
        resume(&dir, args.force, options).map_err(session_error)?
    } else {
        let protocol = args.protocol.as_ref().expect("clap requires it");
        let subject = args.subject.as_deref().expect("clap requires it");
        check_subject(subject).map_err(session_error)?;
        let rig = match (&args.rig, args.sim) {
            (Some(rig), _) => rig.clone(),
            (None, true) => simulated_rig(protocol).map_err(session_error)?,
            (None, false) => return Err(CliError::bad_input("say which rig: --sim or --rig FILE")),
        };
        let prepared = prepare(protocol, &rig, args.seed).map_err(session_error)?;
        bar.set_length(prepared.schedule.len() as u64);
        let plan = prepared.plan();
        let breaks = match (plan.breaks, plan.breaks_counted) {
            (0, _) => String::new(),
            (1, true) => " (its break included)".to_string(),
            (n, true) => format!(" ({n} breaks included)"),
            (n, false) => format!(" plus {n} breaks, as long as the subject rests"),
        };
        say!(
            "{}: {} trials, about {:.0} s of session time{breaks}; subject {subject}",
            prepared.protocol.header.name,
            prepared.schedule.len(),
            plan.session_s
        );
        start(prepared, subject, args.seed, &args.out, options).map_err(session_error)?
    };
    bar.finish_and_clear();
    let printed = print_report(&report);
    if args.monitor_stay
        && _server.is_some()
        && !options_interrupt.load(std::sync::atomic::Ordering::SeqCst)
    {
        say!("monitor: serving the session's final state until Ctrl-C");
        while !options_interrupt.load(std::sync::atomic::Ordering::SeqCst) {
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        // Ending the page is what the user asked for: the session's own outcome stands.
        super::signals::forget_received();
    }
    printed
}

fn print_report(r: &SessionReport) -> Result<(), CliError> {
    if !r.other_versions.is_empty() {
        say!(
            "note: earlier runs of this session were by accom {}; this run is accom {}, and \
             the journal records each run's version",
            r.other_versions.join(", "),
            env!("CARGO_PKG_VERSION")
        );
    }
    let summary = format!(
        "{}/{} trials complete, {} frames on disk; {:.1} s of session time in {:.1} s",
        r.trials_complete, r.trials_total, r.frames_on_disk, r.session_s, r.wall_s
    );
    match &r.outcome {
        Outcome::Complete { .. } => {
            println!("{}", r.dir.root().display());
            say!("session complete: {summary}");
            say!("next: accom extract {}", r.dir.root().display());
            Ok(())
        }
        Outcome::Incomplete {
            reason, lens_safe, ..
        } => {
            let lens = if *lens_safe {
                "the lens is in its safe state"
            } else {
                "THE LENS COULD NOT BE MADE SAFE: switch the lens driver off"
            };
            if r.discarded {
                return Err(CliError::failed(format!(
                    "the session could not start: {reason}; {lens}. Nothing was recorded, so \
                     {} was removed; fix the cause and run the same command again",
                    r.dir.root().display()
                )));
            }
            println!("{}", r.dir.root().display());
            Err(CliError::failed(format!(
                "session {} is incomplete: {reason}; {summary}; {lens}. Continue with: accom \
                 run --resume {}",
                r.dir.root().display(),
                r.dir.root().display()
            )))
        }
    }
}

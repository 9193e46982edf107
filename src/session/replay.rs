//! `accom replay`: check a recorded session against a rig.
//!
//! 1. The schedule is drawn again from the stored protocol, rig and seed and compared with
//!    `schedule.csv`.
//! 2. The recorded timeline — every screen flip (the closed loop's too) and every lens
//!    set, at its recorded time — is driven on the given rig (the simulated one on a virtual clock, or a real lens in
//!    real time with a headless presenter), into a new journal, and each event is compared
//!    with the recording: flip-time deviation, read-back lens power, errors.
//!
//! Results go to `SESSION/derived/replay-<UTC>/` (or `--out DIR`): `events.jsonl`, `replay.csv` (one row per
//! event) and `report.md`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use super::devices::{headless_presenter, open_driver, spawn_emulator};
use super::error::SessionError;
use crate::hardware::FocusLens;
use crate::hardware::clock::{Clock, MonotonicClock, VirtualClock};
use crate::hardware::display::{Presenter, Screen};
use crate::hardware::rig::{CalibratedLens, LensPort, Rig};
use crate::record::event::{ClosedLoopFrame, JournalEvent, LensSet, PhaseOnset, ReplayedStep};
use crate::record::journal::{Event, Journal};
use crate::record::protocol::Protocol;
use crate::record::schedule::{Trial, draw, read_csv};
use crate::record::session_dir::SessionDir;
use crate::record::store::{SessionInfo, utc_now, write_atomically};

/// Read-back powers further apart than this are a mismatch (the driver's resolution is
/// 1/200 D).
const READBACK_TOLERANCE_D: f64 = 0.01;

/// One replayed event and how it compared.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayedEvent {
    pub t_ns: u64,
    pub kind: Replayed,
    pub trial: Option<u64>,
    pub what: String,
    /// Flip time (presenter) or read-back power (lens), recorded and replayed.
    pub recorded: f64,
    pub replayed: Option<f64>,
    pub mismatch: Option<String>,
}

/// What a replayed event did again: a screen flip or a lens set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replayed {
    Flip,
    LensSet,
}

impl Replayed {
    /// The kind of the recorded event it replays (the `kind` column of `replay.csv`).
    fn recorded_kind(self) -> &'static str {
        match self {
            Replayed::Flip => "phase_onset",
            Replayed::LensSet => "lens_set",
        }
    }
}

/// What a replay found.
#[derive(Debug, Clone)]
pub struct ReplayReport {
    pub out_dir: PathBuf,
    pub schedule_trials: usize,
    pub schedule_mismatches: Vec<String>,
    pub events: Vec<ReplayedEvent>,
    /// Largest |replayed − recorded| flip time, ms.
    pub max_flip_deviation_ms: f64,
    pub interrupted: bool,
}

impl ReplayReport {
    pub fn mismatches(&self) -> usize {
        self.schedule_mismatches.len() + self.events.iter().filter(|e| e.mismatch.is_some()).count()
    }
}

/// Compares a fresh draw of the schedule with the stored one.
fn check_schedule(info: &SessionInfo, stored: &[Trial]) -> Result<Vec<String>, SessionError> {
    let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
    let rig = Rig::parse(Path::new(&info.rig.path), &info.rig.text)?;
    let drawn = draw(&protocol, &rig.chain, info.seed)?;
    let mut problems = Vec::new();
    if drawn.len() != stored.len() {
        problems.push(format!(
            "the protocol gives {} trials, schedule.csv has {}",
            drawn.len(),
            stored.len()
        ));
    }
    for (d, s) in drawn.iter().zip(stored) {
        let same = d.condition == s.condition
            && d.method == s.method
            && (d.delta_d - s.delta_d).abs() < 1e-9
            && d.stimulus == s.stimulus
            && (d.lens_power_d - s.lens_power_d).abs() < 1e-5
            && d.break_after == s.break_after;
        if !same {
            problems.push(format!(
                "trial {}: drawn {} {:+} D ({}), stored {} {:+} D ({})",
                d.trial, d.condition, d.delta_d, d.stimulus, s.condition, s.delta_d, s.stimulus
            ));
        }
    }
    Ok(problems)
}

enum Action {
    Show {
        screen: String,
        /// Retinal-size magnification of an image (1 before it was journaled).
        scale: f64,
        requested_ns: u64,
        visible_ns: u64,
    },
    Lens {
        power_d: f64,
        readback_d: f64,
        purpose: String,
    },
}

/// Replays `dir` on the rig in `rig_path`, its results into `out` (by default a new
/// `derived/replay-<UTC>/` inside the session).
/// A session that is not whole is refused unless `allow_incomplete`, and then each of its
/// problems counts as a mismatch.
pub fn replay(
    dir: &SessionDir,
    out: Option<&Path>,
    rig_path: &Path,
    allow_incomplete: bool,
    interrupt: Arc<AtomicBool>,
) -> Result<ReplayReport, SessionError> {
    let info = SessionInfo::load(dir)?;
    let stored = read_csv(&dir.schedule_csv())?;
    let (scan, problems) = crate::record::integrity::check_session(dir, stored.len())?;
    let problems = crate::record::integrity::accept(
        dir,
        problems,
        allow_incomplete,
        "replay it anyway with --allow-incomplete (each problem counts as a mismatch)",
    )?;
    let schedule_trials = stored.len();
    let mut schedule_mismatches = check_schedule(&info, &stored)?;
    schedule_mismatches.extend(problems.iter().map(|p| p.to_string()));
    let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
    let manifest = info.stored_manifest(dir)?;
    let manifest_dir = Path::new(&info.stimulus_manifest.path)
        .parent()
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let rig = Rig::load(rig_path)?;
    let recorded = scan.entries();
    let mut actions: Vec<(u64, Option<u64>, Action)> = Vec::new();
    for e in &recorded {
        let trial = e.trial().map(|t| t as u64);
        match &e.event {
            JournalEvent::PhaseOnset(PhaseOnset {
                screen,
                retinal_scale,
                requested_ns,
                flip,
                ..
            }) => {
                let requested_ns = requested_ns.unwrap_or(e.t_ns);
                actions.push((
                    requested_ns,
                    trial,
                    Action::Show {
                        // The image id: the description without its magnification.
                        screen: screen.split(" ×").next().unwrap_or("blank").to_string(),
                        scale: retinal_scale.unwrap_or(1.0),
                        requested_ns,
                        visible_ns: flip.visible_ns,
                    },
                ));
            }
            // A closed-loop flip: the image the eye's focus turned to, queued for the
            // refresh it was shown at.
            JournalEvent::ClosedLoopFrame(ClosedLoopFrame {
                flipped: true,
                image,
                flip,
                ..
            }) => {
                if let (Some(image), Some(visible_ns)) =
                    (image, flip.as_ref().map(|f| f.visible_ns))
                {
                    actions.push((
                        visible_ns,
                        trial,
                        Action::Show {
                            screen: image.to_string(),
                            scale: 1.0,
                            requested_ns: visible_ns,
                            visible_ns,
                        },
                    ));
                }
            }
            JournalEvent::LensSet(LensSet {
                power_d,
                readback_d,
                purpose,
                commanded_ns,
                ..
            }) => actions.push((
                *commanded_ns,
                trial,
                Action::Lens {
                    power_d: *power_d,
                    readback_d: *readback_d,
                    purpose: purpose.clone(),
                },
            )),
            _ => {}
        }
    }
    // A resumed session's clock restarts after a gap; replay follows the recorded times.
    actions.sort_by_key(|a| a.0);

    let (stamp, _) = utc_now();
    let out_dir = out.map_or_else(|| dir.replay_dir(&stamp), Path::to_path_buf);
    std::fs::create_dir_all(&out_dir).map_err(|source| SessionError::Io {
        path: out_dir.clone(),
        source,
    })?;
    // The replay's own journal, named as a session's so the same readers read it.
    let journal = Arc::new(Mutex::new(Journal::create(
        &SessionDir::at(&out_dir).events_jsonl(),
    )?));
    let start_ns = actions.first().map_or(0, |a| a.0);
    // The simulated lens is the emulator, on the virtual clock; a real one on its port in
    // real time. The emulator lives until the replay ends.
    let (clock, _emulator, port): (Arc<dyn Clock>, _, String) = match &rig.lens.port {
        LensPort::Simulated => {
            let emulator = spawn_emulator()?;
            let port = emulator.port_path().display().to_string();
            let clock = Arc::new(VirtualClock::starting_at(start_ns, None));
            (clock, Some(emulator), port)
        }
        LensPort::Serial(p) => (
            Arc::new(MonotonicClock::starting_at(start_ns)),
            None,
            p.clone(),
        ),
    };
    let driver = open_driver(&port, &rig, &journal, &clock)?;
    let mut lens = CalibratedLens::new(driver, rig.lens.drive.clone(), rig.chain.clone());
    let refresh_hz = rig.display.as_ref().map_or(60.0, |d| d.refresh_hz);
    let mut presenter = headless_presenter(&protocol, &manifest, &manifest_dir, refresh_hz)?;
    let log = |e: Event| journal.lock().unwrap_or_else(|p| p.into_inner()).write(&e);
    let replay_start = JournalEvent::ReplayStart {
        session: dir.root().display().to_string(),
        rig: rig_path.display().to_string(),
        events: actions.len(),
    };
    log(Event::at(start_ns, replay_start))?;

    let mut events = Vec::new();
    let mut interrupted = false;
    for (t_ns, trial, action) in &actions {
        if interrupt.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        clock.sleep_until(*t_ns);
        let mut event = match action {
            Action::Show {
                screen,
                scale,
                requested_ns,
                visible_ns,
            } => {
                let shown = match screen.as_str() {
                    "blank" => Screen::Blank,
                    "break" => Screen::Break,
                    "choice" => Screen::Choice,
                    id => Screen::Image { id, scale: *scale },
                };
                let result = presenter.show(shown, *requested_ns);
                let (replayed, mismatch) = match result {
                    Ok(v) => (Some(v.visible_ns as f64), None),
                    Err(e) => (None, Some(e.to_string())),
                };
                ReplayedEvent {
                    t_ns: *t_ns,
                    kind: Replayed::Flip,
                    trial: *trial,
                    what: screen.clone(),
                    recorded: *visible_ns as f64,
                    replayed,
                    mismatch,
                }
            }
            Action::Lens {
                power_d,
                readback_d,
                purpose,
            } => {
                let (replayed, mismatch) = match lens.set_power_d(*power_d) {
                    Ok(r) if (r - readback_d).abs() <= READBACK_TOLERANCE_D => (Some(r), None),
                    Ok(r) => (
                        Some(r),
                        Some(format!("read back {r:.3} D, recorded {readback_d:.3} D")),
                    ),
                    Err(e) => (None, Some(e.to_string())),
                };
                ReplayedEvent {
                    t_ns: *t_ns,
                    kind: Replayed::LensSet,
                    trial: *trial,
                    what: format!("{purpose} {power_d:.4} D"),
                    recorded: *readback_d,
                    replayed,
                    mismatch,
                }
            }
        };
        // A flip on a different refresh is a timing deviation, not a mismatch by itself.
        if event.kind == Replayed::Flip
            && let Some(r) = event.replayed
            && event.mismatch.is_none()
            && (r - event.recorded).abs() > 1e9 / refresh_hz
        {
            event.mismatch = Some(format!(
                "flipped {:.1} ms from the recording",
                (r - event.recorded) / 1e6
            ));
        }
        let step = ReplayedStep {
            what: event.what.clone(),
            recorded: event.recorded,
            trial: event.trial.map(|t| t as usize),
            replayed: event.replayed,
            mismatch: event.mismatch.clone(),
        };
        let replayed = match event.kind {
            Replayed::Flip => JournalEvent::ReplayPhaseOnset(step),
            Replayed::LensSet => JournalEvent::ReplayLensSet(step),
        };
        log(Event::at(clock.now_ns(), replayed))?;
        events.push(event);
    }
    let safe = lens.go_safe().is_ok();
    let replay_end = JournalEvent::ReplayEnd {
        lens_safe: safe,
        interrupted,
    };
    log(Event::at(clock.now_ns(), replay_end))?;
    journal.lock().unwrap_or_else(|p| p.into_inner()).sync()?;
    let max_flip_deviation_ms = events
        .iter()
        .filter(|e| e.kind == Replayed::Flip)
        .filter_map(|e| e.replayed.map(|r| (r - e.recorded).abs() / 1e6))
        .fold(0.0, f64::max);
    let report = ReplayReport {
        out_dir,
        schedule_trials,
        schedule_mismatches,
        events,
        max_flip_deviation_ms,
        interrupted,
    };
    write_outputs(&report, dir, rig_path)?;
    Ok(report)
}

fn write_outputs(r: &ReplayReport, session: &SessionDir, rig: &Path) -> Result<(), SessionError> {
    let csv = crate::base::table::write_records(
        &[
            "t_ns", "kind", "trial", "what", "recorded", "replayed", "mismatch",
        ],
        r.events.iter().map(|e| {
            [
                e.t_ns.to_string(),
                e.kind.recorded_kind().to_string(),
                e.trial.map(|t| t.to_string()).unwrap_or_default(),
                e.what.clone(),
                e.recorded.to_string(),
                e.replayed.map(|v| v.to_string()).unwrap_or_default(),
                e.mismatch.clone().unwrap_or_default(),
            ]
        }),
    );
    write_atomically(&r.out_dir.join("replay.csv"), csv.as_bytes())?;
    let count = |kind: Replayed| r.events.iter().filter(|e| e.kind == kind).count();
    let bad = |kind: Replayed| {
        r.events
            .iter()
            .filter(|e| e.kind == kind && e.mismatch.is_some())
            .count()
    };
    let mut md = format!(
        "# Replay of {}\n\nRig: {}\n\n| check | events | mismatches |\n| --- | --- | --- |\n\
         | schedule drawn again from the stored protocol, rig and seed | {} trials | {} |\n\
         | screen flips | {} | {} |\n| lens sets (read-back within {READBACK_TOLERANCE_D} D) | {} | {} |\n\n\
         Largest flip-time deviation: {:.3} ms.{}\n",
        session.root().display(),
        rig.display(),
        r.schedule_trials,
        r.schedule_mismatches.len(),
        count(Replayed::Flip),
        bad(Replayed::Flip),
        count(Replayed::LensSet),
        bad(Replayed::LensSet),
        r.max_flip_deviation_ms,
        if r.interrupted {
            "\n\n**Interrupted before the end.**"
        } else {
            ""
        }
    );
    let listed: Vec<String> = r
        .schedule_mismatches
        .iter()
        .cloned()
        .chain(r.events.iter().filter_map(|e| {
            e.mismatch.as_ref().map(|m| {
                format!(
                    "t = {:.3} s, {} {}: {m}",
                    e.t_ns as f64 * 1e-9,
                    e.kind.recorded_kind(),
                    e.what
                )
            })
        }))
        .take(50)
        .collect();
    if !listed.is_empty() {
        md.push_str("\n## Mismatches (first 50)\n\n");
        for line in listed {
            md.push_str(&format!("- {line}\n"));
        }
    }
    Ok(write_atomically(
        &r.out_dir.join("report.md"),
        md.as_bytes(),
    )?)
}

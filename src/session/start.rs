//! Starting and resuming sessions: validate everything, create the directory, assemble
//! the devices, run the timeline, report.
//!
//! One file past 600 lines: start and resume share validation and the run's set-up (the
//! devices, live extraction, the closed loop); keeping them together keeps a resume from
//! drifting from a start. The devices are planned and built in `devices`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::closed_loop::ClosedLoopFeed;
use super::devices::{self, DeviceInputs, SessionPlan};
use super::error::SessionError;
use super::live_feed::{LiveMonitor, begin_live, check_live_needs};
use super::runner::{Devices, Outcome, Runner};
use super::sim_rig::ScheduledFault;
use super::storage;
use crate::extract::live::{LiveExtractor, LiveOptions};
use crate::hardware::camera::image_dir::FrameEntry;
use crate::hardware::camera::recorder::rebuild_index;
use crate::hardware::clock::{Clock, MonotonicClock, VirtualClock};
use crate::hardware::rig::Rig;
use crate::monitor::alerts::AlertRules;
use crate::monitor::live::Monitor;
use crate::monitor::status::RunStatus;
use crate::record::event::{JOURNAL_FORMAT, JournalEvent, SessionResume, SessionStart};
use crate::record::journal::{Event, Journal, completed_trials, last_t_ns, trial_attempts};
use crate::record::protocol::Protocol;
use crate::record::schedule::{self, Trial};
use crate::record::session_dir::SessionDir;
use crate::record::store::{
    ACCOM_VERSION, GIT_REVISION, RunRecord, SessionInfo, StoredFile, create_session_dir, host_name,
    utc_now,
};
use crate::stimuli::Manifest;

/// Everything a session needs, validated, before anything is written.
pub struct Prepared {
    pub protocol: Protocol,
    pub rig: Rig,
    pub rig_file: StoredFile,
    pub manifest: Manifest,
    pub manifest_path: PathBuf,
    pub schedule: Vec<Trial>,
}

/// How long a prepared session is planned to take: the setup second, every trial's
/// phases, and its breaks, whose length is the simulated subject's rest on a simulated rig
/// and unknown (as long as the subject rests) on a real one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub session_s: f64,
    pub breaks: usize,
    /// Whether `session_s` includes the breaks.
    pub breaks_counted: bool,
}

impl Prepared {
    pub fn plan(&self) -> Plan {
        let breaks = self.schedule.iter().filter(|t| t.break_after).count();
        let rest_s = self.rig.subject.as_ref().map(|s| s.break_rest_s);
        let trials_s = self.schedule.len() as f64 * self.protocol.timing.trial_s();
        Plan {
            session_s: crate::session::runner::SETUP_S
                + trials_s
                + rest_s.unwrap_or(0.0) * breaks as f64,
            breaks,
            breaks_counted: rest_s.is_some() || breaks == 0,
        }
    }
}

/// Loads and cross-checks a protocol, a rig and the protocol's stimulus set, and draws
/// the schedule.
pub fn prepare(
    protocol_path: &Path,
    rig_path: &Path,
    seed: Option<u64>,
) -> Result<Prepared, SessionError> {
    let protocol = Protocol::load(protocol_path)?;
    let rig = Rig::load(rig_path)?;
    let rig_file = StoredFile::read(rig_path)?;
    let manifest_path = protocol.manifest_path()?;
    let manifest = load_manifest(&protocol, &manifest_path)?;
    protocol.check_against(&rig, &manifest)?;
    let schedule = schedule::draw(&protocol, &rig.chain, seed.unwrap_or(protocol.header.seed))?;
    Ok(Prepared {
        protocol,
        rig,
        rig_file,
        manifest,
        manifest_path,
        schedule,
    })
}

fn load_manifest(protocol: &Protocol, path: &Path) -> Result<Manifest, SessionError> {
    Manifest::load(path)?.ok_or_else(|| SessionError::StimuliNotBuilt {
        set: path
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        manifest: path.to_path_buf(),
        spec: protocol.header.stimuli_spec.clone(),
    })
}

/// How to run.
pub struct RunOptions {
    /// Simulated clock speed (× real time); `None` runs as fast as the machine can.
    pub sim_speed: Option<f64>,
    /// Faults to inject into the emulated lens driver (tests and drills).
    pub faults: Vec<ScheduledFault>,
    /// Write the simulated subject's hidden state beside the session (ground truth).
    pub sim_truth: bool,
    pub interrupt: Arc<AtomicBool>,
    /// Called after each trial with (trials complete, trials in the schedule).
    pub progress: Box<dyn Fn(usize, usize)>,
    /// Called with the one-line status at every phase and every quarter second.
    pub status: Box<dyn Fn(&RunStatus)>,
    /// Measure frames live and show them on this monitor.
    pub monitor: Option<LiveMonitor>,
    /// Run a window rig whose flips are not frame-locked (refused otherwise).
    pub allow_unsynced: bool,
}

/// What a run did.
#[derive(Debug, Clone)]
pub struct SessionReport {
    pub dir: SessionDir,
    pub outcome: Outcome,
    pub trials_total: usize,
    pub trials_complete: usize,
    pub frames_on_disk: u64,
    /// Session-clock time this run covered.
    pub session_s: f64,
    pub wall_s: f64,
    /// A new session that ended before its first trial: its directory was removed.
    pub discarded: bool,
    /// Versions of accom other than this one that ran this session before (a resume).
    pub other_versions: Vec<String>,
}

/// Checks a subject id before anything is planned or created: it names a folder.
pub fn check_subject(subject: &str) -> Result<(), SessionError> {
    if subject.is_empty()
        || subject.len() > 64
        || !subject
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        || subject.starts_with('.')
    {
        return Err(SessionError::BadSubject(subject.to_string()));
    }
    Ok(())
}

/// Starts a new session under `out/<subject>/<start>_<protocol>/` and runs it.
pub fn start(
    prepared: Prepared,
    subject: &str,
    seed: Option<u64>,
    out: &Path,
    options: RunOptions,
) -> Result<SessionReport, SessionError> {
    check_subject(subject)?;
    let Prepared {
        protocol,
        rig,
        rig_file,
        manifest,
        manifest_path,
        schedule,
    } = prepared;
    let plan = SessionPlan::of(&rig)?;
    check_live_needs(&protocol, &rig)?;
    let (stamp, started_utc) = utc_now();
    let seed = seed.unwrap_or(protocol.header.seed);
    let info = SessionInfo {
        format: crate::record::store::SESSION_FORMAT,
        subject: subject.to_string(),
        protocol_name: protocol.header.name.clone(),
        seed,
        clock: clock_name(plan.window()).into(),
        simulated: !plan.real(),
        frames_fps: plan.fps,
        display_pitch_arcmin: rig.display.as_ref().map(|d| d.pitch_arcmin),
        protocol: StoredFile::read(&protocol.header.path)?,
        rig: rig_file,
        stimulus_spec: StoredFile::read(&protocol.header.stimuli_spec)?,
        stimulus_manifest: StoredFile::read(&manifest_path)?,
        runs: vec![RunRecord {
            started_utc,
            host: host_name(),
            accom_version: ACCOM_VERSION.into(),
            git_revision: GIT_REVISION.into(),
            first_trial: 1,
            clock_start_ns: 0,
            forced: false,
        }],
    };
    check_disk(&rig, schedule.len(), &protocol, out)?;
    let parent = out.join(subject);
    std::fs::create_dir_all(&parent).map_err(|source| SessionError::Io {
        path: parent.clone(),
        source,
    })?;
    let dir = create_session_dir(
        &parent,
        &format!("{stamp}_{}", protocol.header.name),
        &info,
        &schedule::to_csv(&schedule),
    )?;
    // Held until the run ends: a resume of this session meanwhile is refused.
    let _lock = crate::record::lock::SessionLock::acquire(&dir, "run")?;
    let journal = Journal::append_to(&dir.events_jsonl())?.0;
    let start = SessionStart {
        journal_format: JOURNAL_FORMAT,
        subject: subject.to_string(),
        protocol: protocol.header.name.clone(),
        seed,
        trials: schedule.len(),
        simulated: !plan.real(),
        accom_version: ACCOM_VERSION.into(),
        git_revision: GIT_REVISION.into(),
    };
    let first = Event::at(0, JournalEvent::SessionStart(start));
    let context = RunContext {
        dir,
        protocol,
        rig,
        plan,
        manifest,
        manifest_dir: manifest_path
            .parent()
            .unwrap_or(Path::new("."))
            .to_path_buf(),
        schedule,
        subject_seed: seed ^ fnv1a(subject),
        run_index: 0,
        clock_start_ns: 0,
        completed: Default::default(),
        attempts: BTreeMap::new(),
    };
    let dir = context.dir.clone();
    match run_context(context, journal, first, options) {
        Err(e) => {
            discard_if_unstarted(&dir);
            Err(e)
        }
        Ok(mut report) => {
            if matches!(report.outcome, Outcome::Incomplete { .. }) {
                report.discarded = discard_if_unstarted(&dir);
            }
            Ok(report)
        }
    }
}

/// Removes a new session's directory (and the simulated subject's truth beside it) when
/// its start failed before any trial began (a device failed as it was opened, say): it
/// holds nothing but its inputs, and left behind it would look like a session. Returns
/// whether it did; the reason reaches the user.
fn discard_if_unstarted(dir: &SessionDir) -> bool {
    let started = crate::record::journal::read_journal(&dir.events_jsonl())
        .map(|events| {
            events
                .iter()
                .any(|e| matches!(e.event, JournalEvent::TrialStart(_)))
        })
        .unwrap_or(true);
    if started {
        return false;
    }
    if let Some(depth) = dir.sim_depth_truth_csv() {
        let _ = std::fs::remove_file(depth);
    }
    if let Some(truth) = dir.sim_truth_csv() {
        let _ = std::fs::remove_file(&truth);
        // Its folders too, if this session's truth was all they held.
        for folder in truth.ancestors().skip(1).take(2) {
            let _ = std::fs::remove_dir(folder);
        }
    }
    let removed = std::fs::remove_dir_all(dir.root()).is_ok();
    // The subject's directory too, if this session was all it held.
    if let Some(parent) = dir.root().parent() {
        let _ = std::fs::remove_dir(parent);
    }
    removed
}

/// Refuses to record `trials` trials of `protocol` under `out` without the disk for them.
fn check_disk(
    rig: &Rig,
    trials: usize,
    protocol: &Protocol,
    out: &Path,
) -> Result<(), SessionError> {
    let Some(camera) = &rig.camera else {
        return Ok(());
    };
    let need = storage::need(camera, trials as f64 * protocol.timing.trial_s());
    let available = storage::available_bytes(out).map_err(|source| SessionError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    tracing::info!(
        frames = need.frames,
        bytes_per_frame = need.bytes_per_frame,
        "disk: the session needs about {:.2} GB, {:.2} GB are free under {}",
        need.bytes as f64 / 1e9,
        available as f64 / 1e9,
        out.display()
    );
    storage::check(&need, available, out)
}

/// A run of this session by a later accom than this one (its journal and files may hold
/// what this version does not know): damage unless `force`.
fn later_version(
    dir: &SessionDir,
    info: &SessionInfo,
    force: bool,
) -> Option<crate::record::integrity::Problem> {
    let number = |v: &str| -> Vec<u64> {
        v.split(['.', '-', '+'])
            .take(3)
            .map(|p| p.parse().unwrap_or(0))
            .collect()
    };
    let ours = number(ACCOM_VERSION);
    let later = info
        .runs
        .iter()
        .map(|r| r.accom_version.as_str())
        .find(|v| number(v) > ours)?;
    (!force).then(|| crate::record::integrity::Problem {
        path: dir.session_toml(),
        line: None,
        what: format!(
            "written by accom {later}, later than this accom {ACCOM_VERSION}: resume it with \
             that version (or --force)"
        ),
        after_kill: false,
    })
}

/// Whether the manifest at `current`'s path still has every image of `stored`, with the
/// same PNG hash (other images may have been added; no other field matters).
fn same_images(stored: &Manifest, current: &StoredFile) -> bool {
    let Ok(Some(now)) = Manifest::load(Path::new(&current.path)) else {
        return false;
    };
    stored.images.iter().all(|(id, image)| {
        now.images
            .get(id)
            .is_some_and(|i| i.png_sha256 == image.png_sha256)
    })
}

/// Resumes a session at its first trial not completed.
pub fn resume(
    dir: &SessionDir,
    force: bool,
    options: RunOptions,
) -> Result<SessionReport, SessionError> {
    dir.require_session()?;
    // Before anything is read: another run of this session may still be writing it.
    let _lock = crate::record::lock::SessionLock::acquire(dir, "run --resume")?;
    let mut info = SessionInfo::load(dir)?;
    // The set is judged by its images: a rebuild that left every image the session
    // recorded as it was (from another folder, say) is no change.
    let stored_manifest = info.stored_manifest(dir)?;
    let images_unchanged = same_images(&stored_manifest, &info.stimulus_manifest);
    let changed: Vec<(&str, &StoredFile)> = [
        ("the protocol", &info.protocol, info.protocol.unchanged()),
        ("the rig file", &info.rig, info.rig.unchanged()),
        (
            "the stimulus spec",
            &info.stimulus_spec,
            info.stimulus_spec.unchanged(),
        ),
        (
            "the stimulus set",
            &info.stimulus_manifest,
            images_unchanged,
        ),
    ]
    .into_iter()
    .filter(|(_, _, unchanged)| !unchanged)
    .map(|(what, file, _)| (what, file))
    .collect();
    if let Some((what, file)) = changed.first()
        && !force
    {
        return Err(SessionError::Changed {
            what: what.to_string(),
            path: PathBuf::from(&file.path),
        });
    }
    let changed_names: Vec<String> = changed.iter().map(|(w, _)| w.to_string()).collect();
    let (protocol, rig, manifest) = if force {
        let protocol = Protocol::load(Path::new(&info.protocol.path))?;
        let rig = Rig::load(Path::new(&info.rig.path))?;
        let manifest = load_manifest(&protocol, Path::new(&info.stimulus_manifest.path))?;
        protocol.check_against(&rig, &manifest)?;
        (protocol, rig, manifest)
    } else {
        let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
        let rig = Rig::parse(Path::new(&info.rig.path), &info.rig.text)?;
        let manifest = stored_manifest;
        (protocol, rig, manifest)
    };
    let plan = SessionPlan::of(&rig)?;
    check_live_needs(&protocol, &rig)?;
    let schedule = schedule::read_csv(&dir.schedule_csv())?;
    // A resume repairs what a kill leaves, never damage: a journal with a gap, a
    // duplicate or no start, a trial the schedule does not have, a time beyond any
    // session's clock, a stray frame file, frames more than a trial past the journal's
    // end (a journal cut short), a session a later accom wrote.
    let (scan, problems) = crate::record::integrity::check_session(dir, schedule.len())?;
    // A trial's length, and the second the clock leaves between runs.
    let one_trial_ns = ((protocol.timing.trial_s() + 1.0) * 1e9) as u64;
    let damage: Vec<_> = problems
        .into_iter()
        .chain(crate::record::integrity::check_frames_against_journal(
            &dir.frames(),
            &scan,
            one_trial_ns,
        )?)
        .chain(later_version(dir, &info, force))
        .filter(|p| !p.after_kill)
        .collect();
    crate::record::integrity::accept(
        dir,
        damage,
        false,
        "a resume would build on it; restore the session from a backup, or export what is \
         there with `accom export --allow-incomplete`",
    )?;
    // Half-written files a killed run left (the lock is held: nobody else writes).
    let _ = crate::base::atomic_file::remove_temporaries(dir.root());
    let (mut journal, events) = Journal::append_to(&dir.events_jsonl())?;
    let completed = completed_trials(&events);
    // Every trial done and the session closed (a `session_end` after the last trial, and
    // its trials.csv written) is complete. A kill after the last `trial_end` left it open:
    // the run below has no trial to run; it makes the lens safe and closes the session.
    let closed = {
        let last_end = events
            .iter()
            .rposition(|e| matches!(e.event, JournalEvent::SessionEnd { .. }));
        let last_trial_end = events
            .iter()
            .rposition(|e| matches!(e.event, JournalEvent::TrialEnd(_)));
        last_end > last_trial_end && dir.trials_csv().is_file()
    };
    if schedule.iter().all(|t| completed.contains(&t.trial)) && closed {
        return Err(SessionError::AlreadyComplete {
            dir: dir.root().to_path_buf(),
        });
    }
    let remaining = schedule
        .iter()
        .filter(|t| !completed.contains(&t.trial))
        .count();
    check_disk(&rig, remaining, &protocol, dir.root())?;
    let previous = events
        .iter()
        .rev()
        .find_map(|e| match &e.event {
            JournalEvent::SessionEnd { reason, .. } => Some(reason.clone()),
            _ => None,
        })
        .flatten()
        .unwrap_or_else(|| {
            "the process ended without closing the session (killed or crashed)".into()
        });
    // The clock continues a second after the last datum recorded anywhere: the camera
    // may have written frames after the journal's last event.
    let frames = rebuild_index(&dir.frames())?;
    let journal_end_ns = last_t_ns(&events);
    let frame_ns = |f: &FrameEntry| (f.t_s * 1e9).round() as u64;
    let last_frame_ns = frames.iter().map(frame_ns).max().unwrap_or(0);
    // Both are within the session clock's bound (checked above), so the sum cannot wrap.
    let clock_start_ns = journal_end_ns.max(last_frame_ns) + 1_000_000_000;
    let after: Vec<&FrameEntry> = frames
        .iter()
        .filter(|f| frame_ns(f) > journal_end_ns)
        .collect();
    let interruption = JournalEvent::Interruption {
        journal_end_ns,
        last_frame_ns,
        frames_after_journal: after.len(),
        previous_end: previous.clone(),
        first_sequence_after_journal: after.first().map(|f| f.sequence),
        last_sequence_after_journal: after.last().map(|f| f.sequence),
    };
    journal.write(&Event::at(clock_start_ns, interruption))?;
    let first_trial = schedule
        .iter()
        .find(|t| !completed.contains(&t.trial))
        .map_or(1, |t| t.trial);
    // Runs by other accom versions (a later one was refused above unless forced): the
    // journal says which, and so does the report.
    let mut other_versions: Vec<String> = info
        .runs
        .iter()
        .map(|r| r.accom_version.clone())
        .filter(|v| v != ACCOM_VERSION)
        .collect();
    other_versions.sort_unstable();
    other_versions.dedup();
    let (_, started_utc) = utc_now();
    info.runs.push(RunRecord {
        started_utc,
        host: host_name(),
        accom_version: ACCOM_VERSION.into(),
        git_revision: GIT_REVISION.into(),
        first_trial,
        clock_start_ns,
        forced: force && !changed.is_empty(),
    });
    info.save(dir)?;
    let resume = SessionResume {
        first_trial,
        trials_complete: completed.len(),
        previous_end: previous,
        forced: force,
        changed: changed_names,
        accom_version: ACCOM_VERSION.into(),
        earlier_runs_by_other_versions: other_versions.clone(),
        git_revision: GIT_REVISION.into(),
    };
    let first = Event::at(clock_start_ns, JournalEvent::SessionResume(resume));
    let manifest_dir = PathBuf::from(&info.stimulus_manifest.path)
        .parent()
        .unwrap_or(Path::new("."))
        .to_path_buf();
    let context = RunContext {
        dir: dir.clone(),
        protocol,
        rig,
        plan,
        manifest,
        manifest_dir,
        schedule,
        subject_seed: info.seed
            ^ fnv1a(&info.subject)
            ^ (info.runs.len() as u64).wrapping_mul(0x9E37_79B9),
        run_index: info.runs.len() - 1,
        clock_start_ns,
        completed,
        attempts: trial_attempts(&events),
    };
    let mut report = run_context(context, journal, first, options)?;
    report.other_versions = other_versions;
    Ok(report)
}

struct RunContext {
    dir: SessionDir,
    protocol: Protocol,
    rig: Rig,
    /// The devices the rig gives this session, decided when it was checked.
    plan: SessionPlan,
    manifest: Manifest,
    manifest_dir: PathBuf,
    schedule: Vec<Trial>,
    subject_seed: u64,
    run_index: usize,
    clock_start_ns: u64,
    completed: std::collections::BTreeSet<usize>,
    attempts: BTreeMap<usize, usize>,
}

/// The session clock: a window shows stimuli in real time.
fn clock_name(window: bool) -> &'static str {
    if window { "monotonic" } else { "virtual" }
}

/// FNV-1a, to turn a subject id into a seed.
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Starts live extraction for a run, the monitor told of every journal event.
fn start_live(
    ctx: &RunContext,
    m: &LiveMonitor,
    journal: &mut Journal,
) -> Result<Arc<LiveExtractor>, SessionError> {
    let live = begin_live(m, &ctx.dir, &ctx.protocol, &ctx.rig, ctx.schedule.len())?;
    let observer = m.monitor.clone();
    journal.observe(Box::new(move |event| observer.session_event(event)));
    Ok(Arc::new(live))
}

fn run_context(
    ctx: RunContext,
    journal: Journal,
    first: Event,
    options: RunOptions,
) -> Result<SessionReport, SessionError> {
    let wall = Instant::now();
    let rig = &ctx.rig;
    let plan = &ctx.plan;
    let window = plan.window();
    if window && options.sim_speed.is_some() {
        return Err(SessionError::Unsupported(
            "--speed does not apply to a rig with a window: it runs in real time".into(),
        ));
    }
    let mut journal = journal;
    // A closed loop and a steady start follow the live measurements, with the page or
    // without it.
    let closed_loop_grids = ClosedLoopFeed::grids_of(&ctx.protocol);
    let needs_live = !closed_loop_grids.is_empty() || ctx.protocol.timing.steady.is_some();
    let mut options = options;
    if needs_live && options.monitor.is_none() {
        options.monitor = Some(LiveMonitor {
            monitor: Monitor::new(),
            live: LiveOptions::default(),
            rules: AlertRules::default(),
        });
    }
    let live = match &options.monitor {
        Some(m) => Some(start_live(&ctx, m, &mut journal)?),
        None => None,
    };
    let journal = Arc::new(Mutex::new(journal));
    let log = |e: Event| journal.lock().unwrap_or_else(|p| p.into_inner()).write(&e);
    log(first)?;
    let dyn_clock: Arc<dyn Clock> = if window {
        Arc::new(MonotonicClock::starting_at(ctx.clock_start_ns))
    } else {
        Arc::new(VirtualClock::starting_at(
            ctx.clock_start_ns,
            options.sim_speed,
        ))
    };
    let inputs = DeviceInputs {
        dir: &ctx.dir,
        protocol: &ctx.protocol,
        rig,
        manifest: &ctx.manifest,
        manifest_dir: &ctx.manifest_dir,
        schedule: &ctx.schedule,
        subject_seed: ctx.subject_seed,
        run_index: ctx.run_index,
        clock_start_ns: ctx.clock_start_ns,
        faults: &options.faults,
        sim_truth: options.sim_truth,
        allow_unsynced: options.allow_unsynced,
        live: live.clone(),
        journal: &journal,
        clock: &dyn_clock,
    };
    let (mut display, mut lens, mut capture) = devices::build(plan, &inputs)?;
    let total = ctx.schedule.len();
    let already = ctx.completed.len();
    let progress = options.progress;
    let display_timing = display.timing_events();
    let outcome = {
        let (presenter, keys) = display.parts();
        let mut runner = Runner::new(
            journal.clone(),
            dyn_clock.clone(),
            Devices {
                lens: lens.as_mut(),
                presenter,
                capture: capture.as_mut(),
                keys,
            },
            ctx.protocol.timing,
            (rig.lens.settle_ms * 1e6) as u64,
            options.interrupt,
        );
        runner.on_trial_end(Box::new(move |done| progress(already + done, total)));
        let status = &options.status;
        let feed = options.monitor.as_ref().map(|m| m.monitor.clone());
        let (status_journal, status_clock, status_live) =
            (journal.clone(), dyn_clock.clone(), live.clone());
        runner.on_status(Box::new(move |s| {
            status(s);
            if let (Some(monitor), Some(live)) = (&feed, &status_live) {
                monitor.status(s);
                monitor.live_counts(live.counts());
                let events = monitor.take_journal_events(status_clock.now_ns());
                let mut journal = status_journal.lock().unwrap_or_else(|p| p.into_inner());
                for e in events {
                    // A journal that cannot be written fails the session's own next write.
                    let _ = journal.write(&e);
                }
            }
        }));
        runner.compensate_retinal_size(rig.chain.clone());
        if let Some(m) = &options.monitor {
            runner.watch_fixation(m.monitor.clone());
            if !closed_loop_grids.is_empty() {
                let refresh_hz = rig.display.as_ref().map_or(60.0, |d| d.refresh_hz);
                runner.close_loop(ClosedLoopFeed {
                    monitor: m.monitor.clone(),
                    refresh_ns: (1e9 / refresh_hz).round() as u64,
                    grids_by_condition: closed_loop_grids,
                });
            }
            if let Some(live) = live
                .clone()
                .filter(|_| needs_live && dyn_clock.is_virtual())
            {
                runner.keep_in_step(live);
            }
        }
        let mut display_timing = display_timing;
        let end_monitor = options.monitor.as_ref().map(|m| m.monitor.clone());
        let end_live = live.clone();
        runner.before_end(Box::new(move |now_ns| {
            let mut events = display_timing.as_mut().map_or_else(Vec::new, |f| f(now_ns));
            if let (Some(monitor), Some(live)) = (&end_monitor, &end_live) {
                monitor.live_counts(live.counts());
                events.extend(monitor.take_journal_events(now_ns));
                let c = live.counts();
                let counts = JournalEvent::LiveCounts {
                    offered: c.offered,
                    measured: c.measured,
                    skipped: c.skipped,
                    pending: c.pending(),
                };
                events.push(Event::at(now_ns, counts));
            }
            events
        }));
        runner.run(&ctx.schedule, &ctx.completed, &ctx.attempts)?
    };
    drop(display);
    let frames_on_disk = capture.finish()?;
    if let (Some(live), Some(m)) = (&live, &options.monitor) {
        m.monitor.live_counts(live.finish());
    }
    crate::record::trial_table::write(&ctx.dir)?;
    let trials_run = match &outcome {
        Outcome::Complete { trials_run } | Outcome::Incomplete { trials_run, .. } => *trials_run,
    };
    Ok(SessionReport {
        dir: ctx.dir,
        outcome,
        trials_total: total,
        trials_complete: already + trials_run,
        frames_on_disk,
        session_s: (dyn_clock.now_ns() - ctx.clock_start_ns) as f64 * 1e-9,
        wall_s: wall.elapsed().as_secs_f64(),
        discarded: false,
        other_versions: Vec::new(),
    })
}

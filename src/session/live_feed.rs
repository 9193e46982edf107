//! What feeds the live monitor: a running session (`start` wires the journal and the
//! capture to it), or a recorded one — `accom replay SESSION --monitor`, where the
//! session's journal events and its frames drive the monitor at their recorded times, in
//! real time or faster, through the same live extraction. Nothing is written.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::error::SessionError;
use crate::extract::calibration::Calibration;
use crate::extract::live::{LiveCounts, LiveExtractor, LiveOptions};
use crate::extract::pipeline::ExtractOptions;
use crate::hardware::camera::Frame;
use crate::hardware::camera::image_dir::{ImageDir, load_gray};
use crate::hardware::rig::Rig;
use crate::monitor::alerts::AlertRules;
use crate::monitor::live::{Monitor, MonitorSetup};
use crate::monitor::status::RunStatus;
use crate::record::event::{Entry, JournalEvent, LensSet, PhaseOnset, SessionStart};
use crate::record::journal::read_journal;
use crate::record::protocol::Protocol;
use crate::record::session_dir::SessionDir;
use crate::record::store::SessionInfo;

/// The live monitor a run feeds: frames measured as they arrive (on a worker capture never
/// waits for), alerts, and per-trial summaries journaled as `live_trial`/`live_alert`.
pub struct LiveMonitor {
    pub monitor: Monitor,
    pub live: LiveOptions,
    pub rules: AlertRules,
}

/// Tells the monitor of a session (or a resumed run of one) and starts the worker that
/// measures its frames with the rig camera's calibration.
pub(crate) fn begin_live(
    m: &LiveMonitor,
    dir: &SessionDir,
    protocol: &Protocol,
    rig: &Rig,
    trials_total: usize,
) -> Result<LiveExtractor, SessionError> {
    let calibration_path = rig.camera.as_ref().and_then(|c| c.calibration.as_ref());
    let calibration = calibration_path
        .map(|p| Calibration::load(p))
        .transpose()
        .map_err(SessionError::MonitorCalibration)?;
    if calibration.is_none() {
        tracing::warn!(
            "monitor: the rig's camera has no calibration, so live refraction and pupil size \
             are not available (set [camera] calibration in the rig file)"
        );
    }
    let name = |p: Option<&Path>| {
        p.and_then(|p| p.file_name())
            .map_or(String::new(), |n| n.to_string_lossy().into_owned())
    };
    m.monitor.begin(MonitorSetup {
        subject: name(dir.root().parent()),
        protocol: protocol.header.name.clone(),
        session: dir.name(),
        trials_total,
        trial_s: protocol.timing.trial_s(),
        closed_loop: protocol.conditions.iter().any(|c| {
            matches!(
                c.kind,
                crate::record::protocol::ConditionKind::ClosedLoop { .. }
            )
        }),
        fixation_d: protocol.fixation_d,
        stimulus_s: protocol.timing.stimulus_s,
        baseline_s: crate::analysis::traces::ExportOptions::default().baseline_s,
        lens_settle_ms: rig.lens.settle_ms,
        calibrated_range_d: calibration.as_ref().and_then(|c| c.calibrated_range_d),
        trace_s: MonitorSetup::TRACE_S,
        rules: m.rules,
    });
    let options = match calibration {
        Some(c) => ExtractOptions::calibrated(c),
        None => ExtractOptions::default(),
    };
    let sink = m.monitor.clone();
    Ok(LiveExtractor::start(
        options,
        m.live.clone(),
        Box::new(move |x| sink.measured(x)),
    ))
}

/// A closed-loop protocol, or one that starts stimuli on steady fixation, follows the
/// eye's live refraction, so the rig's camera needs a calibration to measure it with. (The
/// session starts its own live extraction when `--monitor` is not given, and on the
/// virtual clock keeps the clock in step with it.)
pub(crate) fn check_live_needs(protocol: &Protocol, rig: &Rig) -> Result<(), SessionError> {
    let needs = match protocol
        .conditions
        .iter()
        .find(|c| !c.eye_focus_d.is_empty())
    {
        Some(c) => format!("the closed-loop condition {:?}", c.name),
        None if protocol.timing.steady.is_some() => {
            "a steady-fixation start ([timing.steady_fixation])".to_string()
        }
        None => return Ok(()),
    };
    if rig
        .camera
        .as_ref()
        .and_then(|c| c.calibration.as_ref())
        .is_none()
    {
        return Err(SessionError::NeedsLiveRefraction(format!(
            "protocol {:?} has {needs}, which follows the eye's live refraction; rig {:?} has \
             no camera calibration to measure it with: run `accom calibrate` and set [camera] \
             calibration in the rig file",
            protocol.header.name, rig.name
        )));
    }
    Ok(())
}

/// What a monitor replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorReplay {
    pub events: usize,
    pub frames: usize,
    pub counts: LiveCounts,
    /// Session time covered, and wall time taken.
    pub session_s: f64,
    pub wall_s: f64,
    pub interrupted: bool,
}

/// One moment of the recording.
enum Moment<'a> {
    Event(&'a Entry),
    Frame(usize),
}

/// The status line as the journal tells it (the runner's own is not recorded).
fn follow_status(status: &mut RunStatus, entry: &Entry) {
    match &entry.event {
        JournalEvent::TrialStart(start) => {
            status.trial = Some(start.trial);
            status.condition = start.condition.clone();
        }
        JournalEvent::PhaseOnset(PhaseOnset { phase, .. }) => status.phase = phase.clone(),
        JournalEvent::LensSet(LensSet { power_d, .. }) => status.lens_power_d = Some(*power_d),
        JournalEvent::FrameDrop { .. } => status.dropped += 1,
        JournalEvent::CameraStalled { .. } => status.camera_stalled = true,
        JournalEvent::CameraResumed { .. } => status.camera_stalled = false,
        _ => {}
    }
}

/// Drives `m` from the recorded session in `dir`: journal events and frames in time order,
/// `speed` × real time, until the end or `interrupt`.
pub fn replay_to_monitor(
    dir: &SessionDir,
    m: &LiveMonitor,
    speed: f64,
    interrupt: Arc<AtomicBool>,
) -> Result<MonitorReplay, SessionError> {
    let info = SessionInfo::load(dir)?;
    let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
    let rig = Rig::parse(Path::new(&info.rig.path), &info.rig.text)?;
    let events = read_journal(&dir.events_jsonl())?;
    let frames = ImageDir::open(&dir.frames(), Some(info.frames_fps))?;
    let trials_total = events
        .iter()
        .find_map(|e| match &e.event {
            JournalEvent::SessionStart(SessionStart { trials, .. }) => Some(*trials),
            _ => None,
        })
        .unwrap_or(0);
    let live = begin_live(m, dir, &protocol, &rig, trials_total)?;
    // Events and frames merged by session time (events first at a tie, as they were
    // written before the frames that followed them).
    let mut moments: Vec<(u64, Moment<'_>)> = events
        .iter()
        .map(|e| (e.t_ns, Moment::Event(e)))
        .chain(
            frames
                .entries()
                .iter()
                .enumerate()
                .map(|(i, f)| ((f.t_s * 1e9).round() as u64, Moment::Frame(i))),
        )
        .collect();
    moments.sort_by_key(|(t, m)| (*t, matches!(m, Moment::Frame(_))));
    let first_ns = moments.first().map_or(0, |(t, _)| *t);
    let last_ns = moments.last().map_or(0, |(t, _)| *t);
    let wall = Instant::now();
    let mut status = RunStatus {
        trials_total,
        ..RunStatus::default()
    };
    let mut interrupted = false;
    for (t_ns, moment) in &moments {
        if interrupt.load(Ordering::SeqCst) {
            interrupted = true;
            break;
        }
        let due = Duration::from_secs_f64((t_ns - first_ns) as f64 * 1e-9 / speed);
        if let Some(wait) = due.checked_sub(wall.elapsed()) {
            std::thread::sleep(wait);
        }
        match moment {
            Moment::Event(e) => {
                follow_status(&mut status, e);
                m.monitor.session_event(e);
            }
            Moment::Frame(i) => {
                let entry = &frames.entries()[*i];
                status.frames += 1;
                // An unreadable frame is what offline extraction reports; live skips it.
                if let Ok(image) = load_gray(&entry.path) {
                    live.offer(Arc::new(Frame {
                        sequence: entry.sequence,
                        t_ns: *t_ns,
                        image,
                    }));
                }
            }
        }
        m.monitor.status(&status);
        m.monitor.live_counts(live.counts());
    }
    let counts = live.finish();
    m.monitor.live_counts(counts);
    Ok(MonitorReplay {
        events: events.len(),
        frames: frames.len(),
        counts,
        session_s: (last_ns - first_ns) as f64 * 1e-9,
        wall_s: wall.elapsed().as_secs_f64(),
        interrupted,
    })
}

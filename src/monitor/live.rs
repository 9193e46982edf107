//! The monitor: live measurements put on the session's timeline.
//!
//! Session events (from the journal) say which trial and phase each moment belongs to and
//! what the eye is asked to focus on (the demand). Each measured frame is placed on that
//! timeline; its accommodation is the fixation demand plus the trial's baseline refraction
//! minus the frame's refraction — the export's accommodation (baseline − refraction),
//! anchored on the assumption that the eye is focused on the fixation plane during the
//! baseline, so that demand and response share one axis. The baseline is the mean valid
//! refraction in the `baseline_s` before stimulus onset; before a trial's onset the last
//! trial's baseline stands in (in the first trial, this fixation's mean so far).
//!
//! Everything here is cheap per frame and holds a bounded amount: the page's trace, the
//! stream's ring and the last frames of the current trials.
//!
//! Past 600 lines as one file: the timeline, the placement of frames on it, the summaries
//! and the steadiness a trial waits for all read and write one state under one lock, and
//! are tested through it (`live/tests.rs`).

use std::collections::{BTreeMap, VecDeque};

use super::recent::Recent;
use std::sync::{Arc, Mutex, MutexGuard};

use serde::Serialize;
use serde_json::{Value, json};

use super::alerts::{Alert, AlertChange, AlertKind, AlertRules, AlertWatch};
use super::status::RunStatus;
use super::stream::{Batch, EventRing};
use crate::extract::live::{LiveCounts, LiveMeasure};
use crate::extract::overlay::overlay_image;
use crate::extract::pipeline::FrameRecord;
use crate::hardware::camera::Frame;
use crate::record::event::{Entry, JournalEvent, LensSet, PhaseOnset, TrialSummary};
use crate::record::journal::Event;

/// What the monitor knows of the session before it starts.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct MonitorSetup {
    pub subject: String,
    pub protocol: String,
    /// The session directory's name.
    pub session: String,
    pub trials_total: usize,
    /// Seconds a trial is planned to take (fixation, stimulus, blank), for the time left.
    pub trial_s: f64,
    /// Whether any condition is closed-loop (else the page shows no closed-loop items).
    pub closed_loop: bool,
    /// The fixation plane's distance, D.
    pub fixation_d: f64,
    pub stimulus_s: f64,
    /// How long before onset the baseline is averaged (the export's default).
    pub baseline_s: f64,
    /// A lens set taking longer than this is late.
    pub lens_settle_ms: f64,
    /// The camera calibration's fitted refraction range.
    pub calibrated_range_d: Option<(f64, f64)>,
    /// Seconds of trace `/api/state` carries.
    pub trace_s: f64,
    pub rules: AlertRules,
}

impl MonitorSetup {
    /// The trace the state carries: the page's 30 s window with room to scroll.
    pub const TRACE_S: f64 = 60.0;
}

/// One measured frame on the session's timeline (a stream `frame` event).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameSample {
    pub sequence: u64,
    pub t_s: f64,
    pub trial: Option<usize>,
    pub phase: String,
    pub condition: String,
    /// What the eye is asked to focus on, D.
    pub demand_d: f64,
    pub accommodation_d: Option<f64>,
    pub refraction_d: Option<f64>,
    pub pupil_mm: Option<f64>,
    pub valid: bool,
    pub reason: &'static str,
}

/// Whether the eye has held its focus: the live refraction over the last stretch of a
/// fixation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Steadiness {
    pub steady: bool,
    /// Highest minus lowest valid refraction in the window, D.
    pub range_d: Option<f64>,
    pub valid_fraction: f64,
    /// The newest frame judged, session ns.
    pub through_ns: u64,
}

/// One measured frame as a closed loop reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReading {
    pub sequence: u64,
    /// The frame's time stamp, session ns.
    pub capture_ns: u64,
    /// When its measurement was done: the capture time plus the time the live extractor
    /// took from being offered the frame to its result (session ns).
    pub ready_ns: u64,
    /// The extractor's part of that, ms.
    pub measure_ms: f64,
    /// The accommodation, if the frame was valid, D.
    pub accommodation_d: Option<f64>,
    /// Why the frame was rejected (`""` when valid).
    pub reason: &'static str,
}

/// Frames a steady window may miss (a blink) and still count as steady.
const STEADY_VALID_FRACTION: f64 = 0.8;

/// One trial as it is being measured.
#[derive(Debug, Clone)]
struct TrialLive {
    /// When the trial started, on the session clock.
    start_ns: u64,
    condition: String,
    method: Option<String>,
    stimulus: String,
    delta_d: Option<f64>,
    stimulus_demand_d: f64,
    onset_ns: Option<u64>,
    /// Valid refractions before onset: (t_ns, D).
    fixation: Vec<(u64, f64)>,
    baseline_d: Option<f64>,
    measured: u64,
    valid: u64,
    late_stimulus: Vec<f64>,
}

/// An alert's start or end, kept for the page.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct AlertEntry {
    kind: AlertKind,
    at_s: f64,
    raised: bool,
    message: String,
}

/// The last frame measured, to draw on request.
struct LatestFrame {
    frame: Arc<Frame>,
    record: FrameRecord,
    aspect: f64,
}

/// Trials whose frames are still being placed.
const KEPT_TRIALS: usize = 4;

struct State {
    setup: MonitorSetup,
    status: RunStatus,
    counts: LiveCounts,
    /// Phase onsets as shown: (visible_ns, trial, phase), the last 64.
    phases: Recent<(u64, usize, String)>,
    trials: BTreeMap<usize, TrialLive>,
    last_baseline_d: Option<f64>,
    trace: VecDeque<FrameSample>,
    latest: Option<LatestFrame>,
    valid: u64,
    rejected: BTreeMap<&'static str, u64>,
    /// Measuring latencies of the last 1024 frames.
    latencies_ms: Recent<f64>,
    watch: AlertWatch,
    active: BTreeMap<&'static str, Alert>,
    /// The last 50 alerts raised or cleared.
    alert_log: Recent<AlertEntry>,
    /// The last 1000 trials' summaries.
    summaries: Recent<TrialSummary>,
    /// Readings a closed loop has not yet taken (the last 256: 8 s at 30 frames/s).
    readings: Recent<LoopReading>,
    journal: Vec<JournalEvent>,
    ring: EventRing,
    ended: bool,
}

/// The live view of one session, shared by the session (which feeds it) and the server
/// (which reads it).
#[derive(Clone)]
pub struct Monitor {
    state: Arc<Mutex<State>>,
}

fn ns_to_s(t_ns: u64) -> f64 {
    t_ns as f64 * 1e-9
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The `q` quantile of unsorted values (nearest rank).
fn quantile(values: &VecDeque<f64>, q: f64) -> Option<f64> {
    let mut sorted: Vec<f64> = values.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    crate::base::robust::nearest_rank(&sorted, q)
}

impl Monitor {
    /// A monitor waiting for its session ([`Monitor::begin`]).
    pub fn new() -> Self {
        Monitor::with_setup(MonitorSetup::default())
    }

    pub fn with_setup(setup: MonitorSetup) -> Self {
        Monitor {
            state: Arc::new(Mutex::new(State::new(setup, EventRing::default()))),
        }
    }

    /// A session (or a resumed run of one) begins: its state starts afresh, and the
    /// stream goes on, so a page that is open keeps following.
    pub fn begin(&self, setup: MonitorSetup) {
        let mut s = self.lock();
        let ring = std::mem::take(&mut s.ring);
        *s = State::new(setup, ring);
        let data = serde_json::to_value(&s.setup).unwrap_or(Value::Null);
        s.ring.push("begin", &data);
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A journal event as written (with `seq`): places phases and trials on the
    /// timeline, raises the event-based alerts, and streams it.
    pub fn session_event(&self, entry: &Entry) {
        let mut s = self.lock();
        if let Ok(data) = serde_json::to_value(entry) {
            s.ring.push("session", &data);
        }
        let t_ns = entry.t_ns;
        match &entry.event {
            JournalEvent::TrialStart(start) => {
                let live = TrialLive {
                    start_ns: t_ns,
                    condition: start.condition.clone(),
                    method: start.method.clone(),
                    stimulus: start.stimulus.clone(),
                    delta_d: start.delta_d,
                    stimulus_demand_d: start.stimulus_demand_d,
                    onset_ns: None,
                    fixation: Vec::new(),
                    baseline_d: None,
                    measured: 0,
                    valid: 0,
                    late_stimulus: Vec::new(),
                };
                s.trials.insert(start.trial, live);
                while s.trials.len() > KEPT_TRIALS {
                    s.trials.pop_first();
                }
            }
            JournalEvent::PhaseOnset(PhaseOnset {
                trial: Some(trial),
                phase,
                flip,
                ..
            }) => {
                let (trial, visible_ns, phase) = (*trial, flip.visible_ns, phase.clone());
                if (phase == "stimulus" || phase == "first")
                    && let Some(live) = s.trials.get_mut(&trial)
                {
                    live.onset_ns = Some(visible_ns);
                }
                s.phases.push((visible_ns, trial, phase));
            }
            JournalEvent::TrialEnd(end) => s.summarise(end.trial),
            JournalEvent::CameraStalled { last_frame_ns } => {
                let since_s = ns_to_s(*last_frame_ns);
                s.change(AlertChange::Raised(Alert {
                    kind: AlertKind::CameraStalled,
                    since_s,
                    message: "the camera delivers no frames (check the cable and the capture card)"
                        .into(),
                }));
            }
            JournalEvent::CameraResumed { .. } => s.change(AlertChange::Cleared {
                kind: AlertKind::CameraStalled,
                at_s: ns_to_s(t_ns),
            }),
            JournalEvent::LensSet(LensSet {
                power_d,
                commanded_ns,
                done_ns,
                ..
            }) => {
                let took_ms = done_ns.saturating_sub(*commanded_ns) as f64 * 1e-6;
                if took_ms > s.setup.lens_settle_ms {
                    let message = format!(
                        "the lens took {took_ms:.1} ms to set {power_d:+.2} D, longer than its \
                         {:.1} ms settle time",
                        s.setup.lens_settle_ms
                    );
                    // A late set is a moment, not a state: raised, never active.
                    s.change(AlertChange::Raised(Alert {
                        kind: AlertKind::LateLens,
                        since_s: ns_to_s(t_ns),
                        message,
                    }));
                }
            }
            JournalEvent::SessionEnd { .. } => s.ended = true,
            _ => {}
        }
    }

    /// One frame the live extractor measured.
    pub fn measured(&self, m: LiveMeasure) {
        let mut s = self.lock();
        let sample = s.place(&m);
        s.latencies_ms.push(m.latency.as_secs_f64() * 1e3);
        if sample.valid {
            s.valid += 1;
        } else {
            *s.rejected.entry(sample.reason).or_insert(0) += 1;
        }
        let pupil_found = m.record.detection.and_then(|d| d.pupil).is_some();
        let refraction = sample.refraction_d.filter(|_| sample.valid);
        for change in s.watch.frame(sample.t_s, pupil_found, refraction) {
            s.change(change);
        }
        if let Ok(data) = serde_json::to_value(&sample) {
            s.ring.push("frame", &data);
        }
        s.readings.push(LoopReading {
            sequence: sample.sequence,
            capture_ns: m.frame.t_ns,
            ready_ns: m.frame.t_ns.saturating_add(m.latency.as_nanos() as u64),
            measure_ms: m.latency.as_secs_f64() * 1e3,
            accommodation_d: sample.accommodation_d.filter(|_| sample.valid),
            reason: sample.reason,
        });
        let keep_from = sample.t_s - s.setup.trace_s;
        s.trace.push_back(sample);
        while s.trace.front().is_some_and(|f| f.t_s < keep_from) {
            s.trace.pop_front();
        }
        s.latest = Some(LatestFrame {
            frame: m.frame,
            record: m.record,
            aspect: m.aspect,
        });
    }

    /// The status line's state (trial, phase, counters, lens).
    pub fn status(&self, status: &RunStatus) {
        self.lock().status = status.clone();
    }

    /// The live extractor's counters.
    pub fn live_counts(&self, counts: LiveCounts) {
        self.lock().counts = counts;
    }

    /// Alerts and trial summaries for the journal since the last call, as events at
    /// `t_ns` (the caller's clock, so the journal stays in time order).
    pub fn take_journal_events(&self, t_ns: u64) -> Vec<Event> {
        let pending = std::mem::take(&mut self.lock().journal);
        pending.into_iter().map(|e| Event::at(t_ns, e)).collect()
    }

    /// Stream events from `cursor` (see [`EventRing::after`]).
    pub fn events_after(&self, cursor: u64, max: usize) -> Batch {
        self.lock().ring.after(cursor, max)
    }

    /// Where a reader that last saw `last_event_id` goes on.
    pub fn cursor_after(&self, last_event_id: Option<&str>) -> u64 {
        self.lock().ring.cursor_after(last_event_id)
    }

    /// Whether the refraction measured since `since_ns` has stayed within `tolerance_d`
    /// over the last `window_s` (measured frames cover the window, ≥ 80 % of them valid).
    pub fn steadiness(&self, since_ns: u64, window_s: f64, tolerance_d: f64) -> Steadiness {
        let s = self.lock();
        let since_s = ns_to_s(since_ns);
        let Some(newest) = s.trace.back().filter(|f| f.t_s >= since_s) else {
            return Steadiness {
                steady: false,
                range_d: None,
                valid_fraction: 0.0,
                through_ns: since_ns,
            };
        };
        let from_s = newest.t_s - window_s;
        let window: Vec<&FrameSample> = s
            .trace
            .iter()
            .filter(|f| f.t_s >= from_s.max(since_s))
            .collect();
        let valid: Vec<f64> = window
            .iter()
            .filter(|f| f.valid)
            .filter_map(|f| f.refraction_d)
            .collect();
        let valid_fraction = valid.len() as f64 / window.len().max(1) as f64;
        let range_d = (!valid.is_empty()).then(|| {
            let (lo, hi) = valid
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(*v), hi.max(*v))
                });
            hi - lo
        });
        // The window must lie within this fixation, its oldest frame near its start.
        let covered = from_s >= since_s
            && window
                .first()
                .is_some_and(|f| f.t_s - from_s <= 0.1 * window_s.max(0.5));
        Steadiness {
            steady: covered
                && valid_fraction >= STEADY_VALID_FRACTION
                && range_d.is_some_and(|r| r <= tolerance_d),
            range_d,
            valid_fraction,
            through_ns: (newest.t_s * 1e9).round() as u64,
        }
    }

    /// Readings of frames after `after_sequence` (all kept, when `None`), oldest first.
    pub fn readings_after(&self, after_sequence: Option<u64>) -> Vec<LoopReading> {
        self.lock()
            .readings
            .iter()
            .filter(|r| after_sequence.is_none_or(|s| r.sequence > s))
            .copied()
            .collect()
    }

    /// Whether the session has ended.
    pub fn ended(&self) -> bool {
        self.lock().ended
    }

    /// The latest frame with the fitted pupil and ring drawn, as PNG.
    pub fn frame_png(&self) -> Option<Vec<u8>> {
        let image = {
            let s = self.lock();
            let latest = s.latest.as_ref()?;
            overlay_image(&latest.frame.image, &latest.record, latest.aspect)
        };
        let mut png = Vec::new();
        image::DynamicImage::ImageRgb8(image)
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .ok()?;
        Some(png)
    }

    /// Everything the page shows, as JSON (`/api/state`; docs/monitor.md has the schema).
    pub fn state_json(&self) -> Value {
        let s = self.lock();
        let c = s.counts;
        json!({
            "schema": "accom-monitor-state/1",
            "session": s.setup,
            "status": s.status,
            "live": {
                "offered": c.offered,
                "measured": c.measured.max(s.valid + s.rejected.values().sum::<u64>()),
                "skipped": c.skipped,
                "pending": c.pending(),
                "valid": s.valid,
                "rejected": s.rejected,
                "latency_ms": {
                    "p50": quantile(&s.latencies_ms, 0.5),
                    "p99": quantile(&s.latencies_ms, 0.99),
                },
            },
            "latest": s.trace.back(),
            "trace": s.trace,
            "trials": s.summaries,
            "time": s.time(),
            "alerts": {
                "active": s.active.values().collect::<Vec<_>>(),
                "recent": s.alert_log,
            },
            "ended": s.ended,
        })
    }
}

impl Default for Monitor {
    fn default() -> Self {
        Monitor::new()
    }
}

impl State {
    /// Session time so far (the latest frame's) and an estimate of what is left: the
    /// current trial's planned rest and the trials after it, breaks not counted.
    fn time(&self) -> Value {
        let now_s = self.trace.back().map(|f| f.t_s);
        let trial = self.status.trial.filter(|_| !self.ended);
        let remaining_s = match (trial, now_s) {
            (Some(trial), Some(now_s)) => {
                let into_s = self
                    .trials
                    .get(&trial)
                    .map_or(0.0, |t| (now_s - t.start_ns as f64 * 1e-9).max(0.0));
                let after = self.setup.trials_total.saturating_sub(trial) as f64;
                Some(after * self.setup.trial_s + (self.setup.trial_s - into_s).max(0.0))
            }
            _ => None,
        };
        json!({ "elapsed_s": now_s, "remaining_s": remaining_s })
    }

    fn new(setup: MonitorSetup, ring: EventRing) -> Self {
        State {
            watch: AlertWatch::new(setup.rules, setup.calibrated_range_d),
            setup,
            status: RunStatus::default(),
            counts: LiveCounts::default(),
            phases: Recent::new(64),
            trials: BTreeMap::new(),
            last_baseline_d: None,
            trace: VecDeque::new(),
            latest: None,
            valid: 0,
            rejected: BTreeMap::new(),
            latencies_ms: Recent::new(1024),
            active: BTreeMap::new(),
            alert_log: Recent::new(50),
            summaries: Recent::new(1000),
            readings: Recent::new(256),
            journal: Vec::new(),
            ring,
            ended: false,
        }
    }

    /// The trial and phase shown at `t_ns`.
    fn phase_at(&self, t_ns: u64) -> Option<(usize, &str)> {
        self.phases
            .iter()
            .rev()
            .find(|(at, _, _)| *at <= t_ns)
            .map(|(_, trial, phase)| (*trial, phase.as_str()))
    }

    /// Places a measured frame on the timeline and updates its trial.
    fn place(&mut self, m: &LiveMeasure) -> FrameSample {
        let fixation_d = self.setup.fixation_d;
        let baseline_s = self.setup.baseline_s;
        let stimulus_ns = (self.setup.stimulus_s * 1e9) as u64;
        let (trial, phase) = match self.phase_at(m.frame.t_ns) {
            Some((t, p)) => (Some(t), p.to_string()),
            None => (None, "setup".to_string()),
        };
        let valid = m.record.valid();
        let refraction_d = m.record.refraction.map(|r| r.m_d);
        let last_baseline = self.last_baseline_d;
        let mut sample = FrameSample {
            sequence: m.frame.sequence,
            t_s: ns_to_s(m.frame.t_ns),
            trial,
            phase,
            condition: String::new(),
            demand_d: fixation_d,
            accommodation_d: None,
            refraction_d,
            pupil_mm: m.record.pupil_mm,
            valid,
            reason: m.record.reason().as_str(),
        };
        let Some(live) = trial.and_then(|t| self.trials.get_mut(&t)) else {
            return sample;
        };
        sample.condition = live.condition.clone();
        if sample.phase == "stimulus" {
            sample.demand_d = live.stimulus_demand_d;
        }
        live.measured += 1;
        live.valid += u64::from(valid);
        let measured = refraction_d.filter(|_| valid);
        let after_onset = live.onset_ns.is_some_and(|on| m.frame.t_ns >= on);
        let baseline = if after_onset {
            if live.baseline_d.is_none() {
                let from_ns = live
                    .onset_ns
                    .unwrap_or(0)
                    .saturating_sub((baseline_s * 1e9) as u64);
                live.baseline_d = mean(
                    live.fixation
                        .iter()
                        .filter(|(t, _)| *t >= from_ns)
                        .map(|(_, d)| *d),
                );
            }
            live.baseline_d.or(last_baseline)
        } else {
            if let Some(d) = measured {
                live.fixation.push((m.frame.t_ns, d));
            }
            last_baseline.or_else(|| mean(live.fixation.iter().map(|(_, d)| *d)))
        };
        sample.accommodation_d = baseline.zip(measured).map(|(b, r)| fixation_d + b - r);
        if let (Some(on), Some(a)) = (live.onset_ns, sample.accommodation_d)
            && sample.phase == "stimulus"
            && m.frame.t_ns >= on + stimulus_ns / 2
        {
            live.late_stimulus.push(a);
        }
        if let Some(b) = live.baseline_d.filter(|_| after_onset) {
            self.last_baseline_d = Some(b);
        }
        sample
    }

    /// Journals and keeps a finished trial's summary.
    fn summarise(&mut self, trial: usize) {
        let Some(live) = self.trials.get(&trial) else {
            return;
        };
        let summary = TrialSummary {
            trial,
            condition: live.condition.clone(),
            method: live.method.clone(),
            stimulus: live.stimulus.clone(),
            delta_d: live.delta_d,
            frames_measured: live.measured,
            frames_valid: live.valid,
            baseline_refraction_d: live.baseline_d,
            late_stimulus_accommodation_d: mean(live.late_stimulus.iter().copied()),
            stimulus_demand_d: live.stimulus_demand_d,
        };
        self.journal.push(JournalEvent::LiveTrial(summary.clone()));
        self.summaries.push(summary);
    }

    /// Records an alert starting or ending: the page, the terminal, the journal.
    fn change(&mut self, change: AlertChange) {
        let entry = match change {
            AlertChange::Raised(alert) => {
                tracing::warn!("monitor: {} (since {:.1} s)", alert.message, alert.since_s);
                let entry = AlertEntry {
                    kind: alert.kind,
                    at_s: alert.since_s,
                    raised: true,
                    message: alert.message.clone(),
                };
                if alert.kind != AlertKind::LateLens {
                    self.active.insert(alert.kind.as_str(), alert);
                }
                entry
            }
            AlertChange::Cleared { kind, at_s } => {
                let Some(alert) = self.active.remove(kind.as_str()) else {
                    return;
                };
                tracing::warn!(
                    "monitor: cleared after {:.1} s: {}",
                    at_s - alert.since_s,
                    alert.message
                );
                AlertEntry {
                    kind,
                    at_s,
                    raised: false,
                    message: alert.message,
                }
            }
        };
        self.journal.push(JournalEvent::LiveAlert {
            alert: entry.kind.as_str().to_string(),
            raised: entry.raised,
            at_ns: (entry.at_s * 1e9).round() as u64,
            message: entry.message.clone(),
        });
        let data = json!({ "alert": entry.kind, "raised": entry.raised, "at_s": entry.at_s, "message": entry.message });
        self.ring.push("alert", &data);
        self.alert_log.push(entry);
    }
}

#[cfg(test)]
mod tests;

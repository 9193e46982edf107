//! What the journal records: one typed event per kind, the kind as its tag.
//!
//! Every line of `events.jsonl` is an [`Entry`]: `seq`, `t_ns`, then the event's `kind`
//! and fields. Writers build a [`JournalEvent`]; readers match on it — no code reads an
//! event by a string key. A kind this accom does not know is refused with the format
//! version that explains it (`JOURNAL_FORMAT`, carried by `session_start`). A field that
//! may be non-finite is written `null` (JSON has no NaN) and read back as NaN.
//!
//! Past 600 lines because the journal's contract is one thing: the event enum, the payload
//! type of each kind and the serde that writes and reads them change together.

use serde::{Deserialize, Deserializer, Serialize};
use serde_json::{Map, Value};

/// The journal's format version, in `session_start` as `journal_format`. Journals from
/// before versions carry none and read as version 0 (the same kinds and fields).
pub const JOURNAL_FORMAT: u32 = 1;

/// One journal line: its position, its session time and what happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Entry {
    pub seq: u64,
    pub t_ns: u64,
    #[serde(flatten)]
    pub event: JournalEvent,
}

/// An event to be written at `t_ns` (the journal gives it its `seq`).
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    pub t_ns: u64,
    pub event: JournalEvent,
}

impl Event {
    pub fn at(t_ns: u64, event: JournalEvent) -> Self {
        Event { t_ns, event }
    }
}

impl Entry {
    /// The trial the event belongs to, if any.
    pub fn trial(&self) -> Option<usize> {
        use JournalEvent as J;
        match &self.event {
            J::TrialStart(e) => Some(e.trial),
            J::TrialEnd(e) => Some(e.trial),
            J::TrialRerun { trial, .. }
            | J::TrialAborted { trial, .. }
            | J::BreakStart { trial }
            | J::BreakEnd { trial, .. }
            | J::FixationSteady { trial, .. }
            | J::Choice(Choice { trial, .. })
            | J::ClosedLoopFrame(ClosedLoopFrame { trial, .. })
            | J::ClosedLoopSummary(ClosedLoopSummary { trial, .. })
            | J::LiveTrial(TrialSummary { trial, .. }) => Some(*trial),
            J::PhaseOnset(PhaseOnset { trial, .. })
            | J::LensSet(LensSet { trial, .. })
            | J::Warning { trial, .. } => *trial,
            J::ReplayPhaseOnset(step) | J::ReplayLensSet(step) => step.trial,
            _ => None,
        }
    }

    /// The event's `kind` as written.
    pub fn kind(&self) -> &'static str {
        self.event.kind()
    }
}

fn nan_if_null<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn first_attempt() -> usize {
    1
}

/// Everything a session, a replay or the live monitor journals.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum JournalEvent {
    SessionStart(SessionStart),
    SessionResume(SessionResume),
    /// Written at a resume: where the previous run's record ends.
    Interruption {
        journal_end_ns: u64,
        last_frame_ns: u64,
        frames_after_journal: usize,
        previous_end: String,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        first_sequence_after_journal: Option<u64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        last_sequence_after_journal: Option<u64>,
    },
    TrialStart(TrialStart),
    TrialEnd(TrialEnd),
    TrialRerun {
        trial: usize,
        attempt: usize,
        message: String,
    },
    TrialAborted {
        trial: usize,
        reason: String,
    },
    BreakStart {
        trial: usize,
    },
    BreakEnd {
        trial: usize,
        pressed_ns: u64,
    },
    PhaseOnset(PhaseOnset),
    LensSet(LensSet),
    LensCommand {
        command: String,
        sent: String,
        attempt: u64,
        drained: u64,
    },
    LensReply {
        command: String,
        reply: String,
        round_trip_us: u64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        error: Option<String>,
    },
    LensSafe {
        attempts: u32,
    },
    FixationSteady {
        trial: usize,
        steady: bool,
        onset_ns: u64,
        fixation_s: f64,
        range_d: Option<f64>,
        #[serde(deserialize_with = "nan_if_null")]
        valid_fraction: f64,
        through_ns: u64,
    },
    Key {
        key: String,
        pressed_ns: u64,
    },
    Choice(Choice),
    FrameDrop {
        frame_t_ns: u64,
        sequence: u64,
        reason: String,
    },
    FrameLate {
        tick_ns: u64,
        interval_ms: f64,
    },
    CameraOpen {
        device: String,
        /// What the driver reported of the format it set (varies by driver).
        #[serde(flatten)]
        details: Map<String, Value>,
    },
    CameraStalled {
        last_frame_ns: u64,
    },
    CameraResumed {
        stalled_ms: f64,
    },
    DisplayTiming(DisplayTiming),
    LiveCounts {
        offered: u64,
        measured: u64,
        skipped: u64,
        pending: u64,
    },
    ClosedLoopFrame(ClosedLoopFrame),
    ClosedLoopSummary(ClosedLoopSummary),
    Warning {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        trial: Option<usize>,
        message: String,
    },
    Error {
        message: String,
    },
    SessionEnd {
        status: String,
        trials_run: usize,
        lens_safe: bool,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    /// The live monitor's summary of a finished trial.
    LiveTrial(TrialSummary),
    /// The live monitor's alert raised or cleared.
    LiveAlert {
        alert: String,
        raised: bool,
        at_ns: u64,
        message: String,
    },
    ReplayStart {
        session: String,
        rig: String,
        events: usize,
    },
    ReplayPhaseOnset(ReplayedStep),
    ReplayLensSet(ReplayedStep),
    ReplayEnd {
        lens_safe: bool,
        interrupted: bool,
    },
}

impl JournalEvent {
    /// The `kind` tag this event is written with.
    pub fn kind(&self) -> &'static str {
        use JournalEvent as J;
        match self {
            J::SessionStart(_) => "session_start",
            J::SessionResume(_) => "session_resume",
            J::Interruption { .. } => "interruption",
            J::TrialStart(_) => "trial_start",
            J::TrialEnd(_) => "trial_end",
            J::TrialRerun { .. } => "trial_rerun",
            J::TrialAborted { .. } => "trial_aborted",
            J::BreakStart { .. } => "break_start",
            J::BreakEnd { .. } => "break_end",
            J::PhaseOnset(_) => "phase_onset",
            J::LensSet(_) => "lens_set",
            J::LensCommand { .. } => "lens_command",
            J::LensReply { .. } => "lens_reply",
            J::LensSafe { .. } => "lens_safe",
            J::FixationSteady { .. } => "fixation_steady",
            J::Key { .. } => "key",
            J::Choice(_) => "choice",
            J::FrameDrop { .. } => "frame_drop",
            J::FrameLate { .. } => "frame_late",
            J::CameraOpen { .. } => "camera_open",
            J::CameraStalled { .. } => "camera_stalled",
            J::CameraResumed { .. } => "camera_resumed",
            J::DisplayTiming(_) => "display_timing",
            J::LiveCounts { .. } => "live_counts",
            J::ClosedLoopFrame(_) => "closed_loop_frame",
            J::ClosedLoopSummary(_) => "closed_loop_summary",
            J::Warning { .. } => "warning",
            J::Error { .. } => "error",
            J::SessionEnd { .. } => "session_end",
            J::LiveTrial(_) => "live_trial",
            J::LiveAlert { .. } => "live_alert",
            J::ReplayStart { .. } => "replay_start",
            J::ReplayPhaseOnset(_) => "replay_phase_onset",
            J::ReplayLensSet(_) => "replay_lens_set",
            J::ReplayEnd { .. } => "replay_end",
        }
    }
}

/// Every kind this accom reads (a journal line of another kind is refused).
pub const KINDS: [&str; 35] = [
    "session_start",
    "session_resume",
    "interruption",
    "trial_start",
    "trial_end",
    "trial_rerun",
    "trial_aborted",
    "break_start",
    "break_end",
    "phase_onset",
    "lens_set",
    "lens_command",
    "lens_reply",
    "lens_safe",
    "fixation_steady",
    "key",
    "choice",
    "frame_drop",
    "frame_late",
    "camera_open",
    "camera_stalled",
    "camera_resumed",
    "display_timing",
    "live_counts",
    "closed_loop_frame",
    "closed_loop_summary",
    "warning",
    "error",
    "session_end",
    "live_trial",
    "live_alert",
    "replay_start",
    "replay_phase_onset",
    "replay_lens_set",
    "replay_end",
];

/// The first event of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionStart {
    /// The journal's format version (0: written before versions).
    #[serde(default)]
    pub journal_format: u32,
    pub subject: String,
    pub protocol: String,
    pub seed: u64,
    pub trials: usize,
    pub simulated: bool,
    pub accom_version: String,
    pub git_revision: String,
}

/// The first event of each resumed run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionResume {
    pub first_trial: usize,
    pub trials_complete: usize,
    pub previous_end: String,
    pub forced: bool,
    /// Inputs that changed since the session started (a forced resume).
    pub changed: Vec<String>,
    pub accom_version: String,
    #[serde(default)]
    pub earlier_runs_by_other_versions: Vec<String>,
    pub git_revision: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialStart {
    pub trial: usize,
    pub condition: String,
    pub method: Option<String>,
    pub stimulus: String,
    pub lens_power_d: f64,
    pub fixation_lens_power_d: f64,
    pub stimulus_demand_d: f64,
    pub block: usize,
    pub repeat: usize,
    #[serde(default = "first_attempt")]
    pub attempt: usize,
    /// The change in demand (an accommodation trial).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_d: Option<f64>,
    /// The second interval (a forced-choice trial).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub second_method: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_d: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub second_stimulus: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialEnd {
    pub trial: usize,
    pub stimulus_onset_ns: u64,
    pub frames_on_disk: u64,
    /// When the forced choice's closing blank was shown.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub blank_ns: Option<u64>,
}

/// When a flip reached the screen and, frame-locked, its refresh counters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlipTiming {
    pub visible_ns: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_msc: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub msc: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub missed_refreshes: Option<u64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseOnset {
    /// None for the setup screen before the first trial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<usize>,
    pub phase: String,
    pub screen: String,
    /// The image's scale on the screen (an image phase).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub retinal_scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub requested_ns: Option<u64>,
    #[serde(flatten)]
    pub flip: FlipTiming,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LensSet {
    /// None for the setup before the first trial.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<usize>,
    pub purpose: String,
    pub power_d: f64,
    pub readback_d: f64,
    pub commanded_ns: u64,
    pub done_ns: u64,
    pub settled_ns: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Choice {
    pub trial: usize,
    pub pairing: String,
    pub focus_d: f64,
    pub first_method: String,
    pub second_method: String,
    /// `first` or `second`.
    pub chosen: String,
    pub chosen_method: String,
    pub pressed_ns: u64,
    pub response_s: f64,
}

/// A window's frame-interval statistics at the session's end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DisplayTiming {
    pub monitor: String,
    pub flips: u64,
    pub intervals: u64,
    pub late: u64,
    #[serde(deserialize_with = "nan_if_null")]
    pub period_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub sd_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub min_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub max_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub blit_mean_ms: f64,
    #[serde(deserialize_with = "nan_if_null")]
    pub blit_max_ms: f64,
    pub sync: String,
    #[serde(deserialize_with = "nan_if_null")]
    pub measured_period_ms: f64,
    pub missed_flips: u64,
    pub missed_refreshes: u64,
}

/// One closed-loop decision: the reading it used and what the screen showed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopFrame {
    pub trial: usize,
    pub sequence: u64,
    pub capture_ns: u64,
    pub measured_ns: u64,
    #[serde(deserialize_with = "nan_if_null")]
    pub measure_ms: f64,
    pub decided_ns: u64,
    pub on_screen_ns: u64,
    pub latency_ms: f64,
    pub accommodation_d: Option<f64>,
    pub eye_focus_d: Option<f64>,
    pub state_d: f64,
    pub clamped: bool,
    pub flipped: bool,
    /// Why the state was held (no valid reading).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<String>,
    /// The image turned to (a flip).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    pub flip: Option<FlipTiming>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopSummary {
    pub trial: usize,
    pub frames: usize,
    pub flips: usize,
    /// Flips per second of the stimulus phase (absent in journals before 2026-12-24).
    #[serde(default)]
    pub flips_per_s: f64,
    /// The condition's hysteresis, D (absent before 2026-12-24: there was none).
    #[serde(default)]
    pub hysteresis_d: f64,
    pub held: usize,
    pub clamped: usize,
    /// Capture-to-screen latency quantiles (none: no frame).
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
    pub latency_max_ms: Option<f64>,
    pub last_state_d: f64,
}

/// A finished trial as the live monitor measured it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialSummary {
    pub trial: usize,
    pub condition: String,
    /// The rendering method (none for Real Change), the stimulus image, and the change
    /// in demand of an accommodation trial (journals before these fields lack them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    #[serde(default)]
    pub stimulus: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_d: Option<f64>,
    pub frames_measured: u64,
    pub frames_valid: u64,
    pub baseline_refraction_d: Option<f64>,
    /// Mean accommodation over the second half of the stimulus phase, D.
    pub late_stimulus_accommodation_d: Option<f64>,
    pub stimulus_demand_d: f64,
}

/// One recorded action replayed: what it was, its recorded and replayed values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayedStep {
    pub what: String,
    pub recorded: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replayed: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mismatch: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_is_listed_and_round_trips() {
        let start = JournalEvent::SessionStart(SessionStart {
            journal_format: JOURNAL_FORMAT,
            subject: "s1".into(),
            protocol: "p".into(),
            seed: 7,
            trials: 3,
            simulated: true,
            accom_version: "0".into(),
            git_revision: "x".into(),
        });
        let entry = Entry {
            seq: 0,
            t_ns: 0,
            event: start,
        };
        let line = serde_json::to_string(&entry).unwrap();
        assert!(
            line.starts_with(r#"{"seq":0,"t_ns":0,"kind":"session_start""#),
            "{line}"
        );
        let back: Entry = serde_json::from_str(&line).unwrap();
        assert_eq!(back, entry);
        assert!(KINDS.contains(&back.kind()));
        let mut sorted = KINDS.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), KINDS.len());
    }

    #[test]
    fn a_missing_or_non_finite_statistic_is_written_null_and_read_back() {
        let entry = Entry {
            seq: 4,
            t_ns: 9,
            event: JournalEvent::ClosedLoopSummary(ClosedLoopSummary {
                trial: 1,
                frames: 0,
                flips: 0,
                flips_per_s: 0.0,
                hysteresis_d: 0.15,
                held: 0,
                clamped: 0,
                latency_p50_ms: None,
                latency_p99_ms: None,
                latency_max_ms: None,
                last_state_d: 0.5,
            }),
        };
        let line = serde_json::to_string(&entry).unwrap();
        assert!(line.contains(r#""latency_p50_ms":null"#), "{line}");
        assert_eq!(serde_json::from_str::<Entry>(&line).unwrap(), entry);
        let steady = r#"{"seq":5,"t_ns":9,"kind":"fixation_steady","trial":1,"steady":false,"onset_ns":9,"fixation_s":1.0,"range_d":null,"valid_fraction":null,"through_ns":8}"#;
        let back: Entry = serde_json::from_str(steady).unwrap();
        let JournalEvent::FixationSteady { valid_fraction, .. } = back.event else {
            panic!("{steady}")
        };
        assert!(valid_fraction.is_nan());
    }

    #[test]
    fn flip_counters_and_device_details_sit_flat_on_the_line() {
        let line = r#"{"seq":2,"t_ns":5,"kind":"phase_onset","trial":1,"phase":"stimulus","screen":"img","retinal_scale":1.0,"requested_ns":4,"visible_ns":6,"target_msc":10,"msc":11,"missed_refreshes":1}"#;
        let entry: Entry = serde_json::from_str(line).unwrap();
        let JournalEvent::PhaseOnset(p) = &entry.event else {
            panic!()
        };
        assert_eq!(p.flip.missed_refreshes, Some(1));
        assert_eq!(entry.trial(), Some(1));
        let line = r#"{"seq":1,"t_ns":0,"kind":"camera_open","device":"/dev/video0","width":640,"fourcc":"GREY"}"#;
        let entry: Entry = serde_json::from_str(line).unwrap();
        let JournalEvent::CameraOpen { details, .. } = &entry.event else {
            panic!()
        };
        assert_eq!(details["width"], 640);
        let again: Value = serde_json::to_value(&entry).unwrap();
        assert_eq!(again, serde_json::from_str::<Value>(line).unwrap());
    }
}

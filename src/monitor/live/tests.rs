//! Tests of `live`.

use super::*;
use crate::extract::calibration::Refraction;
use crate::extract::detect::Detection;
use crate::extract::ellipse::Ellipse;
use crate::extract::pupil::PupilFit;
use crate::extract::{Detail, Reason, Verdict};
use crate::hardware::camera::{GrayFrame, Pixels};

const MS: u64 = 1_000_000;

fn setup() -> MonitorSetup {
    MonitorSetup {
        fixation_d: 1.5,
        stimulus_s: 2.0,
        baseline_s: 0.5,
        lens_settle_ms: 25.0,
        calibrated_range_d: Some((-4.0, 2.0)),
        trace_s: MonitorSetup::TRACE_S,
        trials_total: 2,
        ..MonitorSetup::default()
    }
}

/// A measured frame with a pupil; `refraction_d` None is a frame without a ring.
fn frame(sequence: u64, t_ns: u64, refraction_d: Option<f64>) -> LiveMeasure {
    let circle = Ellipse {
        cx: 8.0,
        cy: 8.0,
        semi_major: 4.0,
        semi_minor: 4.0,
        angle_rad: 0.0,
    };
    let pupil = PupilFit {
        ellipse: circle,
        inlier_fraction: 1.0,
        lid: None,
        edge_width_px: None,
        pupil_level: 0.1,
        rim_level: 0.2,
        iris_level: 0.6,
        height_over_width: None,
    };
    let verdict = match refraction_d {
        Some(_) => Verdict::OK,
        None => Verdict::new(
            Reason::NoRing,
            Detail::NoRing(crate::extract::ring::RingFailure::NoRidge),
        ),
    };
    LiveMeasure {
        frame: Arc::new(Frame {
            sequence,
            t_ns,
            image: GrayFrame {
                width: 16,
                height: 16,
                pixels: Pixels::U8(vec![128; 256]),
            },
        }),
        record: FrameRecord {
            frame: sequence as usize,
            t_s: ns_to_s(t_ns),
            file: String::new(),
            detection: Some(Detection {
                pupil: Some(pupil),
                ring: None,
                combing: 0.0,
                candidate: None,
                pupil_failure: None,
                ring_failure: None,
            }),
            verdict,
            pupil_mm: Some(5.0),
            refraction: refraction_d.map(|m_d| Refraction {
                m_d,
                sphere_d: m_d,
                cylinder_d: 0.0,
                axis_deg: 0.0,
            }),
            refraction_se_d: None,
        },
        aspect: 1.0,
        latency: std::time::Duration::from_millis(2),
    }
}

fn event(t_ns: u64, event: JournalEvent) -> Entry {
    Entry {
        seq: 0,
        t_ns,
        event,
    }
}

fn trial_start(trial: usize, condition: &str, stimulus_demand_d: f64) -> JournalEvent {
    JournalEvent::TrialStart(crate::record::event::TrialStart {
        trial,
        condition: condition.into(),
        method: None,
        stimulus: "sharp".into(),
        lens_power_d: 1.5,
        fixation_lens_power_d: 1.5,
        stimulus_demand_d,
        block: 1,
        repeat: 1,
        attempt: 1,
        delta_d: Some(stimulus_demand_d - 1.5),
        second_method: None,
        focus_d: None,
        second_stimulus: None,
    })
}

fn onset(trial: usize, phase: &str, visible_ns: u64) -> JournalEvent {
    JournalEvent::PhaseOnset(PhaseOnset {
        trial: Some(trial),
        phase: phase.into(),
        screen: "sharp".into(),
        retinal_scale: None,
        requested_ns: Some(visible_ns),
        flip: crate::record::event::FlipTiming {
            visible_ns,
            target_msc: None,
            msc: None,
            missed_refreshes: None,
        },
    })
}

fn lens_set(power_d: f64, commanded_ns: u64, done_ns: u64) -> JournalEvent {
    JournalEvent::LensSet(LensSet {
        trial: Some(1),
        purpose: "stimulus".into(),
        power_d,
        readback_d: power_d,
        commanded_ns,
        done_ns,
        settled_ns: done_ns,
    })
}

fn trial_end(trial: usize) -> JournalEvent {
    JournalEvent::TrialEnd(crate::record::event::TrialEnd {
        trial,
        stimulus_onset_ns: 0,
        frames_on_disk: 0,
        blank_ns: None,
    })
}

#[test]
fn frames_get_their_phase_demand_and_accommodation_from_the_baseline() {
    let m = Monitor::with_setup(setup());
    m.session_event(&event(0, trial_start(1, "real-change", 2.5)));
    m.session_event(&event(0, onset(1, "fixation", 0)));
    m.session_event(&event(1000 * MS, onset(1, "stimulus", 1000 * MS)));
    m.session_event(&event(3000 * MS, onset(1, "blank", 3000 * MS)));
    // Refraction −1 D while fixating (the baseline), −2 D from 1.5 s: 1 D more
    // accommodation than at baseline, on the fixation plane's 1.5 D.
    for k in 0..100u64 {
        let t_ns = k * 33 * MS;
        let r = if t_ns < 1500 * MS { -1.0 } else { -2.0 };
        m.measured(frame(k, t_ns, Some(r)));
    }
    m.session_event(&event(3300 * MS, trial_end(1)));
    let state = m.state_json();
    let trace = state["trace"].as_array().unwrap();
    let at = |t_s: f64| {
        trace
            .iter()
            .find(|f| (f["t_s"].as_f64().unwrap() - t_s).abs() < 0.017)
            .unwrap()
    };
    assert_eq!(at(0.495)["phase"], "fixation");
    assert_eq!(at(0.495)["demand_d"], 1.5);
    assert_eq!(at(0.495)["accommodation_d"], 1.5);
    assert_eq!(at(1.254)["phase"], "stimulus");
    assert_eq!(at(1.254)["demand_d"], 2.5);
    assert_eq!(at(1.254)["condition"], "real-change");
    assert_eq!(at(2.508)["accommodation_d"], 2.5);
    assert_eq!(at(3.003)["phase"], "blank");
    assert_eq!(at(3.003)["demand_d"], 1.5);
    assert_eq!(state["live"]["valid"], 100);
    assert_eq!(state["latest"]["sequence"], 99);
    // The summary: the baseline and the stimulus phase's second half (2–3 s).
    let summary = &state["trials"][0];
    assert_eq!(summary["baseline_refraction_d"], -1.0);
    assert_eq!(summary["late_stimulus_accommodation_d"], 2.5);
    assert_eq!(summary["frames_measured"], 100);
    let journaled = m.take_journal_events(4000 * MS);
    assert_eq!(journaled.len(), 1);
    assert!(m.take_journal_events(4000 * MS).is_empty(), "taken once");
    // The PNG is the latest frame, drawn.
    let png = m.frame_png().unwrap();
    let decoded = image::load_from_memory(&png).unwrap();
    assert_eq!((decoded.width(), decoded.height()), (16, 16));
    // Every frame and event reached the stream, in order.
    let batch = m.events_after(0, 10_000);
    let frames = batch
        .events
        .iter()
        .filter(|e| e.text.contains("event: frame"))
        .count();
    assert_eq!((frames, batch.events.len()), (100, 105));
}

#[test]
fn the_second_trial_uses_the_first_baseline_until_its_own_onset() {
    let m = Monitor::with_setup(setup());
    for (trial, start) in [(1, 0u64), (2, 4000)] {
        m.session_event(&event(start * MS, trial_start(trial, "c", 1.5)));
        for (phase, at) in [("fixation", 0), ("stimulus", 1000), ("blank", 3000)] {
            let t_ns = (start + at) * MS;
            m.session_event(&event(t_ns, onset(trial, phase, t_ns)));
        }
    }
    m.measured(frame(0, 900 * MS, Some(-1.0)));
    m.measured(frame(1, 1100 * MS, Some(-1.0)));
    // Trial 2 fixates at −0.5 D: shown against trial 1's baseline until its onset.
    m.measured(frame(2, 4500 * MS, Some(-0.5)));
    m.measured(frame(3, 5100 * MS, Some(-0.5)));
    let trace = m.state_json()["trace"].clone();
    assert_eq!(trace[2]["accommodation_d"], 1.0);
    assert_eq!(trace[3]["accommodation_d"], 1.5);
}

#[test]
fn session_events_raise_and_clear_alerts() {
    let m = Monitor::with_setup(setup());
    let last_frame_ns = 3900 * MS;
    m.session_event(&event(
        5000 * MS,
        JournalEvent::CameraStalled { last_frame_ns },
    ));
    let state = m.state_json();
    assert_eq!(state["alerts"]["active"][0]["kind"], "camera_stalled");
    let since_s = state["alerts"]["active"][0]["since_s"].as_f64().unwrap();
    assert!((since_s - 3.9).abs() < 1e-9, "{since_s}");
    let stalled_ms = 2100.0;
    m.session_event(&event(
        6000 * MS,
        JournalEvent::CameraResumed { stalled_ms },
    ));
    let late = lens_set(2.0, 7000 * MS, 7040 * MS);
    m.session_event(&event(7000 * MS, late));
    let on_time = lens_set(2.0, 8000 * MS, 8010 * MS);
    m.session_event(&event(8000 * MS, on_time));
    let state = m.state_json();
    assert!(state["alerts"]["active"].as_array().unwrap().is_empty());
    let recent: Vec<(String, bool)> = state["alerts"]["recent"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["kind"].as_str().unwrap().to_string(),
                a["raised"].as_bool().unwrap(),
            )
        })
        .collect();
    let expect = [
        ("camera_stalled", true),
        ("camera_stalled", false),
        ("late_lens", true),
    ];
    assert_eq!(recent, expect.map(|(k, r)| (k.to_string(), r)));
    let journaled = m.take_journal_events(9000 * MS);
    assert_eq!(journaled.len(), 3);
    // Frames without a ring for over a second are no eye-lost alert: the pupil is seen.
    for k in 0..60u64 {
        m.measured(frame(k, (10_000 + 33 * k) * MS, None));
    }
    assert!(
        m.state_json()["alerts"]["active"]
            .as_array()
            .unwrap()
            .is_empty()
    );
}

//! Tests of `export`.

use super::*;
use crate::analysis::traces::{FrameSample, TrialTrace};
use crate::record::protocol::Timing;
use crate::record::schedule::Trial;

fn trial(delta_d: f64) -> Trial {
    Trial {
        trial: 1,
        condition: "real-change".into(),
        method: None,
        delta_d,
        stimulus: "fixation".into(),
        lens_power_d: 7.0,
        stimulus_demand_d: 2.5,
        fixation_lens_power_d: 8.0,
        block: 1,
        repeat: 1,
        break_after: false,
        comparison: None,
        fixation_scene: None,
    }
}

const TIMING: Timing = Timing {
    fixation_s: 1.0,
    stimulus_s: 3.0,
    blank_s: 1.0,
    pair: None,
    steady: None,
};

/// Frames at 30 Hz of an eye at −0.5 D that accommodates `step` D at `onset + 0.4`.
fn frames(onset_s: f64, step: f64) -> Vec<FrameSample> {
    (0..300)
        .map(|k| {
            let t_s = k as f64 / 30.0;
            let responded = t_s >= onset_s + 0.4 && t_s < onset_s + 3.0;
            FrameSample {
                t_s,
                pupil_mm: Some(5.0),
                refraction_d: Some(-0.5 - if responded { step } else { 0.0 }),
                valid: k % 10 != 3,
            }
        })
        .collect()
}

#[test]
fn a_nearer_stimulus_gives_a_positive_response_of_known_size() {
    let t = trace_trial(
        &trial(1.0),
        2.0,
        &frames(2.0, 0.8),
        &TIMING,
        &ExportOptions::default(),
    );
    assert!((t.baseline_d.unwrap() + 0.5).abs() < 1e-12);
    // The window 0.5–3 s lies inside the response (which starts at 0.4 s).
    assert!(
        (t.response_d.unwrap() - 0.8).abs() < 1e-9,
        "{:?}",
        t.response_d
    );
    assert!((t.gain.unwrap() - 0.8).abs() < 1e-9);
    assert!(
        (t.valid_fraction - 0.9).abs() < 0.02,
        "{}",
        t.valid_fraction
    );
    assert!((t.samples[0].t_s + 1.0).abs() < 1.0 / 30.0);
    assert!(
        t.samples
            .iter()
            .filter(|s| !s.valid)
            .all(|s| s.accommodation_d.is_none())
    );
    // A farther stimulus that relaxes accommodation gives a negative response.
    let far = trace_trial(
        &trial(-1.0),
        2.0,
        &frames(2.0, -0.8),
        &TIMING,
        &ExportOptions::default(),
    );
    assert!((far.response_d.unwrap() + 0.8).abs() < 1e-9);
    assert!((far.gain.unwrap() - 0.8).abs() < 1e-9);
}

#[test]
fn no_valid_baseline_leaves_the_trial_without_a_response() {
    let mut f = frames(2.0, 0.8);
    for s in f.iter_mut().filter(|s| s.t_s >= 1.5 && s.t_s < 2.0) {
        s.valid = false;
    }
    let t = trace_trial(&trial(1.0), 2.0, &f, &TIMING, &ExportOptions::default());
    assert_eq!(t.baseline_d, None);
    assert_eq!(t.response_d, None);
    assert_eq!(t.valid_fraction, 0.0);
}

#[test]
fn the_median_trace_of_known_trials_has_known_values() {
    let options = ExportOptions::default();
    let trials: Vec<TrialTrace> = [0.6, 0.8, 1.0]
        .iter()
        .map(|&step| trace_trial(&trial(1.0), 2.0, &frames(2.0, step), &TIMING, &options))
        .collect();
    let session = SessionTraces {
        subject: "s".into(),
        session: "x".into(),
        protocol: "p".into(),
        timing: TIMING,
        fps: 30.0,
        trials,
        pixel_arcmin: BTreeMap::new(),
        problems: Vec::new(),
    };
    let cells = summarize(&[session], &options);
    assert_eq!(cells.len(), 1);
    let c = &cells[0];
    assert_eq!(c.trials, 3);
    assert!((c.mean_response_d.unwrap() - 0.8).abs() < 1e-9);
    assert!((c.sd_response_d.unwrap() - 0.2).abs() < 1e-9);
    assert!((c.median_response_d.unwrap() - 0.8).abs() < 1e-9);
    // Mid-response the median across trials is the middle trial, the MAD 0.2.
    let k = c
        .times_s
        .iter()
        .position(|t| (*t - 1.5).abs() < 1e-9)
        .unwrap();
    assert!((c.median_d[k].unwrap() - 0.8).abs() < 1e-9);
    assert!((c.mad_d[k].unwrap() - 0.2).abs() < 1e-9);
    // Before onset the median is the baseline's zero.
    assert!(c.median_d[5].unwrap().abs() < 1e-9);
    assert_eq!(c.times_s.len(), 150);
}

#[test]
fn the_running_median_is_the_odd_window_closest_to_its_duration() {
    assert_eq!(
        smoothing_frames(0.5, 30.0),
        15,
        "the study's 500 ms at 30 Hz"
    );
    assert_eq!(
        smoothing_frames(0.5, 60.0),
        29,
        "30 frames: the shorter of 29 and 31"
    );
    assert_eq!(smoothing_frames(0.5, 25.0), 13, "12.5 frames");
    assert_eq!(smoothing_frames(0.0, 30.0), 1, "no smoothing");
    assert_eq!(smoothing_frames(0.1, 30.0), 3);
}

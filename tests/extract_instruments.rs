//! Extraction on instruments it was not written for: simulated instruments drawn from the
//! appearance family (calibrated on their own trial-lens recordings, then used on another
//! subject), and the independent generator's samples in `tests/data/autorefractor-samples`
//! (scored against their `truth.csv`), both through the library and through the CLI as a
//! lab would run it.

use std::path::{Path, PathBuf};
use std::process::Command;

use accom::simulation::evaluate::{Accuracy, SessionKind, trial_instrument};

const ACCOM: &str = env!("CARGO_BIN_EXE_accom");

fn samples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/autorefractor-samples")
}

/// Seeds 0..40 were looked at while the detector was developed; these were not.
const HELD_OUT_SEEDS: std::ops::Range<u64> = 100..122;

/// Frames per session: 6 s, with about four saccades and a few lid droops in a hard one.
const SESSION_FRAMES: usize = 180;

#[test]
fn unseen_simulated_instruments_meet_the_accuracy_goals_after_calibration() {
    // Two instruments at a time (each trial renders and extracts in parallel, too, but
    // calibration has serial stretches).
    let next = std::sync::atomic::AtomicU64::new(HELD_OUT_SEEDS.start);
    let mut all: Vec<(u64, String, Accuracy)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let seed = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if seed >= HELD_OUT_SEEDS.end {
                            return mine;
                        }
                        let trial = trial_instrument(
                            seed,
                            SESSION_FRAMES,
                            &[SessionKind::Usual, SessionKind::Hard],
                            &mut |_| {},
                        )
                        .unwrap_or_else(|e| panic!("instrument {seed} did not calibrate: {e}"));
                        for s in trial.sessions {
                            mine.push((
                                seed,
                                format!("{}, {}", s.kind.as_str(), trial.instrument.describe()),
                                s.accuracy,
                            ));
                        }
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    all.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    assert!(all.len() >= 40);
    for kind in [SessionKind::Usual, SessionKind::Hard] {
        let these: Vec<&(u64, String, Accuracy)> = all
            .iter()
            .filter(|(_, what, _)| what.starts_with(kind.as_str()))
            .collect();
        assert!(these.len() >= 20);
        let n = these.len() as f64;
        let rms = |f: fn(&Accuracy) -> f64| {
            (these.iter().map(|(_, _, a)| f(a).powi(2)).sum::<f64>() / n).sqrt()
        };
        let sum = |f: fn(&Accuracy) -> usize| these.iter().map(|(_, _, a)| f(a)).sum::<usize>();
        for (seed, what, a) in &these {
            let label = format!("instrument {seed} ({what}): {a:?}");
            // Instrument 118's ghost ring lies a ring's width outside the ring near 0 D,
            // which biases its calibration (0.045 D) and its hard session (0.10 D);
            // docs/extraction.md lists it.
            assert!(a.refraction_rms_d <= 0.12, "{label}");
            assert!(a.pupil_rms_mm <= 0.15, "{label}");
            // The worst clips (a faint ring in a hard session rejected as imprecise) lose
            // up to a tenth; docs/extraction.md lists them.
            assert!(a.good_rejected_fraction <= 0.12, "{label}");
            // A saccade that ends early in a frame's exposure, or starts as the clip's last
            // field is drawn, can move the drawn eye less than the rule's 0.02 mm
            // (held-out 116's usual session: its last frame).
            assert!(a.saccade_kept <= 1, "{label}");
            assert!(a.kept * 2 >= a.frames, "{label}");
        }
        // Over the family: the goals.
        let label = format!("{} sessions: {these:?}", kind.as_str());
        assert!(rms(|a| a.refraction_rms_d) <= 0.05, "{label}");
        assert!(rms(|a| a.pupil_rms_mm) <= 0.05, "{label}");
        let good_rejected: f64 = these
            .iter()
            .map(|(_, _, a)| a.good_rejected_fraction * a.good_frames as f64)
            .sum();
        assert!(
            good_rejected <= 0.02 * sum(|a| a.good_frames) as f64,
            "{label}"
        );
        assert!(
            sum(|a| a.blink_kept) * 50 <= sum(|a| a.blink_frames),
            "{label}"
        );
        assert!(
            sum(|a| a.saccade_kept) * 50 <= sum(|a| a.saccade_frames),
            "{label}"
        );
    }
}

#[derive(serde::Deserialize)]
struct SampleTruth {
    frame: usize,
    pupil_mm: f64,
    #[serde(rename = "sphere_D")]
    sphere_d: f64,
    #[serde(rename = "cyl_D")]
    cyl_d: f64,
    blink: u8,
    saccade: u8,
}

#[derive(serde::Deserialize)]
struct Extracted {
    frame: usize,
    valid: u8,
    reason: String,
    pupil_mm: Option<f64>,
    refraction_d: Option<f64>,
    pupil_diameter_px: Option<f64>,
    ring_major_px: Option<f64>,
    ring_minor_px: Option<f64>,
}

fn read_csv<T: serde::de::DeserializeOwned>(path: &Path) -> Vec<T> {
    csv::Reader::from_path(path)
        .unwrap()
        .deserialize()
        .map(|r| r.unwrap())
        .collect()
}

/// What the samples' truth says of an extraction.
#[derive(Debug, Default)]
struct Score {
    refraction_rms_d: f64,
    pupil_rms_mm: f64,
    good: usize,
    good_rejected: usize,
    blinks: usize,
    blinks_kept: usize,
    saccades: usize,
    saccades_kept: usize,
}

/// Scored as the samples' README says: good frames are those with no blink and no saccade,
/// and a frame next to a blink or a saccade counts neither way.
fn score(extracted: &[Extracted], truth: &[SampleTruth]) -> Score {
    let mut s = Score::default();
    let (mut refraction, mut pupil) = (Vec::new(), Vec::new());
    let eventful = |t: &SampleTruth| t.blink == 1 || t.saccade == 1;
    for (i, t) in truth.iter().enumerate() {
        let e = extracted.iter().find(|e| e.frame == t.frame).unwrap();
        let kept = e.valid == 1;
        let beside = (i > 0 && eventful(&truth[i - 1])) || truth.get(i + 1).is_some_and(eventful);
        let good = !eventful(t) && !beside;
        s.good += usize::from(good);
        s.good_rejected += usize::from(good && !kept);
        s.blinks += usize::from(t.blink == 1);
        s.blinks_kept += usize::from(t.blink == 1 && kept);
        s.saccades += usize::from(t.saccade == 1);
        s.saccades_kept += usize::from(t.saccade == 1 && kept);
        if kept && !eventful(t) {
            if let Some(m) = e.refraction_d {
                refraction.push(m - (t.sphere_d + t.cyl_d / 2.0));
            }
            if let Some(p) = e.pupil_mm {
                pupil.push(p - t.pupil_mm);
            }
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
    s.refraction_rms_d = rms(&refraction);
    s.pupil_rms_mm = rms(&pupil);
    s
}

fn accom(args: &[&std::ffi::OsStr]) -> std::process::Output {
    let out = Command::new(ACCOM).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "accom {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn independent_generator_samples_calibrate_and_extract_within_the_goals() {
    let dir = tempfile::tempdir().unwrap();
    let s = samples();
    let (sc, report) = calibrate_and_extract(dir.path(), "cal611", "S611");
    let cal = dir.path().join("cal611.toml");
    let calibration = accom::extract::calibration::Calibration::load(&cal).unwrap();
    assert!(calibration.instrument.is_some());
    let written: toml::Table = std::fs::read_to_string(&cal).unwrap().parse().unwrap();
    let ring_rms_d = written["fit"]["ring_rms_d"].as_float().unwrap();
    assert!(ring_rms_d <= 0.05, "{ring_rms_d}");

    // Another subject on the same instrument.
    assert!(sc.refraction_rms_d <= 0.05, "{sc:?}");
    assert!(sc.pupil_rms_mm <= 0.05, "{sc:?}");
    assert!(sc.good >= 50 && sc.good_rejected * 20 <= sc.good, "{sc:?}");
    assert!(report.contains("ok"));

    // The calibration recording itself, as extraction sees it: its blinks and its saccade
    // (a lens change between the two fields of one frame) are rejected.
    let cal_csv = dir.path().join("cal611.csv");
    accom(&[
        "extract".as_ref(),
        "--frames".as_ref(),
        s.join("cal611/frames").as_os_str(),
        "--calibration".as_ref(),
        cal.as_os_str(),
        "--out".as_ref(),
        cal_csv.as_os_str(),
    ]);
    let sc = score(&read_csv(&cal_csv), &read_csv(&s.join("cal611/truth.csv")));
    assert!(sc.blinks >= 8 && sc.blinks_kept == 0, "{sc:?}");
    assert!(sc.saccades >= 1 && sc.saccades_kept == 0, "{sc:?}");
    assert!(sc.refraction_rms_d <= 0.10, "{sc:?}");
}

/// `accom calibrate` on `cal`, then `accom extract --explain` on `session`; the score.
fn calibrate_and_extract(dir: &Path, cal: &str, session: &str) -> (Score, String) {
    let s = samples();
    let calibration = dir.join(format!("{cal}.toml"));
    accom(&[
        "calibrate".as_ref(),
        "--frames".as_ref(),
        s.join(cal).join("frames").as_os_str(),
        "--truth".as_ref(),
        s.join(cal).join("TRUTH.csv").as_os_str(),
        "--fps".as_ref(),
        "30".as_ref(),
        "--out".as_ref(),
        calibration.as_os_str(),
    ]);
    let frames_csv = dir.join(format!("{session}.csv"));
    let report = dir.join(format!("{session}-explain"));
    accom(&[
        "extract".as_ref(),
        "--frames".as_ref(),
        s.join(session).join("frames").as_os_str(),
        "--calibration".as_ref(),
        calibration.as_os_str(),
        "--out".as_ref(),
        frames_csv.as_os_str(),
        "--explain".as_ref(),
        report.as_os_str(),
    ]);
    let sc = score(
        &read_csv(&frames_csv),
        &read_csv(&s.join(session).join("truth.csv")),
    );
    (
        sc,
        std::fs::read_to_string(report.join("report.md")).unwrap(),
    )
}

/// Two more instruments' hard sessions (lid droops over the ring, lashes, a dim, blurred,
/// noisy ring, saccades), each after calibrating on its own trial-lens recording: the
/// good frames kept, every saccade frame rejected.
#[test]
fn hard_sessions_of_two_more_instruments_keep_their_good_frames_and_reject_saccades() {
    let dir = tempfile::tempdir().unwrap();
    for (cal, session) in [("cal613", "S613h"), ("cal614", "S614h")] {
        let (sc, report) = calibrate_and_extract(dir.path(), cal, session);
        let label = format!("{session}: {sc:?}\n{report}");
        assert!(sc.good >= 60, "{label}");
        assert!(sc.good_rejected * 20 <= sc.good, "{label}");
        assert!(sc.saccades >= 3 && sc.saccades_kept == 0, "{label}");
        assert!(sc.blinks_kept * 50 <= sc.blinks, "{label}");
        assert!(sc.refraction_rms_d <= 0.07, "{label}");
        assert!(sc.pupil_rms_mm <= 0.08, "{label}");
    }
}

#[test]
fn ntsc_sample_without_calibration_finds_every_pupil_and_a_ring_that_follows_refraction() {
    let dir = tempfile::tempdir().unwrap();
    let s = samples();
    let frames_csv = dir.path().join("S612.csv");
    accom(&[
        "extract".as_ref(),
        "--frames".as_ref(),
        s.join("S612/frames").as_os_str(),
        "--fps".as_ref(),
        "30".as_ref(),
        "--out".as_ref(),
        frames_csv.as_os_str(),
    ]);
    let extracted: Vec<Extracted> = read_csv(&frames_csv);
    let truth: Vec<SampleTruth> = read_csv(&s.join("S612/truth.csv"));
    let good: Vec<(&Extracted, &SampleTruth)> = extracted
        .iter()
        .zip(&truth)
        .filter(|(_, t)| t.blink == 0 && t.saccade == 0)
        .collect();
    assert!(good.len() >= 30);
    assert!(
        good.iter().all(|(e, _)| e.valid == 1),
        "{:?}",
        extracted.iter().map(|e| &e.reason).collect::<Vec<_>>()
    );
    // Uncalibrated, the sizes are in pixels; they must still track the truth: the pupil
    // in proportion, the ring diameter linearly in refraction.
    let xy: Vec<(f64, f64)> = good
        .iter()
        .map(|(e, t)| {
            let ring = 0.5 * (e.ring_major_px.unwrap() + e.ring_minor_px.unwrap());
            (t.sphere_d + t.cyl_d / 2.0, ring)
        })
        .collect();
    let corr = correlation(&xy);
    let spread = xy.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max)
        - xy.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    assert!(
        spread < 0.3 || corr.abs() > 0.95,
        "ring vs refraction r = {corr}"
    );
    let ratios: Vec<f64> = good
        .iter()
        .map(|(e, t)| e.pupil_diameter_px.unwrap() / t.pupil_mm)
        .collect();
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!(
        ratios.iter().all(|r| (r / mean - 1.0).abs() < 0.02),
        "pupil px/mm {ratios:?}"
    );
}

fn correlation(xy: &[(f64, f64)]) -> f64 {
    let n = xy.len() as f64;
    let (mx, my) = (
        xy.iter().map(|p| p.0).sum::<f64>() / n,
        xy.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let syy: f64 = xy.iter().map(|p| (p.1 - my).powi(2)).sum();
    sxy / (sxx * syy).sqrt()
}

/// A clip of another size than its calibration, frames of mixed sizes, a clip with no
/// pupil at all and a clip from another instrument: each gets a message that says so,
/// never a silent "blink" for every frame.
#[test]
fn bad_input_is_named_not_measured_as_blinks() {
    let dir = tempfile::tempdir().unwrap();
    let sim_cal =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-autorefractor-calibration.toml");
    let run = |args: &[&std::ffi::OsStr]| Command::new(ACCOM).args(args).output().unwrap();
    let sim_frames = |out: &Path, ntsc: bool| {
        let mut args: Vec<&std::ffi::OsStr> = vec![
            "sim-frames".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
            "--frames".as_ref(),
            "4".as_ref(),
        ];
        if ntsc {
            args.push("--ntsc".as_ref());
        }
        assert!(run(&args).status.success());
    };
    let extract = |frames: &Path| {
        let out = run(&[
            "extract".as_ref(),
            "--frames".as_ref(),
            frames.as_os_str(),
            "--calibration".as_ref(),
            sim_cal.as_os_str(),
            "--fps".as_ref(),
            "30".as_ref(),
            "--out".as_ref(),
            dir.path().join("out.csv").as_os_str(),
        ]);
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };

    let ntsc = dir.path().join("ntsc");
    sim_frames(&ntsc, true);
    let (code, text) = extract(&ntsc);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("720×480") && text.contains("calibrated on 640×480"),
        "{text}"
    );

    let mixed = dir.path().join("mixed");
    sim_frames(&mixed, false);
    std::fs::copy(
        ntsc.join("frame_000001.png"),
        mixed.join("frame_000009.png"),
    )
    .unwrap();
    let (code, text) = extract(&mixed);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("frame_000009.png") && text.contains("another size"),
        "{text}"
    );

    // Grey noise: no eye at all.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let mut state = 7u32;
    for i in 0..6 {
        let pixels: Vec<u8> = (0..640 * 480)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                110 + (state >> 28) as u8
            })
            .collect();
        let frame = accom::hardware::camera::GrayFrame {
            width: 640,
            height: 480,
            pixels: accom::hardware::camera::Pixels::U8(pixels),
        };
        let png = accom::hardware::camera::recorder::encode_png(
            &frame,
            accom::hardware::camera::recorder::FrameCompression::Fast,
        )
        .unwrap();
        std::fs::write(empty.join(format!("frame_{i:06}.png")), png).unwrap();
    }
    let (code, text) = extract(&empty);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.contains("no pupil in any of the 6 frames"), "{text}");

    // Another instrument's video with this calibration: measured, with what differs.
    let (code, text) = extract(&samples().join("S611/frames"));
    assert_eq!(code, Some(0), "{text}");
    assert!(
        text.contains("field stop") && text.contains("overlay"),
        "{text}"
    );
}

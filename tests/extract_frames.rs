//! The extractor on rendered frames with known truth, its verdicts on blinks, lids and
//! saccades, accuracy on a calibrated clip, and bad input (corrupt files, bad
//! calibration, missing ffmpeg).

mod common;
use common::csv_fields;
use std::path::Path;
use std::process::Command;

use accom::extract::Reason;
use accom::extract::calibrate::calibrate;
use accom::extract::calibration::Calibration;
use accom::extract::detect::detect;
use accom::extract::pipeline::{ExtractOptions, extract_frames, single_frame_verdict};
use accom::extract::view::FrameView;
use accom::hardware::camera::GrayFrame;
use accom::hardware::camera::recorder::{FrameCompression, encode_png};
use accom::hardware::sim::{Appearance, AutorefractorSim, EyeState, Instrument};
use accom::simulation::evaluate::{calibration_truth, clip_truth, evaluate};
use accom::simulation::eye_clip::{ClipOptions, RefractionProgram, script_clip};

const ACCOM: &str = env!("CARGO_BIN_EXE_accom");

fn verdict(sim: &AutorefractorSim, eye: &EyeState) -> Reason {
    let frame = sim.render(eye, 5);
    let opts = ExtractOptions::default();
    let d = detect(
        &FrameView::new(&frame, sim.instrument.pixel_aspect, None),
        &opts.detector,
    );
    single_frame_verdict(&d, &opts).reason
}

#[test]
fn pupil_and_ring_match_the_rendered_truth_in_square_and_ntsc_pixels() {
    for (instrument, seeds) in [(Instrument::vga(), 0..4u64), (Instrument::ntsc(), 10..13)] {
        for seed in seeds {
            let sim = AutorefractorSim::new(instrument.clone(), Appearance::nominal(seed));
            let eye = EyeState {
                pupil_mm: 4.0 + 0.5 * seed as f64 % 3.0,
                sphere_d: -1.0,
                cylinder_d: -0.75,
                axis_deg: 30.0,
                ..EyeState::steady(0.0)
            };
            let truth = sim.truth(&eye);
            let frame = sim.render(&eye, seed);
            let d = detect(
                &FrameView::new(&frame, instrument.pixel_aspect, None),
                &ExtractOptions::default().detector,
            );
            let pupil = d.pupil.expect("pupil found").ellipse;
            let ring = d.ring.expect("ring found").ellipse;
            let label = format!("{}x{} seed {seed}", instrument.width, instrument.height);
            assert!(
                (pupil.mean_diameter() - truth.pupil_diameter_px).abs() < 1.0,
                "{label}: pupil {pupil:?} vs {truth:?}"
            );
            assert!(
                (pupil.cx - truth.pupil_x_px).abs() < 1.0
                    && (pupil.cy - truth.pupil_y_px).abs() < 1.0,
                "{label}"
            );
            let ring_mean = (truth.ring_axis_diameter_px + truth.ring_cross_diameter_px) / 2.0;
            // 0.25 px of ring diameter is 0.05 D at 5 px/D.
            assert!(
                (ring.mean_diameter() - ring_mean).abs() < 0.25,
                "{label}: ring {ring:?} vs {truth:?}"
            );
            assert!(
                (ring.cx - truth.ring_x_px).abs() < 0.3 && (ring.cy - truth.ring_y_px).abs() < 0.3,
                "{label}"
            );
            // Astigmatism: the axis meridian has the larger ring (minus cylinder, slope > 0).
            let cal = Calibration {
                ring_intercept_px: instrument.ring_intercept_px,
                ring_slope_px_per_d: instrument.ring_slope_px_per_d,
                px_per_mm: instrument.px_per_mm,
                pixel_aspect: None,
                capture: None,
                instrument: None,
                calibrated_range_d: None,
            };
            let r = cal.refraction(&ring);
            assert!((r.cylinder_d + 0.75).abs() < 0.15, "{label}: {r:?}");
            let axis_error = ((r.axis_deg - 30.0 + 90.0).rem_euclid(180.0) - 90.0).abs();
            assert!(axis_error < 8.0, "{label}: {r:?}");
        }
    }
}

#[test]
fn closed_lid_is_a_blink_and_a_lid_over_the_ring_is_a_lid() {
    for seed in 0..3 {
        let a = Appearance::nominal(seed);
        let sim = AutorefractorSim::new(Instrument::vga(), a.clone());
        let closed = EyeState {
            lid_closure: 1.0,
            ..EyeState::steady(-0.5)
        };
        assert_eq!(verdict(&sim, &closed), Reason::Blink, "seed {seed}");
        // Lid margin 0.3 mm below the pupil centre: it cuts the ring.
        let closure = (0.3 + a.upper_lid_mm) / (a.upper_lid_mm + a.lower_lid_mm);
        let half = EyeState {
            lid_closure: closure,
            ..EyeState::steady(-0.5)
        };
        let r = verdict(&sim, &half);
        assert!(
            matches!(
                r,
                Reason::Lid | Reason::Blink | Reason::PoorFit | Reason::NoRing
            ),
            "seed {seed}: {r:?}"
        );
        assert_eq!(
            verdict(&sim, &EyeState::steady(-0.5)),
            Reason::Ok,
            "seed {seed}"
        );
    }
}

#[test]
fn the_eye_moving_between_the_fields_is_a_saccade_and_only_that_frame() {
    for seed in 0..3 {
        let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(seed));
        let still = EyeState::steady(-0.5);
        let moving = EyeState {
            field_shift_x_mm: 0.2,
            field_shift_y_mm: 0.05,
            ..still
        };
        // The eye was moving during frame 6 only: its second field shows the new place,
        // and so do the frames after it.
        let after = EyeState {
            gaze_x_mm: 0.3,
            gaze_y_mm: 0.075,
            ..still
        };
        let frames: Vec<(f64, GrayFrame)> = (0..12)
            .map(|i| {
                let eye = match i {
                    0..6 => still,
                    6 => moving,
                    _ => after,
                };
                (i as f64 / 30.0, sim.render(&eye, i))
            })
            .collect();
        let records = extract_frames(&frames, &ExtractOptions::default());
        let reasons: Vec<(Reason, &str)> = records
            .iter()
            .map(|r| (r.reason(), r.verdict.detail.code()))
            .collect();
        assert_eq!(
            reasons[6],
            (Reason::Saccade, "eye_moved_between_fields"),
            "seed {seed}: {reasons:?}"
        );
        // Its neighbours may go either way (a move to or from them); the rest are kept.
        for (i, r) in reasons.iter().enumerate() {
            if ![5, 6, 7].contains(&i) {
                assert_eq!(r.0, Reason::Ok, "seed {seed} frame {i}: {reasons:?}");
            }
        }
    }
}

fn render(
    sim: &AutorefractorSim,
    clip: &[accom::simulation::eye_clip::ClipFrame],
) -> Vec<(f64, GrayFrame)> {
    clip.iter()
        .enumerate()
        .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
        .collect()
}

#[test]
fn calibrated_clip_meets_the_accuracy_goals() {
    for seed in [2u64, 5] {
        let appearance = Appearance::nominal(seed);
        let instrument = Instrument {
            px_per_mm: 35.0,
            ring_intercept_px: 58.0,
            ring_slope_px_per_d: 4.5,
            ..Instrument::vga()
        };
        let sim = AutorefractorSim::new(instrument, appearance.clone());
        let levels_d = vec![-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0];
        let program = RefractionProgram::TrialLenses {
            levels_d,
            seconds_per_level: 0.5,
        };
        let cal_clip = script_clip(
            &ClipOptions {
                frames: 105,
                program,
                ..ClipOptions::trial_lenses(seed)
            },
            &appearance,
        );
        let fit = calibrate(
            &render(&sim, &cal_clip),
            &calibration_truth(&cal_clip),
            None,
            Some(30.0),
        )
        .unwrap()
        .fit;
        assert!(
            (fit.calibration.ring_slope_px_per_d - 4.5).abs() < 0.05,
            "{fit:?}"
        );
        assert!((fit.calibration.px_per_mm - 35.0).abs() < 0.3, "{fit:?}");
        assert!(fit.warnings.is_empty(), "{:?}", fit.warnings);

        let clip = script_clip(&ClipOptions::accommodation(450, seed + 100), &appearance);
        let options = ExtractOptions::calibrated(fit.calibration);
        let records = extract_frames(&render(&sim, &clip), &options);
        let truth = clip_truth(&clip);
        let acc = evaluate(&records, &truth);
        assert!(
            acc.blink_frames > 0,
            "the clip should contain blinks: {acc:?}"
        );
        assert!(acc.refraction_rms_d <= 0.05, "{acc:?}");
        assert!(acc.pupil_rms_mm <= 0.05, "{acc:?}");
        assert!(acc.blink_rejected_fraction >= 0.99, "{acc:?}");
        assert!(acc.good_rejected_fraction <= 0.03, "{acc:?}");
    }
}

fn write_frames(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(4));
    for i in 0..n {
        let png = encode_png(
            &sim.render(&EyeState::steady(-1.0), i as u64),
            FrameCompression::Fast,
        )
        .unwrap();
        std::fs::write(dir.join(format!("f{i:03}.png")), png).unwrap();
    }
}

#[test]
fn corrupt_empty_and_truncated_files_are_named_and_the_rest_is_measured() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("frames");
    write_frames(&dir, 6);
    std::fs::write(dir.join("f001.png"), b"").unwrap();
    let good = std::fs::read(dir.join("f002.png")).unwrap();
    std::fs::write(dir.join("f003.png"), &good[..good.len() / 3]).unwrap();
    std::fs::write(dir.join("f004.png"), b"not an image at all").unwrap();
    let out = tmp.path().join("FRAMES.csv");
    let run = Command::new(ACCOM)
        .args(["extract", "--frames"])
        .arg(&dir)
        .args(["--fps", "30", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    for name in ["f001.png", "f003.png", "f004.png"] {
        assert!(stderr.contains(name), "{name} not named in: {stderr}");
    }
    let csv = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<Vec<String>> = csv.lines().skip(1).map(csv_fields).collect();
    assert_eq!(rows.len(), 6);
    assert!(csv.starts_with("frame,t_s,pupil_mm,refraction_d,valid,"));
    for (i, row) in rows.iter().enumerate() {
        let bad = [1, 3, 4].contains(&i);
        assert_eq!(
            row[5],
            if bad { "unreadable" } else { "ok" },
            "row {i}: {row:?}"
        );
        assert_eq!(row[1], format!("{:.6}", i as f64 / 30.0));
    }
}

#[test]
fn bad_calibration_files_name_file_line_and_field() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("cal.toml");
    let cases = [
        (
            "[ring]\nintercept_px = 60.0\nslope_px_per_d = 0.0\n[pupil]\npx_per_mm = 38.0\n",
            "slope_px_per_d",
            3,
        ),
        (
            "[ring]\nintercept_px = 60.0\nslope_px_per_d = 5.0\n[pupil]\npx_per_mm = -3.0\n",
            "pupil.px_per_mm",
            5,
        ),
        (
            "[ring]\nintercept_px = 60.0\nslope_px_per_d = 5.0\nbogus = 1\n[pupil]\npx_per_mm = 38.0\n",
            "bogus",
            4,
        ),
    ];
    for (text, field, line) in cases {
        std::fs::write(&path, text).unwrap();
        let err = Calibration::load(&path).unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
        assert!(
            err.contains(&format!(":{line}")) || err.contains(&format!("line {line}")),
            "{err}"
        );
    }
    let run = Command::new(ACCOM)
        .args([
            "extract",
            "--frames",
            "/nonexistent",
            "--out",
            "/tmp/x.csv",
            "--calibration",
        ])
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(2));
}

#[test]
fn video_through_ffmpeg_and_a_clear_error_without_it() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(6));
    let mut raw = Vec::new();
    for i in 0..5 {
        if let accom::hardware::camera::Pixels::U8(p) =
            sim.render(&EyeState::steady(-1.0), i).pixels
        {
            raw.extend_from_slice(&p);
        }
    }
    let raw_path = tmp.path().join("video.raw");
    std::fs::write(&raw_path, &raw).unwrap();
    let video = tmp.path().join("clip.avi");
    std::fs::write(&video, b"stand-in").unwrap();
    // Stand-ins for ffprobe and ffmpeg that speak their command-line protocol.
    let bin = tmp.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let script = |name: &str, body: String| {
        use std::os::unix::fs::PermissionsExt;
        let p = bin.join(name);
        std::fs::write(&p, body).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    };
    script(
        "ffprobe",
        "#!/bin/sh\necho width=640\necho height=480\necho r_frame_rate=30000/1001\n".into(),
    );
    script(
        "ffmpeg",
        format!("#!/bin/sh\ncat '{}'\n", raw_path.display()),
    );
    let out = tmp.path().join("FRAMES.csv");
    // `accom extract --video` with only `path_env` on PATH.
    let extract = |path_env: &std::ffi::OsStr| {
        Command::new(ACCOM)
            .env("PATH", path_env)
            .args(["extract", "--video"])
            .arg(&video)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    common::ok(&extract(
        format!("{}:/usr/bin:/bin", bin.display()).as_ref(),
    ));
    let csv = std::fs::read_to_string(&out).unwrap();
    assert_eq!(csv.lines().count(), 6, "{csv}");
    let last = csv_fields(csv.lines().last().unwrap());
    assert_eq!(last[1], format!("{:.6}", 4.0 * 1001.0 / 30000.0));
    assert_eq!(last[5], "ok");

    let empty = tmp.path().join("empty-bin");
    std::fs::create_dir_all(&empty).unwrap();
    let run = extract(empty.as_os_str());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("ffprobe is not on PATH") && stderr.contains("apt-get install ffmpeg"),
        "{stderr}"
    );
}

#[test]
fn calibrate_and_extract_commands_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let cal_dir = tmp.path().join("cal");
    let run = |args: &[&str]| {
        let out = Command::new(ACCOM).args(args).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let p = |x: &Path| x.to_str().unwrap().to_string();
    run(&[
        "sim-frames",
        "--out",
        &p(&cal_dir),
        "--trial-lenses",
        "--seed",
        "7",
    ]);
    let cal = tmp.path().join("cal.toml");
    let report = run(&[
        "calibrate",
        "--frames",
        &p(&cal_dir),
        "--truth",
        &p(&cal_dir.join("truth.csv")),
        "--out",
        &p(&cal),
    ]);
    assert!(report.contains("residual RMS"), "{report}");
    let c = Calibration::load(&cal).unwrap();
    assert!(
        (c.ring_slope_px_per_d - 5.0).abs() < 0.05 && (c.px_per_mm - 38.0).abs() < 0.3,
        "{c:?}"
    );
    let clip = tmp.path().join("clip");
    run(&[
        "sim-frames",
        "--out",
        &p(&clip),
        "--frames",
        "60",
        "--seed",
        "7",
        "--ntsc",
    ]);
    let overlays = tmp.path().join("overlays");
    let out = tmp.path().join("frames.csv");
    run(&[
        "extract",
        "--frames",
        &p(&clip),
        "--out",
        &p(&out),
        "--overlay",
        &p(&overlays),
        "--overlay-every",
        "20",
    ]);
    assert_eq!(std::fs::read_dir(&overlays).unwrap().count(), 3);
    let csv = std::fs::read_to_string(&out).unwrap();
    assert_eq!(csv.lines().count(), 61);
    // Without a calibration the mm and D columns are empty, the verdicts are not.
    let first = csv_fields(csv.lines().nth(1).unwrap());
    assert_eq!((first[2].as_str(), first[3].as_str()), ("", ""));
    assert!(Reason::parse(&first[5]).is_some());
}

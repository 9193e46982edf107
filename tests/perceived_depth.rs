//! The perceived-depth experiment end to end on the simulated rig: a scene with depth
//! built with the three methods at two contrasts, the forced-choice protocol run with a
//! simulated subject who judges each image's depth from its colours (and so prefers
//! ChromaBlur, whose chromatic defocus agrees with the depicted depth), answers journaled,
//! exported with binomial tests and the Fig. 13 plot, and replayed.

use std::path::{Path, PathBuf};

use accom::base::npy::{NpyArray, write_npy};
use serde_json::Value;

mod common;
use common::{accom_in as accom, csv_fields, ok};

const W: usize = 384;
const H: usize = 256;

/// A chessboard receding from 3.5 D (bottom) to 0.5 D (top) with a ball at 2 D.
fn chessboard(dir: &Path) {
    let ball = |r: usize, c: usize| {
        let (dy, dx) = (r as f64 - 120.0, c as f64 - 192.0);
        dx * dx + dy * dy < 256.0
    };
    let mut png = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::new(W as u32, H as u32);
    let mut depth = Vec::with_capacity(W * H);
    for r in 0..H {
        for c in 0..W {
            let square = ((r / 8) + (c / 8)) % 2 == 0;
            let v = if ball(r, c) {
                [0.9, 0.3, 0.2]
            } else if square {
                [0.8; 3]
            } else {
                [0.15; 3]
            };
            png.put_pixel(
                c as u32,
                r as u32,
                image::Rgb(v.map(|x: f64| (x * 65535.0).round() as u16)),
            );
            depth.push(if ball(r, c) {
                2.0
            } else {
                0.5 + 3.0 * r as f64 / (H - 1) as f64
            });
        }
    }
    png.save(dir.join("scene.png")).unwrap();
    write_npy(
        &dir.join("depth.npy"),
        &NpyArray {
            values: ndarray::Array2::from_shape_vec((H, W), depth).unwrap(),
            one_dimensional: false,
        },
    )
    .unwrap();
}

fn lab(dir: &Path) -> (PathBuf, PathBuf) {
    let sim = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml"),
    )
    .unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(
        &rig,
        sim.replace("calibration = \"sim-autorefractor-calibration.toml\"", ""),
    )
    .unwrap();
    chessboard(dir);
    std::fs::write(
        dir.join("scene.toml"),
        "name = \"chess\"\nrig = \"rig.toml\"\npupil_mm = 4.0\nsize_px = [384, 256]\n\n[scene]\nkind = \"rgbd\"\n\
         image = \"scene.png\"\ndepth = \"depth.npy\"\n\n[solver]\nmethod = \"tikhonov\"\n\n[[group]]\nname = \"all\"\n\
         methods = [\"conventional\", \"chromablur\", \"reverse\"]\nfocus_d = [0.5, 2.0]\ncontrasts = [1.0, 0.25]\n",
    )
    .unwrap();
    ok(&accom(dir, &["stimuli", "build", "scene.toml"]));
    let protocol = dir.join("protocol.toml");
    std::fs::write(
        &protocol,
        "name = \"depth\"\nstimuli = \"scene.toml\"\nseed = 5\ntrials = 48\n\n[timing]\nball_s = 0.3\nfirst_s = 0.2\n\
         gap_s = 0.1\nsecond_s = 0.2\nafter_s = 0.1\n\n[breaks]\nevery_trials = 24\n\n[comparison]\nfocus_d = [0.5, 2.0]\n\
         pairs = [[\"chromablur\", \"conventional\"], [\"chromablur\", \"reverse\"], [\"conventional\", \"reverse\"]]\n\
         repeats = 4\nlow_contrast = 0.25\n",
    )
    .unwrap();
    (rig, protocol)
}

fn journal(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn the_forced_choice_protocol_runs_exports_and_replays() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (rig, protocol) = lab(d);
    let rig_arg = rig.display().to_string();
    let protocol_arg = protocol.display().to_string();
    let out = accom(
        d,
        &[
            "run",
            &protocol_arg,
            "--rig",
            &rig_arg,
            "--subject",
            "s1",
            "--out",
            "sessions",
        ],
    );
    let session = PathBuf::from(ok(&out).trim());
    let session = if session.is_absolute() {
        session
    } else {
        d.join(session)
    };
    assert!(String::from_utf8_lossy(&out.stderr).contains("48/48 trials complete"));
    let schedule = std::fs::read_to_string(session.join("schedule.csv")).unwrap();
    assert!(
        schedule
            .lines()
            .next()
            .unwrap()
            .ends_with("second_method,second_stimulus,first_low,second_low")
    );
    assert_eq!(schedule.lines().count(), 49);
    let events = journal(&session);
    let choices: Vec<&Value> = events.iter().filter(|e| e["kind"] == "choice").collect();
    assert_eq!(choices.len(), 48);
    // Each trial: ball, first, gap, second, after, choice, blank, with the phase lengths.
    for trial in 1..=48u64 {
        let phases: Vec<(&str, u64)> = events
            .iter()
            .filter(|e| e["kind"] == "phase_onset" && e["trial"] == trial)
            .map(|e| {
                (
                    e["phase"].as_str().unwrap(),
                    e["visible_ns"].as_u64().unwrap(),
                )
            })
            .filter(|(p, _)| *p != "break")
            .collect();
        let names: Vec<&str> = phases.iter().map(|p| p.0).collect();
        assert_eq!(
            names,
            ["ball", "first", "gap", "second", "after", "choice", "blank"],
            "trial {trial}"
        );
        let frame_ns = 1e9 / 60.0;
        for (k, want_s) in [(0, 0.3), (1, 0.2), (2, 0.1), (3, 0.2), (4, 0.1)] {
            let got = (phases[k + 1].1 - phases[k].1) as f64;
            assert!(
                (got - want_s * 1e9).abs() <= frame_ns,
                "trial {trial} phase {k}: {got} ns"
            );
        }
        let choice = choices.iter().find(|c| c["trial"] == trial).unwrap();
        let start = events
            .iter()
            .find(|e| e["kind"] == "trial_start" && e["trial"] == trial)
            .unwrap();
        assert_eq!(choice["first_method"], start["method"]);
        assert!(choice["response_s"].as_f64().unwrap() >= 0.79, "{choice}");
    }
    // The lens holds each trial's focus distance.
    let focus_sets: Vec<&Value> = events
        .iter()
        .filter(|e| e["kind"] == "lens_set" && e["purpose"] == "focus")
        .collect();
    assert!(!focus_sets.is_empty());
    // Export: the simulated subject prefers ChromaBlur, judged from the images (no label
    // reaches it: the rig's file has no per-method strength).
    let session_arg = session.display().to_string();
    let files = ok(&accom(d, &["export", &session_arg]));
    for name in [
        "choices.csv",
        "depth_choices.csv",
        "depth_choices.md",
        "s1_depth_choices.png",
    ] {
        assert!(files.contains(name), "{files}");
    }
    // Every table in the session folder has its sidecar: schedule, trials (with each
    // choice on its trial's row), the frame index and the two choice tables.
    let tables = common::assert_sidecars(&session);
    assert_eq!(tables.len(), 5, "{tables:?}");
    let trials = std::fs::read_to_string(session.join("trials.csv")).unwrap();
    let header = csv_fields(trials.lines().next().unwrap());
    let chosen = header.iter().position(|h| h == "chosen_method").unwrap();
    for row in trials.lines().skip(1).map(csv_fields) {
        assert!(
            ["chromablur", "conventional", "reverse"].contains(&row[chosen].as_str()),
            "{row:?}"
        );
    }
    let summary = std::fs::read_to_string(session.join("derived/depth_choices.csv")).unwrap();
    let overall = |pairing: &str| -> (u64, u64, f64) {
        let row = summary
            .lines()
            .find(|l| l.starts_with(pairing) && l.contains(",all,"))
            .unwrap_or_else(|| panic!("{summary}"));
        let f = csv_fields(row);
        (
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
            f[6].parse().unwrap(),
        )
    };
    let (n, first, p) = overall("chromablur,conventional");
    assert_eq!(n, 16);
    assert!(first >= 11 && p < 0.05, "{summary}");
    let (n, first, _) = overall("chromablur,reverse");
    assert_eq!(n, 16);
    assert!(first >= 12, "{summary}");
    // Reverse ChromaBlur reads the depth the wrong way: worse than none.
    let (n, first, _) = overall("conventional,reverse");
    assert_eq!(n, 16);
    assert!(first >= 10, "{summary}");
    let answers = std::fs::read_to_string(session.join("derived/choices.csv")).unwrap();
    assert_eq!(answers.lines().count(), 49);
    // Why: beside the frame truth, what the subject made of each compared image's depth.
    // At both distances ChromaBlur's colours agree with the depicted depth best, Reverse's
    // worst.
    let name = session.file_name().unwrap().to_string_lossy().into_owned();
    let truth = d.join(format!("sessions/.sim-truth/s1/{name}-depth.csv"));
    let mut agreement = std::collections::BTreeMap::new();
    for row in csv::Reader::from_path(&truth).unwrap().records() {
        let row = row.unwrap();
        agreement.insert(row[0].to_string(), row[1].parse::<f64>().unwrap());
    }
    assert_eq!(agreement.len(), 6, "{agreement:?}");
    for focus in ["0.50", "2.00"] {
        let of = |method: &str| agreement[&format!("{method}_at{focus}D")];
        assert!(
            of("chromablur") > of("conventional") && of("conventional") > of("reverse"),
            "{agreement:?}"
        );
    }
    // Replay reproduces the lens sets and flips.
    let replay = accom(d, &["replay", &session_arg, "--rig", &rig_arg]);
    ok(&replay);
    assert!(
        String::from_utf8_lossy(&replay.stderr).contains("0 mismatches"),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}

#[test]
fn a_comparison_protocol_is_validated_field_by_field() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let (rig, protocol) = lab(d);
    let text = std::fs::read_to_string(&protocol).unwrap();
    let rig_arg = rig.display().to_string();
    for (from, to, needle) in [
        (
            "trials = 48",
            "trials = 50",
            "2 distances × 3 pairs × 2 orders × 4 repeats are 48",
        ),
        (
            "[\"conventional\", \"reverse\"]]",
            "[\"conventional\", \"conventional\"]]",
            "two different methods",
        ),
        (
            "low_contrast = 0.25",
            "low_contrast = 0.3",
            "conventional_at0.50D_c0.30",
        ),
        ("gap_s = 0.1", "gap_s = 0.0", "timing.gap_s"),
        (
            "focus_d = [0.5, 2.0]",
            "focus_d = [0.5, 1.0]",
            "chromablur_at1.00D",
        ),
    ] {
        let bad = d.join("bad.toml");
        std::fs::write(&bad, text.replace(from, to)).unwrap();
        let out = accom(
            d,
            &[
                "run",
                &bad.display().to_string(),
                "--rig",
                &rig_arg,
                "--subject",
                "s1",
                "--out",
                "x",
            ],
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{to}: {stderr}");
        assert!(stderr.contains(needle), "{to}: {stderr}");
        assert!(!d.join("x").exists());
    }
}

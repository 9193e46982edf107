//! A study simulated without the rig's devices (`accom simulate-study`): its fast path
//! against a session on the simulated rig measured as a lab would, and what the command
//! writes.

mod common;
use common::{
    accom_in, assert_sidecars, build_small_set, csv_fields, measured_responses, ok, run_sim_session,
};
use std::collections::BTreeMap;
use std::path::Path;

use accom::analysis::traces::ExportOptions;
use accom::session::simulated_study::SimulatedStudy;
use accom::session::start::prepare;

/// A 192×108 set (Tikhonov, fast) and an 18-trial protocol: Real Change, Defocus Only and
/// ChromaBlur at ±1 D, three trials each.
fn set_and_protocol(dir: &Path) {
    build_small_set(
        dir,
        "kind = \"texture\"\nseed = 3\nrms_contrast = 0.2\n",
        "[[group]]\nname = \"g\"\nmethods = [\"conventional\", \"chromablur\"]\n\
         deltas_d = [-1.0, 1.0]\nfixation = true\n",
    );
    let rendered = |name: &str, method: &str| {
        format!(
            "[[condition]]\nname = \"{name}\"\nkind = \"rendered\"\nmethod = \"{method}\"\n\
             deltas_d = [-1.0, 1.0]\nrepeats = 3\n\n"
        )
    };
    std::fs::write(
        dir.join("protocol.toml"),
        format!(
            "name = \"study\"\nstimuli = \"set.toml\"\nseed = 4\nfixation_d = 1.5\ntrials = 18\n\n\
             [timing]\nfixation_s = 1.5\nstimulus_s = 3.0\nblank_s = 1.5\n\n\
             [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 3\n\n\
             {}{}",
            rendered("defocus-only", "conventional"),
            rendered("chromablur", "chromablur"),
        ),
    )
    .unwrap();
}

#[test]
fn the_fast_path_agrees_with_a_session_on_the_simulated_rig() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    set_and_protocol(dir);
    // The session as a lab runs it: devices, video, extraction, export.
    let session = run_sim_session(dir, "protocol.toml", "s1");
    let full = measured_responses(dir, &session);
    // The same schedule and subject on the fast path.
    let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml");
    let prepared = prepare(&dir.join("protocol.toml"), &rig, None).unwrap();
    let study = SimulatedStudy::new(&prepared, ExportOptions::default()).unwrap();
    // Averaged over eight noise seeds, so that what remains is the session's own noise.
    let mut sums: BTreeMap<(String, String), (f64, usize)> = BTreeMap::new();
    for seed in 0..8 {
        let fast = study.session(&prepared.schedule, "s1", study.rig_subject(), seed);
        for t in &fast.trials {
            let e = sums
                .entry((t.trial.condition.clone(), format!("{}", t.trial.delta_d)))
                .or_default();
            e.0 += t.response_d.unwrap();
            e.1 += 1;
        }
    }
    eprintln!("full: {full:?}\nfast: {sums:?}");
    assert_eq!(full.len(), 6);
    for (cell, (sum, n)) in &sums {
        let fast_mean = sum / *n as f64;
        let full_mean = full[cell];
        // The session has three trials per cell: its cell means carry about 0.06 D of
        // noise (microfluctuations, latency draws, measurement).
        assert!(
            (fast_mean - full_mean).abs() < 0.15,
            "{cell:?}: fast path {fast_mean:.3} D, session {full_mean:.3} D"
        );
        if cell.0 != "defocus-only" {
            assert_eq!(
                fast_mean.signum(),
                cell.1.parse::<f64>().unwrap().signum(),
                "{cell:?}"
            );
        }
    }
}

#[test]
fn simulate_study_writes_the_group_export_the_subjects_and_the_power() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    set_and_protocol(dir);
    let printed = ok(&accom_in(
        dir,
        &[
            "simulate-study",
            "protocol.toml",
            "--subjects",
            "3",
            "--studies",
            "6",
            "--compare",
            "real-change,defocus-only",
            "--power-subjects",
            "4",
            "--power-trials",
            "3",
            "--out",
            "study",
            "-q",
        ],
    ));
    assert_eq!(printed.trim(), "study");
    let out = dir.join("study");
    assert_sidecars(&out);
    // Three subjects, each drawn apart.
    let subjects = std::fs::read_to_string(out.join("subjects.csv")).unwrap();
    let gains: Vec<String> = subjects
        .lines()
        .skip(1)
        .map(|l| csv_fields(l)[1].clone())
        .collect();
    assert_eq!(gains.len(), 3);
    assert!(gains[0] != gains[1] && gains[1] != gains[2] && gains[0] != gains[2]);
    // The group statistics: with three subjects, the repeated-measures analysis runs.
    let statistics = std::fs::read_to_string(out.join("statistics.md")).unwrap();
    assert!(
        statistics.contains("Repeated-measures ANOVA"),
        "{statistics}"
    );
    assert!(!statistics.contains("needs two or more subjects"));
    // Each subject's figures, and all three pooled.
    for figure in [
        "P1_study_median",
        "P3_study_trials",
        "all_study_median",
        "all_study_conditions",
    ] {
        for ext in ["png", "svg"] {
            let path = out.join(format!("plots/{figure}.{ext}"));
            assert!(path.is_file(), "{}", path.display());
        }
    }
    let pairwise = std::fs::read_to_string(out.join("pairwise.csv")).unwrap();
    assert!(pairwise.lines().any(|l| l.contains("repeated-measures")));
    // Real Change against Defocus Only at ±1 D: a large difference, found by nearly every
    // study of four subjects with three trials per cell (a paired t test on 3 degrees of
    // freedom, Bonferroni over the 3 pairs), with the sign of the change.
    let power = std::fs::read_to_string(out.join("power.csv")).unwrap();
    let header = csv_fields(power.lines().next().unwrap());
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<String>> = power.lines().skip(1).map(csv_fields).collect();
    assert_eq!(rows.len(), 2, "{power}");
    for r in &rows {
        let delta: f64 = r[column("delta_d")].parse().unwrap();
        let difference: f64 = r[column("mean_difference")].parse().unwrap();
        let p: f64 = r[column("power")].parse().unwrap();
        assert_eq!(r[column("studies")], "6");
        assert_eq!(r[column("trials_per_cell")], "3");
        assert!(difference * delta > 0.25, "{power}");
        assert!(p >= 0.8, "{power}");
    }

    // Mistakes are bad input (exit 2), named.
    for (args, needle) in [
        (
            vec!["--studies", "2", "--compare", "real-change,nope"],
            "no condition \"nope\"",
        ),
        (vec!["--power-subjects", "1"], "--power-subjects"),
        (vec!["--compare", "real-change"], "--compare"),
    ] {
        let mut all = vec!["simulate-study", "protocol.toml", "--out", "bad"];
        all.extend(args);
        let out = accom_in(dir, &all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{all:?}: {stderr}");
        assert!(stderr.contains(needle), "{all:?}: {stderr}");
    }
}

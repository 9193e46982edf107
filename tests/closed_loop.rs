//! The closed loop on the simulated rig (virtual clock): a closed-loop trial's image
//! follows the eye's live focus over the stimulus set's grid, every measured frame of the
//! phase is journaled with its capture, measurement, decision and on-screen times, and the
//! protocol, the spec and the rig are checked before anything is written.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{accom_in, journal, ok, only_session_dir};
use serde_json::Value;

const STEP_D: f64 = 0.25;
const REFRESH_NS: f64 = 1e9 / 60.0;

fn sim_rig() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml")
}

/// A tiny plane stimulus set with a focus grid, −0.5 to +1.5 D in 0.25 D steps.
fn write_spec(dir: &Path, grid: &str) {
    std::fs::write(
        dir.join("tiny.toml"),
        format!(
            "name = \"tiny\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n\
             [scene]\nkind = \"texture\"\nseed = 1\n\n[solver]\nmethod = \"admm\"\niterations = 30\n\n\
             [[group]]\nname = \"g\"\nmethods = [\"chromablur\"]\ndeltas_d = [1.0]\nfixation = true\n{grid}",
            sim_rig().display()
        ),
    )
    .unwrap();
}

/// The protocol's default (`record::protocol::DEFAULT_HYSTERESIS_D`).
const HYSTERESIS_D: f64 = accom::record::protocol::DEFAULT_HYSTERESIS_D;
const GRID: &str = "eye_focus = { from_d = -0.5, to_d = 1.5, step_d = 0.25 }\n";

fn write_protocol(dir: &Path, closed_loop: &str) {
    std::fs::write(
        dir.join("protocol.toml"),
        format!(
            "name = \"loop\"\nstimuli = \"tiny.toml\"\nseed = 5\nfixation_d = 1.5\ntrials = 3\n\n\
             [timing]\nfixation_s = 1.5\nstimulus_s = 3.0\nblank_s = 1.0\n\n\
             [[condition]]\nname = \"closed\"\n{closed_loop}deltas_d = [1.0]\nrepeats = 2\n\n\
             [[condition]]\nname = \"open\"\nkind = \"rendered\"\nmethod = \"chromablur\"\n\
             deltas_d = [1.0]\nrepeats = 1\n"
        ),
    )
    .unwrap();
}

const CLOSED: &str = "kind = \"closed-loop\"\nmethod = \"chromablur\"\n\
                      eye_focus = { from_d = -0.5, to_d = 1.5, step_d = 0.25 }\n";

/// The message of a command refused with exit code 2.
fn refused_text(out: &std::process::Output) -> String {
    let text = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{text}");
    text
}

fn of_kind<'a>(events: &'a [Value], kind: &str) -> Vec<&'a Value> {
    events.iter().filter(|e| e["kind"] == kind).collect()
}

fn ns(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn the_image_follows_the_eye_and_every_frame_of_the_loop_is_journaled() {
    let dir = tempfile::tempdir().unwrap();
    write_spec(dir.path(), GRID);
    write_protocol(dir.path(), CLOSED);
    let built = ok(&accom_in(dir.path(), &["stimuli", "build", "tiny.toml"]));
    assert!(built.contains("built 10 images"), "{built}");
    ok(&accom_in(
        dir.path(),
        &[
            "run",
            "protocol.toml",
            "--sim",
            "--subject",
            "s1",
            "--out",
            "sessions",
        ],
    ));
    let session = only_session_dir(&dir.path().join("sessions/s1"));
    let events = journal(&session);
    assert!(of_kind(&events, "frame_drop").is_empty());
    let counts = of_kind(&events, "live_counts");
    assert_eq!(counts.len(), 1);
    assert_eq!(counts[0]["skipped"], 0, "{}", counts[0]);

    let condition: BTreeMap<u64, String> = of_kind(&events, "trial_start")
        .iter()
        .map(|e| {
            (
                e["trial"].as_u64().unwrap(),
                e["condition"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let onset = |trial: u64, phase: &str| {
        of_kind(&events, "phase_onset")
            .into_iter()
            .find(|e| e["trial"] == trial && e["phase"] == phase)
            .map(|e| ns(&e["visible_ns"]))
            .unwrap()
    };
    let frames = of_kind(&events, "closed_loop_frame");
    let summaries = of_kind(&events, "closed_loop_summary");
    let mut moved = 0;
    for (&trial, name) in &condition {
        let mine: Vec<&&Value> = frames.iter().filter(|e| e["trial"] == trial).collect();
        let summary: Vec<&&Value> = summaries.iter().filter(|e| e["trial"] == trial).collect();
        if name == "open" {
            assert!(
                mine.is_empty() && summary.is_empty(),
                "an open-loop trial has no loop"
            );
            continue;
        }
        let (stimulus, blank) = (onset(trial, "stimulus"), onset(trial, "blank"));
        // Every frame of the phase up to the last refresh before the blank, in order.
        let sequences: Vec<u64> = mine
            .iter()
            .map(|e| e["sequence"].as_u64().unwrap())
            .collect();
        assert!(
            sequences.windows(2).all(|w| w[1] == w[0] + 1),
            "{sequences:?}"
        );
        assert!(
            mine.len() >= 85,
            "trial {trial}: {} frames of 3 s at 30 Hz",
            mine.len()
        );
        assert_eq!(summary.len(), 1);
        assert_eq!(summary[0]["frames"], mine.len() as u64);
        let mut flips = 0;
        for e in &mine {
            let (capture, measured) = (ns(&e["capture_ns"]), ns(&e["measured_ns"]));
            let (decided, on_screen) = (ns(&e["decided_ns"]), ns(&e["on_screen_ns"]));
            assert!(stimulus <= capture && capture < measured, "{e}");
            assert!(
                measured <= decided && decided <= on_screen && on_screen < blank,
                "{e}"
            );
            // Decided at the first refresh after its measurement, on the virtual clock.
            assert!(on_screen - measured <= REFRESH_NS + 1.0, "{e}");
            let latency_ms = ns(&e["latency_ms"]);
            assert!(
                ((on_screen - capture) * 1e-6 - latency_ms).abs() < 1e-6,
                "{e}"
            );
            assert!(ns(&e["measure_ms"]) > 0.0 && ns(&e["measure_ms"]) <= latency_ms);
            let state = ns(&e["state_d"]);
            match e["eye_focus_d"].as_f64() {
                // Within the shown state's band widened by the default hysteresis.
                Some(focus) if e["clamped"] == false => {
                    assert!(
                        (state - focus).abs() <= STEP_D / 2.0 + HYSTERESIS_D + 1e-9,
                        "{e}"
                    );
                }
                Some(focus) => assert!(!(-0.5..=1.5).contains(&focus), "{e}"),
                None => assert!(e["held"].is_string(), "{e}"),
            }
            if e["flipped"] == true {
                flips += 1;
                let image = e["image"].as_str().unwrap();
                let expected = if state == 0.0 {
                    "chromablur_+1.0D".to_string()
                } else {
                    format!("chromablur_+1.0D_eye{state:+.2}D")
                };
                assert_eq!(image, expected, "{e}");
                assert_eq!(e["visible_ns"], e["on_screen_ns"], "{e}");
            }
        }
        assert_eq!(summary[0]["flips"], flips);
        assert_eq!(summary[0]["hysteresis_d"], HYSTERESIS_D);
        let flips_per_s = ns(&summary[0]["flips_per_s"]);
        assert!(
            (flips_per_s * 3.0 - flips as f64).abs() <= 0.1 * flips as f64 + 1e-9,
            "{}: {flips} flips in a 3-s stimulus",
            summary[0]
        );
        assert!(
            flips >= 1,
            "trial {trial}: the eye moved 1 D and the image never turned"
        );
        let last = mine
            .iter()
            .rev()
            .find_map(|e| e["eye_focus_d"].as_f64())
            .unwrap();
        moved += usize::from(last > STEP_D);
        // The summary's latency is its frames' (each bounded above by its measurement
        // plus one refresh; the measurement takes the machine's real time, so a busy
        // machine may take two refreshes).
        let frames_max_ms = mine
            .iter()
            .map(|e| ns(&e["latency_ms"]))
            .fold(0.0, f64::max);
        assert!(
            (ns(&summary[0]["latency_max_ms"]) - frames_max_ms).abs() < 1e-6,
            "{}: frames' largest latency {frames_max_ms} ms",
            summary[0]
        );
    }
    assert!(
        moved >= 1,
        "the eye followed the nearer stimulus in some closed-loop trial"
    );

    // Replay drives the closed loop's flips with the phase onsets, each on its refresh.
    let flips = frames.iter().filter(|e| e["flipped"] == true).count();
    let onsets = of_kind(&events, "phase_onset").len();
    ok(&accom_in(
        dir.path(),
        &["replay", session.to_str().unwrap(), "--sim"],
    ));
    let replay_dir = std::fs::read_dir(session.join("derived"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("replay-")
        })
        .unwrap();
    let replayed = journal(&replay_dir);
    let shown = of_kind(&replayed, "replay_phase_onset");
    assert_eq!(shown.len(), onsets + flips);
    assert!(
        shown
            .iter()
            .any(|e| e["what"].as_str().unwrap().contains("_eye"))
    );
    for e in shown {
        assert!(e.get("mismatch").is_none(), "{e}");
    }
}

#[test]
fn what_a_closed_loop_needs_is_checked_before_a_session_starts() {
    let dir = tempfile::tempdir().unwrap();
    let refused = |args: &[&str], expected: &str| {
        let text = refused_text(&accom_in(dir.path(), args));
        assert!(text.contains(expected), "{args:?}: {text}");
        assert!(
            !dir.path().join("sessions").exists(),
            "nothing may be created: {text}"
        );
    };
    let run = [
        "run",
        "protocol.toml",
        "--sim",
        "--subject",
        "s",
        "--out",
        "sessions",
    ];
    // The spec's grid: whole steps that hold the screen's focus.
    for (grid, expected) in [
        (
            "from_d = -0.5, to_d = 1.3, step_d = 0.25",
            "whole multiples of step_d",
        ),
        (
            "from_d = 0.5, to_d = 1.5, step_d = 0.25",
            "the grid holds the screen's focus",
        ),
        (
            "from_d = -0.5, to_d = 1.5, step_d = 0.001",
            "step_d must be 0.01 to 1 D",
        ),
        ("from_d = -4.0, to_d = 4.0, step_d = 0.01", "at most 401"),
        ("from_d = -0.5, to_d = 1.5", "missing field `step_d`"),
    ] {
        write_spec(dir.path(), &format!("eye_focus = {{ {grid} }}\n"));
        let text = refused_text(&accom_in(dir.path(), &["stimuli", "build", "tiny.toml"]));
        assert!(
            text.contains(expected) && text.contains("line 19"),
            "{grid}: {text}"
        );
    }
    // A set without the protocol's grid.
    write_spec(
        dir.path(),
        "eye_focus = { from_d = 0.0, to_d = 0.5, step_d = 0.25 }\n",
    );
    ok(&accom_in(dir.path(), &["stimuli", "build", "tiny.toml"]));
    write_protocol(dir.path(), CLOSED);
    refused(&run, "chromablur_+1.0D_eye-0.50D");
    // A closed-loop condition without its grid, and a grid on an open-loop one.
    write_protocol(
        dir.path(),
        "kind = \"closed-loop\"\nmethod = \"chromablur\"\n",
    );
    refused(&run, "condition.eye_focus");
    write_protocol(
        dir.path(),
        "kind = \"rendered\"\nmethod = \"chromablur\"\n\
         eye_focus = { from_d = -0.5, to_d = 1.5, step_d = 0.25 }\n",
    );
    refused(&run, "only a closed-loop condition");
    write_protocol(
        dir.path(),
        "kind = \"rendered\"\nmethod = \"chromablur\"\nhysteresis_d = 0.1\n",
    );
    refused(&run, "condition.hysteresis_d");
    write_protocol(dir.path(), &format!("{CLOSED}hysteresis_d = 2.0\n"));
    refused(&run, "0 to 1 D");
    // A rig whose camera cannot measure refraction live.
    write_spec(dir.path(), GRID);
    ok(&accom_in(dir.path(), &["stimuli", "build", "tiny.toml"]));
    write_protocol(dir.path(), CLOSED);
    let rig = std::fs::read_to_string(sim_rig()).unwrap();
    let uncalibrated: String = rig
        .lines()
        .filter(|l| !l.starts_with("calibration"))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(uncalibrated, rig);
    std::fs::write(dir.path().join("rig.toml"), uncalibrated).unwrap();
    let rig_arg = dir.path().join("rig.toml");
    let mut args = run.to_vec();
    args.retain(|a| *a != "--sim");
    args.extend(["--rig", rig_arg.to_str().unwrap()]);
    refused(&args, "no camera calibration");
    // A steady-fixation start reads the live refraction too.
    write_protocol(dir.path(), "kind = \"rendered\"\nmethod = \"chromablur\"\n");
    let text = std::fs::read_to_string(dir.path().join("protocol.toml")).unwrap();
    let steady = text.replace(
        "blank_s = 1.0\n",
        "blank_s = 1.0\n\n[timing.steady_fixation]\nsteady_s = 0.5\ntolerance_d = 0.25\ntimeout_s = 3.0\n",
    );
    assert_ne!(steady, text);
    std::fs::write(dir.path().join("protocol.toml"), steady).unwrap();
    refused(&args, "steady-fixation start");
}

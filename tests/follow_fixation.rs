//! The paper's §8.2 display for a fixation that moves, end to end on the simulated rig: a
//! chessboard whose ball is rendered at each image's focus, a protocol whose ball steps
//! from 2 D to 1 D while the lens follows it, the journal showing the scene rendered for
//! the ball in each phase with the lens at the ball, and the simulated eye following.

mod common;
use common::{accom_in, assert_sidecars, build_small_set, measured_responses, ok, run_sim_session};
use std::path::Path;

use accom::hardware::rig::Rig;

fn set_and_protocol(dir: &Path) {
    build_small_set(
        dir,
        "kind = \"chessboard\"\nnear_d = 3.0\nfar_d = 0.5\nball_at_focus = true\n\
         square_m = 0.01\nlayer_step_d = 0.1\n",
        "[[group]]\nname = \"scene\"\nmethods = [\"conventional\", \"chromablur\"]\n\
         focus_d = [1.0, 2.0]\n",
    );
    let follow = |method: &str| {
        format!(
            "[[condition]]\nname = \"follow-{method}\"\nkind = \"follow-fixation\"\n\
             method = \"{method}\"\ndeltas_d = [-1.0]\nrepeats = 4\n\n"
        )
    };
    std::fs::write(
        dir.join("protocol.toml"),
        format!(
            "name = \"follow\"\nstimuli = \"set.toml\"\nseed = 4\nfixation_d = 2.0\ntrials = 8\n\n\
             [timing]\nfixation_s = 1.5\nstimulus_s = 3.0\nblank_s = 1.5\n\n{}{}",
            follow("conventional"),
            follow("chromablur"),
        ),
    )
    .unwrap();
}

#[test]
fn the_lens_follows_the_ball_the_scene_is_rendered_for_it_and_the_eye_follows() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    set_and_protocol(dir);
    let session = run_sim_session(dir, "protocol.toml", "s1");
    let session_dir = dir.join(&session);
    let schedule = std::fs::read_to_string(session_dir.join("schedule.csv")).unwrap();
    assert!(
        schedule
            .lines()
            .next()
            .unwrap()
            .ends_with(",fixation_image")
    );
    assert_sidecars(&session_dir);

    // Each trial: the scene for the ball at 2 D with the lens there, then the scene for
    // the ball at 1 D with the lens there (scaled to keep the retinal size).
    let chain = Rig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml"))
        .unwrap()
        .chain;
    let journal = std::fs::read_to_string(session_dir.join("events.jsonl")).unwrap();
    let events: Vec<serde_json::Value> = journal
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let mut starts = 0;
    for start in events.iter().filter(|e| e["kind"] == "trial_start") {
        starts += 1;
        let trial = &start["trial"];
        let method = start["method"].as_str().unwrap();
        let screen = |phase: &str| {
            events
                .iter()
                .find(|e| e["kind"] == "phase_onset" && e["trial"] == *trial && e["phase"] == phase)
                .and_then(|e| e["screen"].as_str())
                .unwrap()
                .to_string()
        };
        assert_eq!(screen("fixation"), format!("{method}_at2.00D"));
        assert!(
            screen("stimulus").starts_with(&format!("{method}_at1.00D ×")),
            "{}",
            screen("stimulus")
        );
        let demand = |field: &str| chain.demand_d(start[field].as_f64().unwrap());
        assert!((demand("fixation_lens_power_d") - 2.0).abs() < 1e-6);
        assert!((demand("lens_power_d") - 1.0).abs() < 1e-6);
    }
    assert_eq!(starts, 8);

    // The eye follows the ball 1 D farther away in both renderings (4 trials each).
    let responses = measured_responses(dir, &session);
    for condition in ["follow-conventional", "follow-chromablur"] {
        let mean = responses[&(condition.to_string(), "-1".to_string())];
        assert!(
            mean < -0.15,
            "{condition}: mean response {mean:.3} D to the ball 1 D farther"
        );
    }

    // The fast path runs the same protocol.
    ok(&accom_in(
        dir,
        &[
            "simulate-study",
            "protocol.toml",
            "--subjects",
            "2",
            "--out",
            "study",
            "-q",
        ],
    ));
    assert!(dir.join("study/statistics.md").exists());
}

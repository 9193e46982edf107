//! Protocol validation messages and schedule properties (counts per cell, seeds).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use accom::hardware::rig::Rig;
use accom::optics::method::Method;
use accom::record::RecordError;
use accom::record::protocol::{Order, Protocol};
use accom::record::schedule::{draw, read_csv, to_csv};
use accom::stimuli::{Manifest, ManifestImage, image_id};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

fn sim_rig() -> Rig {
    Rig::load(&repo("hardware/sim-rig.toml")).unwrap()
}

const BASE: &str = r#"name = "t"
stimuli = "../stimuli/demo.toml"
seed = 3
fixation_d = 1.5
trials = 4

[timing]
fixation_s = 0.5
stimulus_s = 3.0
blank_s = 1.5

[[condition]]
name = "real-change"
kind = "real-change"
deltas_d = [-1.0, 1.0]
repeats = 1

[[condition]]
name = "defocus-plus-lca"
kind = "rendered"
method = "chromablur"
deltas_d = [-1.0, 1.0]
repeats = 1
"#;

fn parse(text: &str) -> Result<Protocol, RecordError> {
    Protocol::parse(&repo("protocols/t.toml"), text)
}

fn error_of(text: &str) -> String {
    parse(text)
        .expect_err("the protocol must be refused")
        .to_string()
}

/// A manifest listing these images (only ids matter for validation).
fn manifest(ids: &[String]) -> Manifest {
    let images = ids
        .iter()
        .map(|id| {
            (
                id.clone(),
                ManifestImage {
                    id: id.clone(),
                    file: format!("{id}.png"),
                    method: Method::Chromablur,
                    delta_d: 0.0,
                    pixel_block: 1,
                    focus_d: None,
                    contrast: 1.0,
                    eye_focus_d: None,
                    key: String::new(),
                    png_sha256: String::new(),
                    seconds: 0.0,
                    primaries: Vec::new(),
                },
            )
        })
        .collect::<BTreeMap<_, _>>();
    Manifest {
        format: 1,
        set: "demo".into(),
        accom_version: "test".into(),
        algorithm_version: 1,
        spec: String::new(),
        spec_sha256: String::new(),
        rig: String::new(),
        rig_sha256: String::new(),
        parameters: serde_json::Value::Null,
        images,
    }
}

#[test]
fn the_base_protocol_is_valid() {
    let p = parse(BASE).unwrap();
    assert_eq!(p.trials, 4);
    assert_eq!(p.order, Order::Full);
    let ids = p.images();
    assert_eq!(
        ids,
        vec!["fixation", "chromablur_-1.0D", "chromablur_+1.0D"]
    );
    p.check_against(&sim_rig(), &manifest(&ids)).unwrap();
}

#[test]
fn an_unknown_field_names_its_line() {
    let e = error_of(&BASE.replace("seed = 3\n", "seed = 3\nsede = 4\n"));
    assert!(
        e.contains("t.toml") && e.contains("line 4") && e.contains("sede"),
        "{e}"
    );
}

#[test]
fn a_wrong_type_names_its_line() {
    let e = error_of(&BASE.replace(
        "repeats = 1\n\n[[condition]]",
        "repeats = \"one\"\n\n[[condition]]",
    ));
    assert!(e.contains("t.toml") && e.contains("line 16"), "{e}");
    assert!(e.contains("integer") || e.contains("i64"), "{e}");
}

#[test]
fn a_negative_duration_is_refused_with_its_field() {
    let e = error_of(&BASE.replace("blank_s = 1.5", "blank_s = -1.5"));
    assert!(
        e.contains("line 10") && e.contains("`timing.blank_s`") && e.contains("-1.5"),
        "{e}"
    );
    let e = error_of(&BASE.replace("stimulus_s = 3.0", "stimulus_s = 0.0"));
    assert!(e.contains("`timing.stimulus_s`"), "{e}");
}

#[test]
fn counts_that_do_not_add_up_are_refused_with_the_sum() {
    let e = error_of(&BASE.replace("trials = 4", "trials = 5"));
    assert!(e.contains("line 5") && e.contains("`trials`"), "{e}");
    assert!(
        e.contains("add up to 4") && e.contains("real-change 2×1"),
        "{e}"
    );
}

#[test]
fn an_unreachable_lens_power_is_refused_against_the_rig() {
    // The simulated rig reaches −3.8 to +10.2 D: a real change to 1.5 + 9.5 = 11 D is not.
    let p = parse(&BASE.replace(
        "deltas_d = [-1.0, 1.0]\nrepeats = 1\n\n[[condition]]",
        "deltas_d = [-1.0, 9.5]\nrepeats = 1\n\n[[condition]]",
    ))
    .unwrap();
    let e = p
        .check_against(&sim_rig(), &manifest(&p.images()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 15") && e.contains("`condition.deltas_d`"),
        "{e}"
    );
    assert!(
        e.contains("11.00 D") && e.contains("-3.80 to 10.20 D"),
        "{e}"
    );
    // So is a fixation distance beyond the rig.
    let p = parse(&BASE.replace("fixation_d = 1.5", "fixation_d = 12.0")).unwrap();
    let e = p
        .check_against(&sim_rig(), &manifest(&p.images()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 4") && e.contains("`fixation_d`"), "{e}");
}

#[test]
fn a_missing_stimulus_names_the_image_and_the_build_command() {
    let p = parse(BASE).unwrap();
    let mut ids = p.images();
    ids.retain(|id| id != "chromablur_+1.0D");
    let e = p
        .check_against(&sim_rig(), &manifest(&ids))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 22") && e.contains("\"chromablur_+1.0D\""),
        "{e}"
    );
    assert!(e.contains("accom stimuli build"), "{e}");
}

#[test]
fn inconsistent_conditions_are_refused() {
    let e = error_of(&BASE.replace(
        "kind = \"real-change\"\n",
        "kind = \"real-change\"\nmethod = \"chromablur\"\n",
    ));
    assert!(
        e.contains("`condition.method`") && e.contains("takes no method"),
        "{e}"
    );
    let e = error_of(&BASE.replace("method = \"chromablur\"\n", ""));
    assert!(e.contains("`condition.method`"), "{e}");
    let e = error_of(&BASE.replace("name = \"defocus-plus-lca\"", "name = \"real-change\""));
    assert!(
        e.contains("`condition.name`") && e.contains("unique"),
        "{e}"
    );
    let e = error_of(&BASE.replace(
        "deltas_d = [-1.0, 1.0]\nrepeats = 1\n\n[[condition]]",
        "deltas_d = [1.0, 1.0]\nrepeats = 1\n\n[[condition]]",
    ));
    assert!(e.contains("twice"), "{e}");
    let e = error_of(&format!("{BASE}\n[breaks]\nbetween_blocks = true\n"));
    assert!(e.contains("`breaks.between_blocks`"), "{e}");
}

fn study() -> Protocol {
    Protocol::load(&repo("protocols/chromablur-accommodation.toml")).unwrap()
}

#[test]
fn the_study_schedule_has_every_cell_its_number_of_times() {
    let p = study();
    let rig = sim_rig();
    let trials = draw(&p, &rig.chain, p.header.seed).unwrap();
    assert_eq!(trials.len(), 252);
    let mut cells: BTreeMap<(String, String), usize> = BTreeMap::new();
    for t in &trials {
        *cells
            .entry((t.condition.clone(), format!("{:+.1}", t.delta_d)))
            .or_default() += 1;
    }
    assert_eq!(cells.len(), 18);
    for ((condition, _), n) in &cells {
        let expected = match condition.as_str() {
            "real-change" => 24,
            "defocus-only" => 6,
            "defocus-plus-lca" => 12,
            other => panic!("unexpected condition {other}"),
        };
        assert_eq!(*n, expected, "{condition}");
    }
    let by_condition = |name: &str| trials.iter().filter(|t| t.condition == name).count();
    assert_eq!(
        (
            by_condition("real-change"),
            by_condition("defocus-only"),
            by_condition("defocus-plus-lca")
        ),
        (144, 36, 72)
    );
    // Trials are numbered 1..=252, breaks after 63, 126 and 189.
    assert!(trials.iter().enumerate().all(|(i, t)| t.trial == i + 1));
    let breaks: Vec<usize> = trials
        .iter()
        .filter(|t| t.break_after)
        .map(|t| t.trial)
        .collect();
    assert_eq!(breaks, vec![63, 126, 189]);
    // Real Change moves the lens; rendered trials keep it at the fixation power.
    for t in &trials {
        let moved = (t.lens_power_d - t.fixation_lens_power_d).abs() > 1e-9;
        assert_eq!(moved, t.method.is_none(), "trial {}", t.trial);
        assert_eq!(
            t.stimulus,
            match t.method {
                None => "fixation".to_string(),
                Some(m) => image_id(m, t.delta_d, 1),
            }
        );
        assert!((rig.chain.demand_d(t.lens_power_d) - t.stimulus_demand_d).abs() < 1e-9);
    }
}

#[test]
fn a_seed_gives_the_same_order_every_time_and_another_seed_another() {
    let p = study();
    let chain = sim_rig().chain;
    let a = draw(&p, &chain, 2017).unwrap();
    let b = draw(&p, &chain, 2017).unwrap();
    let c = draw(&p, &chain, 2018).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    // The order is stored, and reads back exactly.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("schedule.csv");
    std::fs::write(&path, to_csv(&a)).unwrap();
    let back = read_csv(&path).unwrap();
    assert_eq!(back.len(), a.len());
    for (x, y) in a.iter().zip(&back) {
        assert_eq!(
            (x.trial, &x.condition, x.method, x.delta_d, &x.stimulus),
            (y.trial, &y.condition, y.method, y.delta_d, &y.stimulus)
        );
        assert!((x.lens_power_d - y.lens_power_d).abs() < 1e-6);
    }
}

#[test]
fn the_realized_order_is_pinned_across_releases() {
    // New sessions with the same seed must get the same order on every machine and
    // release; this pins the first trials of the study's order for its seed.
    let p = study();
    let trials = draw(&p, &sim_rig().chain, p.header.seed).unwrap();
    let first: Vec<String> = trials
        .iter()
        .take(6)
        .map(|t| format!("{} {:+.1}", t.condition, t.delta_d))
        .collect();
    assert_eq!(first, PINNED_STUDY_ORDER);
}

/// The study's first six trials for its seed 2017, as first drawn (2026-12-15).
const PINNED_STUDY_ORDER: [&str; 6] = [
    "defocus-plus-lca +1.4",
    "real-change -1.0",
    "defocus-plus-lca -1.0",
    "real-change -1.4",
    "real-change +1.4",
    "defocus-plus-lca +0.6",
];

#[test]
fn blocked_and_counterbalanced_orders_keep_conditions_together() {
    // The resolution protocol's first six conditions (native Real Change and ChromaBlur at
    // five pixel sizes), blocked.
    let whole = std::fs::read_to_string(repo("protocols/resolution.toml")).unwrap();
    let text = whole
        .split("\n[[condition]]\nname = \"real-change-px")
        .next()
        .unwrap()
        .replace("trials = 198", "trials = 108")
        .replace("order = \"full\"", "order = \"counterbalanced\"")
        .replace("every_trials = 66", "between_blocks = true")
        .replace(
            "\"../stimuli/",
            &format!("\"{}/", repo("stimuli").display()),
        );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("blocked.toml");
    std::fs::write(&path, text).unwrap();
    let p = Protocol::load(&path).unwrap();
    assert_eq!(p.order, Order::Counterbalanced);
    let chain = sim_rig().chain;
    let block_orders: Vec<Vec<String>> = (0..6)
        .map(|seed| {
            let trials = draw(&p, &chain, seed).unwrap();
            assert_eq!(trials.len(), 108);
            let mut order: Vec<String> = Vec::new();
            for t in &trials {
                if order.last() != Some(&t.condition) {
                    order.push(t.condition.clone());
                }
            }
            // Each condition's 18 trials form one block, with a break after it.
            assert_eq!(order.len(), 6, "{order:?}");
            let breaks: Vec<usize> = trials
                .iter()
                .filter(|t| t.break_after)
                .map(|t| t.trial)
                .collect();
            assert_eq!(breaks, vec![18, 36, 54, 72, 90]);
            order
        })
        .collect();
    // Every condition comes first for exactly one of six seeds (a Latin square).
    let mut firsts: Vec<&String> = block_orders.iter().map(|o| &o[0]).collect();
    firsts.sort();
    firsts.dedup();
    assert_eq!(firsts.len(), 6);
}

#[test]
fn the_shipped_protocols_are_valid() {
    for name in [
        "demo",
        "chromablur-accommodation",
        "persistence-10s",
        "resolution",
    ] {
        let p = Protocol::load(&repo(&format!("protocols/{name}.toml")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let m = manifest(&p.images());
        p.check_against(&sim_rig(), &m)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        p.check_against(&Rig::load(&repo("hardware/study-rig.toml")).unwrap(), &m)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    assert_eq!(
        Protocol::load(&repo("protocols/persistence-10s.toml"))
            .unwrap()
            .timing
            .stimulus_s,
        10.0
    );
}

#[test]
fn the_perceived_depth_protocol_has_every_pairing_order_and_distance_four_times() {
    let protocol = Protocol::load(&repo("protocols/perceived-depth.toml")).unwrap();
    assert_eq!(protocol.trials, 120);
    let comparison = protocol.comparison.clone().expect("a comparison protocol");
    assert_eq!(comparison.focus_d, [0.5, 1.25, 2.0, 2.75, 3.5]);
    // The pairings of the study's Fig. 13, each bar its first member's share.
    use accom::optics::method::Method::{Chromablur, Conventional, Reverse};
    assert_eq!(
        comparison.pairs,
        [
            (Chromablur, Conventional),
            (Chromablur, Reverse),
            (Reverse, Conventional)
        ]
    );
    // Its stimulus set names every image the protocol shows.
    let spec = accom::stimuli::StimulusSpec::load(&protocol.header.stimuli_spec).unwrap();
    let ids: Vec<&str> = spec.jobs.iter().map(|j| j.id.as_str()).collect();
    // 3 methods × 5 distances at full contrast, Conventional at low contrast at each.
    assert_eq!(ids.len(), 20);
    assert_eq!(protocol.images().len(), 20);
    for image in protocol.images() {
        assert!(
            ids.contains(&image.as_str()),
            "{image} is not built by the set"
        );
    }
    let layers = spec.depth_layers().unwrap().expect("a scene with depth");
    assert!(layers.len() > 50, "{} layers", layers.len());
    let schedule = draw(&protocol, &sim_rig().chain, protocol.header.seed).unwrap();
    assert_eq!(schedule.len(), 120);
    let mut cells = std::collections::BTreeMap::new();
    for t in &schedule {
        let shown = t.comparison.as_ref().unwrap();
        *cells
            .entry((
                format!("{:.2}", t.stimulus_demand_d),
                t.stimulus.clone(),
                shown.second.clone(),
            ))
            .or_insert(0) += 1;
        // Fixation ball and stimuli at one focus distance: the lens does not move.
        assert_eq!(t.lens_power_d, t.fixation_lens_power_d);
        // Between stimuli: the scene rendered conventionally at low contrast.
        let low = format!("conventional_at{:.2}D_c0.25", t.stimulus_demand_d);
        assert_eq!((&shown.first_low, &shown.second_low), (&low, &low));
    }
    // 5 distances × 3 pairs × 2 orders, 4 times each.
    assert_eq!(cells.len(), 30);
    assert!(cells.values().all(|&n| n == 4), "{cells:?}");
    assert_eq!(schedule.iter().filter(|t| t.break_after).count(), 2);
    // The stored schedule reads back the same.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("schedule.csv");
    std::fs::write(&path, to_csv(&schedule)).unwrap();
    // (lens powers are stored to a millionth of a dioptre)
    assert!(to_csv(&read_csv(&path).unwrap()) == to_csv(&schedule));
}

#[test]
fn real_change_at_simulated_pixels_shows_the_pixelated_plane_and_the_set_builds_it() {
    let p = Protocol::load(&repo("protocols/resolution.toml")).unwrap();
    let native = p
        .conditions
        .iter()
        .find(|c| c.name == "real-change")
        .unwrap();
    assert_eq!(native.stimulus_id(1.5, 1.0), "fixation");
    let coarse = p
        .conditions
        .iter()
        .find(|c| c.name == "real-change-px8")
        .unwrap();
    assert_eq!(coarse.stimulus_id(1.5, -0.6), "fixation_px8");
    assert_eq!(coarse.method(), None);
    assert!((coarse.stimulus_demand_d(1.5, -0.6) - 0.9).abs() < 1e-12);
    // Every image the protocol shows is one the shipped set builds, once.
    let spec =
        accom::stimuli::StimulusSpec::load(&repo("stimuli/chromablur-accommodation.toml")).unwrap();
    let ids: Vec<&str> = spec.jobs.iter().map(|j| j.id.as_str()).collect();
    for id in p.images() {
        assert_eq!(ids.iter().filter(|i| **i == id).count(), 1, "{id}");
    }
    let job = spec.jobs.iter().find(|j| j.id == "fixation_px32").unwrap();
    assert_eq!(
        (job.method, job.pixel_block, job.delta_d),
        (Method::RealChange, 32, 0.0)
    );
}

#[test]
fn the_study_set_is_the_papers_search_and_the_admm_alternative_shows_the_same_images() {
    let study =
        accom::stimuli::StimulusSpec::load(&repo("stimuli/chromablur-accommodation.toml")).unwrap();
    assert_eq!(study.solver, accom::render::methods::Solver::WaveSearch);
    let admm =
        accom::stimuli::StimulusSpec::load(&repo("stimuli/chromablur-accommodation-admm.toml"))
            .unwrap();
    assert!(matches!(
        admm.solver,
        accom::render::methods::Solver::Admm { .. }
    ));
    let ids = |spec: &accom::stimuli::StimulusSpec| -> Vec<String> {
        spec.jobs.iter().map(|j| j.id.clone()).collect()
    };
    assert_eq!(ids(&study), ids(&admm));
    for protocol in ["chromablur-accommodation", "resolution"] {
        let p = Protocol::load(&repo(&format!("protocols/{protocol}.toml"))).unwrap();
        for id in p.images() {
            assert!(ids(&admm).contains(&id), "{protocol}: {id}");
        }
    }
}

#[test]
fn a_steady_fixation_start_is_parsed_with_its_ranges_and_its_timeout_after_fixation() {
    let steady = |body: &str| {
        BASE.replace(
            "blank_s = 1.5\n",
            &format!("blank_s = 1.5\n\n[timing.steady_fixation]\n{body}"),
        )
    };
    let p = parse(&steady(
        "steady_s = 0.5\ntolerance_d = 0.2\ntimeout_s = 4.0\n",
    ))
    .unwrap();
    let s = p.timing.steady.unwrap();
    assert_eq!((s.steady_s, s.tolerance_d, s.timeout_s), (0.5, 0.2, 4.0));
    assert!(parse(BASE).unwrap().timing.steady.is_none());
    for (body, line, expected) in [
        (
            "steady_s = 0.5\ntolerance_d = 5.0\ntimeout_s = 4.0\n",
            "line 14",
            "tolerance_d",
        ),
        (
            "steady_s = 0.0\ntolerance_d = 0.2\ntimeout_s = 4.0\n",
            "line 13",
            "steady_s",
        ),
        // No longer than the shortest fixation (0.5 s): it could never wait.
        (
            "steady_s = 0.5\ntolerance_d = 0.2\ntimeout_s = 0.5\n",
            "line 15",
            "longer than timing.fixation_s",
        ),
        ("steady_s = 0.5\ntolerance_d = 0.2\n", "", "timeout_s"),
    ] {
        let e = error_of(&steady(body));
        assert!(e.contains(line) && e.contains(expected), "{body}: {e}");
    }
}

#[test]
fn the_steady_start_study_protocol_runs_the_study_trials_in_the_study_order() {
    let steady = Protocol::load(&repo("protocols/chromablur-accommodation-steady.toml")).unwrap();
    let p = study();
    let rig = sim_rig();
    assert_eq!(
        draw(&steady, &rig.chain, steady.header.seed).unwrap(),
        draw(&p, &rig.chain, p.header.seed).unwrap()
    );
    let s = steady.timing.steady.unwrap();
    assert_eq!((s.steady_s, s.tolerance_d, s.timeout_s), (0.5, 0.25, 3.0));
    assert_eq!(
        (
            steady.timing.fixation_s,
            steady.timing.stimulus_s,
            steady.timing.blank_s
        ),
        (0.5, p.timing.stimulus_s, p.timing.blank_s)
    );
}

/// Both schemas come from one parse of the text: a comparison protocol's unknown field
/// names its line as an accommodation protocol's does.
#[test]
fn a_comparison_protocols_unknown_field_names_its_line() {
    let text = std::fs::read_to_string(repo("protocols/perceived-depth.toml")).unwrap();
    let line = text.lines().position(|l| l.starts_with("seed =")).unwrap() + 1;
    let e = error_of(&text.replace("seed = 2017\n", "seed = 2017\nsede = 4\n"));
    assert!(
        e.contains(&format!("line {}", line + 1)) && e.contains("sede"),
        "{e}"
    );
}

/// The perceived-depth scene's parameters as its manifest records them (the ball at each
/// image's focus, or not).
fn chessboard_parameters(ball_at_focus: bool) -> serde_json::Value {
    serde_json::json!({"scene": {"Chessboard": {"board": {"ball_at_focus": ball_at_focus}}}})
}

#[test]
fn a_follow_fixation_condition_moves_the_lens_with_the_ball_and_shows_the_scene_for_it() {
    let p = Protocol::load(&repo("protocols/follow-fixation.toml")).unwrap();
    let c = &p.conditions[0];
    assert_eq!(c.method(), Some(Method::Chromablur));
    assert_eq!(c.fixation_id(p.fixation_d), "chromablur_at2.00D");
    assert_eq!(c.stimulus_id(p.fixation_d, -0.75), "chromablur_at1.25D");
    assert_eq!(c.stimulus_demand_d(p.fixation_d, 1.5), 3.5);
    let ids = p.images();
    assert_eq!(
        &ids[..3],
        [
            "chromablur_at2.00D",
            "conventional_at2.00D",
            "reverse_at2.00D"
        ],
        "fixation images first"
    );
    assert!(!ids.iter().any(|id| id == "fixation"), "{ids:?}");
    let mut m = manifest(&ids);
    m.parameters = chessboard_parameters(true);
    p.check_against(&sim_rig(), &m).unwrap();

    // The schedule: the lens at the ball in both phases, the scene in both, and
    // schedule.csv keeps the fixation image through a resume.
    let schedule = draw(&p, &sim_rig().chain, 7).unwrap();
    let chain = sim_rig().chain;
    for t in &schedule {
        let focus_d = 2.0 + t.delta_d;
        let method = t.method.unwrap().name();
        assert_eq!(t.fixation_image(), format!("{method}_at2.00D"));
        assert_eq!(t.stimulus, format!("{method}_at{focus_d:.2}D"));
        assert!((chain.demand_d(t.lens_power_d) - focus_d).abs() < 1e-6);
        assert!((chain.demand_d(t.fixation_lens_power_d) - 2.0).abs() < 1e-6);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("schedule.csv");
    std::fs::write(&path, to_csv(&schedule)).unwrap();
    let back = read_csv(&path).unwrap();
    let images = |s: &[accom::record::schedule::Trial]| -> Vec<(String, String)> {
        s.iter()
            .map(|t| (t.fixation_image().to_string(), t.stimulus.clone()))
            .collect()
    };
    assert_eq!(images(&back), images(&schedule));
}

#[test]
fn a_follow_fixation_condition_needs_a_ball_at_focus_and_every_image_it_shows() {
    let p = Protocol::load(&repo("protocols/follow-fixation.toml")).unwrap();
    let ids = p.images();
    let refused = |m: &Manifest| p.check_against(&sim_rig(), m).unwrap_err().to_string();
    let mut no_ball = manifest(&ids);
    no_ball.parameters = chessboard_parameters(false);
    let e = refused(&no_ball);
    assert!(
        e.contains("ball_at_focus = true") && e.contains("condition.kind"),
        "{e}"
    );
    let mut missing = manifest(
        &ids.iter()
            .filter(|id| *id != "reverse_at3.50D")
            .cloned()
            .collect::<Vec<_>>(),
    );
    missing.parameters = chessboard_parameters(true);
    let e = refused(&missing);
    assert!(
        e.contains("\"reverse_at3.50D\"") && e.contains("3.50"),
        "{e}"
    );

    let condition = |extra: &str| {
        BASE.replace("trials = 4", "trials = 3").replace(
            "kind = \"rendered\"\nmethod = \"chromablur\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1",
            &format!("kind = \"follow-fixation\"\n{extra}deltas_d = [1.0]\nrepeats = 1"),
        )
    };
    assert!(parse(&condition("method = \"chromablur\"\n")).is_ok());
    let e = error_of(&condition(""));
    assert!(e.contains("follow-fixation condition needs method"), "{e}");
    let e = error_of(&condition("method = \"chromablur\"\npixel_block = 4\n"));
    assert!(
        e.contains("condition.pixel_block") && e.contains("native pixels"),
        "{e}"
    );
}

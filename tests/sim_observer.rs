//! The simulated subject looks at the screen: sessions on the simulated rig with a
//! textured and a uniform stimulus set, measured as a lab would (`accom extract`, `accom
//! export`). The eye is never told a method; what it does comes from the images.

mod common;
use common::{build_small_set, measured_responses, run_sim_session};
use std::collections::BTreeMap;
use std::path::Path;

/// Builds a 192×108 set (Tikhonov, fast) of the scene with `rms_contrast`, runs a 10-trial
/// protocol of five conditions at ±1 D on the simulated rig, extracts and exports it, and
/// returns the mean response per (condition, delta).
fn responses(dir: &Path, rms_contrast: f64) -> BTreeMap<(String, String), f64> {
    build_small_set(
        dir,
        &format!("kind = \"texture\"\nseed = 3\nrms_contrast = {rms_contrast}\n"),
        "[[group]]\nname = \"g\"\nmethods = [\"conventional\", \"chromablur\", \"reverse\"]\n\
         deltas_d = [-1.0, 1.0]\nfixation = true\n\n\
         [[group]]\nname = \"coarse\"\nmethods = [\"chromablur\"]\ndeltas_d = [-1.0, 1.0]\n\
         pixel_blocks = [16]\n",
    );
    let rendered = |name: &str, method: &str, block: usize| {
        format!(
            "[[condition]]\nname = \"{name}\"\nkind = \"rendered\"\nmethod = \"{method}\"\n\
             pixel_block = {block}\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n\n"
        )
    };
    std::fs::write(
        dir.join("protocol.toml"),
        format!(
            "name = \"observer\"\nstimuli = \"set.toml\"\nseed = 4\nfixation_d = 1.5\ntrials = 10\n\n\
             [timing]\nfixation_s = 2.0\nstimulus_s = 3.0\nblank_s = 0.5\n\n\
             [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n\n\
             {}{}{}{}",
            rendered("defocus-only", "conventional", 1),
            rendered("chromablur", "chromablur", 1),
            rendered("reverse", "reverse", 1),
            rendered("chromablur-coarse", "chromablur", 16),
        ),
    )
    .unwrap();
    let session = run_sim_session(dir, "protocol.toml", "s1");
    measured_responses(dir, &session)
}

#[test]
fn the_simulated_eye_follows_the_retinal_image_not_the_label() {
    let textured = tempfile::tempdir().unwrap();
    let r = responses(textured.path(), 0.2);
    let at = |c: &str, d: &str| r[&(c.to_string(), d.to_string())];
    eprintln!("textured: {r:?}");
    // Real Change and ChromaBlur: the sign of the change.
    for c in ["real-change", "chromablur"] {
        assert!(at(c, "1") > 0.25, "{c} +1: {}", at(c, "1"));
        assert!(at(c, "-1") < -0.25, "{c} -1: {}", at(c, "-1"));
    }
    // Defocus Only: none.
    for d in ["1", "-1"] {
        assert!(
            at("defocus-only", d).abs() < 0.2,
            "defocus only {d}: {}",
            at("defocus-only", d)
        );
    }
    // Reverse ChromaBlur: the wrong sign.
    assert!(
        at("reverse", "1") < -0.1,
        "reverse +1: {}",
        at("reverse", "1")
    );
    assert!(
        at("reverse", "-1") > 0.1,
        "reverse -1: {}",
        at("reverse", "-1")
    );
    // Coarse simulated pixels (17.6 arcmin): weaker than native ChromaBlur.
    let span = |c: &str| at(c, "1") - at(c, "-1");
    assert!(
        span("chromablur-coarse") < 0.8 * span("chromablur"),
        "coarse {} vs native {}",
        span("chromablur-coarse"),
        span("chromablur")
    );

    // A uniform field: nothing to focus on, no response in any condition.
    let flat = tempfile::tempdir().unwrap();
    let r = responses(flat.path(), 0.0);
    eprintln!("uniform: {r:?}");
    for ((c, d), v) in &r {
        assert!(v.abs() < 0.2, "uniform field, {c} {d}: {v}");
    }
}

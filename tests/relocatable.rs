//! accom from any folder: a lab laid out like the repository (protocols/, stimuli/,
//! hardware/) copied somewhere else, and accom run from a third folder, finds every file
//! through the protocol that names it; `ACCOM_HOME` overrides where `--sim` looks; the
//! commands that need only a display use the study rig built into accom.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const REPO: &str = env!("CARGO_MANIFEST_DIR");

/// accom run in `cwd`, with `ACCOM_HOME` unset unless the test sets it.
fn accom(cwd: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_accom"));
    c.current_dir(cwd).env_remove("ACCOM_HOME");
    c
}

fn ok(c: &mut Command) -> Output {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{c:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A lab in `root` whose stimulus set names `rig_file` in its own `hardware/`.
fn lab(root: &Path, rig_file: &str) -> PathBuf {
    for dir in ["protocols", "stimuli", "hardware"] {
        std::fs::create_dir_all(root.join(dir)).unwrap();
    }
    for file in [
        "sim-rig.toml",
        "sim-autorefractor-calibration.toml",
        "study-rig.toml",
    ] {
        std::fs::copy(
            Path::new(REPO).join("hardware").join(file),
            root.join("hardware").join(file),
        )
        .unwrap();
    }
    std::fs::write(
        root.join("stimuli/tiny.toml"),
        format!(
            "name = \"tiny\"\nrig = \"../hardware/{rig_file}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n\
             [scene]\nkind = \"texture\"\nseed = 1\n\n[solver]\nmethod = \"tikhonov\"\n\n\
             [[group]]\nname = \"g\"\nmethods = [\"chromablur\"]\ndeltas_d = [-1.0, 1.0]\nfixation = true\n"
        ),
    )
    .unwrap();
    let protocol = root.join("protocols/tiny.toml");
    std::fs::write(
        &protocol,
        "name = \"tiny\"\nstimuli = \"../stimuli/tiny.toml\"\nseed = 3\nfixation_d = 1.5\ntrials = 4\n\n\
         [timing]\nfixation_s = 0.5\nstimulus_s = 0.5\nblank_s = 0.5\n\n\
         [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n\n\
         [[condition]]\nname = \"defocus-plus-lca\"\nkind = \"rendered\"\nmethod = \"chromablur\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n",
    )
    .unwrap();
    protocol
}

fn only_session(out: &Path) -> PathBuf {
    let subject = out.join("s");
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&subject)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs.pop().unwrap()
}

fn stored_rig(session: &Path) -> PathBuf {
    let text = std::fs::read_to_string(session.join("session.toml")).unwrap();
    let value: toml::Value = toml::from_str(&text).unwrap();
    PathBuf::from(value["rig"]["path"].as_str().unwrap())
}

/// Builds the lab's stimuli and runs `protocol --sim` from `elsewhere`; checks the session
/// ran on the lab's own simulated rig and returns its folder.
fn build_and_run_on_the_lab_sim_rig(root: &Path, elsewhere: &Path, protocol: &Path) -> PathBuf {
    ok(accom(elsewhere)
        .args(["stimuli", "build"])
        .arg(root.join("stimuli/tiny.toml")));
    ok(accom(elsewhere).arg("run").arg(protocol).args([
        "--sim",
        "--subject",
        "s",
        "--out",
        "sessions",
    ]));
    let session = only_session(&elsewhere.join("sessions"));
    let lab_rig = root.join("hardware/sim-rig.toml").canonicalize().unwrap();
    assert_eq!(stored_rig(&session), lab_rig);
    session
}

#[test]
fn a_lab_elsewhere_runs_extracts_exports_and_replays_from_a_third_folder() {
    let (root, elsewhere) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let protocol = lab(root.path(), "sim-rig.toml");
    let session = build_and_run_on_the_lab_sim_rig(root.path(), elsewhere.path(), &protocol);
    ok(accom(elsewhere.path()).arg("extract").arg(&session));
    ok(accom(elsewhere.path()).arg("export").arg(&session));
    let traces = std::fs::read_to_string(session.join("derived/traces.csv")).unwrap();
    assert!(traces.lines().count() > 1, "{traces}");
    ok(accom(elsewhere.path())
        .args(["replay", "--sim"])
        .arg(&session));
}

#[test]
fn sim_finds_the_simulated_rig_beside_a_real_one_and_honours_accom_home() {
    let (root, elsewhere) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // The stimulus set was made for the study (real) rig: --sim takes sim-rig.toml beside it.
    let protocol = lab(root.path(), "study-rig.toml");
    build_and_run_on_the_lab_sim_rig(root.path(), elsewhere.path(), &protocol);
    // ACCOM_HOME without hardware/sim-rig.toml: refused as bad input, naming where it looked.
    let empty = tempfile::tempdir().unwrap();
    let out = accom(elsewhere.path())
        .env("ACCOM_HOME", empty.path())
        .arg("run")
        .arg(&protocol)
        .args(["--sim", "--subject", "t", "--out", "sessions"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("ACCOM_HOME") && stderr.contains("hardware/sim-rig.toml"),
        "{stderr}"
    );
    assert!(!elsewhere.path().join("sessions/t").exists());
    // ACCOM_HOME naming the lab: its simulated rig.
    ok(accom(elsewhere.path())
        .env("ACCOM_HOME", root.path())
        .arg("run")
        .arg(&protocol)
        .args(["--sim", "--subject", "u", "--out", "other"]));
}

#[test]
fn display_only_commands_use_the_built_in_study_rig() {
    let elsewhere = tempfile::tempdir().unwrap();
    let out = ok(accom(elsewhere.path()).args([
        "stimuli",
        "report",
        "--skip-speed",
        "--defocus-step",
        "1.0",
        "--out",
        "report",
    ]));
    assert!(out.status.success());
    assert!(
        std::fs::read_dir(elsewhere.path().join("report"))
            .unwrap()
            .next()
            .is_some()
    );
}

/// The first session folder under `out/s` once its journal has a `trial_end`.
fn session_after_first_trial(out: &Path) -> PathBuf {
    for _ in 0..600 {
        if let Some(dir) = std::fs::read_dir(out.join("s"))
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .find(|p| p.is_dir() && p.join("events.jsonl").is_file())
            && std::fs::read_to_string(dir.join("events.jsonl"))
                .is_ok_and(|j| j.contains("\"kind\":\"trial_end\""))
        {
            return dir;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    panic!("no trial ended under {}", out.display());
}

#[test]
fn a_set_rebuilt_from_another_folder_leaves_the_manifest_and_a_resume_as_they_were() {
    let (root, elsewhere) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let protocol = lab(root.path(), "sim-rig.toml");
    ok(accom(elsewhere.path())
        .args(["stimuli", "build"])
        .arg(root.path().join("stimuli/tiny.toml")));
    let manifest_path = root.path().join("stimuli/tiny/manifest.json");
    let manifest = std::fs::read(&manifest_path).unwrap();
    let parsed: serde_json::Value = serde_json::from_slice(&manifest).unwrap();
    assert_eq!(parsed["format"], 1);
    assert_eq!(parsed["spec"], "../tiny.toml", "relative to the manifest");
    assert_eq!(parsed["rig"], "../../hardware/sim-rig.toml");
    assert!(
        parsed["parameters"]["display"]["width_px"].is_u64(),
        "{parsed}"
    );
    // A session stopped after its first trial.
    let child = accom(elsewhere.path())
        .arg("run")
        .arg(&protocol)
        .args([
            "--sim",
            "--subject",
            "s",
            "--out",
            "sessions",
            "--speed",
            "4",
        ])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let session = session_after_first_trial(&elsewhere.path().join("sessions"));
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(143));
    // The same set built again from inside the lab, by a relative path.
    let inside = root.path().join("protocols");
    let rebuilt = ok(accom(&inside).args(["stimuli", "build", "../stimuli/tiny.toml"]));
    let said = String::from_utf8_lossy(&rebuilt.stderr) + String::from_utf8_lossy(&rebuilt.stdout);
    assert!(said.contains("built 0 images"), "{said}");
    assert!(
        std::fs::read(&manifest_path).unwrap() == manifest,
        "the manifest changed: {}",
        String::from_utf8_lossy(&std::fs::read(&manifest_path).unwrap())
    );
    ok(accom(root.path()).args(["run", "--resume"]).arg(&session));
    let journal = std::fs::read_to_string(session.join("events.jsonl")).unwrap();
    assert!(journal.contains("\"status\":\"complete\""), "{journal}");
}

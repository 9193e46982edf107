//! A temporary lab on the simulated rig: a tiny stimulus set, a protocol, and `accom`
//! run from the repository.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use super::only_session_dir;

pub(crate) fn accom() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_accom"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

pub(crate) fn run_ok(c: &mut Command) -> Output {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{:?} failed: {}",
        c,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `accom run --resume DIR`, which must succeed.
pub(crate) fn resume_ok(dir: &Path) -> Output {
    run_ok(accom().args(["run", "--resume"]).arg(dir))
}

/// Builds `DIR/tiny.toml`, a 64×36 set for the simulated rig of `methods` at `deltas_d`
/// (TOML arrays), solved by Tikhonov so it builds in a second.
pub(crate) fn build_tiny_set(dir: &Path, methods: &str, deltas_d: &str) {
    let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml");
    std::fs::write(
        dir.join("tiny.toml"),
        format!(
            "name = \"tiny\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n[scene]\nkind = \"texture\"\nseed = 1\n\n\
             [solver]\nmethod = \"tikhonov\"\n\n[[group]]\nname = \"g\"\nmethods = {methods}\n\
             deltas_d = {deltas_d}\nfixation = true\n",
            rig.display()
        ),
    )
    .unwrap();
    run_ok(
        accom()
            .args(["stimuli", "build"])
            .arg(dir.join("tiny.toml")),
    );
}

/// A temporary lab: a 64×36 stimulus set and a protocol of `repeats` per cell.
pub(crate) struct Lab {
    pub dir: tempfile::TempDir,
}

impl Lab {
    pub(crate) fn new(repeats: usize, stimulus_s: f64) -> Lab {
        Lab::with_fixation(repeats, 0.5, stimulus_s)
    }

    pub(crate) fn with_fixation(repeats: usize, fixation_s: f64, stimulus_s: f64) -> Lab {
        let dir = tempfile::tempdir().unwrap();
        build_tiny_set(
            dir.path(),
            r#"["conventional", "chromablur"]"#,
            "[-1.0, 1.0]",
        );
        let trials = 6 * repeats;
        std::fs::write(
            dir.path().join("protocol.toml"),
            format!(
                "name = \"tiny\"\nstimuli = \"tiny.toml\"\nseed = 9\nfixation_d = 1.5\ntrials = {trials}\n\n\
                 [timing]\nfixation_s = {fixation_s}\nstimulus_s = {stimulus_s}\nblank_s = 0.5\n\n[breaks]\nevery_trials = 4\n\n\
                 [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = {repeats}\n\n\
                 [[condition]]\nname = \"defocus-plus-lca\"\nkind = \"rendered\"\nmethod = \"chromablur\"\ndeltas_d = [-1.0, 1.0]\nrepeats = {repeats}\n\n\
                 [[condition]]\nname = \"defocus-only\"\nkind = \"rendered\"\nmethod = \"conventional\"\ndeltas_d = [-1.0, 1.0]\nrepeats = {repeats}\n"
            ),
        )
        .unwrap();
        Lab { dir }
    }

    pub(crate) fn protocol(&self) -> PathBuf {
        self.dir.path().join("protocol.toml")
    }

    pub(crate) fn sessions(&self) -> PathBuf {
        self.dir.path().join("sessions")
    }

    pub(crate) fn run(&self, extra: &[&str]) -> Command {
        let mut c = accom();
        c.arg("run")
            .arg(self.protocol())
            .args(["--sim", "--subject", "s1", "--out"])
            .arg(self.sessions())
            .args(extra);
        c
    }

    pub(crate) fn session_dir(&self) -> PathBuf {
        only_session_dir(&self.sessions().join("s1"))
    }
}

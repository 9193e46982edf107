//! What the window tests share: an Xvfb server per test, the window rig, a tiny session
//! in it and the real-rig variant (the lens emulator on a pseudo-terminal, a clip as the
//! camera). They need `xvfb x11-apps imagemagick xdotool` (scripts/test.sh installs them).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use accom::hardware::display::encoding::DisplayEncoding;
use serde_json::Value;

use super::{accom_in, ok};

pub(crate) const WIDTH: usize = 320;
pub(crate) const HEIGHT: usize = 240;
pub(crate) const GAMMA: [f64; 3] = [2.2, 2.0, 2.4];
pub(crate) const PATCH_PX: usize = 16;
pub(crate) const INSTALL: &str =
    "apt-get install xvfb x11-apps imagemagick xdotool (scripts/test.sh does)";

/// An Xvfb server on a free display number, killed on drop.
pub(crate) struct Xvfb {
    child: Child,
    pub(crate) display: String,
}

impl Xvfb {
    pub(crate) fn start() -> Xvfb {
        // Xvfb picks a free display itself and writes its number once it accepts
        // connections (tests run in parallel; choosing a number here would race).
        let mut child = Command::new("Xvfb")
            .args([
                "-displayfd",
                "1",
                "-screen",
                "0",
                &format!("{WIDTH}x{HEIGHT}x24"),
            ])
            .args(["-nolisten", "tcp"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start Xvfb ({e}): {INSTALL}"));
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(child.stdout.take().unwrap()),
            &mut line,
        )
        .unwrap();
        let n: u32 = line
            .trim()
            .parse()
            .unwrap_or_else(|_| panic!("Xvfb did not start (it wrote {line:?})"));
        Xvfb {
            child,
            display: format!(":{n}"),
        }
    }

    pub(crate) fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("DISPLAY", &self.display);
        c
    }

    pub(crate) fn accom(&self) -> Command {
        let mut c = self.command(env!("CARGO_BIN_EXE_accom"));
        c.current_dir(env!("CARGO_MANIFEST_DIR"));
        c
    }

    /// The whole screen as RGB.
    pub(crate) fn screenshot(&self) -> Vec<[u8; 3]> {
        let xwd = self
            .command("xwd")
            .args(["-root", "-silent"])
            .output()
            .unwrap_or_else(|e| panic!("xwd ({e}): {INSTALL}"));
        assert!(xwd.status.success(), "xwd failed");
        // Debian's ImageMagick by its full path (another `convert` may come first on PATH).
        let mut convert = Command::new("/usr/bin/convert")
            .args(["xwd:-", "ppm:-"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("convert ({e}): {INSTALL}"));
        convert
            .stdin
            .take()
            .unwrap()
            .write_all(&xwd.stdout)
            .unwrap();
        let ppm = convert.wait_with_output().unwrap();
        assert!(ppm.status.success(), "convert failed");
        let image = image::load_from_memory(&ppm.stdout).unwrap().to_rgb8();
        assert_eq!(
            (image.width() as usize, image.height() as usize),
            (WIDTH, HEIGHT)
        );
        image.pixels().map(|p| p.0).collect()
    }

    /// Screenshots until `ready` holds (the window has opened and shows what it should);
    /// fails if `child` ends first or nothing shows within 60 s.
    pub(crate) fn screenshot_when(
        &self,
        child: &mut Child,
        ready: impl Fn(&[[u8; 3]]) -> bool,
    ) -> Vec<[u8; 3]> {
        let start = Instant::now();
        loop {
            let shot = self.screenshot();
            if ready(&shot) {
                return shot;
            }
            if let Ok(Some(status)) = child.try_wait() {
                let mut stderr = String::new();
                std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
                panic!("accom ended ({status}) before the window showed: {stderr}");
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "the window did not show the expected pixels within 60 s"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    pub(crate) fn key(&self, key: &str) {
        let out = self
            .command("xdotool")
            .args(["key", key])
            .output()
            .unwrap_or_else(|e| panic!("xdotool ({e}): {INSTALL}"));
        assert!(out.status.success(), "xdotool key {key} failed");
    }
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub(crate) fn encoding() -> DisplayEncoding {
    DisplayEncoding::gamma(GAMMA).unwrap()
}

/// The simulated rig, but with a window of the Xvfb screen's size.
pub(crate) fn window_rig(dir: &Path) -> PathBuf {
    let sim = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml"),
    )
    .unwrap();
    let text = sim
        .replace("width_px = 1920", &format!("width_px = {WIDTH}"))
        .replace("height_px = 1080", &format!("height_px = {HEIGHT}"))
        .replace(
            "gamma = [2.2, 2.2, 2.2]",
            &format!(
                "gamma = [{}, {}, {}]\npresenter = \"window\"\nmonitor = 0\nphotodiode_px = {PATCH_PX}",
                GAMMA[0], GAMMA[1], GAMMA[2]
            ),
        )
        .replace(
            "calibration = \"sim-autorefractor-calibration.toml\"",
            "",
        );
    assert!(text.contains("presenter = \"window\""));
    let path = dir.join("window-rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

pub(crate) fn finished(child: Child) -> Output {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "accom failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

pub(crate) fn journal(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// A tiny stimulus set and protocol for the window rig: 6 trials, a break after 3.
pub(crate) fn tiny_lab(dir: &Path, rig: &Path) -> PathBuf {
    std::fs::write(
        dir.join("tiny.toml"),
        format!(
            "name = \"tiny\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n[scene]\nkind = \"texture\"\nseed = 1\n\n\
             [solver]\nmethod = \"tikhonov\"\n\n[[group]]\nname = \"g\"\nmethods = [\"conventional\", \"chromablur\"]\n\
             deltas_d = [-1.0, 1.0]\nfixation = true\n",
            rig.display()
        ),
    )
    .unwrap();
    let built = Command::new(env!("CARGO_BIN_EXE_accom"))
        .args(["stimuli", "build"])
        .arg(dir.join("tiny.toml"))
        .output()
        .unwrap();
    assert!(
        built.status.success(),
        "{}",
        String::from_utf8_lossy(&built.stderr)
    );
    let protocol = dir.join("protocol.toml");
    std::fs::write(
        &protocol,
        "name = \"tiny\"\nstimuli = \"tiny.toml\"\nseed = 9\nfixation_d = 1.5\ntrials = 6\n\n\
         [timing]\nfixation_s = 0.5\nstimulus_s = 0.5\nblank_s = 0.5\n\n[breaks]\nevery_trials = 3\n\n\
         [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n\n\
         [[condition]]\nname = \"defocus-plus-lca\"\nkind = \"rendered\"\nmethod = \"chromablur\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n\n\
         [[condition]]\nname = \"defocus-only\"\nkind = \"rendered\"\nmethod = \"conventional\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n",
    )
    .unwrap();
    protocol
}

pub(crate) fn session_dir(sessions: &Path) -> Option<PathBuf> {
    std::fs::read_dir(sessions.join("s1"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.is_dir())
}

/// Waits until the session's journal has an event of `kind`.
pub(crate) fn wait_for(child: &mut Child, sessions: &Path, kind: &str) -> PathBuf {
    let start = Instant::now();
    loop {
        if let Ok(Some(status)) = child.try_wait() {
            let mut stderr = String::new();
            std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut stderr).unwrap();
            panic!("accom ended ({status}) before a {kind} event: {stderr}");
        }
        if let Some(dir) = session_dir(sessions)
            && journal(&dir).iter().any(|e| e["kind"] == kind)
        {
            return dir;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "no {kind} event within 60 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `accom run PROTOCOL --rig RIG --subject s1 --out SESSIONS` on the X server.
pub(crate) fn start_session(x: &Xvfb, protocol: &Path, rig: &Path, sessions: &Path) -> Child {
    x.accom()
        .arg("run")
        .arg(protocol)
        .arg("--rig")
        .arg(rig)
        .args(["--subject", "s1", "--out"])
        .arg(sessions)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The window rig made real: the lens on a serial port (the emulator as its own process,
/// on a pseudo-terminal), the camera's source given by `camera` (its `[camera]` lines, e.g.
/// [`clip_camera`]), no simulated subject.
pub(crate) fn real_rig(dir: &Path, lens_port: &Path, camera: &str) -> PathBuf {
    let window = std::fs::read_to_string(window_rig(dir)).unwrap();
    let before_subject = &window[..window.find("\n[subject]").unwrap()];
    let text = before_subject
        .replace(
            "port = \"sim\"",
            &format!("port = \"{}\"", lens_port.display()),
        )
        .replace("source = \"sim\"", camera)
        .replace("format = \"vga\"", "")
        .replace("appearance_seed = 3", "");
    let path = dir.join("real-rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The `[camera]` lines that play `clip` as a live camera.
pub(crate) fn clip_camera(clip: &Path) -> String {
    format!("source = \"clip\"\nclip = \"{}\"", clip.display())
}

/// A clip of `frames` simulated autorefractor frames in `dir/clip`.
pub(crate) fn sim_clip(dir: &Path, frames: usize) -> PathBuf {
    let clip = dir.join("clip");
    ok(&accom_in(
        dir,
        &[
            "sim-frames",
            "--frames",
            &frames.to_string(),
            "--out",
            clip.to_str().unwrap(),
        ],
    ));
    clip
}

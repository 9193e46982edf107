//! The stimulus window under Xvfb: what reaches the screen is the gamma-encoded stimulus,
//! flips are timed and journaled, keys sent with xdotool reach the session, and the LUT
//! procedure records typed readings. Each test starts its own X server; they need
//! `xvfb x11-apps imagemagick xdotool` (scripts/test.sh and .ci/run install them).
#![cfg(feature = "window")]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use accom::hardware::display::encoding::DisplayEncoding;
use accom::hardware::display::patterns::{step_level, steps_cell};
use serde_json::Value;

mod common;
use common::{accom_in, ok};

const WIDTH: usize = 320;
const HEIGHT: usize = 240;
const GAMMA: [f64; 3] = [2.2, 2.0, 2.4];
const PATCH_PX: usize = 16;
const INSTALL: &str = "apt-get install xvfb x11-apps imagemagick xdotool (scripts/test.sh does)";

/// An Xvfb server on a free display number, killed on drop.
struct Xvfb {
    child: Child,
    display: String,
}

impl Xvfb {
    fn start() -> Xvfb {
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

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("DISPLAY", &self.display);
        c
    }

    fn accom(&self) -> Command {
        let mut c = self.command(env!("CARGO_BIN_EXE_accom"));
        c.current_dir(env!("CARGO_MANIFEST_DIR"));
        c
    }

    /// The whole screen as RGB.
    fn screenshot(&self) -> Vec<[u8; 3]> {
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
    fn screenshot_when(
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

    fn key(&self, key: &str) {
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

fn encoding() -> DisplayEncoding {
    DisplayEncoding::gamma(GAMMA).unwrap()
}

/// The simulated rig, but with a window of the Xvfb screen's size.
fn window_rig(dir: &Path) -> PathBuf {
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

fn finished(child: Child) -> Output {
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "accom failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn the_steps_pattern_reaches_the_screen_gamma_encoded() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let steps = 8;
    // Shown until Escape (a loaded machine may take seconds to start the window).
    let mut child = x
        .accom()
        .args(["display", "test", "--pattern", "steps", "--seconds", "300"])
        .args(["--steps", &steps.to_string(), "--rig"])
        .arg(&rig)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let enc = encoding();
    let expected = |px: usize, py: usize| {
        let (band, k) = steps_cell(px, py, WIDTH, HEIGHT, steps);
        let v = step_level(k, steps);
        let level = match band {
            0 => [v, 0.0, 0.0],
            1 => [0.0, v, 0.0],
            2 => [0.0, 0.0, v],
            _ => [v; 3],
        };
        [0, 1, 2].map(|p| enc.code_for(p, level[p]))
    };
    let shot = x.screenshot_when(&mut child, |s| {
        s[HEIGHT / 2 * WIDTH + WIDTH - 1] == expected(WIDTH - 1, HEIGHT / 2)
    });
    let mut checked = 0;
    for py in (0..HEIGHT).step_by(7) {
        for px in (0..WIDTH).step_by(5) {
            if px < PATCH_PX && py < PATCH_PX {
                let v = shot[py * WIDTH + px];
                assert!(v == [0; 3] || v == [255; 3], "patch pixel {v:?}");
                continue;
            }
            assert_eq!(
                shot[py * WIDTH + px],
                expected(px, py),
                "pixel ({px}, {py})"
            );
            checked += 1;
        }
    }
    assert!(checked > 2000);
    // The encoding is not the identity: a mid step is brighter than its linear level.
    let (_, k) = steps_cell(100, 10, WIDTH, HEIGHT, steps);
    assert!(f64::from(shot[10 * WIDTH + 100][0]) > 255.0 * step_level(k, steps) + 40.0);
    // Escape stops the test; the statistics follow (after at least a second of ticks).
    std::thread::sleep(Duration::from_millis(1000));
    x.key("Escape");
    let out = finished(child);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let field = |after: &str| -> f64 {
        stdout
            .split(after)
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no {after:?} in {stdout}"))
    };
    assert!(field("frame intervals: ") >= 30.0, "{stdout}");
    assert!((field(", mean ") - 1000.0 / 60.0).abs() < 2.0, "{stdout}");
    assert!(stdout.contains("late (> 1.5 periods)"), "{stdout}");
}

#[test]
fn the_grating_alternates_full_codes_beside_the_encoded_half_grey() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let mut child = x
        .accom()
        .args([
            "display",
            "test",
            "--pattern",
            "grating",
            "--seconds",
            "300",
            "--rig",
        ])
        .arg(&rig)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let enc = encoding();
    let grey = [0, 1, 2].map(|p| enc.code_for(p, 0.5));
    // Half grey through γ 2.2, 2.0 and 2.4.
    assert_eq!(grey, [186, 180, 191]);
    let shot = x.screenshot_when(&mut child, |s| s[100 * WIDTH + 300] == grey);
    for py in PATCH_PX..HEIGHT {
        for px in 0..WIDTH {
            let v = shot[py * WIDTH + px];
            let want = if px >= WIDTH / 2 {
                grey
            } else if py < HEIGHT / 2 {
                [if px % 2 == 1 { 255 } else { 0 }; 3]
            } else {
                [if py % 2 == 1 { 255 } else { 0 }; 3]
            };
            assert_eq!(v, want, "pixel ({px}, {py})");
        }
    }
    x.key("Escape");
    finished(child);
}

fn journal(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// A tiny stimulus set and protocol for the window rig: 6 trials, a break after 3.
fn tiny_lab(dir: &Path, rig: &Path) -> PathBuf {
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

fn session_dir(sessions: &Path) -> Option<PathBuf> {
    std::fs::read_dir(sessions.join("s1"))
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.is_dir())
}

/// Waits until the session's journal has an event of `kind`.
fn wait_for(child: &mut Child, sessions: &Path, kind: &str) -> PathBuf {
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
fn start_session(x: &Xvfb, protocol: &Path, rig: &Path, sessions: &Path) -> Child {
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

#[test]
fn a_session_in_the_window_waits_for_the_space_bar_and_journals_its_flips() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let protocol = tiny_lab(dir.path(), &rig);
    let sessions = dir.path().join("sessions");
    let mut child = start_session(&x, &protocol, &rig, &sessions);
    let session = wait_for(&mut child, &sessions, "break_start");
    // The break screen: the stimuli's mean grey, encoded, around the message.
    let shot = x.screenshot();
    let corner = shot[(HEIGHT - 2) * WIDTH + WIDTH - 2];
    let enc = encoding();
    let decoded: Vec<f64> = (0..3)
        .map(|p| enc.level_at(p, f64::from(corner[p])))
        .collect();
    // One grey: every primary decodes to the same linear level (within a code's step).
    assert!(
        (decoded[0] - decoded[1]).abs() < 0.01 && (decoded[1] - decoded[2]).abs() < 0.01,
        "{corner:?} decodes to {decoded:?}"
    );
    // The message is drawn: some pixels are brighter than the grey.
    assert!(shot.iter().filter(|p| p[1] > corner[1] + 20).count() > 50);
    // The session waits for the subject (the simulated rig would press after 15 s).
    std::thread::sleep(Duration::from_millis(500));
    assert!(!journal(&session).iter().any(|e| e["kind"] == "break_end"));
    // The choice keys reach the session (journaled; they do not end a break).
    x.key("Left");
    x.key("2");
    std::thread::sleep(Duration::from_millis(300));
    assert!(!journal(&session).iter().any(|e| e["kind"] == "break_end"));
    x.key("space");
    let out = finished(child);
    assert!(String::from_utf8_lossy(&out.stderr).contains("6/6 trials complete"));
    let events = journal(&session);
    let keys: Vec<&Value> = events.iter().filter(|e| e["kind"] == "key").collect();
    let names: Vec<&str> = keys.iter().map(|e| e["key"].as_str().unwrap()).collect();
    assert_eq!(names, ["first", "second", "continue"]);
    let break_end = events.iter().find(|e| e["kind"] == "break_end").unwrap();
    assert_eq!(break_end["pressed_ns"], keys[2]["pressed_ns"]);
    // Flips: one per phase, in order, each at the first refresh from a quarter period
    // before its request (due times fall on the refresh grid), and soon after it.
    let onsets: Vec<&Value> = events
        .iter()
        .filter(|e| e["kind"] == "phase_onset" && e.get("requested_ns").is_some())
        .collect();
    assert_eq!(onsets.len(), 6 * 3 + 1);
    let visible: Vec<u64> = onsets
        .iter()
        .map(|e| e["visible_ns"].as_u64().unwrap())
        .collect();
    assert!(visible.windows(2).all(|w| w[1] > w[0]), "{visible:?}");
    for e in &onsets {
        let lag_ms = (e["visible_ns"].as_u64().unwrap() as f64
            - e["requested_ns"].as_u64().unwrap() as f64)
            * 1e-6;
        assert!(
            (-1000.0 / 60.0 / 4.0..100.0).contains(&lag_ms),
            "flip {lag_ms} ms after its request: {e}"
        );
    }
    // A phase due a while ahead (stimulus, blank) is asked for a refresh early, so it
    // reaches the screen at the refresh it is due at, not the one after.
    let on_time = onsets
        .iter()
        .filter(|e| e["phase"] == "stimulus" || e["phase"] == "blank")
        .filter(|e| {
            let lag_ms = (e["visible_ns"].as_u64().unwrap() as f64
                - e["requested_ns"].as_u64().unwrap() as f64)
                * 1e-6;
            lag_ms.abs() < 1000.0 / 60.0 / 4.0
        })
        .count();
    assert!(
        on_time >= 10,
        "{on_time} of 12 stimulus and blank flips on their refresh"
    );
    // Real Change stimuli are magnified for constant retinal size.
    assert!(
        onsets
            .iter()
            .filter(|e| e["phase"] == "stimulus")
            .any(|e| (e["retinal_scale"].as_f64().unwrap() - 1.0).abs() > 0.005)
    );
    let timing = events
        .iter()
        .find(|e| e["kind"] == "display_timing")
        .expect("frame statistics journaled");
    // Every phase, and the grey screen before the first trial.
    assert_eq!(timing["flips"].as_u64(), Some(onsets.len() as u64 + 1));
    assert!(timing["intervals"].as_u64().unwrap() > 300, "{timing}");
    assert!(
        (timing["mean_ms"].as_f64().unwrap() - 1000.0 / 60.0).abs() < 2.0,
        "{timing}"
    );
    let info = std::fs::read_to_string(session.join("session.toml")).unwrap();
    assert!(info.contains("clock = \"monotonic\""), "{info}");
    // Frame-locked: every flip carries the refresh it was queued for and the one it
    // reached, and its time is that refresh's, so times and counters agree.
    assert_eq!(timing["sync"], "present", "{timing}");
    let period_ms = timing["measured_period_ms"].as_f64().unwrap();
    assert!((period_ms - 1000.0 / 60.0).abs() < 0.5, "{timing}");
    let msc = |e: &Value| e["msc"].as_u64().unwrap();
    for e in &onsets {
        assert!(msc(e) >= e["target_msc"].as_u64().unwrap(), "{e}");
        assert_eq!(
            e["missed_refreshes"].as_u64(),
            Some(msc(e) - e["target_msc"].as_u64().unwrap())
        );
    }
    for w in onsets.windows(2) {
        let by_counter_ms = (msc(w[1]) - msc(w[0])) as f64 * period_ms;
        let by_time_ms = (w[1]["visible_ns"].as_u64().unwrap() as f64
            - w[0]["visible_ns"].as_u64().unwrap() as f64)
            * 1e-6;
        assert!(
            (by_counter_ms - by_time_ms).abs() < 0.02 * by_counter_ms + 3.0,
            "{by_counter_ms} ms by the counter, {by_time_ms} ms by the times: {} {}",
            w[0],
            w[1]
        );
    }
    let trials = std::fs::read_to_string(session.join("trials.csv")).unwrap();
    let header: Vec<&str> = trials.lines().next().unwrap().split(',').collect();
    let missed = header
        .iter()
        .position(|h| *h == "onset_missed_refreshes")
        .unwrap();
    for row in trials.lines().skip(1) {
        let fields: Vec<&str> = row.split(',').collect();
        assert!(fields[missed].parse::<u64>().is_ok(), "{row}");
    }
}

#[test]
fn the_photodiode_check_toggles_every_refresh_and_catches_a_slow_frame() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let flips = dir.path().join("flips.csv");
    let out = x
        .accom()
        .args(["display", "test", "--photodiode", "--seconds", "3"])
        .args(["--slow-every", "40", "--rig"])
        .arg(&rig)
        .arg("--out")
        .arg(&flips)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    #[derive(serde::Deserialize)]
    struct Row {
        patch: u8,
        msc: u64,
        target_msc: u64,
        missed_refreshes: u64,
        held_back: u8,
        t_s: f64,
    }
    let mut reader = csv::Reader::from_path(&flips).unwrap();
    let rows: Vec<Row> = reader.deserialize().map(Result::unwrap).collect();
    assert!(rows.len() > 120, "{} frames in 3 s at 60 Hz", rows.len());
    assert!(flips.with_extension("json").exists());
    // Each frame toggles the patch and is queued for the refresh after the last one.
    for (k, w) in rows.windows(2).enumerate() {
        assert_ne!(w[0].patch, w[1].patch);
        assert!(w[1].msc > w[0].msc, "frame {k}");
        assert_eq!(w[1].missed_refreshes, w[1].msc - w[1].target_msc);
        if w[1].held_back == 0 {
            assert_eq!(w[1].target_msc, w[0].msc + 1, "frame {}", k + 1);
        }
    }
    // Every deliberately slow frame is caught as late by at least two refreshes; the
    // others are on time (a loaded machine may miss a few).
    let held: Vec<&Row> = rows.iter().filter(|r| r.held_back == 1).collect();
    assert!(held.len() >= 3);
    assert!(held.iter().all(|r| r.missed_refreshes >= 2));
    let others_missed = rows
        .iter()
        .filter(|r| r.held_back == 0 && r.missed_refreshes > 0)
        .count();
    assert!(others_missed * 10 < rows.len(), "{others_missed} missed");
    // The reported times follow the counter: a refresh is 1/60 s.
    let first = &rows[0];
    let last = rows.last().unwrap();
    let period_ms = (last.t_s - first.t_s) * 1e3 / (last.msc - first.msc) as f64;
    assert!((period_ms - 1000.0 / 60.0).abs() < 0.3, "{period_ms} ms");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!(
            "{} missed their refresh",
            held.len() + others_missed
        )),
        "{stdout}"
    );
}

#[test]
fn escape_ends_the_session_with_the_lens_safe() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let protocol = tiny_lab(dir.path(), &rig);
    let sessions = dir.path().join("sessions");
    let mut child = start_session(&x, &protocol, &rig, &sessions);
    let session = wait_for(&mut child, &sessions, "trial_end");
    x.key("Escape");
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("aborted with the Escape key") && stderr.contains("--resume"),
        "{stderr}"
    );
    let events = journal(&session);
    let end = events.iter().find(|e| e["kind"] == "session_end").unwrap();
    assert_eq!(end["status"], "incomplete");
    assert_eq!(end["lens_safe"], true);
    assert!(
        events
            .iter()
            .any(|e| e["kind"] == "key" && e["key"] == "abort")
    );
}

/// The window rig made real: the lens on a serial port (the emulator as its own process,
/// on a pseudo-terminal), the camera's source given by `camera` (its `[camera]` lines, e.g.
/// [`clip_camera`]), no simulated subject.
fn real_rig(dir: &Path, lens_port: &Path, camera: &str) -> PathBuf {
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
fn clip_camera(clip: &Path) -> String {
    format!("source = \"clip\"\nclip = \"{}\"", clip.display())
}

/// A clip of `frames` simulated autorefractor frames in `dir/clip`.
fn sim_clip(dir: &Path, frames: usize) -> PathBuf {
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

#[test]
fn a_real_rig_session_drives_the_serial_lens_and_records_the_camera_live() {
    let x = Xvfb::start();
    let lens = common::Emulator::start();
    let dir = tempfile::tempdir().unwrap();
    let clip = sim_clip(dir.path(), 45);
    let rig = real_rig(dir.path(), &lens.link, &clip_camera(&clip));
    let protocol = tiny_lab(dir.path(), &rig);
    let sessions = dir.path().join("sessions");
    let mut child = start_session(&x, &protocol, &rig, &sessions);
    let session = wait_for(&mut child, &sessions, "break_start");
    x.key("space");
    let out = finished(child);
    assert!(String::from_utf8_lossy(&out.stderr).contains("6/6 trials complete"));
    let info = std::fs::read_to_string(session.join("session.toml")).unwrap();
    assert!(
        info.contains("simulated = false") && info.contains("clock = \"monotonic\""),
        "{info}"
    );
    let events = journal(&session);
    assert_eq!(events[0]["simulated"], false);
    let open = events.iter().find(|e| e["kind"] == "camera_open").unwrap();
    assert!(
        open["device"].as_str().unwrap().starts_with("clip "),
        "{open}"
    );
    // The lens was driven over the serial port: sets with their exchanges.
    // Fixation, then to and back for each of the two Real Change trials.
    assert_eq!(events.iter().filter(|e| e["kind"] == "lens_set").count(), 5);
    assert!(events.iter().any(|e| e["kind"] == "lens_command"));
    // The runner made the lens safe before the end; closing the port repeats nothing.
    assert_eq!(events.last().unwrap()["kind"], "session_end");
    assert!(
        !events.iter().any(|e| e["kind"] == "frame_drop"),
        "no frame lost"
    );
    // Frames cover the whole session at the camera's rate, on the session clock.
    let frames =
        accom::hardware::camera::image_dir::ImageDir::open(&session.join("frames"), None).unwrap();
    let entries = frames.entries();
    let t = |kind: &str| -> Vec<f64> {
        events
            .iter()
            .filter(|e| e["kind"] == kind)
            .map(|e| e["t_ns"].as_f64().unwrap() * 1e-9)
            .collect()
    };
    let (start, end) = (t("trial_start")[0], *t("trial_end").last().unwrap());
    let (first, last) = (entries[0].t_s, entries.last().unwrap().t_s);
    assert!(
        first < start && last > end - 0.1,
        "frames {first}–{last} s, trials {start}–{end} s"
    );
    let expected = (last - first) * 30.0 + 1.0;
    assert!(
        (entries.len() as f64 - expected).abs() <= 1.0,
        "{} frames for {expected}",
        entries.len()
    );
    for pair in entries.windows(2) {
        assert_eq!(pair[1].sequence, pair[0].sequence + 1);
        assert!(((pair[1].t_s - pair[0].t_s) * 1e3 - 1e3 / 30.0).abs() < 0.01);
    }
    // The recorded frames extract like any session's.
    let frames_csv = dir.path().join("FRAMES.csv");
    let calibration =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-autorefractor-calibration.toml");
    ok(&accom_in(
        dir.path(),
        &[
            "extract",
            session.to_str().unwrap(),
            "--calibration",
            calibration.to_str().unwrap(),
            "--out",
            frames_csv.to_str().unwrap(),
        ],
    ));
    let rows = std::fs::read_to_string(&frames_csv)
        .unwrap()
        .lines()
        .count()
        - 1;
    assert_eq!(rows, entries.len());
}

#[test]
fn the_camera_test_reports_the_clip_cameras_rate_and_a_rig_without_a_window_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let clip = sim_clip(dir.path(), 10);
    let accom = |args: &[&str]| accom_in(dir.path(), args);
    let lens_port = dir.path().join("no-such-port");
    let rig = real_rig(dir.path(), &lens_port, &clip_camera(&clip));
    let kept = dir.path().join("kept");
    let out = accom(&[
        "camera",
        "test",
        "--rig",
        rig.to_str().unwrap(),
        "--seconds",
        "1.5",
        "--out",
        kept.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("(30.000 frames/s)") && stdout.contains("dropped: 0"),
        "{stdout}"
    );
    let n = accom::hardware::camera::image_dir::ImageDir::open(&kept, None)
        .unwrap()
        .len();
    // The report counts what is on disk. The clip is paced at 30 Hz, so 1.5 s holds at most
    // 46 frames; fewer when a loaded machine is slow to read the clip (its frames keep their
    // 30-Hz stamps, as the rate line shows).
    assert!(
        stdout.contains(&format!("frames recorded: {n} in ")),
        "{n} frames on disk: {stdout}"
    );
    assert!((30..=46).contains(&n), "{n} frames in 1.5 s");
    // The same rig with the headless presenter cannot run a session.
    let headless = std::fs::read_to_string(&rig)
        .unwrap()
        .replace("presenter = \"window\"", "")
        .replace("monitor = 0", "")
        .replace(&format!("photodiode_px = {PATCH_PX}"), "");
    let headless_rig = dir.path().join("headless.toml");
    std::fs::write(&headless_rig, headless).unwrap();
    let protocol = tiny_lab(dir.path(), &headless_rig);
    let out = accom(&[
        "run",
        protocol.to_str().unwrap(),
        "--rig",
        headless_rig.to_str().unwrap(),
        "--subject",
        "s1",
        "--out",
        dir.path().join("s").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("presenter = \"window\""));
}

/// Without a capture card (as here and in CI) the V4L2 path is met at its door: a node
/// that is not there is named, with the command that lists the real ones.
#[cfg(feature = "v4l2")]
#[test]
fn a_camera_device_that_is_not_there_is_named_with_how_to_find_it() {
    let dir = tempfile::tempdir().unwrap();
    let rig = real_rig(
        dir.path(),
        &dir.path().join("no-such-port"),
        "source = \"/dev/video-absent\"\npixel_format = \"YUYV\"",
    );
    let out = accom_in(
        dir.path(),
        &[
            "camera",
            "test",
            "--rig",
            rig.to_str().unwrap(),
            "--seconds",
            "1",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("/dev/video-absent") && stderr.contains("v4l2-ctl --list-devices"),
        "{stderr}"
    );
}

#[test]
fn the_lut_procedure_records_typed_readings_and_fits_the_gamma() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let table = dir.path().join("lut.csv");
    let mut child = x
        .accom()
        .args(["display", "lut", "--levels", "5", "--rig"])
        .arg(&rig)
        .arg("--out")
        .arg(&table)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A display of γ 2.2, 2.0, 2.4 with a black level, as a photometer reads it (cd/m²);
    // one typo, which is asked again.
    let mut input = String::from("oops\n");
    for code in [0u32, 64, 128, 191, 255] {
        for (p, peak) in [30.0, 90.0, 12.0].iter().enumerate() {
            let reading = 0.4 + peak * (f64::from(code) / 255.0).powf(GAMMA[p]);
            input.push_str(&format!("{reading:.6}\n"));
        }
    }
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = finished(child);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("fitted gamma: R 2.200, G 2.000, B 2.400"),
        "{stdout}"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a reading"));
    let loaded = DisplayEncoding::load_table(&table).unwrap();
    for (p, gamma) in GAMMA.iter().enumerate() {
        for code in [0.0, 64.0, 128.0, 255.0] {
            let want = (code / 255.0f64).powf(*gamma);
            assert!((loaded.level_at(p, code) - want).abs() < 1e-6);
        }
    }
    // Input that ends early writes nothing.
    let partial = dir.path().join("partial.csv");
    let mut child = x
        .accom()
        .args(["display", "lut", "--levels", "3", "--rig"])
        .arg(&rig)
        .arg("--out")
        .arg(&partial)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(b"0.4\n0.4\n")
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(!partial.exists());
}

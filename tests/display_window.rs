//! The stimulus window under Xvfb: what reaches the screen is the gamma-encoded stimulus,
//! flips are timed and journaled, keys sent with xdotool reach the session, and the LUT
//! procedure records typed readings. Each test starts its own X server; they need
//! `xvfb x11-apps imagemagick xdotool` (scripts/test.sh and .ci/run install them).
#![cfg(feature = "window")]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use accom::hardware::display::encoding::DisplayEncoding;
use accom::hardware::display::patterns::{step_level, steps_cell};
use serde_json::Value;

mod common;
use common::xvfb::*;

/// `accom display test` showing one pattern until Escape (a loaded machine may take
/// seconds to start the window), its output piped.
fn show_pattern(x: &Xvfb, rig: &Path, pattern: &[&str]) -> std::process::Child {
    x.accom()
        .args(["display", "test", "--seconds", "300"])
        .args(pattern)
        .arg("--rig")
        .arg(rig)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn the_steps_pattern_reaches_the_screen_gamma_encoded() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let steps = 8;
    let steps_arg = steps.to_string();
    let mut child = show_pattern(&x, &rig, &["--pattern", "steps", "--steps", &steps_arg]);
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
    let mut child = show_pattern(&x, &rig, &["--pattern", "grating"]);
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

/// The tiny session on the window rig, started on `x`: its lab, sessions folder and run.
fn window_session(x: &Xvfb) -> (tempfile::TempDir, PathBuf, std::process::Child) {
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    let protocol = tiny_lab(dir.path(), &rig);
    let sessions = dir.path().join("sessions");
    let child = start_session(x, &protocol, &rig, &sessions);
    (dir, sessions, child)
}

#[test]
fn a_session_in_the_window_waits_for_the_space_bar_and_journals_its_flips() {
    let x = Xvfb::start();
    let (_dir, sessions, mut child) = window_session(&x);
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
    common::ok(&out);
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
    let (_dir, sessions, mut child) = window_session(&x);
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

#[test]
fn the_lut_procedure_records_typed_readings_and_fits_the_gamma() {
    let x = Xvfb::start();
    let dir = tempfile::tempdir().unwrap();
    let rig = window_rig(dir.path());
    // `accom display lut` of `levels` levels into `out`, fed `input` as typed readings.
    let lut = |levels: &str, out: &Path, input: &[u8]| {
        let mut child = x
            .accom()
            .args(["display", "lut", "--levels", levels, "--rig"])
            .arg(&rig)
            .arg("--out")
            .arg(out)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        child.stdin.take().unwrap().write_all(input).unwrap();
        child
    };
    let table = dir.path().join("lut.csv");
    // A display of γ 2.2, 2.0, 2.4 with a black level, as a photometer reads it (cd/m²);
    // one typo, which is asked again.
    let mut input = String::from("oops\n");
    for code in [0u32, 64, 128, 191, 255] {
        for (p, peak) in [30.0, 90.0, 12.0].iter().enumerate() {
            let reading = 0.4 + peak * (f64::from(code) / 255.0).powf(GAMMA[p]);
            input.push_str(&format!("{reading:.6}\n"));
        }
    }
    let out = finished(lut("5", &table, input.as_bytes()));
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
    let out = lut("3", &partial, b"0.4\n0.4\n")
        .wait_with_output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(!partial.exists());
}

//! A rig made real under Xvfb: the lens on a serial port (the emulator as its own
//! process), a clip played as the live camera, `accom camera test`, and a V4L2 node that
//! is not there. Needs what the window tests need (tests/common/xvfb.rs).
#![cfg(feature = "window")]

use std::path::Path;

mod common;
use common::xvfb::*;
use common::{accom_in, ok};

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

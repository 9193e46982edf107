//! `accom lens` against `accom sim-lens`, two processes talking over a pseudo-terminal,
//! exactly as the command would talk to a real driver.

use std::path::Path;
use std::process::{Command, Output};

const ACCOM: &str = env!("CARGO_BIN_EXE_accom");

mod common;
use common::Emulator;

fn lens(port: &Path, args: &[&str]) -> Output {
    Command::new(ACCOM)
        .arg("lens")
        .arg("--port")
        .arg(port)
        .args(args)
        .output()
        .unwrap()
}

fn text(output: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

fn rig() -> String {
    format!("{}/hardware/study-rig.toml", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn info_get_set_and_safe() {
    let emu = Emulator::start();
    let out = lens(&emu.link, &["info"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    for field in [
        "firmware type",
        "lens serial       AQAA1234",
        "max current       292.84 mA",
        "mode",
        "temperature",
        "status",
    ] {
        assert!(stdout.contains(field), "{field} missing in\n{stdout}");
    }
    let out = lens(&emu.link, &["set-power", "-2.5"]);
    assert!(out.status.success(), "{}", text(&out).1);
    // The lens stays where the command put it.
    let (stdout, _) = text(&lens(&emu.link, &["get"]));
    assert!(stdout.contains("focal power       -2.500 D"), "{stdout}");
    let out = lens(&emu.link, &["set-current", "12.5"]);
    assert!(out.status.success());
    // 12.5 mA is code 174.8 of 4095; the driver sends 175, i.e. 12.51 mA.
    let (stdout, _) = text(&lens(&emu.link, &["get"]));
    assert!(stdout.contains("current           12.51 mA"), "{stdout}");
    let out = lens(&emu.link, &["safe"]);
    assert!(out.status.success());
    let (stdout, _) = text(&lens(&emu.link, &["get"]));
    assert!(stdout.contains("current           0.00 mA"), "{stdout}");
}

#[test]
fn rig_speaks_in_stimulus_distances_and_refuses_unreachable_ones() {
    let emu = Emulator::start();
    let rig = rig();
    let out = lens(&emu.link, &["--rig", &rig, "set-power", "1.5"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("stimulus at 1.500 D"), "{stdout}");
    let (stdout, _) = text(&lens(&emu.link, &["--rig", &rig, "get"]));
    // Focal power is sent in steps of 1/200 D, so the distance is within 0.005 D.
    let line = stdout
        .lines()
        .find(|l| l.starts_with("stimulus at"))
        .unwrap();
    let demand: f64 = line.split_whitespace().nth(2).unwrap().parse().unwrap();
    assert!((demand - 1.5).abs() < 0.005, "{stdout}");
    let out = lens(&emu.link, &["--rig", &rig, "set-power", "12"]);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr.contains("-3.80 to 10.20 D"), "{stderr}");
}

#[test]
fn clear_messages_for_missing_port_and_bad_values() {
    let out = lens(Path::new("/dev/accom-no-such-port"), &["info"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).1.contains("no such port"));
    let emu = Emulator::start();
    let out = lens(&emu.link, &["set-current", "400"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("outside the reachable range"));
    let out = Command::new(ACCOM).args(["lens", "info"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    // The port after the action, as global options go anywhere.
    let out = Command::new(ACCOM)
        .args(["lens", "info", "--port"])
        .arg(&emu.link)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out).1);
    assert!(text(&out).0.contains("firmware type"));
}

#[test]
fn a_port_that_is_not_an_optotune_driver_is_named_as_such() {
    // A second client on a port the first holds exclusively is "busy"; a pty with nobody
    // behind it answers nothing, which is what a wrong device does.
    let (_master, slave) = serialport::TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&slave).unwrap();
    drop(slave);
    let out = lens(Path::new(&path), &["info"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out).1.contains("does not answer like an Optotune"),
        "{}",
        text(&out).1
    );
}

#[test]
fn the_emulator_refuses_a_link_path_that_holds_someone_elses_file() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("notes.txt");
    std::fs::write(&file, "keep me").unwrap();
    let out = Command::new(ACCOM)
        .args(["sim-lens", "--link"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", text(&out).1);
    assert!(
        text(&out).1.contains("not an emulator's link"),
        "{}",
        text(&out).1
    );
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
}

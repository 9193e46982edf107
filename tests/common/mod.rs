//! Helpers shared by the integration tests (each test crate uses some of them).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `accom sim-lens` on a pseudo-terminal, killed on drop: a Lens Driver 4 to talk to
/// exactly as to hardware.
pub struct Emulator {
    child: Child,
    pub link: PathBuf,
    _dir: tempfile::TempDir,
}

impl Emulator {
    pub fn start() -> Emulator {
        let dir = tempfile::tempdir().unwrap();
        let link = dir.path().join("lens");
        let child = Command::new(env!("CARGO_BIN_EXE_accom"))
            .args(["sim-lens", "--link"])
            .arg(&link)
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let started = Instant::now();
        while !link.exists() {
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "emulator did not start"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        Emulator {
            child,
            link,
            _dir: dir,
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `accom ARGS` run in `dir`.
pub fn accom_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_accom"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// The stdout of a command that must have succeeded (else both streams in the failure).
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The fields of one CSV line, read with the `csv` crate (quotes and all).
pub fn csv_fields(line: &str) -> Vec<String> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes())
        .records()
        .next()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .unwrap_or_default()
}

//! Helpers shared by the integration tests (each test crate uses some of them).
#![allow(dead_code)]

pub(crate) mod lab;
pub(crate) mod small_lab;
#[cfg(feature = "window")]
pub(crate) mod xvfb;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `accom sim-lens` on a pseudo-terminal, killed on drop: a Lens Driver 4 to talk to
/// exactly as to hardware.
pub(crate) struct Emulator {
    child: Child,
    pub link: PathBuf,
    _dir: tempfile::TempDir,
}

impl Emulator {
    pub(crate) fn start() -> Emulator {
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
pub(crate) fn accom_in(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_accom"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

/// The stdout of a command that must have succeeded (else both streams in the failure).
pub(crate) fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `protocol` (in `dir`) on the simulated rig for `subject` into `dir/sessions`,
/// without the ground truth, and returns the session's folder.
pub(crate) fn run_sim_session(dir: &Path, protocol: &str, subject: &str) -> String {
    let printed = ok(&accom_in(
        dir,
        &[
            "run",
            protocol,
            "--sim",
            "--no-sim-truth",
            "--subject",
            subject,
            "--out",
            "sessions",
            "-q",
        ],
    ));
    printed.trim().to_string()
}

/// Builds `dir/set.toml`, a 192×108 stimulus set for the simulated rig solved by Tikhonov
/// (fast), from its `[scene]` table and its `[[group]]`s.
pub(crate) fn build_small_set(dir: &Path, scene: &str, groups: &str) {
    let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml");
    std::fs::write(
        dir.join("set.toml"),
        format!(
            "name = \"set\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [192, 108]\n\n\
             [scene]\n{scene}\n[solver]\nmethod = \"tikhonov\"\n\n{groups}",
            rig.display()
        ),
    )
    .unwrap();
    ok(&accom_in(dir, &["stimuli", "build", "set.toml", "-q"]));
}

/// Mean of a CSV table's `value` column per (condition, delta_d).
pub(crate) fn cell_means(
    csv: &str,
    value: &str,
) -> std::collections::BTreeMap<(String, String), f64> {
    let header = csv_fields(csv.lines().next().unwrap());
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let mut sums: std::collections::BTreeMap<(String, String), (f64, usize)> = Default::default();
    for f in csv.lines().skip(1).map(csv_fields) {
        if let Ok(v) = f[column(value)].parse::<f64>() {
            let e = sums
                .entry((f[column("condition")].clone(), f[column("delta_d")].clone()))
                .or_default();
            e.0 += v;
            e.1 += 1;
        }
    }
    sums.into_iter()
        .map(|(k, (s, n))| (k, s / n as f64))
        .collect()
}

/// `session` (under `dir`) measured as a lab would: `accom extract`, `accom export` into
/// `dir/export`; the mean response per (condition, delta_d) of its trials.
pub(crate) fn measured_responses(
    dir: &Path,
    session: &str,
) -> std::collections::BTreeMap<(String, String), f64> {
    ok(&accom_in(dir, &["extract", session, "-q"]));
    ok(&accom_in(
        dir,
        &["export", session, "--out", "export", "-q"],
    ));
    cell_means(
        &std::fs::read_to_string(dir.join("export/trials.csv")).unwrap(),
        "response_d",
    )
}

/// The fields of one CSV line, read with the `csv` crate (quotes and all).
pub(crate) fn csv_fields(line: &str) -> Vec<String> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes())
        .records()
        .next()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .unwrap_or_default()
}

/// Every CSV table under `dir` (not its frames) has a JSON sidecar beside it that
/// describes exactly the table's columns, each with a description; returns the tables.
pub(crate) fn assert_sidecars(dir: &Path) -> Vec<PathBuf> {
    let mut tables = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                pending.push(path);
            } else if path.extension().is_some_and(|e| e == "csv") {
                tables.push(path);
            }
        }
    }
    for table in &tables {
        let text = std::fs::read_to_string(table).unwrap();
        let header = csv_fields(text.lines().next().unwrap_or_default());
        let sidecar = table.with_extension("json");
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&sidecar)
                .unwrap_or_else(|e| panic!("{}: {e}", sidecar.display())),
        )
        .unwrap();
        let described: Vec<&String> = json.as_object().unwrap().keys().collect();
        let mut want: Vec<&String> = header.iter().collect();
        let mut got = described.clone();
        want.sort();
        got.sort();
        assert_eq!(got, want, "{} against its header", sidecar.display());
        for (name, entry) in json.as_object().unwrap() {
            assert!(
                entry["Description"].as_str().is_some_and(|d| d.len() > 5),
                "{}: {name} has no description",
                sidecar.display()
            );
        }
    }
    tables
}

/// A session's journal, one JSON value per event.
/// The journal's events of `kind`.
pub(crate) fn of_kind<'a>(
    events: &'a [serde_json::Value],
    kind: &str,
) -> Vec<&'a serde_json::Value> {
    events.iter().filter(|e| e["kind"] == kind).collect()
}

pub(crate) fn journal(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad journal line {l:?}: {e}")))
        .collect()
}

/// The one session directory under `OUT/<subject>/`.
pub(crate) fn only_session_dir(subject_dir: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(subject_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

/// Frames a session recorded (its `frames/*.png`).
pub(crate) fn frame_files(dir: &Path) -> usize {
    std::fs::read_dir(dir.join("frames"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "png")
        })
        .count()
}

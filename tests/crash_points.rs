//! kill -9 at twelve points of a session (stimulus, blank, break, fixation, lens set and
//! frame write, each twice, spread over the trials), `accom run --resume` after each, then
//! `accom extract` and `accom export`: every scheduled trial exactly once, nothing lost.
//!
//! The demo protocol runs in every test run (about a minute). The study protocol (252
//! trials) is the same test with `ACCOM_CRASH_PROTOCOL=protocols/chromablur-accommodation.toml`
//! and `ACCOM_CRASH_SPEED=25` in a release build (see docs/guide.md, "Crash safety"); its
//! stimulus set must be built first.

use std::collections::BTreeMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn accom() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_accom"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn check(c: &mut Command) -> String {
    let out = c.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{c:?} failed: {stderr}");
    stderr
}

/// Where to kill: the journal's last event (or the frames after it) says the session is
/// in that state.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Point {
    Stimulus,
    Blank,
    Break,
    Fixation,
    LensSet,
    /// Frames written for half a second after the journal's last event.
    FrameWrite,
}

const POINTS: [Point; 6] = [
    Point::Stimulus,
    Point::Blank,
    Point::Break,
    Point::Fixation,
    Point::LensSet,
    Point::FrameWrite,
];

/// The last `n` bytes of a file, as text.
fn tail(path: &Path, n: u64) -> String {
    let Ok(mut f) = std::fs::File::open(path) else {
        return String::new();
    };
    let len = f.metadata().map_or(0, |m| m.len());
    let _ = f.seek(SeekFrom::Start(len.saturating_sub(n)));
    let mut text = String::new();
    let _ = f.read_to_string(&mut text);
    text
}

fn last_event(dir: &Path) -> Option<Value> {
    let text = tail(&dir.join("events.jsonl"), 4096);
    let complete = &text[..text.rfind('\n')?];
    serde_json::from_str(complete.rsplit('\n').next()?).ok()
}

fn last_frame_ns(dir: &Path) -> Option<u64> {
    let text = tail(&dir.join("frames/timestamps.csv"), 512);
    let complete = &text[..text.rfind('\n')?];
    let line = complete.rsplit('\n').next()?;
    let row = csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(line.as_bytes())
        .records()
        .next()?
        .ok()?;
    row.get(3)?
        .strip_suffix(".png")?
        .split_once('_')?
        .1
        .parse()
        .ok()
}

fn trial_ends(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .map_or(0, |t| t.matches("\"kind\":\"trial_end\"").count())
}

fn reached(point: Point, dir: &Path) -> bool {
    let Some(e) = last_event(dir) else {
        return false;
    };
    let phase = |p: &str| e["kind"] == "phase_onset" && e["phase"] == p;
    match point {
        Point::Stimulus => phase("stimulus"),
        Point::Blank => phase("blank"),
        Point::Fixation => phase("fixation"),
        Point::Break => e["kind"] == "break_start",
        Point::LensSet => {
            ["lens_command", "lens_reply", "lens_set"].contains(&e["kind"].as_str().unwrap_or(""))
        }
        Point::FrameWrite => {
            phase("stimulus")
                && last_frame_ns(dir)
                    .is_some_and(|t| t > e["t_ns"].as_u64().unwrap_or(u64::MAX) + 500_000_000)
        }
    }
}

fn resumes(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .map_or(0, |t| t.matches("\"kind\":\"session_resume\"").count())
}

/// Waits until the session in `dir` reaches `point` after `min_trials` trial ends, then
/// kills `child` with SIGKILL. Returns false if the session ended first. Until `child`
/// has journaled its start (its `session_resume`, the `resumes`-th), the journal is the
/// killed run's and says nothing about it.
fn kill_at(
    child: &mut Child,
    dir: &Path,
    point: Point,
    min_trials: usize,
    resumes_before: usize,
) -> bool {
    let started = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if resumes(dir) >= resumes_before && trial_ends(dir) >= min_trials && reached(point, dir) {
            child.kill().unwrap();
            child.wait().unwrap();
            return true;
        }
        assert!(
            started.elapsed() < Duration::from_secs(900),
            "{point:?} never came"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn journal(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `derived/trials.csv` by trial number.
fn trial_rows(dir: &Path) -> BTreeMap<u64, Vec<String>> {
    let mut reader = csv::Reader::from_path(dir.join("derived/trials.csv")).unwrap();
    let column = reader
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "trial")
        .unwrap();
    let mut rows = BTreeMap::new();
    for record in reader.records() {
        let record = record.unwrap();
        let trial: u64 = record[column].parse().unwrap();
        let fields = record.iter().map(str::to_string).collect();
        assert!(rows.insert(trial, fields).is_none(), "trial {trial} twice");
    }
    rows
}

#[test]
fn kill_9_at_twelve_points_then_resume_extract_and_export_loses_nothing() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let protocol = root.join(
        std::env::var("ACCOM_CRASH_PROTOCOL").unwrap_or_else(|_| "protocols/demo.toml".into()),
    );
    let speed = std::env::var("ACCOM_CRASH_SPEED").unwrap_or_else(|_| "12".into());
    let text = std::fs::read_to_string(&protocol).unwrap();
    let spec = text
        .lines()
        .find_map(|l| l.strip_prefix("stimuli = \""))
        .and_then(|l| l.strip_suffix('"'))
        .unwrap();
    let spec = protocol.parent().unwrap().join(spec);
    let manifest = spec.with_extension("").join("manifest.json");
    if !manifest.exists() {
        check(accom().args(["stimuli", "build"]).arg(&spec));
    }
    let out = tempfile::tempdir().unwrap();
    // Each run's messages go to a log beside the session, shown if the test fails.
    let logs = out.path().join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let runs = std::cell::Cell::new(0);
    let paced = |c: &mut Command| {
        runs.set(runs.get() + 1);
        let log = std::fs::File::create(logs.join(format!("run-{:02}.log", runs.get()))).unwrap();
        c.args(["--speed", &speed])
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap()
    };
    let show_logs = || {
        for n in 1..=runs.get() {
            let log =
                std::fs::read_to_string(logs.join(format!("run-{n:02}.log"))).unwrap_or_default();
            eprintln!("--- run {n}:\n{}", log.trim_end());
        }
    };
    let mut child = paced(
        accom()
            .arg("run")
            .arg(&protocol)
            .args(["--sim", "--no-sim-truth", "--subject", "k", "--out"])
            .arg(out.path()),
    );
    let dir = {
        let started = Instant::now();
        loop {
            let found = std::fs::read_dir(out.path().join("k"))
                .ok()
                .and_then(|mut d| {
                    d.find_map(|e| {
                        let p = e.ok()?.path();
                        (p.is_dir() && !p.to_string_lossy().ends_with(".partial")).then_some(p)
                    })
                });
            if let Some(d) = found {
                break d;
            }
            assert!(started.elapsed() < Duration::from_secs(60));
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    let trials = std::fs::read_to_string(dir.join("schedule.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    // The trials a break follows (the schedule's last column, `break_after`).
    let mut breaks: Vec<usize> = std::fs::read_to_string(dir.join("schedule.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .enumerate()
        .filter(|(_, l)| l.ends_with(",1"))
        .map(|(i, _)| i + 1)
        .collect();
    let mut kills: Vec<(Point, usize)> = Vec::new();
    let mut early = BTreeMap::new();
    for k in 0..12 {
        let mut point = POINTS[k % POINTS.len()];
        let mut min_trials = (k * trials) / 12;
        if point == Point::Break {
            // The next break still ahead, if any (a break is hit once: the resume goes on
            // with the next trial).
            let done = trial_ends(&dir).max(min_trials);
            breaks.retain(|b| *b >= done);
            match breaks.first() {
                Some(b) => min_trials = *b,
                None => point = Point::Stimulus,
            }
        }
        if !kill_at(&mut child, &dir, point, min_trials, k) {
            show_logs();
            panic!("the session ended before kill point {k} ({point:?})");
        }
        kills.push((point, trial_ends(&dir)));
        if k == 3 {
            // What the trials completed so far export to, to compare with the end. Without
            // the overlay mask, which is learned from frames spread over the whole clip (so
            // more frames can move it), each frame's measurement is the frame's alone.
            check(accom().args(["extract", "--no-overlay-mask"]).arg(&dir));
            let warning = check(accom().args(["export", "--allow-incomplete"]).arg(&dir));
            assert!(warning.contains("exported incomplete"), "{warning}");
            early = trial_rows(&dir);
            assert_eq!(early.len(), kills[3].1);
        }
        child = paced(accom().args(["run", "--resume"]).arg(&dir));
        if k == 6 {
            // While this resume runs, a second one is refused.
            let started = Instant::now();
            while std::fs::read_to_string(dir.join("events.jsonl"))
                .unwrap()
                .matches("\"session_resume\"")
                .count()
                < kills.len()
            {
                if started.elapsed() > Duration::from_secs(60) {
                    show_logs();
                    panic!("the resume after kill point {k} never started");
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let second = accom()
                .args(["run", "--resume"])
                .arg(&dir)
                .output()
                .unwrap();
            assert_eq!(second.status.code(), Some(1));
            assert!(String::from_utf8_lossy(&second.stderr).contains("in use by another accom"));
        }
    }
    if !child.wait().unwrap().success() {
        show_logs();
        panic!("the last resume failed");
    }

    let events = journal(&dir);
    // One journal: sequence numbers 0, 1, 2, … and time never running backwards.
    for (i, e) in events.iter().enumerate() {
        assert_eq!(e["seq"], i as u64, "{e}");
    }
    assert!(
        events
            .windows(2)
            .all(|w| w[1]["t_ns"].as_u64() >= w[0]["t_ns"].as_u64())
    );
    let mut ends: BTreeMap<u64, usize> = BTreeMap::new();
    for e in events.iter().filter(|e| e["kind"] == "trial_end") {
        *ends.entry(e["trial"].as_u64().unwrap()).or_default() += 1;
    }
    assert_eq!(ends.len(), trials);
    assert!(ends.values().all(|n| *n == 1), "{ends:?}");
    let interruptions: Vec<&Value> = events
        .iter()
        .filter(|e| e["kind"] == "interruption")
        .collect();
    assert_eq!(interruptions.len(), 12);
    let after: Vec<u64> = interruptions
        .iter()
        .map(|e| e["frames_after_journal"].as_u64().unwrap())
        .collect();
    for ((point, at), n) in kills.iter().zip(&after) {
        eprintln!("killed at {point:?} after {at} trials: {n} frames after the journal's end");
    }
    assert!(
        kills
            .iter()
            .zip(&after)
            .any(|((p, _), n)| *p == Point::FrameWrite && *n >= 10),
        "a kill while frames were written left frames after the journal: {after:?}"
    );

    check(accom().args(["extract", "--no-overlay-mask"]).arg(&dir));
    check(accom().arg("export").arg(&dir));
    let rows = trial_rows(&dir);
    assert_eq!(
        rows.keys().copied().collect::<Vec<_>>(),
        (1..=trials as u64).collect::<Vec<_>>()
    );
    // The trials completed before a kill come out as they did before the resume.
    for (trial, row) in &early {
        assert_eq!(&rows[trial], row, "trial {trial} changed");
    }
    check(accom().args(["replay", "--sim"]).arg(&dir));
}

//! The live monitor under simulated sessions in real time (`--speed 1`): the page,
//! the JSON state, the event stream (every measured frame, ≥ 25 per second of session
//! time), the frame with its fit, the overload drill (extraction slowed: capture and
//! flips unaffected, skips counted), and the page as headless Chromium draws it.
#![cfg(feature = "monitor")]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::{frame_files, journal, ok, only_session_dir};

/// A stimulus set and a two-trial Real Change protocol (6 s of session time).
struct Lab {
    dir: tempfile::TempDir,
}

impl Lab {
    fn new() -> Lab {
        let dir = tempfile::tempdir().unwrap();
        common::lab::build_tiny_set(dir.path(), r#"["conventional"]"#, "[1.0]");
        std::fs::write(
            dir.path().join("protocol.toml"),
            "name = \"live\"\nstimuli = \"tiny.toml\"\nseed = 3\nfixation_d = 1.5\ntrials = 2\n\n\
             [timing]\nfixation_s = 1.0\nstimulus_s = 1.5\nblank_s = 0.5\n\n\
             [[condition]]\nname = \"real-change\"\nkind = \"real-change\"\ndeltas_d = [-1.0, 1.0]\nrepeats = 1\n",
        )
        .unwrap();
        Lab { dir }
    }

    /// `accom run` in real time with the monitor on a free port, and its stderr lines.
    fn run(&self, subject: &str, extra: &[&str]) -> Running {
        let mut command = Command::new(env!("CARGO_BIN_EXE_accom"));
        command
            .arg("run")
            .arg(self.dir.path().join("protocol.toml"))
            .args(["--sim", "--speed", "1", "--subject", subject, "--out"])
            .arg(self.dir.path().join("sessions"))
            .args(["--monitor", "127.0.0.1:0"])
            .args(extra);
        Running::spawn(command)
    }

    fn session_dir(&self, subject: &str) -> PathBuf {
        only_session_dir(&self.dir.path().join("sessions").join(subject))
    }
}

struct Running {
    child: Child,
    lines: Receiver<String>,
    stderr: Vec<String>,
    addr: Option<SocketAddr>,
}

impl Running {
    /// Starts `command` (which serves a monitor) and waits for the address it prints.
    fn spawn(mut command: Command) -> Running {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, lines) = channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let mut running = Running {
            child,
            lines,
            stderr: Vec::new(),
            addr: None,
        };
        running.addr = Some(running.wait_for_address());
        running
    }

    fn wait_for_address(&mut self) -> SocketAddr {
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            if let Ok(line) = self.lines.recv_timeout(Duration::from_millis(100)) {
                if let Some(rest) = line.strip_prefix("monitor: http://") {
                    return rest.trim_end_matches('/').parse().unwrap();
                }
                self.stderr.push(line);
            }
        }
        panic!("no monitor address; stderr: {:#?}", self.stderr);
    }

    fn addr(&self) -> SocketAddr {
        self.addr.unwrap()
    }

    /// Waits for the session to end; returns the rest of stderr.
    fn finish(mut self) -> Vec<String> {
        let status = self.child.wait().unwrap();
        self.stderr.extend(self.lines.iter());
        assert!(status.success(), "{status}: {:#?}", self.stderr);
        self.stderr
    }
}

/// A GET over plain HTTP/1.1: status, content type and the (de-chunked) body.
fn get(addr: SocketAddr, path: &str) -> (u16, String, Vec<u8>) {
    get_for_host(addr, path, &addr.to_string())
}

/// The same GET, naming `host` in its `Host` header.
fn get_for_host(addr: SocketAddr, path: &str, host: &str) -> (u16, String, Vec<u8>) {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let mut body = raw[split + 4..].to_vec();
    let status: u16 = head.split(' ').nth(1).unwrap().parse().unwrap();
    let header = |name: &str| {
        head.lines()
            .find_map(|l| {
                let (k, v) = l.split_once(':')?;
                k.eq_ignore_ascii_case(name).then(|| v.trim().to_string())
            })
            .unwrap_or_default()
    };
    if header("transfer-encoding") == "chunked" {
        body = dechunk(&body);
    }
    (status, header("content-type"), body)
}

fn dechunk(mut raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let line_end = raw.windows(2).position(|w| w == b"\r\n").unwrap();
        let size =
            usize::from_str_radix(std::str::from_utf8(&raw[..line_end]).unwrap(), 16).unwrap();
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&raw[line_end + 2..line_end + 2 + size]);
        raw = &raw[line_end + 4 + size..];
    }
}

fn state(addr: SocketAddr) -> Value {
    let (status, content_type, body) = get(addr, "/api/state");
    assert_eq!((status, content_type.as_str()), (200, "application/json"));
    serde_json::from_slice(&body).unwrap()
}

/// Reads the event stream until the server closes it (the session ended).
fn read_stream(addr: SocketAddr) -> std::thread::JoinHandle<String> {
    std::thread::spawn(move || {
        let (status, content_type, body) = get(addr, "/api/stream");
        assert_eq!((status, content_type.as_str()), (200, "text/event-stream"));
        String::from_utf8(body).unwrap()
    })
}

/// Server-sent events as (event, data) pairs.
fn events(text: &str) -> Vec<(String, Value)> {
    text.split("\n\n")
        .filter_map(|block| {
            let field = |name: &str| {
                block
                    .lines()
                    .find_map(|l| l.strip_prefix(name).map(str::to_string))
            };
            Some((
                field("event: ")?,
                serde_json::from_str(&field("data: ")?).unwrap(),
            ))
        })
        .collect()
}

fn of_kind<'a>(journal: &'a [Value], kind: &str) -> Vec<&'a Value> {
    journal.iter().filter(|e| e["kind"] == kind).collect()
}

/// The type of each field of a JSON object, to hold the schema to.
fn shape(v: &Value) -> Vec<(String, &'static str)> {
    let kind = |v: &Value| match v {
        Value::Null => "null",
        Value::Bool(_) => "bool",
        Value::Number(_) => "number",
        Value::String(_) => "string",
        Value::Array(_) => "array",
        Value::Object(_) => "object",
    };
    v.as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), kind(v)))
        .collect()
}

#[test]
fn the_page_state_stream_and_frame_follow_a_session_in_real_time() {
    let lab = Lab::new();
    let run = lab.run("s1", &["--alert-eye-lost-s", "2.5"]);
    let addr = run.addr();
    let stream = read_stream(addr);
    // The page: one file, nothing fetched from elsewhere.
    let (status, content_type, page) = get(addr, "/");
    let page = String::from_utf8(page).unwrap();
    assert_eq!(status, 200);
    assert!(content_type.starts_with("text/html"), "{content_type}");
    for part in [
        "<canvas id=\"trace\"",
        "EventSource(\"/api/stream\")",
        "/frame.png",
    ] {
        assert!(page.contains(part), "{part}");
    }
    assert!(!page.contains("http://") && !page.contains("https://"));
    // State during the stimulus of a trial.
    let deadline = Instant::now() + Duration::from_secs(60);
    let during = loop {
        let s = state(addr);
        if s["status"]["trial"].as_u64().is_some() && s["live"]["measured"].as_u64() > Some(40) {
            break s;
        }
        assert!(Instant::now() < deadline, "no live frames: {s}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(during["schema"], "accom-monitor-state/1");
    let top: Vec<String> = shape(&during).into_iter().map(|(k, _)| k).collect();
    let expected = [
        "alerts", "ended", "latest", "live", "schema", "session", "status", "time", "trace",
        "trials",
    ];
    assert_eq!(top, expected.map(String::from));
    assert_eq!(
        shape(&during["latest"]),
        [
            ("accommodation_d", "number"),
            ("condition", "string"),
            ("demand_d", "number"),
            ("phase", "string"),
            ("pupil_mm", "number"),
            ("reason", "string"),
            ("refraction_d", "number"),
            ("sequence", "number"),
            ("t_s", "number"),
            ("trial", "number"),
            ("valid", "bool"),
        ]
        .map(|(k, t)| (k.to_string(), t)),
        "{}",
        during["latest"]
    );
    assert_eq!(during["session"]["protocol"], "live");
    assert_eq!(during["session"]["trials_total"], 2);
    // An open-loop protocol: the page hides its closed-loop items.
    assert_eq!(during["session"]["closed_loop"], false);
    assert!(page.contains("$(\"loop-item\").hidden = !closed"));
    // Time so far and left: two trials, so less than two trials' planned time is left.
    let trial_s = during["session"]["trial_s"].as_f64().unwrap();
    let elapsed_s = during["time"]["elapsed_s"].as_f64().unwrap();
    let remaining_s = during["time"]["remaining_s"].as_f64().unwrap();
    assert!(elapsed_s > 0.0, "{}", during["time"]);
    assert!(
        remaining_s > 0.0 && remaining_s < 2.0 * trial_s,
        "{}",
        during["time"]
    );
    assert_eq!(during["session"]["rules"]["eye_lost_s"], 2.5);
    assert_eq!(during["session"]["rules"]["out_of_range_s"], 0.5);
    assert_eq!(
        during["session"]["calibrated_range_d"],
        serde_json::json!([-4.0, 2.0])
    );
    for key in [
        "offered",
        "measured",
        "skipped",
        "valid",
        "rejected",
        "latency_ms",
    ] {
        assert!(during["live"].get(key).is_some(), "live.{key}");
    }
    assert!(during["trace"].as_array().unwrap().len() > 40);
    // The latest frame with its fit drawn: the camera's 640×480, in colour.
    let (status, content_type, png) = get(addr, "/frame.png");
    assert_eq!((status, content_type.as_str()), (200, "image/png"));
    let frame = image::load_from_memory(&png).unwrap().to_rgb8();
    assert_eq!(frame.dimensions(), (640, 480));
    assert!(
        frame.pixels().any(|p| p[1] > p[0].saturating_add(100)),
        "the fitted pupil is drawn in green"
    );

    run.finish();
    let text = stream.join().unwrap();
    let dir = lab.session_dir("s1");
    let journal = journal(&dir);
    let counts = of_kind(&journal, "live_counts");
    assert_eq!(counts.len(), 1);
    let measured = counts[0]["measured"].as_u64().unwrap();
    let skipped = counts[0]["skipped"].as_u64().unwrap();
    let pending = counts[0]["pending"].as_u64().unwrap();
    assert_eq!(
        counts[0]["offered"].as_u64().unwrap(),
        measured + skipped + pending
    );
    assert!(of_kind(&journal, "frame_drop").is_empty());
    // Every measured frame reached the stream, in capture order, at the camera's rate.
    let events = events(&text);
    let frames: Vec<&Value> = events
        .iter()
        .filter(|(k, _)| k == "frame")
        .map(|(_, d)| d)
        .collect();
    assert_eq!(frames.len() as u64, measured + pending, "skipped {skipped}");
    let sequences: Vec<u64> = frames
        .iter()
        .map(|f| f["sequence"].as_u64().unwrap())
        .collect();
    assert!(sequences.windows(2).all(|w| w[0] < w[1]));
    let span_s =
        frames.last().unwrap()["t_s"].as_f64().unwrap() - frames[0]["t_s"].as_f64().unwrap();
    let rate = (frames.len() - 1) as f64 / span_s;
    assert!(
        span_s > 5.0 && rate >= 25.0,
        "{} frames over {span_s:.2} s",
        frames.len()
    );
    // And every session event, ending with the session's end.
    let session: Vec<&str> = events
        .iter()
        .filter(|(k, _)| k == "session")
        .map(|(_, d)| d["kind"].as_str().unwrap())
        .collect();
    assert_eq!(session.len(), journal.len(), "{session:?}");
    assert_eq!(session.last(), Some(&"session_end"));
    // Sparse journaling: a summary per trial, never a line per frame.
    let summaries = of_kind(&journal, "live_trial");
    assert_eq!(summaries.len(), 2);
    for s in &summaries {
        assert!(s["frames_measured"].as_u64().unwrap() >= 80, "{s}");
        // What the trials table shows besides the condition.
        assert!(s["delta_d"].is_number() && s["stimulus"].is_string(), "{s}");
        assert!(s["late_stimulus_accommodation_d"].is_number(), "{s}");
    }
    assert!(journal.len() < 120, "{} journal lines", journal.len());
}

#[test]
fn a_recorded_session_replays_into_the_monitor() {
    let lab = Lab::new();
    // Recorded as fast as the machine runs it, without a monitor.
    let out = Command::new(env!("CARGO_BIN_EXE_accom"))
        .arg("run")
        .arg(lab.dir.path().join("protocol.toml"))
        .args(["--sim", "--subject", "rec", "--out"])
        .arg(lab.dir.path().join("sessions"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let dir = lab.session_dir("rec");
    let journal = journal(&dir);
    let mut replay = Command::new(env!("CARGO_BIN_EXE_accom"));
    replay
        .arg("replay")
        .arg(&dir)
        .args(["--monitor", "127.0.0.1:0", "--speed", "2"]);
    let running = Running::spawn(replay);
    let addr = running.addr();
    // A page elsewhere whose name now points at 127.0.0.1 (DNS rebinding) is refused.
    for path in ["/api/state", "/frame.png", "/api/stream", "/"] {
        let port = addr.port();
        let (status, _, body) = get_for_host(addr, path, &format!("evil.example:{port}"));
        assert_eq!(status, 403, "{path}");
        assert!(String::from_utf8_lossy(&body).contains("127.0.0.1"));
    }
    let by_name = get_for_host(addr, "/api/state", &format!("localhost:{}", addr.port()));
    assert_eq!(by_name.0, 200);
    let stream = read_stream(addr);
    let stderr = running.finish();
    let events = events(&stream.join().unwrap());
    // "monitor replay: E events and F frames over … ; M frames measured, S skipped"
    let summary = stderr
        .iter()
        .find(|l| l.starts_with("monitor replay:"))
        .unwrap();
    let number_before = |phrase: &str| -> u64 {
        let before = summary[..summary.find(phrase).unwrap()].trim_end();
        before[before.rfind([' ', ';', ',']).unwrap() + 1..]
            .parse()
            .unwrap()
    };
    let on_disk = frame_files(&dir) as u64;
    assert_eq!(number_before(" events and"), journal.len() as u64);
    assert_eq!(number_before(" frames over"), on_disk);
    let measured = number_before(" frames measured");
    assert_eq!(measured + number_before(" skipped"), on_disk, "{summary}");
    let frames = events.iter().filter(|(k, _)| k == "frame").count() as u64;
    let session = events.iter().filter(|(k, _)| k == "session").count();
    assert_eq!((frames, session), (measured, journal.len()), "{summary}");
    // The recording's trials, placed on its timeline.
    let trials: std::collections::BTreeSet<u64> = events
        .iter()
        .filter(|(k, _)| k == "frame")
        .filter_map(|(_, f)| f["trial"].as_u64())
        .collect();
    assert_eq!(trials.into_iter().collect::<Vec<_>>(), vec![1, 2]);
}

#[test]
fn stimuli_start_on_steady_fixation_or_at_the_timeout() {
    let lab = Lab::new();
    let protocol = lab.dir.path().join("protocol.toml");
    let text = std::fs::read_to_string(&protocol).unwrap();
    let steady = |tolerance_d: f64| {
        text.replace("fixation_s = 1.0", "fixation_s = 0.5")
            .replace(
                "blank_s = 0.5\n",
                &format!(
                    "blank_s = 0.5\n\n[timing.steady_fixation]\nsteady_s = 0.5\ntolerance_d = \
                 {tolerance_d}\ntimeout_s = 2.0\n"
                ),
            )
    };
    // A steady eye: each stimulus starts once 0.5 s of fixation stayed within 0.25 D —
    // no sooner than fixation_s after the fixation flip, no later than the timeout. In
    // real time with the page, and on the virtual clock without it (the session measures
    // live on its own and keeps its clock in step).
    for (subject, tolerance_d, real_time) in [
        ("steady", 0.25, true),
        ("never", 0.01, true),
        ("virtual", 0.25, false),
    ] {
        std::fs::write(&protocol, steady(tolerance_d)).unwrap();
        if real_time {
            lab.run(subject, &[]).finish();
        } else {
            ok(&Command::new(env!("CARGO_BIN_EXE_accom"))
                .arg("run")
                .arg(&protocol)
                .args(["--sim", "--subject", subject, "--out"])
                .arg(lab.dir.path().join("sessions"))
                .output()
                .unwrap());
        }
        let journal = journal(&lab.session_dir(subject));
        let verdicts = of_kind(&journal, "fixation_steady");
        assert_eq!(verdicts.len(), 2, "{subject}");
        for v in &verdicts {
            let trial = v["trial"].as_u64().unwrap();
            let fixation = journal
                .iter()
                .find(|e| {
                    e["kind"] == "phase_onset" && e["phase"] == "fixation" && e["trial"] == trial
                })
                .unwrap();
            let stimulus = journal
                .iter()
                .find(|e| {
                    e["kind"] == "phase_onset" && e["phase"] == "stimulus" && e["trial"] == trial
                })
                .unwrap();
            let ns = |e: &Value| e["visible_ns"].as_u64().unwrap();
            let waited_s = (ns(stimulus) - ns(fixation)) as f64 * 1e-9;
            assert_eq!(stimulus["requested_ns"], v["onset_ns"], "{v}");
            if tolerance_d > 0.1 {
                assert_eq!(v["steady"], true, "{v}");
                assert!(v["range_d"].as_f64().unwrap() <= tolerance_d, "{v}");
                assert!(
                    (0.5..2.0).contains(&waited_s),
                    "{subject}: {waited_s} s: {v}"
                );
            } else {
                assert_eq!(v["steady"], false, "{v}");
                assert!(
                    (waited_s - 2.0).abs() < 0.01,
                    "{subject}: {waited_s} s: {v}"
                );
            }
        }
    }
}

/// Every flip's lateness (visible − requested), ns.
fn flip_lateness_ns(journal: &[Value]) -> Vec<u64> {
    of_kind(journal, "phase_onset")
        .iter()
        .filter_map(|e| Some(e["visible_ns"].as_u64()? - e["requested_ns"].as_u64()?))
        .collect()
}

#[test]
fn slowed_extraction_skips_frames_but_capture_and_flips_never_wait() {
    let lab = Lab::new();
    for (subject, slowdown) in [("slow10", "10"), ("slow1000", "1000")] {
        let run = lab.run(subject, &["--live-slowdown", slowdown]);
        run.finish();
        let dir = lab.session_dir(subject);
        let journal = journal(&dir);
        assert!(of_kind(&journal, "frame_drop").is_empty(), "{subject}");
        // The recorder has every frame of the 6 s at 30 frames/s.
        let end_ns = of_kind(&journal, "session_end")[0]["t_ns"]
            .as_u64()
            .unwrap();
        let frames = frame_files(&dir);
        let expected = (end_ns as f64 * 1e-9 * 30.0).floor() as usize;
        assert!(
            frames.abs_diff(expected) <= 1,
            "{subject}: {frames} frames, {expected} expected"
        );
        // Flips on time: within a refresh (60 Hz) of their request.
        let lateness = flip_lateness_ns(&journal);
        assert!(lateness.len() >= 6);
        assert!(
            lateness.iter().all(|ns| *ns < 16_666_667),
            "{subject}: {lateness:?}"
        );
        let counts = of_kind(&journal, "live_counts")[0];
        let count = |k: &str| counts[k].as_u64().unwrap();
        let (offered, skipped, pending) = (count("offered"), count("skipped"), count("pending"));
        assert_eq!(offered as usize, frames, "{subject}: every frame offered");
        // At the end, what was accepted is measured or still queued (at most the queue
        // and the frame in hand).
        assert_eq!(offered, count("measured") + skipped + pending, "{subject}");
        assert!(pending <= 5, "{subject}: {counts}");
        if slowdown == "1000" {
            assert!(skipped > offered / 2, "{subject}: {counts}");
        }
    }
}

/// The page as a browser draws it during a session: headless Chromium (Debian's
/// `chromium`, installed by scripts/system-packages.sh) takes a screenshot, kept in
/// target/monitor-page.png to look at.
#[test]
fn headless_chromium_draws_the_trace_and_the_frame() {
    let chromium = ["chromium", "chromium-browser"]
        .into_iter()
        .find(|c| Command::new(c).arg("--version").output().is_ok())
        .expect("chromium is needed (scripts/system-packages.sh installs it)");
    let lab = Lab::new();
    let run = lab.run("shot", &[]);
    let addr = run.addr();
    // Wait for three seconds of trace.
    let deadline = Instant::now() + Duration::from_secs(60);
    while state(addr)["live"]["measured"].as_u64() < Some(90) {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(200));
    }
    let shot = Path::new(env!("CARGO_TARGET_TMPDIR")).join("monitor-page.png");
    // The simulated subject blinks: a screenshot that caught a blink frame (no dark
    // pupil) is taken again, up to three times.
    let take = || {
        let _ = std::fs::remove_file(&shot);
        let profile = tempfile::tempdir().unwrap();
        // `--timeout` shoots after 3 s of loading: the stream never finishes loading, and
        // `--virtual-time-budget` waits for it forever.
        let mut browser = Command::new(chromium)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--hide-scrollbars",
                "--window-size=1400,1000",
                "--timeout=3000",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg(format!("--screenshot={}", shot.display()))
            .arg(format!("http://{addr}/"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(90);
        while browser.try_wait().unwrap().is_none() {
            if Instant::now() > deadline {
                let _ = browser.kill();
                panic!("chromium took over 90 s");
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        assert!(shot.exists(), "chromium wrote no screenshot");
        let image = image::open(&shot).unwrap().to_rgb8();
        let count = |f: &dyn Fn(&image::Rgb<u8>) -> bool| image.pixels().filter(|p| f(p)).count();
        // The accommodation trace's blue (#1f5fbf), the pupil's green (#2e9e5b), and the
        // camera frame's greys with the fit drawn in it.
        let near = |p: &image::Rgb<u8>, c: [u8; 3]| (0..3).all(|i| p[i].abs_diff(c[i]) < 40);
        let blue = count(&|p| near(p, [0x1f, 0x5f, 0xbf]));
        let green = count(&|p| near(p, [0x2e, 0x9e, 0x5b]));
        let dark = count(&|p| p[0] < 40 && p[1] < 40 && p[2] < 40);
        (blue, green, dark)
    };
    // The dark pixels of a camera frame that shows the pupil.
    const PUPIL_PIXELS: usize = 5000;
    let mut counts = take();
    for _ in 1..3 {
        if counts.2 > PUPIL_PIXELS {
            break;
        }
        counts = take();
    }
    run.finish();
    let (blue, green, dark) = counts;
    assert!(blue > 150, "{blue} trace pixels");
    assert!(green > 150, "{green} pupil-trace pixels");
    assert!(
        dark > PUPIL_PIXELS,
        "{dark} pupil pixels of the camera frame"
    );
}

/// Idle clients (half a request each) beyond what the process's open-file limit allows
/// cannot stop the recorder: the session completes, its frames are all on disk, and the
/// process exits soon after the session ends though the clients are still connected.
#[test]
fn idle_clients_beyond_the_open_file_limit_cannot_stop_the_session() {
    use std::os::unix::process::CommandExt;
    // 256 open files, soft and hard, for the session: it cannot raise them.
    const LIMIT: libc::rlim_t = 256;
    let lab = Lab::new();
    let mut command = Command::new(env!("CARGO_BIN_EXE_accom"));
    command
        .arg("run")
        .arg(lab.dir.path().join("protocol.toml"))
        .args(["--sim", "--speed", "1", "--subject", "s1", "--out"])
        .arg(lab.dir.path().join("sessions"))
        .args(["--monitor", "127.0.0.1:0"]);
    // SAFETY: setrlimit between fork and exec, on a local struct.
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: LIMIT,
                rlim_max: LIMIT,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    let run = Running::spawn(command);
    let addr = run.addr();
    let mut idle = Vec::new();
    for _ in 0..2 * LIMIT {
        let Ok(mut stream) = TcpStream::connect(addr) else {
            continue;
        };
        let _ = stream.write_all(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n");
        idle.push(stream);
    }
    assert!(idle.len() as u64 >= LIMIT, "{} connections", idle.len());
    let started = Instant::now();
    let stderr = run.finish();
    let waited = started.elapsed();
    assert!(
        !stderr.iter().any(|l| l.contains("Too many open files")),
        "{stderr:#?}"
    );
    let journal = journal(&lab.session_dir("s1"));
    let ends: Vec<&Value> = journal
        .iter()
        .filter(|e| e["kind"] == "trial_end")
        .collect();
    assert_eq!(ends.len(), 2, "{stderr:#?}");
    let end = journal
        .iter()
        .rev()
        .find(|e| e["kind"] == "session_end")
        .unwrap();
    assert_eq!(end["status"], "complete");
    // The session takes about 6 s; the server's grace after it is 2 s.
    assert!(waited < Duration::from_secs(40), "{waited:?}");
    drop(idle);
}

/// With `--monitor-stay` the page keeps serving the finished session (both trials in its
/// state) until Ctrl-C, and the process then exits 0: the session's outcome, not the
/// signal that ended the wait.
#[test]
fn the_page_stays_up_with_the_final_state_until_ctrl_c() {
    let lab = Lab::new();
    let mut run = lab.run("s1", &["--monitor-stay"]);
    let addr = run.addr();
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        assert!(Instant::now() < deadline, "{:#?}", run.stderr);
        if let Ok(line) = run.lines.recv_timeout(Duration::from_millis(100)) {
            let staying = line.contains("serving the session's final state");
            run.stderr.push(line);
            if staying {
                break;
            }
        }
    }
    // Well past the server's shutdown grace, it still answers.
    std::thread::sleep(Duration::from_secs(3));
    let state = state(addr);
    assert_eq!(state["trials"].as_array().map(Vec::len), Some(2), "{state}");
    // SAFETY: a signal to the child this test started.
    assert_eq!(
        unsafe { libc::kill(run.child.id() as i32, libc::SIGINT) },
        0
    );
    let started = Instant::now();
    run.finish();
    assert!(started.elapsed() < Duration::from_secs(10));
}

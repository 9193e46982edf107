//! `accom run` end to end on the simulated rig: a complete session, kill and resume, a
//! lens fault, refusal to resume after a change. Each test builds a tiny stimulus set.

mod common;
use common::lab::{Lab, accom, resume_ok, run_ok};
use common::{csv_fields, frame_files, journal, of_kind};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn schedule_trials(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("schedule.csv"))
        .unwrap()
        .lines()
        .count()
        - 1
}

/// Every scheduled trial ended exactly once; the journal's clock never runs backwards.
fn assert_each_trial_once(dir: &Path) -> Vec<Value> {
    let events = journal(dir);
    let mut ends: BTreeMap<u64, usize> = BTreeMap::new();
    for e in of_kind(&events, "trial_end") {
        *ends.entry(e["trial"].as_u64().unwrap()).or_default() += 1;
    }
    let n = schedule_trials(dir) as u64;
    assert_eq!(
        ends.keys().copied().collect::<Vec<_>>(),
        (1..=n).collect::<Vec<_>>()
    );
    assert!(ends.values().all(|c| *c == 1), "{ends:?}");
    let t: Vec<u64> = events.iter().map(|e| e["t_ns"].as_u64().unwrap()).collect();
    assert!(
        t.windows(2).all(|w| w[1] >= w[0]),
        "journal time went backwards"
    );
    events
}

/// Waits until the lab's running session has journaled `n` trial ends; returns its dir.
fn wait_for_trial_ends(lab: &Lab, n: usize) -> PathBuf {
    let started = Instant::now();
    loop {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the session never got going"
        );
        std::thread::sleep(Duration::from_millis(50));
        let Ok(entries) = std::fs::read_dir(lab.sessions().join("s1")) else {
            continue;
        };
        let found = entries
            .map(|e| e.unwrap().path())
            .find(|p| p.is_dir() && !p.to_string_lossy().ends_with(".partial"));
        if let Some(d) = found
            && std::fs::read_to_string(d.join("events.jsonl"))
                .is_ok_and(|t| t.matches("\"trial_end\"").count() >= n)
        {
            return d;
        }
    }
}

#[test]
fn a_simulated_session_runs_and_extraction_sees_the_responses() {
    // A 1 s fixation, so the pre-stimulus baseline is steady.
    let lab = Lab::with_fixation(1, 1.0, 3.0);
    let out = run_ok(&mut lab.run(&[]));
    let dir = lab.session_dir();
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        dir.display().to_string()
    );
    // The plan's session time is the run's (the break counted at the subject's rest).
    let stderr = String::from_utf8_lossy(&out.stderr);
    let seconds_before = |marker: &str| -> f64 {
        let head = &stderr[..stderr.find(marker).unwrap_or_else(|| panic!("{stderr}"))];
        head.rsplit(' ').next().unwrap().parse().unwrap()
    };
    let planned_s = seconds_before(" s of session time (its break included)");
    let ran_s = seconds_before(" s of session time in ");
    assert!((planned_s - ran_s).abs() <= 1.0, "{stderr}");
    let events = assert_each_trial_once(&dir);
    let end = of_kind(&events, "session_end");
    assert_eq!(end.len(), 1);
    assert_eq!(end[0]["status"], "complete");
    assert_eq!(end[0]["lens_safe"], true);
    assert_eq!(
        of_kind(&events, "break_start").len(),
        1,
        "a break after trial 4"
    );
    // Every lens command has its reply; Real Change onsets come after the lens settled.
    assert_eq!(
        of_kind(&events, "lens_command").len(),
        of_kind(&events, "lens_reply").len()
    );
    assert!(
        of_kind(&events, "warning").is_empty(),
        "{:?}",
        of_kind(&events, "warning")
    );
    // Real Change stimuli are magnified so their retinal size stays what it was at the
    // fixation power; rendered stimuli are shown as rendered. Scales are journaled.
    let rig = accom::hardware::rig::Rig::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml"),
    )
    .unwrap();
    let schedule = std::fs::read_to_string(dir.join("schedule.csv")).unwrap();
    for row in schedule.lines().skip(1) {
        let f = csv_fields(row);
        let onset = of_kind(&events, "phase_onset")
            .into_iter()
            .find(|e| e["phase"] == "stimulus" && e["trial"].as_u64() == f[0].parse().ok())
            .unwrap();
        let scale = onset["retinal_scale"].as_f64().unwrap();
        let (lens, fixation): (f64, f64) = (f[5].parse().unwrap(), f[7].parse().unwrap());
        let expected = rig.chain.magnification(fixation) / rig.chain.magnification(lens);
        assert!(
            (scale - expected).abs() < 1e-6,
            "trial {}: {scale} vs {expected}",
            f[0]
        );
        if f[1] == "real-change" {
            assert!((scale - 1.0).abs() > 0.005, "trial {}: {scale}", f[0]);
        } else {
            assert_eq!(scale, 1.0);
        }
    }
    let info = std::fs::read_to_string(dir.join("session.toml")).unwrap();
    for key in [
        "subject = \"s1\"",
        "seed = 9",
        "[protocol]",
        "[rig]",
        "[stimulus_manifest]",
        "git_revision",
        "host",
    ] {
        assert!(info.contains(key), "session.toml lacks {key}");
    }
    // 30 Hz frames for the whole session, all on disk and indexed.
    let last_t_s = events.last().unwrap()["t_ns"].as_u64().unwrap() as f64 * 1e-9;
    let frames = frame_files(&dir);
    assert!(
        (frames as f64 - last_t_s * 30.0).abs() < 3.0,
        "{frames} frames for {last_t_s} s"
    );
    let index = std::fs::read_to_string(dir.join("frames/timestamps.csv")).unwrap();
    assert_eq!(index.lines().count(), frames + 1);
    // Only what a real session holds is inside (its lock file included); the hidden state
    // is beside it.
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "events.jsonl",
            "frames",
            "schedule.csv",
            "schedule.json",
            "session.lock",
            "session.toml",
            "trials.csv",
            "trials.json"
        ]
    );
    // The run's trial table, from the journal: one complete row per trial, its onset the
    // journaled flip, every parameter on every row.
    let trials = std::fs::read_to_string(dir.join("trials.csv")).unwrap();
    let header = csv_fields(trials.lines().next().unwrap());
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<Vec<String>> = trials.lines().skip(1).map(csv_fields).collect();
    assert_eq!(rows.len(), schedule_trials(&dir));
    for row in &rows {
        assert_eq!(row[column("outcome")], "complete");
        assert_eq!(row[column("subject")], "s1");
        assert_eq!(row[column("seed")], "9");
        assert_eq!(row[column("accom_version")], env!("CARGO_PKG_VERSION"));
        let trial: u64 = row[column("trial")].parse().unwrap();
        let onset = of_kind(&events, "phase_onset")
            .into_iter()
            .find(|e| e["phase"] == "stimulus" && e["trial"] == trial)
            .unwrap();
        let onset_s: f64 = row[column("onset_s")].parse().unwrap();
        assert!((onset_s - onset["visible_ns"].as_u64().unwrap() as f64 * 1e-9).abs() < 1e-6);
        let real_change = row[column("condition")] == "real-change";
        assert_eq!(
            row[column("lens_set_ms")].is_empty(),
            !real_change,
            "{row:?}"
        );
    }
    let truth_path = accom::record::session_dir::SessionDir::at(&dir)
        .sim_truth_csv()
        .unwrap();
    assert!(truth_path.exists(), "{}", truth_path.display());
    let subject_dir = dir.parent().unwrap();
    assert!(
        std::fs::read_dir(subject_dir)
            .unwrap()
            .all(|e| e.unwrap().path().is_dir()),
        "only session folders beside the session"
    );

    // Extraction (with the rig's calibration) recovers the refraction the subject had.
    run_ok(accom().arg("extract").arg(&dir));
    let tables = common::assert_sidecars(&dir);
    assert_eq!(
        tables.len(),
        4,
        "schedule, trials, frame index, frames: {tables:?}"
    );
    let frames_csv = std::fs::read_to_string(dir.join("derived/frames.csv")).unwrap();
    let truth_csv = std::fs::read_to_string(&truth_path).unwrap();
    let measured: Vec<Vec<String>> = frames_csv.lines().skip(1).map(csv_fields).collect();
    let truth: Vec<Vec<String>> = truth_csv.lines().skip(1).map(csv_fields).collect();
    assert_eq!(measured.len(), truth.len());
    let errors: Vec<f64> = measured
        .iter()
        .zip(&truth)
        .filter(|(m, _)| m[4] == "1")
        .map(|(m, t)| m[3].parse::<f64>().unwrap() - t[2].parse::<f64>().unwrap())
        .collect();
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!(
        errors.len() as f64 > 0.8 * measured.len() as f64,
        "{} valid of {}",
        errors.len(),
        measured.len()
    );
    assert!(rms < 0.05, "refraction RMS {rms} D");

    // A nearer Real Change stimulus makes the measured refraction more negative by about
    // the gain (0.8 D per D); Defocus Only barely moves it.
    let onset = |condition: &str, delta: f64| -> f64 {
        let trial = std::fs::read_to_string(dir.join("schedule.csv"))
            .unwrap()
            .lines()
            .skip(1)
            .map(csv_fields)
            .find(|c| c[1] == condition && (c[3].parse::<f64>().unwrap() - delta).abs() < 1e-9)
            .unwrap()[0]
            .parse::<u64>()
            .unwrap();
        of_kind(&events, "trial_end")
            .into_iter()
            .find(|e| e["trial"] == trial)
            .unwrap()["stimulus_onset_ns"]
            .as_u64()
            .unwrap() as f64
            * 1e-9
    };
    let mean_refraction = |from_s: f64, to_s: f64| -> f64 {
        let v: Vec<f64> = measured
            .iter()
            .filter(|m| m[4] == "1")
            .filter(|m| (from_s..to_s).contains(&m[1].parse::<f64>().unwrap()))
            .map(|m| m[3].parse::<f64>().unwrap())
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let response = |condition: &str, delta: f64| {
        let t = onset(condition, delta);
        mean_refraction(t - 0.4, t) - mean_refraction(t + 2.0, t + 3.0)
    };
    let real = response("real-change", 1.0);
    let chroma = response("defocus-plus-lca", 1.0);
    let conventional = response("defocus-only", 1.0);
    eprintln!(
        "refraction RMS {rms:.4} D over {} valid frames; responses to +1 D: real change {real:.3} D, defocus plus LCA {chroma:.3} D, defocus only {conventional:.3} D",
        errors.len()
    );
    assert!((0.5..1.1).contains(&real), "real change response {real} D");
    // The tiny set's Tikhonov ChromaBlur is a weaker cue than the study set's (64×36
    // pixels hold little of the 3 c/deg band the simulated eye reads), but it has the sign.
    assert!(
        chroma > 0.2 && chroma < real + 0.2,
        "defocus plus LCA response {chroma} D"
    );
    assert!(
        conventional.abs() < 0.3,
        "defocus only response {conventional} D"
    );
}

#[test]
fn a_killed_session_resumes_without_losing_or_repeating_a_trial() {
    let lab = Lab::new(2, 1.0);
    // Paced at 6× real time, so there is time to kill it mid-session.
    let mut child = lab
        .run(&["--speed", "6"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let dir = wait_for_trial_ends(&lab, 3);
    // Mid-trial, if the timing allows: wait until a trial has started but not ended.
    std::thread::sleep(Duration::from_millis(150));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let before = journal(&dir);
    let ended_before = of_kind(&before, "trial_end").len();
    assert!(
        ended_before < schedule_trials(&dir),
        "killed too late: the session had finished"
    );
    assert!(of_kind(&before, "session_end").is_empty());

    resume_ok(&dir);
    let events = assert_each_trial_once(&dir);
    assert_eq!(of_kind(&events, "session_resume").len(), 1);
    assert_eq!(
        of_kind(&events, "session_end").last().unwrap()["status"],
        "complete"
    );
    // A trial cut off mid-way ran again, journaled as a second attempt.
    let starts = of_kind(&events, "trial_start");
    let reruns: Vec<&&Value> = starts.iter().filter(|e| e["attempt"] == 2).collect();
    assert_eq!(starts.len(), schedule_trials(&dir) + reruns.len());
    for r in &reruns {
        assert!(
            of_kind(&before, "trial_start")
                .iter()
                .any(|e| e["trial"] == r["trial"])
        );
    }
    // The trial table has a row per attempt: the cut-off ones say so.
    let table = std::fs::read_to_string(dir.join("trials.csv")).unwrap();
    let header = csv_fields(table.lines().next().unwrap());
    let column = |name: &str| header.iter().position(|h| h == name).unwrap();
    let rows: Vec<Vec<String>> = table.lines().skip(1).map(csv_fields).collect();
    assert_eq!(rows.len(), starts.len());
    for r in &reruns {
        let trial = r["trial"].to_string();
        let outcomes: Vec<(&str, &str)> = rows
            .iter()
            .filter(|row| row[column("trial")] == trial)
            .map(|row| {
                (
                    row[column("attempt")].as_str(),
                    row[column("outcome")].as_str(),
                )
            })
            .collect();
        assert_eq!(outcomes, [("1", "cut_off"), ("2", "complete")], "{table}");
    }
    // Frames continue: indexed once each, sequence numbers increasing.
    let index = std::fs::read_to_string(dir.join("frames/timestamps.csv")).unwrap();
    let sequences: Vec<u64> = index
        .lines()
        .skip(1)
        .map(|l| csv_fields(l)[2].parse().unwrap())
        .collect();
    assert_eq!(sequences.len(), frame_files(&dir));
    assert!(sequences.windows(2).all(|w| w[1] > w[0]));
    // A complete session is not resumed again.
    let again = accom()
        .args(["run", "--resume"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("already complete"));
}

#[test]
fn a_second_writer_is_refused_while_the_first_runs() {
    let lab = Lab::new(2, 1.0);
    let mut child = lab
        .run(&["--speed", "4"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let dir = wait_for_trial_ends(&lab, 1);
    let holder = format!("pid {}", child.id());
    for args in [&["run", "--resume"][..], &["extract"], &["export"]] {
        let out = accom().args(args).arg(&dir).output().unwrap();
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {text}");
        assert!(
            text.contains("in use by another accom") && text.contains(&holder),
            "{args:?}: {text}"
        );
    }
    assert!(child.wait().unwrap().success());
    // The lock went with its holder: the finished session extracts and exports.
    run_ok(accom().arg("extract").arg(&dir));
    run_ok(accom().arg("export").arg(&dir));
    assert_each_trial_once(&dir);
}

#[test]
fn a_lens_fault_ends_the_session_cleanly_and_it_can_be_resumed() {
    let lab = Lab::new(1, 1.0);
    let out = lab
        .run(&["--sim-fault", "lens-timeout@4.0"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("incomplete") && stderr.contains("--resume"),
        "{stderr}"
    );
    let dir = lab.session_dir();
    let events = journal(&dir);
    let end = of_kind(&events, "session_end");
    assert_eq!(end.len(), 1);
    assert_eq!(end[0]["status"], "incomplete");
    assert!(
        end[0]["reason"].as_str().unwrap().contains("device error"),
        "{}",
        end[0]
    );
    assert_eq!(end[0]["lens_safe"], true, "the lens must be left safe");
    assert_eq!(of_kind(&events, "trial_aborted").len(), 1);
    // The driver's failed exchanges are in the journal.
    assert!(
        of_kind(&events, "lens_reply")
            .iter()
            .any(|e| e.get("error").is_some())
    );

    // Changing the protocol refuses a resume; --force runs the rest anyway.
    let protocol = std::fs::read_to_string(lab.protocol()).unwrap();
    std::fs::write(lab.protocol(), format!("{protocol}\n# edited\n")).unwrap();
    let refused = accom()
        .args(["run", "--resume"])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("changed"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    run_ok(accom().args(["run", "--force", "--resume"]).arg(&dir));
    let events = assert_each_trial_once(&dir);
    let resume = of_kind(&events, "session_resume");
    assert_eq!(resume[0]["forced"], true);
    assert_eq!(resume[0]["changed"][0], "the protocol");
}

#[test]
fn bad_input_exits_2_before_anything_is_written() {
    let lab = Lab::new(1, 1.0);
    let text = std::fs::read_to_string(lab.protocol()).unwrap();
    std::fs::write(
        lab.protocol(),
        text.replace("blank_s = 0.5", "blank_s = -0.5"),
    )
    .unwrap();
    let out = lab.run(&[]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("`timing.blank_s`"));
    assert!(
        !lab.sessions().exists(),
        "nothing may be written for bad input"
    );
}

/// Ctrl-C and the termination signals a service manager, a closed terminal or a user sends:
/// each takes the safe path (lens safe, `lens_safe` and `session_end` journaled, the
/// session resumable) and exits with 128 + the signal's number.
#[test]
fn every_termination_signal_ends_the_session_with_the_lens_safe() {
    for (signal, code) in [("INT", 130), ("TERM", 143), ("HUP", 129), ("QUIT", 131)] {
        let lab = Lab::new(2, 1.0);
        let child = lab
            .run(&["--speed", "6"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let dir = wait_for_trial_ends(&lab, 1);
        let status = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "SIG{signal}: {stderr}");
        assert!(stderr.contains("interrupted"), "SIG{signal}: {stderr}");
        assert!(stderr.contains(&format!("SIG{signal}")), "{stderr}");
        let events = journal(&dir);
        let end = of_kind(&events, "session_end");
        assert_eq!(end.len(), 1, "SIG{signal}");
        assert_eq!(end[0]["status"], "incomplete");
        assert_eq!(
            end[0]["reason"],
            "interrupted (Ctrl-C or a termination signal)"
        );
        assert_eq!(end[0]["lens_safe"], true);
        assert_eq!(of_kind(&events, "lens_safe").len(), 1, "SIG{signal}");
        // And it resumes to the end.
        resume_ok(&dir);
    }
}

/// Share of a PNG's pixels that are not white, and how many distinct colours it has.
fn ink(path: &Path) -> (f64, usize) {
    let image = image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let total = image.pixels().len() as f64;
    let inked = image.pixels().filter(|p| p.0 != [255, 255, 255]).count() as f64;
    let colours: std::collections::BTreeSet<[u8; 3]> = image.pixels().map(|p| p.0).collect();
    (inked / total, colours.len())
}

#[test]
fn two_subjects_export_to_traces_statistics_and_plots_and_replay_matches() {
    let lab = Lab::with_fixation(2, 1.0, 3.0);
    for (subject, seed) in [("s1", "3"), ("s2", "4")] {
        run_ok(
            accom()
                .arg("run")
                .arg(lab.protocol())
                .args([
                    "--sim",
                    "--no-sim-truth",
                    "--subject",
                    subject,
                    "--seed",
                    seed,
                    "--out",
                ])
                .arg(lab.sessions()),
        );
    }
    let sessions: Vec<PathBuf> = ["s1", "s2"]
        .iter()
        .map(|s| {
            let dir = std::fs::read_dir(lab.sessions().join(s))
                .unwrap()
                .next()
                .unwrap()
                .unwrap()
                .path();
            run_ok(accom().arg("extract").arg(&dir));
            dir
        })
        .collect();
    let out = lab.dir.path().join("export");
    // A glob over the sessions meets a note beside them: skipped with a word.
    let note = lab.sessions().join("s2").join("notes.txt");
    std::fs::write(&note, "subject 2 wore contacts").unwrap();
    let exported = run_ok(
        accom()
            .arg("export")
            .args(&sessions)
            .arg(&note)
            .arg("--out")
            .arg(&out),
    );
    let said = String::from_utf8_lossy(&exported.stderr);
    assert!(
        said.contains("skipping") && said.contains("not a session folder"),
        "{said}"
    );
    let read = |name: &str| std::fs::read_to_string(out.join(name)).unwrap();
    let tables = common::assert_sidecars(&out);
    assert_eq!(tables.len(), 6, "{tables:?}");

    let traces = read("traces.csv");
    assert!(traces.starts_with(
        "subject,session,trial,condition,delta_d,t_s,accommodation_d,pupil_mm,valid\n"
    ));
    // Sign convention: a nearer Real Change gives a positive response, a farther one a
    // negative response, for both subjects.
    let trials = read("trials.csv");
    let header = csv_fields(trials.lines().next().unwrap());
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let mut responses: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for line in trials.lines().skip(1) {
        let f = csv_fields(line);
        if let Ok(r) = f[column("response_d")].parse::<f64>() {
            responses
                .entry((f[column("condition")].clone(), f[column("delta_d")].clone()))
                .or_default()
                .push(r);
        }
    }
    let mean = |c: &str, d: &str| {
        let v = &responses[&(c.to_string(), d.to_string())];
        assert_eq!(v.len(), 4, "{c} {d}: two subjects × two repeats");
        v.iter().sum::<f64>() / v.len() as f64
    };
    assert!(
        mean("real-change", "1") > 0.4,
        "{}",
        mean("real-change", "1")
    );
    assert!(
        mean("real-change", "-1") < -0.4,
        "{}",
        mean("real-change", "-1")
    );
    assert!(mean("defocus-only", "1").abs() < 0.3);

    // Statistics on the signed response (the default, the paper's measure): both ANOVAs,
    // the condition × change interaction found by the trial-level one (conditions differ
    // in how far they follow the change), and Real Change against Defocus Only at +1 D
    // after Bonferroni correction.
    let anova = read("anova.csv");
    let row = |model: &str, term: &str| -> Vec<String> {
        anova
            .lines()
            .map(csv_fields)
            .find(|f| f[1] == model && f[3] == term)
            .unwrap_or_else(|| panic!("no {model} {term} in\n{anova}"))
    };
    let interaction = row("factorial", "condition × change");
    assert_eq!(interaction[2], "response_d");
    assert_eq!(interaction[4], "2");
    assert!(
        interaction[8].parse::<f64>().unwrap() < 0.001,
        "{interaction:?}"
    );
    assert_eq!(row("factorial", "residual")[4], "12");
    let repeated = row("repeated-measures", "condition");
    assert_eq!(repeated[10], "2", "error df (3 − 1)(2 − 1)");
    assert!(!repeated[11].is_empty(), "Greenhouse–Geisser ε");
    let pairwise = read("pairwise.csv");
    let rc_do = pairwise
        .lines()
        .find(|l| l.starts_with("tiny,factorial,response_d,1,real-change,defocus-only,"))
        .unwrap_or_else(|| panic!("no comparison at +1 D in\n{pairwise}"));
    let f = csv_fields(rc_do);
    assert!(f[13].parse::<f64>().unwrap() < 0.05, "{rc_do}");
    let report = read("statistics.md");
    assert!(report.contains("### Repeated-measures ANOVA"));
    assert!(report.contains("| condition × change × subject |"));

    // Plots are written and drawn on: curves in several colours, not a blank canvas.
    for name in ["s1_tiny_median", "s1_tiny_trials", "s2_tiny_conditions"] {
        let (inked, colours) = ink(&out.join("plots").join(format!("{name}.png")));
        assert!(inked > 0.03, "{name}: {:.1} % inked", inked * 100.0);
        assert!(colours > 20, "{name}: {colours} colours");
    }

    // Reanalysis with another calibration: half the ring slope doubles every response;
    // the session's own per-frame file is left as it was.
    let original_frames = std::fs::read(sessions[0].join("derived/frames.csv")).unwrap();
    let original = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-autorefractor-calibration.toml"),
    )
    .unwrap();
    let slope_line = original
        .lines()
        .find(|l| l.starts_with("slope_px_per_d = "))
        .unwrap();
    let slope: f64 = slope_line["slope_px_per_d = ".len()..].parse().unwrap();
    let calibration = original.replace(slope_line, &format!("slope_px_per_d = {}", slope / 2.0));
    let half_slope = lab.dir.path().join("half-slope.toml");
    std::fs::write(&half_slope, calibration).unwrap();
    let reanalysis = run_ok(
        accom()
            .arg("export")
            .arg(&sessions[0])
            .arg("--reanalyse")
            .arg(&half_slope),
    );
    let listed = String::from_utf8_lossy(&reanalysis.stdout).into_owned();
    let new_trials = PathBuf::from(listed.lines().find(|l| l.ends_with("trials.csv")).unwrap());
    assert!(
        new_trials.starts_with(sessions[0].join("derived")),
        "{listed}"
    );
    assert!(
        new_trials
            .parent()
            .unwrap()
            .join("reanalysis/calibration.toml")
            .exists()
    );
    assert_eq!(
        std::fs::read(sessions[0].join("derived/frames.csv")).unwrap(),
        original_frames
    );
    let responses_of = |text: &str| -> Vec<f64> {
        text.lines()
            .skip(1)
            .filter(|l| l.contains(",s1,") || l.starts_with("s1,"))
            .filter_map(|l| csv_fields(l).get(column("response_d"))?.parse().ok())
            .collect()
    };
    let before = responses_of(&trials);
    let after = responses_of(&std::fs::read_to_string(&new_trials).unwrap());
    assert_eq!(before.len(), after.len());
    for (b, a) in before.iter().zip(&after) {
        assert!((a - 2.0 * b).abs() < 0.01 + 0.01 * b.abs(), "{b} → {a}");
    }

    // Replaying the first session on the simulated rig matches its recording.
    let replay = run_ok(accom().arg("replay").arg(&sessions[0]).arg("--sim"));
    let stderr = String::from_utf8_lossy(&replay.stderr);
    assert!(stderr.contains(" 0 mismatches"), "{stderr}");
    let report_path = PathBuf::from(String::from_utf8_lossy(&replay.stdout).trim());
    assert!(report_path.exists());
}

#[test]
fn verbosity_flags_choose_what_the_terminal_shows() {
    let lab = Lab::new(1, 0.5);
    let disk_note = "disk: the session needs about";
    let stderr_of = |flags: &[&str], env: Option<&str>| {
        let mut c = accom();
        c.args(flags)
            .arg("run")
            .arg(lab.protocol())
            .args(["--sim", "--subject", "s1", "--out"])
            .arg(lab.sessions());
        c.env_remove("ACCOM_LOG");
        if let Some(level) = env {
            c.env("ACCOM_LOG", level);
        }
        String::from_utf8_lossy(&run_ok(&mut c).stderr).into_owned()
    };
    // Warnings by default: the info note is not shown; -v and ACCOM_LOG=info show it; -q
    // overrides ACCOM_LOG.
    assert!(!stderr_of(&[], None).contains(disk_note));
    assert!(stderr_of(&["-v"], None).contains(disk_note));
    assert!(stderr_of(&[], Some("info")).contains(disk_note));
    assert!(!stderr_of(&["-q"], Some("info")).contains(disk_note));
    // -q: errors only. The plan, "session complete" and "next:" are not errors; the
    // session's folder is still the result on stdout.
    assert_eq!(stderr_of(&["-q"], None), "");
    let mut quiet = lab.run(&["-q"]);
    let done = run_ok(&mut quiet);
    assert!(String::from_utf8_lossy(&done.stdout).contains("s1"));
    assert!(done.stderr.is_empty());
    let out = accom()
        .args(["-q", "-v", "completions", "bash"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "-q and -v together are refused");
}

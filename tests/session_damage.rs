//! Damaged sessions, as a lab would meet them: a copy with its journal emptied, doubled
//! or cut, a stray frame, a start that fails before trial 1, a disk too small; each is
//! refused with the file and line (exit 2) until told otherwise, and a resume repairs
//! only what a kill leaves.

mod common;
use common::lab::{Lab, accom, resume_ok, run_ok};
use common::{journal, of_kind};
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// A copy of a finished, extracted session with `damage` done to it.
fn damaged_copy(dir: &Path, name: &str, damage: impl FnOnce(&Path)) -> PathBuf {
    let copy = dir.parent().unwrap().join(name);
    let status = Command::new("cp")
        .arg("-r")
        .arg(dir)
        .arg(&copy)
        .status()
        .unwrap();
    assert!(status.success());
    damage(&copy);
    copy
}

#[test]
fn damaged_sessions_are_refused_with_file_and_line_until_told_otherwise() {
    let lab = Lab::new(1, 1.0);
    run_ok(&mut lab.run(&[]));
    let dir = lab.session_dir();
    run_ok(accom().arg("extract").arg(&dir));
    let journal_text = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    let lines = journal_text.lines().count();
    let cases: Vec<(&str, PathBuf, String)> = vec![
        (
            "emptied",
            damaged_copy(&dir, "emptied", |d| {
                std::fs::write(d.join("events.jsonl"), "").unwrap()
            }),
            "events.jsonl: no events: the journal is empty".into(),
        ),
        (
            "doubled",
            damaged_copy(&dir, "doubled", |d| {
                std::fs::write(d.join("events.jsonl"), journal_text.repeat(2)).unwrap()
            }),
            format!(
                "events.jsonl, line {}: event seq 0 again (first on line 1)",
                lines + 1
            ),
        ),
        (
            "a stray frame",
            damaged_copy(&dir, "stray", |d| {
                let frames = d.join("frames");
                let first = std::fs::read_dir(&frames)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .filter(|p| p.extension().is_some_and(|x| x == "png"))
                    .min()
                    .unwrap();
                let stray = first.with_file_name(format!(
                    "{} copy.png",
                    first.file_stem().unwrap().to_string_lossy()
                ));
                std::fs::copy(&first, stray).unwrap();
            }),
            "copy.png: a frame file with no row in timestamps.csv".into(),
        ),
    ];
    for (what, copy, expected) in &cases {
        for args in [&["export"][..], &["run", "--resume"], &["replay", "--sim"]] {
            let out = accom().args(args).arg(copy).output().unwrap();
            let text = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{what}, {args:?}: {text}");
            assert!(text.contains(expected.as_str()), "{what}, {args:?}: {text}");
        }
    }
    // Half a journal: the trials it lost are named, and with --allow-incomplete the rest
    // exports and the replay counts what is missing as mismatches.
    let half = damaged_copy(&dir, "half", |d| {
        std::fs::write(
            d.join("events.jsonl"),
            &journal_text[..journal_text.len() / 2],
        )
        .unwrap()
    });
    let out = accom().arg("export").arg(&half).output().unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{text}");
    assert!(text.contains("partial last line"), "{text}");
    assert!(
        text.contains("scheduled trials have no trial_end"),
        "{text}"
    );
    let out = run_ok(accom().args(["export", "--allow-incomplete"]).arg(&half));
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("exported incomplete"), "{text}");
    let mut reader = csv::Reader::from_path(half.join("derived/trials.csv")).unwrap();
    let exported = reader.records().count();
    assert!((1..6).contains(&exported), "{exported} of 6 trials");
    let out = accom()
        .args(["replay", "--sim", "--allow-incomplete"])
        .arg(&half)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(!text.contains(" 0 mismatches"), "{text}");
    // The session itself is whole.
    run_ok(accom().arg("export").arg(&dir));
}

#[test]
fn a_start_that_fails_before_its_first_trial_leaves_nothing_behind() {
    let lab = Lab::new(1, 1.0);
    let out = lab
        .run(&["--sim-fault", "lens-disconnect@0"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(
        text.contains("could not start") && text.contains("was removed"),
        "{text}"
    );
    assert!(
        std::fs::read_dir(lab.sessions())
            .map(|mut d| d.next().is_none())
            .unwrap_or(true),
        "a failed start left {:?}",
        std::fs::read_dir(lab.sessions()).map(|d| d.count())
    );
}

#[test]
fn a_session_the_disk_cannot_hold_is_refused_before_anything_is_created() {
    // 6,000 trials of 20 minutes at 30 Hz: about 80 TB of frames, more than any disk here.
    let lab = Lab::with_fixation(1000, 600.0, 600.0);
    let out = lab.run(&[]).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("not enough disk")
            && stderr.contains("GB are free")
            && stderr.contains("640×480"),
        "{stderr}"
    );
    assert!(!lab.sessions().exists(), "a session folder was created");
}

/// Resume trusts only what a kill can leave: a journal cut short (frames on disk past
/// several trial boundaries), a time near 2^64 ns and a `trial_end` the schedule does not
/// have are refused with the line, and nothing is written.
#[test]
fn resume_refuses_damage_that_no_kill_leaves() {
    let lab = Lab::new(1, 0.5);
    run_ok(&mut lab.run(&[]));
    let dir = lab.session_dir();
    let text = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    let lines: Vec<String> = text.lines().map(str::to_string).collect();
    let events: Vec<Value> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // The journal up to (not including) the first trial_end: trial 1 is running.
    let first_end = events
        .iter()
        .position(|e| e["kind"] == "trial_end")
        .unwrap();
    // Up to the last trial_end but one: a kill in the last trial.
    let ends: Vec<usize> = (0..events.len())
        .filter(|&i| events[i]["kind"] == "trial_end")
        .collect();
    let in_last_trial = ends[ends.len() - 2] + 1;
    let event = |seq: usize, t_ns: u64, kind: &str, extra: &str| {
        format!("{{\"seq\":{seq},\"t_ns\":{t_ns},\"kind\":\"{kind}\"{extra}}}")
    };
    let last_t = |n: usize| events[n - 1]["t_ns"].as_u64().unwrap();
    let newer_format = [
        &[lines[0].replace("\"journal_format\":1,", "\"journal_format\":99,")][..],
        &lines[1..],
    ]
    .concat();
    assert_ne!(
        newer_format[0], lines[0],
        "session_start carries its format"
    );
    let cases: Vec<(&str, Vec<String>, &str)> = vec![
        (
            "newer",
            newer_format,
            "the journal is format 99 and this accom reads format 1",
        ),
        (
            "cut",
            lines[..first_end].to_vec(),
            "past the journal's last event",
        ),
        (
            "time",
            [
                &lines[..in_last_trial],
                &[event(
                    in_last_trial,
                    u64::MAX,
                    "warning",
                    ",\"message\":\"x\"",
                )][..],
            ]
            .concat(),
            "beyond 30 days of session clock",
        ),
        (
            "trial",
            [
                &lines[..in_last_trial],
                &[event(
                    in_last_trial,
                    last_t(in_last_trial) + 1,
                    "trial_end",
                    ",\"trial\":99,\"stimulus_onset_ns\":0,\"frames_on_disk\":0",
                )][..],
            ]
            .concat(),
            "which the schedule",
        ),
    ];
    let with_journal = |name: &str, journal: &[String]| {
        damaged_copy(&dir, name, |d| {
            std::fs::write(d.join("events.jsonl"), journal.join("\n") + "\n").unwrap()
        })
    };
    for (name, journal_lines, expected) in cases {
        let copy = with_journal(name, &journal_lines);
        let before = std::fs::read(copy.join("events.jsonl")).unwrap();
        let out = accom()
            .args(["run", "--resume"])
            .arg(&copy)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: resumed\n{stderr}");
        assert!(stderr.contains(expected), "{name}: {stderr}");
        assert!(
            stderr.contains("events.jsonl") || stderr.contains("frames"),
            "{name}: {stderr}"
        );
        assert_eq!(
            std::fs::read(copy.join("events.jsonl")).unwrap(),
            before,
            "{name}: the journal was written"
        );
    }
    // What a kill leaves (the journal in the last trial) still resumes.
    resume_ok(&with_journal("kill", &lines[..in_last_trial]));

    // A kill after the last trial_end (no session_end, no trials.csv): the resume runs no
    // trial, makes the lens safe, closes the session and writes its trial table.
    let last_end = *ends.last().unwrap();
    let after_last = with_journal("after_last", &lines[..=last_end]);
    std::fs::remove_file(after_last.join("trials.csv")).unwrap();
    resume_ok(&after_last);
    let resumed = journal(&after_last);
    assert_eq!(
        of_kind(&resumed, "trial_start").len(),
        ends.len(),
        "a trial ran again"
    );
    let tail: Vec<&str> = resumed[last_end + 1..]
        .iter()
        .map(|e| e["kind"].as_str().unwrap())
        .collect();
    assert!(tail.contains(&"lens_safe"), "{tail:?}");
    assert_eq!(resumed.last().unwrap()["kind"], "session_end");
    assert_eq!(resumed.last().unwrap()["status"], "complete");
    let table = std::fs::read_to_string(after_last.join("trials.csv")).unwrap();
    assert_eq!(table.lines().count(), ends.len() + 1, "{table}");

    // Runs by another accom version: an earlier one resumes and is named in the journal
    // and on the terminal; a later one is refused unless forced.
    let with_version = |name: &str, version: &str| {
        damaged_copy(&dir, name, |d| {
            let toml = std::fs::read_to_string(d.join("session.toml")).unwrap();
            let ours = format!("accom_version = \"{}\"", env!("CARGO_PKG_VERSION"));
            assert!(toml.contains(&ours), "{toml}");
            let theirs = format!("accom_version = \"{version}\"");
            std::fs::write(d.join("session.toml"), toml.replace(&ours, &theirs)).unwrap();
            std::fs::write(
                d.join("events.jsonl"),
                lines[..in_last_trial].join("\n") + "\n",
            )
            .unwrap();
        })
    };
    let older = with_version("older", "0.0.1");
    let out = resume_ok(&older);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("by accom 0.0.1"), "{stderr}");
    let resume = of_kind(&journal(&older), "session_resume")[0].clone();
    assert_eq!(
        resume["earlier_runs_by_other_versions"],
        serde_json::json!(["0.0.1"])
    );
    let later = with_version("later", "99.0.0");
    let out = accom()
        .args(["run", "--resume"])
        .arg(&later)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("later than this accom"));
    run_ok(accom().args(["run", "--force", "--resume"]).arg(&later));
}

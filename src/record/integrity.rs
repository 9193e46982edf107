//! Is a session whole? The journal's lines, its sequence numbers and its trials against
//! the schedule, and the frame files against their index, each problem with its file and
//! line.
//!
//! Some problems are what a killed run leaves and `accom run --resume` repairs (a partial
//! last line, trials not yet run, frames written after the index's last row); the rest are
//! damage that no resume can undo (a gap or a duplicate in the journal, a journal that
//! does not begin with `session_start`, a stray or a missing frame file, a `trial_end` the
//! schedule does not have, times beyond any session's clock, frames more than a trial past
//! the journal's end). Resume refuses damage; export and replay refuse both unless told
//! `--allow-incomplete`.
//!
//! Past 600 lines with its tests: one question, whether a session is whole, asked of the
//! journal, the trials and the frames together (each check needs the others' findings).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use super::RecordError;
use super::event::{Entry, JournalEvent};
use super::journal::{check_format, parse_event};
use super::session_dir::SessionDir;
use crate::hardware::camera::image_dir::{
    TIMESTAMPS_FILE, list_frame_files, parse_recorder_name, read_index,
};

const DAY_NS: u64 = 86_400_000_000_000;
/// The latest session-clock time any run can write: 30 days (a session's clock runs only
/// while accom runs it). Later times are damage, and every sum on the clock stays far
/// from overflowing.
const MAX_SESSION_CLOCK_NS: u64 = 30 * DAY_NS;

/// One thing wrong with a session.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub path: PathBuf,
    /// The line in `path` (1-based), when the problem is on one.
    pub line: Option<usize>,
    pub what: String,
    /// What a killed run leaves and a resume repairs (rather than damage).
    pub after_kill: bool,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ", line {line}")?;
        }
        write!(f, ": {}", self.what)
    }
}

/// The events of a journal that could be read (each with its line) and what is wrong.
#[derive(Debug, Clone, Default)]
pub struct JournalScan {
    pub events: Vec<(usize, Entry)>,
    pub problems: Vec<Problem>,
}

impl JournalScan {
    pub fn entries(&self) -> Vec<Entry> {
        self.events.iter().map(|(_, e)| e.clone()).collect()
    }
}

/// Reads `events.jsonl` line by line: unparseable lines, a partial last line, gaps and
/// duplicates in `seq`, a first event other than `session_start` and time running
/// backwards are problems; events with a duplicate `seq` are left out of the events.
pub fn scan_journal(path: &Path) -> Result<JournalScan, RecordError> {
    let bytes = crate::base::input_file::read(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let problem = |line: usize, what: String, after_kill: bool| Problem {
        path: path.to_path_buf(),
        line: Some(line),
        what,
        after_kill,
    };
    let mut scan = JournalScan::default();
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    let lines: Vec<&[u8]> = bytes[..complete]
        .strip_suffix(b"\n")
        .map_or(Vec::new(), |body| body.split(|b| *b == b'\n').collect());
    if complete < bytes.len() {
        scan.problems.push(problem(
            lines.len() + 1,
            "a partial last line (the writer was killed while writing it)".into(),
            true,
        ));
    }
    let mut seen: HashMap<u64, usize> = HashMap::new();
    let mut expected = 0u64;
    let mut last_t_ns = 0u64;
    for (i, raw) in lines.iter().enumerate() {
        let line = i + 1;
        let Ok(text) = std::str::from_utf8(raw) else {
            scan.problems
                .push(problem(line, "not UTF-8 text".into(), false));
            continue;
        };
        if text.trim().is_empty() {
            continue;
        }
        let event = match parse_event(text) {
            Ok(e) => e,
            Err(e) => {
                scan.problems
                    .push(problem(line, format!("unparseable event: {e}"), false));
                continue;
            }
        };
        let seq = event.seq;
        if let Some(first) = seen.get(&seq) {
            scan.problems.push(problem(
                line,
                format!("event seq {seq} again (first on line {first}): a duplicate"),
                false,
            ));
            continue;
        }
        if seq > expected {
            scan.problems.push(problem(
                line,
                format!(
                    "event seq {seq} where {expected} was next: {} events are missing",
                    seq - expected
                ),
                false,
            ));
        } else if seq < expected {
            scan.problems.push(problem(
                line,
                format!("event seq {seq} after seq {}: out of order", expected - 1),
                false,
            ));
        }
        if scan.events.is_empty() {
            if seq != 0 || !matches!(event.event, JournalEvent::SessionStart(_)) {
                scan.problems.push(problem(
                    line,
                    format!(
                        "the journal begins with {} (seq {seq}), not session_start: its start \
                         is lost",
                        event.kind()
                    ),
                    false,
                ));
            }
            if let Err(newer) = check_format(&event) {
                scan.problems.push(problem(line, newer, false));
            }
        }
        let t_ns = event.t_ns;
        if t_ns > MAX_SESSION_CLOCK_NS {
            scan.problems.push(problem(
                line,
                format!(
                    "time {t_ns} ns is beyond {} days of session clock: no run writes it",
                    MAX_SESSION_CLOCK_NS / DAY_NS
                ),
                false,
            ));
            continue;
        }
        if t_ns < last_t_ns {
            scan.problems.push(problem(
                line,
                format!("time {t_ns} ns is before the previous event's {last_t_ns} ns"),
                false,
            ));
        }
        last_t_ns = last_t_ns.max(t_ns);
        seen.insert(seq, line);
        expected = expected.max(seq + 1);
        scan.events.push((line, event));
    }
    if scan.events.is_empty() {
        scan.problems.push(Problem {
            path: path.to_path_buf(),
            line: None,
            what: "no events: the journal is empty, so the session's start is lost".into(),
            after_kill: false,
        });
    }
    Ok(scan)
}

/// Trials of the schedule against the journal: trials without `trial_end` (what a resume
/// runs), and `trial_end` of trials not in the schedule or ended twice.
fn check_trials(path: &Path, schedule_trials: usize, scan: &JournalScan) -> Vec<Problem> {
    let mut problems = Vec::new();
    let mut ended: BTreeMap<usize, usize> = BTreeMap::new();
    for (line, e) in &scan.events {
        let JournalEvent::TrialEnd(end) = &e.event else {
            continue;
        };
        let trial = end.trial;
        let what = if !(1..=schedule_trials).contains(&trial) {
            format!(
                "trial_end of trial {trial}, which the schedule ({schedule_trials} trials) does not have"
            )
        } else if let Some(first) = ended.get(&trial) {
            format!("trial {trial} ends a second time (first on line {first})")
        } else {
            ended.insert(trial, *line);
            continue;
        };
        problems.push(Problem {
            path: path.to_path_buf(),
            line: Some(*line),
            what,
            after_kill: false,
        });
    }
    let missing: Vec<usize> = (1..=schedule_trials)
        .filter(|t| !ended.contains_key(t))
        .collect();
    if !missing.is_empty() {
        problems.push(Problem {
            path: path.to_path_buf(),
            line: None,
            what: format!(
                "{} of {schedule_trials} scheduled trials have no trial_end: {}",
                missing.len(),
                ranges(&missing)
            ),
            after_kill: true,
        });
    }
    problems
}

/// `1–3, 7, 9–12`.
fn ranges(values: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < values.len() {
        let mut j = i;
        while j + 1 < values.len() && values[j + 1] == values[j] + 1 {
            j += 1;
        }
        out.push(if i == j {
            values[i].to_string()
        } else {
            format!("{}–{}", values[i], values[j])
        });
        i = j + 1;
    }
    out.join(", ")
}

/// The frame files of a recorded `frames/` against `timestamps.csv`.
fn check_frames(frames_dir: &Path) -> Result<Vec<Problem>, RecordError> {
    let index_path = frames_dir.join(TIMESTAMPS_FILE);
    let files = list_frame_files(frames_dir)?;
    if !index_path.exists() {
        return Ok(if files.is_empty() {
            Vec::new()
        } else {
            vec![Problem {
                path: index_path,
                line: None,
                what: format!("missing, with {} frame files beside it", files.len()),
                after_kill: true,
            }]
        });
    }
    let rows = match read_index(&index_path) {
        Ok(rows) => rows,
        Err(e) => {
            return Ok(vec![Problem {
                path: index_path,
                line: None,
                what: e.to_string(),
                after_kill: false,
            }]);
        }
    };
    let mut problems = Vec::new();
    let names: BTreeSet<String> = files
        .iter()
        .filter_map(|p| Some(p.file_name()?.to_str()?.to_string()))
        .collect();
    let mut indexed = BTreeSet::new();
    let mut last_t_s = f64::NEG_INFINITY;
    for row in &rows {
        let mut problem = |what: String| {
            problems.push(Problem {
                path: index_path.clone(),
                line: Some(row.line),
                what,
                after_kill: false,
            })
        };
        match &row.file {
            Some(name) if !names.contains(name) => problem(format!(
                "names {name:?}, which is not in {}",
                frames_dir.display()
            )),
            Some(name) if !indexed.insert(name.clone()) => {
                problem(format!("names {name:?} a second time"))
            }
            _ => {}
        }
        if row.t_s < last_t_s {
            problem(format!(
                "time {} s is before the previous row's {last_t_s} s",
                row.t_s
            ));
        }
        last_t_s = last_t_s.max(row.t_s);
    }
    if rows.iter().all(|r| r.file.is_some()) {
        let last_sequence = rows.iter().filter_map(|r| r.sequence).max();
        for name in names.iter().filter(|n| !indexed.contains(*n)) {
            // Written after the index's last row by a killed recorder: rebuilt on resume.
            let after_last = parse_recorder_name(name)
                .is_some_and(|(seq, _)| last_sequence.is_none_or(|last| seq > last));
            problems.push(Problem {
                path: frames_dir.join(name),
                line: None,
                what: if after_last {
                    "a frame written after the index's last row (a killed run)".into()
                } else {
                    format!("a frame file with no row in {TIMESTAMPS_FILE} (a stray copy?)")
                },
                after_kill: after_last,
            });
        }
    } else if rows.len() != files.len() {
        problems.push(Problem {
            path: index_path.clone(),
            line: None,
            what: format!("{} rows for {} frame files", rows.len(), files.len()),
            after_kill: false,
        });
    }
    Ok(problems)
}

/// Frames on disk later than the journal's last event by more than `one_trial_ns` (a kill
/// leaves at most the running trial's frames after the journal; more means the journal
/// lost events, such as a journal cut short), and frame times beyond the session clock.
/// A journal that ends in a break is not judged by time: the break lasts as long as the
/// subject rests, with frames recorded throughout.
pub fn check_frames_against_journal(
    frames_dir: &Path,
    scan: &JournalScan,
    one_trial_ns: u64,
) -> Result<Vec<Problem>, RecordError> {
    let journal_end_ns = scan
        .events
        .iter()
        .map(|(_, e)| e.t_ns)
        .filter(|t| *t <= MAX_SESSION_CLOCK_NS)
        .max()
        .unwrap_or(0);
    let mut problems = Vec::new();
    let mut last_frame_ns = 0u64;
    for path in list_frame_files(frames_dir)? {
        let Some((_, t_ns)) = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(parse_recorder_name)
        else {
            continue;
        };
        if t_ns > MAX_SESSION_CLOCK_NS {
            problems.push(Problem {
                what: format!(
                    "a frame at {t_ns} ns, beyond {} days of session clock",
                    MAX_SESSION_CLOCK_NS / DAY_NS
                ),
                path,
                line: None,
                after_kill: false,
            });
            continue;
        }
        last_frame_ns = last_frame_ns.max(t_ns);
    }
    let in_break = scan
        .events
        .last()
        .is_some_and(|(_, e)| matches!(e.event, JournalEvent::BreakStart { .. }));
    let past_ns = last_frame_ns.saturating_sub(journal_end_ns);
    if past_ns > one_trial_ns && !in_break {
        problems.push(Problem {
            path: frames_dir.to_path_buf(),
            line: None,
            what: format!(
                "frames run {:.1} s past the journal's last event, more than one trial \
                 ({:.1} s): the journal lost events (cut short?), which no kill does",
                past_ns as f64 * 1e-9,
                one_trial_ns as f64 * 1e-9
            ),
            after_kill: false,
        });
    }
    Ok(problems)
}

/// Everything wrong with the session in `dir`, whose schedule has `schedule_trials`
/// trials (empty: the session is whole).
pub fn check_session(
    dir: &SessionDir,
    schedule_trials: usize,
) -> Result<(JournalScan, Vec<Problem>), RecordError> {
    let journal_path = dir.events_jsonl();
    let scan = scan_journal(&journal_path)?;
    let mut problems = scan.problems.clone();
    problems.extend(check_trials(&journal_path, schedule_trials, &scan));
    problems.extend(check_frames(&dir.frames())?);
    Ok((scan, problems))
}

/// What a reader of a session that is not whole answers: the problems back when it was
/// told to `allow` them (to report what it left out), else the refusal with `hint`.
pub fn accept(
    dir: &SessionDir,
    problems: Vec<Problem>,
    allow: bool,
    hint: &str,
) -> Result<Vec<Problem>, Incomplete> {
    if problems.is_empty() || allow {
        return Ok(problems);
    }
    Err(Incomplete {
        dir: dir.root().to_path_buf(),
        problems,
        hint: hint.into(),
    })
}

/// Problems listed in a message before the rest are counted.
const LISTED: usize = 8;

/// The first problems, one per line, and how many more there are.
fn listing(problems: &[Problem]) -> String {
    let mut lines: Vec<String> = problems
        .iter()
        .take(LISTED)
        .map(Problem::to_string)
        .collect();
    if problems.len() > LISTED {
        lines.push(format!("… and {} more", problems.len() - LISTED));
    }
    lines.join("\n  ")
}

/// A session that is not whole, for the command that refuses it.
#[derive(Debug, thiserror::Error)]
#[error(
    "session {} is incomplete or damaged:\n  {}\n{hint}",
    dir.display(),
    listing(problems)
)]
pub struct Incomplete {
    pub dir: PathBuf,
    pub problems: Vec<Problem>,
    pub hint: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn journal(lines: &[&str]) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = SessionDir::at(dir.path()).events_jsonl();
        std::fs::write(&path, lines.join("\n") + "\n").unwrap();
        (dir, path)
    }

    const START: &str = r#"{"seq":0,"t_ns":0,"kind":"session_start","journal_format":1,"subject":"s","protocol":"p","seed":1,"trials":1,"simulated":true,"accom_version":"0","git_revision":"x"}"#;
    const A: &str = r#"{"seq":1,"t_ns":5,"kind":"trial_start","trial":1,"condition":"c","method":null,"stimulus":"i","lens_power_d":1.5,"fixation_lens_power_d":1.5,"stimulus_demand_d":1.5,"block":1,"repeat":1,"attempt":1}"#;
    const B: &str = r#"{"seq":2,"t_ns":9,"kind":"trial_end","trial":1,"stimulus_onset_ns":6,"frames_on_disk":0}"#;

    #[test]
    fn frames_far_past_the_journal_or_beyond_the_clock_are_damage_but_not_in_a_break() {
        let (dir, path) = journal(&[START, A]);
        let frames = SessionDir::at(dir.path()).frames();
        std::fs::create_dir_all(&frames).unwrap();
        let frame = |seq: u64, t_ns: u64| {
            std::fs::write(frames.join(format!("{seq:09}_{t_ns:016}.png")), b"").unwrap()
        };
        frame(0, 4);
        frame(1, 2_000_000_000);
        let scan = scan_journal(&path).unwrap();
        let within = check_frames_against_journal(&frames, &scan, 3_000_000_000).unwrap();
        assert!(within.is_empty(), "{within:?}");
        let past = check_frames_against_journal(&frames, &scan, 1_000_000_000).unwrap();
        assert!(
            past[0].what.contains("past the journal's last event"),
            "{past:?}"
        );
        assert!(!past[0].after_kill);
        // A journal that ends in a break: the subject rests as long as they like.
        let (_break_dir, in_break) = journal(&[
            START,
            r#"{"seq":1,"t_ns":5,"kind":"break_start","trial":4}"#,
        ]);
        let scan = scan_journal(&in_break).unwrap();
        assert!(
            check_frames_against_journal(&frames, &scan, 1_000_000_000)
                .unwrap()
                .is_empty()
        );
        frame(2, 5_000_000_000_000_000); // 58 days
        let wild = check_frames_against_journal(&frames, &scan, 1_000_000_000).unwrap();
        assert!(wild[0].what.contains("beyond 30 days"), "{wild:?}");
        // And in the journal.
        let (_late_dir, late) = journal(&[
            START,
            r#"{"seq":1,"t_ns":18446744073709551615,"kind":"warning","message":"m"}"#,
        ]);
        let scan = scan_journal(&late).unwrap();
        assert!(
            scan.problems
                .iter()
                .any(|p| p.what.contains("beyond 30 days") && p.line == Some(2))
        );
    }

    #[test]
    fn a_whole_journal_has_no_problems() {
        let (_d, path) = journal(&[START, A, B]);
        let scan = scan_journal(&path).unwrap();
        assert!(scan.problems.is_empty(), "{:?}", scan.problems);
        assert_eq!(scan.events.len(), 3);
        assert!(check_trials(&path, 1, &scan).is_empty());
    }

    #[test]
    fn gaps_duplicates_garbage_and_a_lost_start_are_named_by_line() {
        let (_d, path) = journal(&[START, B]);
        let p = scan_journal(&path).unwrap().problems;
        assert_eq!((p.len(), p[0].line), (1, Some(2)), "{p:?}");
        assert!(p[0].what.contains("1 events are missing"));

        let (_d, path) = journal(&[START, A, B, START, A, B]);
        let scan = scan_journal(&path).unwrap();
        assert_eq!(scan.problems.len(), 3);
        assert_eq!(scan.problems[0].line, Some(4));
        assert!(scan.problems[0].what.contains("duplicate"));
        assert_eq!(scan.events.len(), 3, "duplicates are left out");

        let (_d, path) = journal(&[START, "{\"seq\":1,\"t_ns\"", B]);
        let p = scan_journal(&path).unwrap().problems;
        assert_eq!(p[0].line, Some(2));
        assert!(p[0].what.contains("unparseable"));
        assert!(!p[0].after_kill);

        let (_d, path) = journal(&[A, B]);
        let p = scan_journal(&path).unwrap().problems;
        assert!(p.iter().any(|p| p.what.contains("not session_start")));

        let dir = tempfile::tempdir().unwrap();
        let empty = SessionDir::at(dir.path()).events_jsonl();
        std::fs::write(&empty, "").unwrap();
        let p = scan_journal(&empty).unwrap().problems;
        assert!(p[0].what.contains("empty"), "{p:?}");
    }

    #[test]
    fn a_partial_last_line_and_missing_trials_are_what_a_kill_leaves() {
        let dir = tempfile::tempdir().unwrap();
        let path = SessionDir::at(dir.path()).events_jsonl();
        std::fs::write(&path, format!("{START}\n{A}\n{{\"seq\":2,\"t_")).unwrap();
        let scan = scan_journal(&path).unwrap();
        assert_eq!(scan.problems.len(), 1);
        assert!(scan.problems[0].after_kill);
        assert_eq!(scan.problems[0].line, Some(3));
        let trials = check_trials(&path, 4, &scan);
        assert_eq!(trials.len(), 1);
        assert!(
            trials[0]
                .what
                .contains("4 of 4 scheduled trials have no trial_end: 1–4")
        );
        assert!(trials[0].after_kill);
        assert_eq!(ranges(&[1, 2, 3, 7, 9, 10]), "1–3, 7, 9–10");
    }

    #[test]
    fn a_stray_frame_file_and_a_missing_one_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path();
        for name in [
            "000000000_0000000000000000.png",
            "000000001_0000000033000000.png",
        ] {
            std::fs::write(frames.join(name), b"png").unwrap();
        }
        std::fs::write(
            frames.join(TIMESTAMPS_FILE),
            "frame,t_s,sequence,file\n0,0.0,0,000000000_0000000000000000.png\n\
             1,0.033,1,000000001_0000000033000000.png\n",
        )
        .unwrap();
        assert!(check_frames(frames).unwrap().is_empty());
        std::fs::write(frames.join("000000000_0000000000000000 copy.png"), b"png").unwrap();
        let p = check_frames(frames).unwrap();
        assert_eq!(p.len(), 1);
        assert!(p[0].what.contains("stray"), "{p:?}");
        assert!(!p[0].after_kill);
        std::fs::remove_file(frames.join("000000001_0000000033000000.png")).unwrap();
        let p = check_frames(frames).unwrap();
        assert!(
            p.iter()
                .any(|p| p.line == Some(3) && p.what.contains("not in"))
        );
    }
}

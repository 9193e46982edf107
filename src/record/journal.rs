//! `events.jsonl`: the append-only journal of everything that happened in a session.
//!
//! Each event is one JSON object on one line, written with a single `write` so a killed
//! process leaves at most one partial last line, which [`read_journal`] ignores and
//! [`Journal::append_to`] cuts off before appending. Every event carries `seq`, its
//! position in the journal from 0 (`session_start`), so a reader can tell a gap, a
//! duplicate or a journal that does not begin at the start (`record::integrity`
//! checks them). The file is synced (`fsync`) at every trial boundary.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::RecordError;
pub use super::event::{Entry, Event, JournalEvent};
use super::event::{JOURNAL_FORMAT, KINDS};

/// Told of every event written (the live monitor).
type JournalObserver = Box<dyn FnMut(&Entry) + Send>;

/// The journal file, open for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
    events: u64,
    observer: Option<JournalObserver>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl Journal {
    /// Creates an empty journal (fails if one exists: a session is never overwritten).
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        let file = OpenOptions::new()
            .create_new(true)
            .append(true)
            .open(path)
            .map_err(io_error(path))?;
        Ok(Journal {
            file,
            path: path.to_path_buf(),
            events: 0,
            observer: None,
        })
    }

    /// Opens an existing journal for appending, first cutting off a partial last line
    /// (the one a killed process may have left). Returns the journal and the events; new
    /// events continue the sequence after the last one.
    pub fn append_to(path: &Path) -> Result<(Self, Vec<Entry>), RecordError> {
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .map_err(io_error(path))?;
        let mut bytes = Vec::new();
        file.read_to_end(&mut bytes).map_err(io_error(path))?;
        let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
        if complete < bytes.len() {
            file.set_len(complete as u64).map_err(io_error(path))?;
        }
        file.seek(SeekFrom::End(0)).map_err(io_error(path))?;
        let events = parse_lines(path, &bytes[..complete])?;
        let next_seq = events.iter().map(|e| e.seq).max().map_or(0, |s| s + 1);
        Ok((
            Journal {
                file,
                path: path.to_path_buf(),
                events: next_seq,
                observer: None,
            },
            events,
        ))
    }

    pub fn write(&mut self, event: &Event) -> Result<(), RecordError> {
        let entry = Entry {
            seq: self.events,
            t_ns: event.t_ns,
            event: event.event.clone(),
        };
        let mut line = serde_json::to_string(&entry).map_err(|e| RecordError::Io {
            path: self.path.clone(),
            source: std::io::Error::other(e),
        })?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .map_err(io_error(&self.path))?;
        self.events += 1;
        if let Some(observer) = self.observer.as_mut() {
            observer(&entry);
        }
        Ok(())
    }

    /// Calls `observer` with every event written from now on, after it is written.
    pub fn observe(&mut self, observer: JournalObserver) {
        self.observer = Some(observer);
    }

    /// Makes everything written so far durable.
    pub fn sync(&mut self) -> Result<(), RecordError> {
        self.file.sync_data().map_err(io_error(&self.path))
    }
}

/// One journal line as an event, or what is wrong with it. A kind this accom does not
/// know is named as such (a newer accom wrote it; see [`check_format`]).
pub(crate) fn parse_event(line: &str) -> Result<Entry, String> {
    serde_json::from_str(line).map_err(|e| what_is_wrong(line, e))
}

/// Why `line` is no event (read again only when it failed): a missing field of every
/// event, a kind this accom does not know, or what its kind's fields lack.
fn what_is_wrong(line: &str, error: serde_json::Error) -> String {
    let Ok(value) = serde_json::from_str::<Value>(line) else {
        return error.to_string();
    };
    if value.get("t_ns").and_then(Value::as_u64).is_none()
        || value.get("seq").and_then(Value::as_u64).is_none()
    {
        return "an event needs `t_ns` and `seq` (integers) and `kind` (a string)".into();
    }
    let Some(kind) = value.get("kind").and_then(Value::as_str) else {
        return "an event needs `t_ns` and `seq` (integers) and `kind` (a string)".into();
    };
    if !KINDS.contains(&kind) {
        return format!(
            "unknown event kind `{kind}` (this accom reads journal format {JOURNAL_FORMAT}; a \
             newer accom may have written it)"
        );
    }
    format!("a `{kind}` event: {error}")
}

/// Refuses a journal whose `session_start` declares a format newer than this accom's.
pub(crate) fn check_format(first: &Entry) -> Result<(), String> {
    match &first.event {
        JournalEvent::SessionStart(s) if s.journal_format > JOURNAL_FORMAT => Err(format!(
            "the journal is format {} and this accom reads format {JOURNAL_FORMAT} and older; \
             read it with the accom that wrote it ({}) or a later one",
            s.journal_format, s.accom_version
        )),
        _ => Ok(()),
    }
}

fn parse_lines(path: &Path, bytes: &[u8]) -> Result<Vec<Entry>, RecordError> {
    let text = String::from_utf8_lossy(bytes);
    let mut events = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let problem = |problem| RecordError::Journal {
            path: path.to_path_buf(),
            line: i + 1,
            problem,
        };
        let entry = parse_event(line).map_err(problem)?;
        if events.is_empty() {
            check_format(&entry).map_err(problem)?;
        }
        events.push(entry);
    }
    Ok(events)
}

/// Reads a journal; a partial last line (a killed writer) is ignored, any other bad line
/// is an error naming it.
pub fn read_journal(path: &Path) -> Result<Vec<Entry>, RecordError> {
    let bytes = crate::base::input_file::read(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(io_error(path))?;
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    parse_lines(path, &bytes[..complete])
}

/// Trials whose `trial_end` is in the journal (a trial is complete exactly then).
pub fn completed_trials(events: &[Entry]) -> std::collections::BTreeSet<usize> {
    events
        .iter()
        .filter_map(|e| match &e.event {
            JournalEvent::TrialEnd(end) => Some(end.trial),
            _ => None,
        })
        .collect()
}

/// How often each trial was started (a trial cut off and run again was started twice).
pub fn trial_attempts(events: &[Entry]) -> std::collections::BTreeMap<usize, usize> {
    let mut attempts = std::collections::BTreeMap::new();
    for e in events {
        if let JournalEvent::TrialStart(start) = &e.event {
            *attempts.entry(start.trial).or_insert(0) += 1;
        }
    }
    attempts
}

/// The last time on the session clock the journal reached.
pub fn last_t_ns(events: &[Entry]) -> u64 {
    events.iter().map(|e| e.t_ns).max().unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::event::{SessionStart, TrialEnd};

    /// A `session_start` as a test journal's first line.
    fn session_start() -> JournalEvent {
        JournalEvent::SessionStart(SessionStart {
            journal_format: JOURNAL_FORMAT,
            subject: "s1".into(),
            protocol: "p".into(),
            seed: 1,
            trials: 1,
            simulated: true,
            accom_version: "0.0.0".into(),
            git_revision: "test".into(),
        })
    }

    fn trial_end(trial: usize) -> JournalEvent {
        JournalEvent::TrialEnd(TrialEnd {
            trial,
            stimulus_onset_ns: 0,
            frames_on_disk: 0,
            blank_ns: None,
        })
    }

    #[test]
    fn a_partial_last_line_is_ignored_then_cut_off() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let mut j = Journal::create(&path).unwrap();
        j.write(&Event::at(1, session_start())).unwrap();
        j.write(&Event::at(2, JournalEvent::BreakStart { trial: 1 }))
            .unwrap();
        j.write(&Event::at(3, trial_end(1))).unwrap();
        drop(j);
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"seq\":3,\"t_ns\":4,\"kind\":\"tri")
            .unwrap();
        drop(f);
        let events = read_journal(&path).unwrap();
        assert_eq!(events.len(), 3);
        assert_eq!(
            completed_trials(&events).into_iter().collect::<Vec<_>>(),
            vec![1]
        );
        let (mut j, events) = Journal::append_to(&path).unwrap();
        assert_eq!(events.len(), 3);
        let message = "resumed".to_string();
        j.write(&Event::at(5, JournalEvent::Error { message }))
            .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4);
        assert!(
            text.ends_with("{\"seq\":3,\"t_ns\":5,\"kind\":\"error\",\"message\":\"resumed\"}\n"),
            "{text}"
        );
        assert_eq!(last_t_ns(&read_journal(&path).unwrap()), 5);
    }

    #[test]
    fn a_damaged_line_in_the_middle_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        std::fs::write(
            &path,
            "{\"seq\":0,\"t_ns\":1,\"kind\":\"error\",\"message\":\"a\"}\nnot json\n",
        )
        .unwrap();
        let err = read_journal(&path).unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        assert!(
            Journal::create(&path).is_err(),
            "never overwrites a journal"
        );
    }

    #[test]
    fn a_newer_format_or_an_unknown_kind_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let mut start = serde_json::to_value(Entry {
            seq: 0,
            t_ns: 0,
            event: session_start(),
        })
        .unwrap();
        start["journal_format"] = (JOURNAL_FORMAT + 1).into();
        std::fs::write(&path, format!("{start}\n")).unwrap();
        let err = read_journal(&path).unwrap_err().to_string();
        assert!(
            err.contains("line 1") && err.contains("newer") || err.contains("format 2"),
            "{err}"
        );
        start["journal_format"] = JOURNAL_FORMAT.into();
        let unknown = r#"{"seq":1,"t_ns":3,"kind":"lens_teleport"}"#;
        std::fs::write(&path, format!("{start}\n{unknown}\n")).unwrap();
        let err = read_journal(&path).unwrap_err().to_string();
        assert!(
            err.contains("line 2") && err.contains("unknown event kind `lens_teleport`"),
            "{err}"
        );
        // A journal written before format versions (no `journal_format`) reads as format 0.
        start.as_object_mut().unwrap().remove("journal_format");
        std::fs::write(&path, format!("{start}\n")).unwrap();
        let events = read_journal(&path).unwrap();
        let JournalEvent::SessionStart(s) = &events[0].event else {
            panic!()
        };
        assert_eq!(s.journal_format, 0);
    }
}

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

use serde_json::{Map, Value};

use super::SessionError;

/// One journal event under construction.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    fields: Map<String, Value>,
}

impl Event {
    pub fn new(t_ns: u64, kind: &str) -> Self {
        let mut fields = Map::new();
        fields.insert("t_ns".into(), t_ns.into());
        fields.insert("kind".into(), kind.into());
        Event { fields }
    }

    pub fn trial(self, trial: usize) -> Self {
        self.with("trial", trial)
    }

    pub fn with(mut self, key: &str, value: impl Into<Value>) -> Self {
        self.fields.insert(key.into(), value.into());
        self
    }

    /// The event as the journal's entry `seq`.
    fn value(&self, seq: u64) -> Value {
        let mut fields = self.fields.clone();
        fields.insert("seq".into(), seq.into());
        Value::Object(fields)
    }
}

/// Told of every event written (the live monitor).
pub type JournalObserver = Box<dyn FnMut(&Value) + Send>;

/// The journal file, open for appending.
pub struct Journal {
    file: File,
    path: PathBuf,
    events: u64,
    observer: Option<JournalObserver>,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> SessionError + '_ {
    move |source| SessionError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl Journal {
    /// Creates an empty journal (fails if one exists: a session is never overwritten).
    pub fn create(path: &Path) -> Result<Self, SessionError> {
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
    pub fn append_to(path: &Path) -> Result<(Self, Vec<Value>), SessionError> {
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
        let next_seq = events
            .iter()
            .filter_map(|e| e["seq"].as_u64())
            .max()
            .map_or(0, |s| s + 1);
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

    pub fn write(&mut self, event: &Event) -> Result<(), SessionError> {
        let value = event.value(self.events);
        let mut line = value.to_string();
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .map_err(io_error(&self.path))?;
        self.events += 1;
        if let Some(observer) = self.observer.as_mut() {
            observer(&value);
        }
        Ok(())
    }

    /// Calls `observer` with every event written from now on, after it is written.
    pub fn observe(&mut self, observer: JournalObserver) {
        self.observer = Some(observer);
    }

    /// Makes everything written so far durable.
    pub fn sync(&mut self) -> Result<(), SessionError> {
        self.file.sync_data().map_err(io_error(&self.path))
    }

    /// Events in the journal (the next event's `seq`).
    pub fn events_written(&self) -> u64 {
        self.events
    }
}

/// One journal line as an event, or what is wrong with it.
pub(crate) fn parse_event(line: &str) -> Result<Value, String> {
    let value: Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
    if value.get("t_ns").and_then(Value::as_u64).is_none()
        || value.get("kind").and_then(Value::as_str).is_none()
        || value.get("seq").and_then(Value::as_u64).is_none()
    {
        return Err("an event needs `t_ns` and `seq` (integers) and `kind` (a string)".into());
    }
    Ok(value)
}

fn parse_lines(path: &Path, bytes: &[u8]) -> Result<Vec<Value>, SessionError> {
    let text = String::from_utf8_lossy(bytes);
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            parse_event(line).map_err(|problem| SessionError::Journal {
                path: path.to_path_buf(),
                line: i + 1,
                problem,
            })
        })
        .collect()
}

/// Reads a journal; a partial last line (a killed writer) is ignored, any other bad line
/// is an error naming it.
pub fn read_journal(path: &Path) -> Result<Vec<Value>, SessionError> {
    let bytes = crate::base::input_file::read(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(io_error(path))?;
    let complete = bytes.iter().rposition(|b| *b == b'\n').map_or(0, |i| i + 1);
    parse_lines(path, &bytes[..complete])
}

/// Trials whose `trial_end` is in the journal (a trial is complete exactly then).
pub fn completed_trials(events: &[Value]) -> std::collections::BTreeSet<usize> {
    events
        .iter()
        .filter(|e| e["kind"] == "trial_end")
        .filter_map(|e| e["trial"].as_u64().map(|t| t as usize))
        .collect()
}

/// How often each trial was started (a trial cut off and run again was started twice).
pub fn trial_attempts(events: &[Value]) -> std::collections::BTreeMap<usize, usize> {
    let mut attempts = std::collections::BTreeMap::new();
    for e in events.iter().filter(|e| e["kind"] == "trial_start") {
        if let Some(t) = e["trial"].as_u64() {
            *attempts.entry(t as usize).or_insert(0) += 1;
        }
    }
    attempts
}

/// The last time on the session clock the journal reached.
pub fn last_t_ns(events: &[Value]) -> u64 {
    events
        .iter()
        .filter_map(|e| e["t_ns"].as_u64())
        .max()
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_partial_last_line_is_ignored_then_cut_off() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        let mut j = Journal::create(&path).unwrap();
        j.write(&Event::new(1, "session_start")).unwrap();
        j.write(&Event::new(2, "trial_start").trial(1)).unwrap();
        j.write(&Event::new(3, "trial_end").trial(1)).unwrap();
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
        j.write(&Event::new(5, "session_resume")).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4);
        assert!(
            text.ends_with("\"session_resume\",\"seq\":3,\"t_ns\":5}\n"),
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
            "{\"seq\":0,\"t_ns\":1,\"kind\":\"a\"}\nnot json\n{\"seq\":1,\"t_ns\":2,\"kind\":\"b\"}\n",
        )
        .unwrap();
        let err = read_journal(&path).unwrap_err().to_string();
        assert!(err.contains("line 2"), "{err}");
        assert!(
            Journal::create(&path).is_err(),
            "never overwrites a journal"
        );
    }
}

//! A session's record: what a session directory holds and what analysis reads from it —
//! the protocol (parsed and resolved), the randomized schedule, the journal, the
//! provenance file (`store`), the whole-session checks (`integrity`) and the one-writer
//! lock. It sits below both `analysis` (which reads a record) and `session` (which writes
//! one), so neither imports the other.
//!
//! A session directory holds `session.toml` (provenance), `schedule.csv` (written before
//! trial 1), `events.jsonl` (the journal) and `frames/` (the autorefractor's frames). It
//! is created complete under a temporary name and renamed into place, then only appended
//! to, so whatever crashes it stays readable and resumable (docs/design.md §6). At the end
//! of each run `trials.csv` is rebuilt from the journal (`trial_table`); each table has
//! its column sidecar (`columns`).

pub mod archive;
pub mod columns;
pub mod event;
pub mod integrity;
pub mod journal;
pub mod lock;
pub mod protocol;
mod protocol_comparison;
mod protocol_condition;
pub mod protocol_header;
mod protocol_raw;
pub mod schedule;
pub mod session_dir;
pub mod store;
pub mod trial_table;

use std::path::PathBuf;

use crate::base::fields::{FieldError, TomlError};
use crate::hardware::DeviceError;
use crate::hardware::camera::FrameError;
use crate::hardware::rig::RigError;
use crate::stimuli::StimulusError;

/// What went wrong reading, writing or checking a session's record, and what to do about
/// it.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{}: could not write: {message}", path.display())]
    Write { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}{}: {message}", path.display(), line.map(|l| format!(", line {l}")).unwrap_or_default())]
    Parse {
        path: PathBuf,
        line: Option<usize>,
        message: String,
    },
    #[error(transparent)]
    Invalid(#[from] FieldError),
    #[error("journal {}, line {line}: {problem}", path.display())]
    Journal {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error(
        "not a session folder: {} (no session.toml); give the folder `accom run` printed, \
         e.g. sessions/SUBJECT/DATE_PROTOCOL",
        dir.display()
    )]
    NotASession { dir: PathBuf },
    #[error("{0}")]
    Rig(#[from] RigError),
    #[error("{0}")]
    Stimuli(#[from] StimulusError),
    #[error("{0}")]
    Device(#[from] DeviceError),
    #[error("{0}")]
    Frames(#[from] FrameError),
    #[error(
        "session {} is in use by another accom ({holder}); wait for it to finish, or stop \
         it, then try again",
        dir.display()
    )]
    Locked { dir: PathBuf, holder: String },
    #[error("{0}")]
    Incomplete(#[from] integrity::Incomplete),
}

impl From<TomlError> for RecordError {
    fn from(e: TomlError) -> Self {
        RecordError::Parse {
            path: e.path,
            line: e.line,
            message: e.message,
        }
    }
}

impl RecordError {
    /// Bad input (a file, an argument) as opposed to the work failing.
    pub fn is_bad_input(&self) -> bool {
        if let RecordError::Io { source, .. } = self
            && io_is_bad_input(source)
        {
            return true;
        }
        matches!(
            self,
            RecordError::Parse { .. }
                | RecordError::Invalid(_)
                | RecordError::NotASession { .. }
                | RecordError::Rig(
                    RigError::Read { .. }
                        | RigError::Parse(_)
                        | RigError::Invalid(_)
                        | RigError::Unreachable(_)
                )
                | RecordError::Stimuli(_)
                | RecordError::Incomplete(_)
        )
    }
}

/// Whether a file failure is the input's fault: a device, pipe, oversized or non-text
/// file given as an input, or one that does not exist.
pub fn io_is_bad_input(source: &std::io::Error) -> bool {
    matches!(
        source.kind(),
        std::io::ErrorKind::InvalidInput
            | std::io::ErrorKind::InvalidData
            | std::io::ErrorKind::NotFound
    )
}

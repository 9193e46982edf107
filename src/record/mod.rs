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

/// What went wrong with a session, and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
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
        "stimulus set {set:?} is not built ({} is missing); run `accom stimuli build {}`",
        manifest.display(),
        spec.display()
    )]
    StimuliNotBuilt {
        set: String,
        manifest: PathBuf,
        spec: PathBuf,
    },
    #[error(
        "{what} changed since the session started ({}); resume with --force to run the \
         remaining trials with the new version (the change is journaled)",
        path.display()
    )]
    Changed { what: String, path: PathBuf },
    #[error("session {} is already complete; nothing to resume", dir.display())]
    AlreadyComplete { dir: PathBuf },
    #[error(
        "not a session folder: {} (no session.toml); give the folder `accom run` printed, \
         e.g. sessions/SUBJECT/DATE_PROTOCOL",
        dir.display()
    )]
    NotASession { dir: PathBuf },
    #[error(
        "no simulated rig found ({why}; looked for {}); pass --rig FILE, or set ACCOM_HOME \
         to a folder with hardware/sim-rig.toml (the repository is one)",
        looked.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    NoSimulatedRig { looked: Vec<PathBuf>, why: String },
    #[error(
        "not enough disk under {} for this session: it {message}; free space or choose \
         another --out",
        out.display()
    )]
    NoDisk { out: PathBuf, message: String },
    #[error(
        "the stimulus window's flips are not locked to the display's refresh ({why}), so \
         onset times would be when the flip call returned, not when the image reached the \
         screen; run on an X server with the Present extension and no compositor \
         (docs/rig-bring-up.md), or pass --allow-unsynced to run anyway (journaled)"
    )]
    UnsyncedFlips { why: String },
    #[error("{0}")]
    Rig(#[from] RigError),
    #[error("{0}")]
    Stimuli(#[from] StimulusError),
    #[error("{0}")]
    Device(#[from] DeviceError),
    #[error("{0}")]
    Frames(#[from] FrameError),
    #[error("the rig cannot run a session: {0}")]
    Unsupported(String),
    #[error(
        "--subject {0:?}: a subject id is 1–64 letters, digits, '-', '_' or '.', not starting \
         with '.' (it names the subject's folder)"
    )]
    BadSubject(String),
    #[error(
        "session {} is in use by another accom ({holder}); wait for it to finish, or stop \
         it, then try again",
        dir.display()
    )]
    Locked { dir: PathBuf, holder: String },
    #[error("{0}")]
    Incomplete(#[from] integrity::Incomplete),
    #[error(
        "live extraction could not read the rig's camera calibration: {0}; fix the rig's \
         [camera] calibration (--monitor, a closed loop and a steady-fixation start read it)"
    )]
    MonitorCalibration(crate::extract::ExtractError),
    #[error("{0}")]
    NeedsLiveRefraction(String),
}

impl From<TomlError> for SessionError {
    fn from(e: TomlError) -> Self {
        SessionError::Parse {
            path: e.path,
            line: e.line,
            message: e.message,
        }
    }
}

impl SessionError {
    /// Bad input (a file, an argument) as opposed to the work failing.
    pub fn is_bad_input(&self) -> bool {
        // A device, pipe, oversized or non-text file given as an input, or one that does
        // not exist.
        if let SessionError::Io { source, .. } = self
            && matches!(
                source.kind(),
                std::io::ErrorKind::InvalidInput
                    | std::io::ErrorKind::InvalidData
                    | std::io::ErrorKind::NotFound
            )
        {
            return true;
        }
        matches!(
            self,
            SessionError::Parse { .. }
                | SessionError::Invalid(_)
                | SessionError::StimuliNotBuilt { .. }
                | SessionError::Changed { .. }
                | SessionError::AlreadyComplete { .. }
                | SessionError::NotASession { .. }
                | SessionError::BadSubject(_)
                | SessionError::NoSimulatedRig { .. }
                | SessionError::MonitorCalibration(_)
                | SessionError::NeedsLiveRefraction(_)
                | SessionError::Rig(
                    RigError::Read { .. }
                        | RigError::Parse(_)
                        | RigError::Invalid(_)
                        | RigError::Unreachable(_)
                )
                | SessionError::Stimuli(_)
                | SessionError::Unsupported(_)
                | SessionError::Incomplete(_)
        )
    }
}

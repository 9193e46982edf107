//! What went wrong running a session (starting, resuming, replaying it on a rig), and
//! what to do about it. What went wrong with the record itself (reading, writing,
//! checking a session's files) is `record::RecordError`, carried here as `Record`.

use std::path::PathBuf;

use crate::base::fields::{FieldError, TomlError};
use crate::hardware::DeviceError;
use crate::hardware::camera::FrameError;
use crate::hardware::rig::RigError;
use crate::record::RecordError;
use crate::stimuli::StimulusError;

/// What went wrong running a session, and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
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
    #[error("the rig cannot run a session: {0}")]
    Unsupported(String),
    #[error("simulated study: {0}")]
    Study(String),
    #[error("writing the simulated study: {0}")]
    Export(Box<crate::analysis::AnalysisError>),
    #[error(
        "--subject {0:?}: a subject id is 1–64 letters, digits, '-', '_' or '.', not starting \
         with '.' (it names the subject's folder)"
    )]
    BadSubject(String),
    #[error(
        "live extraction could not read the rig's camera calibration: {0}; fix the rig's \
         [camera] calibration (--monitor, a closed loop and a steady-fixation start read it)"
    )]
    MonitorCalibration(crate::extract::ExtractError),
    #[error("{0}")]
    NeedsLiveRefraction(String),
}

/// The record's errors for what the session reads and drives through it.
macro_rules! through_the_record {
    ($($source:ty),*) => {$(
        impl From<$source> for SessionError {
            fn from(e: $source) -> Self {
                SessionError::Record(e.into())
            }
        }
    )*};
}
through_the_record!(
    FieldError,
    TomlError,
    DeviceError,
    FrameError,
    RigError,
    StimulusError,
    crate::record::integrity::Incomplete
);

impl SessionError {
    /// Bad input (a file, an argument, the session asked for) as opposed to the work
    /// failing.
    pub fn is_bad_input(&self) -> bool {
        match self {
            SessionError::Record(e) => e.is_bad_input(),
            SessionError::Io { source, .. } => crate::record::io_is_bad_input(source),
            SessionError::StimuliNotBuilt { .. }
            | SessionError::Changed { .. }
            | SessionError::AlreadyComplete { .. }
            | SessionError::BadSubject(_)
            | SessionError::NoSimulatedRig { .. }
            | SessionError::MonitorCalibration(_)
            | SessionError::NeedsLiveRefraction(_)
            | SessionError::Unsupported(_)
            | SessionError::Study(_) => true,
            SessionError::NoDisk { .. }
            | SessionError::UnsyncedFlips { .. }
            | SessionError::Export(_) => false,
        }
    }
}

//! What goes wrong with a rig file or a request to the rig.

use std::path::PathBuf;

use crate::base::fields::{FieldError, TomlError};
use crate::hardware::DeviceError;

/// What went wrong with a rig file or a request to the rig, and where.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("cannot read rig file {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("rig file {0}")]
    Parse(#[from] TomlError),
    #[error("rig file {0}")]
    Invalid(#[from] FieldError),
    #[error(transparent)]
    Unreachable(#[from] crate::optics::chain::Unreachable),
    #[error(
        "tunable lens power {power_d:.3} D is outside the current→power curve \
         ({min_d:.3} to {max_d:.3} D at {temperature_c:.1} °C); measure the curve over a wider range"
    )]
    OffCurve {
        power_d: f64,
        min_d: f64,
        max_d: f64,
        temperature_c: f64,
    },
    #[error(transparent)]
    Device(#[from] DeviceError),
}

/// The field checks of a rig file, reporting as `RigError`.
pub(crate) type Checker<'a> = crate::base::fields::Fields<'a, RigError>;

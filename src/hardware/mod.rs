//! Devices behind small traits, their real implementations and their simulated twins.
//!
//! Every device reports failures as a [`DeviceError`], whose [`DeviceErrorKind`] is the
//! same for all devices, so a session can decide what to do (retry, stop safely) without
//! knowing which device failed.

pub mod camera;
pub mod clock;
pub mod display;
pub mod optotune;
pub mod rig;

pub mod sim;

use std::time::Duration;

/// What kind of failure a device reported; shared by every device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum DeviceErrorKind {
    /// The device did not answer within the deadline.
    Timeout,
    /// The device is not there: no such port, port busy, cable pulled.
    NoDevice,
    /// The device answered, but not as the protocol says (CRC, framing, error reply).
    Protocol,
    /// A requested value is outside what the device or the rig can do.
    OutOfRange,
    /// A file the device reads or writes failed, or is not the one recorded (a frames
    /// folder, a stimulus image, a ground-truth file): the disk, not the device.
    File,
}

/// A device failure, with what was attempted and what to do about it.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    #[error(
        "{device}: {attempted}: no reply within {} ms (received {received} bytes); \
         check that the device is powered and connected, and that PATH is the right port",
        waited.as_millis()
    )]
    Timeout {
        device: String,
        attempted: String,
        waited: Duration,
        received: usize,
    },
    #[error("{device}: {attempted}: {reason}")]
    NoDevice {
        device: String,
        attempted: String,
        reason: String,
    },
    #[error("{device}: {attempted}: {problem}")]
    Protocol {
        device: String,
        attempted: String,
        problem: String,
    },
    #[error(
        "{device}: {attempted}: {value} {unit} is outside the reachable range \
         {min} to {max} {unit}"
    )]
    OutOfRange {
        device: String,
        attempted: String,
        value: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    },
    #[error("{device}: {attempted}: {}: {reason}", path.display())]
    File {
        device: String,
        attempted: String,
        path: std::path::PathBuf,
        reason: String,
    },
}

impl DeviceError {
    pub fn kind(&self) -> DeviceErrorKind {
        match self {
            DeviceError::Timeout { .. } => DeviceErrorKind::Timeout,
            DeviceError::NoDevice { .. } => DeviceErrorKind::NoDevice,
            DeviceError::Protocol { .. } => DeviceErrorKind::Protocol,
            DeviceError::OutOfRange { .. } => DeviceErrorKind::OutOfRange,
            DeviceError::File { .. } => DeviceErrorKind::File,
        }
    }
}

/// A focus-tunable lens as a session sees it.
///
/// The one required method sets the lens to an optical power and returns the power the
/// device reports after the set (so the caller can journal what the lens really holds).
pub trait FocusLens {
    /// Sets the tunable lens's own focal power in dioptres; returns the read-back power.
    fn set_power_d(&mut self, power_d: f64) -> Result<f64, DeviceError>;

    /// Lens temperature in °C, when the lens has a sensor.
    fn temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        Ok(None)
    }

    /// Puts the lens in a state that is safe to leave unattended (no drive current).
    fn go_safe(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }
}

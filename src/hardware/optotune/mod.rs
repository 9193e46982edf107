//! Optotune EL-10-30 focus-tunable lens on a Lens Driver 4.

pub mod driver;
pub mod protocol;

pub use driver::{DeviceInfo, DriveReading, DriverConfig, ExchangeHook, LensExchange, Optotune};

//! Simulated twins of the rig's devices, used by the simulated rig and the tests.

pub mod autorefractor;
pub mod capture_effects;
pub mod eye_clip;
pub mod family;
pub mod lens_emulator;
pub mod osd;
pub mod retina;
pub mod subject;
pub mod subject_params;

pub use autorefractor::{Appearance, AutorefractorSim, EyeState, Instrument};
pub use lens_emulator::{EmulatorConfig, Fault, LensEmulator, LensModel, LensState};

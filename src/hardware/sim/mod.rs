//! Simulated twins of the rig's devices — the lens (`lens_emulator`) and the autorefractor's
//! camera (`autorefractor`, with its capture effects and on-screen display) — used by the
//! simulated rig and the tests. The subject they film is in `simulation`.

pub mod autorefractor;
pub mod capture_effects;
pub mod lens_emulator;
pub mod osd;

pub use autorefractor::{Appearance, AutorefractorSim, EyeState, Instrument};
pub use lens_emulator::{EmulatorConfig, Fault, LensEmulator, LensModel, LensState};

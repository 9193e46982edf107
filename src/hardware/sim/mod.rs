//! Simulated twins of the rig's devices, used by the simulated rig and the tests.

pub mod lens_emulator;

pub use lens_emulator::{EmulatorConfig, Fault, LensEmulator, LensModel, LensState};

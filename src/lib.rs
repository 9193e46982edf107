//! accom: a lab controller for accommodation studies.
//!
//! Dependency direction: `session → {render, hardware, extract, analysis} → optics →
//! base`; `hardware` imports neither `session` nor `render`. Nothing in the library prints
//! or exits, and nothing in `optics` or `base` knows about accom's other layers.

pub mod analysis;
pub mod base;
pub mod extract;
pub mod hardware;
pub mod optics;
pub mod plot;
pub mod render;
pub mod session;

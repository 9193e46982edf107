//! accom: a lab controller for accommodation studies.
//!
//! Dependency direction: `session → {render, hardware, extract, analysis} → optics`;
//! nothing in the library prints or exits, and nothing in `optics` does I/O.

pub mod analysis;
pub mod atomic_file;
pub mod extract;
pub mod fft;
pub mod hardware;
pub mod input_file;
pub mod optics;
pub mod plot;
pub mod render;
pub mod session;
pub mod table;

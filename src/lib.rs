//! accom: a lab controller for accommodation studies.
//!
//! The folders are layers and imports only point down (docs/architecture.md, checked by
//! `tests/layers.rs`): `session → {analysis, monitor} → record → {stimuli, simulation} →
//! {render, extract} → hardware → {optics, plot} → base`. Nothing in the library prints or
//! exits, and nothing in `optics` or `base` knows about accom's other layers.

pub mod analysis;
pub mod base;
pub mod extract;
pub mod hardware;
pub mod monitor;
pub mod optics;
pub mod plot;
pub mod record;
pub mod render;
pub mod session;
pub mod simulation;
pub mod stimuli;

//! Stimulus sets: `stimuli/*.toml` specs → 16-bit linear PNGs and `manifest.json`.
//!
//! Each image has a key: the hash of everything that determines it (display, eye,
//! scene and its input file, solver, method, distance, pixel size, algorithm version).
//! A rebuild skips images whose key and file hash are unchanged. Images are built in
//! parallel; the manifest is rewritten atomically after each image, so an interrupted
//! build keeps what it finished.
//!
//! The spec (`raw` as written, `spec` validated), the target sidecars (`targets`), the
//! manifest (`manifest`), the build loop (`build`), the contact sheet of a built set
//! (`sheet`) and its kernel models' table (`models`) are one contract — a key covers
//! exactly what the spec and the build read — kept in one folder. This layer sits above
//! `render` (synthesis only) and reads the rig's display.

mod build;
mod error;
mod inputs;
mod manifest;
mod models;
mod parameters;
mod raw;
mod scene;
mod sheet;
mod spec;
mod targets;

pub use build::{BuildSummary, Progress, build};
pub use error::{ALGORITHM_VERSION, StimulusError};
pub use manifest::{Manifest, ManifestImage, PrimaryStats};
pub use models::{KernelModelRow, kernel_model_markdown, kernel_model_table};
pub use scene::{
    EyeFocusGrid, RetinalTarget, Scene, closed_loop_image_id, depth_image_id, image_id,
};
pub use sheet::{SheetSummary, contact_sheet};
pub use spec::{Job, StimulusSpec};

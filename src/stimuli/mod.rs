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
mod manifest;
mod models;
mod raw;
mod scene;
mod sheet;
mod spec;
mod targets;

use std::path::PathBuf;

use crate::base::fields::{FieldError, TomlError};
use crate::hardware::rig::RigError;
use crate::render::RenderError;
use crate::render::scene::ImageError;

pub use build::{BuildSummary, Progress, build};
pub use manifest::{Manifest, ManifestImage, PrimaryStats};
pub use models::{KernelModelRow, kernel_model_markdown, kernel_model_table};
pub use scene::{
    EyeFocusGrid, RetinalTarget, Scene, closed_loop_image_id, depth_image_id, image_id,
};
pub use sheet::{SheetSummary, contact_sheet};
pub use spec::{Job, StimulusSpec};

/// Bumped whenever a change to the optics or solvers changes the images.
pub const ALGORITHM_VERSION: u32 = 4;

#[derive(Debug, thiserror::Error)]
pub enum StimulusError {
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("stimulus spec {0}")]
    Parse(#[from] TomlError),
    #[error("stimulus spec {0}")]
    Invalid(#[from] FieldError),
    #[error("the rig {} has no [display] section; stimuli need the display's pitch and primaries", path.display())]
    NoDisplay { path: PathBuf },
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error("image {id}: {source}")]
    Render { id: String, source: RenderError },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("manifest {} is unreadable ({message}); delete it to rebuild everything", path.display())]
    Manifest { path: PathBuf, message: String },
}

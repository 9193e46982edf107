//! What a stimulus set build refuses, and the algorithm version its keys carry. (Its own
//! file so the modules of `stimuli` need nothing of its `mod.rs`, which re-exports them.)

use std::path::PathBuf;

use crate::base::fields::{FieldError, TomlError};
use crate::base::file_error::FileError;
use crate::hardware::rig::RigError;
use crate::render::RenderError;
use crate::render::scene::ImageError;

/// Bumped whenever a change to the optics or solvers changes the images.
pub const ALGORITHM_VERSION: u32 = 4;

#[derive(Debug, thiserror::Error)]
pub enum StimulusError {
    #[error(transparent)]
    File(#[from] FileError),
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
    #[error("manifest {} is unreadable ({message}); delete it to rebuild everything", path.display())]
    Manifest { path: PathBuf, message: String },
}

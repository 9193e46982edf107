//! What a stimulus set's images are: the validated scene (a textured plane, target
//! retinal images from another renderer, a scene with depth) and each image's id.

use std::path::PathBuf;

use serde::Serialize;

use crate::optics::method::Method;
use crate::render::scene::Chessboard;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Scene {
    Texture {
        seed: u64,
        mean: f64,
        rms_contrast: f64,
        slope: f64,
    },
    Image {
        path: PathBuf,
        sha256: String,
    },
    /// Target retinal images rendered elsewhere, one job each.
    Retinal {
        sidecar: PathBuf,
        sha256: String,
        targets: Vec<RetinalTarget>,
    },
    /// The built-in chessboard with a ball (a scene with depth).
    Chessboard {
        board: Chessboard,
        layer_step_d: f64,
    },
    /// An image in focus everywhere and its depth map (dioptres from the eye).
    Rgbd {
        path: PathBuf,
        sha256: String,
        depth: PathBuf,
        depth_sha256: String,
        depth_in_metres: bool,
        layer_step_d: f64,
    },
}

/// A target retinal image per primary, rendered elsewhere.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RetinalTarget {
    pub id: String,
    pub method: Method,
    pub focus_d: f64,
    pub contrast: f64,
    /// R, G, B, and their SHA-256.
    pub files: [PathBuf; 3],
    pub sha256: [String; 3],
}

/// The id of an image: `fixation`, `fixation_px8` (the plane in focus at simulated
/// pixels, for Real Change), `chromablur_+1.4D`, `chromablur_-1.0D_px8`.
pub fn image_id(method: Method, delta_d: f64, pixel_block: usize) -> String {
    let mut id = if method == Method::RealChange {
        "fixation".to_string()
    } else {
        format!("{}_{:+.1}D", method.name(), delta_d)
    };
    if pixel_block > 1 {
        id.push_str(&format!("_px{pixel_block}"));
    }
    id
}

/// The id of an image of a scene with depth, focused at `focus_d`, at `contrast`:
/// `chromablur_at2.00D`, `fixation_at0.50D_c0.25`.
pub fn depth_image_id(method: Method, focus_d: f64, contrast: f64) -> String {
    let name = if method == Method::RealChange {
        "fixation"
    } else {
        method.name()
    };
    with_contrast(format!("{name}_at{focus_d:.2}D"), contrast)
}

pub(super) fn with_contrast(id: String, contrast: f64) -> String {
    if (contrast - 1.0).abs() < 1e-12 {
        id
    } else {
        format!("{id}_c{contrast:.2}")
    }
}

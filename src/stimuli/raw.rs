//! A stimulus spec and its target sidecars as written: serde structs with spans (for
//! errors that name the line) and no unknown fields, and the reading of one such file.

use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use super::error::StimulusError;
use crate::base::file_error::FileError;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSpec {
    pub(super) name: Spanned<String>,
    /// Rig file, relative to the spec file.
    pub(super) rig: Spanned<String>,
    pub(super) pupil_mm: Spanned<f64>,
    /// The error budget of the eye's kernels, in 8-bit grey levels of the retinal image.
    #[serde(default)]
    pub(super) kernel_error_grey: Option<Spanned<f64>>,
    /// Render at this size instead of the rig display's (a small set to try things out;
    /// a presenter centres it on the mean grey).
    #[serde(default)]
    pub(super) size_px: Option<Spanned<[usize; 2]>>,
    #[serde(default)]
    pub(super) boundary: Option<Spanned<String>>,
    pub(super) scene: RawScene,
    #[serde(default)]
    pub(super) solver: RawSolver,
    /// What to build (a scene of target retinal images lists its targets instead).
    #[serde(default)]
    pub(super) group: Vec<RawGroup>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawScene {
    pub(super) kind: Spanned<String>,
    pub(super) seed: Option<u64>,
    pub(super) mean: Option<Spanned<f64>>,
    pub(super) rms_contrast: Option<Spanned<f64>>,
    pub(super) slope: Option<Spanned<f64>>,
    /// For `kind = "image"` and `"rgbd"`: a PNG the size of the display, relative to the spec.
    pub(super) image: Option<Spanned<String>>,
    /// For `kind = "rgbd"`: the depth map (`.npy`, one value per pixel), relative to the spec.
    pub(super) depth: Option<Spanned<String>>,
    /// "dioptres" (default) or "metres".
    pub(super) depth_unit: Option<Spanned<String>>,
    /// Width of a depth layer, dioptres (default 0.05).
    pub(super) layer_step_d: Option<Spanned<f64>>,
    /// For `kind = "retinal"`: the sidecar listing target retinal images rendered elsewhere.
    pub(super) targets: Option<Spanned<String>>,
    /// For `kind = "chessboard"`: the floor's nearest and farthest rows, the ball, D.
    pub(super) near_d: Option<f64>,
    pub(super) far_d: Option<f64>,
    pub(super) ball_d: Option<f64>,
    pub(super) square_m: Option<f64>,
    pub(super) ball_radius_px: Option<f64>,
    /// The ball at each image's focus distance (in focus in every image) instead of
    /// `ball_d`.
    pub(super) ball_at_focus: Option<bool>,
}

/// The sidecar of target retinal images rendered elsewhere (one wavelength per primary).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTargets {
    /// The wavelength each primary was rendered at: [R, G, B], nm.
    pub(super) wavelengths_nm: Spanned<[f64; 3]>,
    pub(super) target: Vec<RawTarget>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
pub(super) struct RawTarget {
    /// What the render holds: "chromablur" (the eye's LCA), "conventional" (no LCA),
    /// "reverse" (LCA reversed) or "real-change" (all in focus, shown as is).
    pub(super) method: Spanned<String>,
    pub(super) focus_d: Spanned<f64>,
    #[serde(default)]
    pub(super) contrast: Option<f64>,
    pub(super) R: Spanned<String>,
    pub(super) G: Spanned<String>,
    pub(super) B: Spanned<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSolver {
    pub(super) method: Option<Spanned<String>>,
    /// A named set of ψ and ρ: "measured" (the defaults) or "paper-3d" (the paper's 3-D
    /// ADMM values, ψ = 1, ρ = 0.001).
    pub(super) parameters: Option<Spanned<String>>,
    pub(super) psi: Option<Spanned<f64>>,
    pub(super) rho: Option<Spanned<f64>>,
    pub(super) iterations: Option<Spanned<usize>>,
    pub(super) tv: Option<Spanned<String>>,
    pub(super) warm_start: Option<bool>,
    pub(super) adaptive_rho: Option<bool>,
    pub(super) tolerance: Option<Spanned<f64>>,
    pub(super) relaxation: Option<Spanned<f64>>,
    pub(super) lambda: Option<Spanned<f64>>,
    pub(super) prior: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawGroup {
    pub(super) name: String,
    pub(super) methods: Vec<Spanned<String>>,
    /// A plane scene: its distances from the screen.
    #[serde(default)]
    pub(super) deltas_d: Option<Spanned<Vec<f64>>>,
    /// A scene with depth: where the eye is focused (the lens puts the screen there), D.
    #[serde(default)]
    pub(super) focus_d: Option<Spanned<Vec<f64>>>,
    /// Contrast versions about the scene's mean (1 = as given; the perceived-depth
    /// timeline shows a low-contrast scene between full-contrast stimuli).
    #[serde(default)]
    pub(super) contrasts: Option<Spanned<Vec<f64>>>,
    /// Also build the unblurred image (fixation, and the Real Change stimulus).
    #[serde(default)]
    pub(super) fixation: bool,
    /// Simulated pixel sizes in native pixels (the resolution experiment).
    pub(super) pixel_blocks: Option<Spanned<Vec<usize>>>,
    /// A closed-loop set: each image also rendered for a grid of the eye's focus states.
    pub(super) eye_focus: Option<Spanned<super::scene::EyeFocusGrid>>,
}

/// A TOML file's text and its parse.
pub(super) fn read_toml<T: serde::de::DeserializeOwned>(
    path: &Path,
) -> Result<(String, T), StimulusError> {
    let text = crate::base::input_file::read_text(path, crate::base::input_file::CONFIG_CAP_BYTES)
        .map_err(|source| StimulusError::File(FileError::read(path, source)))?;
    let raw = crate::base::fields::parse_toml(path, &text)?;
    Ok((text, raw))
}

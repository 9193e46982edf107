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

/// The id of the closed-loop image of `open_loop_id` for the eye focused `eye_focus_d`
/// from the screen: `chromablur_+1.0D_eye+0.35D`; at the screen's focus, the open-loop image.
pub fn closed_loop_image_id(open_loop_id: &str, eye_focus_d: f64) -> String {
    if eye_focus_d.abs() < 1e-9 {
        open_loop_id.to_string()
    } else {
        format!("{open_loop_id}_eye{eye_focus_d:+.2}D")
    }
}

/// The eye's focus states of a closed-loop set or protocol (`eye_focus = { from_d, to_d,
/// step_d }`): where the eye may be focused relative to the screen, positive nearer.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EyeFocusGrid {
    pub from_d: f64,
    pub to_d: f64,
    pub step_d: f64,
}

impl EyeFocusGrid {
    /// Largest number of focus states a grid may have.
    const STATES_MAX: usize = 401;

    /// The states, ascending: whole multiples of `step_d` (0.01–1 D) from `from_d` (−4 to
    /// 0 D) to `to_d` (0 to 4 D), so the screen's own focus (the open-loop image) is one.
    pub fn states(&self) -> Result<Vec<f64>, String> {
        let (from, to, step) = (self.from_d, self.to_d, self.step_d);
        if !(step.is_finite() && (0.01..=1.0).contains(&step)) {
            return Err(format!("step_d must be 0.01 to 1 D, got {step}"));
        }
        if !(from.is_finite()
            && to.is_finite()
            && (-4.0..=0.0).contains(&from)
            && (0.0..=4.0).contains(&to))
        {
            return Err(format!(
                "from_d must be −4 to 0 D and to_d 0 to 4 D (the grid holds the screen's \
                 focus), got {from} to {to}"
            ));
        }
        let whole = |v: f64| {
            let k = (v / step).round();
            ((v - k * step).abs() < 1e-9).then_some(k as i64)
        };
        let (Some(lo), Some(hi)) = (whole(from), whole(to)) else {
            return Err(format!(
                "from_d ({from}) and to_d ({to}) must be whole multiples of step_d ({step})"
            ));
        };
        let states = (hi - lo + 1) as usize;
        if states > Self::STATES_MAX {
            return Err(format!(
                "{states} focus states; at most {} (widen step_d or narrow the range)",
                Self::STATES_MAX
            ));
        }
        Ok((lo..=hi).map(|k| k as f64 * step).collect())
    }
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

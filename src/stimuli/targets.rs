//! Target retinal images from another renderer (`targets = "FILE.toml"` in a spec): the
//! sidecar checked against the rig's primaries, and each target read as an RGB scene.

use std::path::{Path, PathBuf};

use super::error::StimulusError;
use super::raw::{RawTargets, read_toml};
use super::scene::{RetinalTarget, Scene, depth_image_id};
use crate::base::fields::Fields;
use crate::base::file_error::FileError;
use crate::base::hash::sha256_hex;
use crate::base::npy::read_npy;
use crate::hardware::rig::DisplaySpec;
use crate::optics::method::Method;
use crate::render::methods::PRIMARY_NAMES;
use crate::render::plane::{Plane, Rgb, first_non_finite};
use crate::render::scene::ImageError;

/// Reads a sidecar of target retinal images and checks its wavelengths against the rig's
/// primaries (the inverse step uses the rig's; a render at other wavelengths has other LCA).
pub(super) fn load_targets(path: &Path, display: &DisplaySpec) -> Result<Scene, StimulusError> {
    let (text, raw): (String, RawTargets) = read_toml(path)?;
    let fields = Fields::<StimulusError>::new(path, &text);
    let invalid = |span, field: &str, problem| fields.invalid(span, field, problem);
    for (k, nm) in raw.wavelengths_nm.get_ref().iter().enumerate() {
        let rig_nm = display.primaries[k].mean_nm();
        if !(nm.is_finite() && (nm - rig_nm).abs() <= 10.0) {
            return Err(invalid(
                raw.wavelengths_nm.span(),
                "wavelengths_nm",
                format!(
                    "{} was rendered at {nm} nm but the rig's {} primary is at {rig_nm:.1} nm; \
                     render at the rig's wavelengths (within 10 nm)",
                    PRIMARY_NAMES[k], PRIMARY_NAMES[k]
                ),
            ));
        }
    }
    if raw.target.is_empty() {
        return Err(invalid(
            0..0,
            "target",
            "needs at least one [[target]]".into(),
        ));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let mut targets: Vec<RetinalTarget> = Vec::new();
    for t in &raw.target {
        let method = Method::parse(t.method.get_ref()).ok_or_else(|| {
            invalid(
                t.method.span(),
                "target.method",
                format!(
                    "must be conventional, chromablur, reverse or real-change, got {:?}",
                    t.method.get_ref()
                ),
            )
        })?;
        let focus_d = *t.focus_d.get_ref();
        if !(focus_d.is_finite() && (0.0..=10.0).contains(&focus_d)) {
            return Err(invalid(
                t.focus_d.span(),
                "target.focus_d",
                format!("{focus_d} D is outside 0 to 10 D"),
            ));
        }
        let contrast = t.contrast.unwrap_or(1.0);
        let id = depth_image_id(method, focus_d, contrast);
        if targets.iter().any(|o| o.id == id) {
            return Err(invalid(
                t.method.span(),
                "target",
                format!("two targets are {id}; each method, focus and contrast once"),
            ));
        }
        let mut files: [PathBuf; 3] = Default::default();
        let mut sha256: [String; 3] = Default::default();
        for (k, file) in [&t.R, &t.G, &t.B].into_iter().enumerate() {
            files[k] = base.join(file.get_ref());
            let bytes =
                crate::base::input_file::read(&files[k], crate::base::input_file::IMAGE_CAP_BYTES)
                    .map_err(|source| StimulusError::File(FileError::read(&files[k], source)))?;
            sha256[k] = sha256_hex(&bytes);
        }
        targets.push(RetinalTarget {
            id,
            method,
            focus_d,
            contrast,
            files,
            sha256,
        });
    }
    Ok(Scene::Retinal {
        sidecar: path.to_path_buf(),
        sha256: sha256_hex(text.as_bytes()),
        targets,
    })
}

/// One target's three primaries, each linear light at the display's size: `.npy`
/// (floats), 16-bit PNG or TIFF, or 32-bit float TIFF.
pub(super) fn load_target(
    target: &RetinalTarget,
    h: usize,
    w: usize,
) -> Result<Rgb, StimulusError> {
    let mut planes: Vec<Plane> = Vec::with_capacity(3);
    for path in &target.files {
        let bad = |message: String| {
            StimulusError::Image(ImageError::Read {
                path: path.clone(),
                message,
            })
        };
        let is_npy = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("npy"));
        let plane: Plane = if is_npy {
            let a = read_npy(path).map_err(|e| bad(e.to_string()))?;
            a.values.mapv(|v| v as f32)
        } else {
            let image = crate::base::input_file::image_reader(path)
                .map_err(|e| bad(e.to_string()))?
                .decode()
                .map_err(|e| bad(e.to_string()))?;
            use image::ColorType::*;
            match image.color() {
                L16 | La16 | Rgb16 | Rgba16 | Rgb32F | Rgba32F => {}
                other => {
                    return Err(bad(format!(
                        "it is {other:?}; a target must be linear light in 16-bit integers or \
                         32-bit floats (8-bit images are display-encoded)"
                    )));
                }
            }
            let grey = image.to_luma32f();
            let (rows, cols) = (grey.height() as usize, grey.width() as usize);
            Plane::from_shape_vec((rows, cols), grey.into_raw())
                .map_err(|e| bad(format!("the decoded image has the wrong size: {e}")))?
        };
        let (rows, cols) = plane.dim();
        if (rows, cols) != (h, w) {
            return Err(bad(format!("it is {cols}×{rows}, the display is {w}×{h}")));
        }
        if let Some(i) = first_non_finite(&plane) {
            return Err(bad(format!("pixel {i} is not a finite number")));
        }
        planes.push(plane);
    }
    Ok(Rgb {
        planes: planes.try_into().expect("three primaries"),
    })
}

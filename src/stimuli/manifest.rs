//! `manifest.json`: what a built stimulus set holds — each image's id, file, key, hash
//! and per-primary solver statistics — written atomically after every image. Paths in it
//! are relative to the manifest's folder, so the same set built from another folder
//! writes the same manifest.

use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::StimulusError;
use crate::base::file_error::FileError;
use crate::optics::method::Method;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct PrimaryStats {
    pub primary: String,
    pub objective: f64,
    pub rms_vs_target: f64,
    pub rms_vs_natural: f64,
    pub iterations: usize,
    /// ADMM's certified bound on how far the objective is from the optimum, relative.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub relative_gap: Option<f64>,
    pub seconds: f64,
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub induced_defocus_d: Option<f64>,
    /// The eye's kernels behind this primary: model, wavelength samples, estimated error
    /// against the full model, time.
    #[serde(default)]
    pub kernels: Vec<crate::optics::spectral::KernelModel>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ManifestImage {
    pub id: String,
    pub file: String,
    pub method: Method,
    pub delta_d: f64,
    pub pixel_block: usize,
    /// A scene with depth: where the eye is focused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_d: Option<f64>,
    #[serde(default = "full_contrast", skip_serializing_if = "is_full_contrast")]
    pub contrast: f64,
    /// A closed-loop image: where the eye is focused relative to the screen, D.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eye_focus_d: Option<f64>,
    pub key: String,
    pub png_sha256: String,
    pub seconds: f64,
    pub primaries: Vec<PrimaryStats>,
}

/// The manifest's format version (`format`; a manifest without one is format 0, whose
/// `spec` and `rig` paths were as given on the command line).
pub(super) const MANIFEST_FORMAT: u32 = 1;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    #[serde(default)]
    pub format: u32,
    pub set: String,
    pub accom_version: String,
    pub algorithm_version: u32,
    pub spec: String,
    pub spec_sha256: String,
    pub rig: String,
    pub rig_sha256: String,
    /// Every parameter that determines the images, as resolved (`stimuli::parameters`).
    pub parameters: serde_json::Value,
    pub images: BTreeMap<String, ManifestImage>,
}

impl Manifest {
    pub fn load(path: &Path) -> Result<Option<Manifest>, StimulusError> {
        match crate::base::input_file::read_text(path, crate::base::input_file::TABLE_CAP_BYTES) {
            Ok(text) => {
                let manifest: Manifest =
                    serde_json::from_str(&text).map_err(|e| StimulusError::Manifest {
                        path: path.to_path_buf(),
                        message: e.to_string(),
                    })?;
                if manifest.format > MANIFEST_FORMAT {
                    return Err(StimulusError::Manifest {
                        path: path.to_path_buf(),
                        message: format!(
                            "format {} is newer than this accom reads ({MANIFEST_FORMAT}); use \
                             accom {} or later",
                            manifest.format, manifest.accom_version
                        ),
                    });
                }
                Ok(Some(manifest))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(source) => Err(StimulusError::File(FileError::read(path, source))),
        }
    }

    pub(super) fn save(&self, path: &Path) -> Result<(), StimulusError> {
        let text = serde_json::to_string_pretty(self).expect("manifest serialises");
        let tmp = path.with_extension("json.partial");
        std::fs::write(&tmp, text)
            .and_then(|()| std::fs::rename(&tmp, path))
            .map_err(|source| StimulusError::File(FileError::write(path, source)))
    }
}

/// `path` as seen from the folder `base` (both made absolute first; a path on another
/// root stays absolute).
pub(super) fn relative_to(path: &Path, base: &Path) -> PathBuf {
    let absolute = |p: &Path| {
        std::fs::canonicalize(p).unwrap_or_else(|_| {
            std::env::current_dir()
                .map(|cwd| cwd.join(p))
                .unwrap_or_else(|_| p.to_path_buf())
        })
    };
    let (path, base) = (absolute(path), absolute(base));
    let (to, from): (Vec<Component<'_>>, Vec<Component<'_>>) =
        (path.components().collect(), base.components().collect());
    if to.first() != from.first() {
        return path;
    }
    let common = to.iter().zip(&from).take_while(|(a, b)| a == b).count();
    let mut relative = PathBuf::new();
    for _ in common..from.len() {
        relative.push("..");
    }
    for part in &to[common..] {
        relative.push(part);
    }
    relative
}

fn full_contrast() -> f64 {
    1.0
}

pub(super) fn is_full_contrast(c: &f64) -> bool {
    (c - 1.0).abs() < 1e-12
}

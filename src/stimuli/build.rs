//! Building a stimulus set: plan what is missing or out of date, render it in parallel,
//! write each image and the manifest as it finishes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use rayon::prelude::*;

use super::error::{ALGORITHM_VERSION, StimulusError};
use super::manifest::{
    MANIFEST_FORMAT, Manifest, ManifestImage, PrimaryStats, is_full_contrast, relative_to,
};
use super::scene::Scene;
use super::spec::{Job, StimulusSpec};
use super::targets::load_target;
use crate::base::file_error::FileError;
use crate::base::hash::sha256_hex;
use crate::render::layered::Layer;
use crate::render::methods::{
    PRIMARY_NAMES, PrimaryResult, Viewing, layer_defocus_d, mirror, render, render_layered,
    render_targets,
};
use crate::render::plane::Rgb;
use crate::render::scene::save_png16;

/// The scene with its contrast about each primary's mean scaled by `contrast`.
fn with_scene_contrast(scene: &Rgb, contrast: f64) -> Rgb {
    if is_full_contrast(&contrast) {
        return scene.clone();
    }
    Rgb {
        planes: scene.planes.clone().map(|plane| {
            let mean = plane.iter().map(|&v| f64::from(v)).sum::<f64>() / plane.len().max(1) as f64;
            plane.mapv(|v| (mean + contrast * (f64::from(v) - mean)) as f32)
        }),
    }
}

/// Progress of a build, for a progress bar.
#[derive(Debug, Clone)]
pub enum Progress {
    Planned { total: usize, up_to_date: usize },
    Finished { id: String, seconds: f64 },
}

#[derive(Debug, Clone)]
pub struct BuildSummary {
    pub out_dir: PathBuf,
    pub built: Vec<String>,
    pub up_to_date: Vec<String>,
    pub seconds: f64,
}

fn primary_stats(results: &[PrimaryResult; 3]) -> Vec<PrimaryStats> {
    results
        .iter()
        .zip(PRIMARY_NAMES)
        .map(|(r, name)| PrimaryStats {
            primary: name.to_string(),
            objective: r.objective,
            rms_vs_target: r.rms_vs_target,
            rms_vs_natural: r.rms_vs_natural,
            iterations: r.iterations,
            relative_gap: r.relative_gap,
            seconds: r.seconds,
            induced_defocus_d: r.induced_defocus_d,
            kernels: r.kernels.clone(),
        })
        .collect()
}

/// Builds what is missing or out of date into `out_dir` (default `stimuli/<name>/`).
pub fn build(
    spec: &StimulusSpec,
    out_dir: &Path,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<BuildSummary, StimulusError> {
    let started = Instant::now();
    std::fs::create_dir_all(out_dir)
        .map_err(|source| StimulusError::File(FileError::write(out_dir, source)))?;
    let manifest_path = out_dir.join("manifest.json");
    let old = Manifest::load(&manifest_path)?;
    let mut manifest = Manifest {
        format: MANIFEST_FORMAT,
        set: spec.name.clone(),
        accom_version: env!("CARGO_PKG_VERSION").to_string(),
        algorithm_version: ALGORITHM_VERSION,
        spec: relative_to(&spec.spec_path, out_dir).display().to_string(),
        spec_sha256: spec.spec_sha256.clone(),
        rig: relative_to(&spec.rig_path, out_dir).display().to_string(),
        rig_sha256: spec.rig_sha256.clone(),
        parameters: spec.parameters(),
        images: BTreeMap::new(),
    };
    let mut todo = Vec::new();
    let mut up_to_date = Vec::new();
    for job in &spec.jobs {
        let key = spec.key(job);
        let cached = old
            .as_ref()
            .and_then(|m| m.images.get(&job.id))
            .filter(|img| {
                img.key == key
                    && std::fs::read(out_dir.join(&img.file))
                        .map(|bytes| sha256_hex(&bytes) == img.png_sha256)
                        .unwrap_or(false)
            });
        match cached {
            Some(img) => {
                manifest.images.insert(job.id.clone(), img.clone());
                up_to_date.push(job.id.clone());
            }
            None => todo.push((job.clone(), key)),
        }
    }
    progress(Progress::Planned {
        total: spec.jobs.len(),
        up_to_date: up_to_date.len(),
    });
    let built = if todo.is_empty() {
        Vec::new()
    } else {
        let texture = spec.texture()?;
        // A chessboard's layers are made per job (`chessboard_for`: the ball moves with
        // focus), so only other scenes share one set.
        let depth_layers = match spec.scene {
            Scene::Chessboard { .. } => None,
            _ => spec.depth_layers()?,
        };
        let viewing = spec.viewing();
        layer_kernels_first(spec, &todo, depth_layers.as_deref(), &viewing)?;
        let shared = Mutex::new(manifest);
        let results: Vec<Result<String, StimulusError>> = todo
            .par_iter()
            .map(|(job, key)| {
                let image_started = Instant::now();
                let request = spec.request(job);
                let chessboard = spec.chessboard_for(job)?;
                let results = match (&spec.scene, &depth_layers, job.focus_d, &chessboard) {
                    (_, _, Some(focus_d), Some((image, layers))) => {
                        render_layered(image, layers, focus_d, &viewing, &request)
                    }
                    (Scene::Retinal { targets, .. }, _, _, _) => {
                        let target = targets
                            .iter()
                            .find(|t| t.id == job.id)
                            .expect("a job per target");
                        let planes =
                            load_target(target, spec.display.height_px, spec.display.width_px)?;
                        render_targets(&planes, &viewing, &request)
                    }
                    (_, Some(layers), Some(focus_d), _) => render_layered(
                        &with_scene_contrast(&texture, job.contrast),
                        layers,
                        focus_d,
                        &viewing,
                        &request,
                    ),
                    _ => render(
                        &with_scene_contrast(&texture, job.contrast),
                        &viewing,
                        &request,
                    ),
                }
                .map_err(|source| StimulusError::Render {
                    id: job.id.clone(),
                    source,
                })?;
                let file = format!("{}.png", job.id);
                let path = out_dir.join(&file);
                let [r, g, b] = results.clone().map(|r| r.display);
                save_png16(&path, &Rgb { planes: [r, g, b] })?;
                let bytes = std::fs::read(&path)
                    .map_err(|source| StimulusError::File(FileError::read(&path, source)))?;
                let seconds = image_started.elapsed().as_secs_f64();
                let entry = ManifestImage {
                    id: job.id.clone(),
                    file,
                    method: job.method,
                    delta_d: job.delta_d,
                    pixel_block: job.pixel_block,
                    focus_d: job.focus_d,
                    contrast: job.contrast,
                    eye_focus_d: job.eye_focus_d,
                    key: key.clone(),
                    png_sha256: sha256_hex(&bytes),
                    seconds,
                    primaries: primary_stats(&results),
                };
                let mut m = shared.lock().unwrap_or_else(|p| p.into_inner());
                m.images.insert(job.id.clone(), entry);
                m.save(&manifest_path)?;
                drop(m);
                progress(Progress::Finished {
                    id: job.id.clone(),
                    seconds,
                });
                Ok(job.id.clone())
            })
            .collect();
        manifest = shared.into_inner().unwrap_or_else(|p| p.into_inner());
        let mut built = Vec::new();
        for r in results {
            built.push(r?);
        }
        built
    };
    manifest.save(&manifest_path)?;
    Ok(BuildSummary {
        out_dir: out_dir.to_path_buf(),
        built,
        up_to_date,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Computes the kernels the layered images ask for (each primary at each layer's defocus
/// from the focus, with the eye's LCA and with the method's), each once, before the images:
/// the images share most of them (a Reverse kernel is a natural one turned, see
/// [`mirror`]), and images built side by side would each compute the ones they share at
/// the same time. A kernel that cannot be made is left for the image that needs it to
/// report.
fn layer_kernels_first(
    spec: &StimulusSpec,
    todo: &[(Job, String)],
    shared_layers: Option<&[Layer]>,
    viewing: &Viewing,
) -> Result<(), StimulusError> {
    let mut wanted = std::collections::BTreeSet::new();
    // A chessboard's layers depend on the focus alone (the ball follows it; contrast and
    // method do not move a layer), so each focus renders it once.
    let mut depths_at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for (job, _) in todo {
        let Some(focus_d) = job.focus_d else {
            continue;
        };
        let depths = match depths_at.entry(focus_d.to_bits()) {
            std::collections::btree_map::Entry::Occupied(known) => known.into_mut(),
            std::collections::btree_map::Entry::Vacant(new) => {
                new.insert(match spec.chessboard_depths(job)? {
                    Some(depths) => depths,
                    None => shared_layers
                        .map(|layers| layers.iter().map(|l| l.depth_d).collect())
                        .unwrap_or_default(),
                })
            }
        };
        for &depth_d in depths.iter() {
            for lca_scale in [1.0, job.method.lca_scale()] {
                // As `render_layered` asks.
                let delta_d = layer_defocus_d(depth_d, focus_d);
                let (delta_d, lca_scale) =
                    mirror(delta_d, lca_scale).unwrap_or((delta_d, lca_scale));
                for p in 0..3 {
                    wanted.insert((p, delta_d.to_bits(), lca_scale.to_bits()));
                }
            }
        }
    }
    wanted
        .into_par_iter()
        .for_each(|(p, delta_bits, lca_bits)| {
            let (delta_d, lca_scale) = (f64::from_bits(delta_bits), f64::from_bits(lca_bits));
            let _ = viewing.kernel(p, delta_d, lca_scale, viewing.pitch_arcmin);
        });
    Ok(())
}

//! What a validated spec gives the build: the eye's viewing conditions, the scene's
//! inputs (the texture, a chessboard's layers, a depth map's layers, each read and checked
//! against the display) and each job's render request. Validating the spec is `spec`.

use super::error::StimulusError;
use super::scene::Scene;
use super::spec::{Job, StimulusSpec};
use super::targets::load_target;
use crate::base::npy::read_npy;
use crate::render::layered::{Layer, layer_depths, layers};
use crate::render::methods::{RenderRequest, Viewing};
use crate::render::plane::{Plane, Rgb};
use crate::render::scene::{Chessboard, ImageError, load_png, noise_texture};

impl StimulusSpec {
    pub fn viewing(&self) -> Viewing {
        Viewing::new(
            self.display.pitch_arcmin,
            self.pupil_mm,
            self.display.primaries.clone(),
            self.display.primaries[self.display.reference_primary].mean_nm(),
        )
        .with_kernel_budget(self.kernel_budget)
    }

    /// The scene as an RGB texture of the display's size.
    pub fn texture(&self) -> Result<Rgb, StimulusError> {
        let (h, w) = (self.display.height_px, self.display.width_px);
        match &self.scene {
            Scene::Texture {
                seed,
                mean,
                rms_contrast,
                slope,
            } => {
                let t = noise_texture(h, w, *seed, *slope, *mean, *rms_contrast);
                Ok(Rgb {
                    planes: [t.clone(), t.clone(), t],
                })
            }
            Scene::Chessboard { board, .. } => Ok(board.render(h, w, self.display.pitch_arcmin).0),
            Scene::Retinal { targets, .. } => {
                // Each job loads its own target; the first one stands for the scene.
                load_target(&targets[0], h, w)
            }
            Scene::Image { path, .. } | Scene::Rgbd { path, .. } => {
                let image = load_png(path)?;
                if image.h() != h || image.w() != w {
                    return Err(StimulusError::Image(ImageError::Read {
                        path: path.clone(),
                        message: format!(
                            "it is {}×{}, the display is {w}×{h}; resize it to the display",
                            image.w(),
                            image.h()
                        ),
                    }));
                }
                Ok(image)
            }
        }
    }

    /// The chessboard as one job sees it — the ball at the job's focus when it follows
    /// focus, the floor at the job's contrast with the ball left at full — with its depth
    /// layers; None for other scenes (they share `texture` and `depth_layers`).
    pub fn chessboard_for(&self, job: &Job) -> Result<Option<(Rgb, Vec<Layer>)>, StimulusError> {
        let Some((board, step_d)) = self.chessboard_seen_by(job) else {
            return Ok(None);
        };
        let (h, w) = (self.display.height_px, self.display.width_px);
        let (image, depth) =
            board.render_at_contrast(h, w, self.display.pitch_arcmin, job.contrast);
        let layers = layers(&depth, step_d).map_err(|source| StimulusError::Render {
            id: job.id.clone(),
            source,
        })?;
        Ok(Some((image, layers)))
    }

    /// The depths of a chessboard job's layers (none for other scenes), as
    /// [`Self::chessboard_for`] makes them, from the depth map alone.
    pub fn chessboard_depths(&self, job: &Job) -> Result<Option<Vec<f64>>, StimulusError> {
        let Some((board, step_d)) = self.chessboard_seen_by(job) else {
            return Ok(None);
        };
        let depth = board.depth(self.display.height_px, self.display.width_px);
        layer_depths(&depth, step_d)
            .map(Some)
            .map_err(|source| StimulusError::Render {
                id: job.id.clone(),
                source,
            })
    }

    /// The chessboard as a job sees it (the ball at its focus when it follows focus) and
    /// its layer step; None for other scenes.
    fn chessboard_seen_by(&self, job: &Job) -> Option<(Chessboard, f64)> {
        let Scene::Chessboard {
            board,
            layer_step_d,
        } = &self.scene
        else {
            return None;
        };
        Some((board.focused_at(job.focus_d), *layer_step_d))
    }

    /// A scene with depth: its depth map in layers (dioptres from the eye, far to near).
    pub fn depth_layers(&self) -> Result<Option<Vec<Layer>>, StimulusError> {
        let step_d = match &self.scene {
            Scene::Chessboard { layer_step_d, .. } | Scene::Rgbd { layer_step_d, .. } => {
                *layer_step_d
            }
            _ => return Ok(None),
        };
        let Some(depth) = self.depth_map(None)? else {
            return Ok(None);
        };
        layers(&depth, step_d)
            .map(Some)
            .map_err(|source| StimulusError::Render {
                id: "scene depth".into(),
                source,
            })
    }

    /// A scene with depth: its depth map (dioptres from the eye, the display's size) as an
    /// image focused at `focus_d` depicts it (a chessboard's ball moved there when it
    /// follows focus). None for scenes without depth.
    pub fn depth_map(&self, focus_d: Option<f64>) -> Result<Option<Plane>, StimulusError> {
        let (h, w) = (self.display.height_px, self.display.width_px);
        let (depth, depth_in_metres) = match &self.scene {
            Scene::Chessboard { board, .. } => {
                return Ok(Some(board.focused_at(focus_d).depth(h, w)));
            }
            Scene::Rgbd {
                depth,
                depth_in_metres,
                ..
            } => (depth, *depth_in_metres),
            _ => return Ok(None),
        };
        let bad = |message: String| {
            StimulusError::Image(ImageError::Read {
                path: depth.clone(),
                message,
            })
        };
        let array = read_npy(depth).map_err(|e| bad(e.to_string()))?;
        if array.values.dim() != (h, w) || array.one_dimensional {
            let (rows, cols) = array.values.dim();
            return Err(bad(format!(
                "the depth map is {rows}×{cols} (rows × columns), the display is {h}×{w}"
            )));
        }
        let dioptres = array
            .values
            .mapv(|v| if depth_in_metres { 1.0 / v } else { v });
        if let Some(((row, column), _)) = dioptres
            .indexed_iter()
            .find(|(_, d)| !(d.is_finite() && (0.0..=20.0).contains(*d)))
        {
            let i = row * w + column;
            return Err(bad(format!(
                "pixel {i} (row {row}, column {column}) is {} {}: depths must be 0 to 20 D \
                 (from 5 cm to infinity)",
                array.values[[row, column]],
                if depth_in_metres { "m" } else { "D" }
            )));
        }
        Ok(Some(dioptres.mapv(|d| d as f32)))
    }

    pub(super) fn request(&self, job: &Job) -> RenderRequest {
        RenderRequest {
            method: job.method,
            delta_d: job.delta_d,
            solver: self.solver.clone(),
            boundary: self.boundary,
            pixel_block: job.pixel_block,
            psi: self.psi,
            tv: self.tv,
            eye_focus_d: job.eye_focus_d.unwrap_or(0.0),
        }
    }
}

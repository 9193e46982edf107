//! Rendering methods and the forward model per colour primary.
//!
//! The eye is focused on the screen at the reference primary. For a surface at `delta_d`
//! the natural retinal image of primary p is `k(delta_d + LCA_p − LCA_ref) ∗ T_p`; looking
//! at the screen the eye adds `k(LCA_p − LCA_ref)` to whatever the display shows.
//! - Conventional (defocus only): the display shows `k(delta_d) ∗ T`, the same blur in
//!   every primary, as graphics renders blur.
//! - ChromaBlur (defocus + LCA): the display image is solved so that its retinal image
//!   matches the natural one.
//! - Reverse ChromaBlur: as ChromaBlur with the LCA term inverted.
//! - Real Change: the unblurred texture (the lens does the change).
//!
//! One file past 600 lines: the methods share the forward model and its
//! per-primary loop, so they change together.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;

use super::RenderError;
use super::admm::{AdmmOptions, SolveReport, admm};
use super::conv::{Boundary, Convolver};
use super::layered::{Layer, layered_blur};
use super::objective::{Problem, validate_target};
use super::pixels::{block_average, pixelate, replicate_up};
use super::plane::{Filter, Plane, Rgb, clipped, first_non_finite, rms_diff};
use super::tikhonov::{Prior, tikhonov};
use super::tv::TvKind;
use crate::optics::method::Method;
use crate::optics::psf::{PrimaryBlur, Spectrum};
use crate::optics::spectral::{KernelBudget, KernelModel, primary_kernel};

/// Kernels by (primary, defocus, LCA scale, pitch) bits, with the model each was computed with.
type KernelCache = HashMap<[u64; 4], (Filter, KernelModel)>;

/// A display and an eye, as far as the optics of a stimulus need them.
#[derive(Debug, Clone)]
pub struct Viewing {
    pub pitch_arcmin: f64,
    pub pupil_mm: f64,
    /// R, G, B.
    pub primaries: [Spectrum; 3],
    /// The wavelength the eye is focused at (the reference primary's mean wavelength).
    pub reference_nm: f64,
    /// How finely each primary's spectrum is sampled (`optics::spectral`).
    pub kernel_budget: KernelBudget,
    /// Kernels already computed, with the model each was computed with, shared by clones:
    /// a stimulus set asks for the same screen and defocus kernels many times.
    cache: Arc<Mutex<KernelCache>>,
}

impl PartialEq for Viewing {
    fn eq(&self, other: &Self) -> bool {
        self.pitch_arcmin == other.pitch_arcmin
            && self.pupil_mm == other.pupil_mm
            && self.primaries == other.primaries
            && self.reference_nm == other.reference_nm
            && self.kernel_budget == other.kernel_budget
    }
}

pub const PRIMARY_NAMES: [&str; 3] = ["R", "G", "B"];

/// Negating every wavelength's defocus turns a defocused PSF by 180°: reversed LCA at
/// `delta_d` is the eye's LCA at `−delta_d` turned, and no LCA at a negative defocus is no
/// LCA at the positive one turned. The kernel to take instead, for those two cases (so one
/// computation serves both: a Reverse image's target kernels, half of a Conventional's).
pub fn mirror(delta_d: f64, lca_scale: f64) -> Option<(f64, f64)> {
    if lca_scale < 0.0 {
        Some((-delta_d, -lca_scale))
    } else if lca_scale == 0.0 && delta_d < 0.0 {
        Some((-delta_d, 0.0))
    } else {
        None
    }
}

/// A depth layer's defocus, its depth less the focus, to the nearest 10⁻⁹ D: layers on a
/// grid of depths give the same difference with different last bits (41·0.05 − 2 and
/// 11·0.05 − 0.5 in floating point), and each bit pattern would be its own kernel.
pub fn layer_defocus_d(depth_d: f64, focus_d: f64) -> f64 {
    const PER_D: f64 = 1e9;
    let delta_d = depth_d - focus_d;
    // Depths and focus are range-checked dioptres; far outside, leave the value alone.
    // `+ 0.0` makes −0 the same kernel as 0.
    if delta_d.abs() < 1e6 {
        (delta_d * PER_D).round() / PER_D + 0.0
    } else {
        delta_d
    }
}

impl Viewing {
    pub fn new(
        pitch_arcmin: f64,
        pupil_mm: f64,
        primaries: [Spectrum; 3],
        reference_nm: f64,
    ) -> Viewing {
        Viewing {
            pitch_arcmin,
            pupil_mm,
            primaries,
            reference_nm,
            kernel_budget: KernelBudget::default(),
            cache: Arc::default(),
        }
    }

    /// The same viewing with kernels computed to `budget` (a fresh kernel cache).
    pub fn with_kernel_budget(self, budget: KernelBudget) -> Viewing {
        Viewing {
            kernel_budget: budget,
            cache: Arc::default(),
            ..self
        }
    }

    /// Narrowband primaries at single wavelengths (R, G, B), the eye focused at primary
    /// `reference`.
    pub fn line_primaries(
        pitch_arcmin: f64,
        pupil_mm: f64,
        wavelengths_nm: [f64; 3],
        reference: usize,
    ) -> Result<Viewing, RenderError> {
        let [r, g, b] = wavelengths_nm;
        Ok(Viewing::new(
            pitch_arcmin,
            pupil_mm,
            [Spectrum::line(r)?, Spectrum::line(g)?, Spectrum::line(b)?],
            wavelengths_nm[reference],
        ))
    }

    /// PSF of primary `p` for defocus `delta_d` with LCA scaled by `lca_scale`.
    pub fn kernel(
        &self,
        p: usize,
        delta_d: f64,
        lca_scale: f64,
        pitch_arcmin: f64,
    ) -> Result<Filter, RenderError> {
        Ok(self
            .kernel_and_model(p, delta_d, lca_scale, pitch_arcmin)?
            .0)
    }

    /// [`Viewing::kernel`] and the model it was computed with (the first time it was
    /// asked for: its `seconds` are that computation's).
    fn kernel_and_model(
        &self,
        p: usize,
        delta_d: f64,
        lca_scale: f64,
        pitch_arcmin: f64,
    ) -> Result<(Filter, KernelModel), RenderError> {
        if let Some((delta_d_mirror, lca_scale_mirror)) = mirror(delta_d, lca_scale) {
            let (filter, model) =
                self.kernel_and_model(p, delta_d_mirror, lca_scale_mirror, pitch_arcmin)?;
            let model = KernelModel {
                delta_d,
                lca_scale,
                ..model
            };
            return Ok((filter.point_reflected(), model));
        }
        let key = [
            p as u64,
            delta_d.to_bits(),
            lca_scale.to_bits(),
            pitch_arcmin.to_bits(),
        ];
        if let Some(k) = self
            .cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
        {
            return Ok(k.clone());
        }
        let blur = PrimaryBlur {
            pupil_mm: self.pupil_mm,
            delta_d,
            reference_nm: self.reference_nm,
            lca_scale,
            pitch_arcmin,
        };
        let (kernel, model) = primary_kernel(blur, &self.primaries[p], self.kernel_budget)?;
        let entry = (Filter::from(&kernel), model);
        self.cache
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key, entry.clone());
        Ok(entry)
    }

    /// What the eye adds when looking at the screen, focused on it: its own LCA only.
    pub fn screen_kernel(&self, p: usize, pitch_arcmin: f64) -> Result<Filter, RenderError> {
        Ok(self.screen_kernel_and_model(p, pitch_arcmin, 0.0)?.0)
    }

    /// What the eye adds looking at the screen while focused `eye_focus_d` nearer than it
    /// (the screen is then `−eye_focus_d` out of focus, plus the LCA), and the model it
    /// was computed with.
    fn screen_kernel_and_model(
        &self,
        p: usize,
        pitch_arcmin: f64,
        eye_focus_d: f64,
    ) -> Result<(Filter, KernelModel), RenderError> {
        self.kernel_and_model(p, -eye_focus_d, 1.0, pitch_arcmin)
    }
}

/// How to solve the inverse problem.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    Tikhonov {
        prior: Prior,
        lambda: f64,
    },
    Admm {
        psi: f64,
        tv: TvKind,
        options: AdmmOptions,
        /// Start from the Tikhonov solution (gradient prior, λ = ψ).
        warm_start: bool,
    },
    /// The paper's 2-D wave-optics method: show the texture blurred by the PSF of an
    /// induced defocus, the one whose retinal image best matches the target.
    WaveSearch,
}

/// One primary's result.
#[derive(Debug, Clone)]
pub struct PrimaryResult {
    pub display: Plane,
    /// RMS of (retinal image of the display − the method's target).
    pub rms_vs_target: f64,
    /// RMS of (retinal image of the display − the natural retinal image).
    pub rms_vs_natural: f64,
    pub objective: f64,
    pub iterations: usize,
    /// ADMM's certified bound on `(f − f*)/f*` (None for other methods and solvers).
    pub relative_gap: Option<f64>,
    pub seconds: f64,
    /// Induced defocus found by the wave-optics search.
    pub induced_defocus_d: Option<f64>,
    /// The eye's kernels behind the target and the retinal image, with their models.
    pub kernels: Vec<KernelModel>,
}

/// Everything `render` needs besides the texture.
#[derive(Debug, Clone)]
pub struct RenderRequest {
    pub method: Method,
    pub delta_d: f64,
    pub solver: Solver,
    pub boundary: Boundary,
    /// Simulated pixel size in native pixels (1 = native).
    pub pixel_block: usize,
    /// ψ and TV kind used to score any display image (the §7 objective).
    pub psi: f64,
    pub tv: TvKind,
    /// Where the eye is focused, relative to the screen, D (positive: nearer). 0 is the
    /// open-loop stimulus; a closed-loop stimulus set renders a grid of them, so that the
    /// image shown can follow the eye's measured focus (docs/closed-loop.md).
    pub eye_focus_d: f64,
}

/// Renders one stimulus: per primary, the display image and its quality figures.
pub fn render(
    texture: &Rgb,
    viewing: &Viewing,
    request: &RenderRequest,
) -> Result<[PrimaryResult; 3], RenderError> {
    all_finite(texture, "texture")?;
    if request.pixel_block == 0 {
        return Err(RenderError::Parameter {
            name: "pixel_block",
            value: 0.0,
            need: "a whole number ≥ 1",
        });
    }
    let results: Vec<Result<PrimaryResult, RenderError>> = (0..3)
        .into_par_iter()
        .map(|p| render_primary(&texture.planes[p], p, viewing, request))
        .collect();
    three(results)
}

fn render_primary(
    texture: &Plane,
    p: usize,
    viewing: &Viewing,
    request: &RenderRequest,
) -> Result<PrimaryResult, RenderError> {
    let started = Instant::now();
    let mut kernels = Vec::new();
    let mut blur = |lca_scale: f64| -> Result<Plane, RenderError> {
        // The surface's defocus from where the eye is focused.
        let defocus_d = request.delta_d - request.eye_focus_d;
        let (k, model) = viewing.kernel_and_model(p, defocus_d, lca_scale, viewing.pitch_arcmin)?;
        kernels.push(model);
        Ok(Convolver::new(texture.nrows(), texture.ncols(), &k, request.boundary).apply(texture))
    };
    let (natural, target) = natural_and_target(request.method, &mut blur)?;
    let targets = Targets {
        natural,
        target,
        kernels,
    };
    finish_primary(texture, targets, p, viewing, request, started)
}

/// A primary's natural retinal image, the method's target and the models of the eye's
/// kernels that made them.
struct Targets {
    natural: Plane,
    target: Plane,
    kernels: Vec<KernelModel>,
}

/// The natural retinal image (the eye's own LCA) and the method's target, from `blur` at
/// an LCA scale; ChromaBlur's target is the natural image itself, so it is blurred once.
fn natural_and_target(
    method: Method,
    mut blur: impl FnMut(f64) -> Result<Plane, RenderError>,
) -> Result<(Plane, Plane), RenderError> {
    let natural = blur(1.0)?;
    let target = if method == Method::Chromablur {
        natural.clone()
    } else {
        blur(method.lca_scale())?
    };
    Ok((natural, target))
}

/// Renders a scene with depth: `image` (all in focus) seen through depth `layers`, the eye
/// focused at `focus_d` (where the lens puts the screen). Per primary, the natural retinal
/// image and the method's target are the layered blur with that primary's kernels
/// (`request.delta_d` is not used); the display image is then found as for a plane.
pub fn render_layered(
    image: &Rgb,
    layers: &[Layer],
    focus_d: f64,
    viewing: &Viewing,
    request: &RenderRequest,
) -> Result<[PrimaryResult; 3], RenderError> {
    all_finite(image, "scene image")?;
    let results: Vec<Result<PrimaryResult, RenderError>> = (0..3)
        .into_par_iter()
        .map(|p| {
            let started = Instant::now();
            let texture = &image.planes[p];
            let mut kernels = Vec::new();
            let blur = |lca_scale: f64| {
                layered_blur(
                    texture,
                    layers,
                    |depth_d| {
                        let (k, model) = viewing.kernel_and_model(
                            p,
                            layer_defocus_d(depth_d, focus_d),
                            lca_scale,
                            viewing.pitch_arcmin,
                        )?;
                        kernels.push(model);
                        Ok(k)
                    },
                    request.boundary,
                )
            };
            let (natural, target) = natural_and_target(request.method, blur)?;
            let targets = Targets {
                natural,
                target,
                kernels,
            };
            finish_primary(texture, targets, p, viewing, request, started)
        })
        .collect();
    three(results)
}

/// Refuses an image with a NaN or infinite value in any primary.
fn all_finite(image: &Rgb, what: &'static str) -> Result<(), RenderError> {
    match image.planes.iter().find_map(first_non_finite) {
        Some(index) => Err(RenderError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Renders target retinal images made elsewhere (one per primary): the target is both the
/// method's and the natural one, and the display image is found as for a plane (shown as
/// is for Conventional and Real Change, solved for ChromaBlur and Reverse).
pub fn render_targets(
    targets: &Rgb,
    viewing: &Viewing,
    request: &RenderRequest,
) -> Result<[PrimaryResult; 3], RenderError> {
    all_finite(targets, "target retinal image")?;
    let results = (0..3)
        .into_par_iter()
        .map(|p| {
            let target = &targets.planes[p];
            let given = Targets {
                natural: target.clone(),
                target: target.clone(),
                kernels: Vec::new(),
            };
            finish_primary(target, given, p, viewing, request, Instant::now())
        })
        .collect();
    three(results)
}

/// The three primaries' results, or the first error.
fn three(
    results: Vec<Result<PrimaryResult, RenderError>>,
) -> Result<[PrimaryResult; 3], RenderError> {
    let out = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok(out.try_into().expect("three primaries"))
}

/// The display image for a primary's target, and its quality figures. `texture` is the
/// scene in focus (Real Change shows it; the wave-optics search blurs it).
fn finish_primary(
    texture: &Plane,
    targets: Targets,
    p: usize,
    viewing: &Viewing,
    request: &RenderRequest,
    started: Instant,
) -> Result<PrimaryResult, RenderError> {
    let Targets {
        natural,
        target,
        mut kernels,
    } = targets;
    let native = viewing.pitch_arcmin;
    let (screen, screen_model) = viewing.screen_kernel_and_model(p, native, request.eye_focus_d)?;
    kernels.push(screen_model);
    let boundary = request.boundary;
    let solved = match request.method {
        // Real Change at simulated pixels (the resolution experiment's reference): the
        // scene in focus, block-averaged.
        Method::RealChange if request.pixel_block > 1 => {
            Solved::shown(clipped(&pixelate(texture, request.pixel_block)))
        }
        Method::RealChange => Solved::shown(clipped(texture)),
        Method::Conventional => Solved::shown(clipped(&target)),
        Method::Chromablur | Method::Reverse => {
            if request.pixel_block > 1 {
                let block = request.pixel_block;
                let coarse_target = block_average(&target, block);
                let (coarse_screen, coarse_model) = viewing.screen_kernel_and_model(
                    p,
                    native * block as f64,
                    request.eye_focus_d,
                )?;
                kernels.push(coarse_model);
                let coarse = solve(
                    &coarse_target,
                    &coarse_screen,
                    texture,
                    viewing,
                    p,
                    request,
                    native * block as f64,
                )?;
                Solved {
                    display: replicate_up(&coarse.display, block, texture.nrows(), texture.ncols()),
                    ..coarse
                }
            } else {
                solve(&target, &screen, texture, viewing, p, request, native)?
            }
        }
    };
    let display = solved.display;
    let screen_conv = Convolver::new(texture.nrows(), texture.ncols(), &screen, boundary);
    let retinal = screen_conv.apply(&display);
    let problem = Problem {
        target: target.clone(),
        filter: screen,
        boundary,
        tv: request.tv,
        psi: request.psi,
    };
    let objective = solved
        .objective
        .filter(|_| request.pixel_block == 1)
        .unwrap_or_else(|| problem.objective(&display, &screen_conv));
    Ok(PrimaryResult {
        rms_vs_target: rms_diff(&retinal, &target),
        rms_vs_natural: rms_diff(&retinal, &natural),
        display,
        objective,
        iterations: solved.iterations,
        relative_gap: solved.relative_gap,
        seconds: started.elapsed().as_secs_f64(),
        induced_defocus_d: solved.induced_defocus_d,
        kernels,
    })
}

/// A primary's display image and how it was found.
struct Solved {
    display: Plane,
    /// The solver's objective, where it is the request's.
    objective: Option<f64>,
    iterations: usize,
    /// ADMM's certified relative gap to the optimum.
    relative_gap: Option<f64>,
    induced_defocus_d: Option<f64>,
}

impl Solved {
    /// An image shown as it is, or a closed-form solve.
    fn shown(display: Plane) -> Solved {
        Solved {
            display,
            objective: None,
            iterations: 0,
            relative_gap: None,
            induced_defocus_d: None,
        }
    }
}

fn solve(
    target: &Plane,
    screen: &Filter,
    texture: &Plane,
    viewing: &Viewing,
    p: usize,
    request: &RenderRequest,
    pitch: f64,
) -> Result<Solved, RenderError> {
    validate_target(target, request.psi)?;
    Ok(match &request.solver {
        Solver::Tikhonov { prior, lambda } => {
            Solved::shown(tikhonov(target, screen, request.boundary, *prior, *lambda))
        }
        Solver::Admm {
            psi,
            tv,
            options,
            warm_start,
        } => {
            let problem = Problem {
                target: target.clone(),
                filter: screen.clone(),
                boundary: request.boundary,
                tv: *tv,
                psi: *psi,
            };
            let start = warm_start.then(|| {
                tikhonov(
                    target,
                    screen,
                    request.boundary,
                    Prior::Gradient,
                    psi.max(1e-4),
                )
            });
            let report: SolveReport = admm(&problem, options, start.as_ref())?;
            let objective = (*psi == request.psi && *tv == request.tv).then_some(report.objective);
            Solved {
                display: report.display,
                objective,
                iterations: report.iterations,
                relative_gap: report
                    .relative_gap
                    .is_finite()
                    .then_some(report.relative_gap),
                induced_defocus_d: None,
            }
        }
        Solver::WaveSearch => {
            let coarse_texture;
            let texture = if request.pixel_block > 1 {
                coarse_texture = block_average(texture, request.pixel_block);
                &coarse_texture
            } else {
                texture
            };
            let (display, induced) =
                wave_search(texture, target, screen, viewing, p, request.boundary, pitch)?;
            Solved {
                induced_defocus_d: Some(induced),
                ..Solved::shown(display)
            }
        }
    })
}

/// Side of the central crop on which the induced defocus is searched (the texture is
/// stationary, so the best defocus does not depend on where it is measured).
const SEARCH_CROP: usize = 256;

/// The paper's wave-optics method: per primary, `D = k(d_ind) ∗ T` with the `d_ind` whose
/// retinal image `k_screen ∗ D` is closest to the target (grid, then golden section).
fn wave_search(
    texture: &Plane,
    target: &Plane,
    screen: &Filter,
    viewing: &Viewing,
    p: usize,
    boundary: Boundary,
    pitch: f64,
) -> Result<(Plane, f64), RenderError> {
    let crop = |plane: &Plane| -> Plane {
        let (ch, cw) = (
            plane.nrows().min(SEARCH_CROP),
            plane.ncols().min(SEARCH_CROP),
        );
        let (r0, c0) = ((plane.nrows() - ch) / 2, (plane.ncols() - cw) / 2);
        Plane::from_shape_fn((ch, cw), |(r, c)| plane[[r + r0, c + c0]])
    };
    let (t_small, target_small) = (crop(texture), crop(target));
    let screen_small = Convolver::new(t_small.nrows(), t_small.ncols(), screen, boundary);
    let error = |d: f64| -> Result<f64, RenderError> {
        let k = viewing.kernel(p, d, 0.0, pitch)?;
        let shown = Convolver::new(t_small.nrows(), t_small.ncols(), &k, boundary).apply(&t_small);
        Ok(rms_diff(&screen_small.apply(&shown), &target_small))
    };
    // Coarse grid over ±3 D, then golden section around the best point.
    let grid: Vec<f64> = (-30..=30).map(|i| f64::from(i) * 0.1).collect();
    let errors: Vec<f64> = grid
        .par_iter()
        .map(|&d| error(d))
        .collect::<Result<_, _>>()?;
    let best = (0..grid.len())
        .min_by(|&a, &b| errors[a].total_cmp(&errors[b]))
        .expect("grid");
    let (mut lo, mut hi) = (grid[best] - 0.1, grid[best] + 0.1);
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let (mut a, mut b) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
    let (mut fa, mut fb) = (error(a)?, error(b)?);
    while hi - lo > 0.005 {
        if fa < fb {
            hi = b;
            b = a;
            fb = fa;
            a = hi - phi * (hi - lo);
            fa = error(a)?;
        } else {
            lo = a;
            a = b;
            fa = fb;
            b = lo + phi * (hi - lo);
            fb = error(b)?;
        }
    }
    let induced = 0.5 * (lo + hi);
    let k = viewing.kernel(p, induced, 0.0, pitch)?;
    let display =
        clipped(&Convolver::new(texture.nrows(), texture.ncols(), &k, boundary).apply(texture));
    Ok((display, induced))
}

#[cfg(test)]
mod tests;

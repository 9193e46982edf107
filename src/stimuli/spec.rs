//! The validated stimulus spec: the display (from the rig the spec names), the eye, the
//! scene, the solver and the jobs (method × change × pixel size). What the build reads
//! through it is `inputs`; each image's key `parameters`.
//!
//! Past 600 lines because validating a spec is one pass over its sections whose results
//! feed one another (the rig's display bounds the scene's size, the scene the jobs).

use std::path::{Path, PathBuf};

use toml::Spanned;

use super::error::StimulusError;
use super::raw::{RawScene, RawSolver, RawSpec, read_toml};
use super::scene::{Scene, closed_loop_image_id, depth_image_id, image_id, with_contrast};
use super::targets::load_targets;
use crate::base::fields::Fields;
use crate::base::file_error::FileError;
use crate::base::hash::sha256_hex;
use crate::hardware::rig::{DisplaySpec, Rig};
use crate::optics::method::Method;
use crate::optics::spectral::{DEFAULT_KERNEL_ERROR_GREY, KERNEL_ERROR_RANGE_GREY, KernelBudget};
use crate::render::admm::AdmmOptions;
use crate::render::conv::Boundary;
use crate::render::defaults::{
    DEFAULT_ITERATIONS, DEFAULT_PSI, DEFAULT_RELAXATION, DEFAULT_TOLERANCE, MAX_ITERATIONS,
    PAPER_3D_PSI, PAPER_3D_RHO, PSI_RANGE, RHO_RANGE, TOLERANCE_RANGE,
};
use crate::render::methods::Solver;
use crate::render::scene::Chessboard;
use crate::render::tikhonov::Prior;
use crate::render::tv::TvKind;

/// One image to build.
#[derive(Debug, Clone, PartialEq)]
pub struct Job {
    pub id: String,
    pub method: Method,
    pub delta_d: f64,
    pub pixel_block: usize,
    /// A scene with depth: where the eye is focused.
    pub focus_d: Option<f64>,
    /// Contrast about the scene's mean (1 = as given).
    pub contrast: f64,
    /// A closed-loop image: where the eye is focused relative to the screen (`None`: on
    /// it, the open-loop image).
    pub eye_focus_d: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct StimulusSpec {
    pub name: String,
    pub spec_path: PathBuf,
    pub spec_sha256: String,
    pub rig_path: PathBuf,
    pub rig_sha256: String,
    pub display: DisplaySpec,
    pub pupil_mm: f64,
    /// How finely the eye's kernels are computed (`optics::spectral`); `accom stimuli
    /// build --exact` makes it the full model.
    pub kernel_budget: KernelBudget,
    pub boundary: Boundary,
    pub scene: Scene,
    pub solver: Solver,
    pub psi: f64,
    pub tv: TvKind,
    pub jobs: Vec<Job>,
}

impl StimulusSpec {
    pub fn load(path: &Path) -> Result<StimulusSpec, StimulusError> {
        let (text, raw): (String, RawSpec) = read_toml(path)?;
        let fields = Fields::<StimulusError>::new(path, &text);
        let invalid = |span, field: &str, problem| fields.invalid(span, field, problem);
        let base = path.parent().unwrap_or(Path::new("."));
        let rig_path = base.join(raw.rig.get_ref());
        let rig_text =
            crate::base::input_file::read(&rig_path, crate::base::input_file::CONFIG_CAP_BYTES)
                .map_err(|source| StimulusError::File(FileError::read(&rig_path, source)))?;
        let rig = Rig::load(&rig_path)?;
        let mut display = rig
            .display
            .clone()
            .ok_or_else(|| StimulusError::NoDisplay {
                path: rig_path.clone(),
            })?;
        if let Some(size) = &raw.size_px {
            let [w, h] = *size.get_ref();
            if !((16..=display.width_px).contains(&w) && (16..=display.height_px).contains(&h)) {
                return Err(invalid(
                    size.span(),
                    "size_px",
                    format!(
                        "must be [width, height] from 16 up to the display's {}×{}, got [{w}, {h}]",
                        display.width_px, display.height_px
                    ),
                ));
            }
            display.width_px = w;
            display.height_px = h;
        }
        let pupil_mm = *raw.pupil_mm.get_ref();
        if !(pupil_mm.is_finite() && (0.5..=10.0).contains(&pupil_mm)) {
            return Err(invalid(
                raw.pupil_mm.span(),
                "pupil_mm",
                format!("must be 0.5 to 10 mm, got {pupil_mm}"),
            ));
        }
        let kernel_budget = KernelBudget::Grey(ranged(
            &invalid,
            &raw.kernel_error_grey,
            "kernel_error_grey",
            DEFAULT_KERNEL_ERROR_GREY,
            KERNEL_ERROR_RANGE_GREY,
        )?);
        let boundary = match raw
            .boundary
            .as_ref()
            .map(|b| (b.get_ref().as_str(), b.span()))
        {
            None => crate::render::defaults::DEFAULT_BOUNDARY,
            Some(("circular", _)) => Boundary::Circular,
            Some(("replicate", _)) => Boundary::Replicate,
            Some((other, span)) => {
                return Err(invalid(
                    span,
                    "boundary",
                    format!("must be \"circular\" or \"replicate\", got {other:?}"),
                ));
            }
        };
        // A texture's grey levels are display values in [0, 1]: a mean outside it builds
        // images of nothing but black or white.
        let texture = |v: &Option<Spanned<f64>>, field: &str, default: f64, range| {
            ranged(&invalid, v, field, default, range)
        };
        let scene = match raw.scene.kind.get_ref().as_str() {
            "texture" => Scene::Texture {
                seed: raw.scene.seed.unwrap_or(1),
                mean: texture(&raw.scene.mean, "scene.mean", 0.5, (0.05, 0.95))?,
                rms_contrast: texture(
                    &raw.scene.rms_contrast,
                    "scene.rms_contrast",
                    0.2,
                    (0.0, 1.0),
                )?,
                slope: texture(&raw.scene.slope, "scene.slope", 1.0, (0.0, 4.0))?,
            },
            "image" => {
                let Some(image) = &raw.scene.image else {
                    return Err(invalid(
                        raw.scene.kind.span(),
                        "scene.image",
                        "kind = \"image\" needs image = \"path.png\"".into(),
                    ));
                };
                let image_path = base.join(image.get_ref());
                let bytes = crate::base::input_file::read(
                    &image_path,
                    crate::base::input_file::TABLE_CAP_BYTES,
                )
                .map_err(|source| StimulusError::File(FileError::read(&image_path, source)))?;
                Scene::Image {
                    path: image_path,
                    sha256: sha256_hex(&bytes),
                }
            }
            "rgbd" => {
                let file = |field: &str, value: &Option<Spanned<String>>| {
                    let value = value.as_ref().ok_or_else(|| {
                        invalid(
                            raw.scene.kind.span(),
                            field,
                            format!("kind = \"rgbd\" needs {field} (a file, relative to the spec)"),
                        )
                    })?;
                    let path = base.join(value.get_ref());
                    let bytes = crate::base::input_file::read(
                        &path,
                        crate::base::input_file::IMAGE_CAP_BYTES,
                    )
                    .map_err(|source| StimulusError::File(FileError::read(&path, source)))?;
                    Ok::<_, StimulusError>((path, sha256_hex(&bytes)))
                };
                let (path, sha256) = file("scene.image", &raw.scene.image)?;
                let (depth, depth_sha256) = file("scene.depth", &raw.scene.depth)?;
                let depth_in_metres = match raw.scene.depth_unit.as_ref() {
                    None => false,
                    Some(u) if u.get_ref() == "dioptres" => false,
                    Some(u) if u.get_ref() == "metres" => true,
                    Some(u) => {
                        return Err(invalid(
                            u.span(),
                            "scene.depth_unit",
                            format!("must be \"dioptres\" or \"metres\", got {:?}", u.get_ref()),
                        ));
                    }
                };
                let layer_step_d = layer_step(&raw.scene, &invalid)?;
                Scene::Rgbd {
                    path,
                    sha256,
                    depth,
                    depth_sha256,
                    depth_in_metres,
                    layer_step_d,
                }
            }
            "chessboard" => {
                let layer_step_d = layer_step(&raw.scene, &invalid)?;
                let sc = &raw.scene;
                let board = Chessboard {
                    near_d: sc.near_d.unwrap_or(3.5),
                    far_d: sc.far_d.unwrap_or(0.5),
                    ball_d: sc.ball_d.unwrap_or(2.0),
                    square_m: sc.square_m.unwrap_or(0.01),
                    ball_radius_px: sc.ball_radius_px.unwrap_or(display.height_px as f64 / 12.0),
                    ball_at_focus: sc.ball_at_focus.unwrap_or(false),
                };
                let in_range = |d: f64| d.is_finite() && (0.0..=20.0).contains(&d);
                if !(in_range(board.near_d)
                    && in_range(board.far_d)
                    && in_range(board.ball_d)
                    && board.near_d > board.far_d
                    && board.square_m.is_finite()
                    && board.square_m > 0.0
                    && board.ball_radius_px.is_finite()
                    && board.ball_radius_px >= 0.0)
                {
                    return Err(invalid(
                        raw.scene.kind.span(),
                        "scene",
                        "a chessboard needs 0 ≤ far_d < near_d ≤ 20 D, ball_d within 0 to 20 D, \
                         square_m > 0 and ball_radius_px ≥ 0"
                            .into(),
                    ));
                }
                Scene::Chessboard {
                    board,
                    layer_step_d,
                }
            }
            "retinal" => {
                let Some(targets) = &raw.scene.targets else {
                    return Err(invalid(
                        raw.scene.kind.span(),
                        "scene.targets",
                        "kind = \"retinal\" needs targets = \"TARGETS.toml\" (the sidecar)".into(),
                    ));
                };
                if let Some(g) = raw.group.first() {
                    return Err(invalid(
                        g.deltas_d
                            .as_ref()
                            .or(g.focus_d.as_ref())
                            .map_or(raw.scene.kind.span(), |d| d.span()),
                        "group",
                        "a scene of target retinal images builds one image per target in its \
                         sidecar; remove the [[group]] tables"
                            .into(),
                    ));
                }
                load_targets(&base.join(targets.get_ref()), &display)?
            }
            other => {
                return Err(invalid(
                    raw.scene.kind.span(),
                    "scene.kind",
                    format!(
                        "must be \"texture\", \"image\", \"rgbd\", \"chessboard\" or \"retinal\", got {other:?}"
                    ),
                ));
            }
        };
        let with_depth = matches!(scene, Scene::Rgbd { .. } | Scene::Chessboard { .. });
        let (solver, psi, tv) = validate_solver(&raw.solver, &invalid)?;
        let mut jobs: Vec<Job> = Vec::new();
        if let Scene::Retinal { targets, .. } = &scene {
            jobs.extend(targets.iter().map(|t| Job {
                id: t.id.clone(),
                method: t.method,
                delta_d: 0.0,
                pixel_block: 1,
                focus_d: Some(t.focus_d),
                contrast: t.contrast,
                eye_focus_d: None,
            }));
        }
        let mut push = |job: Job| {
            if !jobs.iter().any(|j| j.id == job.id) {
                jobs.push(job);
            }
        };
        for group in &raw.group {
            let contrasts = match &group.contrasts {
                None => vec![1.0],
                Some(c)
                    if !c.get_ref().is_empty()
                        && c.get_ref()
                            .iter()
                            .all(|v| v.is_finite() && *v > 0.0 && *v <= 1.0) =>
                {
                    c.get_ref().clone()
                }
                Some(c) => {
                    return Err(invalid(
                        c.span(),
                        "group.contrasts",
                        "contrasts must be above 0 and at most 1 (1 = the scene as given)".into(),
                    ));
                }
            };
            // A plane scene is placed at distances from the screen; a scene with depth
            // is seen with the eye focused at distances.
            let (places, focus) = match (with_depth, &group.deltas_d, &group.focus_d) {
                (false, Some(deltas), None) => (deltas, false),
                (true, None, Some(focus)) => (focus, true),
                (false, _, Some(f)) => {
                    return Err(invalid(
                        f.span(),
                        "group.focus_d",
                        "focus_d is for scenes with depth (kind = \"rgbd\"); a plane scene takes deltas_d".into(),
                    ));
                }
                (true, Some(d), _) => {
                    return Err(invalid(
                        d.span(),
                        "group.deltas_d",
                        "a scene with depth (kind = \"rgbd\") takes focus_d, the distances the eye is focused at".into(),
                    ));
                }
                (_, None, None) => {
                    return Err(invalid(
                        raw.scene.kind.span(),
                        "group.deltas_d",
                        format!(
                            "group {:?} needs {}",
                            group.name,
                            if with_depth { "focus_d" } else { "deltas_d" }
                        ),
                    ));
                }
            };
            for &d in places.get_ref() {
                let ok = if focus {
                    d.is_finite() && (0.0..=10.0).contains(&d)
                } else {
                    d.is_finite() && d.abs() <= 4.0
                };
                if !ok {
                    return Err(invalid(
                        places.span(),
                        if focus {
                            "group.focus_d"
                        } else {
                            "group.deltas_d"
                        },
                        if focus {
                            format!("{d} D is outside 0 to 10 D")
                        } else {
                            format!("{d} D is outside ±4 D")
                        },
                    ));
                }
            }
            let job = |method: Method, d: f64, pixel_block: usize, contrast: f64| {
                if focus {
                    Job {
                        id: depth_image_id(method, d, contrast),
                        method,
                        delta_d: 0.0,
                        pixel_block,
                        focus_d: Some(d),
                        contrast,
                        eye_focus_d: None,
                    }
                } else {
                    Job {
                        id: with_contrast(image_id(method, d, pixel_block), contrast),
                        method,
                        delta_d: if method == Method::RealChange { 0.0 } else { d },
                        pixel_block,
                        focus_d: None,
                        contrast,
                        eye_focus_d: None,
                    }
                }
            };
            if group.fixation {
                for &contrast in &contrasts {
                    if focus {
                        for &d in places.get_ref() {
                            push(job(Method::RealChange, d, 1, contrast));
                        }
                    } else {
                        push(job(Method::RealChange, 0.0, 1, contrast));
                    }
                }
            }
            let blocks = match &group.pixel_blocks {
                None => vec![1],
                Some(b)
                    if !b.get_ref().is_empty()
                        && b.get_ref().iter().all(|v| (1..=64).contains(v)) =>
                {
                    b.get_ref().clone()
                }
                Some(b) => {
                    return Err(invalid(
                        b.span(),
                        "group.pixel_blocks",
                        "pixel sizes must be 1 to 64 native pixels".into(),
                    ));
                }
            };
            let eye_focus = match &group.eye_focus {
                None => Vec::new(),
                Some(grid) if focus => {
                    return Err(invalid(
                        grid.span(),
                        "group.eye_focus",
                        "a closed-loop grid is for plane scenes (deltas_d); a scene with depth \
                         is rendered at each focus_d"
                            .into(),
                    ));
                }
                Some(grid) => grid
                    .get_ref()
                    .states()
                    .map_err(|problem| invalid(grid.span(), "group.eye_focus", problem))?
                    .into_iter()
                    .filter(|e| e.abs() > 1e-9)
                    .collect(),
            };
            for m in &group.methods {
                let method = Method::parse(m.get_ref()).ok_or_else(|| {
                    invalid(
                        m.span(),
                        "group.methods",
                        format!(
                            "unknown method {:?} in group {:?}; use conventional, chromablur, reverse or real-change",
                            m.get_ref(),
                            group.name
                        ),
                    )
                })?;
                for &d in places.get_ref() {
                    for &pixel_block in &blocks {
                        for &contrast in &contrasts {
                            let open_loop = job(method, d, pixel_block, contrast);
                            push(open_loop.clone());
                            if method != Method::RealChange {
                                for &e in &eye_focus {
                                    push(closed_loop_job(&open_loop, e));
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(StimulusSpec {
            name: raw.name.into_inner(),
            spec_path: path.to_path_buf(),
            spec_sha256: sha256_hex(text.as_bytes()),
            rig_path,
            rig_sha256: sha256_hex(&rig_text),
            display,
            pupil_mm,
            kernel_budget,
            boundary,
            scene,
            solver,
            psi,
            tv,
            jobs,
        })
    }
}

/// The closed-loop image of `open_loop` for the eye focused `eye_focus_d` from the screen.
fn closed_loop_job(open_loop: &Job, eye_focus_d: f64) -> Job {
    Job {
        id: closed_loop_image_id(&open_loop.id, eye_focus_d),
        eye_focus_d: Some(eye_focus_d),
        ..open_loop.clone()
    }
}

pub(super) type Invalid<'a> = dyn Fn(std::ops::Range<usize>, &str, String) -> StimulusError + 'a;

/// An optional number of a spec: `default` when absent, else within `[lo, hi]`.
fn ranged(
    invalid: &Invalid<'_>,
    v: &Option<Spanned<f64>>,
    field: &str,
    default: f64,
    (lo, hi): (f64, f64),
) -> Result<f64, StimulusError> {
    match v {
        None => Ok(default),
        Some(s) if (lo..=hi).contains(s.get_ref()) => Ok(*s.get_ref()),
        Some(s) => Err(invalid(
            s.span(),
            field,
            format!("must be {lo} to {hi}, got {}", s.get_ref()),
        )),
    }
}

fn validate_solver(
    raw: &RawSolver,
    invalid: &Invalid<'_>,
) -> Result<(Solver, f64, TvKind), StimulusError> {
    let ranged = |v: &Option<Spanned<f64>>, field: &str, default: f64, range: (f64, f64)| {
        ranged(invalid, v, field, default, range)
    };
    let number = |v: &Option<Spanned<f64>>, field: &str, default: f64, min: f64| {
        ranged(v, field, default, (min, f64::MAX))
    };
    let (default_psi, default_rho) = match &raw.parameters {
        None => (DEFAULT_PSI, None),
        Some(name) if raw.psi.is_some() || raw.rho.is_some() => {
            return Err(invalid(
                name.span(),
                "solver.parameters",
                "names ψ and ρ; give either parameters or psi and rho, not both".into(),
            ));
        }
        Some(name) => match name.get_ref().as_str() {
            "measured" => (DEFAULT_PSI, None),
            "paper-3d" => (PAPER_3D_PSI, Some(PAPER_3D_RHO)),
            other => {
                return Err(invalid(
                    name.span(),
                    "solver.parameters",
                    format!("must be \"measured\" or \"paper-3d\", got {other:?}"),
                ));
            }
        },
    };
    let psi = ranged(&raw.psi, "solver.psi", default_psi, PSI_RANGE)?;
    let tv = match raw.tv.as_ref().map(|t| (t.get_ref().as_str(), t.span())) {
        None | Some(("isotropic", _)) => TvKind::Isotropic,
        Some(("anisotropic", _)) => TvKind::Anisotropic,
        Some((other, span)) => {
            return Err(invalid(
                span,
                "solver.tv",
                format!("must be \"isotropic\" or \"anisotropic\", got {other:?}"),
            ));
        }
    };
    let method = raw
        .method
        .as_ref()
        .map(|m| (m.get_ref().as_str(), m.span()));
    let solver = match method {
        None | Some(("admm", _)) => {
            let iterations = match &raw.iterations {
                None => DEFAULT_ITERATIONS,
                Some(i) if (1..=MAX_ITERATIONS).contains(i.get_ref()) => *i.get_ref(),
                Some(i) => {
                    return Err(invalid(
                        i.span(),
                        "solver.iterations",
                        format!("must be 1 to {MAX_ITERATIONS}"),
                    ));
                }
            };
            let relaxation = number(
                &raw.relaxation,
                "solver.relaxation",
                DEFAULT_RELAXATION,
                1.0,
            )?;
            if relaxation > 1.95 {
                let span = raw.relaxation.as_ref().map(|r| r.span()).unwrap_or(0..0);
                return Err(invalid(
                    span,
                    "solver.relaxation",
                    "over-relaxation must be in [1, 1.95]".into(),
                ));
            }
            let rho = match &raw.rho {
                None => default_rho,
                given => Some(ranged(given, "solver.rho", 0.0, RHO_RANGE)?),
            };
            let tolerance = ranged(
                &raw.tolerance,
                "solver.tolerance",
                DEFAULT_TOLERANCE,
                TOLERANCE_RANGE,
            )?;
            Solver::Admm {
                psi,
                tv,
                options: AdmmOptions {
                    rho,
                    max_iterations: iterations,
                    tolerance,
                    adaptive_rho: raw.adaptive_rho.unwrap_or(true),
                    relaxation,
                    ..AdmmOptions::default()
                },
                warm_start: raw.warm_start.unwrap_or(false),
            }
        }
        Some(("tikhonov", _)) => Solver::Tikhonov {
            lambda: number(&raw.lambda, "solver.lambda", psi, 0.0)?,
            prior: match raw.prior.as_ref().map(|p| (p.get_ref().as_str(), p.span())) {
                None | Some(("gradient", _)) => Prior::Gradient,
                Some(("identity", _)) => Prior::Identity,
                Some((other, span)) => {
                    return Err(invalid(
                        span,
                        "solver.prior",
                        format!("must be \"gradient\" or \"identity\", got {other:?}"),
                    ));
                }
            },
        },
        Some(("wave-search", _)) => Solver::WaveSearch,
        Some((other, span)) => {
            return Err(invalid(
                span,
                "solver.method",
                format!("must be \"admm\", \"tikhonov\" or \"wave-search\", got {other:?}"),
            ));
        }
    };
    Ok((solver, psi, tv))
}

/// The width of a scene's depth layers (default 0.05 D).
fn layer_step(raw: &RawScene, invalid: &Invalid<'_>) -> Result<f64, StimulusError> {
    match &raw.layer_step_d {
        None => Ok(0.05),
        Some(v) if v.get_ref().is_finite() && (0.001..=1.0).contains(v.get_ref()) => {
            Ok(*v.get_ref())
        }
        Some(v) => Err(invalid(
            v.span(),
            "scene.layer_step_d",
            format!("must be 0.001 to 1 D, got {}", v.get_ref()),
        )),
    }
}

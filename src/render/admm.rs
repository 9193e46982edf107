//! ADMM for `min Σ((k ∗ D) − I)² + ψ·TV(D)` subject to `0 ≤ D ≤ 1`.
//!
//! Splitting (scaled form): `z₁ = ∇D` (TV: soft threshold, or per-pixel group shrink for
//! isotropic TV), `z₂ = D` (the box: clip). The D-update solves
//! `(2KᵀK + ρ∇ᵀ∇ + ρI) D = 2KᵀI + ρ∇ᵀ(z₁ − u₁) + ρ(z₂ − u₂)`: diagonal under the FFT for
//! circular boundaries; for replicate boundaries, conjugate gradients preconditioned by
//! the circular solve (`d_update`). ρ starts scaled to the problem (proportional to ψ, see
//! `scaled_rho`) and is balanced against the residuals (Boyd et al. 2011, §3.3.1);
//! iterates are over-relaxed. The stopping rule is tied to the objective: every
//! `GAP_EVERY` iterations the TV dual `ρ·u₁` certifies a bound on `f(D) − f*`
//! ([`Problem::certificate`]), and the solve stops when that bound is within the tolerance
//! of the optimum and of the way from showing the target to the optimum. A non-finite
//! iterate is [`RenderError::Diverged`], a certified gap that stops shrinking
//! [`RenderError::Stalled`].

use std::time::Instant;

use rustfft::num_complex::Complex;

use super::RenderError;
use super::d_update::Update;
use super::defaults::{DEFAULT_ITERATIONS, DEFAULT_RELAXATION, DEFAULT_TOLERANCE};
use super::objective::{CertificateWork, Problem};
use super::plane::{Plane, clipped, row_major, row_major_mut};

use super::splits::{Frame, PassKind, Spectrum, State};
use super::tv::Shape;

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AdmmOptions {
    /// The starting penalty ρ; `None` scales it to the problem (`scaled_rho`).
    pub rho: Option<f64>,
    pub max_iterations: usize,
    /// Stop when the certified gap is at most this fraction of the optimum and of the
    /// way from showing the target to the optimum (ten times this); 0 never stops early
    /// and skips the checks (timing runs).
    pub tolerance: f64,
    /// Residual balancing: change ρ by `tau` when one residual exceeds `mu` times the other.
    pub adaptive_rho: bool,
    /// Over-relaxation α in [1, 1.95]; 1 is plain ADMM.
    pub relaxation: f64,
    /// Record the objective at every iteration (costs one convolution each).
    pub record_objective: bool,
}

/// The defaults every caller shares (`accom solve`, `accom render`, stimulus sets).
impl Default for AdmmOptions {
    fn default() -> Self {
        AdmmOptions {
            rho: None,
            max_iterations: DEFAULT_ITERATIONS,
            tolerance: DEFAULT_TOLERANCE,
            adaptive_rho: true,
            relaxation: DEFAULT_RELAXATION,
            record_objective: false,
        }
    }
}

impl AdmmOptions {
    /// Exactly `iterations` iterations (no early stop, no checks), for timing.
    pub fn fixed(iterations: usize, rho: Option<f64>, adaptive_rho: bool, relaxation: f64) -> Self {
        AdmmOptions {
            rho,
            max_iterations: iterations,
            tolerance: 0.0,
            adaptive_rho,
            relaxation,
            record_objective: false,
        }
    }
}

/// What a solve produced and how it went.
#[derive(Debug, Clone)]
pub struct SolveReport {
    pub display: Plane,
    pub objective: f64,
    pub iterations: usize,
    /// The certified gap met the tolerance.
    pub converged: bool,
    /// The gap stopped closing short of the tolerance, below a grey level (see
    /// [`RenderError::Stalled`] for the case above it).
    pub stalled: bool,
    /// Certified bound on `f(display) − f*` (∞ when no check ran).
    pub gap: f64,
    /// `gap` over the certified lower bound on `f*` (∞ when that bound is not positive).
    pub relative_gap: f64,
    pub primal_residual: f64,
    pub dual_residual: f64,
    pub initial_rho: f64,
    pub final_rho: f64,
    pub seconds: f64,
    pub objective_history: Vec<f64>,
}

/// The starting ρ for a problem: proportional to ψ, so the TV threshold ψ/ρ starts at
/// a fixed fraction of a grey level's gradient whatever the weight, with a floor tied
/// to the data term's curvature `2·max|K̂|²` for ψ → 0 (docs/stimulus-solver.md).
fn scaled_rho(psi: f64, kernel_gain_sq: f64) -> f64 {
    (RHO_PER_PSI * psi).max(RHO_FLOOR * 2.0 * kernel_gain_sq)
}

const RHO_PER_PSI: f64 = 10.0;
const RHO_FLOOR: f64 = 1e-3;

/// The certificate is computed every this many iterations (it costs about two); on check
/// iterations, where z and u are at hand.
const GAP_EVERY: usize = 20;
const _: () = assert!(GAP_EVERY.is_multiple_of(CHECK_EVERY));
/// The replicate D-update's CG tolerance follows the certified relative gap: loose while
/// the solve is far from the optimum, near f32's limit close to it or when the gap stops
/// closing, where a looser inner solve leaves a stationarity error the certificate sees as
/// distance to the optimum.
const CG_LOOSEST: f64 = 1e-4;
const CG_TIGHTEST: f64 = 3e-7;
const CG_PER_GAP: f64 = 1e-3;
/// A gap below this per pixel counts as converged whatever the optimum: the certificate's
/// own f32 rounding is about this large (an RMS error of 3e-4, a twelfth of a grey level).
const GAP_FLOOR_PER_PIXEL: f64 = 1e-7;
/// A solve whose certified gap has not shrunk by 1 % in this many iterations is stalled:
/// converged if it is within the tolerance of the optimum; short of it, an output (not
/// converged, `stalled`) if the gap is below one 8-bit grey level squared per pixel, an
/// error otherwise.
const STALL_ITERATIONS: usize = 1000;
const GREY_LEVEL_SQ: f64 = 1.0 / (255.0 * 255.0);

const BALANCE_MU: f64 = 10.0;
const BALANCE_TAU: f64 = 2.0;

/// Residuals are checked (and ρ balanced) every this many iterations: the check costs
/// an extra pass over the image.
const CHECK_EVERY: usize = 5;

/// Solves one channel. `start` is the warm start (e.g. Tikhonov), else the clipped target.
pub fn admm(
    problem: &Problem,
    options: &AdmmOptions,
    start: Option<&Plane>,
) -> Result<SolveReport, RenderError> {
    let started = Instant::now();
    let (h, w) = problem.target.dim();
    let shape = Shape::new(h, w, problem.boundary);
    let mut update = Update::new(problem);
    let conv = problem.convolver();
    // Standard order whatever the caller's start was: the passes below slice it by rows.
    let mut x = match start {
        Some(start) => start.as_standard_layout().into_owned(),
        None => clipped(&problem.target),
    };
    let alpha = options.relaxation as f32;
    let mut state = State::new(&x, problem.boundary, alpha);
    let mut v = Plane::zeros((h, w));
    state.right_hand_side(row_major_mut(&mut v), shape);
    // With circular boundaries v lives as its row spectra between passes, and the pass
    // takes x band by band from the D-update's column stage (`Frame::Spectrum`).
    let mut spectra = None;
    let initial_rho = options
        .rho
        .unwrap_or_else(|| scaled_rho(problem.psi, update.kernel_gain_sq()));
    let mut rho = initial_rho as f32;
    let checking = options.tolerance > 0.0;
    // Showing the target as it is: the far end of the way to the optimum.
    let target_objective = if checking {
        problem.objective(&clipped(&problem.target), &conv)
    } else {
        f64::INFINITY
    };
    let mut best_lower = f64::NEG_INFINITY;
    let mut cg_tolerance = CG_LOOSEST;
    // The display the latest check certified (the output: checks run on the last iteration).
    let mut checked_display: Option<(Plane, f64)> = None;
    // The certificate's planes and the TV dual, made at the first certificate.
    let mut certifying = None;
    let mut stalled_short = false;
    let mut last_gap = f64::INFINITY;
    let (mut best_gap, mut best_gap_iteration) = (f64::INFINITY, 0);
    let psi = problem.psi as f32;
    let tv = problem.tv;
    let mut history = Vec::new();
    let mut residuals = (f64::INFINITY, f64::INFINITY);
    let mut converged = false;
    let mut iterations = 0;
    for iteration in 1..=options.max_iterations {
        iterations = iteration;
        let check = iteration % CHECK_EVERY == 0 || iteration == options.max_iterations;
        // A check needs z as the pass before it left it.
        let next_checks =
            (iteration + 1) % CHECK_EVERY == 0 || iteration + 1 == options.max_iterations;
        let kind = match (check, next_checks) {
            (true, _) => PassKind::Check,
            (false, true) => PassKind::KeepZ,
            (false, false) => PassKind::Plain,
        };
        // The D-update, then the z- and u-updates at the relaxed point, fused with ∇x, the
        // residual sums and the next iteration's v = ∇ᵀ(z₁ − u₁) + (z₂ − u₂).
        let t = psi / rho;
        let squared = match (&mut update, &mut spectra) {
            (Update::Circular(circular), spectra) => {
                let plan = circular.plan();
                let (rows, columns) = spectra.get_or_insert_with(|| {
                    let mut rows = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
                    plan.rows_forward(&row_major(&v), &mut rows);
                    (rows, vec![Complex::new(0.0, 0.0); plan.spectrum_len()])
                });
                circular.solve_columns(rows, rho, columns);
                let spectrum = Spectrum {
                    plan,
                    columns,
                    rows,
                    x: row_major_mut(&mut x),
                    write_x: check || options.record_objective,
                };
                state.pass(tv, kind, Frame::Spectrum(spectrum), shape, t)
            }
            (Update::Replicate(replicate), _) => {
                replicate.solve(&v, rho, cg_tolerance, &mut x);
                let frame = Frame::Space {
                    x: &row_major(&x),
                    v: row_major_mut(&mut v),
                };
                state.pass(tv, kind, frame, shape, t)
            }
        };
        if options.record_objective {
            history.push(problem.objective(&clipped(&x), &conv));
        }
        if checking && (iteration % GAP_EVERY == 0 || iteration == options.max_iterations) {
            let (work, (yx, yy)) = certifying.get_or_insert_with(|| {
                let plane = || vec![0.0f32; h * w];
                (CertificateWork::new(&conv), (plane(), plane()))
            });
            // The TV dual ρ·u₁.
            state.tv_duals_into(rho, yx, yy);
            let duals = (&yx[..], &yy[..]);
            // The last candidate's plane, written over (it is replaced below in any case).
            let mut candidate = match checked_display.take() {
                Some((mut kept, _)) => {
                    kept.zip_mut_with(&x, |c, v| *c = v.clamp(0.0, 1.0));
                    kept
                }
                None => clipped(&x),
            };
            let mut certificate = problem.certificate(&candidate, &conv, duals, work);
            // Only where rounding could show: ψ·(an ulp step at every pixel) against the
            // tolerance's share of the objective.
            if problem.psi * (h * w) as f64 * 2.0 * f64::from(f32::EPSILON)
                > 0.1 * options.tolerance * certificate.objective
            {
                let flat = flatten_plateaus(&x, (&state.z1x, &state.z1y), shape);
                let flat_certificate = problem.certificate(&flat, &conv, duals, work);
                if flat_certificate.objective < certificate.objective {
                    (candidate, certificate) = (flat, flat_certificate);
                }
            }
            if !certificate.objective.is_finite() {
                return Err(RenderError::Diverged {
                    iteration,
                    rho: f64::from(rho),
                });
            }
            best_lower = best_lower.max(certificate.lower_bound());
            let gap = (certificate.objective - best_lower).max(0.0);
            last_gap = gap;
            let floor = GAP_FLOOR_PER_PIXEL * (h * w) as f64;
            // Near the optimum, and (ten times the tolerance) near it on the way from
            // showing the target: where that way is short, the second is the stricter.
            let near_optimum = gap <= options.tolerance * best_lower || gap <= floor;
            let near_on_the_way = gap
                <= 10.0 * options.tolerance * (target_objective - certificate.objective)
                || gap <= floor;
            checked_display = Some((candidate, certificate.objective));
            // Tighter as the gap closes, and ten times tighter whenever it did not close.
            cg_tolerance = cg_tolerance.min(CG_PER_GAP * relative(gap, best_lower));
            if gap < 0.99 * best_gap {
                (best_gap, best_gap_iteration) = (gap, iteration);
            } else {
                cg_tolerance /= 10.0;
            }
            cg_tolerance = cg_tolerance.clamp(CG_TIGHTEST, CG_LOOSEST);
            let stalled = iteration - best_gap_iteration >= STALL_ITERATIONS;
            if near_optimum && (near_on_the_way || stalled) {
                converged = true;
                break;
            }
            if stalled {
                stall_verdict(gap, h * w, iteration, relative(gap, best_lower))?;
                stalled_short = true;
                break;
            }
        }
        if !check {
            continue;
        }
        // Dual residual ρ||∇ᵀΔz₁ + Δz₂|| (Boyd §3.3), balanced against the primal one.
        let primal = squared.primal_sq.sqrt();
        let dual = f64::from(rho) * squared.dual_sq.sqrt();
        residuals = (primal, dual);
        if options.adaptive_rho {
            let factor = if primal > BALANCE_MU * dual {
                BALANCE_TAU
            } else if dual > BALANCE_MU * primal {
                1.0 / BALANCE_TAU
            } else {
                1.0
            };
            if factor != 1.0 {
                rho *= factor as f32;
                state.rescale_duals(1.0 / factor as f32, row_major_mut(&mut v), shape);
                if let (Update::Circular(circular), Some((rows, _))) = (&update, &mut spectra) {
                    circular.plan().rows_forward(&row_major(&v), rows);
                }
            }
        }
    }
    // The certified display (checks run on the last iteration), or with no checks the
    // box-feasible iterate, D clipped.
    let (display, objective) = match checked_display {
        Some(checked) => checked,
        None => {
            let display = clipped(&x);
            let objective = problem.objective(&display, &conv);
            (display, objective)
        }
    };
    if !objective.is_finite() {
        return Err(RenderError::Diverged {
            iteration: iterations,
            rho: f64::from(rho),
        });
    }
    Ok(SolveReport {
        display,
        objective,
        iterations,
        converged,
        stalled: stalled_short,
        gap: last_gap,
        relative_gap: relative(last_gap, best_lower),
        primal_residual: residuals.0,
        dual_residual: residuals.1,
        initial_rho,
        final_rho: f64::from(rho),
        seconds: started.elapsed().as_secs_f64(),
        objective_history: history,
    })
}

/// A gap relative to the lower bound on the optimum: 0 for no gap, ∞ (or no check yet)
/// where the bound is not positive.
fn relative(gap: f64, lower_bound: f64) -> f64 {
    if gap == 0.0 {
        0.0
    } else if lower_bound > 0.0 {
        gap / lower_bound
    } else {
        f64::INFINITY
    }
}

/// A stall short of the tolerance: an output only if the display is certified within a
/// grey level (squared, per pixel) of the optimum, else [`RenderError::Stalled`].
pub(super) fn stall_verdict(
    gap: f64,
    pixels: usize,
    iterations: usize,
    relative_gap: f64,
) -> Result<(), RenderError> {
    if gap <= GREY_LEVEL_SQ * pixels as f64 {
        Ok(())
    } else {
        Err(RenderError::Stalled {
            iterations,
            relative_gap,
        })
    }
}

/// `x` with each plateau made exactly flat: pixels joined by differences that the TV
/// split set to zero (`z₁ = 0`) take their plateau's mean. Where ψ is large, f32 rounding
/// leaves ulp-sized steps on the plateaus of the optimum, and `ψ·TV` of those steps alone
/// can exceed the tolerance (ψ = 100 on 200 pixels: about 1e-3 of the objective).
fn flatten_plateaus(x: &Plane, (z1x, z1y): (&[f32], &[f32]), shape: Shape) -> Plane {
    let Shape { h, w, circular } = shape;
    let mut parent: Vec<usize> = (0..h * w).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut join = |a: usize, b: usize| {
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        if ra != rb {
            parent[ra.max(rb)] = ra.min(rb);
        }
    };
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let right = (c + 1 < w || circular).then(|| r * w + (c + 1) % w);
            let down = (r + 1 < h || circular).then(|| ((r + 1) % h) * w + c);
            if let Some(j) = right.filter(|_| z1x[i] == 0.0) {
                join(i, j);
            }
            if let Some(j) = down.filter(|_| z1y[i] == 0.0) {
                join(i, j);
            }
        }
    }
    let pixels = row_major(x);
    let mut sums = vec![(0.0f64, 0usize); h * w];
    for i in 0..h * w {
        let r = root(&mut parent, i);
        sums[r].0 += f64::from(pixels[i]);
        sums[r].1 += 1;
    }
    let flat = (0..h * w)
        .map(|i| {
            let (sum, count) = sums[root(&mut parent, i)];
            ((sum / count as f64) as f32).clamp(0.0, 1.0)
        })
        .collect();
    super::plane::from_row_major(h, w, flat)
}

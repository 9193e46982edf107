//! ADMM for `min Σ((k ∗ D) − I)² + ψ·TV(D)` subject to `0 ≤ D ≤ 1`.
//!
//! Splitting (scaled form): `z₁ = ∇D` (TV: soft threshold, or per-pixel group shrink for
//! isotropic TV), `z₂ = D` (the box: clip). The D-update solves
//! `(2KᵀK + ρ∇ᵀ∇ + ρI) D = 2KᵀI + ρ∇ᵀ(z₁ − u₁) + ρ(z₂ − u₂)`: diagonal under the FFT for
//! circular boundaries; for replicate boundaries, conjugate gradients preconditioned by
//! the circular solve. Stops when the primal and dual residuals fall below their
//! tolerances (Boyd et al. 2011, §3.3) or at the iteration cap. Options: warm start from
//! a given image, residual-balancing ρ, over-relaxation.

use std::time::Instant;

use rustfft::num_complex::Complex;

use super::conv::{Boundary, Convolver, transfer_function};
use super::objective::Problem;
use super::plane::Plane;
use super::tikhonov::gradient_symbol;
use super::tv::{TvKind, gradient, gradient_adjoint};
use crate::fft::RealFft2;

#[derive(Debug, Clone, PartialEq)]
pub struct AdmmOptions {
    pub rho: f64,
    pub max_iterations: usize,
    /// Absolute and relative tolerances of the residual stopping rule.
    pub eps_abs: f64,
    pub eps_rel: f64,
    /// Residual balancing: change ρ by `tau` when one residual exceeds `mu` times the other.
    pub adaptive_rho: bool,
    /// Over-relaxation α in [1, 1.9]; 1 is plain ADMM.
    pub relaxation: f64,
    /// Record the objective at every iteration (costs one convolution each).
    pub record_objective: bool,
}

impl Default for AdmmOptions {
    fn default() -> Self {
        AdmmOptions {
            rho: 1.0,
            max_iterations: 100,
            eps_abs: 1e-5,
            eps_rel: 1e-4,
            adaptive_rho: false,
            relaxation: 1.0,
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
    pub converged: bool,
    pub primal_residual: f64,
    pub dual_residual: f64,
    pub final_rho: f64,
    pub seconds: f64,
    pub objective_history: Vec<f64>,
}

const BALANCE_MU: f64 = 10.0;
const BALANCE_TAU: f64 = 2.0;
const BALANCE_EVERY: usize = 5;

/// The D-update, planned once per problem.
enum Update {
    Circular {
        plan: RealFft2<f32>,
        /// 2·conj(K)·FFT(I).
        data_rhs: Vec<Complex<f32>>,
        k2: Vec<f32>,
        g2: Vec<f32>,
    },
    Replicate {
        conv: Convolver,
        /// 2·Kᵀ I.
        data_rhs: Plane,
        /// The circular solve used as preconditioner.
        preconditioner: Box<Update>,
    },
}

impl Update {
    fn circular(problem: &Problem) -> Update {
        let plan = RealFft2::<f32>::new(problem.target.h, problem.target.w);
        let otf = transfer_function(&plan, &problem.filter);
        let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
        plan.forward(&problem.target.data, &mut spectrum);
        let data_rhs = spectrum
            .iter()
            .zip(&otf)
            .map(|(s, k)| k.conj() * *s * 2.0)
            .collect();
        let k2 = otf.iter().map(|k| k.norm_sqr()).collect();
        let g2 = gradient_symbol(&plan);
        Update::Circular {
            plan,
            data_rhs,
            k2,
            g2,
        }
    }

    fn new(problem: &Problem) -> Update {
        match problem.boundary {
            Boundary::Circular => Update::circular(problem),
            Boundary::Replicate => {
                let conv = problem.convolver();
                let mut data_rhs = conv.adjoint(&problem.target);
                data_rhs.data.iter_mut().for_each(|v| *v *= 2.0);
                Update::Replicate {
                    conv,
                    data_rhs,
                    preconditioner: Box::new(Update::circular(problem)),
                }
            }
        }
    }

    /// Solves `(2KᵀK + ρ∇ᵀ∇ + ρ) x = data_rhs + ρ·v`, starting from `x` (replicate).
    fn solve(&self, v: &Plane, rho: f32, x: &mut Plane) {
        match self {
            Update::Circular {
                plan,
                data_rhs,
                k2,
                g2,
            } => {
                let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
                plan.forward(&v.data, &mut spectrum);
                for i in 0..spectrum.len() {
                    spectrum[i] =
                        (data_rhs[i] + spectrum[i] * rho) / (2.0 * k2[i] + rho * g2[i] + rho);
                }
                plan.inverse(&mut spectrum, &mut x.data);
                let scale = 1.0 / (plan.h * plan.w) as f32;
                x.data.iter_mut().for_each(|d| *d *= scale);
            }
            Update::Replicate {
                conv,
                data_rhs,
                preconditioner,
            } => {
                let b: Vec<f32> = data_rhs
                    .data
                    .iter()
                    .zip(&v.data)
                    .map(|(d, v)| d + rho * v)
                    .collect();
                conjugate_gradients(conv, preconditioner, rho, &b, x);
            }
        }
    }
}

/// `A x = (2KᵀK + ρ∇ᵀ∇ + ρ) x` with replicate boundaries.
fn apply_normal(conv: &Convolver, rho: f32, x: &Plane) -> Vec<f32> {
    let ktk = conv.adjoint(&conv.apply(x));
    let (dx, dy) = gradient(x, Boundary::Replicate);
    let gtg = gradient_adjoint(&dx, &dy, x.h, x.w, Boundary::Replicate);
    ktk.data
        .iter()
        .zip(&gtg.data)
        .zip(&x.data)
        .map(|((a, g), x)| 2.0 * a + rho * g + rho * x)
        .collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

/// Preconditioned CG, a few iterations from the previous D (warm), to relative 1e-4.
fn conjugate_gradients(
    conv: &Convolver,
    preconditioner: &Update,
    rho: f32,
    b: &[f32],
    x: &mut Plane,
) {
    const MAX_STEPS: usize = 25;
    let (h, w) = (x.h, x.w);
    let zero = Plane::filled(h, w, 0.0);
    let precondition = |r: &[f32]| -> Plane {
        // M⁻¹ r: the circular system with rhs r (its data term removed).
        let mut out = zero.clone();
        if let Update::Circular { plan, k2, g2, .. } = preconditioner {
            let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
            plan.forward(r, &mut spectrum);
            for i in 0..spectrum.len() {
                spectrum[i] /= 2.0 * k2[i] + rho * g2[i] + rho;
            }
            plan.inverse(&mut spectrum, &mut out.data);
            let scale = 1.0 / (plan.h * plan.w) as f32;
            out.data.iter_mut().for_each(|d| *d *= scale);
        }
        out
    };
    let ax = apply_normal(conv, rho, x);
    let mut r: Vec<f32> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    let b_norm = dot(b, b).sqrt().max(1e-30);
    let mut z = precondition(&r);
    let mut p = z.clone();
    let mut rz = dot(&r, &z.data);
    for _ in 0..MAX_STEPS {
        if dot(&r, &r).sqrt() < 1e-4 * b_norm {
            break;
        }
        let ap = apply_normal(conv, rho, &p);
        let alpha = (rz / dot(&p.data, &ap)) as f32;
        for i in 0..x.data.len() {
            x.data[i] += alpha * p.data[i];
            r[i] -= alpha * ap[i];
        }
        z = precondition(&r);
        let rz_new = dot(&r, &z.data);
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        for i in 0..p.data.len() {
            p.data[i] = z.data[i] + beta * p.data[i];
        }
    }
}

fn norm(values: &[f32]) -> f64 {
    dot(values, values).sqrt()
}

/// Solves one channel. `start` is the warm start (e.g. Tikhonov), else the clipped target.
pub fn admm(problem: &Problem, options: &AdmmOptions, start: Option<&Plane>) -> SolveReport {
    let started = Instant::now();
    let (h, w) = (problem.target.h, problem.target.w);
    let n = h * w;
    let update = Update::new(problem);
    let conv = problem.convolver();
    let mut x = start.cloned().unwrap_or_else(|| problem.target.clipped());
    let (mut z1x, mut z1y) = gradient(&x, problem.boundary);
    let mut z2 = x.clone();
    let mut u1x = vec![0.0f32; n];
    let mut u1y = vec![0.0f32; n];
    let mut u2 = vec![0.0f32; n];
    let mut rho = options.rho as f32;
    let alpha = options.relaxation as f32;
    let threshold = |rho: f32| (problem.psi as f32) / rho;
    let mut history = Vec::new();
    let mut report_residuals = (f64::INFINITY, f64::INFINITY);
    let mut converged = false;
    let mut iterations = 0;
    for iteration in 1..=options.max_iterations {
        iterations = iteration;
        // D-update.
        let vx: Vec<f32> = z1x.iter().zip(&u1x).map(|(z, u)| z - u).collect();
        let vy: Vec<f32> = z1y.iter().zip(&u1y).map(|(z, u)| z - u).collect();
        let mut v = gradient_adjoint(&vx, &vy, h, w, problem.boundary);
        for i in 0..n {
            v.data[i] += z2.data[i] - u2[i];
        }
        update.solve(&v, rho, &mut x);
        // z-updates on the relaxed point.
        let (gx, gy) = gradient(&x, problem.boundary);
        let (old_z1x, old_z1y, old_z2) = (z1x.clone(), z1y.clone(), z2.data.clone());
        let t = threshold(rho);
        for i in 0..n {
            let ax = alpha * gx[i] + (1.0 - alpha) * old_z1x[i];
            let ay = alpha * gy[i] + (1.0 - alpha) * old_z1y[i];
            let (px, py) = (ax + u1x[i], ay + u1y[i]);
            let (sx, sy) = match problem.tv {
                TvKind::Anisotropic => (soft(px, t), soft(py, t)),
                TvKind::Isotropic => {
                    let m = (px * px + py * py).sqrt();
                    let k = if m > t { 1.0 - t / m } else { 0.0 };
                    (k * px, k * py)
                }
            };
            z1x[i] = sx;
            z1y[i] = sy;
            u1x[i] += ax - sx;
            u1y[i] += ay - sy;
            let a2 = alpha * x.data[i] + (1.0 - alpha) * old_z2[i];
            z2.data[i] = (a2 + u2[i]).clamp(0.0, 1.0);
            u2[i] += a2 - z2.data[i];
        }
        // Residuals (Boyd §3.3): primal ||(∇x − z₁, x − z₂)||, dual ρ||∇ᵀΔz₁ + Δz₂||.
        let mut primal = 0.0f64;
        for i in 0..n {
            primal += f64::from(gx[i] - z1x[i]).powi(2)
                + f64::from(gy[i] - z1y[i]).powi(2)
                + f64::from(x.data[i] - z2.data[i]).powi(2);
        }
        let dzx: Vec<f32> = z1x.iter().zip(&old_z1x).map(|(a, b)| a - b).collect();
        let dzy: Vec<f32> = z1y.iter().zip(&old_z1y).map(|(a, b)| a - b).collect();
        let mut dual_vec = gradient_adjoint(&dzx, &dzy, h, w, problem.boundary);
        for i in 0..n {
            dual_vec.data[i] += z2.data[i] - old_z2[i];
        }
        let primal = primal.sqrt();
        let dual = f64::from(rho) * norm(&dual_vec.data);
        let ax_norm = (norm(&gx).powi(2) + norm(&gy).powi(2) + norm(&x.data).powi(2)).sqrt();
        let z_norm = (norm(&z1x).powi(2) + norm(&z1y).powi(2) + norm(&z2.data).powi(2)).sqrt();
        let u_back = gradient_adjoint(&u1x, &u1y, h, w, problem.boundary);
        let u_norm = u_back
            .data
            .iter()
            .zip(&u2)
            .map(|(a, b)| f64::from(a + b).powi(2))
            .sum::<f64>()
            .sqrt()
            * f64::from(rho);
        let eps_primal =
            (3.0 * n as f64).sqrt() * options.eps_abs + options.eps_rel * ax_norm.max(z_norm);
        let eps_dual = (n as f64).sqrt() * options.eps_abs + options.eps_rel * u_norm;
        report_residuals = (primal, dual);
        if options.record_objective {
            history.push(problem.objective(&x.clipped(), &conv));
        }
        if primal < eps_primal && dual < eps_dual {
            converged = true;
            break;
        }
        if options.adaptive_rho && iteration % BALANCE_EVERY == 0 {
            let factor = if primal > BALANCE_MU * dual {
                BALANCE_TAU
            } else if dual > BALANCE_MU * primal {
                1.0 / BALANCE_TAU
            } else {
                1.0
            };
            if factor != 1.0 {
                rho *= factor as f32;
                // Scaled duals u = y/ρ change inversely with ρ.
                let inv = 1.0 / factor as f32;
                u1x.iter_mut()
                    .chain(u1y.iter_mut())
                    .chain(u2.iter_mut())
                    .for_each(|u| *u *= inv);
            }
        }
    }
    // The box-feasible iterate: D clipped (at convergence D = z₂).
    let display = x.clipped();
    let objective = problem.objective(&display, &conv);
    SolveReport {
        display,
        objective,
        iterations,
        converged,
        primal_residual: report_residuals.0,
        dual_residual: report_residuals.1,
        final_rho: f64::from(rho),
        seconds: started.elapsed().as_secs_f64(),
        objective_history: history,
    }
}

fn soft(v: f32, t: f32) -> f32 {
    if v > t {
        v - t
    } else if v < -t {
        v + t
    } else {
        0.0
    }
}

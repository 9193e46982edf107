//! ADMM's D-update `(2KᵀK + ρ∇ᵀ∇ + ρI) D = rhs`, planned once per problem: diagonal under
//! the FFT for circular boundaries; for replicate boundaries, conjugate gradients
//! preconditioned by the circular solve.

use std::sync::{Arc, Mutex, PoisonError};

use rustfft::num_complex::Complex;

use super::conv::{Boundary, Convolver, transfer_function};
use super::objective::Problem;
use super::plane::{Plane, row_major, row_major_mut};
use super::tikhonov::gradient_symbol;
use super::tv::{gradient, gradient_adjoint};
use crate::base::fft::RealFft2;

/// The D-update, planned once per problem.
pub(super) enum Update {
    Circular(CircularUpdate),
    Replicate(ReplicateUpdate),
}

/// The D-update with circular boundaries, run on spectra: ADMM keeps its right-hand side
/// as the row stage's output and takes x band by band from the column stage's.
pub(super) struct CircularUpdate {
    system: CircularSystem,
    /// 2·conj(K)·FFT(I).
    data_rhs: Vec<Complex<f32>>,
}

/// The D-update with replicate boundaries: conjugate gradients in space.
pub(super) struct ReplicateUpdate {
    conv: Convolver,
    /// 2·Kᵀ I.
    data_rhs: Plane,
    /// The circular solve used as preconditioner.
    preconditioner: CircularSystem,
}

/// `(2KᵀK + ρ∇ᵀ∇ + ρ)` with circular boundaries: diagonal under the FFT. Its inverse
/// symbol (with the FFT's `1/(h·w)` folded in) is kept for the ρ it was last used at —
/// ρ changes only when the residuals are rebalanced.
pub(super) struct CircularSystem {
    plan: Arc<RealFft2<f32>>,
    k2: Vec<f32>,
    g2: Vec<f32>,
    inverse: Mutex<(f32, Vec<f32>)>,
}

impl CircularSystem {
    fn new(problem: &Problem) -> (CircularSystem, Vec<Complex<f32>>) {
        let (h, w) = problem.target.dim();
        let plan = RealFft2::planned(h, w);
        let otf = transfer_function(&plan, &problem.filter);
        let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
        plan.forward(&row_major(&problem.target), &mut spectrum);
        let data_rhs = spectrum
            .iter()
            .zip(otf.iter())
            .map(|(s, k)| k.conj() * *s * 2.0)
            .collect();
        let k2 = otf.iter().map(|k| k.norm_sqr()).collect();
        let g2 = gradient_symbol(&plan);
        let system = CircularSystem {
            plan,
            k2,
            g2,
            inverse: Mutex::new((f32::NAN, Vec::new())),
        };
        (system, data_rhs)
    }

    /// `x = A⁻¹ v` (the preconditioner of conjugate gradients).
    fn solve(&self, v: &[f32], rho: f32, x: &mut [f32]) {
        self.diagonal(None, 1.0, rho, |f| self.plan.filter(v, x, f));
    }

    /// Runs `stage` with `A⁻¹ (data_rhs + v_scale·_)` on spectrum columns (the inverse
    /// symbol recomputed when ρ changed).
    fn diagonal(
        &self,
        data_rhs: Option<&[Complex<f32>]>,
        v_scale: f32,
        rho: f32,
        stage: impl FnOnce(&(dyn Fn(usize, &mut [Complex<f32>]) + Sync)),
    ) {
        let mut inverse = self.inverse.lock().unwrap_or_else(PoisonError::into_inner);
        if inverse.0 != rho {
            let scale = 1.0 / (self.plan.h * self.plan.w) as f32;
            inverse.1 = self
                .k2
                .iter()
                .zip(&self.g2)
                .map(|(k2, g2)| scale / (2.0 * k2 + rho * g2 + rho))
                .collect();
            inverse.0 = rho;
        }
        let inverse = &inverse.1;
        let h = self.plan.h;
        stage(&|kx: usize, column: &mut [Complex<f32>]| {
            let at = kx * h..(kx + 1) * h;
            let inverse = &inverse[at.clone()];
            match data_rhs {
                Some(data) => column
                    .iter_mut()
                    .zip(&data[at])
                    .zip(inverse)
                    .for_each(|((s, d), inv)| *s = (*d + *s * v_scale) * *inv),
                None => column
                    .iter_mut()
                    .zip(inverse)
                    .for_each(|(s, inv)| *s *= *inv * v_scale),
            }
        });
    }

    /// `max|K̂|²` on the FFT grid.
    fn kernel_gain_sq(&self) -> f64 {
        self.k2.iter().fold(0.0f32, |m, v| m.max(*v)).into()
    }
}

impl CircularUpdate {
    pub(super) fn plan(&self) -> &RealFft2<f32> {
        &self.system.plan
    }

    /// From `rows`, the forward row stage of `v`, the column stage of
    /// `x = A⁻¹ (data_rhs + ρ·v)` into `columns`: [`RealFft2::inverse_rows`] finishes x.
    pub(super) fn solve_columns(
        &self,
        rows: &[Complex<f32>],
        rho: f32,
        columns: &mut [Complex<f32>],
    ) {
        let plan = &self.system.plan;
        self.system.diagonal(Some(&self.data_rhs), rho, rho, |f| {
            plan.columns(rows, columns, f)
        });
    }
}

impl ReplicateUpdate {
    /// Solves `(2KᵀK + ρ∇ᵀ∇ + ρ) x = data_rhs + ρ·v`, starting from `x`.
    /// `cg_tolerance`: the relative residual the solve stops at.
    pub(super) fn solve(&self, v: &Plane, rho: f32, cg_tolerance: f64, x: &mut Plane) {
        let b: Vec<f32> = row_major(&self.data_rhs)
            .iter()
            .zip(row_major(v).iter())
            .map(|(d, v)| d + rho * v)
            .collect();
        conjugate_gradients(&self.conv, &self.preconditioner, rho, cg_tolerance, &b, x);
    }
}

impl Update {
    /// `max|K̂|²` on the grid of the circular solve.
    pub(super) fn kernel_gain_sq(&self) -> f64 {
        match self {
            Update::Circular(update) => update.system.kernel_gain_sq(),
            Update::Replicate(update) => update.preconditioner.kernel_gain_sq(),
        }
    }

    pub(super) fn new(problem: &Problem) -> Update {
        let (system, data_rhs) = CircularSystem::new(problem);
        match problem.boundary {
            Boundary::Circular => Update::Circular(CircularUpdate { system, data_rhs }),
            Boundary::Replicate => {
                let conv = problem.convolver();
                let mut data_rhs = conv.adjoint(&problem.target);
                data_rhs *= 2.0;
                Update::Replicate(ReplicateUpdate {
                    conv,
                    data_rhs,
                    preconditioner: system,
                })
            }
        }
    }
}

/// `A x = (2KᵀK + ρ∇ᵀ∇ + ρ) x` with replicate boundaries.
fn apply_normal(conv: &Convolver, rho: f32, x: &Plane) -> Vec<f32> {
    let ktk = conv.adjoint(&conv.apply(x));
    let (dx, dy) = gradient(x, Boundary::Replicate);
    let gtg = gradient_adjoint(&dx, &dy, x.nrows(), x.ncols(), Boundary::Replicate);
    // Slices, not array iterators: the zip vectorises.
    row_major(&ktk)
        .iter()
        .zip(row_major(&gtg).iter())
        .zip(row_major(x).iter())
        .map(|((a, g), x)| 2.0 * a + rho * g + rho * x)
        .collect()
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum()
}

/// Preconditioned CG from the previous D (warm), to relative `tolerance`.
fn conjugate_gradients(
    conv: &Convolver,
    preconditioner: &CircularSystem,
    rho: f32,
    tolerance: f64,
    b: &[f32],
    x: &mut Plane,
) {
    const MAX_STEPS: usize = 50;
    let dim = x.dim();
    let precondition = |r: &[f32]| -> Plane {
        // M⁻¹ r: the circular system with rhs r (its data term removed).
        let mut out = Plane::zeros(dim);
        preconditioner.solve(r, rho, row_major_mut(&mut out));
        out
    };
    let ax = apply_normal(conv, rho, x);
    let mut r: Vec<f32> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
    let b_norm = dot(b, b).sqrt().max(1e-30);
    let mut z = precondition(&r);
    let mut p = z.clone();
    let mut rz = dot(&r, &row_major(&z));
    for _ in 0..MAX_STEPS {
        if dot(&r, &r).sqrt() < tolerance * b_norm {
            break;
        }
        let ap = apply_normal(conv, rho, &p);
        let curvature = dot(&row_major(&p), &ap);
        // The system is positive definite; a zero or negative curvature means the
        // residual has vanished to rounding, and dividing by it would give NaN.
        if !(curvature > 1e-30 && rz > 1e-30) {
            break;
        }
        let alpha = (rz / curvature) as f32;
        x.scaled_add(alpha, &p);
        for (r, ap) in r.iter_mut().zip(&ap) {
            *r -= alpha * ap;
        }
        z = precondition(&r);
        let rz_new = dot(&r, &row_major(&z));
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        p.zip_mut_with(&z, |p, z| *p = z + beta * *p);
    }
}

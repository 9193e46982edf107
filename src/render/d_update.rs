//! ADMM's D-update `(2KᵀK + ρ∇ᵀ∇ + ρI) D = rhs`, planned once per problem: diagonal under
//! the FFT for circular boundaries; for replicate boundaries, conjugate gradients
//! preconditioned by the circular solve.

use std::sync::{Arc, Mutex, PoisonError};

use rayon::prelude::*;
use rustfft::num_complex::Complex;

use super::conv::{Boundary, Convolver, GridScratch, transfer_function};
use super::objective::Problem;
use super::plane::{Plane, row_major, row_major_mut};
use super::tikhonov::gradient_symbol;
use super::tv::{NormalRows, Shape, normal_row, sum_in_lanes};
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
    /// Conjugate gradients' vectors, kept from solve to solve: image-sized buffers
    /// allocated afresh every step cost more in page faults than the arithmetic.
    work: Box<Work>,
}

/// The vectors of conjugate gradients (row-major images) and the convolution's grid.
struct Work {
    b: Vec<f32>,
    r: Vec<f32>,
    z: Vec<f32>,
    p: Vec<f32>,
    ap: Vec<f32>,
    ktk: Vec<f32>,
    grid: GridScratch,
    /// `KᵀK x` of the `x` the last solve left (`solved_x`), carried along its steps in
    /// f64: the next solve starts there, and its first residual then needs no
    /// convolution. Recomputed every [`EXACT_EVERY`] solves, or when `x` is not that one.
    ktk_x: Vec<f64>,
    solved_x: Vec<f32>,
    /// Solves since `ktk_x` was last computed exactly (starting at [`EXACT_EVERY`]: the
    /// first solve computes it).
    solves_since_exact: usize,
}

/// Solves between recomputations of the carried `KᵀK x` (its rounding stays that of one
/// convolution of `x`: each step adds one of a correction).
const EXACT_EVERY: usize = 20;

impl Work {
    fn new(conv: &Convolver) -> Work {
        let image = || vec![0.0f32; conv.h * conv.w];
        Work {
            b: image(),
            r: image(),
            z: image(),
            p: image(),
            ap: image(),
            ktk: image(),
            grid: conv.grid_scratch(),
            ktk_x: vec![0.0; conv.h * conv.w],
            solved_x: image(),
            solves_since_exact: EXACT_EVERY,
        }
    }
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
    pub(super) fn solve(&mut self, v: &Plane, rho: f32, cg_tolerance: f64, x: &mut Plane) {
        let b = &mut self.work.b;
        b.iter_mut()
            .zip(row_major(&self.data_rhs).iter())
            .zip(row_major(v).iter())
            .for_each(|((b, d), v)| *b = d + rho * v);
        let system = System {
            conv: &self.conv,
            preconditioner: &self.preconditioner,
            rho,
        };
        system.conjugate_gradients(cg_tolerance, &mut self.work, row_major_mut(x));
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
                let work = Box::new(Work::new(&conv));
                Update::Replicate(ReplicateUpdate {
                    conv,
                    data_rhs,
                    preconditioner: system,
                    work,
                })
            }
        }
    }
}

/// `A = 2KᵀK + ρ∇ᵀ∇ + ρ` with replicate boundaries and its preconditioner.
struct System<'a> {
    conv: &'a Convolver,
    preconditioner: &'a CircularSystem,
    rho: f32,
}

impl System<'_> {
    /// `out = A x`, and `KᵀK x` in `ktk`; `grid` is scratch.
    fn apply(&self, x: &[f32], ktk: &mut [f32], grid: &mut GridScratch, out: &mut [f32]) {
        self.conv.normal_into(x, grid, ktk);
        self.apply_given(x, ktk, out);
    }

    /// `out = A x` from `ktk = KᵀK x`.
    fn apply_given(&self, x: &[f32], ktk: &[f32], out: &mut [f32]) {
        let (rho, w) = (self.rho, self.conv.w);
        let shape = Shape::new(self.conv.h, w, Boundary::Replicate);
        out.par_chunks_mut(w)
            .zip(ktk.par_chunks(w))
            .enumerate()
            .for_each_init(
                || NormalRows::new(w),
                |rows, (r, (out, ktk))| {
                    normal_row(out, x, shape, r, rows);
                    let x = &x[r * w..(r + 1) * w];
                    for ((o, a), x) in out.iter_mut().zip(ktk).zip(x) {
                        *o = 2.0 * a + rho * *o + rho * x;
                    }
                },
            );
    }

    /// Preconditioned CG from the previous D (warm) in `x`, to relative `tolerance` of
    /// `work.b`.
    fn conjugate_gradients(&self, tolerance: f64, work: &mut Work, x: &mut [f32]) {
        const MAX_STEPS: usize = 50;
        let Work {
            b,
            r,
            z,
            p,
            ap,
            ktk,
            grid,
            ktk_x,
            solved_x,
            solves_since_exact,
        } = work;
        if *solves_since_exact < EXACT_EVERY && solved_x[..] == x[..] {
            *solves_since_exact += 1;
            ktk.par_iter_mut()
                .zip(ktk_x.par_iter())
                .for_each(|(k, carried)| *k = *carried as f32);
            self.apply_given(x, ktk, ap);
        } else {
            *solves_since_exact = 1;
            self.apply(x, ktk, grid, ap);
            ktk_x
                .par_iter_mut()
                .zip(ktk.par_iter())
                .for_each(|(carried, k)| *carried = f64::from(*k));
        }
        r.iter_mut()
            .zip(b.iter())
            .zip(ap.iter())
            .for_each(|((r, b), a)| *r = b - a);
        let b_norm = dot(b, b).sqrt().max(1e-30);
        let mut rz = f64::NAN;
        for step in 0..MAX_STEPS {
            // Checked before the preconditioner, which a converged residual does not need.
            if dot(r, r).sqrt() < tolerance * b_norm {
                break;
            }
            // z = M⁻¹ r: the circular system with rhs r (its data term removed).
            self.preconditioner.solve(r, self.rho, z);
            let rz_new = dot(r, z);
            if step == 0 {
                p.copy_from_slice(z);
            } else {
                let beta = (rz_new / rz) as f32;
                p.iter_mut()
                    .zip(z.iter())
                    .for_each(|(p, z)| *p = z + beta * *p);
            }
            rz = rz_new;
            self.apply(p, ktk, grid, ap);
            let curvature = dot(p, ap);
            // The system is positive definite; a zero or negative curvature means the
            // residual has vanished to rounding, and dividing by it would give NaN.
            if !(curvature > 1e-30 && rz > 1e-30) {
                break;
            }
            let alpha = (rz / curvature) as f32;
            x.iter_mut()
                .zip(p.iter())
                .for_each(|(x, p)| *x += alpha * p);
            r.iter_mut()
                .zip(ap.iter())
                .for_each(|(r, ap)| *r -= alpha * ap);
            ktk_x
                .par_iter_mut()
                .zip(ktk.par_iter())
                .for_each(|(carried, k)| *carried += f64::from(alpha) * f64::from(*k));
        }
        solved_x.copy_from_slice(x);
    }
}

/// `a·b` in f64, in fixed chunks (run in parallel) of interleaved partial sums, added in
/// order: the value does not depend on the threads, and the sums vectorise.
fn dot(a: &[f32], b: &[f32]) -> f64 {
    const CHUNK: usize = 1 << 16;
    let chunks: Vec<f64> = a
        .par_chunks(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .map(|(a, b)| sum_in_lanes(a.len(), |i| f64::from(a[i]) * f64::from(b[i])))
        .collect();
    chunks.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::hard_cases::{asymmetric, texture};
    use crate::render::tv::TvKind;

    /// `‖b − A x‖ / ‖b‖`, with `A x` convolved afresh.
    fn relative_residual(update: &ReplicateUpdate, v: &Plane, rho: f32, x: &Plane) -> f64 {
        let system = System {
            conv: &update.conv,
            preconditioner: &update.preconditioner,
            rho,
        };
        let n = x.len();
        let (mut ktk, mut ax) = (vec![0.0; n], vec![0.0; n]);
        system.apply(
            &row_major(x),
            &mut ktk,
            &mut update.conv.grid_scratch(),
            &mut ax,
        );
        let b: Vec<f32> = row_major(&update.data_rhs)
            .iter()
            .zip(row_major(v).iter())
            .map(|(d, v)| d + rho * v)
            .collect();
        let r: Vec<f32> = b.iter().zip(&ax).map(|(b, a)| b - a).collect();
        (dot(&r, &r) / dot(&b, &b)).sqrt()
    }

    #[test]
    fn solves_from_the_carried_product_meet_their_tolerance_and_a_changed_x_is_noticed() {
        let (h, w) = (31, 37);
        let problem = Problem {
            target: texture(h, w, 1),
            filter: asymmetric(),
            boundary: Boundary::Replicate,
            tv: TvKind::Isotropic,
            psi: 0.01,
        };
        let Update::Replicate(mut update) = Update::new(&problem) else {
            panic!("a replicate problem has the replicate update");
        };
        let mut x = Plane::zeros((h, w));
        // More solves than between two exact products; a new right-hand side and ρ each
        // time, as ADMM gives; once, x changed between solves.
        for solve in 0..2 * EXACT_EVERY + 3 {
            let v = texture(h, w, solve as u64 + 2);
            let rho = 0.2 + 0.01 * solve as f32;
            if solve == 7 {
                x.mapv_inplace(|v| 0.5 * v + 0.1);
            }
            update.solve(&v, rho, 1e-6, &mut x);
            let residual = relative_residual(&update, &v, rho, &x);
            assert!(
                residual < 1e-5,
                "solve {solve}: relative residual {residual:e}"
            );
        }
    }
}

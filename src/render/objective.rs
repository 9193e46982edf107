//! The inverse problem `f(D) = Σ((k ∗ D) − I)² + ψ·TV(D)`, `0 ≤ D ≤ 1` (docs/design.md §7).

use rayon::prelude::*;

use super::RenderError;
use super::conv::{Boundary, Convolver, GridScratch};
use super::plane::row_major;
use super::plane::{Filter, Plane, first_non_finite};
use super::tv::{
    Shape, TvKind, adjoint_of_rows, gradient_row, row_above, sum_in_lanes, total_variation,
};

/// One channel's problem.
#[derive(Debug, Clone)]
pub struct Problem {
    pub target: Plane,
    pub filter: Filter,
    pub boundary: Boundary,
    pub tv: TvKind,
    pub psi: f64,
}

/// Refuses what no solver can use: a non-finite or empty target, a bad ψ. A function of
/// the parts, so a solver that needs no [`Problem`] checks them without building one.
pub fn validate_target(target: &Plane, psi: f64) -> Result<(), RenderError> {
    if let Some(i) = first_non_finite(target) {
        return Err(RenderError::NonFinite {
            what: "target",
            index: i,
        });
    }
    if target.is_empty() {
        return Err(RenderError::EmptyImage);
    }
    if !(psi.is_finite() && psi >= 0.0) {
        return Err(RenderError::Parameter {
            name: "psi",
            value: psi,
            need: "a finite number ≥ 0",
        });
    }
    Ok(())
}

impl Problem {
    /// Refuses what no solver can use (see [`validate_target`]; the filter was checked
    /// when it was made).
    pub fn validate(&self) -> Result<(), RenderError> {
        validate_target(&self.target, self.psi)
    }

    pub fn convolver(&self) -> Convolver {
        Convolver::new(
            self.target.nrows(),
            self.target.ncols(),
            &self.filter,
            self.boundary,
        )
    }

    /// Data term and TV term of `d`.
    pub fn terms(&self, d: &Plane, conv: &Convolver) -> (f64, f64) {
        let blurred = conv.apply(d);
        let (blurred, target) = (row_major(&blurred), row_major(&self.target));
        let w = self.target.ncols().max(1);
        // Row sums in parallel, added in row order (the value does not depend on threads).
        let rows: Vec<f64> = blurred
            .par_chunks(w)
            .zip(target.par_chunks(w))
            .map(|(a, b)| {
                let b = &b[..a.len()];
                sum_in_lanes(a.len(), |c| (f64::from(a[c]) - f64::from(b[c])).powi(2))
            })
            .collect();
        (
            rows.iter().sum(),
            total_variation(d, self.boundary, self.tv),
        )
    }

    pub fn objective(&self, d: &Plane, conv: &Convolver) -> f64 {
        let (data, tv) = self.terms(d, conv);
        data + self.psi * tv
    }

    /// The objective at `d` and a certified bound on how far it is from the optimum, given
    /// a TV dual `(px, py)` (projected onto the ψ-ball here). By convexity of the data term
    /// and `ψ·TV(D) ≥ ⟨∇D, y⟩`, `f(d) − f* ≤ [ψ·TV(d) − ⟨y, ∇d⟩] + Σᵢ (vᵢ > 0 ? vᵢ·dᵢ :
    /// |vᵢ|·(1 − dᵢ))` with `v = 2Kᵀ(Kd − I) + ∇ᵀy`; every term is non-negative, so the
    /// sum carries no cancellation. `d` must lie in the box. Works in `work`'s planes
    /// (made by [`CertificateWork::new`] for this problem's convolver).
    pub fn certificate(
        &self,
        d: &Plane,
        conv: &Convolver,
        (px, py): (&[f32], &[f32]),
        work: &mut CertificateWork,
    ) -> Certificate {
        let (h, w) = d.dim();
        let psi = self.psi as f32;
        let CertificateWork {
            yx,
            yy,
            residual,
            grad_data,
            grid,
        } = work;
        let kind = self.tv;
        yx.par_iter_mut()
            .zip(yy.par_iter_mut())
            .zip(px.par_iter().zip(py))
            .for_each(|((yx, yy), (&x, &y))| {
                (*yx, *yy) = match kind {
                    TvKind::Anisotropic => (x.clamp(-psi, psi), y.clamp(-psi, psi)),
                    TvKind::Isotropic => {
                        let m = (x * x + y * y).sqrt();
                        let s = if m > psi { psi / m } else { 1.0 };
                        (x * s, y * s)
                    }
                }
            });
        let pixels = row_major(d);
        conv.apply_into(&pixels, grid, residual);
        residual
            .par_iter_mut()
            .zip(row_major(&self.target).par_iter())
            .for_each(|(r, t)| *r -= t);
        conv.adjoint_into(residual, grid, grad_data);
        // Row by row: ∇d and ∇ᵀy in scratch rows, then the data term, TV(d), ⟨y, ∇d⟩ and
        // the box term, the rows' sums added in row order (fixed whatever the threads do).
        let shape = Shape::new(h, w, self.boundary);
        let (yx, yy, residual, grad_data) = (&yx[..], &yy[..], &residual[..], &grad_data[..]);
        let (data, tv, inner, box_gap) = (0..h)
            .into_par_iter()
            .map_init(
                || {
                    [
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                        vec![0.0f32; w],
                    ]
                },
                |[gx, gy, gty, zero], r| {
                    gradient_row(gx, gy, &pixels, shape, r);
                    let row = r * w..(r + 1) * w;
                    let (yxr, yyr) = (&yx[row.clone()], &yy[row.clone()]);
                    let up = row_above(r, shape).map(|a| &yy[a * w..(a + 1) * w]);
                    adjoint_of_rows(gty, shape, r, (yxr, yyr, zero), up);
                    let (res, gd, x) = (
                        &residual[row.clone()],
                        &grad_data[row.clone()],
                        &pixels[row],
                    );
                    let (mut data, mut tv, mut inner, mut box_gap) = (0.0, 0.0, 0.0, 0.0);
                    for c in 0..w {
                        data += f64::from(res[c]).powi(2);
                        let (gx, gy) = (f64::from(gx[c]), f64::from(gy[c]));
                        tv += match kind {
                            TvKind::Anisotropic => gx.abs() + gy.abs(),
                            TvKind::Isotropic => (gx * gx + gy * gy).sqrt(),
                        };
                        inner += f64::from(yxr[c]) * gx + f64::from(yyr[c]) * gy;
                        let v = 2.0 * f64::from(gd[c]) + f64::from(gty[c]);
                        let x = f64::from(x[c]);
                        box_gap += if v > 0.0 { v * x } else { -v * (1.0 - x) };
                    }
                    (data, tv, inner, box_gap)
                },
            )
            .collect::<Vec<_>>()
            .into_iter()
            .fold((0.0, 0.0, 0.0, 0.0), |a, b| {
                (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3)
            });
        Certificate {
            objective: data + self.psi * tv,
            gap: (self.psi * tv - inner).max(0.0) + box_gap,
        }
    }
}

/// The planes [`Problem::certificate`] works in, kept between the certificates of one
/// solve: planes made fresh each time cost their page faults and the kernel's zeroing
/// (a fifth of an ADMM command's time when they were).
pub struct CertificateWork {
    yx: Vec<f32>,
    yy: Vec<f32>,
    residual: Vec<f32>,
    grad_data: Vec<f32>,
    grid: GridScratch,
}

impl CertificateWork {
    pub fn new(conv: &Convolver) -> CertificateWork {
        let plane = || vec![0.0f32; conv.h * conv.w];
        CertificateWork {
            yx: plane(),
            yy: plane(),
            residual: plane(),
            grad_data: plane(),
            grid: conv.grid_scratch(),
        }
    }
}

/// An objective value with a certified bound on its distance to the optimum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Certificate {
    pub objective: f64,
    /// `f(d) − f* ≤ gap`.
    pub gap: f64,
}

impl Certificate {
    /// The lower bound on the optimum, `objective − gap`.
    pub fn lower_bound(&self) -> f64 {
        self.objective - self.gap
    }
}

//! The inverse problem `f(D) = Σ((k ∗ D) − I)² + ψ·TV(D)`, `0 ≤ D ≤ 1` (docs/design.md §7).

use rayon::prelude::*;

use super::RenderError;
use super::conv::{Boundary, Convolver};
use super::plane::row_major;
use super::plane::{Filter, Plane, first_non_finite};
use super::tv::{TvKind, gradient, gradient_adjoint, sum_in_lanes, total_variation};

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
    /// sum carries no cancellation. `d` must lie in the box.
    pub fn certificate(&self, d: &Plane, conv: &Convolver, px: &[f32], py: &[f32]) -> Certificate {
        let (h, w) = d.dim();
        let psi = self.psi as f32;
        let (yx, yy): (Vec<f32>, Vec<f32>) = px
            .par_iter()
            .zip(py)
            .map(|(&x, &y)| match self.tv {
                TvKind::Anisotropic => (x.clamp(-psi, psi), y.clamp(-psi, psi)),
                TvKind::Isotropic => {
                    let m = (x * x + y * y).sqrt();
                    let s = if m > psi { psi / m } else { 1.0 };
                    (x * s, y * s)
                }
            })
            .unzip();
        let mut residual = conv.apply(d);
        residual -= &self.target;
        let data: f64 = row_major(&residual)
            .par_iter()
            .map(|r| f64::from(*r).powi(2))
            .sum();
        let grad_data = conv.adjoint(&residual);
        let gty = gradient_adjoint(&yx, &yy, h, w, self.boundary);
        let (dx, dy) = gradient(d, self.boundary);
        // TV(d) and ⟨y, ∇d⟩.
        let (tv, inner) = (0..h * w)
            .into_par_iter()
            .map(|i| {
                let (gx, gy) = (f64::from(dx[i]), f64::from(dy[i]));
                let magnitude = match self.tv {
                    TvKind::Anisotropic => gx.abs() + gy.abs(),
                    TvKind::Isotropic => (gx * gx + gy * gy).sqrt(),
                };
                (magnitude, f64::from(yx[i]) * gx + f64::from(yy[i]) * gy)
            })
            .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        let box_gap: f64 = row_major(&grad_data)
            .par_iter()
            .zip(row_major(&gty).par_iter())
            .zip(row_major(d).par_iter())
            .map(|((g, t), x)| {
                let v = 2.0 * f64::from(*g) + f64::from(*t);
                let x = f64::from(*x);
                if v > 0.0 { v * x } else { -v * (1.0 - x) }
            })
            .sum();
        Certificate {
            objective: data + self.psi * tv,
            gap: (self.psi * tv - inner).max(0.0) + box_gap,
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

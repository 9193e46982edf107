//! The inverse problem `f(D) = Σ((k ∗ D) − I)² + ψ·TV(D)`, `0 ≤ D ≤ 1` (docs/design.md §7).

use super::RenderError;
use super::conv::{Boundary, Convolver};
use super::plane::{Filter, Plane};
use super::tv::{TvKind, total_variation};

/// One channel's problem.
#[derive(Debug, Clone)]
pub struct Problem {
    pub target: Plane,
    pub filter: Filter,
    pub boundary: Boundary,
    pub tv: TvKind,
    pub psi: f64,
}

impl Problem {
    /// Refuses what no solver can use: non-finite values, even-sized or empty filters.
    pub fn validate(&self) -> Result<(), RenderError> {
        if let Some(i) = self.target.first_non_finite() {
            return Err(RenderError::NonFinite {
                what: "target",
                index: i,
            });
        }
        if let Some(i) = self.filter.data.iter().position(|v| !v.is_finite()) {
            return Err(RenderError::NonFinite {
                what: "kernel",
                index: i,
            });
        }
        if self.filter.h % 2 == 0 || self.filter.w % 2 == 0 || self.filter.data.is_empty() {
            return Err(RenderError::KernelShape {
                h: self.filter.h,
                w: self.filter.w,
            });
        }
        if self.target.data.is_empty() {
            return Err(RenderError::EmptyImage);
        }
        if !(self.psi.is_finite() && self.psi >= 0.0) {
            return Err(RenderError::Parameter {
                name: "psi",
                value: self.psi,
                need: "a finite number ≥ 0",
            });
        }
        Ok(())
    }

    pub fn convolver(&self) -> Convolver {
        Convolver::new(self.target.h, self.target.w, &self.filter, self.boundary)
    }

    /// Data term and TV term of `d`.
    pub fn terms(&self, d: &Plane, conv: &Convolver) -> (f64, f64) {
        let blurred = conv.apply(d);
        let data: f64 = blurred
            .data
            .iter()
            .zip(&self.target.data)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
            .sum();
        (data, total_variation(d, self.boundary, self.tv))
    }

    pub fn objective(&self, d: &Plane, conv: &Convolver) -> f64 {
        let (data, tv) = self.terms(d, conv);
        data + self.psi * tv
    }
}

//! The inverse problem `f(D) = Σ((k ∗ D) − I)² + ψ·TV(D)`, `0 ≤ D ≤ 1` (docs/design.md §7).

use super::RenderError;
use super::conv::{Boundary, Convolver};
use super::plane::{Filter, Plane, first_non_finite};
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
    /// Refuses what no solver can use: a non-finite or empty target, a bad ψ (the filter
    /// was checked when it was made).
    pub fn validate(&self) -> Result<(), RenderError> {
        if let Some(i) = first_non_finite(&self.target) {
            return Err(RenderError::NonFinite {
                what: "target",
                index: i,
            });
        }
        if self.target.is_empty() {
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
        let data: f64 = blurred
            .iter()
            .zip(&self.target)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
            .sum();
        (data, total_variation(d, self.boundary, self.tv))
    }

    pub fn objective(&self, d: &Plane, conv: &Convolver) -> f64 {
        let (data, tv) = self.terms(d, conv);
        data + self.psi * tv
    }
}

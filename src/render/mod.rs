//! Stimulus synthesis: scenes, the forward model, inverse solvers, methods, stimulus sets.

pub mod admm;
pub mod conv;
mod d_update;
pub mod defaults;
#[cfg(any(test, feature = "oracles"))]
pub mod hard_cases;
pub mod layered;
pub mod methods;
pub mod objective;
pub mod pixels;
pub mod plane;
#[cfg(any(test, feature = "oracles"))]
pub mod reference;
pub mod report;
pub mod scene;
mod splits;
pub mod tikhonov;
pub mod tv;

#[cfg(test)]
mod solver_tests;

/// What went wrong while rendering, and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("the {what} contains a NaN or infinite value at index {index}; fix the input")]
    NonFinite { what: &'static str, index: usize },
    #[error("kernels must have odd sides (centre at (size−1)/2), got {h}×{w}")]
    KernelShape { h: usize, w: usize },
    #[error("the image is empty")]
    EmptyImage,
    #[error("{name} = {value} is not allowed: it must be {need}")]
    Parameter {
        name: &'static str,
        value: f64,
        need: &'static str,
    },
    #[error(
        "the solver diverged (a non-finite image at iteration {iteration}, ρ = {rho:e}); \
         leave ρ to its default scaling or give a smaller one"
    )]
    Diverged { iteration: usize, rho: f64 },
    #[error(
        "the solver stalled after {iterations} iterations: its certified gap ({relative_gap:.2e} \
         of the optimum, more than a grey level) stopped shrinking; loosen the tolerance or \
         check the kernel and target"
    )]
    Stalled {
        iterations: usize,
        relative_gap: f64,
    },
    #[error(transparent)]
    Optics(#[from] crate::optics::OpticsError),
}

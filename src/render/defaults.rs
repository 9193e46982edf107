//! The solvers' defaults and ranges, one set for every caller: the command line
//! (`accom solve`, `accom render`), stimulus-set specs and the stimulus report.

/// Solver defaults, chosen by measurement (see docs/stimulus-solver.md).
pub const DEFAULT_PSI: f64 = 1e-3;
/// The certified relative gap at which ADMM stops (`AdmmOptions::tolerance`).
pub const DEFAULT_TOLERANCE: f64 = 1e-3;
pub const DEFAULT_ITERATIONS: usize = 100;
/// How images continue past their edges unless told: they wrap (the study's textures are
/// periodic, and the FFT solves need no padding).
pub const DEFAULT_BOUNDARY: crate::render::conv::Boundary = crate::render::conv::Boundary::Circular;
/// The paper's ADMM parameters for scenes with depth (Cholewiak et al. 2017 §4.4), kept
/// by name (`parameters = "paper-3d"`) beside the measured defaults: our measurements put
/// ψ = 1 at a higher retinal error (docs/stimulus-solver.md), the paper chose it.
pub const PAPER_3D_PSI: f64 = 1.0;
pub const PAPER_3D_RHO: f64 = 1e-3;
/// Ranges of the solver's parameters, for specs and the command line alike: beyond them
/// the f32 arithmetic overflows (ρ = 1e100 gives NaN) or the work never ends.
pub const PSI_RANGE: (f64, f64) = (0.0, 1e4);
pub const RHO_RANGE: (f64, f64) = (1e-6, 1e6);
pub const MAX_ITERATIONS: usize = 1_000_000;
pub const DEFAULT_RELAXATION: f64 = 1.6;
/// Tolerances a caller may ask for: below 1e-7 f32 rounding decides, above 0.5 it is no
/// solve.
pub const TOLERANCE_RANGE: (f64, f64) = (1e-7, 0.5);

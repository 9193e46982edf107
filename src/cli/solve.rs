//! `accom solve`: the inverse problem of docs/design.md §7 on `.npy` arrays; prints the
//! objective. A target of C planes (H×W×C, e.g. RGB) takes C kernels, one per plane in
//! order, and is solved plane by plane in parallel into an H×W×C display image.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use rayon::prelude::*;

use accom::base::fft::RealFft2;
use accom::base::npy::{
    NpyError, NpyPlanes, read_npy, read_npy_planes, read_npy_size, write_npy_planes,
};
use accom::render::admm::admm;
use accom::render::conv::{fft_grid, transfer_function};
use accom::render::objective::Problem;
use accom::render::plane::{Filter, Plane, first_non_finite};
use accom::render::tikhonov::{Prior, tikhonov};

use super::{BoundaryArg, CliError, SolverParams};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SolveMethod {
    Admm,
    Tikhonov,
}

#[derive(Debug, Args)]
pub(super) struct SolveArgs {
    /// Target retinal image: 1-D, 2-D, or H×W×C planes (e.g. R, G, B).
    #[arg(long)]
    target: PathBuf,
    /// Kernel with odd sides, centred at (size−1)/2; give it once per plane of an H×W×C
    /// target, in the planes' order (R, G, B).
    #[arg(long, required = true)]
    kernel: Vec<PathBuf>,
    #[command(flatten)]
    solver_params: SolverParams,
    /// admm (box-constrained TV, iterative) or tikhonov (closed form with a gradient prior, then clipped).
    #[arg(long, value_enum, default_value_t = SolveMethod::Admm)]
    method: SolveMethod,
    /// How the image continues past its edges: circular (wraps) or replicate (edge pixels repeat).
    #[arg(long, value_enum, default_value_t = BoundaryArg::default_value())]
    boundary: BoundaryArg,
    /// Where to write the display image (.npy, float64, the target's shape).
    #[arg(long)]
    out: PathBuf,
}

/// One plane's display image, its problem and how it was found.
struct Solved {
    display: Plane,
    problem: Problem,
    summary: String,
}

impl Solved {
    /// The objective at the display image, and the summary with its two terms.
    fn objective(&self) -> (f64, String) {
        let (data, tv) = self.problem.terms(&self.display, &self.problem.convolver());
        let summary = format!("{}; data term {data:.9}, TV {tv:.9}", self.summary);
        (data + self.problem.psi * tv, summary)
    }
}

fn kernel(path: &Path) -> Result<Filter, CliError> {
    let kernel = read_npy(path).map_err(|e| CliError::bad_input(e.to_string()))?;
    Filter::new(kernel.values).map_err(|e| CliError::bad_input(format!("{}: {e}", path.display())))
}

fn solve_plane(args: &SolveArgs, target: Plane, filter: Filter) -> Result<Solved, CliError> {
    let problem = Problem {
        target,
        filter,
        boundary: args.boundary.into(),
        tv: args.solver_params.tv.into(),
        psi: args.solver_params.psi,
    };
    problem
        .validate()
        .map_err(|e| CliError::bad_input(e.to_string()))?;
    let (display, summary) = match args.method {
        SolveMethod::Tikhonov => {
            let d = tikhonov(
                &problem.target,
                &problem.filter,
                problem.boundary,
                Prior::Gradient,
                args.solver_params.psi,
            );
            (d, "tikhonov (gradient prior), clipped".to_string())
        }
        SolveMethod::Admm => {
            let r = admm(&problem, &args.solver_params.admm_options(), None)
                .map_err(|e| CliError::failed(format!("{e}; nothing was written")))?;
            let summary = format!(
                "admm: {} iterations ({}), certified gap {:.3e} ({:.2e} of the optimum), \
                 ρ {:.3e} → {:.3e}, {:.3} s",
                r.iterations,
                if r.converged {
                    "converged"
                } else if r.stalled {
                    "not converged: the gap stopped closing, below a grey level"
                } else {
                    "iteration cap, not converged"
                },
                r.gap,
                r.relative_gap,
                r.initial_rho,
                r.final_rho,
                r.seconds
            );
            (r.display, summary)
        }
    };
    // Never written as a result: a display image that is not finite everywhere.
    if let Some(index) = first_non_finite(&display) {
        let (row, column) = (index / display.ncols(), index % display.ncols());
        let value = display[[row, column]];
        return Err(CliError::failed(format!(
            "the solver diverged (pixel at row {row}, column {column} is {value}); {summary}. \
             Nothing was written; try a smaller --rho or leave ρ to its default"
        )));
    }
    Ok(Solved {
        display,
        problem,
        summary,
    })
}

pub(super) fn run(args: SolveArgs) -> Result<(), CliError> {
    let bad = |e: NpyError| CliError::bad_input(e.to_string());
    let size = read_npy_size(&args.target).map_err(bad)?;
    if args.kernel.len() != size.planes {
        return Err(CliError::bad_input(format!(
            "{} has {} plane{} but --kernel was given {} time{}; give one kernel per plane, \
             in the planes' order",
            args.target.display(),
            size.planes,
            if size.planes == 1 { "" } else { "s" },
            args.kernel.len(),
            if args.kernel.len() == 1 { "" } else { "s" },
        )));
    }
    let filters = args
        .kernel
        .iter()
        .map(|path| kernel(path))
        .collect::<Result<Vec<_>, _>>()?;
    // The FFT plans and the kernels' transfer functions (shared, computed once) are made
    // while the target is read; the target goes straight into the solver's f32 planes.
    let (target, ()) = rayon::join(
        || read_npy_planes::<f32>(&args.target),
        || {
            filters.par_iter().for_each(|filter| {
                let (grid_h, grid_w, _, _) = fft_grid(size.h, size.w, filter, args.boundary.into());
                transfer_function(&RealFft2::planned(grid_h, grid_w), filter);
            })
        },
    );
    let NpyPlanes { planes, shape } = target.map_err(bad)?;
    let solved = planes
        .into_par_iter()
        .zip(filters)
        .map(|(plane, filter)| solve_plane(&args, plane, filter))
        .collect::<Result<Vec<_>, _>>()?;
    // The file is written while the objective it reports is computed.
    let (written, reports): (_, Vec<(f64, String)>) = rayon::join(
        || {
            let displays: Vec<&Plane> = solved.iter().map(|s| &s.display).collect();
            write_npy_planes(&args.out, &displays, shape)
        },
        || solved.par_iter().map(Solved::objective).collect(),
    );
    written.map_err(|e| CliError::failed(e.to_string()))?;
    for (i, (_, summary)) in reports.iter().enumerate() {
        if reports.len() == 1 {
            say!("{summary}");
        } else {
            say!("plane {i}: {summary}");
        }
    }
    // The objective alone on stdout (summed over planes), for scripts.
    println!("{:.12e}", reports.iter().map(|(f, _)| f).sum::<f64>());
    Ok(())
}

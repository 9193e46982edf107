//! `accom solve`: the inverse problem of docs/design.md §7 on `.npy` arrays; prints the objective.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use accom::base::npy::{NpyArray, read_npy, write_npy};
use accom::render::admm::admm;
use accom::render::objective::Problem;
use accom::render::plane::Filter;
use accom::render::tikhonov::{Prior, tikhonov};

use super::{BoundaryArg, CliError, SolverParams};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SolveMethod {
    Admm,
    Tikhonov,
}

#[derive(Debug, Args)]
pub struct SolveArgs {
    /// Target retinal image (1-D or 2-D).
    #[arg(long)]
    target: PathBuf,
    /// Kernel with odd sides, centred at (size−1)/2.
    #[arg(long)]
    kernel: PathBuf,
    #[command(flatten)]
    solver_params: SolverParams,
    /// admm (box-constrained TV, iterative) or tikhonov (closed form with a gradient prior, then clipped).
    #[arg(long, value_enum, default_value_t = SolveMethod::Admm)]
    method: SolveMethod,
    /// How the image continues past its edges: circular (wraps) or replicate (edge pixels repeat).
    #[arg(long, value_enum, default_value_t = BoundaryArg::Circular)]
    boundary: BoundaryArg,
    /// Where to write the display image (.npy, float64, the target's shape).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: SolveArgs) -> Result<(), CliError> {
    let target = read_npy(&args.target).map_err(|e| CliError::bad_input(e.to_string()))?;
    let kernel = read_npy(&args.kernel).map_err(|e| CliError::bad_input(e.to_string()))?;
    let filter = Filter::new(kernel.values)
        .map_err(|e| CliError::bad_input(format!("{}: {e}", args.kernel.display())))?;
    let problem = Problem {
        target: target.values.mapv(|v| v as f32),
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
    if let Some(((row, column), value)) = display.indexed_iter().find(|(_, v)| !v.is_finite()) {
        return Err(CliError::failed(format!(
            "the solver diverged (pixel at row {row}, column {column} is {value}); {summary}. \
             Nothing was written; try a smaller --rho or --adaptive-rho"
        )));
    }
    let conv = problem.convolver();
    let (data, tv) = problem.terms(&display, &conv);
    write_npy(
        &args.out,
        &NpyArray {
            values: display.mapv(f64::from),
            one_dimensional: target.one_dimensional,
        },
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    eprintln!("{summary}; data term {data:.9}, TV {tv:.9}");
    // The objective alone on stdout, for scripts.
    println!("{:.12e}", data + args.solver_params.psi * tv);
    Ok(())
}

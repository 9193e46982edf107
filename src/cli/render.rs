//! `accom render`: one stimulus from an image, written as a 16-bit linear PNG.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use accom::optics::method::Method;
use accom::render::methods::{PRIMARY_NAMES, RenderRequest, Solver, render};
use accom::render::plane::Rgb;
use accom::render::scene::{load_png, save_png16};
use accom::render::tikhonov::Prior;

use super::{BoundaryArg, CliError, SolverParams, count_within, within};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MethodArg {
    Conventional,
    Chromablur,
    Reverse,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SolverArg {
    Admm,
    Tikhonov,
    WaveSearch,
}

#[derive(Debug, Args)]
pub(super) struct RenderArgs {
    /// PNG (8-bit: sRGB, decoded to linear; 16-bit: linear).
    #[arg(long)]
    image: PathBuf,
    /// The blur to render: conventional (defocus only), chromablur (defocus with the eye's LCA) or reverse (LCA of the wrong sign).
    #[arg(long, value_enum)]
    method: MethodArg,
    /// Simulated distance change; positive is nearer.
    #[arg(long, allow_negative_numbers = true, value_parser = within(-10.0, 10.0))]
    delta_d: f64,
    /// Where the eye is focused relative to the screen (positive: nearer); 0 is the open-loop stimulus, others one image of a closed-loop set.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = within(-4.0, 4.0))]
    eye_focus_d: f64,
    /// Rig file with a [display] section (default: the study rig, built in).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// The eye's pupil diameter the blur is computed for.
    #[arg(long, default_value_t = 6.0, value_parser = within(1.0, 10.0))]
    pupil_mm: f64,
    /// How the display image is found for chromablur and reverse: admm (TV-regularised, box-constrained) or tikhonov (closed form).
    #[arg(long, value_enum, default_value_t = SolverArg::Admm)]
    solver: SolverArg,
    #[command(flatten)]
    solver_params: SolverParams,
    /// How the image continues past its edges: circular (wraps) or replicate (edge pixels repeat).
    #[arg(long, value_enum, default_value_t = BoundaryArg::default_value())]
    boundary: BoundaryArg,
    /// Simulated pixel size in native pixels.
    #[arg(long, default_value_t = 1, value_parser = count_within(1, 64))]
    pixel_block: usize,
    /// Where to write the stimulus (16-bit linear RGB PNG).
    #[arg(long)]
    out: PathBuf,
}

pub(super) fn run(args: RenderArgs) -> Result<(), CliError> {
    let viewing = super::rig_viewing(args.rig.as_deref(), args.pupil_mm)?;
    let texture = load_png(&args.image).map_err(|e| CliError::bad_input(e.to_string()))?;
    let tv = args.solver_params.tv.into();
    let solver = match args.solver {
        SolverArg::Tikhonov => Solver::Tikhonov {
            prior: Prior::Gradient,
            lambda: args.solver_params.psi,
        },
        SolverArg::WaveSearch => Solver::WaveSearch,
        SolverArg::Admm => Solver::Admm {
            psi: args.solver_params.psi,
            tv,
            options: args.solver_params.admm_options(),
            warm_start: false,
        },
    };
    let request = RenderRequest {
        method: match args.method {
            MethodArg::Conventional => Method::Conventional,
            MethodArg::Chromablur => Method::Chromablur,
            MethodArg::Reverse => Method::Reverse,
        },
        delta_d: args.delta_d,
        solver,
        boundary: args.boundary.into(),
        pixel_block: args.pixel_block,
        psi: args.solver_params.psi,
        tv,
        eye_focus_d: args.eye_focus_d,
    };
    let results =
        render(&texture, &viewing, &request).map_err(|e| CliError::bad_input(e.to_string()))?;
    for (r, name) in results.iter().zip(PRIMARY_NAMES) {
        println!(
            "{name}: retinal RMS vs target {:.5}, vs natural {:.5}, objective {:.5}, {} iterations, {:.2} s",
            r.rms_vs_target, r.rms_vs_natural, r.objective, r.iterations, r.seconds
        );
    }
    let [r, g, b] = results.map(|r| r.display);
    save_png16(&args.out, &Rgb { planes: [r, g, b] })
        .map_err(|e| CliError::failed(e.to_string()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

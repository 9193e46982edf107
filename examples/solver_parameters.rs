//! Measures the ADMM parameter choices on a 256×256 ChromaBlur problem (blue primary,
//! +1.4 D, 6 mm pupil, 1.1 arcmin): the paper's ψ = 1, ρ = 0.001, 100 iterations against
//! displaying the target; a ρ sweep; a ψ sweep by retinal error. Prints markdown tables.
//! Run: `cargo run --release --example solver_parameters`.

use accom::render::admm::{AdmmOptions, SolveReport, admm};
use accom::render::conv::{Boundary, Convolver};
use accom::render::methods::Viewing;
use accom::render::objective::Problem;
use accom::render::plane::{Plane, clipped, rms_diff};
use accom::render::scene::noise_texture;
use accom::render::tikhonov::{Prior, tikhonov};
use accom::render::tv::TvKind;

fn solve(p: &Problem, options: &AdmmOptions, start: Option<&Plane>) -> SolveReport {
    admm(p, options, start).expect("a finite solve")
}

fn main() {
    let n = 256;
    let viewing = Viewing::line_primaries(1.1, 6.0, [620.0, 530.0, 455.0], 1).unwrap();
    let blue = 2;
    let texture = noise_texture(n, n, 5, 1.0, 0.5, 0.2);
    let natural_k = viewing.kernel(blue, 1.4, 1.0, 1.1).unwrap();
    let screen = viewing.screen_kernel(blue, 1.1).unwrap();
    let natural = Convolver::new(n, n, &natural_k, Boundary::Circular).apply(&texture);
    let screen_conv = Convolver::new(n, n, &screen, Boundary::Circular);
    let problem = |psi: f64| Problem {
        target: natural.clone(),
        filter: screen.clone(),
        boundary: Boundary::Circular,
        tv: TvKind::Isotropic,
        psi,
    };
    let options = |rho: f64, iterations: usize, adaptive: bool, relaxation: f64| {
        AdmmOptions::fixed(iterations, Some(rho), adaptive, relaxation)
    };

    let conv = problem(1.0).convolver();

    println!("## The paper's parameters (ψ = 1, ρ = 0.001, 100 iterations), images in 0..1\n");
    println!("| display image | objective (ψ = 1) |\n|---|---|");
    let p1 = problem(1.0);
    let shown_target = p1.objective(&clipped(&natural), &conv);
    let paper = solve(&p1, &options(0.001, 100, false, 1.0), None);
    let rho1 = solve(&p1, &options(1.0, 100, false, 1.0), None);
    let best1 = solve(&p1, &options(1.0, 3000, true, 1.6), None);
    println!("| the target itself (no solve) | {shown_target:.4} |");
    println!("| ADMM ψ=1, ρ=0.001, 100 it | {:.4} |", paper.objective);
    println!("| ADMM ψ=1, ρ=1, 100 it | {:.4} |", rho1.objective);
    println!(
        "| ADMM ψ=1, converged (3000 it, adaptive ρ, α=1.6) | {:.4} |\n",
        best1.objective
    );

    println!("## ρ after 100 iterations (ψ = 0.001), gap to the converged objective\n");
    let p = problem(0.001);
    let best = solve(&p, &options(1.0, 3000, true, 1.6), None).objective;
    println!("| start | ρ | adaptive | α | objective | gap |\n|---|---|---|---|---|---|");
    let warm = tikhonov(
        &natural,
        &screen,
        Boundary::Circular,
        Prior::Gradient,
        0.001,
    );
    for (start, label) in [(None, "clipped target"), (Some(&warm), "Tikhonov")] {
        for rho in [0.01, 0.1, 1.0, 10.0] {
            for (adaptive, alpha) in [(false, 1.0), (true, 1.6)] {
                let r = solve(&p, &options(rho, 100, adaptive, alpha), start);
                println!(
                    "| {label} | {rho} | {adaptive} | {alpha} | {:.5} | {:.2e} |",
                    r.objective,
                    (r.objective - best) / best
                );
            }
        }
    }

    println!("\n## ψ: retinal error of the converged solution against the natural retinal image\n");
    println!("| ψ | retinal RMS (0..1) | TV of the display | display range |\n|---|---|---|---|");
    for psi in [1.0, 0.1, 0.01, 0.001, 0.0001, 0.0] {
        let pp = problem(psi);
        let start = tikhonov(
            &natural,
            &screen,
            Boundary::Circular,
            Prior::Gradient,
            psi.max(1e-4),
        );
        let r = solve(&pp, &options(1.0, 1500, true, 1.6), Some(&start));
        let retinal = rms_diff(&screen_conv.apply(&r.display), &natural);
        let (_, tv) = pp.terms(&r.display, &conv);
        let (lo, hi) = r
            .display
            .iter()
            .fold((1.0f32, 0.0f32), |(a, b), v| (a.min(*v), b.max(*v)));
        println!("| {psi} | {retinal:.5} | {tv:.1} | {lo:.3}–{hi:.3} |");
    }
}

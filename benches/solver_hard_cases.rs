//! ADMM at its defaults on the fifty hard instances (`accom::render::hard_cases`), against
//! optima certified by the slow direct-convolution reference. Run:
//! `cargo bench --features oracles --bench solver_hard_cases` (about ten minutes on two cores). Under
//! `cargo test` it only checks that the catalogue builds.
//!
//! Columns: the reference's objective and certified relative gap; then per solver
//! configuration the iterations, whether it claimed convergence, its own certified
//! relative gap, the true relative gap `(f − f*)/f*`, and "way": `(f − f*)/(f(clip I) − f*)`,
//! how far of the way from showing the target to the optimum it stopped (goal ≤ 1 %).

use std::time::Instant;

use accom::render::admm::{AdmmOptions, admm};
use accom::render::hard_cases::{hard_cases, way_to_optimum};
use accom::render::reference::reference_optimum;

const ITERATION_CAP: usize = 5000;

fn main() {
    let cases = hard_cases();
    assert_eq!(cases.len(), 50);
    for case in &cases {
        case.problem.validate().expect("a valid instance");
    }
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let configurations: [(&str, AdmmOptions); 2] = [
        (
            "defaults",
            AdmmOptions {
                max_iterations: ITERATION_CAP,
                ..AdmmOptions::default()
            },
        ),
        (
            "the old CLI's ρ 0.01 fixed, α 1, all 5000 iterations",
            AdmmOptions::fixed(ITERATION_CAP, Some(0.01), false, 1.0),
        ),
    ];
    println!(
        "| # | instance | f* | ref. gap | {} |",
        configurations
            .iter()
            .map(|(name, _)| format!("{name}: it, conv., cert. gap, true gap, way, s"))
            .collect::<Vec<_>>()
            .join(" | ")
    );
    let mut within = vec![0usize; configurations.len()];
    let mut false_claims = vec![0usize; configurations.len()];
    for (i, case) in cases.iter().enumerate() {
        let problem = &case.problem;
        let started = Instant::now();
        let reference = reference_optimum(problem, 1e-6, 2_000_000);
        let reference_s = started.elapsed().as_secs_f64();
        let optimum = reference.lower_bound.max(0.0);
        let mut cells = Vec::new();
        for (k, (_, options)) in configurations.iter().enumerate() {
            let cell = match admm(problem, options, None) {
                Ok(report) => {
                    let true_gap = (report.objective - optimum) / optimum.max(1e-300);
                    let floor = 1e-9 * problem.target.len() as f64;
                    let way = way_to_optimum(problem, report.objective, optimum);
                    if way.is_none_or(|w| w <= 0.01) || report.objective - optimum <= floor {
                        within[k] += 1;
                    }
                    let excess = report.objective - optimum;
                    if report.converged
                        && true_gap > 1e-3
                        && excess > 1e-7 * problem.target.len() as f64
                    {
                        false_claims[k] += 1;
                    }
                    format!(
                        "{} | {} | {:.1e} | {:.1e} | {} | {:.2}",
                        report.iterations,
                        if report.converged { "yes" } else { "no" },
                        report.relative_gap,
                        true_gap,
                        way.map_or("—".to_string(), |w| format!("{:.2} %", 100.0 * w)),
                        report.seconds
                    )
                }
                Err(e) => format!("error: {e} | | | | |"),
            };
            cells.push(cell);
        }
        println!(
            "| {} | {} | {:.6e} | {:.1e} ({} it, {:.1} s) | {} |",
            i + 1,
            case.name,
            reference.objective,
            reference.gap() / optimum.max(1e-300),
            reference.iterations,
            reference_s,
            cells.join(" | ")
        );
    }
    for (k, (name, _)) in configurations.iter().enumerate() {
        println!(
            "{name}: {} of {} within 1 % of the way to the optimum; {} claimed convergence with a true gap above 1e-3",
            within[k],
            cases.len(),
            false_claims[k]
        );
    }
}

//! `accom stimuli report`: the study's Fig. 5 (retinal error against defocus across a
//! step edge) and the speed-against-error table of the solvers.

use std::time::Instant;

use rayon::prelude::*;

use super::RenderError;
use super::admm::{AdmmOptions, admm};
use super::conv::{Boundary, Convolver};
use super::defaults::DEFAULT_RELAXATION;
use super::methods::{PRIMARY_NAMES, RenderRequest, Solver, Viewing, render};
use super::objective::Problem;
use super::plane::{Filter, Rgb, rms_diff};
use super::scene::{noise_texture, step_edge};
use super::tikhonov::{Prior, tikhonov};
use super::tv::TvKind;
use crate::optics::method::Method;

/// One row of `edge_error.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeRow {
    pub method: Method,
    pub primary: &'static str,
    pub defocus_d: f64,
    pub rms_error: f64,
}

/// Samples across the edge, as in the study.
pub const EDGE_SAMPLES: usize = 65;

fn line_filter(k: &Filter) -> Filter {
    // Column sums in row order, as the study's line spread functions always were.
    let line = k
        .weights()
        .fold_axis(ndarray::Axis(0), 0.0, |sum, v| sum + v)
        .insert_axis(ndarray::Axis(0));
    Filter::new(line).expect("a column sum of an odd, finite kernel is odd and finite")
}

/// Fig. 5: for each defocus, primary and method, the RMS difference between the retinal
/// image of the displayed edge and the natural retinal image of a real edge at that
/// distance. The edge is 1-D, so kernels are the PSFs' line-spread functions; boundaries
/// replicate (the edge continues past the samples).
pub fn edge_error(
    viewing: &Viewing,
    defocus_d: &[f64],
    psi: f64,
    iterations: usize,
) -> Result<Vec<EdgeRow>, RenderError> {
    let edge = step_edge(EDGE_SAMPLES, 0.0, 1.0);
    let boundary = Boundary::Replicate;
    let pitch = viewing.pitch_arcmin;
    let cells: Vec<(usize, f64)> = (0..3)
        .flat_map(|p| defocus_d.iter().map(move |&d| (p, d)))
        .collect();
    let rows: Vec<Result<Vec<EdgeRow>, RenderError>> = cells
        .par_iter()
        .map(|&(p, d)| {
            let screen = line_filter(&viewing.screen_kernel(p, pitch)?);
            let natural_k = line_filter(&viewing.kernel(p, d, 1.0, pitch)?);
            let conventional_k = line_filter(&viewing.kernel(p, d, 0.0, pitch)?);
            let n = edge.ncols();
            let natural = Convolver::new(1, n, &natural_k, boundary).apply(&edge);
            let screen_conv = Convolver::new(1, n, &screen, boundary);
            let conventional = Convolver::new(1, n, &conventional_k, boundary).apply(&edge);
            let conventional_error = rms_diff(&screen_conv.apply(&conventional), &natural);
            let problem = Problem {
                target: natural.clone(),
                filter: screen.clone(),
                boundary,
                tv: TvKind::Anisotropic,
                psi,
            };
            let options = AdmmOptions {
                max_iterations: iterations,
                tolerance: 1e-5,
                ..AdmmOptions::default()
            };
            let start = tikhonov(&natural, &screen, boundary, Prior::Gradient, psi.max(1e-4));
            let solved = admm(&problem, &options, Some(&start))?;
            let chromablur_error = rms_diff(&screen_conv.apply(&solved.display), &natural);
            Ok(vec![
                EdgeRow {
                    method: Method::Conventional,
                    primary: PRIMARY_NAMES[p],
                    defocus_d: d,
                    rms_error: conventional_error,
                },
                EdgeRow {
                    method: Method::Chromablur,
                    primary: PRIMARY_NAMES[p],
                    defocus_d: d,
                    rms_error: chromablur_error,
                },
            ])
        })
        .collect();
    let mut out = Vec::new();
    for r in rows {
        out.extend(r?);
    }
    out.sort_by(|a, b| {
        (a.method.name(), a.primary)
            .cmp(&(b.method.name(), b.primary))
            .then(a.defocus_d.total_cmp(&b.defocus_d))
    });
    Ok(out)
}

/// `edge_error.csv` text (docs/design.md §6 columns).
pub fn edge_error_csv(rows: &[EdgeRow]) -> String {
    crate::base::table::write_records(
        &["method", "primary", "defocus_d", "rms_error"],
        rows.iter().map(|r| {
            [
                r.method.name().to_string(),
                r.primary.to_string(),
                format!("{:.2}", r.defocus_d),
                format!("{:.6}", r.rms_error),
            ]
        }),
    )
}

/// One row of the speed-against-error table.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedRow {
    pub delta_d: f64,
    pub solver: String,
    pub seconds: f64,
    /// Σ over primaries of the §7 objective.
    pub objective: f64,
    /// Relative gap to the converged objective.
    pub gap: f64,
    /// RMS of (retinal image − natural retinal image), mean over primaries.
    pub retinal_rms: f64,
}

/// The solver variants of the table.
fn variants(psi: f64, tv: TvKind) -> Vec<(String, Solver)> {
    let admm_variant =
        |iterations: usize, rho: Option<f64>, adaptive: bool, relaxation: f64| Solver::Admm {
            psi,
            tv,
            options: AdmmOptions::fixed(iterations, rho, adaptive, relaxation),
            warm_start: false,
        };
    let mut out = vec![(
        "tikhonov (gradient prior)".to_string(),
        Solver::Tikhonov {
            prior: Prior::Gradient,
            lambda: psi,
        },
    )];
    for iterations in [10, 25, 50, 100, 200] {
        out.push((
            format!("admm {iterations} it, ρ=1"),
            admm_variant(iterations, Some(1.0), false, 1.0),
        ));
        out.push((
            format!("admm {iterations} it, scaled adaptive ρ, α=1.6 (default)"),
            admm_variant(iterations, None, true, DEFAULT_RELAXATION),
        ));
    }
    out.push(("wave-optics search".to_string(), Solver::WaveSearch));
    out
}

/// Times each solver on a textured plane of `h × w` at each `delta_d` (ChromaBlur).
/// `converged_iterations` sets the long run that defines the optimum for the gap.
pub fn speed_table(
    viewing: &Viewing,
    h: usize,
    w: usize,
    deltas_d: &[f64],
    psi: f64,
    converged_iterations: usize,
) -> Result<Vec<SpeedRow>, RenderError> {
    let tv = TvKind::Isotropic;
    let t = noise_texture(h, w, 1, 1.0, 0.5, 0.2);
    let texture = Rgb {
        planes: [t.clone(), t.clone(), t],
    };
    let mut rows = Vec::new();
    for &delta_d in deltas_d {
        let request = |solver: Solver| RenderRequest {
            method: Method::Chromablur,
            delta_d,
            solver,
            boundary: Boundary::Circular,
            pixel_block: 1,
            psi,
            tv,
            eye_focus_d: 0.0,
        };
        // Kernels are computed once and cached, so the timings are of the solvers.
        render(
            &texture,
            viewing,
            &request(Solver::Tikhonov {
                prior: Prior::Gradient,
                lambda: psi,
            }),
        )?;
        let reference = render(
            &texture,
            viewing,
            &request(Solver::Admm {
                psi,
                tv,
                options: AdmmOptions::fixed(converged_iterations, None, true, DEFAULT_RELAXATION),
                warm_start: false,
            }),
        )?;
        let best: f64 = reference.iter().map(|r| r.objective).sum();
        for (name, solver) in variants(psi, tv) {
            let started = Instant::now();
            let result = render(&texture, viewing, &request(solver))?;
            let seconds = started.elapsed().as_secs_f64();
            let objective: f64 = result.iter().map(|r| r.objective).sum();
            rows.push(SpeedRow {
                delta_d,
                solver: name,
                seconds,
                objective,
                gap: (objective - best) / best,
                retinal_rms: result.iter().map(|r| r.rms_vs_natural).sum::<f64>() / 3.0,
            });
        }
        rows.push(SpeedRow {
            delta_d,
            solver: format!("converged (admm {converged_iterations} it)"),
            seconds: reference.iter().map(|r| r.seconds).fold(0.0, f64::max),
            objective: best,
            gap: 0.0,
            retinal_rms: reference.iter().map(|r| r.rms_vs_natural).sum::<f64>() / 3.0,
        });
    }
    Ok(rows)
}

pub fn speed_csv(rows: &[SpeedRow]) -> String {
    crate::base::table::write_records(
        &[
            "delta_d",
            "solver",
            "seconds",
            "objective",
            "gap",
            "retinal_rms",
        ],
        rows.iter().map(|r| {
            [
                format!("{:+.1}", r.delta_d),
                r.solver.to_string(),
                format!("{:.3}", r.seconds),
                format!("{:.6}", r.objective),
                format!("{:.6}", r.gap),
                format!("{:.6}", r.retinal_rms),
            ]
        }),
    )
}

pub fn speed_markdown(rows: &[SpeedRow], h: usize, w: usize, psi: f64) -> String {
    let mut out = format!(
        "Speed against error, ChromaBlur, {w}×{h} RGB textured plane, ψ = {psi}, isotropic TV, \
         circular boundary. `gap` is the objective's distance from the converged optimum; \
         `retinal RMS` compares the retinal image of the display with the natural one (0..1).\n\n\
         | Δ (D) | solver | wall time (s) | objective | gap | retinal RMS |\n|---|---|---|---|---|---|\n"
    );
    for r in rows {
        out.push_str(&format!(
            "| {:+.1} | {} | {:.3} | {:.4} | {:.2e} | {:.5} |\n",
            r.delta_d, r.solver, r.seconds, r.objective, r.gap, r.retinal_rms
        ));
    }
    out
}

/// Whether the edge-error curves have the study's shape; returns what is off, if anything.
pub fn check_fig5_shape(rows: &[EdgeRow]) -> Vec<String> {
    let mut problems = Vec::new();
    let err = |m: Method, p: &str, d: f64| {
        rows.iter()
            .find(|r| r.method == m && r.primary == p && (r.defocus_d - d).abs() < 1e-9)
            .map(|r| r.rms_error)
    };
    for p in ["R", "B"] {
        for d in [-1.5, 1.5] {
            if let (Some(c), Some(b)) = (
                err(Method::Conventional, p, d),
                err(Method::Chromablur, p, d),
            ) && b >= 0.5 * c
            {
                problems.push(format!(
                    "{p} at {d:+} D: chromablur {b:.4} is not well below conventional {c:.4}"
                ));
            }
        }
    }
    problems
}

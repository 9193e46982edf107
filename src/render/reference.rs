//! A slow, simple solver for small instances, written independently of the fast path so
//! the two can be tested against each other: projected gradient steps on the data term
//! with a projected dual ascent for TV (Condat–Vũ primal–dual), direct convolution, f64.
//! It converges to the exact optimum of `Σ((k ∗ D) − I)² + ψ·TV(D)` on `0 ≤ D ≤ 1`.

use super::conv::Boundary;
use super::objective::Problem;
use super::plane::{Plane, from_row_major};
use super::tv::TvKind;

fn convolve(x: &[f64], p: &Problem, adjoint: bool) -> Vec<f64> {
    let (h, w) = p.target.dim();
    let f = &p.filter;
    let (cr, cc) = f.centre();
    let mut out = vec![0.0; h * w];
    for r in 0..h {
        for c in 0..w {
            for kr in 0..f.h() {
                for kc in 0..f.w() {
                    let (mr, mc) = (kr as isize - cr as isize, kc as isize - cc as isize);
                    let (sr, sc) = (r as isize - mr, c as isize - mc);
                    let (sr, sc) = match p.boundary {
                        Boundary::Circular => {
                            (sr.rem_euclid(h as isize), sc.rem_euclid(w as isize))
                        }
                        Boundary::Replicate => {
                            (sr.clamp(0, h as isize - 1), sc.clamp(0, w as isize - 1))
                        }
                    };
                    let (i, j) = (r * w + c, sr as usize * w + sc as usize);
                    // y[i] += k·x[j]; its adjoint is x[j] += k·y[i].
                    if adjoint {
                        out[j] += f.at(kr, kc) * x[i];
                    } else {
                        out[i] += f.at(kr, kc) * x[j];
                    }
                }
            }
        }
    }
    out
}

/// Forward differences as pairs (dx, dy) per pixel.
fn grad(x: &[f64], h: usize, w: usize, b: Boundary) -> Vec<(f64, f64)> {
    (0..h * w)
        .map(|i| {
            let (r, c) = (i / w, i % w);
            let dx = if c + 1 < w {
                x[i + 1] - x[i]
            } else if b == Boundary::Circular {
                x[r * w] - x[i]
            } else {
                0.0
            };
            let dy = if r + 1 < h {
                x[i + w] - x[i]
            } else if b == Boundary::Circular {
                x[c] - x[i]
            } else {
                0.0
            };
            (dx, dy)
        })
        .collect()
}

fn grad_adjoint(p: &[(f64, f64)], h: usize, w: usize, b: Boundary) -> Vec<f64> {
    let mut out = vec![0.0; h * w];
    for (i, &(px, py)) in p.iter().enumerate() {
        let (r, c) = (i / w, i % w);
        let right = if c + 1 < w {
            Some(i + 1)
        } else if b == Boundary::Circular {
            Some(r * w)
        } else {
            None
        };
        let down = if r + 1 < h {
            Some(i + w)
        } else if b == Boundary::Circular {
            Some(c)
        } else {
            None
        };
        if let Some(j) = right {
            out[j] += px;
            out[i] -= px;
        }
        if let Some(j) = down {
            out[j] += py;
            out[i] -= py;
        }
    }
    out
}

/// Runs `iterations` primal–dual steps from the clipped target.
pub fn reference_solve(problem: &Problem, iterations: usize) -> Plane {
    let (h, w) = problem.target.dim();
    let target: Vec<f64> = problem.target.iter().map(|&v| f64::from(v)).collect();
    let mut x: Vec<f64> = target.iter().map(|v| v.clamp(0.0, 1.0)).collect();
    let mut y = vec![(0.0, 0.0); h * w];
    // ∇f = 2Kᵀ(Kx − I) is Lipschitz with L = 2||K||² ≤ 2(Σ|k|)²; ||∇||² ≤ 8.
    let k_l1: f64 = problem.filter.weights().iter().map(|v| v.abs()).sum();
    let lipschitz = 2.0 * k_l1 * k_l1;
    let sigma = 0.5 / 8.0;
    // Condat–Vũ: 1/τ − σ||∇||² ≥ L/2.
    let tau = 1.0 / (lipschitz / 2.0 + sigma * 8.0) * 0.99;
    let psi = problem.psi;
    for _ in 0..iterations {
        let residual: Vec<f64> = convolve(&x, problem, false)
            .iter()
            .zip(&target)
            .map(|(a, b)| a - b)
            .collect();
        let grad_f = convolve(&residual, problem, true);
        let gty = grad_adjoint(&y, h, w, problem.boundary);
        let x_new: Vec<f64> = (0..h * w)
            .map(|i| (x[i] - tau * (2.0 * grad_f[i] + gty[i])).clamp(0.0, 1.0))
            .collect();
        let extrapolated: Vec<f64> = x_new.iter().zip(&x).map(|(a, b)| 2.0 * a - b).collect();
        let g = grad(&extrapolated, h, w, problem.boundary);
        for (yi, gi) in y.iter_mut().zip(&g) {
            let (px, py) = (yi.0 + sigma * gi.0, yi.1 + sigma * gi.1);
            *yi = match problem.tv {
                TvKind::Anisotropic => (px.clamp(-psi, psi), py.clamp(-psi, psi)),
                TvKind::Isotropic => {
                    let m = (px * px + py * py).sqrt();
                    let s = if m > psi { psi / m } else { 1.0 };
                    (px * s, py * s)
                }
            };
        }
        x = x_new;
    }
    from_row_major(h, w, x.iter().map(|&v| v as f32).collect())
}

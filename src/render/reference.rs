//! A slow, simple solver for small instances, written independently of the fast path so
//! the two can be tested against each other: projected gradient steps on the data term
//! with a projected dual ascent for TV (Condat–Vũ primal–dual), direct convolution, f64.
//! It converges to the exact optimum of `Σ((k ∗ D) − I)² + ψ·TV(D)` on `0 ≤ D ≤ 1`.

use super::conv::Boundary;
use super::objective::Problem;
use super::plane::{Plane, from_row_major};
use super::tv::TvKind;

/// For every pixel, the source index of each kernel tap and its weight: `(k ∗ x)[i] =
/// Σ weight·x[source]`, boundary handling resolved once.
struct Taps {
    taps: Vec<Vec<(usize, f64)>>,
}

impl Taps {
    fn new(p: &Problem) -> Taps {
        let (h, w) = p.target.dim();
        let f = &p.filter;
        let (cr, cc) = f.centre();
        let taps = (0..h * w)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                let mut row = Vec::with_capacity(f.h() * f.w());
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
                        row.push((sr as usize * w + sc as usize, f.at(kr, kc)));
                    }
                }
                row
            })
            .collect();
        Taps { taps }
    }

    /// `||K||₁·||K||∞ ≥ ||K||₂²`.
    fn norm_bound_sq(&self) -> f64 {
        let mut columns = vec![0.0f64; self.taps.len()];
        let mut max_row = 0.0f64;
        for row in &self.taps {
            max_row = max_row.max(row.iter().map(|(_, k)| k.abs()).sum());
            for &(j, k) in row {
                columns[j] += k.abs();
            }
        }
        max_row * columns.iter().fold(0.0f64, |m, v| m.max(*v))
    }

    /// `||K||₂²` from above: the power iteration's estimate with a 5 % margin, or the
    /// norm bound where that is smaller.
    fn norm_sq(&self) -> f64 {
        let n = self.taps.len();
        let mut v: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64 / 7.0).collect();
        let mut estimate = 0.0;
        for _ in 0..300 {
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
            let next = self.convolve(&self.convolve(&v, false), true);
            estimate = next.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>();
            v = next;
        }
        (1.05 * estimate).min(self.norm_bound_sq())
    }

    /// `k ∗ x`, or its adjoint: `y[i] += k·x[j]` transposes to `x[j] += k·y[i]`.
    fn convolve(&self, x: &[f64], adjoint: bool) -> Vec<f64> {
        let mut out = vec![0.0; x.len()];
        for (i, row) in self.taps.iter().enumerate() {
            if adjoint {
                for &(j, k) in row {
                    out[j] += k * x[i];
                }
            } else {
                out[i] = row.iter().map(|&(j, k)| k * x[j]).sum();
            }
        }
        out
    }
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

/// The reference optimum and the certificate that it is one.
#[derive(Debug, Clone)]
pub struct ReferenceSolution {
    pub display: Plane,
    /// `f(D)` at the returned display.
    pub objective: f64,
    /// A lower bound on the optimum (the dual value): `objective − lower_bound` bounds the
    /// distance to it.
    pub lower_bound: f64,
    pub iterations: usize,
}

impl ReferenceSolution {
    /// `objective − lower_bound`, an upper bound on `f(D) − f*`.
    pub fn gap(&self) -> f64 {
        self.objective - self.lower_bound
    }
}

/// The objective and a lower bound on the optimum at `(x, y)` with `|y| ≤ ψ`: by
/// convexity of the data term, `f* ≥ data(x) − ⟨∇data(x), x⟩ + Σ min(v, 0)` with
/// `v = ∇data(x) + ∇ᵀy`, because `ψ·TV(D) ≥ ⟨∇D, y⟩` for every D and the box minimum of a
/// linear function takes each pixel's better end.
fn certify(
    problem: &Problem,
    taps: &Taps,
    target: &[f64],
    x: &[f64],
    y: &[(f64, f64)],
) -> (f64, f64) {
    let (h, w) = problem.target.dim();
    let residual: Vec<f64> = taps
        .convolve(x, false)
        .iter()
        .zip(target)
        .map(|(a, b)| a - b)
        .collect();
    let data: f64 = residual.iter().map(|r| r * r).sum();
    let grad_data: Vec<f64> = taps
        .convolve(&residual, true)
        .iter()
        .map(|g| 2.0 * g)
        .collect();
    let gty = grad_adjoint(y, h, w, problem.boundary);
    let tv: f64 = grad(x, h, w, problem.boundary)
        .iter()
        .map(|&(dx, dy)| match problem.tv {
            TvKind::Anisotropic => dx.abs() + dy.abs(),
            TvKind::Isotropic => (dx * dx + dy * dy).sqrt(),
        })
        .sum();
    let lower = data
        + (0..h * w)
            .map(|i| -grad_data[i] * x[i] + (grad_data[i] + gty[i]).min(0.0))
            .sum::<f64>();
    (data + problem.psi * tv, lower)
}

/// Condat–Vũ primal–dual steps from the clipped target until the certified gap is at most
/// `relative_gap` of the optimum (or `1e-12` per pixel absolutely), or `max_iterations`.
pub fn reference_optimum(
    problem: &Problem,
    relative_gap: f64,
    max_iterations: usize,
) -> ReferenceSolution {
    const CHECK_EVERY: usize = 200;
    let (h, w) = problem.target.dim();
    let target: Vec<f64> = problem.target.iter().map(|&v| f64::from(v)).collect();
    let taps = Taps::new(problem);
    let mut x: Vec<f64> = target.iter().map(|v| v.clamp(0.0, 1.0)).collect();
    let mut y = vec![(0.0, 0.0); h * w];
    // ∇f = 2Kᵀ(Kx − I) is Lipschitz with L = 2||K||² (with replicate boundaries an edge
    // pixel feeds many taps, so (Σ|k|)² is no bound); ||∇||² ≤ 8.
    let lipschitz = 2.0 * taps.norm_sq();
    let psi = problem.psi;
    // Steps balanced to the sizes of the solution (≈ 1 per pixel) and of the dual (≈ ψ):
    // σ/τ = 2ψ with 1/τ = L/2 + 8σ (Condat–Vũ's condition, with margin).
    let sigma = {
        let (a, b, c) = (8.0, lipschitz / 2.0, -2.0 * psi.max(1e-6));
        (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a)
    };
    let tau = 0.99 / (lipschitz / 2.0 + sigma * 8.0);
    let mut best_lower = f64::NEG_INFINITY;
    let mut objective = f64::INFINITY;
    let mut iterations = 0;
    while iterations < max_iterations {
        iterations += 1;
        let residual: Vec<f64> = taps
            .convolve(&x, false)
            .iter()
            .zip(&target)
            .map(|(a, b)| a - b)
            .collect();
        let grad_f = taps.convolve(&residual, true);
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
        if iterations % CHECK_EVERY == 0 || iterations == max_iterations {
            let (value, lower) = certify(problem, &taps, &target, &x, &y);
            objective = value;
            best_lower = best_lower.max(lower);
            let gap = objective - best_lower;
            if gap <= relative_gap * best_lower.max(0.0) || gap <= 1e-12 * (h * w) as f64 {
                break;
            }
        }
    }
    ReferenceSolution {
        display: from_row_major(h, w, x.iter().map(|&v| v as f32).collect()),
        objective,
        lower_bound: best_lower,
        iterations,
    }
}

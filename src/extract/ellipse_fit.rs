//! A geometric ellipse fit with robust weights, and how precisely the points fix its mean
//! diameter: what decides whether a ring seen in part, or through noise, can be measured.
//!
//! The ellipse is parametrised by its centre, its mean radius `R` and the second harmonic
//! of its radius, `R(φ) ≈ R + e₁ cos 2φ + e₂ sin 2φ` (exactly: semi-axes `R ± |e|`, major
//! axis at `atan2(e₂, e₁) / 2`). Unlike axes and angle, these five stay regular at a
//! circle, and the mean diameter is `2R` exactly. Gauss–Newton on the radial residuals
//! (the distance along the ray from the centre, close to the geometric distance for the
//! near-circular rings and pupils fitted here), each step reweighted by Tukey's biweight
//! on a robust scale, so a few points off the ridge (a glint's flank, a lash) get no
//! weight instead of being trimmed by a hard rule. The standard error of the mean diameter
//! comes from the weighted normal matrix, scaled by the residuals' spread and by how much
//! neighbouring points' residuals are correlated (blur and compression make neighbouring
//! rays see the same noise): on an arc too short to pin the ellipse it grows large.

use super::ellipse::{Ellipse, Point};
use crate::base::robust::median;

/// A robust fit and its precision.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustEllipse {
    pub model: Ellipse,
    /// Tukey weight of each point (0: left out).
    pub weights: Vec<f64>,
    /// Robust scale of the residuals (1.4826 MAD), px.
    pub scale_px: f64,
    /// Standard error of the mean diameter (`semi_major + semi_minor`), px; infinite when
    /// the points do not determine it.
    pub diameter_se_px: f64,
    /// Standard error of the centre along one axis (the root mean of x's and y's
    /// variances), px.
    pub centre_se_px: f64,
}

impl RobustEllipse {
    /// Points with weight.
    pub fn inlier_count(&self) -> usize {
        self.weights.iter().filter(|w| **w > 0.0).count()
    }
}

/// Which parameters a fit may change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Free {
    /// Centre, mean radius and elongation.
    All,
    /// Centre and mean radius; the elongation stays the start's (a fit to part of the
    /// points, such as one field, of an ellipse whose shape is known).
    CentreAndSize,
}

type Params = [f64; 5];

fn to_params(e: &Ellipse) -> Params {
    let (r, m) = (
        0.5 * (e.semi_major + e.semi_minor),
        0.5 * (e.semi_major - e.semi_minor),
    );
    [
        e.cx,
        e.cy,
        r,
        m * (2.0 * e.angle_rad).cos(),
        m * (2.0 * e.angle_rad).sin(),
    ]
}

fn to_ellipse(p: &Params) -> Ellipse {
    let m = p[3].hypot(p[4]);
    Ellipse {
        cx: p[0],
        cy: p[1],
        semi_major: p[2] + m,
        semi_minor: p[2] - m,
        angle_rad: (0.5 * p[4].atan2(p[3])).rem_euclid(std::f64::consts::PI),
    }
}

/// An ellipse ready for many radial residuals: the trigonometry done once.
struct Shape {
    cx: f64,
    cy: f64,
    cos: f64,
    sin: f64,
    inv_a2: f64,
    inv_b2: f64,
    /// Semi-axes, mean radius, and the direction of the elongation `(e₁, e₂) / |e|`
    /// (`(1, 0)` at a circle, where the angle is 0): for the gradient.
    semi_major: f64,
    semi_minor: f64,
    mean_r: f64,
    cos2: f64,
    sin2: f64,
}

impl Shape {
    fn of(p: &Params) -> Self {
        let e = to_ellipse(p);
        let m = p[3].hypot(p[4]);
        let (cos2, sin2) = if m > 0.0 {
            (p[3] / m, p[4] / m)
        } else {
            (1.0, 0.0)
        };
        Shape {
            cx: e.cx,
            cy: e.cy,
            cos: e.angle_rad.cos(),
            sin: e.angle_rad.sin(),
            inv_a2: 1.0 / (e.semi_major * e.semi_major),
            inv_b2: 1.0 / (e.semi_minor * e.semi_minor),
            semi_major: e.semi_major,
            semi_minor: e.semi_minor,
            mean_r: p[2],
            cos2,
            sin2,
        }
    }

    /// The residual and its gradient over the five parameters, by the chain rule through
    /// the semi-axes and the angle (`r = ρ − ρ/√Q`, `Q = u²/a² + v²/b²`). The angle's
    /// derivative over `e` has a `1/|e|` that the `a² − b²` of `∂Q/∂θ` cancels, so the
    /// gradient stays regular at a circle (where it is `−cos 2φ`, `−sin 2φ`). Zero at the
    /// centre itself, which says nothing of the ellipse.
    fn residual_and_gradient(&self, q: Point) -> (f64, [f64; 5]) {
        let (dx, dy) = (q.0 - self.cx, q.1 - self.cy);
        let rho = (dx * dx + dy * dy).sqrt();
        if rho == 0.0 {
            return (self.residual(q), [0.0; 5]);
        }
        let (u, v) = (
            dx * self.cos + dy * self.sin,
            -dx * self.sin + dy * self.cos,
        );
        let big_q = u * u * self.inv_a2 + v * v * self.inv_b2;
        let inv_sqrt_q = 1.0 / big_q.sqrt();
        let residual = rho - rho * inv_sqrt_q;
        // ∂r/∂Q, and the radial part ∂r/∂ρ.
        let by_q = 0.5 * rho * inv_sqrt_q * inv_sqrt_q * inv_sqrt_q;
        let by_rho = 1.0 - inv_sqrt_q;
        let (ua, vb) = (u * self.inv_a2, v * self.inv_b2);
        let dq_dx = 2.0 * (ua * self.cos - vb * self.sin);
        let dq_dy = 2.0 * (ua * self.sin + vb * self.cos);
        let d_cx = -(by_rho * dx / rho + by_q * dq_dx);
        let d_cy = -(by_rho * dy / rho + by_q * dq_dy);
        let (a, b) = (self.semi_major, self.semi_minor);
        let d_a = -2.0 * by_q * u * ua / a;
        let d_b = -2.0 * by_q * v * vb / b;
        let d_m = d_a - d_b;
        // ∂r/∂θ · ∂θ/∂e with the 1/|e| cancelled: ∂Q/∂θ = 2uv(1/a² − 1/b²) and
        // 1/a² − 1/b² = −4R|e|/(a²b²), ∂θ/∂e = (−sin 2θ, cos 2θ) / (2|e|).
        let turn = by_q * 2.0 * u * v * 2.0 * self.mean_r * self.inv_a2 * self.inv_b2;
        (
            residual,
            [
                d_cx,
                d_cy,
                d_a + d_b,
                d_m * self.cos2 + turn * self.sin2,
                d_m * self.sin2 - turn * self.cos2,
            ],
        )
    }

    /// [`Ellipse::radial_distance`].
    fn residual(&self, q: Point) -> f64 {
        let (dx, dy) = (q.0 - self.cx, q.1 - self.cy);
        let rho = (dx * dx + dy * dy).sqrt();
        if rho == 0.0 {
            return -1.0 / self.inv_b2.sqrt();
        }
        let (u, v) = (
            dx * self.cos + dy * self.sin,
            -dx * self.sin + dy * self.cos,
        );
        rho - rho / (u * u * self.inv_a2 + v * v * self.inv_b2).sqrt()
    }
}

/// Tukey's biweight tuning constant (95 % efficiency at Gaussian residuals).
const TUKEY_C: f64 = 4.685;

fn tukey(r: f64, scale: f64) -> f64 {
    let u = r / (TUKEY_C * scale);
    if u.abs() >= 1.0 {
        0.0
    } else {
        (1.0 - u * u).powi(2)
    }
}

/// Solves `a x = b` (5×5) by Gaussian elimination with partial pivoting.
pub(super) fn solve5(mut a: [[f64; 5]; 5], mut b: [f64; 5]) -> Option<[f64; 5]> {
    for col in 0..5 {
        let pivot = (col..5).max_by(|i, j| a[*i][col].abs().total_cmp(&a[*j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 || !a[pivot][col].is_finite() {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..5 {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (v, p) in a[row].iter_mut().zip(pivot_row).skip(col) {
                *v -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 5];
    for row in (0..5).rev() {
        let s: f64 = (row + 1..5).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// The weighted normal matrix `JᵀWJ` and `JᵀWr` at `p` (the analytic gradient), over the
/// free parameters; a fixed parameter's row and column are the identity's.
fn normal_equations(
    points: &[Point],
    weights: &[f64],
    p: &Params,
    free: Free,
) -> ([[f64; 5]; 5], [f64; 5]) {
    let n_free = match free {
        Free::All => 5,
        Free::CentreAndSize => 3,
    };
    let mut jtj = [[0.0; 5]; 5];
    let mut jtr = [0.0; 5];
    let at = Shape::of(p);
    for (q, w) in points.iter().zip(weights) {
        if *w <= 0.0 {
            continue;
        }
        let (r, j) = at.residual_and_gradient(*q);
        for a in 0..n_free {
            jtr[a] += w * j[a] * r;
            for b in 0..n_free {
                jtj[a][b] += w * j[a] * j[b];
            }
        }
    }
    for (k, row) in jtj.iter_mut().enumerate().skip(n_free) {
        row[k] = 1.0;
    }
    (jtj, jtr)
}

/// How much the residuals of neighbouring points (in the given order, weighted points
/// only) are correlated: the factor `1 + 2 Σ ρₖ` over lags 1–4, at least 1, by which the
/// variance of a mean over them exceeds that of independent points.
fn correlation_factor(residuals: &[f64]) -> f64 {
    let n = residuals.len();
    if n < 12 {
        return 1.0;
    }
    let mean = residuals.iter().sum::<f64>() / n as f64;
    let var = residuals.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n as f64;
    if var <= 0.0 {
        return 1.0;
    }
    let rho = |lag: usize| {
        residuals
            .windows(lag + 1)
            .map(|w| (w[0] - mean) * (w[lag] - mean))
            .sum::<f64>()
            / (n as f64 * var)
    };
    (1.0 + 2.0 * (1..=4).map(rho).sum::<f64>()).max(1.0)
}

/// Fits an ellipse to `points` from `start` (e.g. a direct algebraic fit), with robust
/// weights, changing the parameters `free` allows; the points' order is their order
/// around the ellipse (for the correlation of neighbours). `floor_px` is the least
/// residual scale assumed (the points' own sub-pixel precision), so a near-perfect fit does
/// not give every point but the best zero weight. `None` when fewer than six points carry
/// weight or the fit runs off.
pub fn robust_ellipse(
    points: &[Point],
    start: &Ellipse,
    floor_px: f64,
    free: Free,
) -> Option<RobustEllipse> {
    if points.len() < 6 {
        return None;
    }
    let mut p = to_params(start);
    let mut weights = vec![1.0; points.len()];
    let mut scale = floor_px;
    let reweight = |p: &Params, weights: &mut [f64], scale: &mut f64| {
        let shape = Shape::of(p);
        let residuals: Vec<f64> = points.iter().map(|q| shape.residual(*q)).collect();
        let mut abs: Vec<f64> = residuals.iter().map(|r| r.abs()).collect();
        *scale = (1.4826 * median(&mut abs)).max(floor_px);
        for (w, r) in weights.iter_mut().zip(&residuals) {
            *w = tukey(*r, *scale);
        }
        residuals
    };
    for iteration in 0..12 {
        reweight(&p, &mut weights, &mut scale);
        if weights.iter().filter(|w| **w > 0.0).count() < 6 {
            return None;
        }
        let (mut jtj, jtr) = normal_equations(points, &weights, &p, free);
        // A little damping keeps a step on a short arc from running off.
        for (k, row) in jtj.iter_mut().enumerate() {
            row[k] *= 1.0 + 1e-6;
        }
        let Some(step) = solve5(jtj, jtr.map(|v| -v)) else {
            break;
        };
        let limit = 0.25 * p[2].abs().max(1.0);
        let largest = step.iter().fold(0.0f64, |m, s| m.max(s.abs()));
        let shrink = if largest > limit {
            limit / largest
        } else {
            1.0
        };
        for (v, s) in p.iter_mut().zip(step) {
            *v += shrink * s;
        }
        if p[2] <= p[3].hypot(p[4]) || !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if iteration > 0 && largest < 1e-4 {
            break;
        }
    }
    let residuals = reweight(&p, &mut weights, &mut scale);
    let weighted: Vec<f64> = residuals
        .iter()
        .zip(&weights)
        .filter(|(_, w)| **w > 0.0)
        .map(|(r, _)| *r)
        .collect();
    let (jtj, _) = normal_equations(points, &weights, &p, free);
    let sum_w: f64 = weights.iter().sum();
    let n_free = if free == Free::All { 5.0 } else { 3.0 };
    let sigma2 = (residuals
        .iter()
        .zip(&weights)
        .map(|(r, w)| w * r * r)
        .sum::<f64>()
        / (sum_w - n_free).max(1.0))
    .max(floor_px * floor_px)
        * correlation_factor(&weighted);
    // The variances are diagonal entries of (JᵀWJ)⁻¹ σ²; the mean diameter is 2R.
    let variance = |k: usize| {
        let mut unit = [0.0; 5];
        unit[k] = 1.0;
        solve5(jtj, unit)
            .map(|col| col[k] * sigma2)
            .filter(|v| *v > 0.0)
    };
    let se = |v: Option<f64>| v.map_or(f64::INFINITY, f64::sqrt);
    Some(RobustEllipse {
        model: to_ellipse(&p),
        weights,
        scale_px: scale,
        diameter_se_px: 2.0 * se(variance(2)),
        centre_se_px: se(variance(0).zip(variance(1)).map(|(x, y)| 0.5 * (x + y))),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rng::SplitMix64;

    fn on_ellipse(
        e: &Ellipse,
        from_deg: f64,
        to_deg: f64,
        n: usize,
        noise: f64,
        seed: u64,
    ) -> Vec<Point> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|k| {
                let phi = (from_deg + (to_deg - from_deg) * k as f64 / n as f64).to_radians();
                let (u, v) = (phi.cos(), phi.sin());
                let r = e.radius_towards(u, v) + noise * rng.normal();
                (e.cx + r * u, e.cy + r * v)
            })
            .collect()
    }

    const RING: Ellipse = Ellipse {
        cx: 200.0,
        cy: 150.0,
        semi_major: 42.0,
        semi_minor: 39.5,
        angle_rad: 0.6,
    };

    #[test]
    fn the_standard_error_predicts_the_scatter_of_the_mean_diameter() {
        for (from, to) in [(0.0, 360.0), (-20.0, 200.0)] {
            let (mut fitted, mut predicted) = (Vec::new(), Vec::new());
            for seed in 0..300 {
                let pts = on_ellipse(&RING, from, to, 90, 0.5, seed);
                let start = Ellipse {
                    semi_major: 40.0,
                    semi_minor: 40.0,
                    ..RING
                };
                let fit = robust_ellipse(&pts, &start, 0.05, Free::All).unwrap();
                fitted.push(fit.model.mean_diameter());
                predicted.push(fit.diameter_se_px);
            }
            let n = fitted.len() as f64;
            let mean = fitted.iter().sum::<f64>() / n;
            let sd = (fitted.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            let se = predicted.iter().sum::<f64>() / n;
            assert!(
                (mean - RING.mean_diameter()).abs() < 0.05,
                "arc {from}..{to}: mean {mean}"
            );
            assert!(
                (sd / se - 1.0).abs() < 0.25,
                "arc {from}..{to}: sd {sd} predicted {se}"
            );
        }
    }

    #[test]
    fn points_off_the_ellipse_get_no_weight() {
        let mut pts = on_ellipse(&RING, 0.0, 360.0, 90, 0.3, 7);
        for k in [3, 4, 5, 40, 41] {
            pts[k].0 += 9.0;
        }
        let fit = robust_ellipse(
            &pts,
            &Ellipse {
                semi_major: 40.0,
                semi_minor: 40.0,
                ..RING
            },
            0.05,
            Free::All,
        )
        .unwrap();
        for k in [3, 4, 5, 40, 41] {
            assert_eq!(fit.weights[k], 0.0, "point {k}");
        }
        assert!(
            (fit.model.mean_diameter() - RING.mean_diameter()).abs() < 0.2,
            "{:?}",
            fit.model
        );
    }

    #[test]
    fn a_short_arc_leaves_the_diameter_uncertain() {
        let full = robust_ellipse(
            &on_ellipse(&RING, 0.0, 360.0, 90, 0.5, 1),
            &RING,
            0.05,
            Free::All,
        )
        .unwrap();
        let short = robust_ellipse(
            &on_ellipse(&RING, 200.0, 260.0, 30, 0.5, 1),
            &RING,
            0.05,
            Free::All,
        )
        .map_or(f64::INFINITY, |f| f.diameter_se_px);
        assert!(
            short > 20.0 * full.diameter_se_px,
            "{short} vs {}",
            full.diameter_se_px
        );
    }

    #[test]
    fn correlated_neighbours_widen_the_error() {
        // The same noise on runs of four neighbouring points: a quarter as many independent
        // samples, twice the standard error.
        let mut rng = SplitMix64::new(3);
        let mut pts = Vec::new();
        let mut shared = 0.0;
        for k in 0..120 {
            if k % 4 == 0 {
                shared = 0.5 * rng.normal();
            }
            let phi = (k as f64 * 3.0).to_radians();
            let (u, v) = (phi.cos(), phi.sin());
            let r = RING.radius_towards(u, v) + shared;
            pts.push((RING.cx + r * u, RING.cy + r * v));
        }
        let fit = robust_ellipse(&pts, &RING, 0.05, Free::All).unwrap();
        let independent = 2.0 * 0.5 / 120.0f64.sqrt();
        assert!(
            fit.diameter_se_px > 1.5 * independent,
            "{} vs {independent}",
            fit.diameter_se_px
        );
    }

    #[test]
    fn a_fit_of_centre_and_size_keeps_the_shape_and_predicts_its_centre_scatter() {
        let mut centres = Vec::new();
        let mut predicted = Vec::new();
        for seed in 0..300 {
            let pts = on_ellipse(&RING, 0.0, 360.0, 45, 0.5, 100 + seed);
            let start = Ellipse {
                cx: RING.cx + 1.0,
                cy: RING.cy - 0.5,
                ..RING
            };
            let fit = robust_ellipse(&pts, &start, 0.05, Free::CentreAndSize).unwrap();
            assert!((fit.model.semi_major - fit.model.semi_minor - 2.5).abs() < 1e-9);
            assert!((fit.model.angle_rad - RING.angle_rad).abs() < 1e-9);
            centres.push(fit.model.cx);
            predicted.push(fit.centre_se_px);
        }
        let n = centres.len() as f64;
        let mean = centres.iter().sum::<f64>() / n;
        let sd = (centres.iter().map(|c| (c - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let se = predicted.iter().sum::<f64>() / n;
        assert!((mean - RING.cx).abs() < 0.02, "{mean}");
        assert!((sd / se - 1.0).abs() < 0.25, "sd {sd} predicted {se}");
    }

    #[test]
    fn the_gradient_equals_central_differences_from_circles_to_long_ellipses() {
        const H: f64 = 1e-5;
        let mut rng = SplitMix64::new(7);
        // Exact circles, ellipses a hair from one, and elongated ones at any angle; points
        // on, inside and outside them, on every side.
        for p in [
            [40.0, 30.0, 20.0, 0.0, 0.0],
            [40.0, 30.0, 20.0, 1e-7, -1e-7],
            [12.0, -5.0, 35.0, 2.0, 0.5],
            [0.0, 0.0, 8.0, -1.5, 2.5],
            [100.0, 80.0, 60.0, 0.3, -9.0],
        ] {
            let shape = Shape::of(&p);
            for _ in 0..40 {
                let phi = rng.uniform() * std::f64::consts::TAU;
                let rho = p[2] * (0.5 + rng.uniform());
                let q = (p[0] + rho * phi.cos(), p[1] + rho * phi.sin());
                let (r, j) = shape.residual_and_gradient(q);
                assert!((r - shape.residual(q)).abs() < 1e-12);
                for k in 0..5 {
                    let (mut up, mut down) = (p, p);
                    up[k] += H;
                    down[k] -= H;
                    let numeric =
                        (Shape::of(&up).residual(q) - Shape::of(&down).residual(q)) / (2.0 * H);
                    assert!(
                        (j[k] - numeric).abs() < 1e-5,
                        "{p:?} at {q:?}, parameter {k}: {} vs {numeric}",
                        j[k]
                    );
                }
            }
        }
    }

    #[test]
    fn too_few_points_give_none() {
        assert!(
            robust_ellipse(
                &on_ellipse(&RING, 0.0, 360.0, 5, 0.1, 2),
                &RING,
                0.05,
                Free::All
            )
            .is_none()
        );
    }
}

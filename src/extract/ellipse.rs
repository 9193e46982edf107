//! Circle and ellipse fits to edge samples: algebraic fits (Kåsa circle; Halír–Flusser's
//! numerically stable form of Fitzgibbon's direct ellipse fit, on normalised coordinates),
//! a geometric refinement of the circle, a three-point RANSAC circle for choosing among
//! candidate samples, and iterative trimming for the final fits.
//!
//! One file past 600 lines (with its tests): conic fits to edge points, which share their
//! normalisation and residuals.

use crate::base::robust::median;

/// `(x, y)` in square pixels.
pub type Point = (f64, f64);

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    pub cx: f64,
    pub cy: f64,
    pub r: f64,
}

impl Circle {
    pub fn distance(&self, p: Point) -> f64 {
        // sqrt, not hypot: this is the inner loop of RANSAC and libm's hypot is slow.
        let (dx, dy) = (p.0 - self.cx, p.1 - self.cy);
        (dx * dx + dy * dy).sqrt() - self.r
    }

    /// The circle through three points, if they are not collinear.
    pub fn through(a: Point, b: Point, c: Point) -> Option<Circle> {
        let d = 2.0 * (a.0 * (b.1 - c.1) + b.0 * (c.1 - a.1) + c.0 * (a.1 - b.1));
        if d.abs() < 1e-9 {
            return None;
        }
        let sq = |p: Point| p.0 * p.0 + p.1 * p.1;
        let cx = (sq(a) * (b.1 - c.1) + sq(b) * (c.1 - a.1) + sq(c) * (a.1 - b.1)) / d;
        let cy = (sq(a) * (c.0 - b.0) + sq(b) * (a.0 - c.0) + sq(c) * (b.0 - a.0)) / d;
        let r = (a.0 - cx).hypot(a.1 - cy);
        r.is_finite().then_some(Circle { cx, cy, r })
    }
}

/// An ellipse: centre, semi-axes (`semi_major ≥ semi_minor`) and the direction of the
/// major axis in image coordinates (radians, 0..π, y pointing down).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ellipse {
    pub cx: f64,
    pub cy: f64,
    pub semi_major: f64,
    pub semi_minor: f64,
    pub angle_rad: f64,
}

impl Ellipse {
    pub fn from_circle(c: Circle) -> Self {
        Ellipse {
            cx: c.cx,
            cy: c.cy,
            semi_major: c.r,
            semi_minor: c.r,
            angle_rad: 0.0,
        }
    }

    /// Mean diameter, `semi_major + semi_minor`.
    pub fn mean_diameter(&self) -> f64 {
        self.semi_major + self.semi_minor
    }

    /// Signed distance along the ray from the centre (negative inside); close to the
    /// geometric distance for the near-circular ellipses fitted here.
    pub fn radial_distance(&self, p: Point) -> f64 {
        let (dx, dy) = (p.0 - self.cx, p.1 - self.cy);
        let r = (dx * dx + dy * dy).sqrt();
        if r == 0.0 {
            return -self.semi_minor;
        }
        r - self.radius_towards(dx / r, dy / r)
    }

    /// Distance from the centre to the ellipse in the direction `(ux, uy)` (unit).
    pub fn radius_towards(&self, ux: f64, uy: f64) -> f64 {
        let (c, s) = (self.angle_rad.cos(), self.angle_rad.sin());
        let (u, v) = (ux * c + uy * s, -ux * s + uy * c);
        1.0 / ((u / self.semi_major).powi(2) + (v / self.semi_minor).powi(2)).sqrt()
    }

    /// How far from `origin` (inside the ellipse) the ray along the unit vector `u` leaves
    /// it; `None` when `origin` is outside.
    pub fn ray_exit(&self, origin: Point, u: (f64, f64)) -> Option<f64> {
        let (c, s) = (self.angle_rad.cos(), self.angle_rad.sin());
        let (ox, oy) = (origin.0 - self.cx, origin.1 - self.cy);
        let (px, py) = (ox * c + oy * s, -ox * s + oy * c);
        let (dx, dy) = (u.0 * c + u.1 * s, -u.0 * s + u.1 * c);
        let (ia2, ib2) = (1.0 / self.semi_major.powi(2), 1.0 / self.semi_minor.powi(2));
        let qa = dx * dx * ia2 + dy * dy * ib2;
        let qb = 2.0 * (px * dx * ia2 + py * dy * ib2);
        let qc = px * px * ia2 + py * py * ib2 - 1.0;
        (qc <= 0.0 && qa > 0.0).then(|| (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa))
    }

    /// Where the vertical line at `x` enters and leaves the ellipse (`y_top < y_bottom`,
    /// image y pointing down); `None` beyond its sides.
    pub fn y_range_at(&self, x: f64) -> Option<(f64, f64)> {
        let (c, s) = (self.angle_rad.cos(), self.angle_rad.sin());
        let (a2, b2) = (self.semi_major.powi(2), self.semi_minor.powi(2));
        let dx = x - self.cx;
        // ((dx c + dy s)/a)² + ((−dx s + dy c)/b)² = 1, a quadratic in dy.
        let qa = s * s / a2 + c * c / b2;
        let qb = 2.0 * dx * c * s * (1.0 / a2 - 1.0 / b2);
        let qc = dx * dx * (c * c / a2 + s * s / b2) - 1.0;
        let disc = qb * qb - 4.0 * qa * qc;
        (disc >= 0.0 && qa > 0.0).then(|| {
            let root = disc.sqrt();
            (
                self.cy + (-qb - root) / (2.0 * qa),
                self.cy + (-qb + root) / (2.0 * qa),
            )
        })
    }

    /// Half the ellipse's extent across x and down y.
    pub fn half_extent(&self) -> (f64, f64) {
        let (a, b, t) = (self.semi_major, self.semi_minor, self.angle_rad);
        (
            (a * a * t.cos().powi(2) + b * b * t.sin().powi(2)).sqrt(),
            (a * a * t.sin().powi(2) + b * b * t.cos().powi(2)).sqrt(),
        )
    }
}

/// Kåsa's algebraic circle fit (least squares on `x² + y² + Dx + Ey + F = 0`).
pub fn fit_circle_algebraic(points: &[Point]) -> Option<Circle> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let (mut suu, mut svv, mut suv, mut suuu, mut svvv, mut suvv, mut svuu) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let (u, v) = (p.0 - mx, p.1 - my);
        suu += u * u;
        svv += v * v;
        suv += u * v;
        suuu += u * u * u;
        svvv += v * v * v;
        suvv += u * v * v;
        svuu += v * u * u;
    }
    let det = suu * svv - suv * suv;
    if det.abs() < 1e-12 {
        return None;
    }
    let b1 = 0.5 * (suuu + suvv);
    let b2 = 0.5 * (svvv + svuu);
    let uc = (b1 * svv - b2 * suv) / det;
    let vc = (suu * b2 - suv * b1) / det;
    let r = (uc * uc + vc * vc + (suu + svv) / n).sqrt();
    r.is_finite().then_some(Circle {
        cx: uc + mx,
        cy: vc + my,
        r,
    })
}

/// Geometric (orthogonal-distance) circle fit by Gauss–Newton from a starting circle.
pub fn refine_circle(points: &[Point], start: Circle) -> Circle {
    let mut c = start;
    for _ in 0..6 {
        // Normal equations of the residuals |p − c| − r in (cx, cy, r).
        let mut jtj = [[0.0f64; 3]; 3];
        let mut jtr = [0.0f64; 3];
        for p in points {
            let (dx, dy) = (p.0 - c.cx, p.1 - c.cy);
            let d = (dx * dx + dy * dy).sqrt().max(1e-9);
            let j = [-dx / d, -dy / d, -1.0];
            let res = d - c.r;
            for a in 0..3 {
                jtr[a] += j[a] * res;
                for b in 0..3 {
                    jtj[a][b] += j[a] * j[b];
                }
            }
        }
        let Some(step) = solve3(jtj, jtr.map(|v| -v)) else {
            break;
        };
        c = Circle {
            cx: c.cx + step[0],
            cy: c.cy + step[1],
            r: c.r + step[2],
        };
        if step.iter().all(|s| s.abs() < 1e-4) {
            break;
        }
    }
    c
}

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if d.abs() < 1e-300 || !d.is_finite() {
        return None;
    }
    let mut x = [0.0; 3];
    for (k, xk) in x.iter_mut().enumerate() {
        let mut m = a;
        for row in 0..3 {
            m[row][k] = b[row];
        }
        *xk = det(m) / d;
    }
    Some(x)
}

/// Direct least-squares ellipse fit (Halír & Flusser 1998), on coordinates centred and
/// scaled to unit RMS radius so the scatter matrices stay well conditioned. `None` when the
/// points do not determine an ellipse (fewer than 6, collinear, or a hyperbola fits best).
fn fit_ellipse_direct(points: &[Point]) -> Option<Ellipse> {
    if points.len() < 6 {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let scale = (points
        .iter()
        .map(|p| (p.0 - mx).powi(2) + (p.1 - my).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    if scale.is_nan() || scale <= 1e-9 {
        return None;
    }
    let mut s1 = [[0.0f64; 3]; 3];
    let mut s2 = [[0.0f64; 3]; 3];
    let mut s3 = [[0.0f64; 3]; 3];
    for p in points {
        let (x, y) = ((p.0 - mx) / scale, (p.1 - my) / scale);
        let d1 = [x * x, x * y, y * y];
        let d2 = [x, y, 1.0];
        for a in 0..3 {
            for b in 0..3 {
                s1[a][b] += d1[a] * d1[b];
                s2[a][b] += d1[a] * d2[b];
                s3[a][b] += d2[a] * d2[b];
            }
        }
    }
    let s3_inv = invert3(s3)?;
    // T = −S3⁻¹ S2ᵀ
    let mut t = [[0.0f64; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            t[a][b] = -(0..3).map(|k| s3_inv[a][k] * s2[b][k]).sum::<f64>();
        }
    }
    // M = S1 + S2 T, then C1⁻¹ M.
    let mut m = s1;
    for a in 0..3 {
        for b in 0..3 {
            m[a][b] += (0..3).map(|k| s2[a][k] * t[k][b]).sum::<f64>();
        }
    }
    let m = [
        [m[2][0] / 2.0, m[2][1] / 2.0, m[2][2] / 2.0],
        [-m[1][0], -m[1][1], -m[1][2]],
        [m[0][0] / 2.0, m[0][1] / 2.0, m[0][2] / 2.0],
    ];
    let mut best: Option<[f64; 3]> = None;
    for lambda in real_eigenvalues3(m) {
        let Some(v) = null_vector3(m, lambda) else {
            continue;
        };
        if 4.0 * v[0] * v[2] - v[1] * v[1] > 0.0 {
            best = Some(v);
            break;
        }
    }
    let a1 = best?;
    let a2: Vec<f64> = (0..3)
        .map(|r| (0..3).map(|k| t[r][k] * a1[k]).sum())
        .collect();
    let conic = [a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]];
    let e = conic_to_ellipse(conic)?;
    Some(Ellipse {
        cx: e.cx * scale + mx,
        cy: e.cy * scale + my,
        semi_major: e.semi_major * scale,
        semi_minor: e.semi_minor * scale,
        angle_rad: e.angle_rad,
    })
}

fn invert3(m: [[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |r: usize, k: usize| {
        let (r1, r2) = ((r + 1) % 3, (r + 2) % 3);
        let (k1, k2) = ((k + 1) % 3, (k + 2) % 3);
        m[r1][k1] * m[r2][k2] - m[r1][k2] * m[r2][k1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (r, row) in inv.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            *v = c(k, r) / det;
        }
    }
    Some(inv)
}

/// Real roots of the characteristic polynomial of a 3×3 matrix.
fn real_eigenvalues3(m: [[f64; 3]; 3]) -> Vec<f64> {
    // λ³ + a λ² + b λ + c = 0
    let tr = m[0][0] + m[1][1] + m[2][2];
    let minors = m[0][0] * m[1][1] - m[0][1] * m[1][0] + m[0][0] * m[2][2] - m[0][2] * m[2][0]
        + m[1][1] * m[2][2]
        - m[1][2] * m[2][1];
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let (a, b, c) = (-tr, minors, -det);
    let q = (a * a - 3.0 * b) / 9.0;
    let r = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
    if r * r < q * q * q {
        let theta = (r / q.powf(1.5)).clamp(-1.0, 1.0).acos();
        let s = -2.0 * q.sqrt();
        (0..3)
            .map(|k| s * ((theta + 2.0 * std::f64::consts::PI * k as f64) / 3.0).cos() - a / 3.0)
            .collect()
    } else {
        let big = -r.signum() * (r.abs() + (r * r - q * q * q).sqrt()).cbrt();
        let small = if big == 0.0 { 0.0 } else { q / big };
        vec![big + small - a / 3.0]
    }
}

/// A vector in the null space of `m − λI` (the cross product of its best pair of rows).
fn null_vector3(m: [[f64; 3]; 3], lambda: f64) -> Option<[f64; 3]> {
    let mut a = m;
    for (i, row) in a.iter_mut().enumerate() {
        row[i] -= lambda;
    }
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let candidates = [cross(a[0], a[1]), cross(a[0], a[2]), cross(a[1], a[2])];
    let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let best = candidates
        .into_iter()
        .max_by(|u, v| norm(u).total_cmp(&norm(v)))?;
    let n = norm(&best);
    (n > 1e-300).then(|| best.map(|x| x / n))
}

/// Centre, axes and angle of the conic `a x² + b xy + c y² + d x + e y + f = 0`.
fn conic_to_ellipse(k: [f64; 6]) -> Option<Ellipse> {
    let [a, b, c, d, e, f] = k;
    let den = 4.0 * a * c - b * b;
    if den <= 0.0 {
        return None;
    }
    let cx = (b * e - 2.0 * c * d) / den;
    let cy = (b * d - 2.0 * a * e) / den;
    let f0 = a * cx * cx + b * cx * cy + c * cy * cy + d * cx + e * cy + f;
    // Eigenvalues of [[a, b/2], [b/2, c]].
    let mean = (a + c) / 2.0;
    let diff = ((a - c) / 2.0).hypot(b / 2.0);
    let (l1, l2) = (mean - diff, mean + diff);
    let (s1, s2) = (-f0 / l1, -f0 / l2);
    if !(s1 > 0.0 && s2 > 0.0) {
        return None;
    }
    let (r1, r2) = (s1.sqrt(), s2.sqrt()); // r1 ≥ r2: the smaller eigenvalue is the major axis
    // Major axis direction: eigenvector of l1.
    let angle = if b.abs() < 1e-300 && (a - c).abs() < 1e-300 {
        0.0
    } else {
        (l1 - a).atan2(b / 2.0)
    };
    let angle = angle.rem_euclid(std::f64::consts::PI);
    Some(Ellipse {
        cx,
        cy,
        semi_major: r1,
        semi_minor: r2,
        angle_rad: angle,
    })
}

/// A fit after trimming: the model and which points it kept.
#[derive(Debug, Clone)]
pub struct Trimmed<M> {
    pub model: M,
    pub inliers: Vec<bool>,
    /// RMS radial residual of the kept points, px.
    pub rms_px: f64,
}

impl<M> Trimmed<M> {
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|k| **k).count()
    }
}

/// Fits an ellipse, then repeatedly drops points farther than `k`·MAD (at least
/// `floor_px`) and refits.
pub fn trimmed_ellipse(points: &[Point], k: f64, floor_px: f64) -> Option<Trimmed<Ellipse>> {
    let mut keep = vec![true; points.len()];
    let mut model = fit_ellipse_direct(points)?;
    for _ in 0..4 {
        let residuals: Vec<f64> = points.iter().map(|p| model.radial_distance(*p)).collect();
        let mut abs: Vec<f64> = residuals
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(r, _)| r.abs())
            .collect();
        let limit = (k * 1.4826 * median(&mut abs)).max(floor_px);
        let next: Vec<bool> = residuals.iter().map(|r| r.abs() <= limit).collect();
        let kept: Vec<Point> = points
            .iter()
            .zip(&next)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect();
        let changed = next != keep;
        keep = next;
        model = fit_ellipse_direct(&kept)?;
        if !changed {
            break;
        }
    }
    let kept: Vec<f64> = points
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(p, _)| model.radial_distance(*p).powi(2))
        .collect();
    let rms_px = (kept.iter().sum::<f64>() / kept.len().max(1) as f64).sqrt();
    Some(Trimmed {
        model,
        inliers: keep,
        rms_px,
    })
}

/// Candidate samples of one ray: `(point, strength)` pairs; at most one per ray is used.
pub type RayCandidates = Vec<(Point, f64)>;

/// Per ray, its strongest candidate within `tolerance_px` of `circle`, if any.
pub fn strongest_on_circle(
    rays: &[RayCandidates],
    circle: &Circle,
    tolerance_px: f64,
) -> Vec<Option<Point>> {
    rays.iter()
        .map(|cands| {
            cands
                .iter()
                .filter(|(p, _)| circle.distance(*p).abs() <= tolerance_px)
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(p, _)| *p)
        })
        .collect()
}

/// Chooses, among several candidate samples per ray, the circle that the most (strength-
/// weighted) rays agree with within `tolerance_px`, by three-point RANSAC over the rays'
/// strongest candidates. Deterministic: the sampling sequence is fixed.
pub fn ransac_circle(
    rays: &[RayCandidates],
    tolerance_px: f64,
    iterations: usize,
) -> Option<Circle> {
    let strongest: Vec<(usize, Point)> = rays
        .iter()
        .enumerate()
        .filter_map(|(i, c)| {
            c.iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(p, _)| (i, *p))
        })
        .collect();
    if strongest.len() < 3 {
        return None;
    }
    let all: Vec<(usize, Point)> = rays
        .iter()
        .enumerate()
        .flat_map(|(i, c)| c.iter().map(move |(p, _)| (i, *p)))
        .collect();
    // Hypotheses are scored on every other ray: half the cost, the same choice.
    let score = |circle: &Circle| -> f64 {
        rays.iter()
            .step_by(2)
            .map(|c| {
                c.iter()
                    .filter(|(p, _)| circle.distance(*p).abs() <= tolerance_px)
                    .map(|(_, s)| *s)
                    .fold(0.0, f64::max)
            })
            .sum()
    };
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = |n: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    let total: f64 = rays
        .iter()
        .step_by(2)
        .map(|c| c.iter().map(|(_, s)| *s).fold(0.0, f64::max))
        .sum();
    let mut best: Option<(f64, Circle)> = None;
    for it in 0..iterations {
        // Stop early once most of the rays' strength agrees.
        if best.as_ref().is_some_and(|(s, _)| *s >= 0.85 * total) {
            break;
        }
        // Half the hypotheses from the strongest candidates, half from any candidate.
        let pool = if it % 2 == 0 { &strongest } else { &all };
        let (a, b, c) = (
            pool[next(pool.len())],
            pool[next(pool.len())],
            pool[next(pool.len())],
        );
        if a.0 == b.0 || b.0 == c.0 || a.0 == c.0 {
            continue;
        }
        let Some(circle) = Circle::through(a.1, b.1, c.1) else {
            continue;
        };
        let s = score(&circle);
        if best.as_ref().is_none_or(|(bs, _)| s > *bs) {
            best = Some((s, circle));
        }
    }
    best.map(|(_, c)| c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rng::SplitMix64;

    fn ellipse_points(
        e: &Ellipse,
        n: usize,
        from: f64,
        to: f64,
        noise: f64,
        seed: u64,
    ) -> Vec<Point> {
        let mut rng = SplitMix64::new(seed);
        let (c, s) = (e.angle_rad.cos(), e.angle_rad.sin());
        (0..n)
            .map(|i| {
                let t = from + (to - from) * i as f64 / n as f64;
                let (u, v) = (e.semi_major * t.cos(), e.semi_minor * t.sin());
                (
                    e.cx + u * c - v * s + noise * rng.normal(),
                    e.cy + u * s + v * c + noise * rng.normal(),
                )
            })
            .collect()
    }

    fn angle_diff(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(std::f64::consts::PI);
        d.min(std::f64::consts::PI - d)
    }

    #[test]
    fn exact_conic_is_recovered() {
        let truth = Ellipse {
            cx: 312.4,
            cy: 201.7,
            semi_major: 33.0,
            semi_minor: 29.5,
            angle_rad: 0.7,
        };
        let fit = fit_ellipse_direct(&ellipse_points(
            &truth,
            60,
            0.0,
            std::f64::consts::TAU,
            0.0,
            1,
        ))
        .unwrap();
        assert!((fit.cx - truth.cx).abs() < 1e-6 && (fit.cy - truth.cy).abs() < 1e-6);
        assert!((fit.semi_major - truth.semi_major).abs() < 1e-6);
        assert!((fit.semi_minor - truth.semi_minor).abs() < 1e-6);
        assert!(angle_diff(fit.angle_rad, truth.angle_rad) < 1e-6);
    }

    #[test]
    fn noisy_full_ellipse_diameter_within_a_twentieth_of_a_pixel() {
        let truth = Ellipse {
            cx: 100.0,
            cy: 90.0,
            semi_major: 32.0,
            semi_minor: 30.0,
            angle_rad: 2.0,
        };
        for seed in 0..10 {
            let pts = ellipse_points(&truth, 120, 0.0, std::f64::consts::TAU, 0.2, seed);
            let fit = fit_ellipse_direct(&pts).unwrap();
            assert!(
                (fit.mean_diameter() - truth.mean_diameter()).abs() < 0.05,
                "{fit:?}"
            );
            assert!(angle_diff(fit.angle_rad, truth.angle_rad) < 0.1);
        }
    }

    #[test]
    fn partial_arc_and_outliers_are_handled_by_trimming() {
        let truth = Ellipse {
            cx: 50.0,
            cy: 60.0,
            semi_major: 40.0,
            semi_minor: 38.0,
            angle_rad: 0.3,
        };
        // A 240° arc (the top cut by a lid) plus 15 % wild points.
        let mut pts = ellipse_points(&truth, 100, 0.5, 0.5 + 4.19, 0.15, 3);
        let mut rng = SplitMix64::new(9);
        for _ in 0..15 {
            pts.push((50.0 + 30.0 * rng.normal(), 60.0 + 30.0 * rng.normal()));
        }
        let fit = trimmed_ellipse(&pts, 3.0, 0.5).unwrap();
        assert!(
            (fit.model.mean_diameter() - truth.mean_diameter()).abs() < 0.3,
            "{:?}",
            fit.model
        );
        assert!(fit.inliers[..100].iter().filter(|k| **k).count() >= 95);
    }

    #[test]
    fn degenerate_inputs_give_none() {
        assert!(fit_ellipse_direct(&[(0.0, 0.0); 10]).is_none());
        let line: Vec<Point> = (0..20).map(|i| (i as f64, 2.0 * i as f64)).collect();
        assert!(fit_ellipse_direct(&line).is_none());
        assert!(fit_ellipse_direct(&[(1.0, 2.0), (3.0, 4.0)]).is_none());
        assert!(fit_circle_algebraic(&line[..2]).is_none());
        let nan = vec![(f64::NAN, 1.0); 10];
        assert!(fit_ellipse_direct(&nan).is_none());
    }

    #[test]
    fn circle_fits_agree_with_truth() {
        let truth = Ellipse::from_circle(Circle {
            cx: 10.0,
            cy: -4.0,
            r: 95.0,
        });
        let pts = ellipse_points(&truth, 90, 0.0, std::f64::consts::TAU, 0.3, 5);
        let algebraic = fit_circle_algebraic(&pts).unwrap();
        let geometric = refine_circle(&pts, algebraic);
        assert!((geometric.r - 95.0).abs() < 0.1, "{geometric:?}");
        assert!((geometric.cx - 10.0).abs() < 0.1 && (geometric.cy + 4.0).abs() < 0.1);
    }

    #[test]
    fn ransac_picks_the_ring_over_a_line_and_a_ghost() {
        // Each ray: the ring at r = 30, a brighter straight line (y = 5), a faint ghost at 12.
        let rays: Vec<RayCandidates> = (0..90)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / 90.0;
                let (c, s) = (t.cos(), t.sin());
                let mut cands = vec![((30.0 * c, 30.0 * s), 0.5), ((12.0 * c, 12.0 * s), 0.1)];
                if s.abs() > 0.2 {
                    let r = 5.0 / s;
                    if r > 0.0 && r < 40.0 {
                        cands.push(((r * c, r * s), 0.9));
                    }
                }
                cands
            })
            .collect();
        let c = ransac_circle(&rays, 2.0, 200).unwrap();
        assert!(
            (c.r - 30.0).abs() < 0.5 && c.cx.abs() < 0.5 && c.cy.abs() < 0.5,
            "{c:?}"
        );
    }
}

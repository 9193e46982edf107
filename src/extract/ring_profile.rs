//! The ring's ridge across its width, ray by ray: the fine pass of the ring's fit.
//!
//! Each ray runs normal to a first fit from its own centre, sampled in fine steps across a
//! window that covers the ridge (each sample the mean of three across the ray, so every
//! pixel of the ring's band is read). Away from the pupil's edge the line through the
//! window's two ends is taken away (the background is not flat: fundus glow, a crescent)
//! and a least-squares parabola finds the peak, and the width at half height the ridge's
//! width. Where the pupil's edge rises inside the window (a ring close to the edge, a
//! blurred edge), the window stops at the edge's middle; where the instrument's ghost ring
//! runs beside the ring, its ridge is in the window. Those profiles are fitted as a
//! constant, a slope or the edge's rise (an erf of the edge's measured width, at the
//! pupil's fitted edge), the ghost's ridge and the ring's Gaussian ridge, whose place is
//! found by golden-section search: the edge then neither pulls the peak outwards nor
//! hides the ring, and the ghost does not pull it towards itself.
//!
//! Past 600 lines with its tests: one job, reading one ridge's place and width off the
//! profiles across it; the sampling, the plain peak and the modelled peak share the rays.

use super::ellipse::{Circle, Ellipse, Point};
use super::pupil::PupilFit;
use super::rays::{local_maxima, unit_rays};

/// The vertex of the least-squares parabola through samples `ys` at `x0 + j·step`, if it
/// is a maximum.
pub(super) fn parabola_peak(x0: f64, step: f64, ys: &[f32]) -> Option<f64> {
    let n = ys.len() as f64;
    let mid = (n - 1.0) / 2.0;
    let (mut s2, mut s3, mut s4, mut sy, mut sxy, mut sxxy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (j, y) in ys.iter().enumerate() {
        let (u, y) = (j as f64 - mid, f64::from(*y));
        let u2 = u * u;
        s2 += u2;
        s3 += u2 * u;
        s4 += u2 * u2;
        sy += y;
        sxy += u * y;
        sxxy += u2 * y;
    }
    // y = a u² + b u + c, u in steps from the window's middle.
    let m = [[s4, s3, s2], [s3, s2, 0.0], [s2, 0.0, n]];
    let rhs = [sxxy, sxy, sy];
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    if d.abs() < 1e-18 {
        return None;
    }
    let col = |k: usize| {
        let mut c = m;
        for r in 0..3 {
            c[r][k] = rhs[r];
        }
        det(c) / d
    };
    let (a, b) = (col(0), col(1));
    (a < 0.0).then(|| x0 + (mid - b / (2.0 * a)) * step)
}

/// The fine pass over one ring: its rays and how it samples and reads them.
pub(super) struct FinePass<'a> {
    pupil: &'a PupilFit,
    rays: usize,
    /// The pupil edge's width (standard deviation of its rise), square px.
    edge_sd: f64,
    glint_level: f32,
    min_prominence: f32,
    /// The ridge's width as first estimated, square px.
    width_px: f64,
    /// Sample step across the ridge, how far either side of it, and the parabola's half
    /// window (samples).
    step: f64,
    reach: f64,
    samples: usize,
    peak_half: usize,
    /// The matched filter's taps (a Gaussian of the ridge's first width, summing to one)
    /// and its width, px.
    kernel: Vec<f32>,
    kernel_sd_px: f64,
    /// The ghost ring in this frame.
    ghost: Option<Circle>,
}

/// `out` = `p` convolved with the symmetric `kernel` (ends repeated).
fn matched(p: &[f32], kernel: &[f32], out: &mut Vec<f32>) {
    let half = kernel.len() / 2;
    let last = p.len().saturating_sub(1);
    let clamped = |i: usize| {
        kernel
            .iter()
            .enumerate()
            .map(|(k, w)| w * p[(i + k).saturating_sub(half).min(last)])
            .sum::<f32>()
    };
    // Where the kernel lies wholly inside the profile no index needs clamping: the same
    // products summed in the same order, over a plain window (the hot loop of the pass).
    let inner = half.min(p.len())..p.len().saturating_sub(half).max(half.min(p.len()));
    out.clear();
    out.extend((0..inner.start).map(clamped));
    out.extend(inner.clone().map(|i| {
        kernel
            .iter()
            .zip(&p[i - half..i - half + kernel.len()])
            .map(|(w, v)| w * v)
            .sum::<f32>()
    }));
    out.extend((inner.end..p.len()).map(clamped));
}

/// What a fine pass saw.
pub(super) struct FinePoints {
    pub(super) points: Vec<Point>,
    /// Each ridge's width (standard deviation from its full width at half height), px,
    /// where the ridge was read clear of the pupil's edge.
    pub(super) widths: Vec<f64>,
    pub(super) hidden_by_lid: usize,
    pub(super) hidden_by_edge: usize,
}

/// How far from `origin` the ray along the unit vector `u` meets circle `c` going out
/// (the far crossing when `origin` is inside it, the near one when outside).
fn circle_exit(c: &Circle, origin: Point, u: (f64, f64)) -> Option<f64> {
    let (ox, oy) = (origin.0 - c.cx, origin.1 - c.cy);
    let b = ox * u.0 + oy * u.1;
    let q = ox * ox + oy * oy - c.r * c.r;
    let disc = b * b - q;
    if disc < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    [-b - root, -b + root].into_iter().find(|t| *t > 0.0)
}

/// The full width at half height of the peak at `i` of a profile whose background is
/// zero, in samples (linear interpolation at the crossings); `None` when a side does not
/// fall to half within the profile.
fn full_width_at_half(s: &[f32], i: usize) -> Option<f64> {
    let half = 0.5 * s[i];
    if half <= 0.0 {
        return None;
    }
    // Where the profile falls below half between sample `j` and its inner neighbour.
    let at = |j: usize, inner: usize| {
        j as f64 + (inner as f64 - j as f64) * f64::from((half - s[j]) / (s[inner] - s[j]))
    };
    let left = (0..i).rev().find(|&j| s[j] < half).map(|j| at(j, j + 1))?;
    let right = (i + 1..s.len())
        .find(|&j| s[j] < half)
        .map(|j| at(j, j - 1))?;
    Some(right - left)
}

/// Fills runs of NaN no longer than `longest` samples by the line between their
/// neighbours (a run at an end takes the nearest value); false when a longer run, or no
/// value at all, is left.
fn fill_short_gaps(v: &mut [f32], longest: usize) -> bool {
    let n = v.len();
    let mut i = 0;
    while i < n {
        if !v[i].is_nan() {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && v[i].is_nan() {
            i += 1;
        }
        if i - start > longest {
            return false;
        }
        match (start.checked_sub(1).map(|k| v[k]), v.get(i).copied()) {
            (Some(a), Some(b)) => {
                let len = (i - start + 1) as f32;
                for (j, x) in v[start..i].iter_mut().enumerate() {
                    *x = a + (b - a) * (j + 1) as f32 / len;
                }
            }
            (Some(a), None) => v[start..i].fill(a),
            (None, Some(b)) => v[start..i].fill(b),
            (None, None) => return false,
        }
    }
    true
}

/// The standard normal distribution function (Abramowitz & Stegun 7.1.26 for erf, error
/// below 1.5e-7).
fn normal_cdf(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    0.5 * (1.0 + if z < 0.0 { -erf } else { erf })
}

/// What else shapes a ray's profile near the ridge, placed from the pupil's and the
/// ghost's fits.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Neighbours {
    /// The pupil's edge: where it rises (its middle) and its width.
    edge: Option<(f64, f64)>,
    /// The instrument's ghost ring: where its ridge is.
    ghost_r: Option<f64>,
}

/// The fixed basis functions of [`ridge_in_model`] on the samples `r`: a constant, then a
/// slope or the edge's rise, then the ghost's ridge.
fn fixed_basis(r: &[f64], step: f64, sigma: f64, near: Neighbours) -> Vec<Vec<f64>> {
    let n = r.len();
    let middle = 0.5 * (r[0] + r[n - 1]);
    let mut fixed: Vec<Vec<f64>> = vec![vec![1.0; n]];
    match near.edge {
        Some((edge_r, edge_sd)) => fixed.push(
            r.iter()
                .map(|x| normal_cdf((x - edge_r) / edge_sd.max(0.3)))
                .collect(),
        ),
        None => fixed.push(r.iter().map(|x| (x - middle) / (n as f64 * step)).collect()),
    }
    if let Some(g) = near.ghost_r {
        let inv = 1.0 / (2.0 * sigma * sigma);
        fixed.push(r.iter().map(|x| (-(x - g).powi(2) * inv).exp()).collect());
    }
    fixed
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p * q).sum()
}

/// The ring's ridge on a profile, its place free: the least-squares fit of the fixed basis
/// and a Gaussian ridge at `mu`. The fixed columns are made orthonormal once (modified
/// Gram–Schmidt) and the profile's fixed part taken away, so each trial place costs the
/// ridge's projections rather than a 5×5 solve (the golden section tries 20 of them).
struct RidgeModel {
    r0: f64,
    step: f64,
    sigma: f64,
    basis: Vec<Vec<f64>>,
    /// The profile less its fixed part, and its sum of squares.
    rest: Vec<f64>,
    rest_ss: f64,
    ridge: Vec<f64>,
}

impl RidgeModel {
    /// `None` when the fixed basis is degenerate on these samples.
    fn new(profile: &[f32], (r0, step): (f64, f64), sigma: f64, near: Neighbours) -> Option<Self> {
        let n = profile.len();
        if n < 2 {
            return None;
        }
        let r: Vec<f64> = (0..n).map(|j| r0 + j as f64 * step).collect();
        let mut basis: Vec<Vec<f64>> = Vec::new();
        for mut column in fixed_basis(&r, step, sigma, near) {
            for q in &basis {
                let d = dot(&column, q);
                column.iter_mut().zip(q).for_each(|(c, q)| *c -= d * q);
            }
            let norm2 = dot(&column, &column);
            if norm2.is_nan() || norm2 <= 1e-12 {
                return None;
            }
            let inv = norm2.sqrt().recip();
            column.iter_mut().for_each(|c| *c *= inv);
            basis.push(column);
        }
        let mut rest: Vec<f64> = profile.iter().map(|v| f64::from(*v)).collect();
        for q in &basis {
            let d = dot(&rest, q);
            rest.iter_mut().zip(q).for_each(|(c, q)| *c -= d * q);
        }
        Some(RidgeModel {
            r0,
            step,
            sigma,
            rest_ss: dot(&rest, &rest),
            rest,
            basis,
            ridge: vec![0.0; n],
        })
    }

    /// The residual sum of squares and the ridge's amplitude with the ridge at `mu`.
    fn fit(&mut self, mu: f64) -> Option<(f64, f64)> {
        // The Gaussian along the samples by its ratio recurrence: three exponentials, not
        // one a sample.
        let (r0, step) = (self.r0, self.step);
        let inv = 1.0 / (2.0 * self.sigma * self.sigma);
        let mut g = (-(r0 - mu).powi(2) * inv).exp();
        let mut ratio = (-(2.0 * (r0 - mu) * step + step * step) * inv).exp();
        let factor = (-2.0 * step * step * inv).exp();
        for v in self.ridge.iter_mut() {
            *v = g;
            g *= ratio;
            ratio *= factor;
        }
        // The ridge's part outside the fixed span, and its projection on the profile's.
        let along: f64 = self.basis.iter().map(|q| dot(&self.ridge, q).powi(2)).sum();
        let apart = dot(&self.ridge, &self.ridge) - along;
        if apart.is_nan() || apart <= 1e-12 {
            return None;
        }
        let shared = dot(&self.ridge, &self.rest);
        Some((self.rest_ss - shared * shared / apart, shared / apart))
    }
}

/// Where a ridge of width `sigma` peaks on `profile` (samples at `r0 + j·step`): least
/// squares of a constant, a slope (when no edge is in the window), the pupil edge's rise
/// (an erf), the ghost's ridge and the ring's ridge (Gaussians of width `sigma`), the
/// ring's centre by golden-section search over `around ± reach`. `None` when the best
/// ridge is fainter than `least` or at the search's end.
fn ridge_in_model(
    profile: &[f32],
    samples_at: (f64, f64),
    sigma: f64,
    near: Neighbours,
    (around, reach): (f64, f64),
    least: f32,
) -> Option<f64> {
    let mut model = RidgeModel::new(profile, samples_at, sigma, near)?;
    let mut fit = |mu: f64| model.fit(mu);
    let mut ss = |mu: f64| fit(mu).map_or(f64::INFINITY, |f| f.0);
    let (mut lo, mut hi) = (around - reach, around + reach);
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let (mut a, mut b) = (hi - golden * (hi - lo), lo + golden * (hi - lo));
    let (mut fa, mut fb) = (ss(a), ss(b));
    // 18 steps: the bracket of 3 px narrowed to a few thousandths.
    for _ in 0..18 {
        if fa < fb {
            hi = b;
            (b, fb) = (a, fa);
            a = hi - golden * (hi - lo);
            fa = ss(a);
        } else {
            lo = a;
            (a, fa) = (b, fb);
            b = lo + golden * (hi - lo);
            fb = ss(b);
        }
    }
    let mu = 0.5 * (lo + hi);
    let (_, amplitude) = fit(mu)?;
    (amplitude >= f64::from(least) && (mu - around).abs() < 0.95 * reach).then_some(mu)
}

/// One ray of the fine pass: its direction, the first fit's radius on it, and where the
/// pupil's edge and the ghost's ridge are on it when inside the window.
struct Ray {
    u: (f64, f64),
    re: f64,
    /// What the profile is modelled with, when either is within the window.
    near: Neighbours,
}

impl<'a> FinePass<'a> {
    /// The pass over `pupil`'s ring with ridges of about `width_px`; `ghost`, the
    /// instrument's ghost ring as this frame shows it.
    pub(super) fn new(
        pupil: &'a PupilFit,
        (rays, width_px): (usize, f64),
        (glint_level, min_prominence): (f32, f32),
        ghost: Option<Circle>,
    ) -> Self {
        // A quarter pixel across a sharp ridge, half a pixel across a blurred one (its
        // parabola spans more samples either way).
        let step = (width_px / 6.0).clamp(0.25, 0.5);
        let reach = 3.0 + 2.0 * width_px;
        let kernel_sd_px = 0.7 * width_px;
        let taps = (2.0 * kernel_sd_px / step).ceil() as i64;
        let mut kernel: Vec<f32> = (-taps..=taps)
            .map(|k| {
                (-(k as f64 * step).powi(2) / (2.0 * kernel_sd_px * kernel_sd_px)).exp() as f32
            })
            .collect();
        let total: f32 = kernel.iter().sum();
        kernel.iter_mut().for_each(|w| *w /= total);
        FinePass {
            kernel,
            kernel_sd_px,
            ghost,
            pupil,
            rays,
            edge_sd: pupil.edge_width_px.unwrap_or(1.0),
            glint_level,
            min_prominence,
            width_px,
            step,
            reach,
            samples: (2.0 * reach / step) as usize + 1,
            peak_half: ((width_px.max(1.0) * 0.8 / step) as usize).clamp(4, 24),
        }
    }

    /// Samples the profile of ray `u` from `around`'s centre at radii `lo + j·step`,
    /// `count` of them. A sample the overlay hides (a reticle line crossing the ray) takes
    /// the line between its neighbours when the gap is short, as outside the frame or
    /// over a longer gap the ray is not read (`None`).
    fn profile(
        &self,
        around: &Ellipse,
        u: (f64, f64),
        (lo, count): (f64, usize),
        sample: &impl Fn(f64, f64) -> Option<f32>,
    ) -> Option<Vec<f32>> {
        // Each sample the mean of three across the ray, spread over the gap to the next
        // ray: every pixel of the ring's band is read once, not one in two or three (the
        // sensor's noise is independent from pixel to pixel).
        let re = around.radius_towards(u.0, u.1);
        let across = (std::f64::consts::TAU * re / self.rays as f64 / 3.0).min(1.5);
        let (tx, ty) = (-u.1 * across, u.0 * across);
        let mut raw: Vec<f32> = (0..count)
            .map(|i| {
                let r = lo + i as f64 * self.step;
                let (x, y) = (around.cx + r * u.0, around.cy + r * u.1);
                let taps = [sample(x - tx, y - ty), sample(x, y), sample(x + tx, y + ty)];
                let n = taps.iter().flatten().count();
                if n == 0 {
                    f32::NAN
                } else {
                    taps.iter().flatten().sum::<f32>() / n as f32
                }
            })
            .collect();
        fill_short_gaps(
            &mut raw,
            ((2.0f64).max(0.5 * self.width_px) / self.step) as usize,
        )
        .then_some(raw)
    }

    /// The ridge's peak on a clear ray's profile (the whole window inside the pupil, clear
    /// of its edge), and the ridge's width there.
    fn clear_peak(&self, raw: &mut [f32], lo: f64, s: &mut Vec<f32>) -> Option<(f64, Option<f64>)> {
        // The pupil's background is not flat (fundus glow, a crescent): a ridge on a slope
        // peaks off its centre, the more so the wider and fainter it is. The line through
        // the window's two ends is taken away first.
        let k = (self.samples / 8).max(2);
        let (left, right) = (
            raw[..k].iter().sum::<f32>() / k as f32,
            raw[self.samples - k..].iter().sum::<f32>() / k as f32,
        );
        let slope = (right - left) / (self.samples - k) as f32;
        for (i, v) in raw.iter_mut().enumerate() {
            *v -= left + slope * (i as f32 - 0.5 * (k - 1) as f32);
        }
        // Matched to the ridge: smoothed by a Gaussian of its width, the profile has one
        // clear peak even in heavy noise, and the vertex of a parabola through that peak
        // is the ridge's centre (unlike the nearest of several noise peaks).
        matched(raw, &self.kernel, s);
        let mid = self.samples / 2;
        let &(i, v) = local_maxima(s, f32::MIN, 3)
            .iter()
            .min_by_key(|(i, _)| i.abs_diff(mid))?;
        let floor = s.iter().copied().fold(f32::MAX, f32::min);
        if v - floor < 0.5 * self.min_prominence {
            return None;
        }
        let (a, b) = (
            i.saturating_sub(self.peak_half),
            (i + self.peak_half + 1).min(s.len()),
        );
        let r0 = lo + i as f64 * self.step;
        let r = parabola_peak(lo + a as f64 * self.step, self.step, &s[a..b])
            .filter(|r| (r - r0).abs() <= 1.0)?;
        // The smoothing added its own width in quadrature.
        let width = full_width_at_half(s, i).map(|fwhm| {
            let sd = fwhm / 2.3548 * self.step;
            (sd * sd - self.kernel_sd_px.powi(2)).max(0.0).sqrt()
        });
        Some((r, width))
    }

    /// The ridge's peak on each ray around `around`, read through `sample`.
    pub(super) fn points(
        &self,
        around: &Ellipse,
        sample: impl Fn(f64, f64) -> Option<f32>,
    ) -> FinePoints {
        let p = &self.pupil.ellipse;
        let mut seen = FinePoints {
            points: Vec::with_capacity(self.rays),
            widths: Vec::with_capacity(self.rays),
            hidden_by_lid: 0,
            hidden_by_edge: 0,
        };
        // Where the edge's rise begins before its middle: two of its widths and a pixel.
        let rise = 1.0 + 2.0 * self.edge_sd;
        // First every ray's profile: clear, beside the edge, or not to be read.
        let mut read: Vec<Option<(Ray, Vec<f32>)>> = Vec::with_capacity(self.rays);
        let mut glint = vec![false; self.rays];
        for (k, u) in unit_rays(self.rays).enumerate() {
            let re = around.radius_towards(u.0, u.1);
            let lo = re - self.reach;
            // The whole window across the ridge must be in view below the lid, and inside
            // the pupil.
            let near = (around.cx + lo * u.0, around.cy + lo * u.1);
            let far = (
                around.cx + (re + self.reach) * u.0,
                around.cy + (re + self.reach) * u.1,
            );
            if self
                .pupil
                .lid
                .is_some_and(|lid| lid.occludes(far, 1.0) || lid.occludes(near, 1.0))
            {
                seen.hidden_by_lid += 1;
                read.push(None);
                continue;
            }
            let Some(edge_r) = p.ray_exit((around.cx, around.cy), u) else {
                seen.hidden_by_edge += 1;
                read.push(None);
                continue;
            };
            let edge = if re + self.reach <= edge_r - rise {
                None
            } else if re + self.width_px <= edge_r {
                Some((edge_r, self.edge_sd))
            } else {
                seen.hidden_by_edge += 1;
                read.push(None);
                continue;
            };
            // The ghost's ridge when it is in the window but not on the ring's (a ghost
            // within half a width of the ring shifts its peak by little, and the two could
            // not be told apart).
            let ghost_r = self
                .ghost
                .and_then(|g| circle_exit(&g, (around.cx, around.cy), u))
                .filter(|g| {
                    let apart = (g - re).abs();
                    apart < self.reach && apart > 0.5 * self.width_px
                });
            let ray = Ray {
                u,
                re,
                near: Neighbours { edge, ghost_r },
            };
            let count = edge.map_or(self.samples, |(e, _)| ((e - lo) / self.step) as usize + 1);
            let profile = self.profile(around, u, (lo, count), &sample);
            glint[k] = profile
                .as_ref()
                .is_some_and(|v| v.iter().any(|x| *x > self.glint_level));
            read.push(profile.map(|v| (ray, v)));
        }
        // A glint's blurred flank reaches past the rays that cross its core: the rays
        // within the ridge's reach of a glint's ray are left out too.
        let spacing = std::f64::consts::TAU * around.mean_diameter() / 2.0 / self.rays as f64;
        let spread = ((self.reach / spacing.max(0.5)).ceil() as usize).min(self.rays / 4);
        let near_glint =
            |k: usize| (0..=2 * spread).any(|d| glint[(k + self.rays + d - spread) % self.rays]);
        let mut s = Vec::new();
        let mut modelled = Vec::new();
        // (ray index, point): put back in order around the ring at the end.
        let mut found: Vec<(usize, Point)> = Vec::with_capacity(self.rays);
        for (k, entry) in read.into_iter().enumerate() {
            let Some((ray, mut raw)) = entry else {
                continue;
            };
            if near_glint(k) {
                continue;
            }
            if ray.near.edge.is_some() || ray.near.ghost_r.is_some() {
                modelled.push((k, ray, raw));
                continue;
            }
            let lo = ray.re - self.reach;
            if let Some((r, width)) = self.clear_peak(&mut raw, lo, &mut s) {
                found.push((k, (around.cx + r * ray.u.0, around.cy + r * ray.u.1)));
                seen.widths.extend(width);
            }
        }
        // The rays beside the edge or the ghost, with the width the clear rays measured.
        let sigma = if seen.widths.len() >= 8 {
            crate::base::robust::high_median(&mut seen.widths.clone())
        } else {
            self.width_px
        };
        for (k, ray, raw) in modelled {
            let lo = ray.re - self.reach;
            if let Some(r) = ridge_in_model(
                &raw,
                (lo, self.step),
                sigma,
                ray.near,
                (ray.re, 1.5),
                0.5 * self.min_prominence,
            ) {
                found.push((k, (around.cx + r * ray.u.0, around.cy + r * ray.u.1)));
            }
        }
        found.sort_by_key(|(k, _)| *k);
        seen.points = found.into_iter().map(|(_, q)| q).collect();
        seen
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matched_filter_equals_the_clamped_convolution_at_every_length() {
        let kernel = [0.1f32, 0.2, 0.4, 0.2, 0.1];
        for len in 0usize..12 {
            let p: Vec<f32> = (0..len).map(|i| ((i * 7) % 5) as f32 * 0.3 - 0.2).collect();
            let mut out = Vec::new();
            matched(&p, &kernel, &mut out);
            // The reference: every tap's index clamped to the profile.
            let last = len.saturating_sub(1);
            let reference: Vec<f32> = (0..len)
                .map(|i| {
                    kernel
                        .iter()
                        .enumerate()
                        .map(|(k, w)| w * p[(i + k).saturating_sub(2).min(last)])
                        .sum::<f32>()
                })
                .collect();
            assert_eq!(out, reference, "length {len}");
        }
    }

    #[test]
    fn the_ridge_beside_an_edge_is_found_where_it_is_and_a_parabola_would_not() {
        // A ridge of width 2.5 at 40 on a background of 0.15, the pupil's edge (width 2)
        // rising by 0.3 at 44; the window ends at the edge's middle.
        let (r0, step) = (30.0, 0.25);
        let profile: Vec<f32> = (0..57)
            .map(|j| {
                let r = r0 + j as f64 * step;
                (0.15
                    + 0.1 * (-(r - 40.0f64).powi(2) / (2.0 * 2.5 * 2.5)).exp()
                    + 0.3 * normal_cdf((r - 44.0) / 2.0)) as f32
            })
            .collect();
        let near = Neighbours {
            edge: Some((44.0, 2.0)),
            ghost_r: None,
        };
        let mu =
            ridge_in_model(&profile, (r0, step), 2.5, near, (40.5, 1.5), 0.01).expect("a ridge");
        assert!((mu - 40.0).abs() < 0.02, "{mu}");
        // The plain peak of the same profile is pulled outwards by the edge, or drowned.
        let plain = (1..profile.len() - 1)
            .find(|j| profile[*j] >= profile[j - 1] && profile[*j] > profile[j + 1])
            .map(|i| r0 + i as f64 * step);
        assert!(plain.is_none_or(|r| r > 40.3), "{plain:?}");
    }

    #[test]
    fn a_ghost_beside_the_ring_is_modelled_away() {
        // The ring's ridge (0.12) at 40 and a faint ghost (0.04) at 44, both of width 2.5,
        // on a background with a slope.
        let (r0, step) = (28.0, 0.25);
        let gauss = |r: f64, at: f64| (-(r - at).powi(2) / (2.0 * 2.5 * 2.5)).exp();
        let profile: Vec<f32> = (0..97)
            .map(|j| {
                let r = r0 + j as f64 * step;
                (0.15 + 0.002 * (r - 40.0) + 0.12 * gauss(r, 40.0) + 0.04 * gauss(r, 44.0)) as f32
            })
            .collect();
        let plain = Neighbours {
            edge: None,
            ghost_r: None,
        };
        let blended = ridge_in_model(&profile, (r0, step), 2.5, plain, (40.5, 1.5), 0.01).unwrap();
        assert!(blended > 40.3, "the ghost pulls a plain fit: {blended}");
        let with_ghost = Neighbours {
            ghost_r: Some(44.0),
            ..plain
        };
        let mu = ridge_in_model(&profile, (r0, step), 2.5, with_ghost, (40.5, 1.5), 0.01).unwrap();
        assert!((mu - 40.0).abs() < 0.02, "{mu}");
    }

    /// The reference of [`RidgeModel::fit`]: the full normal equations solved at `mu`.
    fn ridge_fit_by_solve(
        profile: &[f32],
        (r0, step): (f64, f64),
        sigma: f64,
        near: Neighbours,
        mu: f64,
    ) -> Option<(f64, f64)> {
        let r: Vec<f64> = (0..profile.len()).map(|j| r0 + j as f64 * step).collect();
        let mut columns = fixed_basis(&r, step, sigma, near);
        columns.push(
            r.iter()
                .map(|x| (-(x - mu).powi(2) / (2.0 * sigma * sigma)).exp())
                .collect(),
        );
        let y: Vec<f64> = profile.iter().map(|v| f64::from(*v)).collect();
        let k = columns.len();
        let (mut m, mut b) = ([[0.0f64; 5]; 5], [0.0f64; 5]);
        for i in 0..5 {
            if i >= k {
                m[i][i] = 1.0;
                continue;
            }
            b[i] = dot(&columns[i], &y);
            for j in 0..k {
                m[i][j] = dot(&columns[i], &columns[j]);
            }
        }
        let coef = super::super::ellipse_fit::solve5(m, b)?;
        let explained: f64 = coef.iter().zip(&b).take(k).map(|(c, v)| c * v).sum();
        Some((dot(&y, &y) - explained, coef[k - 1]))
    }

    #[test]
    fn the_projected_ridge_fit_equals_the_full_solve() {
        // Noisy profiles with a ridge, a slope or an edge, with and without a ghost, and
        // trial places across the window and beyond it.
        let (r0, step) = (30.0, 0.25);
        for (case, near) in [
            (None, None),
            (Some((44.0, 2.0)), None),
            (None, Some(43.0)),
            (Some((45.0, 0.5)), Some(36.0)),
        ]
        .into_iter()
        .map(|(edge, ghost_r)| Neighbours { edge, ghost_r })
        .enumerate()
        {
            let profile: Vec<f32> = (0..61)
                .map(|j| {
                    let r = r0 + j as f64 * step;
                    let noise = ((j * 7919 + case * 104_729) % 101) as f64 / 101.0 - 0.5;
                    (0.2 + 0.08 * (-(r - 39.0f64).powi(2) / 12.5).exp() + 0.01 * noise) as f32
                })
                .collect();
            let mut model = RidgeModel::new(&profile, (r0, step), 2.5, near).expect("a basis");
            for mu in [25.0, 33.3, 38.0, 39.0, 40.7, 44.0, 52.0] {
                let (ss, amplitude) = model.fit(mu).expect("a fit");
                let (ss_ref, amplitude_ref) =
                    ridge_fit_by_solve(&profile, (r0, step), 2.5, near, mu).expect("a solve");
                assert!(
                    (ss - ss_ref).abs() < 1e-9 * (1.0 + ss_ref),
                    "case {case} mu {mu}: {ss} vs {ss_ref}"
                );
                assert!(
                    (amplitude - amplitude_ref).abs() < 1e-7 * (1.0 + amplitude_ref.abs()),
                    "case {case} mu {mu}: {amplitude} vs {amplitude_ref}"
                );
            }
        }
        // A ridge far outside the window is no ridge: both refuse, or agree on nothing seen.
        let flat = vec![0.2f32; 20];
        let plain = Neighbours {
            edge: None,
            ghost_r: None,
        };
        assert!(
            RidgeModel::new(&flat, (r0, step), 2.5, plain)
                .and_then(|mut m| m.fit(400.0))
                .is_none()
        );
    }

    #[test]
    fn short_gaps_are_bridged_and_long_ones_refused() {
        let nan = f32::NAN;
        let mut v = [nan, 1.0, 2.0, nan, nan, 5.0, nan];
        assert!(fill_short_gaps(&mut v, 2));
        assert_eq!(v, [1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 5.0]);
        let mut w = [1.0, nan, nan, nan, 5.0];
        assert!(!fill_short_gaps(&mut w, 2));
        assert!(!fill_short_gaps(&mut [nan, nan], 4));
    }

    #[test]
    fn the_normal_distribution_function_matches_known_values() {
        for (z, p) in [
            (0.0, 0.5),
            (1.0, 0.841_344_75),
            (-1.96, 0.024_997_9),
            (3.0, 0.998_650_1),
        ] {
            assert!((normal_cdf(z) - p).abs() < 2e-7, "{z}: {}", normal_cdf(z));
        }
    }
}

//! One frame: find the pupil and the ring reflex and measure them in square pixels.
//!
//! 1. **Coarse pupil**: the darkest window of a 4× subsampled grid away from the frame's
//!    border (vignetting and field stops are darker than any pupil), then 32 rays that stop
//!    where the intensity rises above half-way to the iris for longer than the ring is wide.
//! 2. **Ring**: 90 rays (`ring_rays`) from the coarse centre; per ray up to three bright ridges
//!    (sub-pixel by a quadratic fit), a three-point RANSAC circle to choose among them (OSD
//!    lines, glints and ghost rings do not lie on one circle with the ring), a trimmed
//!    direct ellipse fit, then a second pass of rays from the fitted centre, sampled at
//!    0.25 px across the ridge, refitted.
//! 3. **Pupil**: 60 rays (`pupil_rays`); the ring is masked out; per ray up to three dark-to-bright steps
//!    (gradient maxima); RANSAC circle, geometric refinement, an ellipse when the arc is long
//!    enough. Rays towards the upper lid that find no pupil edge locate the lid margin.
//! 4. **Combing**: at strong edges around the pupil, the mismatch between a row and its
//!    neighbours from the other field, over the mismatch with its own field's neighbours.

use super::ellipse::{
    Circle, Ellipse, Point, RayCandidates, fit_circle_algebraic, ransac_circle, refine_circle,
    strongest_on_circle, trimmed_ellipse,
};
use crate::hardware::camera::{GrayFrame, Pixels};

/// Knobs of the per-frame detector (see docs/extraction.md for what they cost and buy).
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorOptions {
    pub ring_rays: usize,
    pub pupil_rays: usize,
    /// Smallest and largest pupil diameters searched for, square px.
    pub min_pupil_px: f64,
    pub max_pupil_px: f64,
    /// RANSAC hypotheses per circle.
    pub ransac_iterations: usize,
    /// Combing index above which a frame is rejected.
    pub comb_threshold: f64,
}

impl Default for DetectorOptions {
    fn default() -> Self {
        DetectorOptions {
            ring_rays: 90,
            pupil_rays: 60,
            min_pupil_px: 50.0,
            max_pupil_px: 400.0,
            ransac_iterations: 60,
            comb_threshold: 1.8,
        }
    }
}

/// A frame seen through square pixels: `sample(X, Y)` with `X` in square pixels.
pub struct FrameView<'a> {
    pub width: usize,
    pub height: usize,
    pub pixel_aspect: f64,
    inverse_aspect: f64,
    pixels: &'a Pixels,
    mask: Option<&'a [bool]>,
}

impl<'a> FrameView<'a> {
    /// `mask` marks where a bilinear sample is refused (static OSD: [`static_overlay_mask`]),
    /// row-major like the frame: `mask[i]` covers the 2×2 block whose top-left pixel is `i`.
    pub fn new(frame: &'a GrayFrame, pixel_aspect: f64, mask: Option<&'a [bool]>) -> Self {
        FrameView {
            width: frame.width,
            height: frame.height,
            pixel_aspect,
            inverse_aspect: 1.0 / pixel_aspect,
            pixels: &frame.pixels,
            mask: mask.filter(|m| m.len() == frame.width * frame.height),
        }
    }

    #[inline(always)]
    fn at(&self, i: usize) -> f32 {
        match self.pixels {
            Pixels::U8(p) => f32::from(p[i]) * (1.0 / 255.0),
            Pixels::U16(p) => f32::from(p[i]) * (1.0 / 65535.0),
        }
    }

    /// Width in square pixels.
    pub fn width_sq(&self) -> f64 {
        self.width as f64 * self.pixel_aspect
    }

    /// Bilinear sample at square-pixel coordinates (pixel centres at +0.5); `None` outside
    /// the frame or on a masked pixel.
    #[inline(always)]
    pub fn sample(&self, x_sq: f64, y: f64) -> Option<f32> {
        let xr = x_sq * self.inverse_aspect - 0.5;
        let yr = y - 0.5;
        if !(xr >= 0.0 && yr >= 0.0) {
            return None;
        }
        let (x0, y0) = (xr as usize, yr as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let i = y0 * self.width + x0;
        let w = self.width;
        if self.mask.is_some_and(|m| m[i]) {
            return None;
        }
        let (fx, fy) = ((xr - x0 as f64) as f32, (yr - y0 as f64) as f32);
        let (a, b, c, d) = match self.pixels {
            Pixels::U8(p) => (
                f32::from(p[i]) * (1.0 / 255.0),
                f32::from(p[i + 1]) * (1.0 / 255.0),
                f32::from(p[i + w]) * (1.0 / 255.0),
                f32::from(p[i + w + 1]) * (1.0 / 255.0),
            ),
            Pixels::U16(p) => (
                f32::from(p[i]) * (1.0 / 65535.0),
                f32::from(p[i + 1]) * (1.0 / 65535.0),
                f32::from(p[i + w]) * (1.0 / 65535.0),
                f32::from(p[i + w + 1]) * (1.0 / 65535.0),
            ),
        };
        let top = a + (b - a) * fx;
        let bottom = c + (d - c) * fx;
        Some(top + (bottom - top) * fy)
    }

    /// Whether a square-pixel position is inside the frame (masked or not).
    pub fn contains(&self, x_sq: f64, y: f64) -> bool {
        let xr = x_sq / self.pixel_aspect - 0.5;
        let yr = y - 0.5;
        xr >= 0.0 && yr >= 0.0 && (xr as usize) + 1 < self.width && (yr as usize) + 1 < self.height
    }

    fn pixel(&self, x: usize, y: usize) -> f32 {
        self.at(y * self.width + x)
    }
}

/// The fitted pupil.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PupilFit {
    pub ellipse: Ellipse,
    /// Rays whose edge agreed with the fit.
    pub inlier_fraction: f64,
    /// Height (square px, image y) of the upper lid's margin where it covers the pupil.
    pub lid_margin_y: Option<f64>,
    /// Iris minus pupil intensity (0..1 scale).
    pub contrast: f64,
}

/// The fitted ring reflex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingFit {
    pub ellipse: Ellipse,
    pub rms_px: f64,
    pub inlier_fraction: f64,
    /// Largest angle without a ring sample, degrees.
    pub max_gap_deg: f64,
}

/// What one frame shows, before calibration and temporal rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub pupil: Option<PupilFit>,
    pub ring: Option<RingFit>,
    /// Inter-field mismatch at edges (about 1 or less when the two fields agree).
    pub combing: f64,
}

fn median(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return f32::NAN;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// Full scale of a coarse-grid cell: four 8-bit samples.
const GRID_FULL: u16 = 4 * 255;

/// Median of coarse-grid sums, by histogram (the grid has thousands of cells).
fn grid_median(values: impl Iterator<Item = u16>) -> u16 {
    let mut bins = [0u32; GRID_FULL as usize + 1];
    let mut n = 0u32;
    for v in values {
        bins[usize::from(v.min(GRID_FULL))] += 1;
        n += 1;
    }
    let mut seen = 0;
    for (i, b) in bins.iter().enumerate() {
        seen += b;
        if seen > n / 2 {
            return i as u16;
        }
    }
    GRID_FULL
}

struct Coarse {
    circle: Circle,
    pupil_level: f32,
    iris_level: f32,
}

/// Where rays from `centre` first rise above `threshold` for `run_px` in a row.
fn threshold_edges(
    view: &FrameView,
    centre: Point,
    threshold: f32,
    max_r: f64,
    run_px: f64,
) -> Vec<Point> {
    let mut points = Vec::new();
    for k in 0..32 {
        let t = k as f64 * std::f64::consts::TAU / 32.0;
        let (ux, uy) = (t.cos(), t.sin());
        let mut run_start = None;
        let mut r = 2.0;
        while r < max_r {
            let (x, y) = (centre.0 + r * ux, centre.1 + r * uy);
            match view.sample(x, y) {
                // Masked (OSD) samples neither start nor break a run.
                None if view.contains(x, y) => {}
                None => break,
                Some(v) if v > threshold => {
                    let start = *run_start.get_or_insert(r);
                    if r - start >= run_px {
                        points.push((centre.0 + start * ux, centre.1 + start * uy));
                        break;
                    }
                }
                Some(_) => run_start = None,
            }
            r += 2.0;
        }
    }
    points
}

fn robust_circle(points: &[Point]) -> Option<Circle> {
    let first = fit_circle_algebraic(points)?;
    let mut d: Vec<f32> = points
        .iter()
        .map(|p| first.distance(*p).abs() as f32)
        .collect();
    let limit = (3.0 * 1.4826 * f64::from(median(&mut d))).max(2.0);
    let kept: Vec<Point> = points
        .iter()
        .filter(|p| first.distance(**p).abs() <= limit)
        .copied()
        .collect();
    fit_circle_algebraic(&kept)
}

fn coarse_pupil(view: &FrameView, opts: &DetectorOptions) -> Option<Coarse> {
    const CELL: usize = 4;
    let (gw, gh) = (view.width / CELL, view.height / CELL);
    if gw < 8 || gh < 8 {
        return None;
    }
    // Four pixels per 4×4 cell are enough for a coarse search; summed in 8-bit units
    // (0..=1020), so window sums are exact integers.
    let mut grid = vec![0u16; gw * gh];
    let w = view.width;
    for j in 0..gh {
        let (r1, r3) = ((j * CELL + 1) * w, (j * CELL + 3) * w);
        let cells = grid[j * gw..(j + 1) * gw].iter_mut().enumerate();
        match view.pixels {
            Pixels::U8(p) => {
                for (i, g) in cells {
                    let x = i * CELL;
                    *g = u16::from(p[r1 + x + 1])
                        + u16::from(p[r1 + x + 3])
                        + u16::from(p[r3 + x + 1])
                        + u16::from(p[r3 + x + 3]);
                }
            }
            Pixels::U16(p) => {
                for (i, g) in cells {
                    let x = i * CELL;
                    *g = (p[r1 + x + 1] >> 8)
                        + (p[r1 + x + 3] >> 8)
                        + (p[r3 + x + 1] >> 8)
                        + (p[r3 + x + 3] >> 8);
                }
            }
        }
    }
    let level = |sum: u16| f32::from(sum) / GRID_FULL as f32;
    let (i0, i1, j0, j1) = (gw / 10, gw - gw / 10, gh / 10, gh - gh / 10);
    let global = level(grid_median(
        (j0..j1).flat_map(|j| grid[j * gw + i0..j * gw + i1].iter().copied()),
    ));
    // Window about 60 % of the smallest pupil searched for.
    let sy = ((0.6 * opts.min_pupil_px / CELL as f64).round() as usize).max(2);
    let sx = ((sy as f64 / view.pixel_aspect).round() as usize).max(2);
    let stride = gw + 1;
    let mut integral = vec![0u32; stride * (gh + 1)];
    for j in 0..gh {
        let mut row = 0u32;
        for i in 0..gw {
            row += u32::from(grid[j * gw + i]);
            integral[(j + 1) * stride + i + 1] = integral[j * stride + i + 1] + row;
        }
    }
    let mut best: Option<(u32, usize, usize)> = None;
    for j in j0..j1.saturating_sub(sy) {
        let (top, bottom) = (&integral[j * stride..], &integral[(j + sy) * stride..]);
        for i in i0..i1.saturating_sub(sx) {
            let s = bottom[i + sx] + top[i] - bottom[i] - top[i + sx];
            if best.is_none_or(|(b, _, _)| s < b) {
                best = Some((s, i, j));
            }
        }
    }
    let (_, bi, bj) = best?;
    let pupil_level =
        level(grid_median((bj..bj + sy).flat_map(|j| {
            grid[j * gw + bi..j * gw + bi + sx].iter().copied()
        })));
    if global - pupil_level < 0.06 {
        return None;
    }
    let seed = (
        (bi as f64 + sx as f64 / 2.0) * CELL as f64 * view.pixel_aspect,
        (bj as f64 + sy as f64 / 2.0) * CELL as f64,
    );
    let max_r = opts.max_pupil_px / 2.0 + 20.0;
    let run = 8.0;
    let first = threshold_edges(
        view,
        seed,
        pupil_level + 0.5 * (global - pupil_level),
        max_r,
        run,
    );
    if first.len() < 12 {
        return None;
    }
    let c1 = robust_circle(&first)?;
    // The iris level just outside this pupil sets the second, better threshold.
    let mut iris: Vec<f32> = Vec::new();
    for k in 0..32 {
        let t = k as f64 * std::f64::consts::TAU / 32.0;
        for f in [1.15, 1.25, 1.35, 1.45] {
            let r = c1.r * f + 3.0;
            if let Some(v) = view.sample(c1.cx + r * t.cos(), c1.cy + r * t.sin()) {
                iris.push(v);
            }
        }
    }
    let iris_level = median(&mut iris);
    if iris_level.is_nan() || iris_level - pupil_level <= 0.04 {
        return None;
    }
    let second = threshold_edges(
        view,
        (c1.cx, c1.cy),
        (pupil_level + iris_level) / 2.0,
        max_r,
        run,
    );
    let circle = if second.len() >= 12 {
        robust_circle(&second).unwrap_or(c1)
    } else {
        c1
    };
    (circle.r * 2.0 >= opts.min_pupil_px * 0.7 && circle.r * 2.0 <= opts.max_pupil_px * 1.2)
        .then_some(Coarse {
            circle,
            pupil_level,
            iris_level,
        })
}

/// The vertex of the least-squares parabola through samples `ys` at `x0 + j·step`, if it
/// is a maximum.
fn parabola_peak(x0: f64, step: f64, ys: &[f32]) -> Option<f64> {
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

/// Up to `keep` local maxima of `values` (index, value), strongest first, above `min`.
fn local_maxima(values: &[f32], min: f32, keep: usize) -> Vec<(usize, f32)> {
    // Insertion into a short list: profiles have many small maxima and `keep` is tiny.
    let mut peaks: Vec<(usize, f32)> = Vec::with_capacity(keep + 1);
    for k in 1..values.len().saturating_sub(1) {
        let v = values[k];
        if v > min && v >= values[k - 1] && v > values[k + 1] {
            if peaks.len() == keep && peaks[keep - 1].1 >= v {
                continue;
            }
            let at = peaks.iter().position(|p| p.1 < v).unwrap_or(peaks.len());
            peaks.insert(at, (k, v));
            peaks.truncate(keep);
        }
    }
    peaks
}

/// `out` = `p` smoothed with [1 2 1]/4 (ends repeated).
fn smooth3(p: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.extend((0..p.len()).map(|k| {
        let a = p[k.saturating_sub(1)];
        let c = p[(k + 1).min(p.len() - 1)];
        (a + 2.0 * p[k] + c) / 4.0
    }));
}

/// `out` = samples along a ray at `r0 + i·step`, `count` of them; missing samples
/// (outside, masked) become `fill`. Returns how many were missing.
fn profile(
    view: &FrameView,
    centre: Point,
    u: Point,
    (r0, step, count): (f64, f64, usize),
    fill: f32,
    out: &mut Vec<f32>,
) -> usize {
    out.clear();
    let mut missing = 0;
    for i in 0..count {
        let r = r0 + i as f64 * step;
        out.push(
            view.sample(centre.0 + r * u.0, centre.1 + r * u.1)
                .unwrap_or_else(|| {
                    missing += 1;
                    fill
                }),
        );
    }
    missing
}

fn max_gap_deg(mut angles: Vec<f64>) -> f64 {
    if angles.len() < 2 {
        return 360.0;
    }
    angles.sort_by(f64::total_cmp);
    let mut gap = angles[0] + std::f64::consts::TAU - angles[angles.len() - 1];
    for w in angles.windows(2) {
        gap = gap.max(w[1] - w[0]);
    }
    gap.to_degrees()
}

fn find_ring(view: &FrameView, opts: &DetectorOptions, coarse: &Coarse) -> Option<RingFit> {
    let c = coarse.circle;
    let n = opts.ring_rays;
    // The first pass only has to find the ring for the second: half the rays do.
    let n_coarse = (n / 2).max(24);
    let contrast = coarse.iris_level - coarse.pupil_level;
    let step = 1.0;
    let r_lo = 0.08 * c.r;
    let count = ((0.92 * c.r - r_lo) / step) as usize;
    let mut rays: Vec<RayCandidates> = Vec::with_capacity(n_coarse);
    let (mut raw, mut s) = (Vec::new(), Vec::new());
    for k in 0..n_coarse {
        let t = k as f64 * std::f64::consts::TAU / n_coarse as f64;
        let u = (t.cos(), t.sin());
        profile(
            view,
            (c.cx, c.cy),
            u,
            (r_lo, step, count),
            coarse.pupil_level,
            &mut raw,
        );
        smooth3(&raw, &mut s);
        let min = coarse.pupil_level + 0.12 * contrast;
        let cands = local_maxima(&s, min, 3)
            .into_iter()
            .map(|(i, v)| {
                let lo = i.saturating_sub(3);
                let hi = (i + 4).min(raw.len());
                let r0 = r_lo + i as f64 * step;
                let r = parabola_peak(r_lo + lo as f64 * step, step, &raw[lo..hi])
                    .filter(|r| (r - r0).abs() <= 1.5)
                    .unwrap_or(r0);
                (
                    (c.cx + r * u.0, c.cy + r * u.1),
                    f64::from(v - coarse.pupil_level),
                )
            })
            .collect();
        rays.push(cands);
    }
    let circle = ransac_circle(&rays, 3.0, opts.ransac_iterations)?;
    let points: Vec<Point> = strongest_on_circle(&rays, &circle, 3.0)
        .into_iter()
        .flatten()
        .collect();
    if points.len() < (0.35 * n_coarse as f64) as usize {
        return None;
    }
    let first = trimmed_ellipse(&points, 3.0, 0.4)?.model;
    // Second pass: rays normal to the ring from its own centre, finer steps.
    let fine = 0.25;
    let mut fine_points = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * std::f64::consts::TAU / n as f64;
        let u = (t.cos(), t.sin());
        let re = first.radius_towards(u.0, u.1);
        let lo = re - 4.0;
        let missing = profile(
            view,
            (first.cx, first.cy),
            u,
            (lo, fine, 33),
            f32::NAN,
            &mut raw,
        );
        if missing > 0 {
            continue;
        }
        smooth3(&raw, &mut s);
        let Some(&(i, _)) = local_maxima(&s, coarse.pupil_level + 0.07 * contrast, 1).first()
        else {
            continue;
        };
        let (a, b) = (i.saturating_sub(6), (i + 7).min(raw.len()));
        let r0 = lo + i as f64 * fine;
        if let Some(r) =
            parabola_peak(lo + a as f64 * fine, fine, &raw[a..b]).filter(|r| (r - r0).abs() <= 1.0)
        {
            fine_points.push((first.cx + r * u.0, first.cy + r * u.1));
        }
    }
    let fit = trimmed_ellipse(&fine_points, 3.0, 0.3)?;
    let e = fit.model;
    let angles: Vec<f64> = fine_points
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(p, _)| (p.1 - e.cy).atan2(p.0 - e.cx) + std::f64::consts::PI)
        .collect();
    Some(RingFit {
        ellipse: e,
        rms_px: fit.rms_px,
        inlier_fraction: fit.inlier_count() as f64 / n as f64,
        max_gap_deg: max_gap_deg(angles),
    })
}

fn find_pupil(
    view: &FrameView,
    opts: &DetectorOptions,
    coarse: &Coarse,
    ring: Option<&RingFit>,
) -> Option<PupilFit> {
    let c = coarse.circle;
    let n = opts.pupil_rays;
    let step = 1.0;
    let (r_lo, r_hi) = (0.5 * c.r, 1.5 * c.r + 8.0);
    // The ring is masked as the annulus between its axes, widened by 5 px (squared radii).
    let ring_band = ring.map(|g| {
        let e = g.ellipse;
        (
            e.cx,
            e.cy,
            (e.semi_minor - 5.0).max(0.0).powi(2),
            (e.semi_major + 5.0).powi(2),
        )
    });
    let count = ((r_hi - r_lo) / step) as usize;
    let contrast = coarse.iris_level - coarse.pupil_level;
    let mut rays: Vec<RayCandidates> = Vec::with_capacity(n);
    let mut directions = Vec::with_capacity(n);
    let (mut raw, mut s, mut grad) = (
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
    );
    for k in 0..n {
        let t = k as f64 * std::f64::consts::TAU / n as f64;
        let u = (t.cos(), t.sin());
        directions.push(u);
        raw.clear();
        for i in 0..count {
            let r = r_lo + i as f64 * step;
            let p = (c.cx + r * u.0, c.cy + r * u.1);
            let near_ring = ring_band.is_some_and(|(x, y, lo2, hi2)| {
                let d2 = (p.0 - x).powi(2) + (p.1 - y).powi(2);
                d2 > lo2 && d2 < hi2
            });
            let v = if near_ring {
                coarse.pupil_level
            } else {
                view.sample(p.0, p.1).unwrap_or(f32::NAN)
            };
            raw.push(v);
        }
        // Fill gaps (masked or outside) with the previous value: no edge is invented there.
        let mut last = coarse.pupil_level;
        for v in &mut raw {
            if v.is_nan() {
                *v = last;
            } else {
                last = *v;
            }
        }
        smooth3(&raw, &mut s);
        // Central difference over ±2 px: pupil edges are soft (defocus, capture blur).
        grad.clear();
        grad.extend((0..s.len()).map(|i| {
            if i < 2 || i + 2 >= s.len() {
                0.0
            } else {
                (s[i + 2] + s[i + 1] - s[i - 1] - s[i - 2]) / (6.0 * step as f32)
            }
        }));
        let cands = local_maxima(&grad, 0.02 * contrast.max(0.05), 4)
            .into_iter()
            .map(|(i, g)| {
                let (a, b, cc) = (grad[i - 1], grad[i], grad[i + 1]);
                let den = a - 2.0 * b + cc;
                let off = if den < 0.0 {
                    (0.5 * (a - cc) / den).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                let r = r_lo + (i as f64 + f64::from(off)) * step;
                ((c.cx + r * u.0, c.cy + r * u.1), f64::from(g))
            })
            .collect();
        rays.push(cands);
    }
    let circle = ransac_circle(&rays, 2.0, opts.ransac_iterations)?;
    let chosen = strongest_on_circle(&rays, &circle, 2.0);
    let points: Vec<Point> = chosen.iter().flatten().copied().collect();
    if points.len() < (0.5 * n as f64) as usize {
        return None;
    }
    let refined = refine_circle(&points, fit_circle_algebraic(&points)?);
    let mut ellipse = Ellipse::from_circle(refined);
    let mut inliers = points
        .iter()
        .filter(|p| refined.distance(**p).abs() <= 1.5)
        .count();
    let angles: Vec<f64> = points
        .iter()
        .map(|p| (p.1 - refined.cy).atan2(p.0 - refined.cx) + std::f64::consts::PI)
        .collect();
    if points.len() as f64 >= 0.6 * n as f64
        && max_gap_deg(angles) <= 90.0
        && let Some(fit) = trimmed_ellipse(&points, 3.0, 0.5)
        && fit.model.semi_minor / fit.model.semi_major > 0.85
    {
        ellipse = fit.model;
        inliers = fit.inlier_count();
    }
    // A pupil is dark inside and bright just outside; a closed lid's texture is neither.
    let ring_e = ring.map(|g| g.ellipse);
    let (mut inside, mut outside) = (Vec::new(), Vec::new());
    for k in 0..24 {
        let t = k as f64 * std::f64::consts::TAU / 24.0;
        let u = (t.cos(), t.sin());
        let r = ellipse.radius_towards(u.0, u.1);
        for f in [0.3, 0.5, 0.7, 0.85] {
            let p = (ellipse.cx + f * r * u.0, ellipse.cy + f * r * u.1);
            if ring_e.is_none_or(|g| g.radial_distance(p).abs() > 5.0)
                && let Some(v) = view.sample(p.0, p.1)
            {
                inside.push(v);
            }
        }
        for f in [1.12, 1.25] {
            if let Some(v) = view.sample(
                ellipse.cx + (f * r + 3.0) * u.0,
                ellipse.cy + (f * r + 3.0) * u.1,
            ) {
                outside.push(v);
            }
        }
    }
    let dark_inside = median(&mut inside);
    let bright_outside = median(&mut outside);
    let separation = bright_outside - dark_inside;
    if separation.is_nan() || separation < (0.5 * contrast).max(0.05) {
        return None;
    }
    // Upward rays without a pupil edge: the lid covers them; their strongest edge is its margin.
    let mut margin: Vec<f32> = rays
        .iter()
        .zip(&chosen)
        .zip(&directions)
        .filter(|((_, ch), u)| ch.is_none() && u.1 < -0.5)
        .filter_map(|((cands, _), _)| {
            cands
                .iter()
                .filter(|(p, _)| refined.distance(*p) < -2.0)
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(p, _)| p.1 as f32)
        })
        .collect();
    // Confirm by intensity: just above the margin, inside the pupil's outline, is lid.
    let lid_margin_y = (margin.len() >= 3)
        .then(|| f64::from(median(&mut margin)))
        .filter(|&y| {
            let mut above: Vec<f32> = (-3..=3)
                .filter_map(|k| {
                    let (x, ya) = (
                        ellipse.cx + f64::from(k) * 0.2 * ellipse.semi_major,
                        y - 5.0,
                    );
                    (ellipse.radial_distance((x, ya)) < -3.0)
                        .then(|| view.sample(x, ya))
                        .flatten()
                })
                .collect();
            above.len() >= 3
                && median(&mut above) > dark_inside + 0.5 * (bright_outside - dark_inside)
        });
    Some(PupilFit {
        ellipse,
        inlier_fraction: inliers as f64 / n as f64,
        lid_margin_y,
        contrast: f64::from(contrast),
    })
}

fn combing_index(view: &FrameView, roi: &Circle) -> f64 {
    let par = view.pixel_aspect;
    let x0 = (((roi.cx - roi.r) / par).max(2.0)) as usize;
    let x1 = (((roi.cx + roi.r) / par) as usize).min(view.width.saturating_sub(2));
    let y0 = ((roi.cy - roi.r).max(2.0)) as usize;
    let y1 = ((roi.cy + roi.r) as usize).min(view.height.saturating_sub(3));
    let (mut cross, mut same) = (0.0f64, 0.0f64);
    // Every other row (one field) against both fields' neighbours: the ratio is the same,
    // at half the cost.
    for y in (y0..y1).step_by(2) {
        for x in (x0..x1).step_by(2) {
            let v = view.pixel(x, y);
            let edge = (view.pixel(x + 1, y) - view.pixel(x - 1, y)).abs();
            if edge < 0.08 {
                continue;
            }
            cross += f64::from((v - 0.5 * (view.pixel(x, y - 1) + view.pixel(x, y + 1))).abs());
            same += f64::from((v - 0.5 * (view.pixel(x, y - 2) + view.pixel(x, y + 2))).abs());
        }
    }
    if same <= 0.0 { 1.0 } else { cross / same }
}

/// Measures the pupil and the ring of one frame.
pub fn detect(view: &FrameView, opts: &DetectorOptions) -> Detection {
    let Some(coarse) = coarse_pupil(view, opts) else {
        return Detection {
            pupil: None,
            ring: None,
            combing: 1.0,
        };
    };
    let ring = find_ring(view, opts, &coarse);
    let pupil = find_pupil(view, opts, &coarse, ring.as_ref());
    let roi = pupil.map_or(coarse.circle, |p| Circle {
        cx: p.ellipse.cx,
        cy: p.ellipse.cy,
        r: p.ellipse.semi_major + 10.0,
    });
    Detection {
        pupil,
        ring,
        combing: combing_index(view, &roi),
    }
}

/// Pixels that are near-white (OSD text, reticle) or near-black in every one of `frames`:
/// burned-in overlay that must not be taken for the ring or the pupil. Dilated by a pixel,
/// then marked where a bilinear sample's 2×2 block touches it, so [`FrameView::sample`]
/// looks up one flag instead of four.
pub fn static_overlay_mask(frames: &[GrayFrame]) -> Option<Vec<bool>> {
    let first = frames.first()?;
    let (w, h) = (first.width, first.height);
    if frames.len() < 5 || frames.iter().any(|f| f.width != w || f.height != h) {
        return None;
    }
    let units: Vec<Vec<f32>> = frames.iter().map(GrayFrame::to_unit_f32).collect();
    let raw: Vec<bool> = (0..w * h)
        .map(|i| {
            let (mut lo, mut hi) = (f32::MAX, f32::MIN);
            for u in &units {
                lo = lo.min(u[i]);
                hi = hi.max(u[i]);
            }
            lo >= 0.9 || hi <= 0.05
        })
        .collect();
    let mut mask = raw.clone();
    for y in 0..h {
        for x in 0..w {
            if raw[y * w + x] {
                for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                    if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                        mask[yy as usize * w + xx as usize] = true;
                    }
                }
            }
        }
    }
    let block = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let (x1, y1) = ((x + 1).min(w - 1), (y + 1).min(h - 1));
            mask[i] || mask[y * w + x1] || mask[y1 * w + x] || mask[y1 * w + x1]
        })
        .collect();
    Some(block)
}

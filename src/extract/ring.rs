//! The measurement ring: a bright ridge inside the pupil, not centred on it, elliptical with
//! astigmatism, beaded or gapped, blurred by defocus.
//!
//! 1. Rays from the pupil's centre, stopping short of the pupil's edge (and of the lid);
//!    per ray up to three ridges scored by their prominence over the dimmer of the two
//!    valleys around them, so a gradient of fundus glow or an LED crescent is no ridge.
//! 2. Ridges 2.5 times as high above the pupil as the rays' typical brightest are glints
//!    and dropped. A
//!    three-point RANSAC circle weighted by prominence chooses among the rest: OSD lines
//!    and a faint ghost ring do not lie on one circle with the ring. When the
//!    instrument's fixed-size ghost ring is known (learned by calibration) and the best
//!    circle has its size, the best circle of the remaining ridges is taken, and without
//!    one the frame has no ring (a ring of the ghost's size cannot be told from it).
//! 3. A trimmed direct ellipse fit, then rays normal to it from its own centre sampled every
//!    0.25 px across the ridge (over a window that grows with the ridge's width), the peak
//!    of each by a least-squares parabola, and a trimmed refit.

use super::ellipse::{
    Circle, Ellipse, Point, RayCandidates, ransac_circle, strongest_on_circle, trimmed_ellipse,
};
use super::pupil::{PupilFit, local_maxima, max_gap_deg, smooth3, unit_rays};
use super::view::FrameView;
use crate::base::robust::high_median;

/// What is known of the ring before looking (from the instrument's calibration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingPrior {
    /// Diameters a ring of this instrument can have, square px.
    pub min_diameter_px: f64,
    pub max_diameter_px: f64,
    /// Largest distance of the ring's centre from the pupil's, square px.
    pub max_offset_px: f64,
    /// The instrument's fixed-size ghost ring, if it has one.
    pub ghost_diameter_px: Option<f64>,
}

/// The fitted ring reflex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingFit {
    pub ellipse: Ellipse,
    pub rms_px: f64,
    pub inlier_fraction: f64,
    /// Largest angle without a ring sample, degrees.
    pub max_gap_deg: f64,
    /// Median prominence of the ridge over its valleys (0..1 scale).
    pub prominence: f64,
    /// Median width (standard deviation) of the ridge, square px.
    pub width_px: f64,
    /// Without a prior: the diameter of the best other circle of ridges, if one shows
    /// (what calibration learns a fixed-size ghost ring from).
    pub other_circle_diameter_px: Option<f64>,
}

/// Why no ring was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RingFailure {
    /// The rays found no ridge at all.
    NoRidge,
    /// The ridges do not lie on one circle (rays that agree, of all rays).
    NoCircle { agreeing: usize, rays: usize },
    /// The circle found was the instrument's ghost ring and no other ring showed.
    OnlyGhost,
    /// The ellipse fit failed on the ridge points.
    FitFailed,
}

impl RingFailure {
    pub fn code(&self) -> &'static str {
        match self {
            RingFailure::NoRidge => "no_ridge",
            RingFailure::NoCircle { .. } => "ridges_not_on_a_circle",
            RingFailure::OnlyGhost => "only_ghost_ring",
            RingFailure::FitFailed => "ring_fit_failed",
        }
    }

    pub fn describe(&self) -> String {
        match self {
            RingFailure::NoRidge => "no bright ridge inside the pupil".into(),
            RingFailure::NoCircle { agreeing, rays } => {
                format!("only {agreeing} of {rays} rays have a ridge on one circle")
            }
            RingFailure::OnlyGhost => {
                "only the instrument's fixed-size ghost ring is visible".into()
            }
            RingFailure::FitFailed => "no ellipse fits the ridge".into(),
        }
    }
}

/// Knobs of the ring search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingSearch {
    /// Rays of the fine pass (the coarse pass uses half, at least 24).
    pub rays: usize,
    pub ransac_iterations: usize,
}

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

/// A ridge on a ray: where, how prominent, how wide (samples).
struct Ridge {
    index: usize,
    prominence: f32,
    half_width: f32,
}

/// Up to `keep` ridges of a smoothed profile, most prominent first.
fn ridges(s: &[f32], window: usize, min_prominence: f32, keep: usize) -> Vec<Ridge> {
    let mut out: Vec<Ridge> = local_maxima(s, f32::MIN, 4 * keep)
        .into_iter()
        .filter_map(|(i, v)| {
            let left = s[i.saturating_sub(window)..i]
                .iter()
                .copied()
                .fold(f32::MAX, f32::min);
            let right = s[i + 1..(i + 1 + window).min(s.len())]
                .iter()
                .copied()
                .fold(f32::MAX, f32::min);
            if left == f32::MAX || right == f32::MAX {
                return None;
            }
            let base = left.max(right);
            let prominence = v - base;
            if prominence < min_prominence {
                return None;
            }
            // Half width at half prominence, in samples.
            let half = base + 0.5 * prominence;
            let mut a = i;
            while a > 0 && s[a] > half {
                a -= 1;
            }
            let mut b = i;
            while b + 1 < s.len() && s[b] > half {
                b += 1;
            }
            Some(Ridge {
                index: i,
                prominence,
                half_width: 0.5 * (b - a) as f32,
            })
        })
        .collect();
    out.sort_by(|a, b| b.prominence.total_cmp(&a.prominence));
    out.truncate(keep);
    out
}

/// Finds the ring inside a fitted pupil.
pub fn find_ring(
    view: &FrameView,
    pupil: &PupilFit,
    prior: Option<&RingPrior>,
    search: &RingSearch,
) -> Result<RingFit, RingFailure> {
    let p = pupil.ellipse;
    let centre = (p.cx, p.cy);
    let mean_r = 0.5 * p.mean_diameter();
    let n = search.rays;
    let n_coarse = (n / 2).max(24);
    let step = (mean_r / 100.0).max(1.0);
    let contrast = pupil.contrast().max(0.02) as f32;
    // The least prominence that counts, a fraction of the pupil's contrast: how bright the
    // ring is depends on the eye's fundus, so the calibration eye's ring sets no floor.
    let min_prominence = (0.06 * contrast).max(0.008);
    let (r_min, r_max) = match prior {
        Some(pr) => (
            (0.5 * pr.min_diameter_px - pr.max_offset_px).max(2.0),
            0.5 * pr.max_diameter_px + pr.max_offset_px,
        ),
        // Rings are a fifth of the pupil or more; the centre holds the alignment glint,
        // which every ray would otherwise see.
        None => (0.12 * mean_r, mean_r),
    };
    // Stop short of the pupil's edge: its rise is no ridge, and a ring that touches the
    // edge is clipped anyway.
    let edge_margin = (0.04 * mean_r).max(3.0);
    let r0 = r_min.max(0.05 * mean_r).max(2.0);
    let window = ((0.12 * mean_r / step) as usize).clamp(4, 40);
    let mut rays: Vec<RayCandidates> = Vec::with_capacity(n_coarse);
    // The brightest ridge of each ray (its level, 0..1): what tells glints from the ring.
    let mut peak_levels: Vec<Vec<f32>> = Vec::with_capacity(n_coarse);
    let mut widths: Vec<f64> = Vec::new();
    let (mut raw, mut s) = (Vec::new(), Vec::new());
    for u in unit_rays(n_coarse) {
        let mut r1 = (p.radius_towards(u.0, u.1) - edge_margin).min(r_max + 2.0 * step);
        if let Some(lid) = pupil.lid_margin_y
            && u.1 < 0.0
        {
            r1 = r1.min((centre.1 - lid - 2.0) / -u.1);
        }
        raw.clear();
        let mut r = r0;
        let mut last = f32::NAN;
        while r <= r1 {
            if let Some(v) = view.sample(centre.0 + r * u.0, centre.1 + r * u.1) {
                last = v;
            }
            raw.push(last);
            r += step;
        }
        // Leading masked samples take the first real value.
        if let Some(first) = raw.iter().copied().find(|v| !v.is_nan()) {
            for v in raw.iter_mut().take_while(|v| v.is_nan()) {
                *v = first;
            }
        } else {
            rays.push(Vec::new());
            peak_levels.push(Vec::new());
            continue;
        }
        smooth3(&raw, &mut s);
        let found = ridges(&s, window, min_prominence, 3);
        peak_levels.push(found.iter().map(|r| s[r.index]).collect());
        let cands = found
            .iter()
            .map(|ridge| {
                let i = ridge.index;
                let lo = i.saturating_sub(2);
                let hi = (i + 3).min(raw.len());
                let r_at = r0 + i as f64 * step;
                let r = parabola_peak(r0 + lo as f64 * step, step, &raw[lo..hi])
                    .filter(|r| (r - r_at).abs() <= 1.5 * step)
                    .unwrap_or(r_at);
                widths.push(f64::from(ridge.half_width) * step / 1.177);
                (
                    (centre.0 + r * u.0, centre.1 + r * u.1),
                    f64::from(ridge.prominence),
                )
            })
            .collect();
        rays.push(cands);
    }
    if rays.iter().all(|r| r.is_empty()) {
        return Err(RingFailure::NoRidge);
    }
    // A glint is far brighter than the ring: ridges standing above the pupil more than
    // 2.5 times as high as the rays' typical brightest are glints, dropped, and so are fine
    // rays that cross one (its flank would pull the ring's peak).
    let mut brightest: Vec<f64> = peak_levels
        .iter()
        .filter_map(|l| l.iter().copied().reduce(f32::max).map(f64::from))
        .collect();
    let typical = high_median(&mut brightest);
    let glint_level =
        (pupil.pupil_level + 2.5 * (typical - pupil.pupil_level)).max(typical + 0.1) as f32;
    for (cands, levels) in rays.iter_mut().zip(&peak_levels) {
        let mut k = 0;
        cands.retain(|_| {
            let keep = levels[k] <= glint_level;
            k += 1;
            keep
        });
    }
    // Of what is left, no ridge outweighs twice the rays' typical best: a few bright
    // stray points cannot outvote a ring seen on many rays.
    let mut best_per_ray: Vec<f64> = rays
        .iter()
        .filter_map(|c| c.iter().map(|(_, s)| *s).reduce(f64::max))
        .collect();
    let cap = 2.0 * high_median(&mut best_per_ray);
    for cands in &mut rays {
        for (_, s) in cands.iter_mut() {
            *s = s.min(cap);
        }
    }
    let tolerance = 2.5 + 0.02 * mean_r;
    let agreeing = |c: &Circle, rays: &[RayCandidates]| {
        strongest_on_circle(rays, c, tolerance)
            .iter()
            .filter(|p| p.is_some())
            .count()
    };
    let needed = (0.35 * n_coarse as f64).ceil() as usize;
    let mut circle =
        ransac_circle(&rays, tolerance, search.ransac_iterations).ok_or(RingFailure::NoCircle {
            agreeing: 0,
            rays: n_coarse,
        })?;
    let is_ghost = |c: &Circle| {
        prior
            .and_then(|pr| pr.ghost_diameter_px)
            .is_some_and(|g| (2.0 * c.r - g).abs() <= 2.0 * tolerance.min(4.0))
    };
    if is_ghost(&circle) {
        // The ghost is the best circle: look for the ring among the other ridges.
        let rest = off_circle(&rays, &circle, tolerance);
        match ransac_circle(&rest, tolerance, search.ransac_iterations) {
            Some(other) if !is_ghost(&other) && agreeing(&other, &rest) >= needed => {
                circle = other;
            }
            // A ring of the ghost's size cannot be told from it: the frame is not measured.
            _ => return Err(RingFailure::OnlyGhost),
        }
    }
    let other_circle_diameter_px = if prior.is_none() {
        let rest = off_circle(&rays, &circle, tolerance);
        // Half the rays: a circle of stray ridges is no ring.
        ransac_circle(&rest, tolerance, search.ransac_iterations)
            .filter(|o| agreeing(o, &rest) >= n_coarse / 2)
            .map(|o| 2.0 * o.r)
    } else {
        None
    };
    let on_circle = strongest_on_circle(&rays, &circle, tolerance);
    let points: Vec<Point> = on_circle.iter().flatten().copied().collect();
    if points.len() < needed {
        return Err(RingFailure::NoCircle {
            agreeing: points.len(),
            rays: n_coarse,
        });
    }
    let mut prominences: Vec<f64> = rays
        .iter()
        .filter_map(|cands| {
            cands
                .iter()
                .filter(|(q, _)| circle.distance(*q).abs() <= tolerance)
                .map(|(_, s)| *s)
                .reduce(f64::max)
        })
        .collect();
    let prominence = high_median(&mut prominences);
    let width_px = {
        let mut w = widths;
        high_median(&mut w).clamp(0.5, 0.25 * mean_r)
    };
    let first = trimmed_ellipse(&points, 3.0, 0.4)
        .ok_or(RingFailure::FitFailed)?
        .model;
    // Second pass: rays normal to the ring from its own centre, finer steps across a window
    // that covers the ridge.
    // A quarter pixel across a sharp ridge, half a pixel across a blurred one (its parabola
    // spans more samples either way).
    let fine = (width_px / 6.0).clamp(0.25, 0.5);
    let reach = 3.0 + 2.0 * width_px;
    let samples = (2.0 * reach / fine) as usize + 1;
    let peak_half = ((width_px.max(1.0) * 0.8 / fine) as usize).clamp(4, 24);
    let mut fine_points = Vec::with_capacity(n);
    for u in unit_rays(n) {
        let re = first.radius_towards(u.0, u.1);
        let lo = re - reach;
        raw.clear();
        let mut missing = false;
        for i in 0..samples {
            let r = lo + i as f64 * fine;
            match view.sample(first.cx + r * u.0, first.cy + r * u.1) {
                Some(v) => raw.push(v),
                None => {
                    missing = true;
                    break;
                }
            }
        }
        if missing || raw.iter().any(|v| *v > glint_level) {
            continue;
        }
        // Outside the pupil (towards the edge) or above the lid, a sample is no ring.
        let far = (first.cx + (re + reach) * u.0, first.cy + (re + reach) * u.1);
        if p.radial_distance(far) > -1.0 {
            continue;
        }
        if let Some(lid) = pupil.lid_margin_y
            && far.1 < lid + 1.0
        {
            continue;
        }
        smooth3(&raw, &mut s);
        // The maximum nearest the first fit's ridge.
        let mid = samples / 2;
        let Some(&(i, v)) = local_maxima(&s, f32::MIN, 3)
            .iter()
            .min_by_key(|(i, _)| i.abs_diff(mid))
        else {
            continue;
        };
        let floor = s.iter().copied().fold(f32::MAX, f32::min);
        if v - floor < 0.5 * min_prominence {
            continue;
        }
        let (a, b) = (
            i.saturating_sub(peak_half),
            (i + peak_half + 1).min(raw.len()),
        );
        let r0 = lo + i as f64 * fine;
        if let Some(r) =
            parabola_peak(lo + a as f64 * fine, fine, &raw[a..b]).filter(|r| (r - r0).abs() <= 1.0)
        {
            fine_points.push((first.cx + r * u.0, first.cy + r * u.1));
        }
    }
    let fit = trimmed_ellipse(&fine_points, 3.0, 0.3).ok_or(RingFailure::FitFailed)?;
    let e = fit.model;
    let kept = fine_points
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, k)| **k)
        .map(|(q, _)| *q);
    Ok(RingFit {
        ellipse: e,
        rms_px: fit.rms_px,
        inlier_fraction: fit.inlier_count() as f64 / n as f64,
        max_gap_deg: max_gap_deg(kept, (e.cx, e.cy)),
        prominence,
        width_px,
        other_circle_diameter_px,
    })
}

/// Each ray's ridges that are not on `circle`.
fn off_circle(rays: &[RayCandidates], circle: &Circle, tolerance: f64) -> Vec<RayCandidates> {
    rays.iter()
        .map(|cands| {
            cands
                .iter()
                .filter(|(q, _)| circle.distance(*q).abs() > tolerance)
                .copied()
                .collect()
        })
        .collect()
}

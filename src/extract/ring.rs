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
    Circle, Ellipse, Point, RayCandidates, ransac_circle, refine_circle, trimmed_ellipse,
};
use super::ellipse_fit::{Free, robust_ellipse};
use super::pupil::PupilFit;
use super::rays::{local_maxima, max_gap_deg, smooth3, unit_rays};
use super::ring_profile::{FinePass, parabola_peak};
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
    pub ghost: Option<GhostRing>,
    /// The ring's typical prominence at calibration.
    pub prominence: Option<f64>,
    /// The ridge's width (standard deviation) the calibration saw, square px. Blur moves a
    /// ring's ridge inwards by σ²/2R (a circle convolved with a Gaussian peaks there), so
    /// a ring blurrier than at calibration (a hard session, the head out of focus) is
    /// measured smaller; its semi-axes are corrected by (σ² − σ_cal²)/2a.
    pub width_px: Option<f64>,
}

/// A reflection inside the instrument that draws a faint ring of fixed size, learned by
/// calibration (its size stays put while the trial lenses change the ring's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GhostRing {
    pub diameter_px: f64,
    /// How much its measured diameter scattered over the calibration recording.
    pub scatter_px: f64,
    /// Its typical prominence, when calibration saw it often enough to tell.
    pub prominence: Option<f64>,
    /// What it is centred on, when calibration could tell.
    pub centre: Option<GhostCentre>,
}

/// What an instrument's ghost ring is centred on (the reflection that makes it follows the
/// ring's optics or the pupil's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GhostCentre {
    Ring,
    Pupil,
}

impl GhostCentre {
    pub fn as_str(self) -> &'static str {
        match self {
            GhostCentre::Ring => "ring",
            GhostCentre::Pupil => "pupil",
        }
    }
}

impl GhostRing {
    /// Whether a circle of this diameter is the ghost's size: within three times the
    /// calibration's scatter (at least a pixel, what a coarse circle fit can tell).
    pub fn matches(&self, diameter_px: f64) -> bool {
        (diameter_px - self.diameter_px).abs() <= (3.0 * self.scatter_px).max(1.0)
    }

    /// Whether a ridge of this prominence is the ring rather than the ghost: nearer the
    /// ring's typical prominence than the ghost's (on a log scale). Without both learned,
    /// half the ring's prominence, or nothing, counts.
    fn ring_like(&self, prominence: f64, ring: Option<f64>) -> bool {
        match (ring, self.prominence) {
            (Some(r), Some(g)) if r > 1.5 * g => prominence >= (r * g).sqrt(),
            (Some(_), Some(_)) => false,
            (Some(r), None) => prominence >= 0.5 * r,
            (None, _) => false,
        }
    }
}

/// A circle of ridges: the strongest ridge of each ray near it, the circle refitted to
/// them, and their median prominence.
struct RidgeCircle {
    circle: Circle,
    points: Vec<Point>,
    support: usize,
    prominence: f64,
}

impl RidgeCircle {
    fn of(rays: &[RayCandidates], around: Circle, tolerance: f64) -> Self {
        let mut points = Vec::with_capacity(rays.len());
        let mut prominences = Vec::with_capacity(rays.len());
        for cands in rays {
            if let Some((q, s)) = cands
                .iter()
                .filter(|(q, _)| around.distance(*q).abs() <= tolerance)
                .max_by(|a, b| a.1.total_cmp(&b.1))
            {
                points.push(*q);
                prominences.push(*s);
            }
        }
        let circle = if points.len() >= 3 {
            refine_circle(&points, around)
        } else {
            around
        };
        RidgeCircle {
            circle,
            support: points.len(),
            prominence: high_median(&mut prominences),
            points,
        }
    }

    fn diameter_px(&self) -> f64 {
        2.0 * self.circle.r
    }
}

/// A second circle of ridges beside the ring.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherCircle {
    pub circle: Circle,
    pub prominence: f64,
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
    /// Without a prior: the best other circle of ridges, if one shows (what calibration
    /// learns a fixed-size ghost ring from).
    pub other_circle: Option<OtherCircle>,
    /// The ring has the instrument's ghost ring's size (the two cannot be told apart by
    /// size; the ring was taken for being as bright as a ring).
    pub at_ghost_size: bool,
    /// Standard errors of the mean diameter and of the centre (along one axis), square px:
    /// how well the points seen fix them.
    pub diameter_se_px: f64,
    pub centre_se_px: f64,
    /// Shares of the fine rays whose view of the ring the upper lid hid, and the pupil's
    /// edge (a ring reaching it).
    pub hidden_by_lid: f64,
    pub hidden_by_edge: f64,
    /// The ring measured in each field on its own (interlaced video), when both fields
    /// showed enough of it.
    pub fields: Option<FieldFits>,
}

/// The ring in each of the frame's two fields (the rows of one parity each), fitted with
/// the frame's ellipse shape: where the eye was at each field's moment, and how large the
/// ring was then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldFits {
    /// Each field's ring centre, square px, and its standard error (per axis).
    pub centres: [(f64, f64); 2],
    pub centre_se_px: [f64; 2],
    /// Each field's mean diameter and its standard error, square px.
    pub diameters: [f64; 2],
    pub diameter_se_px: [f64; 2],
}

/// How precisely one ridge peak is located at best (sub-pixel parabola on 8-bit samples),
/// px: the least residual scale the ring's fit assumes.
const PEAK_PRECISION_PX: f64 = 0.05;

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
    // Stop short of the pupil's edge: its rise is no ridge (two of its widths out, a
    // blurred edge has all but risen), and a ring that touches the edge is clipped anyway.
    let edge_margin = (0.04 * mean_r)
        .max(3.0)
        .max(1.0 + 2.0 * pupil.edge_width_px.unwrap_or(0.0));
    let r0 = r_min.max(0.05 * mean_r).max(2.0);
    let window = ((0.12 * mean_r / step) as usize).clamp(4, 40);
    let mut rays: Vec<RayCandidates> = Vec::with_capacity(n_coarse);
    // The brightest ridge of each ray (its level, 0..1): what tells glints from the ring.
    let mut peak_levels: Vec<Vec<f32>> = Vec::with_capacity(n_coarse);
    let mut widths: Vec<f64> = Vec::new();
    let (mut raw, mut s) = (Vec::new(), Vec::new());
    for u in unit_rays(n_coarse) {
        let r1 = (p.radius_towards(u.0, u.1) - edge_margin).min(r_max + 2.0 * step);
        raw.clear();
        let mut r = r0;
        let mut last = f32::NAN;
        while r <= r1 {
            let q = (centre.0 + r * u.0, centre.1 + r * u.1);
            // Under the lid (and just below its margin) there is no ring to see.
            if pupil.lid.is_some_and(|lid| lid.occludes(q, 2.0)) {
                break;
            }
            if let Some(v) = view.sample(q.0, q.1) {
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
    let needed = (0.35 * n_coarse as f64).ceil() as usize;
    let best =
        ransac_circle(&rays, tolerance, search.ransac_iterations).ok_or(RingFailure::NoCircle {
            agreeing: 0,
            rays: n_coarse,
        })?;
    let first_circle = RidgeCircle::of(&rays, best, tolerance);
    // The best circle of the ridges that are not on `c`, if enough rays agree on it.
    let other_than = |c: &RidgeCircle, least: usize| {
        let rest = off_circle(&rays, &c.circle, tolerance);
        ransac_circle(&rest, tolerance, search.ransac_iterations)
            .map(|o| RidgeCircle::of(&rest, o, tolerance))
            .filter(|o| o.support >= least)
    };
    let ghost = prior.and_then(|pr| pr.ghost);
    let ring_prominence = prior.and_then(|pr| pr.prominence);
    let (chosen, at_ghost_size) = match ghost {
        Some(g) if g.matches(first_circle.diameter_px()) => match other_than(&first_circle, needed)
        {
            // The ghost is the best circle and the ring another.
            Some(other)
                if !g.matches(other.diameter_px())
                    && g.ring_like(other.prominence, ring_prominence) =>
            {
                (other, false)
            }
            // The one circle has the ghost's size: the ring at that size when it is as
            // bright as a ring, else the ghost alone.
            _ if g.ring_like(first_circle.prominence, ring_prominence) => (first_circle, true),
            _ => return Err(RingFailure::OnlyGhost),
        },
        _ => (first_circle, false),
    };
    // Half the rays: a circle of stray ridges is no ring.
    let other_circle = if prior.is_none() {
        other_than(&chosen, n_coarse / 2).map(|o| OtherCircle {
            circle: o.circle,
            prominence: o.prominence,
        })
    } else {
        None
    };
    if chosen.support < needed {
        return Err(RingFailure::NoCircle {
            agreeing: chosen.support,
            rays: n_coarse,
        });
    }
    let points = chosen.points;
    let prominence = chosen.prominence;
    let width_px = {
        let mut w = widths;
        high_median(&mut w).clamp(0.5, 0.25 * mean_r)
    };
    let first = trimmed_ellipse(&points, 3.0, 0.4)
        .ok_or(RingFailure::FitFailed)?
        .model;
    // Where the ghost is in this frame, when calibration learned what it is centred on.
    let ghost_circle = ghost.and_then(|g| {
        let (cx, cy) = match g.centre? {
            GhostCentre::Ring => (first.cx, first.cy),
            GhostCentre::Pupil => (p.cx, p.cy),
        };
        Some(Circle {
            cx,
            cy,
            r: 0.5 * g.diameter_px,
        })
    });
    let pass = FinePass::new(
        pupil,
        (n, width_px),
        (glint_level, min_prominence),
        ghost_circle,
    );
    let mut seen = pass.points(&first, |x, y| view.sample(x, y));
    // The fine profiles measure the width far better than the coarse steps.
    let width_px = if seen.widths.len() >= 8 {
        high_median(&mut seen.widths)
    } else {
        width_px
    };
    let start = trimmed_ellipse(&seen.points, 3.0, 0.3).ok_or(RingFailure::FitFailed)?;
    let fit = robust_ellipse(&seen.points, &start.model, PEAK_PRECISION_PX, Free::All)
        .ok_or(RingFailure::FitFailed)?;
    let mut e = fit.model;
    if let Some(reference) = prior.and_then(|pr| pr.width_px) {
        let excess = width_px * width_px - reference * reference;
        e.semi_major += excess / (2.0 * e.semi_major);
        e.semi_minor += excess / (2.0 * e.semi_minor);
    }
    let kept = seen
        .points
        .iter()
        .zip(&fit.weights)
        .filter(|(_, w)| **w > 0.0)
        .map(|(q, _)| *q);
    // Each field on its own, with the ellipse's shape: where the eye was at each field's
    // moment, and how large the ring was then.
    let field = |parity: usize| {
        let points = pass
            .points(&e, |x, y| view.sample_field(x, y, parity))
            .points;
        robust_ellipse(&points, &e, PEAK_PRECISION_PX, Free::CentreAndSize)
    };
    let fields = field(0).zip(field(1)).map(|(a, b)| FieldFits {
        centres: [(a.model.cx, a.model.cy), (b.model.cx, b.model.cy)],
        centre_se_px: [a.centre_se_px, b.centre_se_px],
        diameters: [a.model.mean_diameter(), b.model.mean_diameter()],
        diameter_se_px: [a.diameter_se_px, b.diameter_se_px],
    });
    Ok(RingFit {
        ellipse: e,
        rms_px: fit.scale_px,
        inlier_fraction: fit.inlier_count() as f64 / n as f64,
        max_gap_deg: max_gap_deg(kept, (e.cx, e.cy)),
        prominence,
        width_px,
        other_circle,
        at_ghost_size,
        diameter_se_px: fit.diameter_se_px,
        centre_se_px: fit.centre_se_px,
        hidden_by_lid: seen.hidden_by_lid as f64 / n as f64,
        hidden_by_edge: seen.hidden_by_edge as f64 / n as f64,
        fields,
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

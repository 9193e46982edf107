//! One frame: find the pupil and the ring reflex and measure them in square pixels.
//!
//! 1. **Pupil** ([`super::pupil`]): candidates scored by shape and by contrast against
//!    the iris all around them, the best few fitted to their edge; the first good fit wins.
//! 2. **Ring** ([`super::ring`]): ridges inside the fitted pupil, a RANSAC circle among
//!    them (not the instrument's ghost ring), a fine ellipse fit.
//! 3. **Combing**: at strong edges around the pupil, the mismatch between a row and its
//!    neighbours from the other field, over the mismatch with its own field's neighbours.
//!
//! [`detect_tracked`] first fits around the previous frame's pupil and searches only when
//! that fit does not hold.
//!
//! Without a [`SearchPrior`] every size the frame can hold is searched (what `accom
//! calibrate` does before it knows the instrument); with one, only the sizes the instrument
//! produces, which is faster and rejects look-alikes.

use super::ellipse::Circle;
use super::pupil::{Candidate, PupilFailure, PupilFit, Reach, SearchRange, candidates, fit_pupil};
use super::ring::{RingFailure, RingFit, RingPrior, RingSearch, find_ring};
use super::view::{BoxSums, FrameView};

/// What the instrument's calibration says to look for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchPrior {
    /// Pupil diameters to search, square px.
    pub pupil_diameter_px: (f64, f64),
    /// The least candidate score that can be a pupil (0..1 scale).
    pub min_pupil_score: f32,
    pub ring: RingPrior,
}

/// Knobs of the per-frame detector (see docs/extraction.md for what they cost and buy).
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorOptions {
    pub ring_rays: usize,
    pub pupil_rays: usize,
    /// RANSAC hypotheses per circle.
    pub ransac_iterations: usize,
    /// The largest standard error of a ring's refraction (from how well the points seen fix
    /// its mean diameter, over the calibration's slope) a frame is kept with, D.
    pub ring_precision_limit_d: f64,
    /// Pupil candidates fitted at most with a prior (half as many again without one: every
    /// size is searched, so more look-alikes compete). Fits, not scores, decide: lashes,
    /// a lid corner or the ring's interior can outscore a pupil of low contrast.
    pub max_candidates: usize,
    pub prior: Option<SearchPrior>,
}

impl Default for DetectorOptions {
    fn default() -> Self {
        DetectorOptions {
            ring_rays: 90,
            pupil_rays: 60,
            ransac_iterations: 60,
            ring_precision_limit_d: 0.1,
            max_candidates: 8,
            prior: None,
        }
    }
}

/// Least candidate score searched for without a prior: about eight grey levels of
/// iris-over-pupil contrast.
const DEFAULT_MIN_PUPIL_SCORE: f32 = 0.03;

/// What one frame shows, before calibration and temporal rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub pupil: Option<PupilFit>,
    pub ring: Option<RingFit>,
    /// Inter-field mismatch at edges (about 1 or less when the two fields agree).
    pub combing: f64,
    /// The candidate the pupil was fitted from (or the best one tried).
    pub candidate: Option<Candidate>,
    pub pupil_failure: Option<PupilFailure>,
    pub ring_failure: Option<RingFailure>,
}

impl DetectorOptions {
    fn search_range(&self, view: &FrameView) -> SearchRange {
        let frame_r = 0.48 * view.width_sq().min(view.height as f64);
        match &self.prior {
            Some(p) => SearchRange {
                min_radius_px: 0.5 * p.pupil_diameter_px.0,
                max_radius_px: (0.5 * p.pupil_diameter_px.1).min(frame_r),
                min_score: p.min_pupil_score,
            },
            // Pupils of 2 mm at 30 px/mm are 60 px across; smaller dark blobs (gaps
            // between lashes, text) are no pupil of any instrument.
            None => SearchRange {
                min_radius_px: 25.0,
                max_radius_px: frame_r,
                min_score: DEFAULT_MIN_PUPIL_SCORE,
            },
        }
    }
}

/// Measures the pupil and the ring of one frame.
pub fn detect(view: &FrameView, opts: &DetectorOptions) -> Detection {
    detect_tracked(view, opts, None)
}

/// Whether a fit around the previous frame's pupil can stand for a full search: most of
/// the edge the lid leaves in view seen, and about the previous size.
fn tracked_fit_holds(fit: &PupilFit, previous: &PupilFit) -> bool {
    let (d, p) = (
        fit.ellipse.mean_diameter(),
        previous.ellipse.mean_diameter(),
    );
    let in_view = 1.0 - fit.lid.map_or(0.0, |lid| lid.hidden_fraction(&fit.ellipse));
    fit.inlier_fraction >= 0.7 * in_view && (d / p - 1.0).abs() < 0.15
}

/// Measures one frame, first around `previous` (the pupil of the frame before, when there
/// was one): the pupil moves little between frames, and a fit that holds there saves the
/// full candidate search. A fit that does not hold falls back to the full search, and is
/// used only when that finds no pupil: a wrong previous frame cannot mislead a frame the
/// full search can measure.
pub fn detect_tracked(
    view: &FrameView,
    opts: &DetectorOptions,
    previous: Option<&PupilFit>,
) -> Detection {
    let range = opts.search_range(view);
    let tracked = previous.and_then(|p| {
        let candidate = Candidate {
            circle: Circle {
                cx: p.ellipse.cx,
                cy: p.ellipse.cy,
                r: 0.5 * p.ellipse.mean_diameter(),
            },
            score: p.contrast() as f32,
            contrast: p.contrast() as f32,
            inside_level: p.pupil_level as f32,
            outside_level: p.iris_level as f32,
        };
        fit_pupil(
            view,
            &candidate,
            opts.pupil_rays,
            &range,
            opts.ransac_iterations,
            Reach::Previous,
        )
        .ok()
        .map(|fit| (candidate, fit, tracked_fit_holds(&fit, p)))
    });
    let from_tracked = |(candidate, pupil, _): (Candidate, PupilFit, bool)| Detection {
        pupil: Some(pupil),
        ring: None,
        combing: 1.0,
        candidate: Some(candidate),
        pupil_failure: None,
        ring_failure: None,
    };
    let mut detection = match tracked {
        Some(t) if t.2 => from_tracked(t),
        _ => {
            let searched = search_pupil(view, opts, &range);
            // A fit around the previous pupil that passed every check of a pupil but not
            // the tracking's (lashes over the edge, a lid, a size change) still beats
            // nothing when the full search finds no pupil.
            match tracked {
                Some(t) if searched.pupil.is_none() => from_tracked(t),
                _ => searched,
            }
        }
    };
    let Some(pupil) = detection.pupil else {
        return detection;
    };
    let search = RingSearch {
        rays: opts.ring_rays,
        ransac_iterations: opts.ransac_iterations,
    };
    match find_ring(view, &pupil, opts.prior.as_ref().map(|p| &p.ring), &search) {
        Ok(r) => detection.ring = Some(r),
        Err(e) => detection.ring_failure = Some(e),
    }
    let e = pupil.ellipse;
    detection.combing = combing_index(
        view,
        &Circle {
            cx: e.cx,
            cy: e.cy,
            // The iris around the pupil too: a lid or a lens change shows there.
            r: 1.5 * e.semi_major + 10.0,
        },
    );
    detection
}

/// The full search: every candidate the range allows, the best few fitted.
fn search_pupil(view: &FrameView, opts: &DetectorOptions, range: &SearchRange) -> Detection {
    let sums = BoxSums::new(view);
    let keep = if opts.prior.is_some() {
        opts.max_candidates
    } else {
        3 * opts.max_candidates / 2
    };
    let found = candidates(&sums, range, keep.max(1));
    let mut detection = Detection {
        pupil: None,
        ring: None,
        combing: 1.0,
        candidate: found.first().copied(),
        pupil_failure: None,
        ring_failure: None,
    };
    if found.is_empty() {
        let best = candidates(
            &sums,
            &SearchRange {
                min_score: f32::MIN,
                ..*range
            },
            1,
        );
        detection.pupil_failure = Some(PupilFailure::NoCandidate {
            best_score: best.first().map_or(0.0, |c| c.score),
        });
        return detection;
    }
    // Every candidate is fitted: a dark iris around the pupil (or a dark disc around the
    // iris) fits too, and of two nested fits the inner one is the pupil. Among the rest,
    // the best-supported fit wins.
    let mut fits: Vec<(Candidate, PupilFit)> = Vec::with_capacity(found.len());
    for c in &found {
        match fit_pupil(
            view,
            c,
            opts.pupil_rays,
            range,
            opts.ransac_iterations,
            Reach::Candidate,
        ) {
            Ok(fit) => fits.push((*c, fit)),
            Err(e) => {
                if detection.pupil_failure.is_none() {
                    detection.pupil_failure = Some(e);
                }
            }
        }
    }
    // An outer fit gives way to a disc inside it that is darker than its own rim (a
    // pupil inside a dark iris); not to one as dark (the ring's interior inside a pupil).
    let holds_another = |outer: &PupilFit| {
        let (o, r) = (outer.ellipse, 0.5 * outer.ellipse.mean_diameter());
        let darker = outer.rim_level - (0.25 * (outer.iris_level - outer.pupil_level)).max(0.03);
        fits.iter().any(|(_, inner)| {
            let i = inner.ellipse;
            (i.cx - o.cx).hypot(i.cy - o.cy) < 0.5 * r
                && 0.5 * i.mean_diameter() < 0.8 * r
                && inner.pupil_level < darker
        })
    };
    let best = fits
        .iter()
        .filter(|(_, f)| !holds_another(f))
        .max_by(|a, b| {
            (a.1.inlier_fraction * a.1.contrast())
                .total_cmp(&(b.1.inlier_fraction * b.1.contrast()))
        })
        .map(|(c, f)| ((), *c, *f));
    if let Some((_, candidate, pupil)) = best {
        detection.pupil_failure = None;
        detection.candidate = Some(candidate);
        detection.pupil = Some(pupil);
    }
    detection
}

/// How much the two fields differ around the pupil: the larger of two ratios of the
/// mismatch of a row with the other field's neighbours over that with its own field's.
/// At vertical edges, for an eye that moved between the fields; and over 5-px row
/// averages everywhere, for content that changed between them (a lid, a lens swapped) in
/// regions without edges. About 0.5–1 when the fields agree.
fn combing_index(view: &FrameView, roi: &Circle) -> f64 {
    let par = view.pixel_aspect;
    let x0 = (((roi.cx - roi.r) / par).max(3.0)) as usize;
    let x1 = (((roi.cx + roi.r) / par) as usize).min(view.width.saturating_sub(3));
    let y0 = ((roi.cy - roi.r).max(2.0)) as usize;
    let y1 = ((roi.cy + roi.r) as usize).min(view.height.saturating_sub(3));
    let (mut cross, mut same) = (0.0f64, 0.0f64);
    let (mut cross_rows, mut same_rows) = (0.0f64, 0.0f64);
    // Rows of one field (every other row) against both fields' neighbours: the ratio is
    // the same at half the cost; large pupils take every fourth row (still one field).
    let row_step = if y1.saturating_sub(y0) > 160 { 4 } else { 2 };
    if x1 <= x0 || y1 <= y0 {
        return 1.0;
    }
    // The region and the two pixels around it that the differences reach, read once.
    let (xs, ys) = (x0 - 2..x1 + 2, y0 - 2..y1 + 2);
    let stride = xs.len();
    let mut region = Vec::with_capacity(stride * ys.len());
    view.window(xs, ys, &mut region);
    let pixel = |x: usize, y: usize| region[(y + 2 - y0) * stride + x + 2 - x0];
    let row_mean = |x: usize, y: usize| {
        (pixel(x - 2, y) + pixel(x - 1, y) + pixel(x, y) + pixel(x + 1, y) + pixel(x + 2, y)) / 5.0
    };
    for y in (y0..y1).step_by(row_step) {
        for x in (x0..x1).step_by(2) {
            let v = pixel(x, y);
            let edge = (pixel(x + 1, y) - pixel(x - 1, y)).abs();
            if edge >= 0.08 {
                cross += f64::from((v - 0.5 * (pixel(x, y - 1) + pixel(x, y + 1))).abs());
                same += f64::from((v - 0.5 * (pixel(x, y - 2) + pixel(x, y + 2))).abs());
            }
            if x % 6 == x0 % 6 {
                let m = row_mean(x, y);
                cross_rows +=
                    f64::from((m - 0.5 * (row_mean(x, y - 1) + row_mean(x, y + 1))).abs());
                same_rows += f64::from((m - 0.5 * (row_mean(x, y - 2) + row_mean(x, y + 2))).abs());
            }
        }
    }
    let ratio = |c: f64, s: f64| if s <= 0.0 { 1.0 } else { c / s };
    ratio(cross, same).max(ratio(cross_rows, same_rows))
}

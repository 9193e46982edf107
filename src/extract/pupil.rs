//! The pupil: candidates found by shape and contrast, then fitted to its edge.
//!
//! **Candidates.** A pupil is a dark disc with brighter iris all around it. For a centre
//! and radius `r`, eight sectors compare the darkest of three boxes just inside the edge
//! (at 0.56, 0.72 and 0.88 r: the bright ring crosses two of them at most) with a box
//! just outside it (1.12–1.4 r); the candidate's score is the third-lowest of the
//! eight differences (two sectors may be lid or lashes), less how much the inside boxes
//! are brighter than the centre (a dark pupil inside a larger disc is not that disc's
//! interior). Field stops, black borders and letterboxing are dark but have dark on some
//! side too, so they score low whatever their darkness, and nothing assumes the pupil is
//! the darkest place or near the middle. Seeds are the local maxima, on a grid a fifth of
//! the radius apart per radius, of a rough score that tolerates an off-centre seed; they
//! are refined by hill climbing on the full score, and each candidate also offers the
//! darkest disc inside it (a pupil inside a dark iris).
//!
//! **Edge fit.** Rays from the candidate's centre; per ray up to four dark-to-bright steps
//! (gradient maxima) that lead to a brighter plateau, so the inner flank of the bright
//! measurement ring (a step up followed by a fall) is no pupil edge. A three-point RANSAC
//! circle chooses among them, then a geometric refinement and an ellipse when the arc is
//! long enough. Upward rays without an edge on the circle locate the upper lid's margin.
//!
//! One file past 800 lines because candidates and the edge fit share the disc model and
//! its levels (the fit's checks restate the candidate's inside/outside test at the edge).

use super::ellipse::{
    Circle, Ellipse, Point, RayCandidates, fit_circle_algebraic, ransac_circle, refine_circle,
    strongest_on_circle, trimmed_ellipse,
};
use super::lid::{LidMargin, find_lid};
use super::rays::{local_maxima, max_gap_deg, smooth3, unit_rays};
use super::view::{BoxSums, FrameView};
use crate::base::robust::high_median;

/// One candidate disc, square pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub circle: Circle,
    pub score: f32,
    /// Median of the eight outside-minus-inside differences.
    pub contrast: f32,
    pub inside_level: f32,
    pub outside_level: f32,
}

/// Where to look: radii in square pixels, and the least score that counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchRange {
    pub min_radius_px: f64,
    pub max_radius_px: f64,
    pub min_score: f32,
}

const SECTORS: usize = 8;
/// Unit vectors of the eight sectors.
const DIRECTIONS: [(f64, f64); SECTORS] = [
    (1.0, 0.0),
    (
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ),
    (0.0, 1.0),
    (
        -std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
    ),
    (-1.0, 0.0),
    (
        -std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ),
    (0.0, -1.0),
    (
        std::f64::consts::FRAC_1_SQRT_2,
        -std::f64::consts::FRAC_1_SQRT_2,
    ),
];

/// The score of a disc at `(cx, cy)` of radius `r`.
fn score_disc(sums: &BoxSums, cx: f64, cy: f64, r: f64) -> Option<Candidate> {
    let centre = sums.square(cx, cy, 0.3 * r)?;
    let mut diffs = [0f32; SECTORS];
    let mut inside = [0f32; SECTORS];
    let mut outside = [0f32; SECTORS];
    for (k, (ux, uy)) in DIRECTIONS.iter().enumerate() {
        // Three boxes inside the edge, the darkest counts: a thick bright measurement ring
        // can cross two of them. (A pupil's dark iris scores too, for its pupil: both are
        // fitted and the inner one is kept, see `detect`.)
        let box_at = |f: f64, half: f64| sums.square(cx + f * r * ux, cy + f * r * uy, half * r);
        let i = [box_at(0.56, 0.08), box_at(0.72, 0.08), box_at(0.88, 0.08)]
            .into_iter()
            .flatten()
            .reduce(f32::min);
        let o = box_at(1.26, 0.14);
        inside[k] = i.unwrap_or(centre);
        // An outside box beyond the frame or wholly masked says nothing: no contrast.
        outside[k] = o.unwrap_or(inside[k]);
        diffs[k] = outside[k] - inside[k];
    }
    let mut sorted = diffs;
    sorted.sort_by(f32::total_cmp);
    inside.sort_by(f32::total_cmp);
    outside.sort_by(f32::total_cmp);
    // Inside boxes brighter than the centre: a smaller dark disc inside this one.
    let interior_rise = (inside[SECTORS / 2] - centre).max(0.0);
    Some(Candidate {
        circle: Circle { cx, cy, r },
        score: sorted[2] - interior_rise,
        contrast: 0.5 * (sorted[3] + sorted[4]),
        inside_level: centre.min(inside[SECTORS / 2]),
        outside_level: outside[SECTORS / 2],
    })
}

/// A score that a centre off by a quarter of the radius still earns, to seed the hill
/// climb: the boxes around `1.3 r` against the inside, taken as the second-darkest of a
/// centre box and four boxes half-way out (the measurement ring, a glint or a crescent
/// brightens some of them, not most). Boxes beyond the frame are left out rather than
/// counted as no contrast: at `1.3 r` they leave the frame well before the pupil does (a
/// large pupil near an edge), and [`score_disc`] judges the seed at the edge itself.
fn rough_score(sums: &BoxSums, cx: f64, cy: f64, r: f64) -> Option<Candidate> {
    rough_score_inside(sums, cx, cy, r, rough_inside(sums, cx, cy, r)?)
}

/// The inside level of [`rough_score`].
fn rough_inside(sums: &BoxSums, cx: f64, cy: f64, r: f64) -> Option<f32> {
    let mut inner = [
        sums.square(cx, cy, 0.2 * r)?,
        f32::MAX,
        f32::MAX,
        f32::MAX,
        f32::MAX,
    ];
    for (k, (ux, uy)) in DIRECTIONS.iter().skip(1).step_by(2).enumerate() {
        if let Some(v) = sums.square(cx + 0.55 * r * ux, cy + 0.55 * r * uy, 0.15 * r) {
            inner[k + 1] = v;
        }
    }
    inner.sort_by(f32::total_cmp);
    Some(inner[1].min(inner[0] + 0.5))
}

/// [`rough_score`] with its inside level already measured.
fn rough_score_inside(sums: &BoxSums, cx: f64, cy: f64, r: f64, inside: f32) -> Option<Candidate> {
    let mut outside = [0f32; SECTORS];
    let mut present = 0;
    for (ux, uy) in DIRECTIONS {
        if let Some(o) = sums.square(cx + 1.3 * r * ux, cy + 1.3 * r * uy, 0.15 * r) {
            outside[present] = o;
            present += 1;
        }
    }
    // Two sectors of eight may be lid or lashes; a missing box counts as one of the
    // brightest. Fewer than six boxes: too little of the surround to say.
    let seen = outside.get_mut(..present).filter(|s| s.len() >= 6)?;
    seen.sort_by(f32::total_cmp);
    Some(Candidate {
        circle: Circle { cx, cy, r },
        score: seen[present - 6] - inside,
        contrast: seen[present / 2] - inside,
        inside_level: inside,
        outside_level: seen[present / 2],
    })
}

/// Radii tried: geometric steps of 25 % over the range (the climb refines the radius; a
/// disc's score falls slowly with the radius, see [`score_disc`]'s two inside boxes).
fn radii(range: &SearchRange) -> Vec<f64> {
    let mut out = Vec::new();
    let mut r = range.min_radius_px.max(6.0);
    while r <= range.max_radius_px * 1.0001 {
        out.push(r);
        r *= 1.25;
    }
    if out.is_empty() {
        out.push(range.max_radius_px.max(6.0));
    }
    out
}

/// The best candidates (at most `keep`), best first, after hill climbing; an empty list
/// when nothing scores at least `range.min_score`.
pub fn candidates(sums: &BoxSums, range: &SearchRange, keep: usize) -> Vec<Candidate> {
    let (w_sq, h_sq) = sums.extent_sq();
    let mut found: Vec<Candidate> = Vec::new();
    let mut grid: Vec<f32> = Vec::new();
    for r in radii(range) {
        // A fifth of the radius: a centre off by more than about 0.15 r already has iris in
        // one inside box and pupil in the opposite outside box, and scores little.
        let step = (r / 5.0).max(2.0);
        let nx = ((w_sq / step) as usize).max(1);
        let ny = ((h_sq / step) as usize).max(1);
        let at = |i: usize, j: usize| ((i as f64 + 0.5) * step, (j as f64 + 0.5) * step);
        // The inside first: a pupil's is darker than most of the frame at its own scale,
        // so the surround is only measured where the inside is below the median.
        grid.clear();
        grid.extend(
            (0..ny)
                .flat_map(|j| (0..nx).map(move |i| (i, j)))
                .map(|(i, j)| {
                    let (x, y) = at(i, j);
                    rough_inside(sums, x, y, r).unwrap_or(f32::MAX)
                }),
        );
        let typical = {
            let mut sorted: Vec<f32> = grid.iter().copied().filter(|v| *v < f32::MAX).collect();
            if sorted.is_empty() {
                continue;
            }
            let mid = sorted.len() / 2;
            *sorted.select_nth_unstable_by(mid, f32::total_cmp).1
        };
        for (k, v) in grid.iter_mut().enumerate() {
            let (x, y) = at(k % nx, k / nx);
            *v = if *v <= typical {
                rough_score_inside(sums, x, y, r, *v).map_or(f32::MIN, |c| c.score)
            } else {
                f32::MIN
            };
        }
        // Seeds: local maxima of the rough score with any contrast at all (the climb
        // finds the centre, and the full score then decides).
        for j in 0..ny {
            for i in 0..nx {
                let v = grid[j * nx + i];
                if v <= 0.0 {
                    continue;
                }
                let mut maximum = true;
                'n: for dj in -1i64..=1 {
                    for di in -1i64..=1 {
                        let (ii, jj) = (i as i64 + di, j as i64 + dj);
                        if (di, dj) == (0, 0)
                            || ii < 0
                            || jj < 0
                            || ii >= nx as i64
                            || jj >= ny as i64
                        {
                            continue;
                        }
                        let u = grid[jj as usize * nx + ii as usize];
                        // Ties go to the first, so a flat patch yields one maximum.
                        if u > v || (u == v && (dj < 0 || (dj == 0 && di < 0))) {
                            maximum = false;
                            break 'n;
                        }
                    }
                }
                if maximum {
                    let (x, y) = at(i, j);
                    found.extend(rough_score(sums, x, y, r));
                }
            }
        }
    }
    found.sort_by(|a, b| b.score.total_cmp(&a.score));
    // Non-maximum suppression: one candidate per place.
    let mut distinct: Vec<Candidate> = Vec::new();
    for c in found {
        // The same place at about the same size (within one radius step); a dark disc
        // inside a larger one (the ring's interior inside the pupil, a large pupil inside
        // a dark iris) is another candidate.
        let near = distinct.iter().any(|d| {
            (d.circle.cx - c.circle.cx).hypot(d.circle.cy - c.circle.cy)
                < 0.5 * d.circle.r.min(c.circle.r)
                && d.circle.r.max(c.circle.r) < 1.2 * d.circle.r.min(c.circle.r)
        });
        if !near {
            distinct.push(c);
        }
        if distinct.len() >= 4 * keep {
            break;
        }
    }
    let mut climbed: Vec<Candidate> = distinct
        .into_iter()
        .map(|c| {
            let radius_px = (0.8 * range.min_radius_px, 1.25 * range.max_radius_px);
            climb(sums, c, radius_px)
        })
        .filter(|c| c.score >= range.min_score)
        .collect();
    climbed.sort_by(|a, b| b.score.total_cmp(&a.score));
    // Seeds that climbed to the same disc; a pupil and the dark iris around it stay two.
    climbed.dedup_by(|a, b| {
        (a.circle.cx - b.circle.cx).hypot(a.circle.cy - b.circle.cy) < 0.3 * b.circle.r
            && a.circle.r.max(b.circle.r) < 1.1 * a.circle.r.min(b.circle.r)
    });
    climbed.truncate(keep);
    // A dark iris in a bright sclera can outscore the pupil inside it by far, and a large
    // pupil lies close to its centre and size; so each candidate also offers the best
    // darker disc inside it (the detector keeps the inner of two nested fits).
    let inner: Vec<Candidate> = climbed
        .iter()
        .filter_map(|c| darker_disc_inside(sums, c, range))
        .collect();
    for c in inner {
        let known = climbed.iter().any(|d| {
            (d.circle.cx - c.circle.cx).hypot(d.circle.cy - c.circle.cy) < 0.3 * d.circle.r
                && d.circle.r.max(c.circle.r) < 1.1 * d.circle.r.min(c.circle.r)
                && d.inside_level < c.inside_level + 0.02
        });
        if !known {
            climbed.push(c);
        }
    }
    climbed
}

/// The darkest disc of 0.6–0.9 times `outer`'s radius, centred within 0.4 of it, that
/// scores at least `range.min_score` and is clearly darker inside than `outer`. Darkest,
/// not best-scoring: a disc that is mostly `outer` still has its bright surround and
/// outscores a pupil whose surround is a dark iris.
fn darker_disc_inside(sums: &BoxSums, outer: &Candidate, range: &SearchRange) -> Option<Candidate> {
    let o = outer.circle;
    let mut best: Option<Candidate> = None;
    for f in [0.6, 0.7, 0.8, 0.9] {
        let r = f * o.r;
        if r < range.min_radius_px {
            continue;
        }
        for j in -4i32..=4 {
            for i in -4i32..=4 {
                let (dx, dy) = (0.1 * o.r * f64::from(i), 0.1 * o.r * f64::from(j));
                if dx.hypot(dy) > 0.4 * o.r {
                    continue;
                }
                if let Some(c) = score_disc(sums, o.cx + dx, o.cy + dy, r)
                    && c.score >= range.min_score
                    && c.inside_level < outer.inside_level - 0.02
                    && best.is_none_or(|b| c.inside_level < b.inside_level)
                {
                    best = Some(c);
                }
            }
        }
    }
    // Not climbed: the score would walk it back out to `outer`, which scores higher; the
    // edge fit only needs a start near the edge.
    best
}

/// Hill climbing on the score: centre moves of a tenth of the radius, radius steps of 4 %,
/// halved until they are small; radii kept within `radius_px`.
fn climb(sums: &BoxSums, start: Candidate, radius_px: (f64, f64)) -> Candidate {
    let mut best = start;
    let mut step = start.circle.r / 6.0;
    let mut scale = 1.08;
    for _ in 0..40 {
        let c = best.circle;
        let mut improved = false;
        for (dx, dy, f) in [
            (step, 0.0, 1.0),
            (-step, 0.0, 1.0),
            (0.0, step, 1.0),
            (0.0, -step, 1.0),
            (0.0, 0.0, scale),
            (0.0, 0.0, 1.0 / scale),
        ] {
            let r = (c.r * f).clamp(radius_px.0, radius_px.1);
            if let Some(n) = score_disc(sums, c.cx + dx, c.cy + dy, r)
                && n.score > best.score
            {
                best = n;
                improved = true;
            }
        }
        if !improved {
            // The edge fit finds the edge to a fraction of a pixel: the candidate only has
            // to be near it.
            if step < (0.02 * c.r).max(0.75) {
                break;
            }
            step /= 2.0;
            scale = 1.0 + (scale - 1.0) / 2.0;
        }
    }
    best
}

/// The fitted pupil, square pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PupilFit {
    pub ellipse: Ellipse,
    /// Rays whose edge agreed with the fit.
    pub inlier_fraction: f64,
    /// The upper lid's margin, where it reaches into the pupil.
    pub lid: Option<LidMargin>,
    /// How wide the edge's rise is (standard deviation of a blurred step), square px, when
    /// enough of the edge was seen to tell.
    pub edge_width_px: Option<f64>,
    /// Median levels inside the pupil, just inside its edge, and just outside it (0..1).
    pub pupil_level: f64,
    pub rim_level: f64,
    pub iris_level: f64,
    /// Height over width of the edge's outline when the whole edge was seen (what a round
    /// pupil tells of the pixel aspect); `None` when part of the edge was missing.
    pub height_over_width: Option<f64>,
}

impl PupilFit {
    /// Iris minus pupil level.
    pub fn contrast(&self) -> f64 {
        self.iris_level - self.pupil_level
    }
}

/// Why a candidate did not become a pupil.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PupilFailure {
    /// Nothing in the frame looks like a dark disc with iris around it (best score).
    NoCandidate { best_score: f32 },
    /// Too few rays found an edge on one circle.
    FewEdges { found: usize, needed: usize },
    /// The fitted disc is not darker inside than outside.
    NotDark { separation: f64 },
    /// The fit's size is outside the range searched.
    OutOfRange { diameter_px: f64 },
    /// Brighter just inside the edge than at the centre: a darker disc inside this one
    /// (the pupil inside a dark iris); the rise from centre to rim.
    DarkerInside { rise: f64 },
    /// Bright just outside the edge but dark again beyond: a bright band (the measurement
    /// ring) around a dark disc, not iris around a pupil (level beyond over the inside).
    DarkBeyond { beyond: f64 },
}

impl PupilFailure {
    pub fn code(&self) -> &'static str {
        match self {
            PupilFailure::NoCandidate { .. } => "no_pupil_candidate",
            PupilFailure::FewEdges { .. } => "pupil_edge_not_closed",
            PupilFailure::NotDark { .. } => "pupil_not_dark",
            PupilFailure::OutOfRange { .. } => "pupil_size_out_of_range",
            PupilFailure::DarkBeyond { .. } => "bright_band_not_iris",
            PupilFailure::DarkerInside { .. } => "darker_disc_inside",
        }
    }

    pub fn describe(&self) -> String {
        match self {
            PupilFailure::NoCandidate { best_score } => format!(
                "no dark disc with brighter iris all around it (best contrast {best_score:.3})"
            ),
            PupilFailure::FewEdges { found, needed } => {
                format!("only {found} rays found the pupil's edge on one circle (need {needed})")
            }
            PupilFailure::NotDark { separation } => {
                format!("the fitted disc is not darker than around it ({separation:+.3})")
            }
            PupilFailure::OutOfRange { diameter_px } => {
                format!(
                    "the fitted pupil is {diameter_px:.0} px across, outside the range searched"
                )
            }
            PupilFailure::DarkerInside { rise } => format!(
                "the disc is {rise:.3} brighter at its rim than at its centre: a darker disc (the pupil) is inside it"
            ),
            PupilFailure::DarkBeyond { beyond } => format!(
                "a dark disc in a bright band with dark beyond it ({beyond:+.3}): the ring, not the iris"
            ),
        }
    }
}

fn mean(values: &[f32]) -> f32 {
    values.iter().sum::<f32>() / values.len().max(1) as f32
}

/// How far from a candidate's radius its edge is looked for: a search candidate is rough,
/// the previous frame's pupil close.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reach {
    Candidate,
    Previous,
}

/// Fits the pupil's edge around a candidate with `rays` rays.
pub fn fit_pupil(
    view: &FrameView,
    candidate: &Candidate,
    rays: usize,
    range: &SearchRange,
    ransac_iterations: usize,
    reach: Reach,
) -> Result<PupilFit, PupilFailure> {
    let c = candidate.circle;
    let contrast = candidate.contrast.max(0.02);
    let step = (c.r / 60.0).max(1.0);
    let (r_lo, r_hi) = match reach {
        Reach::Candidate => (0.55 * c.r, 1.5 * c.r + 4.0),
        Reach::Previous => (0.75 * c.r - 4.0, 1.25 * c.r + 6.0),
    };
    let r_lo = r_lo.max(1.0);
    let count = ((r_hi - r_lo) / step) as usize;
    // A plateau a tenth of the radius long on each side of a step.
    let plateau = ((0.1 * c.r / step) as usize).max(3);
    let mut candidates_per_ray: Vec<RayCandidates> = Vec::with_capacity(rays);
    let (mut raw, mut s, mut grad) = (
        Vec::with_capacity(count),
        Vec::with_capacity(count),
        Vec::with_capacity(count),
    );
    for u in unit_rays(rays) {
        raw.clear();
        let mut last = candidate.inside_level;
        let mut present = 0usize;
        for i in 0..count {
            let r = r_lo + i as f64 * step;
            // Masked or outside samples repeat the last value: no edge is invented there.
            match view.sample(c.cx + r * u.0, c.cy + r * u.1) {
                Some(v) => {
                    last = v;
                    present += 1;
                }
                None if !view.contains(c.cx + r * u.0, c.cy + r * u.1) => {
                    break;
                }
                None => {}
            }
            raw.push(last);
        }
        if present < count / 3 || raw.len() < 2 * plateau + 6 {
            candidates_per_ray.push(Vec::new());
            continue;
        }
        smooth3(&raw, &mut s);
        grad.clear();
        grad.extend((0..s.len()).map(|i| {
            if i < 2 || i + 2 >= s.len() {
                0.0
            } else {
                (s[i + 2] + s[i + 1] - s[i - 1] - s[i - 2]) / 6.0
            }
        }));
        let min_grad = 0.02 * contrast * step as f32;
        // Iris texture has many steps; only those leading to a plateau count, so filter
        // all of them before keeping the strongest four.
        let mut cands: RayCandidates = local_maxima(&grad, min_grad, 24)
            .into_iter()
            .filter_map(|(i, g)| {
                // The step must lead from darker to a brighter plateau.
                let before = &s[i.saturating_sub(2 + plateau)..i.saturating_sub(2)];
                let after = &s[(i + 2).min(s.len())..(i + 2 + plateau).min(s.len())];
                if before.is_empty() || after.len() < plateau / 2 {
                    return None;
                }
                // A quarter of the candidate's contrast: a candidate that is the dark iris
                // in a bright sclera has several times the contrast of the pupil inside it.
                let rise = mean(after) - mean(before);
                if rise < 0.25 * contrast {
                    return None;
                }
                let (a, b, cc) = (grad[i - 1], grad[i], grad[i + 1]);
                let den = a - 2.0 * b + cc;
                let off = if den < 0.0 {
                    (0.5 * (a - cc) / den).clamp(-1.0, 1.0)
                } else {
                    0.0
                };
                let r = r_lo + (i as f64 + f64::from(off)) * step;
                Some((
                    (c.cx + r * u.0, c.cy + r * u.1),
                    f64::from(rise.min(2.0 * contrast) + g),
                ))
            })
            .collect();
        cands.sort_by(|a, b| b.1.total_cmp(&a.1));
        cands.truncate(4);
        candidates_per_ray.push(cands);
    }
    let tolerance = (0.02 * c.r).max(1.5);
    let needed = (0.45 * rays as f64).ceil() as usize;
    let few = |found| PupilFailure::FewEdges { found, needed };
    let circle = ransac_circle(&candidates_per_ray, tolerance, ransac_iterations).ok_or(few(0))?;
    let points: Vec<Point> = strongest_on_circle(&candidates_per_ray, &circle, tolerance)
        .into_iter()
        .flatten()
        .collect();
    if points.len() < needed {
        return Err(few(points.len()));
    }
    let refined = refine_circle(&points, fit_circle_algebraic(&points).ok_or(few(0))?);
    let mut ellipse = Ellipse::from_circle(refined);
    let mut inliers = points
        .iter()
        .filter(|p| refined.distance(**p).abs() <= tolerance)
        .count();
    // An elliptical pupil (gaze off the axis, or pixels of another aspect than assumed)
    // leaves the circle by more than the tolerance: fit an ellipse to the edges near the
    // circle, then choose each ray's edge again around that ellipse.
    let near_circle: Vec<Point> =
        strongest_on_circle(&candidates_per_ray, &refined, (0.12 * refined.r).max(3.0))
            .into_iter()
            .flatten()
            .collect();
    let mut height_over_width = None;
    if near_circle.len() as f64 >= 0.6 * rays as f64
        && max_gap_deg(near_circle.iter().copied(), (refined.cx, refined.cy)) <= 90.0
        && let Some(first) = trimmed_ellipse(&near_circle, 3.0, 0.5)
        && first.model.semi_minor / first.model.semi_major > 0.6
    {
        let on: Vec<Point> = candidates_per_ray
            .iter()
            .filter_map(|cands| {
                cands
                    .iter()
                    .filter(|(p, _)| first.model.radial_distance(*p).abs() <= tolerance)
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(p, _)| *p)
            })
            .collect();
        if on.len() >= needed
            && let Some(fit) = trimmed_ellipse(&on, 3.0, 0.5)
            && fit.model.semi_minor / fit.model.semi_major > 0.6
        {
            ellipse = fit.model;
            inliers = fit.inlier_count();
        }
    }
    // The edge again at half-pixel steps across it, normal to the fit: the coarse rays'
    // step grows with the pupil, the accuracy must not.
    let (fine, edge_width_px) = fine_edge(view, &ellipse, rays);
    if fine.len() >= needed
        && let Some(fit) = trimmed_ellipse(&fine, 3.0, 0.3)
        && fit.model.semi_minor / fit.model.semi_major > 0.6
        && (fit.model.mean_diameter() / ellipse.mean_diameter() - 1.0).abs() < 0.05
    {
        ellipse = fit.model;
        let kept = fine.iter().zip(&fit.inliers).filter(|(_, k)| **k);
        let gap = max_gap_deg(kept.map(|(p, _)| *p), (ellipse.cx, ellipse.cy));
        if fit.inlier_count() as f64 >= 0.75 * rays as f64 && gap <= 45.0 {
            let (half_w, half_h) = ellipse.half_extent();
            height_over_width = Some(half_h / half_w);
        }
    }
    let diameter = ellipse.mean_diameter();
    if diameter < 1.4 * range.min_radius_px || diameter > 2.3 * range.max_radius_px {
        return Err(PupilFailure::OutOfRange {
            diameter_px: diameter,
        });
    }
    // A pupil is dark inside and bright just outside; a closed lid's texture is neither.
    // And the iris stays bright beyond the edge: the bright measurement ring around its
    // dark interior has pupil, dark again, beyond it.
    // A dark iris around the pupil is a dark disc too: inside its edge it is iris, not
    // the pupil at its centre (the darker of two radii near the edge, so the ring at one
    // of them does not count).
    let (mut inside, mut outside, mut beyond) = (
        Vec::with_capacity(96),
        Vec::with_capacity(48),
        Vec::with_capacity(48),
    );
    let (mut central, mut rim) = (Vec::with_capacity(48), Vec::with_capacity(24));
    for u in unit_rays(24) {
        let r = ellipse.radius_towards(u.0, u.1);
        let at = |f: f64| view.sample(ellipse.cx + f * u.0, ellipse.cy + f * u.1);
        for f in [0.3, 0.5, 0.7, 0.85] {
            inside.extend(at(f * r));
        }
        central.extend(at(0.25 * r));
        central.extend(at(0.45 * r));
        if let (Some(a), Some(b)) = (at(0.8 * r - 1.0), at(0.9 * r - 1.0)) {
            rim.push(a.min(b));
        }
        for f in [1.12, 1.25] {
            outside.extend(at(f * r + 2.0));
        }
        for f in [1.5, 1.75] {
            beyond.extend(at(f * r + 3.0));
        }
    }
    let dark_inside = high_median(&mut inside);
    let bright_outside = high_median(&mut outside);
    let separation = f64::from(bright_outside - dark_inside);
    if separation.is_nan() || separation < f64::from(0.4 * contrast).max(0.02) {
        return Err(PupilFailure::NotDark { separation });
    }
    // A real pupil's rim is as dark as its centre to within glow, crescent and noise.
    let rim_level = high_median(&mut rim);
    let rise = f64::from(rim_level - high_median(&mut central));
    if rise > (0.25 * separation).max(0.06) {
        return Err(PupilFailure::DarkerInside { rise });
    }
    let beyond_level = high_median(&mut beyond);
    if f64::from(beyond_level - dark_inside) < 0.35 * separation {
        return Err(PupilFailure::DarkBeyond {
            beyond: f64::from(beyond_level - dark_inside),
        });
    }
    let lid = find_lid(view, &ellipse, dark_inside);
    // Under a lid the edge points near its margin are the margin's: the ellipse again from
    // the edge the lid leaves in view.
    if let Some(lid) = lid {
        let in_view: Vec<Point> = fine
            .iter()
            .copied()
            .filter(|q| !lid.occludes(*q, 2.0 + 2.0 * edge_width_px.unwrap_or(1.0)))
            .collect();
        if in_view.len() >= needed
            && let Some(fit) = trimmed_ellipse(&in_view, 3.0, 0.3)
            && fit.model.semi_minor / fit.model.semi_major > 0.6
            && (fit.model.mean_diameter() / ellipse.mean_diameter() - 1.0).abs() < 0.05
        {
            ellipse = fit.model;
            inliers = inliers.max(fit.inlier_count());
        }
    }
    Ok(PupilFit {
        ellipse,
        inlier_fraction: inliers as f64 / rays as f64,
        lid,
        edge_width_px,
        pupil_level: f64::from(dark_inside),
        rim_level: f64::from(rim_level),
        iris_level: f64::from(bright_outside),
        height_over_width,
    })
}

/// The strongest dark-to-bright step within 4 px of `ellipse` on each of `rays` rays from
/// its centre, sampled every half pixel (sub-pixel by a parabola through the gradient),
/// and the median width of the step (the standard deviation of a blurred edge, from the
/// distance between its quarter and three-quarter levels; `None` when few rays tell).
fn fine_edge(view: &FrameView, ellipse: &Ellipse, rays: usize) -> (Vec<Point>, Option<f64>) {
    const STEP: f64 = 0.5;
    const REACH: f64 = 6.0;
    let samples = (2.0 * REACH / STEP) as usize + 1;
    let (mut raw, mut s) = (Vec::with_capacity(samples), Vec::with_capacity(samples));
    let mut points = Vec::with_capacity(rays);
    let mut widths = Vec::with_capacity(rays);
    for u in unit_rays(rays) {
        let re = ellipse.radius_towards(u.0, u.1);
        raw.clear();
        for i in 0..samples {
            let r = re - REACH + i as f64 * STEP;
            match view.sample(ellipse.cx + r * u.0, ellipse.cy + r * u.1) {
                Some(v) => raw.push(v),
                None => break,
            }
        }
        if raw.len() < samples {
            continue;
        }
        smooth3(&raw, &mut s);
        // Gradient over ±1 px; the strongest rise within 4 px of the fit.
        let g = |i: usize| s[i + 2] - s[i - 2];
        let mid = samples / 2;
        let reach = (4.0 / STEP) as usize;
        let Some(best) = (mid - reach..=mid + reach).max_by(|a, b| g(*a).total_cmp(&g(*b))) else {
            continue;
        };
        if g(best) <= 0.0 || best <= 2 || best + 3 >= samples {
            continue;
        }
        let (a, b, c) = (g(best - 1), g(best), g(best + 1));
        let den = a - 2.0 * b + c;
        let off = if den < 0.0 {
            f64::from((0.5 * (a - c) / den).clamp(-1.0, 1.0))
        } else {
            0.0
        };
        let r = re - REACH + (best as f64 + off) * STEP;
        points.push((ellipse.cx + r * u.0, ellipse.cy + r * u.1));
        // Quarter and three-quarter levels between the window's dark and bright ends: an
        // erf edge of standard deviation σ rises between them over 1.349 σ.
        let (dark, bright) = (mean(&s[..3]), mean(&s[samples - 3..]));
        if bright - dark > 0.02 {
            let level = |q: f32| dark + q * (bright - dark);
            let crossing = |q: f32| {
                let l = level(q);
                (1..samples)
                    .find(|&j| s[j - 1] < l && s[j] >= l)
                    .map(|j| (j - 1) as f64 + f64::from((l - s[j - 1]) / (s[j] - s[j - 1])))
            };
            if let (Some(a), Some(b)) = (crossing(0.25), crossing(0.75))
                && b > a
            {
                widths.push((b - a) * STEP / 1.349);
            }
        }
    }
    let width = (widths.len() * 3 >= rays).then(|| high_median(&mut widths));
    (points, width)
}

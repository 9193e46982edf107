//! Pupil candidates: where in a frame a pupil may be, found by shape and contrast.
//!
//! A pupil is a dark disc with brighter iris all around it. For a centre and radius `r`,
//! eight sectors compare the darkest of three boxes just inside the edge (at 0.56, 0.72
//! and 0.88 r: the bright ring crosses two of them at most) with a box just outside it
//! (1.12–1.4 r); the candidate's score is the third-lowest of the eight differences (two
//! sectors may be lid or lashes), less how much the inside boxes are brighter than the
//! centre (a dark pupil inside a larger disc is not that disc's interior). Field stops,
//! black borders and letterboxing are dark but have dark on some side too, so they score
//! low whatever their darkness, and nothing assumes the pupil is the darkest place or near
//! the middle. Seeds are the local maxima, on a grid a fifth of the radius apart per
//! radius, of a rough score that tolerates an off-centre seed; they are refined by hill
//! climbing on the full score, and each candidate also offers the darkest disc inside it
//! (a pupil inside a dark iris). The edge fit (`pupil`) takes it from there.

use super::ellipse::Circle;
use super::view::BoxSums;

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

/// The four diagonal directions of [`DIRECTIONS`].
const DIAGONALS: [(f64, f64); 4] = [DIRECTIONS[1], DIRECTIONS[3], DIRECTIONS[5], DIRECTIONS[7]];

/// The score of a disc at `(cx, cy)` of radius `r`.
pub fn score_disc(sums: &BoxSums, cx: f64, cy: f64, r: f64) -> Option<Candidate> {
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
    let centre = sums.square(cx, cy, 0.2 * r)?;
    let box_at =
        |(ux, uy): (f64, f64), f: f64| sums.square(cx + f * r * ux, cy + f * r * uy, 0.15 * r);
    let inside = rough_inside(centre, DIAGONALS.map(|u| box_at(u, 0.55)));
    rough_score_of(
        Circle { cx, cy, r },
        inside,
        DIRECTIONS.map(|u| box_at(u, 1.3)),
    )
}

/// The rough score's inside level: the second-darkest of the centre box and the four
/// diagonal boxes half-way out (a missing one counts as bright).
fn rough_inside(centre: f32, diagonals: [Option<f32>; 4]) -> f32 {
    let mut inner = [centre, f32::MAX, f32::MAX, f32::MAX, f32::MAX];
    for (slot, v) in inner[1..].iter_mut().zip(diagonals) {
        if let Some(v) = v {
            *slot = v;
        }
    }
    inner.sort_by(f32::total_cmp);
    inner[1].min(inner[0] + 0.5)
}

/// The rough score from its inside level and the eight surround boxes (`None` beyond the
/// frame).
fn rough_score_of(
    circle: Circle,
    inside: f32,
    surround: [Option<f32>; SECTORS],
) -> Option<Candidate> {
    let mut outside = [0f32; SECTORS];
    let mut present = 0;
    for o in surround.into_iter().flatten() {
        outside[present] = o;
        present += 1;
    }
    // Two sectors of eight may be lid or lashes; a missing box counts as one of the
    // brightest. Fewer than six boxes: too little of the surround to say.
    let seen = outside.get_mut(..present).filter(|s| s.len() >= 6)?;
    seen.sort_by(f32::total_cmp);
    Some(Candidate {
        circle,
        score: seen[present - 6] - inside,
        contrast: seen[present / 2] - inside,
        inside_level: inside,
        outside_level: seen[present / 2],
    })
}

/// The rough score over a grid at one radius, each box mean taken once: a grid point's
/// diagonal and surround boxes are the small boxes of other grid points, at the grid
/// offsets nearest `0.4 r` (diagonals, 0.57 r out) and `1.4 r` (the surround; the exact
/// [`rough_score`] the seeds are then scored with uses 1.3 r). Five times fewer box means
/// than scoring each grid point on its own, where the full search spent most of its time.
struct SeedGrid {
    nx: usize,
    ny: usize,
    step: f64,
    /// Grid offsets: the diagonals', the surround's along the axes and on the diagonals.
    inner: i64,
    outer_axis: i64,
    outer_diagonal: i64,
    /// Small boxes (half-size 0.15 r) on the grid padded by `outer_axis` on every side.
    pad: usize,
    small: Vec<Option<f32>>,
}

impl SeedGrid {
    fn new(sums: &BoxSums, r: f64, step: f64, small: Vec<Option<f32>>) -> Self {
        let (w_sq, h_sq) = sums.extent_sq();
        let offset = |f: f64| (f * r / step).round() as i64;
        let outer_axis = offset(1.4);
        let pad = outer_axis.max(1) as usize;
        let mut grid = SeedGrid {
            nx: ((w_sq / step) as usize).max(1),
            ny: ((h_sq / step) as usize).max(1),
            step,
            inner: offset(0.4),
            outer_axis,
            outer_diagonal: offset(1.0),
            pad,
            small,
        };
        let (pw, ph) = (grid.nx + 2 * pad, grid.ny + 2 * pad);
        grid.small.clear();
        grid.small.extend(
            (0..ph)
                .flat_map(|j| (0..pw).map(move |i| (i, j)))
                .map(|(i, j)| {
                    let at = |k: usize| (k as f64 - pad as f64 + 0.5) * step;
                    sums.square(at(i), at(j), 0.15 * r)
                }),
        );
        grid
    }

    /// Square-pixel centre of grid point `(i, j)`.
    fn at(&self, i: usize, j: usize) -> (f64, f64) {
        ((i as f64 + 0.5) * self.step, (j as f64 + 0.5) * self.step)
    }

    /// The small box `(di, dj)` grid steps from grid point `(i, j)`.
    fn small_at(&self, (i, j): (usize, usize), (di, dj): (i64, i64)) -> Option<f32> {
        let pw = self.nx + 2 * self.pad;
        let x = (i + self.pad) as i64 + di;
        let y = (j + self.pad) as i64 + dj;
        self.small[y as usize * pw + x as usize]
    }

    /// The inside level at grid point `(i, j)`, given its centre box.
    fn inside(&self, ij: (usize, usize), centre: f32) -> f32 {
        let d = self.inner;
        let diagonals = [(d, d), (-d, d), (-d, -d), (d, -d)].map(|o| self.small_at(ij, o));
        rough_inside(centre, diagonals)
    }

    /// The rough score at grid point `(i, j)` with its inside level.
    fn score(&self, ij: (usize, usize), r: f64, inside: f32) -> Option<Candidate> {
        let (a, b) = (self.outer_axis, self.outer_diagonal);
        let surround = [
            (a, 0),
            (b, b),
            (0, a),
            (-b, b),
            (-a, 0),
            (-b, -b),
            (0, -a),
            (b, -b),
        ]
        .map(|o| self.small_at(ij, o));
        let (cx, cy) = self.at(ij.0, ij.1);
        rough_score_of(Circle { cx, cy, r }, inside, surround)
    }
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
    let mut found: Vec<Candidate> = Vec::new();
    let mut grid: Vec<f32> = Vec::new();
    let mut small = Vec::new();
    for r in radii(range) {
        // A fifth of the radius: a centre off by more than about 0.15 r already has iris in
        // one inside box and pupil in the opposite outside box, and scores little.
        let seeds = SeedGrid::new(sums, r, (r / 5.0).max(2.0), small);
        let (nx, ny) = (seeds.nx, seeds.ny);
        // The inside first: a pupil's is darker than most of the frame at its own scale,
        // so the surround is only measured where the inside is below the median.
        grid.clear();
        grid.extend(
            (0..ny)
                .flat_map(|j| (0..nx).map(move |i| (i, j)))
                .map(|(i, j)| {
                    let (x, y) = seeds.at(i, j);
                    sums.square(x, y, 0.2 * r)
                        .map_or(f32::MAX, |centre| seeds.inside((i, j), centre))
                }),
        );
        let typical = {
            let mut sorted: Vec<f32> = grid.iter().copied().filter(|v| *v < f32::MAX).collect();
            if sorted.is_empty() {
                small = seeds.small;
                continue;
            }
            let mid = sorted.len() / 2;
            *sorted.select_nth_unstable_by(mid, f32::total_cmp).1
        };
        for (k, v) in grid.iter_mut().enumerate() {
            *v = if *v <= typical {
                seeds
                    .score((k % nx, k / nx), r, *v)
                    .map_or(f32::MIN, |c| c.score)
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
                    let (x, y) = seeds.at(i, j);
                    found.extend(rough_score(sums, x, y, r));
                }
            }
        }
        small = seeds.small;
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

//! The upper lid where it reaches into the pupil: its margin, column by column.
//!
//! Down each of 17 columns across the fitted pupil, from just above its top edge: with no
//! lid the picture turns dark at the edge; under a lid it stays as bright as above the
//! edge (lid skin, its shaded margin) down to the margin, then turns dark. Bright is
//! judged against the column's own level just above the edge (the lid or the iris,
//! whichever is there), so a lid darker than the iris still counts. What is not a lid:
//! lashes (thin dark strokes: each level is the median of three samples side by side,
//! and a lash only darkens), a glint or the LED crescent at the edge (a lid spans at least
//! three neighbouring columns), and the bright ring (a dark gap between it and the edge
//! ends the scan; a ring touching the edge is clipped anyway). The ring is then measured
//! only where the lid leaves it in view ([`LidMargin::occludes`]).

use super::ellipse::{Ellipse, Point};
use super::view::FrameView;

/// Columns scanned across the pupil.
const COLUMNS: usize = 17;

/// The upper lid's margin across a pupil it reaches into.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidMargin {
    /// The columns' x (square px), left to right.
    xs: [f64; COLUMNS],
    /// The pupil's top edge in each column.
    tops: [f64; COLUMNS],
    /// How far below the top edge the lid reaches in each column (0: not into the pupil).
    depths: [f64; COLUMNS],
    /// The share of the pupil's height the lid covers at the pupil's centre (0..1).
    pub cover_fraction: f64,
}

impl LidMargin {
    /// The top edge and the lid's depth below it at `x` (interpolated between columns,
    /// the end columns' beyond them).
    fn at(&self, x: f64) -> (f64, f64) {
        let k = self.xs.partition_point(|c| *c <= x);
        if k == 0 {
            return (self.tops[0], self.depths[0]);
        }
        if k == COLUMNS {
            return (self.tops[COLUMNS - 1], self.depths[COLUMNS - 1]);
        }
        let f = (x - self.xs[k - 1]) / (self.xs[k] - self.xs[k - 1]);
        let lerp = |v: &[f64; COLUMNS]| v[k - 1] + f * (v[k] - v[k - 1]);
        (lerp(&self.tops), lerp(&self.depths))
    }

    /// The margin's height at `x`, where the lid reaches into the pupil there.
    fn margin_y(&self, x: f64) -> Option<f64> {
        let (top, depth) = self.at(x);
        (depth > 0.0).then_some(top + depth)
    }

    /// Whether the lid hides `p`, or comes within `guard_px` above it.
    pub fn occludes(&self, p: Point, guard_px: f64) -> bool {
        self.margin_y(p.0).is_some_and(|m| p.1 < m + guard_px)
    }

    /// The share of `e`'s outline the lid hides.
    pub fn hidden_fraction(&self, e: &Ellipse) -> f64 {
        const N: usize = 72;
        let hidden = super::rays::unit_rays(N)
            .filter(|u| {
                let r = e.radius_towards(u.0, u.1);
                self.occludes((e.cx + r * u.0, e.cy + r * u.1), 0.0)
            })
            .count();
        hidden as f64 / N as f64
    }

    /// The margin as points across the pupil (for drawing), where the lid reaches into it.
    pub fn points(&self) -> impl Iterator<Item = Point> + '_ {
        (0..COLUMNS)
            .filter(|k| self.depths[*k] > 0.0)
            .map(|k| (self.xs[k], self.tops[k] + self.depths[k]))
    }
}

/// The median of what is present among three samples.
fn median3(v: [Option<f32>; 3]) -> Option<f32> {
    let mut present: Vec<f32> = v.into_iter().flatten().collect();
    present.sort_by(f32::total_cmp);
    match present.len() {
        0 => None,
        1 => Some(present[0]),
        2 => Some(0.5 * (present[0] + present[1])),
        _ => Some(present[1]),
    }
}

/// The lid's margin over the fitted pupil `e` (inside level `dark`), if the lid reaches
/// into it.
pub fn find_lid(view: &FrameView, e: &Ellipse, dark: f32) -> Option<LidMargin> {
    let (half_w, half_h) = e.half_extent();
    let step = 1.0;
    let beside = (0.02 * half_w).max(1.5);
    let above = (0.1 * half_h).max(4.0);
    // A lid reaching in by less than this is not told from the edge's own blur.
    let min_depth = (0.12 * half_h).max(4.0);
    // Dark for this long ends the lid: longer than a lash is wide.
    let run = ((0.1 * half_h).max(3.0) / step).round() as usize;
    let level = |x: f64, y: f64| {
        median3([
            view.sample(x - beside, y),
            view.sample(x, y),
            view.sample(x + beside, y),
        ])
    };
    let mut xs = [0.0; COLUMNS];
    let mut tops = [0.0; COLUMNS];
    let mut depths = [0.0; COLUMNS];
    for k in 0..COLUMNS {
        let x = e.cx + (-0.9 + 1.8 * k as f64 / (COLUMNS - 1) as f64) * half_w;
        xs[k] = x;
        let Some((top, _)) = e.y_range_at(x) else {
            tops[k] = e.cy;
            continue;
        };
        tops[k] = top;
        let mut bright: Vec<f32> = (0..4)
            .filter_map(|i| level(x, top - 2.0 - i as f64 * (above - 2.0) / 3.0))
            .collect();
        if bright.len() < 2 {
            continue;
        }
        bright.sort_by(f32::total_cmp);
        let bright = bright[bright.len() / 2];
        if bright <= dark + 0.05 {
            continue;
        }
        let threshold = dark + 0.5 * (bright - dark);
        // Down from just above the edge to the pupil's centre: the first sustained dark.
        let (mut y, mut dark_since, mut last) = (top - 1.0, None::<f64>, bright);
        let mut margin = None;
        let mut count = 0;
        while y <= e.cy {
            let v = level(x, y).unwrap_or(last);
            last = v;
            if v < threshold {
                if count == 0 {
                    dark_since = Some(y);
                }
                count += 1;
                if count >= run {
                    margin = dark_since;
                    break;
                }
            } else {
                count = 0;
            }
            y += step;
        }
        let margin = margin.unwrap_or(e.cy);
        let depth = margin - top;
        if depth >= min_depth {
            depths[k] = depth;
        }
    }
    // A lid spans at least three neighbouring columns; a glint or a crescent does not.
    let covered: Vec<bool> = depths.iter().map(|d| *d > 0.0).collect();
    for k in 0..COLUMNS {
        let run_len = {
            let left = (0..=k).rev().take_while(|j| covered[*j]).count();
            let right = (k..COLUMNS).take_while(|j| covered[*j]).count();
            if covered[k] { left + right - 1 } else { 0 }
        };
        if run_len < 3 {
            depths[k] = 0.0;
        }
    }
    if depths.iter().all(|d| *d <= 0.0) {
        return None;
    }
    let mut lid = LidMargin {
        xs,
        tops,
        depths,
        cover_fraction: 0.0,
    };
    let (_, centre_depth) = lid.at(e.cx);
    lid.cover_fraction = (centre_depth / (2.0 * half_h)).clamp(0.0, 1.0);
    Some(lid)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::camera::{GrayFrame, Pixels};

    /// A 200×200 frame: iris 0.6, a pupil of radius 40 at (100, 110) at 0.1, a ring of
    /// radius 25 at 0.5 (σ 1.5), and a lid (0.7) above `lid_y`, with lashes.
    fn eye(lid_y: f64, ring_r: f64, lashes: bool) -> GrayFrame {
        let (w, h) = (200, 200);
        let mut px = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                let d = (fx - 100.0).hypot(fy - 110.0);
                let mut v = if d < 40.0 { 0.1 } else { 0.6 };
                if d < 40.0 {
                    v += 0.4 * (-(d - ring_r).powi(2) / (2.0 * 1.5 * 1.5)).exp();
                }
                if fy < lid_y {
                    v = 0.7;
                }
                if lashes && fy > lid_y - 5.0 && fy < lid_y + 25.0 && x % 9 == 0 {
                    v *= 0.35;
                }
                px[y * w + x] = (255.0 * v) as u8;
            }
        }
        GrayFrame {
            width: w,
            height: h,
            pixels: Pixels::U8(px),
        }
    }

    const PUPIL: Ellipse = Ellipse {
        cx: 100.0,
        cy: 110.0,
        semi_major: 40.0,
        semi_minor: 40.0,
        angle_rad: 0.0,
    };

    #[test]
    fn a_lid_over_the_pupil_is_found_with_its_margin() {
        let frame = eye(86.0, 25.0, true);
        let view = FrameView::new(&frame, 1.0, None);
        let lid = find_lid(&view, &PUPIL, 0.1).expect("a lid");
        let m = lid.margin_y(100.0).unwrap();
        assert!((m - 86.0).abs() < 2.0, "margin {m}");
        // 16 of the pupil's 80 px: a fifth.
        assert!(
            (lid.cover_fraction - 0.2).abs() < 0.04,
            "{}",
            lid.cover_fraction
        );
        // The ring's top (y 85) is hidden, its bottom (y 135) is not.
        assert!(lid.occludes((100.0, 85.0), 2.0));
        assert!(!lid.occludes((100.0, 135.0), 2.0));
    }

    #[test]
    fn the_ring_near_the_top_and_lashes_are_no_lid() {
        for ring_r in [25.0, 34.0] {
            let frame = eye(40.0, ring_r, true);
            let view = FrameView::new(&frame, 1.0, None);
            assert_eq!(find_lid(&view, &PUPIL, 0.1), None, "ring {ring_r}");
        }
    }
}

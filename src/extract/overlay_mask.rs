//! The static overlay burned into the video (reticle, brackets, text): pixels that are
//! bright and constant in every sampled frame while the eye changes under them, in strokes
//! a few pixels wide (a bright area of a still eye has an edge, not a stroke). Corneal
//! glints of a still model eye are constant too, so compact round blobs are left out: a
//! calibration recording's glints must not mask a subject's ring. Stored run-length
//! encoded, one string per row, so a calibration file can carry the instrument's overlay.

use crate::hardware::camera::GrayFrame;

/// Pixels of the burned-in overlay, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct OverlayMask {
    pub width: usize,
    pub height: usize,
    pixels: Vec<bool>,
}

/// Least level (0..1) an overlay pixel has in every frame (a vertical stroke is blurred
/// by the video's bandwidth, so well below the OSD's white).
const OVERLAY_MIN_LEVEL: f32 = 0.35;
/// Largest change of an overlay pixel over the frames (capture noise, AGC, and the blur
/// that mixes a thin stroke with what is under it).
const OVERLAY_MAX_RANGE: f32 = 0.3;
/// An overlay pixel stands above its 7×7 neighbourhood by this much in the darkest frame.
const OVERLAY_MIN_LOCAL_CONTRAST: f32 = 0.12;

impl OverlayMask {
    pub fn empty(width: usize, height: usize) -> Self {
        OverlayMask {
            width,
            height,
            pixels: vec![false; width * height],
        }
    }

    /// Learns the overlay from frames spread over a clip (at least 5, all one size).
    pub fn learn(frames: &[GrayFrame]) -> Option<Self> {
        let first = frames.first()?;
        let (w, h) = (first.width, first.height);
        if frames.len() < 5
            || w < 8
            || h < 8
            || frames.iter().any(|f| f.width != w || f.height != h)
        {
            return None;
        }
        let units: Vec<Vec<f32>> = frames.iter().map(GrayFrame::to_unit_f32).collect();
        let mut lo = vec![f32::MAX; w * h];
        let mut hi = vec![f32::MIN; w * h];
        for u in &units {
            for i in 0..w * h {
                lo[i] = lo[i].min(u[i]);
                hi[i] = hi[i].max(u[i]);
            }
        }
        // The local contrast is taken on the per-pixel minimum: moving eye structure is
        // dark somewhere, the overlay never is.
        let local = box_mean(&lo, w, h, 3);
        // A stroke: darker on both sides within 3 px, across or along (the edge of a bright
        // area, the sclera of a still eye say, is darker on one side only).
        let stroke = |i: usize| {
            let (x, y) = (i % w, i / w);
            let dark = |j: usize| lo[j] < lo[i] - OVERLAY_MIN_LOCAL_CONTRAST;
            let left = (1..=3).any(|k| x >= k && dark(i - k));
            let right = (1..=3).any(|k| x + k < w && dark(i + k));
            let up = (1..=3).any(|k| y >= k && dark(i - k * w));
            let down = (1..=3).any(|k| y + k < h && dark(i + k * w));
            (left && right) || (up && down)
        };
        let bright: Vec<bool> = (0..w * h)
            .map(|i| {
                lo[i] >= OVERLAY_MIN_LEVEL
                    && hi[i] - lo[i] <= OVERLAY_MAX_RANGE
                    && lo[i] - local[i] >= OVERLAY_MIN_LOCAL_CONTRAST
            })
            .collect();
        // Glints go whole, before the stroke test would hollow them out.
        let kept = drop_compact_blobs(&bright, w, h);
        let mut pixels: Vec<bool> = (0..w * h).map(|i| kept[i] && stroke(i)).collect();
        // Capture blur spreads each stroke by about a pixel.
        pixels = dilate(&pixels, w, h);
        Some(OverlayMask {
            width: w,
            height: h,
            pixels,
        })
    }

    /// Pixels that are bright and constant in every one of `frames` (strokes or not):
    /// where another clip's overlay can be. `None` as for [`Self::learn`].
    pub fn bright_and_still(frames: &[GrayFrame]) -> Option<Self> {
        let first = frames.first()?;
        let (w, h) = (first.width, first.height);
        if frames.len() < 5 || frames.iter().any(|f| f.width != w || f.height != h) {
            return None;
        }
        let mut lo = vec![f32::MAX; w * h];
        let mut hi = vec![f32::MIN; w * h];
        for f in frames {
            for (i, v) in f.to_unit_f32().into_iter().enumerate() {
                lo[i] = lo[i].min(v);
                hi[i] = hi[i].max(v);
            }
        }
        let raw: Vec<bool> = (0..w * h)
            .map(|i| lo[i] >= OVERLAY_MIN_LEVEL && hi[i] - lo[i] <= OVERLAY_MAX_RANGE)
            .collect();
        Some(OverlayMask {
            width: w,
            height: h,
            pixels: dilate(&raw, w, h),
        })
    }

    /// The pixels of both masks (same size), or `self` unchanged when the sizes differ.
    pub fn intersection(&self, other: &OverlayMask) -> OverlayMask {
        self.combine(other, |a, b| a && b)
    }

    /// Both masks' pixels (same size), or `self` unchanged when the sizes differ.
    pub fn union(&self, other: &OverlayMask) -> OverlayMask {
        self.combine(other, |a, b| a || b)
    }

    fn combine(&self, other: &OverlayMask, op: fn(bool, bool) -> bool) -> OverlayMask {
        if other.width != self.width || other.height != self.height {
            return self.clone();
        }
        OverlayMask {
            width: self.width,
            height: self.height,
            pixels: self
                .pixels
                .iter()
                .zip(&other.pixels)
                .map(|(a, b)| op(*a, *b))
                .collect(),
        }
    }

    /// Clears the mask where `near(x, y)` (raw pixels): a still eye's ring is bright and
    /// constant too, and must not be hidden as overlay.
    pub fn clear_where(&mut self, near: &dyn Fn(usize, usize) -> bool) {
        let w = self.width;
        for (i, p) in self.pixels.iter_mut().enumerate() {
            if *p && near(i % w, i / w) {
                *p = false;
            }
        }
    }

    pub fn count(&self) -> usize {
        self.pixels.iter().filter(|p| **p).count()
    }

    pub fn contains(&self, x: usize, y: usize) -> bool {
        x < self.width && y < self.height && self.pixels[y * self.width + x]
    }

    /// Fraction of `self`'s pixels that `other` also has (1 when `self` is empty).
    pub fn overlap_with(&self, other: &OverlayMask) -> f64 {
        if other.width != self.width || other.height != self.height {
            return 0.0;
        }
        let mine = self.count();
        if mine == 0 {
            return 1.0;
        }
        let both = self
            .pixels
            .iter()
            .zip(&other.pixels)
            .filter(|(a, b)| **a && **b)
            .count();
        both as f64 / mine as f64
    }

    /// Per pixel: whether a bilinear sample whose top-left pixel is here touches the
    /// overlay (what [`super::view::FrameView`] looks up, one flag per sample).
    pub fn blocks(&self) -> Vec<bool> {
        let (w, h) = (self.width, self.height);
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let (x1, y1) = ((x + 1).min(w - 1), (y + 1).min(h - 1));
                self.pixels[i]
                    || self.pixels[y * w + x1]
                    || self.pixels[y1 * w + x]
                    || self.pixels[y1 * w + x1]
            })
            .collect()
    }

    /// Run-length rows: `"Y:X0-X1,X2-X3"` (inclusive runs) for every row with overlay.
    pub fn to_rows(&self) -> Vec<String> {
        let mut rows = Vec::new();
        for y in 0..self.height {
            let row = &self.pixels[y * self.width..(y + 1) * self.width];
            let mut runs = Vec::new();
            let mut x = 0;
            while x < self.width {
                if row[x] {
                    let start = x;
                    while x + 1 < self.width && row[x + 1] {
                        x += 1;
                    }
                    runs.push(format!("{start}-{x}"));
                }
                x += 1;
            }
            if !runs.is_empty() {
                rows.push(format!("{y}:{}", runs.join(",")));
            }
        }
        rows
    }

    /// Parses [`Self::to_rows`]; the error says which row and why.
    pub fn from_rows(width: usize, height: usize, rows: &[String]) -> Result<Self, String> {
        let mut mask = OverlayMask::empty(width, height);
        for (k, row) in rows.iter().enumerate() {
            let bad = |why: &str| format!("row {} (`{row}`): {why}", k + 1);
            let (y, runs) = row
                .split_once(':')
                .ok_or_else(|| bad("expected `Y:X0-X1,...`"))?;
            let y: usize = y
                .trim()
                .parse()
                .map_err(|_| bad("Y is not a whole number"))?;
            if y >= height {
                return Err(bad(&format!("Y is outside the {height}-row frame")));
            }
            for run in runs.split(',') {
                let (a, b) = run
                    .split_once('-')
                    .ok_or_else(|| bad("a run is not `X0-X1`"))?;
                let (a, b): (usize, usize) = (
                    a.trim()
                        .parse()
                        .map_err(|_| bad("X0 is not a whole number"))?,
                    b.trim()
                        .parse()
                        .map_err(|_| bad("X1 is not a whole number"))?,
                );
                if a > b || b >= width {
                    return Err(bad(&format!(
                        "run {a}-{b} is not within the {width}-pixel row"
                    )));
                }
                mask.pixels[y * width + a..=y * width + b].fill(true);
            }
        }
        Ok(mask)
    }
}

/// Mean over a (2r+1)² box (edges clamped), by a summed-area table.
fn box_mean(values: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let stride = w + 1;
    let mut table = vec![0f64; stride * (h + 1)];
    for y in 0..h {
        let mut row = 0f64;
        for x in 0..w {
            row += f64::from(values[y * w + x]);
            table[(y + 1) * stride + x + 1] = table[y * stride + x + 1] + row;
        }
    }
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let s = table[y1 * stride + x1] + table[y0 * stride + x0]
                - table[y0 * stride + x1]
                - table[y1 * stride + x0];
            (s / ((x1 - x0) * (y1 - y0)) as f64) as f32
        })
        .collect()
}

/// Removes 4-connected components that are small, filled and round: glints, not strokes.
fn drop_compact_blobs(mask: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = mask.to_vec();
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    let mut component = Vec::new();
    for start in 0..w * h {
        if !mask[start] || seen[start] {
            continue;
        }
        component.clear();
        stack.push(start);
        seen[start] = true;
        while let Some(i) = stack.pop() {
            component.push(i);
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if mask[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
        for &i in &component {
            let (x, y) = (i % w, i / w);
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
        let fill = component.len() as f64 / (bw * bh) as f64;
        let round = bw.max(bh) <= 2 * bw.min(bh);
        if bw <= 20 && bh <= 20 && fill >= 0.5 && round && component.len() >= 4 {
            for &i in &component {
                out[i] = false;
            }
        }
    }
    out
}

fn dilate(mask: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut out = mask.to_vec();
    for y in 0..h {
        for x in 0..w {
            if mask[y * w + x] {
                if x > 0 {
                    out[y * w + x - 1] = true;
                }
                if x + 1 < w {
                    out[y * w + x + 1] = true;
                }
                if y > 0 {
                    out[(y - 1) * w + x] = true;
                }
                if y + 1 < h {
                    out[(y + 1) * w + x] = true;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::rng::SplitMix64;
    use crate::hardware::camera::Pixels;

    /// Frames of moving grey texture with a white cross and a fixed round glint.
    fn frames() -> Vec<GrayFrame> {
        let (w, h) = (80, 60);
        (0..8)
            .map(|k| {
                let mut rng = SplitMix64::new(k);
                let pixels = (0..w * h)
                    .map(|i| {
                        let (x, y) = (i % w, i / w);
                        let glint = (x as i64 - 60).pow(2) + (y as i64 - 20).pow(2) <= 9;
                        if (x == 40 && (10..50).contains(&y)) || (y == 30 && (20..60).contains(&x))
                        {
                            250
                        } else if glint {
                            255
                        } else {
                            (60.0 + 40.0 * rng.uniform()) as u8
                        }
                    })
                    .collect();
                GrayFrame {
                    width: w,
                    height: h,
                    pixels: Pixels::U8(pixels),
                }
            })
            .collect()
    }

    #[test]
    fn the_cross_is_learned_and_the_glint_is_not() {
        let mask = OverlayMask::learn(&frames()).unwrap();
        assert!(mask.contains(40, 15) && mask.contains(25, 30) && mask.contains(41, 15));
        assert!(!mask.contains(60, 20), "a round glint is no overlay");
        assert!(!mask.contains(10, 10));
    }

    #[test]
    fn rows_round_trip_and_bad_rows_are_named() {
        let mask = OverlayMask::learn(&frames()).unwrap();
        let rows = mask.to_rows();
        assert_eq!(OverlayMask::from_rows(80, 60, &rows).unwrap(), mask);
        for (row, says) in [
            ("70:1-2", "outside the 60-row frame"),
            ("5:9-3", "not within"),
            ("5:1-200", "not within"),
            ("x:1-2", "Y is not"),
            ("5 1-2", "expected"),
        ] {
            let e = OverlayMask::from_rows(80, 60, &[row.to_string()]).unwrap_err();
            assert!(e.contains(says), "{row}: {e}");
        }
    }

    #[test]
    fn too_few_or_mixed_frames_learn_nothing() {
        let f = frames();
        assert!(OverlayMask::learn(&f[..4]).is_none());
        let mut mixed = f.clone();
        mixed[2] = GrayFrame {
            width: 10,
            height: 10,
            pixels: Pixels::U8(vec![0; 100]),
        };
        assert!(OverlayMask::learn(&mixed).is_none());
    }
}

//! A frame seen through square pixels, with the static overlay masked, and box means over
//! it in constant time ([`BoxSums`]) for the pupil candidate search.

use crate::hardware::camera::{GrayFrame, Pixels};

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
    /// `mask` marks where a bilinear sample is refused (static OSD, see
    /// [`super::overlay_mask::OverlayMask::blocks`]), row-major like the frame: `mask[i]`
    /// covers the 2×2 block whose top-left pixel is `i`.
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

    /// Raw pixels (0..1) of columns `xs` and rows `ys`, row by row, into `out`: for loops
    /// that read most pixels of a region several times (one dispatch on the format per
    /// row, not per read).
    pub fn window(
        &self,
        xs: std::ops::Range<usize>,
        ys: std::ops::Range<usize>,
        out: &mut Vec<f32>,
    ) {
        out.clear();
        for y in ys {
            let row = y * self.width;
            match self.pixels {
                Pixels::U8(p) => out.extend(
                    p[row + xs.start..row + xs.end]
                        .iter()
                        .map(|v| f32::from(*v) * (1.0 / 255.0)),
                ),
                Pixels::U16(p) => out.extend(
                    p[row + xs.start..row + xs.end]
                        .iter()
                        .map(|v| f32::from(*v) * (1.0 / 65535.0)),
                ),
            }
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

    /// Bilinear sample of one field (the rows of `parity`, 0 or 1) at square-pixel
    /// coordinates: what the frame showed at that field's moment. `None` outside the
    /// field's rows or on a masked pixel.
    #[inline(always)]
    pub fn sample_field(&self, x_sq: f64, y: f64, parity: usize) -> Option<f32> {
        let xr = x_sq * self.inverse_aspect - 0.5;
        let yr = y - 0.5 - parity as f64;
        if !(xr >= 0.0 && yr >= 0.0) {
            return None;
        }
        let (x0, k) = (xr as usize, (yr / 2.0) as usize);
        let y0 = 2 * k + parity;
        if x0 + 1 >= self.width || y0 + 2 >= self.height {
            return None;
        }
        let w = self.width;
        let i = y0 * w + x0;
        if self.mask.is_some_and(|m| m[i] || m[i + w]) {
            return None;
        }
        let (fx, fy) = (
            (xr - x0 as f64) as f32,
            ((yr - 2.0 * k as f64) / 2.0) as f32,
        );
        // One match on the pixel format for the four reads (as `sample` does).
        let (a, b, c, d) = match self.pixels {
            Pixels::U8(p) => (
                f32::from(p[i]) * (1.0 / 255.0),
                f32::from(p[i + 1]) * (1.0 / 255.0),
                f32::from(p[i + 2 * w]) * (1.0 / 255.0),
                f32::from(p[i + 2 * w + 1]) * (1.0 / 255.0),
            ),
            Pixels::U16(p) => (
                f32::from(p[i]) * (1.0 / 65535.0),
                f32::from(p[i + 1]) * (1.0 / 65535.0),
                f32::from(p[i + 2 * w]) * (1.0 / 65535.0),
                f32::from(p[i + 2 * w + 1]) * (1.0 / 65535.0),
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

    fn masked(&self, x: usize, y: usize) -> bool {
        self.mask.is_some_and(|m| m[y * self.width + x])
    }
}

/// Box means over a frame in constant time: an integral image of one sample per 2×2 cell
/// (even rows only, so one field of an interlaced frame). A masked sample takes the value
/// of the unmasked sample before it in its row: the overlay is thin, and one table (no
/// count of unmasked samples) keeps each mean to four lookups. Coordinates are square
/// pixels.
pub struct BoxSums {
    /// Cells per square pixel, horizontally and vertically.
    per_x_sq: f64,
    per_y: f64,
    /// Cell size in square pixels.
    cell_x_sq: f64,
    cell_y: f64,
    gw: usize,
    gh: usize,
    sum: Vec<u32>,
}

/// Full scale of one cell's sample in [`BoxSums`] (8-bit units).
const CELL_FULL: f32 = 255.0;

impl BoxSums {
    pub fn new(view: &FrameView) -> Self {
        let (gw, gh) = (view.width / 2, view.height / 2);
        let stride = gw + 1;
        let mut sum = vec![0u32; stride * (gh + 1)];
        let masked = view.mask.is_some();
        for j in 0..gh {
            let mut row_sum = 0u32;
            let y = 2 * j;
            let mut last = None;
            for i in 0..gw {
                let x = 2 * i;
                let idx = y * view.width + x;
                let value = if masked && view.masked(x, y) {
                    last
                } else {
                    let v = match view.pixels {
                        Pixels::U8(p) => u32::from(p[idx]),
                        Pixels::U16(p) => u32::from(p[idx] >> 8),
                    };
                    last = Some(v);
                    last
                };
                // A row that starts masked takes its first unmasked value, found lazily.
                let v = value.unwrap_or_else(|| {
                    (i..gw)
                        .find(|&k| !view.masked(2 * k, y))
                        .map_or(0, |k| match view.pixels {
                            Pixels::U8(p) => u32::from(p[y * view.width + 2 * k]),
                            Pixels::U16(p) => u32::from(p[y * view.width + 2 * k] >> 8),
                        })
                });
                row_sum += v;
                sum[(j + 1) * stride + i + 1] = sum[j * stride + i + 1] + row_sum;
            }
        }
        BoxSums {
            per_x_sq: 0.5 / view.pixel_aspect,
            per_y: 0.5,
            cell_x_sq: 2.0 * view.pixel_aspect,
            cell_y: 2.0,
            gw,
            gh,
            sum,
        }
    }

    /// Frame size in square pixels.
    pub fn extent_sq(&self) -> (f64, f64) {
        (
            self.gw as f64 * self.cell_x_sq,
            self.gh as f64 * self.cell_y,
        )
    }

    /// Mean (0..1) of the box centred at square-pixel `(x, y)` with half-sizes `half_x` and
    /// `half_y` (clipped to the frame), or `None` when it holds no unmasked sample.
    #[inline]
    pub fn mean(&self, x: f64, y: f64, half_x: f64, half_y: f64) -> Option<f32> {
        // Nearest cell edges; `as` saturates negative values at 0.
        let edge = |v: f64, limit: usize| ((v + 0.5) as usize).min(limit);
        let i0 = edge((x - half_x) * self.per_x_sq, self.gw);
        let i1 = edge((x + half_x) * self.per_x_sq, self.gw);
        let j0 = edge((y - half_y) * self.per_y, self.gh);
        let j1 = edge((y + half_y) * self.per_y, self.gh);
        if i1 <= i0 || j1 <= j0 {
            return None;
        }
        let stride = self.gw + 1;
        let t = &self.sum;
        let s =
            t[j1 * stride + i1] + t[j0 * stride + i0] - t[j0 * stride + i1] - t[j1 * stride + i0];
        Some(s as f32 / (((i1 - i0) * (j1 - j0)) as f32 * CELL_FULL))
    }

    /// Mean of a square box of half-size `half` (square pixels).
    #[inline]
    pub fn square(&self, x: f64, y: f64, half: f64) -> Option<f32> {
        self.mean(x, y, half, half)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: usize, h: usize, f: impl Fn(usize, usize) -> u8) -> GrayFrame {
        GrayFrame {
            width: w,
            height: h,
            pixels: Pixels::U8((0..w * h).map(|i| f(i % w, i / w)).collect()),
        }
    }

    #[test]
    fn box_means_match_a_direct_sum_and_fill_masked_samples() {
        let f = frame(64, 48, |x, y| ((x * 7 + y * 3) % 251) as u8);
        let view = FrameView::new(&f, 1.0, None);
        let sums = BoxSums::new(&view);
        // Cells 4..10 × 3..8 (square px 8..20 × 6..16): samples at even x and even y.
        let direct: f64 = (3..8)
            .flat_map(|j| (4..10).map(move |i| (i, j)))
            .map(|(i, j)| f64::from(((2 * i * 7 + 2 * j * 3) % 251) as u8))
            .sum::<f64>()
            / (30.0 * 255.0);
        let m = sums.mean(14.0, 11.0, 6.0, 5.0).unwrap();
        assert!((f64::from(m) - direct).abs() < 1e-6, "{m} vs {direct}");
        // A masked sample takes the value before it in its row.
        let mut mask = vec![false; 64 * 48];
        mask[10 * 64 + 12] = true;
        let masked = FrameView::new(&f, 1.0, Some(&mask));
        let with = BoxSums::new(&masked).mean(13.0, 11.0, 1.0, 1.0).unwrap();
        let before = f64::from((10 * 7 + 10 * 3) as u8) / 255.0;
        assert!(
            (f64::from(with) - before).abs() < 1e-6,
            "{with} vs {before}"
        );
        // Outside the frame: clipped, then empty.
        assert!(sums.mean(-50.0, -50.0, 4.0, 4.0).is_none());
    }

    #[test]
    fn non_square_pixels_scale_the_horizontal_cell() {
        let f = frame(72, 48, |x, _| if x < 36 { 0 } else { 255 });
        let view = FrameView::new(&f, 10.0 / 11.0, None);
        let sums = BoxSums::new(&view);
        let (w_sq, _) = sums.extent_sq();
        assert!((w_sq - 72.0 * 10.0 / 11.0).abs() < 1e-9);
        // The dark half ends at 36 raw px = 32.7 square px.
        assert!(sums.square(20.0, 24.0, 6.0).unwrap() < 0.01);
        assert!(sums.square(50.0, 24.0, 6.0).unwrap() > 0.99);
    }
}

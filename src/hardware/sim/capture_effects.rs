//! What the video chain does to the simulated instrument's picture after the camera:
//! automatic gain that flickers from frame to frame, timebase jitter that shifts each line
//! sideways, the capture card's black borders and letterbox bars, and block-transform
//! compression (8×8 DCT with a JPEG-style quantiser) as a DV/MPEG recording leaves it.

use crate::base::rng::SplitMix64;

/// The capture chain of one instrument.
#[derive(Debug, Clone, PartialEq)]
pub struct CaptureEffects {
    /// Frame-to-frame gain change (standard deviation, relative) and offset (0..1 scale).
    pub agc_flicker: f64,
    pub agc_offset: f64,
    /// Largest sideways shift of a line, px.
    pub line_shift_px: f64,
    /// Black columns at the left and right, rows at the top and bottom (borders and
    /// letterboxing).
    pub black_left_px: usize,
    pub black_right_px: usize,
    pub black_top_px: usize,
    pub black_bottom_px: usize,
    /// JPEG-style quality 1..100 of a block-transform codec, or none.
    pub compression_quality: Option<u8>,
}

impl CaptureEffects {
    /// A clean chain: nothing changes the picture.
    pub fn none() -> Self {
        CaptureEffects {
            agc_flicker: 0.0,
            agc_offset: 0.0,
            line_shift_px: 0.0,
            black_left_px: 0,
            black_right_px: 0,
            black_top_px: 0,
            black_bottom_px: 0,
            compression_quality: None,
        }
    }

    /// The gain and offset of one frame.
    pub fn gain(&self, rng: &mut SplitMix64) -> (f32, f32) {
        (
            (1.0 + self.agc_flicker * rng.normal()) as f32,
            (self.agc_offset * rng.normal()) as f32,
        )
    }

    /// Timebase jitter, borders and compression, in place on a 0..1 frame.
    pub fn after_capture(&self, frame: &mut [f32], w: usize, h: usize, rng: &mut SplitMix64) {
        if self.line_shift_px > 0.0 {
            let mut row = vec![0f32; w];
            for y in 0..h {
                let shift = (self.line_shift_px * (2.0 * rng.uniform() - 1.0)) as f32;
                let line = &mut frame[y * w..(y + 1) * w];
                row.copy_from_slice(line);
                let (whole, frac) = (shift.floor() as i64, shift - shift.floor());
                for (x, v) in line.iter_mut().enumerate() {
                    let at = |k: i64| row[(x as i64 + k).clamp(0, w as i64 - 1) as usize];
                    *v = at(whole) * (1.0 - frac) + at(whole + 1) * frac;
                }
            }
        }
        for y in 0..h {
            for x in 0..w {
                if x < self.black_left_px
                    || x + self.black_right_px >= w
                    || y < self.black_top_px
                    || y + self.black_bottom_px >= h
                {
                    frame[y * w + x] = 0.02;
                }
            }
        }
        if let Some(q) = self.compression_quality {
            compress_blocks(frame, w, h, q);
        }
    }
}

/// The JPEG luminance quantisation table (ITU T.81 Annex K), row-major.
const LUMA_Q: [f32; 64] = [
    16.0, 11.0, 10.0, 16.0, 24.0, 40.0, 51.0, 61.0, 12.0, 12.0, 14.0, 19.0, 26.0, 58.0, 60.0, 55.0,
    14.0, 13.0, 16.0, 24.0, 40.0, 57.0, 69.0, 56.0, 14.0, 17.0, 22.0, 29.0, 51.0, 87.0, 80.0, 62.0,
    18.0, 22.0, 37.0, 56.0, 68.0, 109.0, 103.0, 77.0, 24.0, 35.0, 55.0, 64.0, 81.0, 104.0, 113.0,
    92.0, 49.0, 64.0, 78.0, 87.0, 103.0, 121.0, 120.0, 101.0, 72.0, 92.0, 95.0, 98.0, 112.0, 100.0,
    103.0, 99.0,
];

/// 8-point DCT-II basis, `basis[k][n]` with orthonormal scaling.
fn dct_basis() -> [[f32; 8]; 8] {
    let mut b = [[0f32; 8]; 8];
    for (k, row) in b.iter_mut().enumerate() {
        let scale = if k == 0 {
            (1.0f64 / 8.0).sqrt()
        } else {
            (2.0f64 / 8.0).sqrt()
        };
        for (n, v) in row.iter_mut().enumerate() {
            *v = (scale * (std::f64::consts::PI * (2 * n + 1) as f64 * k as f64 / 16.0).cos())
                as f32;
        }
    }
    b
}

/// Each whole 8×8 block through a forward DCT, quantisation at `quality`, and back.
fn compress_blocks(frame: &mut [f32], w: usize, h: usize, quality: u8) {
    let q = f32::from(quality.clamp(1, 100));
    // libjpeg's scaling of the table with quality.
    let scale = if q < 50.0 {
        5000.0 / q
    } else {
        200.0 - 2.0 * q
    } / 100.0;
    let table: Vec<f32> = LUMA_Q.iter().map(|v| (v * scale).max(1.0)).collect();
    let b = dct_basis();
    let mut block = [[0f32; 8]; 8];
    let mut tmp = [[0f32; 8]; 8];
    for by in (0..h / 8).map(|k| 8 * k) {
        for bx in (0..w / 8).map(|k| 8 * k) {
            for (y, row) in block.iter_mut().enumerate() {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = frame[(by + y) * w + bx + x] * 255.0 - 128.0;
                }
            }
            // Rows, then columns.
            for y in 0..8 {
                for k in 0..8 {
                    tmp[y][k] = (0..8).map(|n| b[k][n] * block[y][n]).sum();
                }
            }
            for x in 0..8 {
                for k in 0..8 {
                    let c: f32 = (0..8).map(|n| b[k][n] * tmp[n][x]).sum();
                    let step = table[k * 8 + x];
                    block[k][x] = (c / step).round() * step;
                }
            }
            for x in 0..8 {
                for n in 0..8 {
                    tmp[n][x] = (0..8).map(|k| b[k][n] * block[k][x]).sum();
                }
            }
            for y in 0..8 {
                for n in 0..8 {
                    let v: f32 = (0..8).map(|k| b[k][n] * tmp[y][k]).sum();
                    frame[(by + y) * w + bx + n] = (v + 128.0) / 255.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lossless_quality_keeps_a_block_and_low_quality_flattens_it() {
        let (w, h) = (16, 8);
        let frame: Vec<f32> = (0..w * h).map(|i| 0.3 + 0.002 * (i % 13) as f32).collect();
        let mut best = frame.clone();
        compress_blocks(&mut best, w, h, 100);
        let err = best
            .iter()
            .zip(&frame)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(err < 0.005, "{err}");
        let mut worst = frame.clone();
        compress_blocks(&mut worst, w, h, 5);
        let spread = |v: &[f32]| {
            v.iter().copied().fold(f32::MIN, f32::max) - v.iter().copied().fold(f32::MAX, f32::min)
        };
        assert!(spread(&worst[..8]) < spread(&frame[..8]));
    }

    #[test]
    fn borders_are_black_and_the_rest_is_untouched() {
        let (w, h) = (20, 10);
        let mut frame = vec![0.5f32; w * h];
        let fx = CaptureEffects {
            black_left_px: 2,
            black_bottom_px: 1,
            ..CaptureEffects::none()
        };
        fx.after_capture(&mut frame, w, h, &mut SplitMix64::new(3));
        assert!(frame[1] < 0.05 && frame[(h - 1) * w + 10] < 0.05);
        assert_eq!(frame[5 * w + 10], 0.5);
    }
}

//! The simulated instrument's on-screen display, burned into its video: a reticle, alignment
//! brackets, the eye and mode labels, the instrument's own readings and a running time code
//! (the last two change, so they are drawn per frame or per subject, not learned as a
//! static overlay). Drawn as marks: 0 nothing, 1 the OSD's light level, 2 black (outline).

use crate::base::rng::SplitMix64;

/// 5×7 glyphs, one row a byte (bit 4 is the leftmost column).
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'N' => [17, 25, 21, 19, 17, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        _ => [0; 7],
    }
}

/// Draws `text` with its top-left corner at `(x0, y0)`, each glyph pixel `scale` × `scale`.
pub fn draw_text(
    marks: &mut [u8],
    w: usize,
    h: usize,
    (x0, y0): (usize, usize),
    scale: usize,
    text: &str,
) {
    for (k, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (gy, row) in g.iter().enumerate() {
            for gx in 0..5 {
                if (row >> (4 - gx)) & 1 == 1 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let x = x0 + k * 6 * scale + gx * scale + dx;
                            let y = y0 + gy * scale + dy;
                            if x < w && y < h {
                                marks[y * w + x] = 1;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// What an instrument's OSD shows, and where (drawn from the instrument's seed).
#[derive(Debug, Clone, PartialEq)]
pub struct OsdLayout {
    pub reticle: bool,
    /// Gap at the reticle's centre and its arm length, px.
    pub reticle_gap_px: usize,
    pub reticle_arm_px: usize,
    /// Where the reticle is centred, px (the instrument's axis, near the frame's centre).
    pub reticle_at: (usize, usize),
    pub brackets: bool,
    /// Half-sizes of the bracket box, px.
    pub bracket_box: (usize, usize),
    pub labels: bool,
    pub timecode: bool,
    pub readings: bool,
    /// Text size (glyph pixel size).
    pub scale: usize,
    /// Black outline around the marks of the left quarter (some OSDs outline text).
    pub outline_left: bool,
}

impl OsdLayout {
    /// A layout for a `w`×`h` frame.
    pub fn draw(w: usize, h: usize, rng: &mut SplitMix64) -> Self {
        let lerp = |rng: &mut SplitMix64, lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
        OsdLayout {
            reticle: rng.uniform() < 0.85,
            reticle_gap_px: (lerp(rng, 0.0, 40.0)) as usize,
            reticle_arm_px: (lerp(rng, 0.12, 0.6) * h as f64 / 2.0) as usize,
            reticle_at: (
                (w as f64 * lerp(rng, 0.45, 0.55)) as usize,
                (h as f64 * lerp(rng, 0.45, 0.55)) as usize,
            ),
            brackets: rng.uniform() < 0.7,
            bracket_box: (
                (lerp(rng, 0.2, 0.4) * w as f64) as usize,
                (lerp(rng, 0.2, 0.4) * h as f64) as usize,
            ),
            labels: rng.uniform() < 0.8,
            timecode: rng.uniform() < 0.6,
            readings: rng.uniform() < 0.6,
            scale: if rng.uniform() < 0.5 { 2 } else { 3 },
            outline_left: rng.uniform() < 0.3,
        }
    }

    /// The static marks: reticle, brackets, labels.
    pub fn static_marks(&self, w: usize, h: usize) -> Vec<u8> {
        let mut marks = vec![0u8; w * h];
        if self.reticle {
            let (cx, cy) = self.reticle_at;
            for d in self.reticle_gap_px..self.reticle_arm_px {
                for (x, y) in [(cx + d, cy), (cx.saturating_sub(d), cy)] {
                    marks[y.min(h - 1) * w + x.min(w - 1)] = 1;
                }
                for (x, y) in [(cx, cy + d), (cx, cy.saturating_sub(d))] {
                    marks[y.min(h - 1) * w + x.min(w - 1)] = 1;
                }
            }
        }
        if self.brackets {
            let (cx, cy) = (w / 2, h / 2);
            let (bx, by) = self.bracket_box;
            for (sx, sy) in [(-1i64, -1i64), (1, -1), (-1, 1), (1, 1)] {
                let x0 = (cx as i64 + sx * bx as i64).clamp(0, w as i64 - 1);
                let y0 = (cy as i64 + sy * by as i64).clamp(0, h as i64 - 1);
                for d in 0..22i64 {
                    for t in 0..2i64 {
                        let xa = (x0 - sx * d).clamp(0, w as i64 - 1) as usize;
                        let ya = (y0 - sy * d).clamp(0, h as i64 - 1) as usize;
                        let (xt, yt) = (
                            (x0 - sx * t).clamp(0, w as i64 - 1) as usize,
                            (y0 - sy * t).clamp(0, h as i64 - 1) as usize,
                        );
                        marks[yt * w + xa] = 1;
                        marks[ya * w + xt] = 1;
                    }
                }
            }
        }
        if self.labels {
            draw_text(&mut marks, w, h, (16, 12), self.scale, "R");
            draw_text(
                &mut marks,
                w,
                h,
                (w.saturating_sub(26 * self.scale), 12),
                self.scale,
                "CONT",
            );
        }
        if self.outline_left {
            let marked: Vec<usize> = (0..w * h)
                .filter(|i| marks[*i] == 1 && i % w < w / 4)
                .collect();
            for i in marked {
                for j in [i.wrapping_sub(1), i + 1, i.wrapping_sub(w), i + w] {
                    if j < w * h && marks[j] == 0 {
                        marks[j] = 2;
                    }
                }
            }
        }
        marks
    }

    /// The readings line (changes per subject): "S-0.25 C-0.75 A142"-like text.
    pub fn readings_marks(&self, w: usize, h: usize, rng: &mut SplitMix64) -> Vec<u8> {
        let mut marks = vec![0u8; w * h];
        if self.readings {
            let text = format!(
                "S{:+.2} C-{:.2} A{:03}",
                -4.0 + 6.0 * rng.uniform(),
                2.0 * rng.uniform(),
                (rng.uniform() * 180.0) as u32
            );
            draw_text(
                &mut marks,
                w,
                h,
                (16, h.saturating_sub(12 + 7 * self.scale)),
                self.scale,
                &text,
            );
        }
        marks
    }

    /// The running time code of frame `frame` (30 frames/s), or nothing.
    pub fn timecode_text(&self, frame: u64) -> Option<String> {
        self.timecode.then(|| {
            let (f, s) = (frame % 30, frame / 30);
            format!("{:02}:{:02}:{:02}:{f:02}", s / 3600, (s / 60) % 60, s % 60)
        })
    }

    /// Where the time code is drawn.
    pub fn timecode_at(&self, w: usize, h: usize) -> (usize, usize) {
        (
            w.saturating_sub(12 + 66 * self.scale),
            h.saturating_sub(12 + 7 * self.scale),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_time_code_counts_frames_and_text_lands_where_drawn() {
        let layout = OsdLayout {
            timecode: true,
            ..OsdLayout::draw(640, 480, &mut SplitMix64::new(1))
        };
        assert_eq!(layout.timecode_text(0).as_deref(), Some("00:00:00:00"));
        assert_eq!(
            layout.timecode_text(30 * 61 + 7).as_deref(),
            Some("00:01:01:07")
        );
        let mut marks = vec![0u8; 100 * 20];
        draw_text(&mut marks, 100, 20, (2, 2), 1, "1");
        // The "1" glyph's stem is its middle column.
        assert_eq!(marks[3 * 100 + 4], 1);
        assert_eq!(marks[3 * 100 + 2], 0);
    }
}

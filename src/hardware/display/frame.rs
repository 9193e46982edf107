//! Turning a linear-light stimulus into what the display is sent: centred on the screen,
//! magnified for retinal-size compensation (resampled in linear light), encoded through the
//! display's transfer function, with an optional photodiode patch in the top-left corner
//! that a light sensor can time onsets by. Frames are 0RGB `u32`, a window's usual format.

use super::encoding::DisplayEncoding;

/// A decoded stimulus in linear light, 16 bits per primary, row-major RGB.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearImage {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[u16; 3]>,
}

impl LinearImage {
    /// A decoded stimulus (16-bit PNGs are linear light, as the stimulus set writes them).
    pub fn from_dynamic(image: &image::DynamicImage) -> Self {
        let rgb = image.to_rgb16();
        LinearImage {
            width: rgb.width() as usize,
            height: rgb.height() as usize,
            rgb: rgb.pixels().map(|p| p.0).collect(),
        }
    }

    /// An image whose pixel at (x, y) is `level(x, y)`, linear 0..1 per primary.
    pub fn from_fn(width: usize, height: usize, level: impl Fn(usize, usize) -> [f64; 3]) -> Self {
        let to16 = |v: f64| (v.clamp(0.0, 1.0) * 65535.0).round() as u16;
        LinearImage {
            width,
            height,
            rgb: (0..width * height)
                .map(|i| level(i % width, i / width).map(to16))
                .collect(),
        }
    }

    /// Mean linear level over all pixels and primaries (0..1).
    pub fn mean_level(&self) -> f64 {
        let sum: f64 = self
            .rgb
            .iter()
            .map(|p| p.iter().map(|&v| f64::from(v)).sum::<f64>())
            .sum();
        sum / (self.rgb.len().max(1) as f64 * 3.0 * 65535.0)
    }

    /// Bilinear sample at a continuous pixel position (pixel centres at integers), or
    /// `None` outside the image.
    fn sample(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (w, h) = (self.width as f64, self.height as f64);
        if !(x > -0.5 && y > -0.5 && x < w - 0.5 && y < h - 0.5) {
            return None;
        }
        let (x, y) = (x.clamp(0.0, w - 1.0), y.clamp(0.0, h - 1.0));
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let at = |xx: usize, yy: usize| self.rgb[yy * self.width + xx];
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        Some(std::array::from_fn(|k| {
            let top = f64::from(a[k]) * (1.0 - fx) + f64::from(b[k]) * fx;
            let bottom = f64::from(c[k]) * (1.0 - fx) + f64::from(d[k]) * fx;
            top * (1.0 - fy) + bottom * fy
        }))
    }
}

/// Composes display frames for one screen size and transfer function.
pub struct FrameComposer {
    pub width: usize,
    pub height: usize,
    tables: [Vec<u8>; 3],
    /// Linear level (0..1) around the image and on blank screens.
    background: f64,
    /// Side of the photodiode patch, pixels (`None`: no patch).
    photodiode_px: Option<usize>,
}

fn pack(rgb: [u8; 3]) -> u32 {
    (u32::from(rgb[0]) << 16) | (u32::from(rgb[1]) << 8) | u32::from(rgb[2])
}

impl FrameComposer {
    pub fn new(
        width: usize,
        height: usize,
        encoding: &DisplayEncoding,
        background: f64,
        photodiode_px: Option<usize>,
    ) -> Self {
        FrameComposer {
            width,
            height,
            tables: encoding.tables(),
            background: if background.is_finite() {
                background.clamp(0.0, 1.0)
            } else {
                0.5
            },
            photodiode_px,
        }
    }

    /// The frame pixel for a 16-bit linear RGB value.
    pub fn encode(&self, linear16: [f64; 3]) -> u32 {
        pack(std::array::from_fn(|k| {
            self.tables[k][linear16[k].round().clamp(0.0, 65535.0) as usize]
        }))
    }

    pub fn has_patch(&self) -> bool {
        self.photodiode_px.is_some()
    }

    /// Draws the photodiode patch (white when on, black when off), if the rig has one.
    pub fn draw_patch(&self, frame: &mut [u32], patch_on: bool) {
        if let Some(side) = self.photodiode_px {
            let colour = if patch_on { 0x00FF_FFFF } else { 0 };
            for row in frame.chunks_mut(self.width).take(side.min(self.height)) {
                row[..side.min(self.width)].fill(colour);
            }
        }
    }

    /// A uniform frame at linear `level` (0..1), e.g. the blank and break screens.
    pub fn uniform(&self, level: f64, patch_on: bool) -> Vec<u32> {
        let v = level.clamp(0.0, 1.0) * 65535.0;
        let mut frame = vec![self.encode([v; 3]); self.width * self.height];
        self.draw_patch(&mut frame, patch_on);
        frame
    }

    /// `image` centred on the screen and magnified by `scale` about the centre, encoded;
    /// what falls outside the image shows the background level.
    pub fn compose(&self, image: &LinearImage, scale: f64, patch_on: bool) -> Vec<u32> {
        let scale = if scale.is_finite() && scale > 0.0 {
            scale
        } else {
            1.0
        };
        let background = self.encode([self.background * 65535.0; 3]);
        let (screen_cx, screen_cy) = (
            (self.width as f64 - 1.0) / 2.0,
            (self.height as f64 - 1.0) / 2.0,
        );
        let (image_cx, image_cy) = (
            (image.width as f64 - 1.0) / 2.0,
            (image.height as f64 - 1.0) / 2.0,
        );
        let mut frame = Vec::with_capacity(self.width * self.height);
        for y in 0..self.height {
            let sy = (y as f64 - screen_cy) / scale + image_cy;
            for x in 0..self.width {
                let sx = (x as f64 - screen_cx) / scale + image_cx;
                frame.push(
                    image
                        .sample(sx, sy)
                        .map_or(background, |linear| self.encode(linear)),
                );
            }
        }
        self.draw_patch(&mut frame, patch_on);
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gamma() -> DisplayEncoding {
        DisplayEncoding::gamma([2.2, 2.2, 2.2]).unwrap()
    }

    fn image(width: usize, height: usize, f: impl Fn(usize, usize) -> [u16; 3]) -> LinearImage {
        LinearImage {
            width,
            height,
            rgb: (0..height)
                .flat_map(|y| (0..width).map(move |x| (x, y)))
                .map(|(x, y)| f(x, y))
                .collect(),
        }
    }

    fn rgb(pixel: u32) -> [u8; 3] {
        [(pixel >> 16) as u8, (pixel >> 8) as u8, pixel as u8]
    }

    #[test]
    fn an_unscaled_image_is_centred_and_encoded_pixel_for_pixel() {
        let encoding = gamma();
        let composer = FrameComposer::new(9, 7, &encoding, 0.0, None);
        // A 5×3 image with distinct levels per pixel and primary.
        let img = image(5, 3, |x, y| {
            [(x * 10_000) as u16, (y * 20_000) as u16, 32_768]
        });
        let frame = composer.compose(&img, 1.0, false);
        for y in 0..7 {
            for x in 0..9 {
                let got = rgb(frame[y * 9 + x]);
                let inside = (2..7).contains(&x) && (2..5).contains(&y);
                let expected = if inside {
                    let p = img.rgb[(y - 2) * 5 + (x - 2)];
                    std::array::from_fn(|k| encoding.code_for(k, f64::from(p[k]) / 65535.0))
                } else {
                    [0, 0, 0]
                };
                assert_eq!(got, expected, "pixel ({x}, {y})");
            }
        }
        // Half the linear level is code 186 at gamma 2.2, not 128.
        assert_eq!(rgb(frame[3 * 9 + 4])[2], 186);
    }

    #[test]
    fn magnification_scales_about_the_centre_and_keeps_flat_fields_flat() {
        let composer = FrameComposer::new(41, 41, &gamma(), 0.0, None);
        // A flat field stays flat when magnified (no darkening from resampling).
        let flat = image(21, 21, |_, _| [40_000; 3]);
        let frame = composer.compose(&flat, 1.5, false);
        let code = rgb(frame[20 * 41 + 20]);
        let covered = frame.iter().filter(|&&p| rgb(p) == code).count();
        // 21 pixels magnified 1.5× cover about 31.5 pixels a side.
        assert!((31 * 31..=33 * 33).contains(&covered), "{covered}");
        // A one-pixel-wide vertical line 4 pixels right of centre lands 6 pixels right.
        let line = image(21, 21, |x, _| if x == 14 { [65_535; 3] } else { [0; 3] });
        let frame = composer.compose(&line, 1.5, false);
        let row: Vec<u8> = (0..41).map(|x| rgb(frame[20 * 41 + x])[0]).collect();
        let brightest = (0..41).max_by_key(|&x| row[x]).unwrap();
        assert_eq!(brightest, 26, "{row:?}");
        // A nonsense scale is shown as rendered rather than failing mid-trial.
        assert_eq!(
            composer.compose(&line, f64::NAN, false),
            composer.compose(&line, 1.0, false)
        );
    }

    #[test]
    fn the_photodiode_patch_toggles_in_the_top_left_corner() {
        let composer = FrameComposer::new(16, 12, &gamma(), 0.5, Some(4));
        let on = composer.uniform(0.5, true);
        let off = composer.uniform(0.5, false);
        assert_eq!(rgb(on[0]), [255; 3]);
        assert_eq!(rgb(on[3 * 16 + 3]), [255; 3]);
        assert_eq!(rgb(off[3 * 16 + 3]), [0; 3]);
        assert_eq!(rgb(on[4 * 16 + 4]), [186; 3]);
        // Nothing but the 4×4 patch differs.
        let differing = on.iter().zip(&off).filter(|(a, b)| a != b).count();
        assert_eq!(differing, 16);
    }
}

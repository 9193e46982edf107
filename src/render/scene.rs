//! Scenes: procedural 1/f noise textures from a seed, a step edge, user images; and
//! 16-bit linear PNG output.

use std::path::{Path, PathBuf};

use rustfft::num_complex::Complex;

use super::plane::{Plane, Rgb, from_row_major};
use crate::base::fft::RealFft2;
use crate::base::rng::SplitMix64;

/// A periodic noise texture with amplitude spectrum `1/f^slope` (slope 1: natural-image
/// statistics), mean `mean` and RMS contrast `rms`, clipped to 0..1. Periodic, so the
/// circular boundary is exact for it.
pub fn noise_texture(h: usize, w: usize, seed: u64, slope: f64, mean: f64, rms: f64) -> Plane {
    let mut rng = SplitMix64::new(seed);
    let white: Vec<f32> = (0..h * w).map(|_| rng.normal() as f32).collect();
    let plan = RealFft2::planned(h, w);
    let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
    plan.forward(&white, &mut spectrum);
    for kx in 0..plan.half_w() {
        let fx = kx as f64 / w as f64;
        for ky in 0..h {
            let fy = (if ky > h / 2 {
                ky as f64 - h as f64
            } else {
                ky as f64
            }) / h as f64;
            let f = (fx * fx + fy * fy).sqrt();
            let gain = if f == 0.0 { 0.0 } else { f.powf(-slope) };
            spectrum[kx * h + ky] *= gain as f32;
        }
    }
    let mut out = vec![0.0f32; h * w];
    plan.inverse(&mut spectrum, &mut out);
    let n = out.len() as f64;
    let sd = (out.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-30);
    let pixels = out
        .iter()
        .map(|v| (mean + rms * f64::from(*v) / sd).clamp(0.0, 1.0) as f32)
        .collect();
    from_row_major(h, w, pixels)
}

/// A 1-D step edge of `n` samples: `low` on the left half, `high` on the right.
pub fn step_edge(n: usize, low: f32, high: f32) -> Plane {
    Plane::from_shape_fn((1, n), |(_, c)| if c < n / 2 { low } else { high })
}

/// What went wrong reading or writing an image file.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    #[error("cannot read image {}: {message}", path.display())]
    Read { path: PathBuf, message: String },
    #[error("cannot write image {}: {message}", path.display())]
    Write { path: PathBuf, message: String },
}

/// Linear light (clipped to 0..1) as an 8-bit sRGB code, the inverse of `srgb_to_linear`.
pub fn linear_to_srgb8(v: f32) -> u8 {
    let v = v.clamp(0.0, 1.0);
    let e = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    (e * 255.0).round() as u8
}

fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Reads a PNG as linear RGB. 8-bit images are taken as sRGB-encoded (as photographs and
/// textures usually are) and decoded; 16-bit images as linear (as `stimuli build` writes).
pub fn load_png(path: &Path) -> Result<Rgb, ImageError> {
    let unreadable = |message: String| ImageError::Read {
        path: path.to_path_buf(),
        message,
    };
    let img = crate::base::input_file::image_reader(path)
        .map_err(|e| unreadable(e.to_string()))?
        .decode()
        .map_err(|e| unreadable(e.to_string()))?;
    let sixteen = matches!(
        img.color(),
        image::ColorType::L16
            | image::ColorType::La16
            | image::ColorType::Rgb16
            | image::ColorType::Rgba16
    );
    let rgb = img.to_rgb32f();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let planes = [0, 1, 2].map(|c| {
        Plane::from_shape_fn((h, w), |(r, col)| {
            let v = rgb.get_pixel(col as u32, r as u32).0[c];
            if sixteen { v } else { srgb_to_linear(v) }
        })
    });
    Ok(Rgb { planes })
}

/// Writes a 16-bit linear RGB PNG (values clipped to 0..1), atomically.
pub fn save_png16(path: &Path, image: &Rgb) -> Result<(), ImageError> {
    let (h, w) = (image.h(), image.w());
    let mut buffer = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::new(w as u32, h as u32);
    for (x, y, px) in buffer.enumerate_pixels_mut() {
        for c in 0..3 {
            let v = image.planes[c][[y as usize, x as usize]];
            px.0[c] = (v.clamp(0.0, 1.0) * 65535.0).round() as u16;
        }
    }
    let tmp = path.with_extension("png.partial");
    let result = buffer
        .save_with_format(&tmp, image::ImageFormat::Png)
        .map_err(|e| e.to_string())
        .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    result.map_err(|message| ImageError::Write {
        path: path.to_path_buf(),
        message,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::plane::rms_diff;

    #[test]
    fn texture_is_reproducible_and_has_the_asked_statistics() {
        let a = noise_texture(64, 96, 7, 1.0, 0.5, 0.15);
        let b = noise_texture(64, 96, 7, 1.0, 0.5, 0.15);
        let c = noise_texture(64, 96, 8, 1.0, 0.5, 0.15);
        assert_eq!(a, b);
        assert_ne!(a, c);
        let n = a.len() as f64;
        let mean = a.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
        let rms = (a
            .iter()
            .map(|v| (f64::from(*v) - mean).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        assert!((mean - 0.5).abs() < 0.01, "{mean}");
        assert!((rms - 0.15).abs() < 0.01, "{rms}");
    }

    #[test]
    fn png16_round_trips_linear_values() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.png");
        let plane = Plane::from_shape_fn((5, 7), |(r, c)| (r * 7 + c) as f32 / 34.0);
        let rgb = Rgb {
            planes: [plane.clone(), plane.clone(), plane.clone()],
        };
        save_png16(&p, &rgb).unwrap();
        let back = load_png(&p).unwrap();
        assert!(rms_diff(&back.planes[1], &plane) < 1e-5);
    }

    #[test]
    fn srgb_encoding_of_linear_light() {
        assert_eq!(linear_to_srgb8(0.0), 0);
        assert_eq!(linear_to_srgb8(1.0), 255);
        // Mid grey in linear light is about 188 in sRGB.
        assert_eq!(linear_to_srgb8(0.5), 188);
        assert_eq!(linear_to_srgb8(2.0), 255);
        assert_eq!(linear_to_srgb8(-1.0), 0);
    }

    #[test]
    fn corrupt_png_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.png");
        std::fs::write(&p, b"not a png").unwrap();
        let e = load_png(&p).unwrap_err().to_string();
        assert!(e.contains("bad.png"), "{e}");
    }

    #[test]
    fn the_chessboard_ball_follows_focus_is_textured_and_stays_in_the_low_contrast_scene() {
        let board = Chessboard {
            near_d: 3.5,
            far_d: 0.5,
            ball_d: 2.0,
            square_m: 0.01,
            ball_radius_px: 12.0,
            ball_at_focus: true,
        };
        let (h, w) = (64, 96);
        let centre = (31, 47);
        let (image, depth) = board.focused_at(Some(0.5)).render(h, w, 1.1);
        assert_eq!(depth[centre], 0.5);
        assert_eq!(depth[[0, 2]], 0.5, "the top row is the far end");
        let (_, depth_near) = board.focused_at(Some(3.5)).render(h, w, 1.1);
        assert_eq!(depth_near[centre], 3.5);
        let fixed = Chessboard {
            ball_at_focus: false,
            ..board
        };
        assert_eq!(fixed.focused_at(Some(3.5)).render(h, w, 1.1).1[centre], 2.0);
        // Checks on the ball: its red varies by more than the shading alone would.
        let red: Vec<f32> = (25..38)
            .flat_map(|r| (41..54).map(move |c| (r, c)))
            .map(|p| image.planes[0][p])
            .collect();
        let (lo, hi) = red
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        assert!(hi > 2.5 * lo, "ball red from {lo} to {hi}");
        // Low contrast: the floor flattens about its mean, the ball does not change.
        let (low, _) = board
            .focused_at(Some(0.5))
            .render_at_contrast(h, w, 1.1, 0.25);
        assert_eq!(low.planes[0][centre], image.planes[0][centre]);
        let spread = |p: &Plane| {
            let floor: Vec<f32> = (50..64)
                .flat_map(|r| (0..96).map(move |c| p[[r, c]]))
                .collect();
            let mean = floor.iter().sum::<f32>() / floor.len() as f32;
            (floor.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / floor.len() as f32).sqrt()
        };
        let ratio = spread(&low.planes[1]) / spread(&image.planes[1]);
        assert!((ratio - 0.25).abs() < 0.02, "floor contrast ratio {ratio}");
    }
}

/// Samples per pixel side of the chessboard's squares.
const SUPERSAMPLES: usize = 4;

/// A built-in scene with depth for the perceived-depth experiment: a chessboard floor
/// receding from `near_d` (bottom row) to `far_d` (top row), its squares `square_m` wide
/// and drawn in perspective (lateral size shrinks with distance), and a red ball of
/// `ball_radius_px` at the centre, at `ball_d` — or, with `ball_at_focus`, at whatever
/// distance the eye is focused for the image (the paper's fixation ball, in focus at each
/// of its distances). The ball carries a high-contrast checker of latitude and longitude
/// so the eye has detail to focus on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Chessboard {
    pub near_d: f64,
    pub far_d: f64,
    pub ball_d: f64,
    pub square_m: f64,
    pub ball_radius_px: f64,
    pub ball_at_focus: bool,
}

/// Checks of the ball's texture: 16 around, 8 from pole to pole.
const BALL_CHECK_RAD: f64 = std::f64::consts::PI / 8.0;

impl Chessboard {
    /// The board as an image focused at `focus_d` sees it: the ball moved there when it
    /// follows focus.
    pub fn focused_at(&self, focus_d: Option<f64>) -> Chessboard {
        match focus_d {
            Some(f) if self.ball_at_focus => Chessboard { ball_d: f, ..*self },
            _ => *self,
        }
    }

    /// Whether pixel (r, c) of an `h × w` image shows the ball (a disc at the centre).
    fn in_ball(&self, h: usize, w: usize, r: usize, c: usize) -> bool {
        let (cy, cx) = ((h as f64 - 1.0) / 2.0, (w as f64 - 1.0) / 2.0);
        let (dy, dx) = (r as f64 - cy, c as f64 - cx);
        dx * dx + dy * dy <= self.ball_radius_px * self.ball_radius_px
    }

    /// The scene's depth map (dioptres) alone, as [`Chessboard::render`] gives it: the
    /// ball's distance on the ball, the floor's row by row elsewhere (no colour rendered).
    pub fn depth(&self, h: usize, w: usize) -> Plane {
        let row_d =
            |r: usize| self.far_d + (self.near_d - self.far_d) * r as f64 / (h.max(2) - 1) as f64;
        Plane::from_shape_fn((h, w), |(r, c)| {
            (if self.in_ball(h, w, r, c) {
                self.ball_d
            } else {
                row_d(r)
            }) as f32
        })
    }

    /// The image (linear light, in focus everywhere) and the depth map in dioptres.
    pub fn render(&self, h: usize, w: usize, pitch_arcmin: f64) -> (Rgb, Plane) {
        self.render_at_contrast(h, w, pitch_arcmin, 1.0)
    }

    /// As `render`, with the floor's contrast about its mean scaled by `floor_contrast`
    /// and the ball left at full contrast (the low-contrast scene between stimuli, in
    /// which the fixation ball stays visible).
    pub fn render_at_contrast(
        &self,
        h: usize,
        w: usize,
        pitch_arcmin: f64,
        floor_contrast: f64,
    ) -> (Rgb, Plane) {
        let pitch_rad = pitch_arcmin * crate::optics::RAD_PER_ARCMIN;
        let (cy, cx) = ((h as f64 - 1.0) / 2.0, (w as f64 - 1.0) / 2.0);
        let radius = self.ball_radius_px;
        let in_ball = |r: usize, c: usize| self.in_ball(h, w, r, c);
        let depth = self.depth(h, w);
        // The floor's squares average to this grey.
        const LIGHT: f64 = 0.75;
        const DARK: f64 = 0.08;
        let floor_mean = (LIGHT + DARK) / 2.0;
        let colour = |r: usize, c: usize, k: usize| -> f32 {
            // Averaged over 4 × 4 points of the pixel: toward the horizon many squares fall
            // in one pixel, and they should blend to grey, not alias; the ball's checks
            // are anti-aliased the same way.
            let mut sum = 0.0;
            for i in 0..SUPERSAMPLES {
                for j in 0..SUPERSAMPLES {
                    let rr = r as f64 - 0.5 + (i as f64 + 0.5) / SUPERSAMPLES as f64;
                    let cc = c as f64 - 0.5 + (j as f64 + 0.5) / SUPERSAMPLES as f64;
                    if in_ball(r, c) {
                        // Lit from the upper left; the checks follow the sphere.
                        let (y, x) = ((rr - cy) / radius, (cc - cx) / radius);
                        let z = (1.0 - x * x - y * y).max(0.0).sqrt();
                        let shade = (1.0 - 0.35 * ((x + y) / 2.0 + 0.5)).clamp(0.4, 1.0);
                        let longitude = x.atan2(z);
                        let latitude = y.clamp(-1.0, 1.0).asin();
                        let dark = ((longitude / BALL_CHECK_RAD).floor() as i64
                            + (latitude / BALL_CHECK_RAD).floor() as i64)
                            .rem_euclid(2)
                            == 1;
                        let albedo = if dark { 0.25 } else { 1.0 };
                        sum += [0.85, 0.12, 0.08][k] * shade * albedo;
                        continue;
                    }
                    let d = self.far_d
                        + (self.near_d - self.far_d) * rr.max(0.0) / (h.max(2) - 1) as f64;
                    let z_m = 1.0 / d.max(1e-6);
                    let x_m = (cc - cx) * pitch_rad * z_m;
                    let dark = ((x_m / self.square_m).floor() as i64
                        + (z_m / self.square_m).floor() as i64)
                        .rem_euclid(2)
                        == 1;
                    let v = if dark { DARK } else { LIGHT };
                    sum += floor_mean + floor_contrast * (v - floor_mean);
                }
            }
            (sum / (SUPERSAMPLES * SUPERSAMPLES) as f64) as f32
        };
        let image = Rgb {
            planes: std::array::from_fn(|k| Plane::from_shape_fn((h, w), |(r, c)| colour(r, c, k))),
        };
        (image, depth)
    }
}

//! The simulated autorefractor's render cache: frames that share gaze, lids and field
//! shifts share everything outside the pupil, so only a box around the pupil is drawn and
//! blurred again; tested against the uncached path, which stays the reference.

use super::blur::{blur_radius, gaussian_blur};
use super::{AutorefractorSim, EyeState, Window};
use crate::hardware::camera::GrayFrame;

/// What makes two frames share everything outside the pupil: gaze, lids, field shifts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CacheKey([u64; 6]);

impl CacheKey {
    pub fn of(eye: &EyeState) -> Self {
        CacheKey(
            [
                eye.gaze_x_mm,
                eye.gaze_y_mm,
                eye.lid_closure,
                eye.field_shift_x_mm,
                eye.field_shift_y_mm,
                eye.field_lid_change,
            ]
            .map(f64::to_bits),
        )
    }
}

/// A frame's pre-blur and blurred images, shared by frames with the same [`CacheKey`].
pub struct RenderCache {
    pub key: CacheKey,
    window: Window,
    pre: Vec<f32>,
    blurred: Vec<f32>,
}

impl AutorefractorSim {
    /// The pixels a change of pupil size and refraction can touch: a box around the pupil
    /// (the only place the scene depends on them), before blur.
    fn pupil_window(&self, eye: &EyeState) -> Window {
        let a = &self.appearance;
        let truth = self.truth(eye);
        let stretch = (1.0 + a.pupil_ellipticity).sqrt();
        let reach = (truth.pupil_diameter_px / 2.0 + 6.0 * a.pupil_edge_px + 6.0)
            * stretch.max(1.0 / stretch)
            + eye.field_shift_x_mm.hypot(eye.field_shift_y_mm) * self.instrument.px_per_mm
            + 2.0;
        let par = self.instrument.pixel_aspect;
        let (w, h) = (self.instrument.width as f64, self.instrument.height as f64);
        let x0 = ((truth.pupil_x_px - reach) / par).floor().clamp(0.0, w) as usize;
        let x1 = ((truth.pupil_x_px + reach) / par).ceil().clamp(0.0, w) as usize;
        let y0 = (truth.pupil_y_px - reach).floor().clamp(0.0, h) as usize;
        let y1 = (truth.pupil_y_px + reach).ceil().clamp(0.0, h) as usize;
        (x0, x1, y0, y1)
    }

    /// Precomputes what frames of the same gaze, lids and field shift share.
    pub fn cache_for(&self, eye: &EyeState) -> RenderCache {
        let (w, h) = (self.instrument.width, self.instrument.height);
        let mut pre = vec![0.0f32; w * h];
        self.pre_blur(eye, &mut pre, self.full_window());
        let mut blurred = pre.clone();
        let (sx, sy) = self.blur_sigmas();
        gaussian_blur(&mut blurred, w, h, sx, sy);
        RenderCache {
            key: CacheKey::of(eye),
            window: self.pupil_window(eye),
            pre,
            blurred,
        }
    }

    #[cfg(test)]
    /// Renders one frame like [`Self::render_unit`], but when the eye has the cache's
    /// gaze, lids and field shift only the pupil's neighbourhood is drawn and blurred
    /// again (blur is linear: the frame is the cached blurred frame plus the blurred
    /// change). Agrees with the reference path to float rounding.
    fn render_unit_cached(
        &self,
        cache: &RenderCache,
        eye: &EyeState,
        frame_index: u64,
    ) -> Vec<f32> {
        let mut out = Vec::new();
        self.blurred_cached(cache, eye, &mut out);
        self.finish_frame(&mut out, frame_index);
        out
    }

    /// `Self::render_unit_cached` as an 8-bit frame.
    pub fn render_cached(
        &self,
        cache: &RenderCache,
        eye: &EyeState,
        frame_index: u64,
    ) -> GrayFrame {
        // A frame buffer reused per thread (no megabyte allocation per frame).
        thread_local! {
            static FRAME: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        FRAME.with_borrow_mut(|out| {
            self.blurred_cached(cache, eye, out);
            self.finish_frame(out, frame_index);
            GrayFrame::from_unit_f32(self.instrument.width, self.instrument.height, out)
        })
    }

    /// The blurred frame (before overlay and noise) into `out`.
    fn blurred_cached(&self, cache: &RenderCache, eye: &EyeState, out: &mut Vec<f32>) {
        if cache.key != CacheKey::of(eye) {
            *out = self.blurred(eye);
            return;
        }
        let (w, h) = (self.instrument.width, self.instrument.height);
        let (a, b) = (cache.window, self.pupil_window(eye));
        let window = (a.0.min(b.0), a.1.max(b.1), a.2.min(b.2), a.3.max(b.3));
        // Only the window of the pre-blur frame is drawn and read: a reused scratch frame
        // needs no copy of the cached one.
        thread_local! {
            static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
        }
        SCRATCH.with_borrow_mut(|pre| {
            pre.resize(w * h, 0.0);
            self.pre_blur(eye, pre, window);
            self.blurred_change(cache, pre, window, out);
        });
    }

    /// The cached blurred frame plus the blurred change of the pre-blur frame `pre`
    /// (valid inside `window`).
    fn blurred_change(&self, cache: &RenderCache, pre: &[f32], window: Window, out: &mut Vec<f32>) {
        let (w, h) = (self.instrument.width, self.instrument.height);
        // The change, on a sub-image padded by the blur's reach (vertical taps step two
        // rows, within a field) and starting on an even row so fields keep their parity.
        let (sx, sy) = self.blur_sigmas();
        let (rx, ry) = (blur_radius(sx), 2 * blur_radius(sy) + 2);
        let x0 = window.0.saturating_sub(rx);
        let x1 = (window.1 + rx).min(w);
        let y0 = window.2.saturating_sub(ry) & !1;
        let y1 = (window.3 + ry).min(h);
        let (sw, sh) = (x1 - x0, y1 - y0);
        let mut change = vec![0.0f32; sw * sh];
        for y in window.2..window.3 {
            for x in window.0..window.1 {
                change[(y - y0) * sw + (x - x0)] = pre[y * w + x] - cache.pre[y * w + x];
            }
        }
        // At the frame's edges the sub-image edge is the frame's, and both clamp alike;
        // elsewhere the change is zero beyond the window, so clamping adds nothing.
        if sh >= 2 {
            gaussian_blur(&mut change, sw, sh, sx, sy);
        }
        out.clear();
        out.extend_from_slice(&cache.blurred);
        for y in y0..y1 {
            for x in x0..x1 {
                out[y * w + x] += change[(y - y0) * sw + (x - x0)];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::sim::autorefractor::{Appearance, Instrument};

    fn max_difference(a: &[f32], b: &[f32]) -> f32 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn the_cached_path_draws_what_the_reference_path_draws() {
        for (instrument, appearance) in [
            (Instrument::vga(), Appearance::nominal(3)),
            (Instrument::ntsc(), Appearance::extended(11)),
            (Instrument::vga(), Appearance::extended(5)),
        ] {
            let sim = AutorefractorSim::new(instrument, appearance);
            let base = EyeState {
                gaze_x_mm: 0.3,
                gaze_y_mm: -0.2,
                ..EyeState::steady(-1.0)
            };
            let cache = sim.cache_for(&base);
            for (pupil_mm, refraction_d) in [(5.0, -1.0), (2.0, 1.5), (7.5, -4.0), (4.2, 0.0)] {
                let eye = EyeState {
                    pupil_mm,
                    sphere_d: refraction_d,
                    cylinder_d: -0.5,
                    axis_deg: 30.0,
                    ..base
                };
                let reference = sim.render_unit(&eye, 9);
                let cached = sim.render_unit_cached(&cache, &eye, 9);
                let diff = max_difference(&reference, &cached);
                assert!(
                    diff < 1e-4,
                    "pupil {pupil_mm} refraction {refraction_d}: {diff}"
                );
            }
            // Another gaze or a blink cannot use the cache; the fallback is the reference.
            let blink = EyeState {
                lid_closure: 0.6,
                ..base
            };
            assert_eq!(
                sim.render_unit_cached(&cache, &blink, 4),
                sim.render_unit(&blink, 4)
            );
        }
    }

    #[test]
    fn a_pupil_at_the_frame_edge_is_still_drawn_alike() {
        let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(2));
        let base = EyeState {
            gaze_x_mm: -7.5,
            gaze_y_mm: 5.5,
            field_shift_x_mm: 0.2,
            ..EyeState::steady(0.5)
        };
        let cache = sim.cache_for(&base);
        let eye = EyeState {
            pupil_mm: 6.5,
            sphere_d: -2.0,
            ..base
        };
        let diff = max_difference(
            &sim.render_unit(&eye, 1),
            &sim.render_unit_cached(&cache, &eye, 1),
        );
        assert!(diff < 1e-4, "{diff}");
    }
}

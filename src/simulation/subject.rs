//! The simulated subject: an eye that accommodates to the retinal image of what the rig
//! shows it.
//!
//! The subject sees only what the devices did: the screen's distance through the lenses
//! (the lens power the rig set) and the image on the screen, reduced to its spectrum per
//! primary (`retina`). It never reads the schedule, a method or a label. Every 10 ms it
//! senses, through its latency, the colour signal of the retinal image at the focus it
//! had then (`retina::RetinalImage::signal`: is the short- or the long-wavelength image
//! sharper?), reads it as a focus error the way the signal of a sharp natural scene would
//! mean (`retina::FocusEstimator`), infers the screen's demand as accommodation plus that
//! error and heads for `tonic + gain·w·(demand − tonic)` with a first-order
//! time constant, where `w = c/(c + threshold)` weighs the signal by the retinal contrast
//! c: a uniform field (c = 0) or one blurred beyond use releases accommodation toward the
//! tonic level with `blank_tau_s`. The image's sign of focus comes only from the colours
//! of the retinal image, so a Defocus Only image (blur the same in every primary) leaves
//! the eye where a sharp image would, ChromaBlur moves it, and Reverse ChromaBlur moves
//! it the wrong way — results of the optics, not of weights.
//!
//! Dynamics and noise are from `shared/reference/autorefractor.md` §6: gain about 0.8,
//! latency 0.3–0.4 s, time constant 0.2–0.35 s, microfluctuations of about 0.1 D RMS (a
//! < 0.6 Hz and a 1–2.3 Hz component) growing with effort, a pupil that constricts by
//! about 0.4 mm/D, hippus, blinks and fixational saccades.

use std::collections::VecDeque;
use std::f64::consts::TAU;
use std::sync::Arc;

use super::eye_clip::{blink_closure, lid_margin_mm};
use super::retina::{FocusEstimator, RetinalImage};
use crate::base::rng::SplitMix64;
use crate::hardware::rig::subject::SubjectParams;
use crate::hardware::sim::autorefractor::{Appearance, EyeState};

// ---- what the subject sees ------------------------------------------------------------

/// What is in front of the eye from `t_s` on.
#[derive(Debug, Clone, PartialEq)]
pub enum Sight {
    /// The screen at `screen_demand_d` (through the lenses) showing an image.
    Image {
        screen_demand_d: f64,
        image: Arc<RetinalImage>,
    },
    /// A uniform field: no cue to accommodation, the eye drifts to its tonic level.
    Blank,
}

/// The subject's hidden state at one frame (ground truth, never part of a session).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubjectFrame {
    pub t_s: f64,
    pub eye: EyeState,
    pub accommodation_d: f64,
    pub blink: bool,
    pub saccade: bool,
}

/// A slowly varying random signal: a sum of sinusoids at random frequencies in a band.
struct Band {
    parts: Vec<(f64, f64, f64)>, // (hz, phase, amplitude)
}

impl Band {
    fn new(rng: &mut SplitMix64, lo_hz: f64, hi_hz: f64, rms: f64) -> Self {
        let n = 4;
        // Each sinusoid has RMS a/√2: n of them with amplitude a give RMS a·√(n/2).
        let a = rms / (n as f64 / 2.0).sqrt();
        Band {
            parts: (0..n)
                .map(|_| {
                    (
                        lo_hz + (hi_hz - lo_hz) * rng.uniform(),
                        TAU * rng.uniform(),
                        a * (0.6 + 0.8 * rng.uniform()),
                    )
                })
                .collect(),
        }
    }

    fn at(&self, t_s: f64) -> f64 {
        self.parts
            .iter()
            .map(|(hz, phase, a)| a * (TAU * hz * t_s + phase).sin())
            .sum()
    }
}

/// How often the eye senses its retinal image and updates where it is heading.
const SENSE_S: f64 = 0.01;
/// Integration step of the response.
const STEP_S: f64 = 0.002;

/// A sight the eye has seen, from when its signal reaches the response.
struct Sensed {
    sight: Sight,
    /// Latency and time constant drawn for this change.
    latency_s: f64,
    tau_s: f64,
}

/// The simulated subject, stepped forward frame by frame.
pub struct SimSubject {
    params: SubjectParams,
    appearance: Appearance,
    rng: SplitMix64,
    /// Accommodation (D) without the microfluctuations, and the time it refers to.
    accommodation_d: f64,
    t_s: f64,
    /// Where the response is heading and with what time constant (updated every sense).
    target_d: f64,
    tau_now_s: f64,
    next_sense_s: f64,
    /// The sight whose signal the eye responds to now, and those still in its latency.
    sensed: Sensed,
    pending: VecDeque<(f64, Sensed)>,
    /// Accommodation at each sense (what the eye's delayed signal refers to).
    history: VecDeque<(f64, f64)>,
    /// How it reads its colour signal (made for the display's primaries at the first image).
    estimator: Option<FocusEstimator>,
    low_band: Band,
    high_band: Band,
    hippus: Band,
    blink: Option<(f64, f64)>, // (start, duration)
    gaze_mm: (f64, f64),
    saccade_frames_left: u8,
    saccade_from_to: ((f64, f64), (f64, f64)),
}

impl SimSubject {
    pub fn new(params: SubjectParams, appearance: Appearance, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed ^ 0x5B1E_C7A5);
        let rms = params.microfluctuation_rms_d;
        // Split the microfluctuation power: most in the low band, some at the pulse.
        let low_band = Band::new(&mut rng, 0.05, 0.6, rms * 0.85);
        let pulse_hz = 1.0 + 1.3 * rng.uniform();
        let high_band = Band::new(&mut rng, pulse_hz * 0.95, pulse_hz * 1.05, rms * 0.5);
        let hippus = Band::new(&mut rng, 0.05, 0.3, params.hippus_mm / 2.0);
        let tonic = params.tonic_d;
        SimSubject {
            tau_now_s: params.blank_tau_s,
            sensed: Sensed {
                sight: Sight::Blank,
                latency_s: params.latency_s.0,
                tau_s: params.tau_s.0,
            },
            params,
            appearance,
            rng,
            accommodation_d: tonic,
            t_s: 0.0,
            target_d: tonic,
            next_sense_s: 0.0,
            pending: VecDeque::new(),
            history: VecDeque::new(),
            estimator: None,
            low_band,
            high_band,
            hippus,
            blink: None,
            gaze_mm: (0.0, 0.0),
            saccade_frames_left: 0,
            saccade_from_to: ((0.0, 0.0), (0.0, 0.0)),
        }
    }

    pub fn params(&self) -> &SubjectParams {
        &self.params
    }

    /// Tells the subject what it sees from `t_s` on (call in time order).
    pub fn see(&mut self, t_s: f64, sight: &Sight) {
        let p = &self.params;
        let latency_s = p.latency_s.0 + (p.latency_s.1 - p.latency_s.0) * self.rng.uniform();
        let tau_s = p.tau_s.0 + (p.tau_s.1 - p.tau_s.0) * self.rng.uniform();
        self.pending.push_back((
            t_s + latency_s,
            Sensed {
                sight: sight.clone(),
                latency_s,
                tau_s,
            },
        ));
    }

    /// The pupil at accommodation `accommodation_d` (hippus at `t_s`).
    fn pupil_mm(&self, accommodation_d: f64, t_s: f64) -> f64 {
        let p = &self.params;
        (p.pupil_mm + p.pupil_mm_per_d * (accommodation_d - p.tonic_d) + self.hippus.at(t_s))
            .clamp(2.0, 8.0)
    }

    /// Accommodation at `t_s` (from the senses' record; the oldest if earlier).
    fn accommodation_at(&self, t_s: f64) -> f64 {
        self.history
            .iter()
            .rev()
            .find(|(t, _)| *t <= t_s)
            .or(self.history.front())
            .map_or(self.accommodation_d, |(_, a)| *a)
    }

    /// Senses the retinal image (as it was one latency ago) and sets where the response
    /// heads and how fast.
    fn sense(&mut self, now_s: f64) {
        self.history.push_back((now_s, self.accommodation_d));
        while self
            .history
            .front()
            .is_some_and(|(t, _)| *t < now_s - self.params.latency_s.1 - 2.0 * SENSE_S)
        {
            self.history.pop_front();
        }
        let p = &self.params;
        let Sight::Image {
            screen_demand_d,
            image,
        } = &self.sensed.sight
        else {
            self.target_d = p.tonic_d;
            self.tau_now_s = p.blank_tau_s;
            return;
        };
        let seen_at = now_s - self.sensed.latency_s;
        let accommodation_d = self.accommodation_at(seen_at);
        let pupil_mm = self.pupil_mm(accommodation_d, seen_at);
        let signal = image.signal(screen_demand_d - accommodation_d, pupil_mm);
        let reliability = signal.contrast / (signal.contrast + p.contrast_threshold);
        let primary_nm = image.primary_nm();
        let estimator = match self.estimator.take() {
            Some(e) if e.primary_nm() == primary_nm => e,
            _ => FocusEstimator::new(primary_nm, p.pupil_mm),
        };
        let demand_d = accommodation_d + estimator.error_d(signal.colour, pupil_mm);
        self.estimator = Some(estimator);
        self.target_d = p.tonic_d + p.gain * reliability * (demand_d - p.tonic_d);
        self.tau_now_s = (self.sensed.tau_s / reliability.max(1e-9)).min(p.blank_tau_s);
    }

    /// Advances the eye to `t_s` (call with increasing times, e.g. every frame).
    pub fn frame_at(&mut self, t_s: f64, fps: f64) -> SubjectFrame {
        // Integrate the first-order response in small steps, sensing every SENSE_S and
        // switching to a newly seen sight when its latency has passed.
        while self.t_s < t_s {
            let step = STEP_S.min(t_s - self.t_s);
            let now = self.t_s + step;
            while self.pending.front().is_some_and(|(start, _)| *start <= now) {
                if let Some((_, sensed)) = self.pending.pop_front() {
                    self.sensed = sensed;
                    self.next_sense_s = now;
                }
            }
            if now >= self.next_sense_s {
                self.sense(now);
                self.next_sense_s = now + SENSE_S;
            }
            self.accommodation_d +=
                (self.target_d - self.accommodation_d) * (1.0 - (-step / self.tau_now_s).exp());
            self.t_s = now;
        }
        let p = self.params.clone();
        let effort = (self.accommodation_d - p.tonic_d).abs();
        let growth = 1.0 + p.microfluctuation_per_d * effort / p.microfluctuation_rms_d.max(1e-9);
        let fluctuation_d = (self.low_band.at(t_s) + self.high_band.at(t_s)) * growth;
        let accommodation_d = self.accommodation_d + fluctuation_d;
        let pupil_mm = self.pupil_mm(self.accommodation_d, t_s);
        let refraction_d = p.refraction_d - accommodation_d;
        let mut eye = EyeState {
            pupil_mm,
            sphere_d: refraction_d - p.cylinder_d / 2.0,
            cylinder_d: p.cylinder_d,
            axis_deg: p.axis_deg,
            ..EyeState::steady(0.0)
        };
        let dt = 1.0 / fps;
        // Blinks: Poisson onsets; the lid closes in 30 % of the blink and reopens slowly.
        if self.blink.is_none() && self.rng.uniform() < p.blinks_per_min / 60.0 * dt {
            let d = p.blink_s.0 + (p.blink_s.1 - p.blink_s.0) * self.rng.uniform();
            self.blink = Some((t_s, d));
        }
        let mut blink = false;
        if let Some((start, duration)) = self.blink {
            let phase = (t_s - start) / duration;
            if phase >= 1.0 {
                self.blink = None;
            } else {
                eye.lid_closure = blink_closure(phase);
                blink = lid_margin_mm(&self.appearance, eye.lid_closure) > -pupil_mm / 2.0;
            }
        }
        // Fixational saccades: the gaze jumps over two frames (combing while it moves).
        let mut saccade = false;
        if self.saccade_frames_left == 0
            && self.blink.is_none()
            && self.rng.uniform() < p.saccades_per_min / 60.0 * dt
        {
            let from = self.gaze_mm;
            // Stay near the fixation target: small jumps back toward the centre.
            let to = (
                (self.rng.uniform() * 2.0 - 1.0) * 0.5,
                (self.rng.uniform() * 2.0 - 1.0) * 0.3,
            );
            self.saccade_from_to = (from, to);
            self.saccade_frames_left = 2;
        }
        if self.saccade_frames_left > 0 {
            let (from, to) = self.saccade_from_to;
            let f = if self.saccade_frames_left == 2 {
                0.35
            } else {
                0.85
            };
            self.gaze_mm = (from.0 + (to.0 - from.0) * f, from.1 + (to.1 - from.1) * f);
            eye.field_shift_x_mm = (to.0 - from.0) * 0.25;
            eye.field_shift_y_mm = (to.1 - from.1) * 0.25;
            self.saccade_frames_left -= 1;
            if self.saccade_frames_left == 0 {
                self.gaze_mm = to;
            }
            saccade = true;
        }
        eye.gaze_x_mm = self.gaze_mm.0;
        eye.gaze_y_mm = self.gaze_mm.1;
        SubjectFrame {
            t_s,
            eye,
            accommodation_d,
            blink,
            saccade,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::lca::lca_d;
    use crate::optics::pillbox::pillbox;
    use crate::render::conv::{Boundary, convolve_direct};
    use crate::render::pixels::pixelate;
    use crate::render::plane::{Filter, Plane};
    use crate::render::scene::noise_texture;

    pub(crate) fn params() -> SubjectParams {
        SubjectParams {
            refraction_d: -0.25,
            cylinder_d: 0.0,
            axis_deg: 0.0,
            tonic_d: 0.75,
            gain: 0.8,
            latency_s: (0.3, 0.4),
            tau_s: (0.2, 0.35),
            contrast_threshold: 0.005,
            microfluctuation_rms_d: 0.0,
            microfluctuation_per_d: 0.0,
            pupil_mm: 5.5,
            pupil_mm_per_d: -0.4,
            hippus_mm: 0.0,
            blinks_per_min: 0.0,
            blink_s: (0.15, 0.4),
            saccades_per_min: 0.0,
            blank_tau_s: 5.0,
            break_rest_s: 10.0,
            depth_strength: [1.0; 3],
            choice_s: 0.8,
        }
    }

    const PITCH_ARCMIN: f64 = 1.1;
    const PRIMARY_NM: [f64; 3] = [620.0, 530.0, 455.0];
    const SIZE: usize = 192;

    fn texture(rms: f64) -> Plane {
        noise_texture(SIZE, SIZE, 2017, 1.0, 0.5, rms)
    }

    /// The texture as the retina would get a surface `delta_d` nearer than the screen with
    /// the reference primary (G) focused on the screen: each primary blurred by its own
    /// defocus (`chromatic`) or all by `delta_d` (defocus only); `sign = -1` reverses the
    /// LCA. What the ChromaBlur solvers aim the displayed image at.
    fn rendered(delta_d: f64, chromatic: bool, sign: f64, block: usize) -> RetinalImage {
        let sharp = texture(0.2);
        let planes: Vec<Plane> = PRIMARY_NM
            .iter()
            .map(|nm| {
                let lca = sign * (lca_d(*nm).unwrap() - lca_d(PRIMARY_NM[1]).unwrap());
                let defocus = if chromatic { delta_d + lca } else { delta_d };
                let kernel = pillbox(6.0, defocus, PITCH_ARCMIN).unwrap();
                let filter = Filter::new(kernel.into_weights()).unwrap();
                pixelate(&convolve_direct(&sharp, &filter, Boundary::Circular), block)
            })
            .collect();
        RetinalImage::new(
            [&planes[0], &planes[1], &planes[2]],
            PITCH_ARCMIN,
            PRIMARY_NM,
        )
        .unwrap()
    }

    fn sharp() -> RetinalImage {
        let t = texture(0.2);
        RetinalImage::new([&t, &t, &t], PITCH_ARCMIN, PRIMARY_NM).unwrap()
    }

    fn null_d(image: &RetinalImage) -> f64 {
        image
            .null_focus_error_d(5.5, 3.0)
            .expect("a null within ±3 D")
    }

    #[test]
    fn a_uniform_field_has_no_contrast_and_no_signal() {
        let flat = texture(0.0);
        let image = RetinalImage::new([&flat, &flat, &flat], PITCH_ARCMIN, PRIMARY_NM).unwrap();
        for e in [-1.0, 0.0, 0.5, 2.0] {
            let s = image.signal(e, 5.5);
            assert!(s.contrast < 1e-6 && s.colour == 0.0, "{e}: {s:?}");
        }
    }

    #[test]
    fn a_sharp_image_has_its_null_between_blue_and_red_focus_and_the_rigs_slope() {
        // The eye's LCA (Eq. 2, relative to 580 nm): the blue primary focuses 0.899 D in
        // front, green 0.274 D in front, red 0.170 D behind (relative to the 530 nm the
        // stimuli assume: blue 0.625 D in front, red 0.444 D behind). The short and long
        // images are equally sharp between blue's and red's focus.
        let image = sharp();
        let null = null_d(&image);
        assert!((0.3..0.6).contains(&null), "null at {null:+.3} D");
        // The colour signal rises through the null, and the estimator (calibrated on the
        // ideal 1/f spectrum) reads this texture's signal as about the true error.
        let estimator = FocusEstimator::new(PRIMARY_NM, 5.5);
        assert!(
            (estimator.null_d() - null).abs() < 0.05,
            "{}",
            estimator.null_d()
        );
        for error in [-0.8, -0.4, -0.1, 0.1, 0.4, 0.8] {
            let read = estimator.error_d(image.signal(null + error, 5.5).colour, 5.5);
            assert!(
                (read - error).abs() < 0.25 * error.abs() + 0.03,
                "{error}: {read}"
            );
        }
        // Saturated beyond about 1 D (a look gives the sign and part of the way); another
        // pupil reads the same blur.
        for error in [-2.5f64, 2.5] {
            let far = estimator.error_d(image.signal(null + error, 5.5).colour, 5.5);
            assert!(
                far * error.signum() > 0.3 && far.abs() < 1.5,
                "{error}: {far}"
            );
        }
        for pupil_mm in [4.0, 7.0] {
            let read = estimator.error_d(image.signal(null + 0.4, pupil_mm).colour, pupil_mm);
            assert!((read - 0.4).abs() < 0.12, "{pupil_mm} mm: {read}");
        }
    }

    #[test]
    fn blur_the_same_in_every_primary_leaves_the_null_where_it_was() {
        let sharp_null = null_d(&sharp());
        for delta in [-1.0, 1.0] {
            let null = null_d(&rendered(delta, false, 1.0, 1));
            assert!(
                (null - sharp_null).abs() < 0.1,
                "{delta}: {null} vs {sharp_null}"
            );
        }
    }

    #[test]
    fn chromatic_blur_moves_the_null_with_its_sign_reversed_lca_against_it() {
        let sharp_null = null_d(&sharp());
        // An eye nulling the signal accommodates by the shift of the null (focus error
        // is demand − accommodation: a lower null means more accommodation).
        let response = |image: &RetinalImage| sharp_null - null_d(image);
        let near = response(&rendered(1.0, true, 1.0, 1));
        let far = response(&rendered(-1.0, true, 1.0, 1));
        assert!(near > 0.5, "+1 D: {near:+.3}");
        assert!(far < -0.5, "−1 D: {far:+.3}");
        let reversed = response(&rendered(1.0, true, -1.0, 1));
        assert!(reversed < -0.3, "reversed +1 D: {reversed:+.3}");
        // Coarse simulated pixels (16 × 1.1 arcmin) carry less of it.
        let coarse = response(&rendered(1.0, true, 1.0, 16));
        assert!(
            coarse < 0.6 * near && coarse > -0.1,
            "coarse {coarse:+.3} vs {near:+.3}"
        );
    }

    /// 3 s on the screen at 1.5 D showing `before`, then 3 s of `after` at `after_d`.
    fn step(before: &Arc<RetinalImage>, after: &Arc<RetinalImage>, after_d: f64) -> Vec<f64> {
        let mut s = SimSubject::new(params(), Appearance::nominal(1), 7);
        let sight = |screen_demand_d, image: &Arc<RetinalImage>| Sight::Image {
            screen_demand_d,
            image: image.clone(),
        };
        s.see(0.0, &sight(1.5, before));
        let mut a: Vec<f64> = (0..90)
            .map(|i| s.frame_at(i as f64 / 30.0, 30.0).accommodation_d)
            .collect();
        s.see(3.0, &sight(after_d, after));
        a.extend((90..180).map(|i| s.frame_at(i as f64 / 30.0, 30.0).accommodation_d));
        a
    }

    #[test]
    fn a_real_change_steps_with_gain_latency_and_time_constant() {
        let image = Arc::new(sharp());
        let a = step(&image, &image, 2.5);
        let before = a[89];
        // Settled by 3 s at the gain around tonic, relative to where the null puts focus.
        let null = null_d(&image);
        let expected = 0.75 + 0.8 * 0.99 * (1.5 - null - 0.75);
        assert!((before - expected).abs() < 0.1, "{before} vs {expected}");
        // Nothing within the latency, about 0.8 D of the 1 D step by the end.
        assert!((a[90 + 8] - before).abs() < 0.01);
        let change = a[179] - before;
        assert!((0.65..0.95).contains(&change), "{change}");
        // Halfway within 0.3 s + 1.5 τ.
        let half = a[90..]
            .iter()
            .position(|v| v - before > change / 2.0)
            .unwrap();
        assert!(half as f64 / 30.0 < 0.95, "half-way after {} frames", half);
    }

    #[test]
    fn only_the_retinal_image_drives_the_eye() {
        let fixation = Arc::new(sharp());
        let baseline = step(&fixation, &fixation, 1.5);
        let change = |a: &[f64]| a[179] - baseline[179];
        // Defocus Only: none.
        let conventional = change(&step(
            &fixation,
            &Arc::new(rendered(1.0, false, 1.0, 1)),
            1.5,
        ));
        assert!(conventional.abs() < 0.1, "defocus only {conventional:+.3}");
        // ChromaBlur: with the sign of the change.
        let chroma = change(&step(
            &fixation,
            &Arc::new(rendered(1.0, true, 1.0, 1)),
            1.5,
        ));
        assert!(chroma > 0.4, "chromablur {chroma:+.3}");
        // A uniform field: a real change of the lens does nothing, the eye drifts to tonic.
        let flat = Arc::new({
            let t = texture(0.0);
            RetinalImage::new([&t, &t, &t], PITCH_ARCMIN, PRIMARY_NM).unwrap()
        });
        let still = step(&flat, &flat, 1.5);
        let moved = step(&flat, &flat, 2.5);
        assert!((still[179] - moved[179]).abs() < 1e-9);
        assert!((still[179] - 0.75).abs() < (still[0] - 0.75).abs() + 1e-9);
    }
}

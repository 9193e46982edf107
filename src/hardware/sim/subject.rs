//! The simulated subject: an eye that accommodates to what the rig shows it.
//!
//! The subject sees only optical cues: the screen's distance through the lenses (the lens
//! power the rig set) and, for a rendered stimulus, the blur that image carries (its
//! method, simulated change and simulated pixel size, as the stimulus manifest describes
//! the image). It never sees the schedule. Numbers are from
//! `shared/reference/autorefractor.md` §6: gain about 0.8, latency 0.3–0.4 s, time constant
//! 0.2–0.35 s, microfluctuations of about 0.1 D RMS (a < 0.6 Hz and a 1–2.3 Hz component)
//! growing with effort, a pupil that constricts by about 0.4 mm/D, hippus, blinks and
//! fixational saccades.

use std::f64::consts::TAU;

use super::autorefractor::{Appearance, EyeState};
use super::eye_clip::{blink_closure, lid_margin_mm};
use crate::base::rng::SplitMix64;
use crate::hardware::rig::subject::SubjectParams;
use crate::optics::method::Method;

// ---- parameters (the rig file's [subject] table) --------------------------------------

// ---- what the subject sees ------------------------------------------------------------

/// The cue an image carries, as the stimulus manifest describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageCue {
    pub method: Method,
    /// Simulated change of distance rendered into the image (0 for the fixation image).
    pub delta_d: f64,
    /// Simulated pixel size in arcmin (the display's pitch for native pixels).
    pub pixel_arcmin: f64,
}

/// What is in front of the eye from `t_s` on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sight {
    /// The screen at `screen_demand_d` (through the lenses) showing an image with a cue.
    Image { screen_demand_d: f64, cue: ImageCue },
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

/// The simulated subject, stepped forward frame by frame.
pub struct SimSubject {
    params: SubjectParams,
    appearance: Appearance,
    rng: SplitMix64,
    /// Accommodation (D) and the time it refers to.
    accommodation_d: f64,
    t_s: f64,
    /// Steady-state target the response is heading to, and its time constant.
    target_d: f64,
    tau_s: f64,
    /// Target changes that the eye has seen but not yet responded to: (start, target, τ).
    pending: Vec<(f64, f64, f64)>,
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
            tau_s: params.tau_s.0,
            params,
            appearance,
            rng,
            accommodation_d: tonic,
            t_s: 0.0,
            target_d: tonic,
            pending: Vec::new(),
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

    /// The demand a sight drives accommodation toward, before the gain.
    pub fn effective_demand_d(&self, sight: &Sight) -> Option<f64> {
        match sight {
            Sight::Blank => None,
            Sight::Image {
                screen_demand_d,
                cue,
            } => {
                let p = &self.params;
                let weight = match cue.method {
                    Method::RealChange => 0.0,
                    Method::Conventional => p.cue_weight_conventional,
                    Method::Chromablur => p.cue_weight_chromablur,
                    Method::Reverse => p.cue_weight_reverse,
                };
                // Coarser simulated pixels carry less of the cue.
                let resolution = 1.0 / (1.0 + (cue.pixel_arcmin / p.cue_half_pixel_arcmin).powi(2));
                Some(screen_demand_d + weight * resolution * cue.delta_d)
            }
        }
    }

    /// Tells the subject what it sees from `t_s` on (call in time order).
    pub fn see(&mut self, t_s: f64, sight: &Sight) {
        let p = &self.params;
        let target = match self.effective_demand_d(sight) {
            Some(demand) => p.tonic_d + p.gain * (demand - p.tonic_d),
            None => p.tonic_d,
        };
        let latency = p.latency_s.0 + (p.latency_s.1 - p.latency_s.0) * self.rng.uniform();
        let tau = p.tau_s.0 + (p.tau_s.1 - p.tau_s.0) * self.rng.uniform();
        // An uninformative field releases accommodation slowly (open loop).
        let tau = if matches!(sight, Sight::Blank) {
            tau * 3.0
        } else {
            tau
        };
        self.pending.push((t_s + latency, target, tau));
    }

    /// Advances the eye to `t_s` (call with increasing times, e.g. every frame).
    pub fn frame_at(&mut self, t_s: f64, fps: f64) -> SubjectFrame {
        // Integrate the first-order response in small steps, switching target when a
        // pending change starts.
        const STEP_S: f64 = 0.002;
        while self.t_s < t_s {
            let step = STEP_S.min(t_s - self.t_s);
            let now = self.t_s + step;
            while let Some(&(start, target, tau)) = self.pending.first() {
                if start > now {
                    break;
                }
                self.target_d = target;
                self.tau_s = tau;
                self.pending.remove(0);
            }
            self.accommodation_d +=
                (self.target_d - self.accommodation_d) * (1.0 - (-step / self.tau_s).exp());
            self.t_s = now;
        }
        let p = self.params.clone();
        let effort = (self.accommodation_d - p.tonic_d).abs();
        let growth = 1.0 + p.microfluctuation_per_d * effort / p.microfluctuation_rms_d.max(1e-9);
        let fluctuation_d = (self.low_band.at(t_s) + self.high_band.at(t_s)) * growth;
        let accommodation_d = self.accommodation_d + fluctuation_d;
        let pupil_mm = (p.pupil_mm
            + p.pupil_mm_per_d * (self.accommodation_d - p.tonic_d)
            + self.hippus.at(t_s))
        .clamp(2.0, 8.0);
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

    pub(crate) fn params() -> SubjectParams {
        SubjectParams {
            refraction_d: -0.25,
            cylinder_d: 0.0,
            axis_deg: 0.0,
            tonic_d: 0.75,
            gain: 0.8,
            latency_s: (0.3, 0.4),
            tau_s: (0.2, 0.35),
            cue_weight_conventional: 0.0,
            cue_weight_chromablur: 0.85,
            cue_weight_reverse: -0.3,
            cue_half_pixel_arcmin: 10.0,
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

    fn step_response(method: Method, delta_d: f64) -> Vec<SubjectFrame> {
        let mut s = SimSubject::new(params(), Appearance::nominal(1), 7);
        let image = |screen_demand_d, method, delta_d| Sight::Image {
            screen_demand_d,
            cue: ImageCue {
                method,
                delta_d,
                pixel_arcmin: 1.1,
            },
        };
        s.see(0.0, &image(1.5, Method::RealChange, 0.0));
        let mut frames: Vec<SubjectFrame> =
            (0..90).map(|i| s.frame_at(i as f64 / 30.0, 30.0)).collect();
        match method {
            Method::RealChange => s.see(3.0, &image(1.5 + delta_d, method, 0.0)),
            _ => s.see(3.0, &image(1.5, method, delta_d)),
        }
        frames.extend((90..180).map(|i| s.frame_at(i as f64 / 30.0, 30.0)));
        frames
    }

    #[test]
    fn real_change_steps_with_gain_latency_and_time_constant() {
        let frames = step_response(Method::RealChange, 1.0);
        let before = frames[89].accommodation_d;
        assert!((before - (0.75 + 0.8 * 0.75)).abs() < 0.01, "{before}");
        // Nothing within the latency, 0.8 D of the 1 D step by the end.
        assert!((frames[90 + 8].accommodation_d - before).abs() < 1e-3);
        let end = frames[179].accommodation_d;
        assert!((end - before - 0.8).abs() < 0.02, "{}", end - before);
        // Pupil constricts with accommodation.
        assert!(frames[179].eye.pupil_mm < frames[89].eye.pupil_mm - 0.25);
        // Refraction falls as accommodation rises.
        assert!((frames[179].eye.refraction_d() - (-0.25 - end)).abs() < 1e-9);
    }

    #[test]
    fn chromablur_drives_accommodation_and_defocus_only_does_not() {
        let real = step_response(Method::RealChange, 1.0);
        let chroma = step_response(Method::Chromablur, 1.0);
        let conventional = step_response(Method::Conventional, 1.0);
        let change = |f: &[SubjectFrame]| f[179].accommodation_d - f[89].accommodation_d;
        assert!(change(&chroma) > 0.6 * change(&real));
        assert!(change(&chroma) < change(&real));
        assert!(change(&conventional).abs() < 0.05);
    }
}

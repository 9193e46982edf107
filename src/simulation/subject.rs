//! The simulated subject: an eye that accommodates to the retinal image of what the rig
//! shows it.
//!
//! The subject sees only what the devices did: the screen's distance through the lenses
//! (the lens power the rig set) and the image on the screen, reduced to its spectrum per
//! primary (`retina`). It never reads the schedule, a method or a label. Every 10 ms it
//! senses, through its latency, the retinal image at the focus it had then and reads it
//! with its three cues (`observer`: blur by hill-climbing on its own microfluctuations,
//! S against L+M, L against M), infers the screen's demand as accommodation plus the error
//! they signal together, and heads for `tonic + gain·w·(demand − tonic)` with a
//! first-order time constant divided by `w` and by the look's evidence (1 when every cue
//! is fully reliable), where `w = c/(c + threshold)` weighs the image by its retinal
//! luminance contrast c: a uniform field (c = 0) or one blurred beyond use releases
//! accommodation toward the tonic level with `blank_tau_s`. Blur the same in every primary
//! (Defocus Only) gives no chromatic signal and a blur cue that peaks where the screen is
//! focused; ChromaBlur moves the chromatic cues, Reverse ChromaBlur moves them the wrong
//! way; how far each moves the eye comes from the optics and the cues' shares.
//!
//! Dynamics and noise are from `shared/reference/autorefractor.md` §6: gain about 0.8,
//! latency 0.3–0.4 s, time constant 0.2–0.35 s, microfluctuations of about 0.1 D RMS (a
//! < 0.6 Hz and a 1–2.3 Hz component) growing with effort, a pupil that constricts by
//! about 0.4 mm/D, hippus, blinks and fixational saccades.

use std::collections::VecDeque;
use std::f64::consts::TAU;
use std::sync::Arc;

use super::eye_clip::{blink_closure, lid_margin_mm};
use super::observer::Observer;
use super::retina::RetinalImage;
use crate::base::rng::SplitMix64;
use crate::hardware::rig::subject::SubjectParams;
use crate::hardware::sim::autorefractor::{Appearance, EyeState};

// ---- what the subject sees ------------------------------------------------------------

/// The pupil of a subject with `params` at accommodation `accommodation_d`, with
/// `hippus_mm` of pupillary unrest at that moment.
pub fn pupil_mm_at(params: &SubjectParams, accommodation_d: f64, hippus_mm: f64) -> f64 {
    (params.pupil_mm + params.pupil_mm_per_d * (accommodation_d - params.tonic_d) + hippus_mm)
        .clamp(2.0, 8.0)
}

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
    /// How it reads its retinal images (made for the display's primaries at the first image).
    observer: Option<Observer>,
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
            observer: None,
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
        pupil_mm_at(&self.params, accommodation_d, self.hippus.at(t_s))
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
        let primary_nm = image.primary_nm();
        let mut observer = match self.observer.take() {
            Some(o) if o.primary_nm() == primary_nm => o,
            _ => Observer::new(
                primary_nm,
                p.cues,
                p.microfluctuation_rms_d,
                p.contrast_threshold,
            ),
        };
        let reading = observer.read(image, screen_demand_d - accommodation_d, pupil_mm);
        self.observer = Some(observer);
        let demand_d = accommodation_d + reading.error_d;
        self.target_d = p.tonic_d + p.gain * reading.confidence * (demand_d - p.tonic_d);
        let speed = reading.confidence * reading.evidence;
        self.tau_now_s = (self.sensed.tau_s / speed.max(1e-9)).min(p.blank_tau_s);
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

//! Instruments the extractor has never seen: each seed draws one simulated open-field
//! autorefractor (capture format, scale, ring optics, OSD, field stop, borders, glints,
//! ghost ring, blur, noise, flicker, timebase jitter, compression) from ranges covering
//! what such instruments vary, and subjects are drawn apart from it, so an instrument can
//! be calibrated on one eye's trial-lens recording and tested on other eyes.
//!
//! The ranges cover `docs/extraction.md`'s list of what the detector must withstand:
//! pupils 2–8 mm at 30–100 px/mm anywhere in the frame; pupils that are not black (fundus
//! glow, an LED crescent); field stops, black borders, letterboxing and vignetting; rings
//! off the pupil's centre, elliptical, beaded or gapped, blurred by defocus, growing or
//! shrinking with refraction; a faint fixed-size ghost ring (centred on the ring or on the
//! pupil, from half the ring's size to beyond it); reticle, brackets, labels, readings and
//! time codes; 2–4 glints, one possibly at the centre; AGC flicker, noise, line jitter,
//! block compression; interlace combing; lids and lashes. A hard session
//! ([`SimInstrument::hard_subject`]) is noisier, blurrier, more compressed, with a dimmer
//! ring, a small pupil, long lashes and frequent lid droops over the ring and saccades.

use super::eye_clip::{ClipOptions, RefractionProgram};
use crate::base::rng::SplitMix64;
use crate::hardware::sim::autorefractor::{Appearance, Instrument};
use crate::hardware::sim::capture_effects::CaptureEffects;

/// One simulated instrument: what a subject's appearance inherits from it.
#[derive(Debug, Clone, PartialEq)]
pub struct SimInstrument {
    pub seed: u64,
    pub instrument: Instrument,
    /// The instrument's part of every subject's appearance (subject fields are redrawn).
    look: Appearance,
}

fn lerp(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

/// Refraction range of a trial-lens calibration, D.
const CALIBRATION_RANGE_D: (f64, f64) = (-5.0, 2.5);
/// Refraction range of a subject accommodating from −0.5 D by up to 2 D (with lag and
/// microfluctuations), D.
const SUBJECT_RANGE_D: (f64, f64) = (-2.8, -0.2);

impl SimInstrument {
    /// The instrument of `seed`.
    pub fn draw(seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed ^ 0xFA41_11E5);
        let r = &mut rng;
        let format = r.uniform();
        let (width, height, pixel_aspect) = if format < 0.45 {
            (640, 480, 1.0)
        } else if format < 0.8 {
            (
                720,
                480,
                if r.uniform() < 0.5 {
                    10.0 / 11.0
                } else {
                    8.0 / 9.0
                },
            )
        } else {
            (
                720,
                576,
                if r.uniform() < 0.5 {
                    12.0 / 11.0
                } else {
                    16.0 / 15.0
                },
            )
        };
        // Log-uniform 30–100 px/mm.
        let px_per_mm = 30.0 * (100.0f64 / 30.0).powf(r.uniform());
        let scale = px_per_mm / 35.0;
        let bordered = r.uniform() < 0.3;
        let letterbox = r.uniform() < 0.15;
        let capture = CaptureEffects {
            agc_flicker: if r.uniform() < 0.4 {
                lerp(r, 0.0, 0.06)
            } else {
                0.0
            },
            agc_offset: if r.uniform() < 0.3 {
                lerp(r, 0.0, 0.02)
            } else {
                0.0
            },
            line_shift_px: if r.uniform() < 0.4 {
                lerp(r, 0.0, 0.6)
            } else {
                0.0
            },
            black_left_px: if bordered {
                lerp(r, 4.0, 24.0) as usize
            } else {
                0
            },
            black_right_px: if bordered {
                lerp(r, 0.0, 16.0) as usize
            } else {
                0
            },
            black_top_px: if letterbox {
                lerp(r, 20.0, 50.0) as usize
            } else if bordered {
                lerp(r, 0.0, 6.0) as usize
            } else {
                0
            },
            black_bottom_px: if letterbox {
                lerp(r, 20.0, 50.0) as usize
            } else {
                0
            },
            compression_quality: (r.uniform() < 0.4).then(|| lerp(r, 35.0, 90.0) as u8),
        };
        let mut ring_mm = lerp(r, 1.6, 2.6);
        let mut slope_mm = lerp(r, 0.09, 0.16) * if r.uniform() < 0.5 { -1.0 } else { 1.0 };
        // The ring must fit inside a pupil the picture (inside borders and letterbox) can
        // hold, over the calibration, with the ring off the pupil's centre.
        let picture_w = (width - capture.black_left_px - capture.black_right_px) as f64;
        let picture_h = (height - capture.black_top_px - capture.black_bottom_px) as f64;
        let frame_mm = 0.7 * (picture_w * pixel_aspect).min(picture_h) / px_per_mm;
        let widest =
            |d0: f64, k: f64| (d0 + k * CALIBRATION_RANGE_D.0).max(d0 + k * CALIBRATION_RANGE_D.1);
        let room = frame_mm - 2.0;
        if widest(ring_mm, slope_mm) > room {
            let f = room / widest(ring_mm, slope_mm);
            ring_mm *= f;
            slope_mm *= f;
        }
        let instrument = Instrument {
            width,
            height,
            pixel_aspect,
            px_per_mm,
            ring_intercept_px: ring_mm * px_per_mm,
            ring_slope_px_per_d: slope_mm * px_per_mm,
        };
        let has_ghost = r.uniform() < 0.5;
        let beaded = r.uniform() < 0.3;
        let look = Appearance {
            // The instrument's; `subject` draws the eye's fields over these.
            ring_sigma_px: lerp(r, 0.8, 2.4) * scale.sqrt(),
            ring_gaps: lerp(r, 0.0, 0.6),
            ghost_level: if has_ghost { lerp(r, 0.02, 0.07) } else { 0.0 },
            // From half the ring's size to beyond it: some instruments' ghost meets the
            // ring at some refraction.
            ghost_diameter_px: lerp(r, 0.45, 1.15) * ring_mm * px_per_mm,
            ghost_on_pupil: r.uniform() < 0.5,
            glints: lerp(r, 2.0, 5.0) as usize,
            glint_radius_px: lerp(r, 1.5, 5.0) * scale.sqrt(),
            glint_near_centre: r.uniform() < 0.6,
            vignetting: lerp(r, 0.0, 0.6),
            field_stop: r.uniform() < 0.4,
            blur_px: lerp(r, 0.2, 1.5),
            noise: lerp(r, 0.004, 0.03),
            line_jitter: lerp(r, 0.0, 0.02),
            overlay: r.uniform() < 0.9,
            osd_level: lerp(r, 0.75, 1.0),
            ring_beads: if beaded {
                lerp(r, 8.0, 25.0) as usize
            } else {
                0
            },
            bead_depth: if beaded { lerp(r, 0.3, 0.8) } else { 0.0 },
            ring_defocus_sigma_px_per_d: lerp(r, 0.0, 0.25) * scale,
            ring_focus_d: lerp(r, -1.0, 1.0),
            capture,
            instrument_seed: seed,
            ..Appearance::nominal(seed)
        };
        SimInstrument {
            seed,
            instrument,
            look,
        }
    }

    /// The appearance of subject `subject_seed` on this instrument.
    pub fn subject(&self, subject_seed: u64) -> Appearance {
        let mut rng = SplitMix64::new(subject_seed ^ 0x5EB1_EC75);
        let r = &mut rng;
        let ppm = self.instrument.px_per_mm;
        let scale = ppm / 35.0;
        let (_, pupil_hi) = self.pupil_range_mm(SUBJECT_RANGE_D);
        // Where the eye sits: anywhere the largest pupil still fits inside the picture.
        let fx = &self.look.capture;
        let w_sq = (self.instrument.width - fx.black_left_px - fx.black_right_px) as f64
            * self.instrument.pixel_aspect;
        let h = (self.instrument.height - fx.black_top_px - fx.black_bottom_px) as f64;
        let reach_x = (0.5 * w_sq / ppm - 0.6 * pupil_hi).max(0.0);
        let reach_y = (0.5 * h / ppm - 0.6 * pupil_hi).max(0.0);
        // The iris stands at least 0.15 above the pupil's brightest (glow, crescent).
        let iris_level = lerp(r, 0.3, 0.8);
        let fundus_glow = lerp(r, 0.0, 0.1);
        let crescent = lerp(r, 0.0, 0.12);
        let pupil_top = (iris_level - 0.15 - fundus_glow - 0.5 * crescent).max(0.05);
        Appearance {
            iris_level,
            iris_texture: lerp(r, 0.05, 0.45),
            sclera_level: lerp(r, 0.55, 0.95),
            skin_level: lerp(r, 0.4, 0.95),
            pupil_level: lerp(r, 0.03, pupil_top.min(0.28)),
            crescent,
            crescent_angle_rad: lerp(r, 0.0, std::f64::consts::TAU),
            pupil_edge_px: lerp(r, 0.5, 3.0) * scale,
            ruff_depth: lerp(r, 0.0, 0.25),
            pupil_ellipticity: lerp(r, 0.0, 0.05),
            ring_level: lerp(r, 0.18, 0.8),
            ring_offset_x_mm: lerp(r, -0.35, 0.35),
            ring_offset_y_mm: lerp(r, -0.35, 0.35),
            iris_radius_mm: lerp(r, 5.6, 6.2),
            upper_lid_mm: lerp(r, 3.3, 5.8),
            lower_lid_mm: lerp(r, 4.8, 6.0),
            lashes: lerp(r, 0.0, 50.0) as usize,
            lash_length_mm: lerp(r, 1.2, 3.0),
            // Shifted from the picture's centre (borders move it).
            misalign_x_mm: lerp(r, -reach_x, reach_x)
                + 0.5
                    * (fx.black_left_px as f64 - fx.black_right_px as f64)
                    * self.instrument.pixel_aspect
                    / ppm,
            misalign_y_mm: lerp(r, -reach_y, reach_y)
                + 0.5 * (fx.black_top_px as f64 - fx.black_bottom_px as f64) / ppm,
            fundus_glow,
            seed: subject_seed,
            ..self.look.clone()
        }
    }

    /// Subject `subject_seed` in a hard session on this instrument: the video noisier
    /// (×1.8) and blurrier (2–2.8 px), compressed harder (quality 25–50, or lower than the
    /// instrument's own), the ring dimmer (0.55–0.85 of its level, as long as it stays
    /// plainly visible), longer and more lashes, and the lid lower at rest. The independent generator's hard sessions
    /// (docs/extraction.md) are the anchor: per-frame ring precision of a few hundredths
    /// of a dioptre.
    pub fn hard_subject(&self, subject_seed: u64) -> Appearance {
        let easy = self.subject(subject_seed);
        let mut rng = SplitMix64::new(subject_seed ^ 0x4A2D_5E55);
        let r = &mut rng;
        let quality = lerp(r, 25.0, 50.0) as u8;
        let (noise, blur_px) = (1.8 * easy.noise, lerp(r, 2.0, 2.8));
        // Dimmer, but plainly visible still: the blurred ridge's peak at least five times
        // the noise (a ring that is not is rightly not measured).
        let sigma = easy.ring_sigma_px;
        let visible = 5.0 * noise * (sigma * sigma + blur_px * blur_px).sqrt() / sigma;
        Appearance {
            noise,
            blur_px,
            ring_level: (easy.ring_level * lerp(r, 0.55, 0.85)).max(visible),
            lashes: lerp(r, 30.0, 80.0) as usize,
            lash_length_mm: lerp(r, 2.0, 3.5),
            upper_lid_mm: lerp(r, 3.0, 4.0),
            capture: CaptureEffects {
                compression_quality: Some(
                    easy.capture
                        .compression_quality
                        .map_or(quality, |q| q.saturating_sub(20).clamp(25, quality)),
                ),
                ..easy.capture.clone()
            },
            ..easy
        }
    }

    /// A hard session: small pupils, frequent lid droops and saccades.
    pub fn hard_subject_clip(&self, frames: usize, seed: u64) -> ClipOptions {
        let (lo, _) = self.pupil_range_mm(SUBJECT_RANGE_D);
        ClipOptions {
            pupil_range_mm: (lo, lo + 0.8),
            lid_droops_per_min: 12.0,
            saccades_per_min: 40.0,
            ..ClipOptions::accommodation(frames, seed)
        }
    }

    /// Pupil sizes (mm) that hold the ring with room to spare over `refraction_d` and fit
    /// in the frame.
    pub fn pupil_range_mm(&self, refraction_d: (f64, f64)) -> (f64, f64) {
        let i = &self.instrument;
        let ring_mm = |d: f64| i.ring_diameter_px(d) / i.px_per_mm;
        let widest = ring_mm(refraction_d.0).max(ring_mm(refraction_d.1));
        let fx = &self.look.capture;
        let w = (i.width - fx.black_left_px - fx.black_right_px) as f64 * i.pixel_aspect;
        let h = (i.height - fx.black_top_px - fx.black_bottom_px) as f64;
        let most = (0.72 * w.min(h) / i.px_per_mm).min(8.0);
        let least = (widest + 1.1).max(2.0).min(most - 0.3);
        (least, most.max(least + 0.3))
    }

    /// A trial-lens calibration recording of subject `seed`: 4–7 lenses over −5..+2.5 D,
    /// 0.7–2 s each, artificial pupils, with the odd blink and a saccade at lens changes.
    pub fn calibration_clip(&self, seed: u64) -> ClipOptions {
        let mut rng = SplitMix64::new(seed ^ 0xCA11_B8A7);
        let levels = 4 + (rng.uniform() * 4.0) as usize;
        let (lo, hi) = CALIBRATION_RANGE_D;
        let levels_d: Vec<f64> = (0..levels)
            .map(|k| lo + (hi - lo) * k as f64 / (levels - 1) as f64)
            .map(|d| (d * 4.0).round() / 4.0)
            .collect();
        let seconds_per_level = lerp(&mut rng, 0.7, 2.0);
        let frames = (levels as f64 * seconds_per_level * 30.0).round() as usize;
        ClipOptions {
            frames,
            fps: 30.0,
            seed,
            program: RefractionProgram::TrialLenses {
                levels_d,
                seconds_per_level,
            },
            blinks_per_min: 8.0,
            saccades_per_min: 6.0,
            lid_droops_per_min: 0.0,
            astigmatism: true,
            pupil_range_mm: self.pupil_range_mm(CALIBRATION_RANGE_D),
        }
    }

    /// An accommodating subject: blinks, saccades and lid droops.
    pub fn subject_clip(&self, frames: usize, seed: u64) -> ClipOptions {
        ClipOptions {
            pupil_range_mm: self.pupil_range_mm(SUBJECT_RANGE_D),
            ..ClipOptions::accommodation(frames, seed)
        }
    }

    /// One line: format, scale, ring, and what the picture has.
    pub fn describe(&self) -> String {
        let i = &self.instrument;
        let a = &self.look;
        let fx = &a.capture;
        let mut has = Vec::new();
        if a.field_stop {
            has.push("field stop".to_string());
        }
        if fx.black_left_px + fx.black_right_px > 0 {
            has.push("borders".into());
        }
        if fx.black_top_px > 12 && fx.black_bottom_px > 12 {
            has.push("letterbox".into());
        }
        if a.ghost_level > 0.0 {
            has.push(format!("ghost {:.0} px", a.ghost_diameter_px));
        }
        if a.ring_beads > 0 {
            has.push(format!("{} beads", a.ring_beads));
        }
        if a.glint_near_centre {
            has.push("central glint".into());
        }
        if fx.agc_flicker > 0.0 {
            has.push(format!("AGC {:.0} %", 100.0 * fx.agc_flicker));
        }
        if fx.line_shift_px > 0.0 {
            has.push(format!("line jitter {:.1} px", fx.line_shift_px));
        }
        if let Some(q) = fx.compression_quality {
            has.push(format!("compressed q{q}"));
        }
        if a.overlay {
            has.push("OSD".into());
        }
        format!(
            "{}×{} aspect {:.4}, {:.0} px/mm, ring {:.0} px {:+.1} px/D; {}",
            i.width,
            i.height,
            i.pixel_aspect,
            i.px_per_mm,
            i.ring_intercept_px,
            i.ring_slope_px_per_d,
            has.join(", ")
        )
    }
}

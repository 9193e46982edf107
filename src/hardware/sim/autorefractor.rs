//! The simulated autorefractor: renders the instrument's infrared view of the anterior eye
//! from an eye state, as the digitised video of a Grand Seiko WV-500 class instrument
//! looks (docs/extraction.md: the instruments and their video).
//!
//! A frame holds an IR-bright textured iris with a dark pupillary ruff, a pupil that is
//! dark but not black (with an LED crescent), the measurement-ring reflex inside the pupil
//! (not centred on it; elliptical with astigmatism; with gaps and a faint fixed-size
//! ghost), corneal glints, lids and lashes, the burned-in OSD (crosshair, brackets,
//! text), vignetting and an optional field stop, defocus blur, noise and line jitter, and
//! interlace combing when the eye moves between the two fields. Everything about the look
//! is drawn from a seed ([`Appearance`]), so an extractor tuned on some seeds can be
//! tested on others, and on wider ranges ([`Appearance::extended`]).
//!
//! Geometry is computed in square pixels; with a non-square pixel aspect (720×480 NTSC
//! captures are 10:11) pixel column `x` lies at `x · pixel_aspect` square pixels.
//!
//! Past 600 lines as one file: the appearance and the renderer that draws it are one
//! model of the picture (every field is read by one drawing step). The render cache is
//! `autorefractor/cache.rs`, the blur `autorefractor/blur.rs`; the instrument family's
//! randomiser, the OSD and the capture effects live beside it.

mod blur;
pub mod cache;

use blur::gaussian_blur;

use super::capture_effects::CaptureEffects;
use super::osd::{OsdLayout, draw_text};
use crate::base::rng::SplitMix64;
use crate::hardware::camera::GrayFrame;

/// The instrument: capture format and the true ring and pupil scales (what calibration
/// has to find).
#[derive(Debug, Clone, PartialEq)]
pub struct Instrument {
    pub width: usize,
    pub height: usize,
    /// Width of a pixel over its height (10/11 for 720×480 NTSC, 1 for 640×480).
    pub pixel_aspect: f64,
    /// Square pixels per mm at the eye.
    pub px_per_mm: f64,
    /// Ring diameter (square px) at zero refraction.
    pub ring_intercept_px: f64,
    /// Ring diameter change per dioptre of refraction (square px / D).
    pub ring_slope_px_per_d: f64,
}

impl Instrument {
    /// A 640×480 square-pixel capture at 38 px/mm, ring 62 px at 0 D, 5 px per D.
    pub fn vga() -> Self {
        Instrument {
            width: 640,
            height: 480,
            pixel_aspect: 1.0,
            px_per_mm: 38.0,
            ring_intercept_px: 62.0,
            ring_slope_px_per_d: 5.0,
        }
    }

    /// A 720×480 NTSC (Rec. 601) capture, 10:11 pixels, otherwise as [`Instrument::vga`].
    pub fn ntsc() -> Self {
        Instrument {
            width: 720,
            height: 480,
            pixel_aspect: 10.0 / 11.0,
            ..Self::vga()
        }
    }

    /// Ring diameter (square px) for a refraction in one meridian.
    pub fn ring_diameter_px(&self, refraction_d: f64) -> f64 {
        self.ring_intercept_px + self.ring_slope_px_per_d * refraction_d
    }
}

/// The eye at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyeState {
    pub pupil_mm: f64,
    /// Refraction, minus-cylinder form: sphere, cylinder (≤ 0), axis in degrees
    /// counter-clockwise from image right (0..180).
    pub sphere_d: f64,
    pub cylinder_d: f64,
    pub axis_deg: f64,
    /// Pupil position relative to the aligned position, mm (image right, image down).
    pub gaze_x_mm: f64,
    pub gaze_y_mm: f64,
    /// Upper lid: 0 open, 1 closed (touching the lower lid).
    pub lid_closure: f64,
    /// Movement of the eye between the two fields of the frame, mm (combing).
    pub field_shift_x_mm: f64,
    pub field_shift_y_mm: f64,
    /// How much further the upper lid is closed in the second field (a lid moving).
    pub field_lid_change: f64,
}

impl EyeState {
    /// An open, aligned, still eye with a 5 mm pupil and the given spherical refraction.
    pub fn steady(refraction_d: f64) -> Self {
        EyeState {
            pupil_mm: 5.0,
            sphere_d: refraction_d,
            cylinder_d: 0.0,
            axis_deg: 0.0,
            gaze_x_mm: 0.0,
            gaze_y_mm: 0.0,
            lid_closure: 0.0,
            field_shift_x_mm: 0.0,
            field_shift_y_mm: 0.0,
            field_lid_change: 0.0,
        }
    }

    /// Spherical equivalent M = sphere + cylinder / 2.
    pub fn refraction_d(&self) -> f64 {
        self.sphere_d + self.cylinder_d / 2.0
    }
}

/// How one simulated instrument and eye look; drawn from a seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Appearance {
    pub iris_level: f64,
    pub iris_texture: f64,
    pub sclera_level: f64,
    pub skin_level: f64,
    pub pupil_level: f64,
    /// Brightness added by the LED crescent on one side of the pupil.
    pub crescent: f64,
    pub crescent_angle_rad: f64,
    /// Width of the pupil's edge transition, px.
    pub pupil_edge_px: f64,
    pub ruff_depth: f64,
    pub pupil_ellipticity: f64,
    pub ring_level: f64,
    pub ring_sigma_px: f64,
    /// Depth of the angular modulation (gaps) of the ring, 0..1.
    pub ring_gaps: f64,
    pub ring_offset_x_mm: f64,
    pub ring_offset_y_mm: f64,
    pub ghost_level: f64,
    pub ghost_diameter_px: f64,
    /// The ghost ring is centred on the pupil rather than on the ring.
    pub ghost_on_pupil: bool,
    pub glints: usize,
    pub glint_radius_px: f64,
    pub iris_radius_mm: f64,
    pub upper_lid_mm: f64,
    pub lower_lid_mm: f64,
    pub lashes: usize,
    /// The longest lash, mm (lashes are 0.4 mm up to this).
    pub lash_length_mm: f64,
    pub misalign_x_mm: f64,
    pub misalign_y_mm: f64,
    pub vignetting: f64,
    pub field_stop: bool,
    pub blur_px: f64,
    pub noise: f64,
    pub line_jitter: f64,
    pub overlay: bool,
    /// Level of the OSD's light marks (0..1).
    pub osd_level: f64,
    /// Bright beads along the ring (0: none) and how deep the dark between them is (0..1).
    pub ring_beads: usize,
    pub bead_depth: f64,
    /// The ring blurs by this many px (standard deviation) per dioptre from `ring_focus_d`.
    pub ring_defocus_sigma_px_per_d: f64,
    pub ring_focus_d: f64,
    /// Fundus glow: light added at the pupil's centre, falling to nothing at its edge.
    pub fundus_glow: f64,
    /// One of the glints sits near the ring's centre (the alignment reflex).
    pub glint_near_centre: bool,
    /// What the video chain does after the camera.
    pub capture: CaptureEffects,
    /// Seed of what belongs to the instrument, not the eye: OSD layout, LED glints, the
    /// field stop. Subjects of one instrument share it.
    pub instrument_seed: u64,
    pub seed: u64,
}

fn lerp(rng: &mut SplitMix64, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.uniform()
}

impl Appearance {
    /// The range the extractor's tests and defaults were tuned on.
    pub fn nominal(seed: u64) -> Self {
        Self::draw(seed, false)
    }

    /// Wider ranges than [`Appearance::nominal`]: dimmer and thinner rings, more noise and
    /// blur, brighter pupils, lower iris contrast. For checking the extractor on video it
    /// was not tuned on.
    pub fn extended(seed: u64) -> Self {
        Self::draw(seed, true)
    }

    fn draw(seed: u64, wide: bool) -> Self {
        let mut rng = SplitMix64::new(seed ^ 0xA11C_E0F5);
        let r = &mut rng;
        let (w, n) = (wide, !wide);
        let pick = |r: &mut SplitMix64, nominal: (f64, f64), extended: (f64, f64)| {
            if n {
                lerp(r, nominal.0, nominal.1)
            } else {
                lerp(r, extended.0, extended.1)
            }
        };
        let iris_level = pick(r, (0.45, 0.7), (0.32, 0.8));
        Appearance {
            iris_level,
            iris_texture: pick(r, (0.1, 0.3), (0.05, 0.45)),
            sclera_level: pick(r, (0.7, 0.9), (0.55, 0.95)),
            skin_level: pick(r, (0.55, 0.85), (0.4, 0.95)),
            pupil_level: pick(r, (0.06, 0.18), (0.03, 0.26)),
            crescent: pick(r, (0.0, 0.06), (0.0, 0.1)),
            crescent_angle_rad: lerp(r, 0.0, std::f64::consts::TAU),
            pupil_edge_px: pick(r, (0.8, 2.0), (0.5, 3.5)),
            ruff_depth: pick(r, (0.0, 0.15), (0.0, 0.25)),
            pupil_ellipticity: pick(r, (0.0, 0.03), (0.0, 0.06)),
            ring_level: pick(r, (0.35, 0.7), (0.2, 0.8)),
            ring_sigma_px: pick(r, (1.2, 2.2), (0.8, 3.0)),
            ring_gaps: pick(r, (0.0, 0.4), (0.0, 0.7)),
            ring_offset_x_mm: pick(r, (-0.25, 0.25), (-0.4, 0.4)),
            ring_offset_y_mm: pick(r, (-0.25, 0.25), (-0.4, 0.4)),
            ghost_level: pick(r, (0.0, 0.06), (0.0, 0.12)),
            ghost_diameter_px: pick(r, (20.0, 40.0), (15.0, 45.0)),
            ghost_on_pupil: false,
            glints: (lerp(r, 1.0, if w { 6.0 } else { 4.0 })) as usize,
            glint_radius_px: pick(r, (2.0, 4.0), (1.5, 6.0)),
            iris_radius_mm: lerp(r, 5.6, 6.2),
            upper_lid_mm: pick(r, (4.0, 5.5), (3.3, 5.8)),
            lower_lid_mm: lerp(r, 4.8, 6.0),
            lashes: (lerp(r, 0.0, if w { 40.0 } else { 25.0 })) as usize,
            lash_length_mm: 2.0,
            misalign_x_mm: pick(r, (-0.8, 0.8), (-1.5, 1.5)),
            misalign_y_mm: pick(r, (-0.6, 0.6), (-1.2, 1.2)),
            vignetting: pick(r, (0.0, 0.4), (0.0, 0.6)),
            field_stop: r.uniform() < 0.3,
            blur_px: pick(r, (0.3, 1.0), (0.0, 1.8)),
            noise: pick(r, (0.005, 0.02), (0.003, 0.04)),
            line_jitter: pick(r, (0.0, 0.01), (0.0, 0.025)),
            overlay: r.uniform() < 0.8,
            osd_level: 0.97,
            ring_beads: 0,
            bead_depth: 0.0,
            ring_defocus_sigma_px_per_d: 0.0,
            ring_focus_d: 0.0,
            fundus_glow: 0.0,
            glint_near_centre: false,
            capture: CaptureEffects::none(),
            instrument_seed: seed,
            seed,
        }
    }
}

/// What a frame shows, in square pixels (for tests of the geometry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTruth {
    pub pupil_x_px: f64,
    pub pupil_y_px: f64,
    pub pupil_diameter_px: f64,
    pub ring_x_px: f64,
    pub ring_y_px: f64,
    /// Ring diameters along the axis meridian and perpendicular to it.
    pub ring_axis_diameter_px: f64,
    pub ring_cross_diameter_px: f64,
}

/// Renders frames for one instrument and eye appearance.
pub struct AutorefractorSim {
    pub instrument: Instrument,
    pub appearance: Appearance,
    /// Square-pixel width of the frame.
    width_sq: f64,
    /// Eye-centred iris and sclera texture, `tex_size`² square pixels.
    eye_texture: Vec<f32>,
    tex_size: usize,
    skin_texture: Vec<f32>,
    /// Per-pixel gain: vignetting and field stop.
    shading: Vec<f32>,
    /// OSD as a blend, per pixel: value = scene · keep + set (keep 0 under the OSD).
    overlay_keep: Vec<f32>,
    overlay_set: Vec<f32>,
    /// The OSD's layout (for the time code drawn per frame), when there is an OSD.
    osd: Option<OsdLayout>,
    /// Sensor noise, (2·width) × (2·height), standard deviation `appearance.noise`.
    noise_field: Vec<f32>,
    /// Glint offsets from the pupil centre (mm).
    glints_mm: Vec<(f64, f64)>,
    /// Lashes: (position along the lid as a fraction of the iris radius, length mm, slant).
    lashes: Vec<(f64, f64, f64)>,
    /// Ring brightness modulation: harmonics (cos, sin) of orders 1..=3.
    ring_harmonics: [(f64, f64); 3],
}

/// Smooth 2-D value noise on a grid of `cell` px (static textures).
fn value_noise(w: usize, h: usize, cell: f64, rng: &mut SplitMix64) -> Vec<f32> {
    let gw = (w as f64 / cell).ceil() as usize + 2;
    let gh = (h as f64 / cell).ceil() as usize + 2;
    let grid: Vec<f64> = (0..gw * gh).map(|_| rng.uniform() * 2.0 - 1.0).collect();
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        let gy = y as f64 / cell;
        let (iy, fy) = (gy as usize, gy.fract());
        let sy = fy * fy * (3.0 - 2.0 * fy);
        for x in 0..w {
            let gx = x as f64 / cell;
            let (ix, fx) = (gx as usize, gx.fract());
            let sx = fx * fx * (3.0 - 2.0 * fx);
            let g = |i: usize, j: usize| grid[(iy + j) * gw + ix + i];
            let top = g(0, 0) + (g(1, 0) - g(0, 0)) * sx;
            let bottom = g(0, 1) + (g(1, 1) - g(0, 1)) * sx;
            out[y * w + x] = (top + (bottom - top) * sy) as f32;
        }
    }
    out
}

/// Columns `x0..x1`, rows `y0..y1`.
type Window = (usize, usize, usize, usize);

impl AutorefractorSim {
    pub fn new(instrument: Instrument, appearance: Appearance) -> Self {
        let (w, h) = (instrument.width, instrument.height);
        let mut rng = SplitMix64::new(appearance.seed ^ 0x5EED_1A15);
        let ppm = instrument.px_per_mm;
        let width_sq = w as f64 * instrument.pixel_aspect;
        // Iris: radial fibres (angular noise stretched along the radius), a collarette,
        // crypts; sclera beyond the limbus.
        let iris_r = appearance.iris_radius_mm * ppm;
        let tex_size = (2.0 * iris_r).ceil() as usize + 8;
        let fibres_a = value_noise(720, 24, 6.0, &mut rng);
        let fibres_b = value_noise(360, 24, 4.0, &mut rng);
        let crypts = value_noise(tex_size, tex_size, 14.0, &mut rng);
        let sclera = value_noise(tex_size, tex_size, 40.0, &mut rng);
        let collarette_mm = lerp(&mut rng, 2.6, 3.6);
        let c = tex_size as f64 / 2.0;
        let mut eye_texture = vec![0.0f32; tex_size * tex_size];
        for ty in 0..tex_size {
            for tx in 0..tex_size {
                let (dx, dy) = (tx as f64 + 0.5 - c, ty as f64 + 0.5 - c);
                let r = (dx * dx + dy * dy).sqrt();
                let i = ty * tex_size + tx;
                let limbus = ((r - iris_r) / 3.0).clamp(-1.0, 1.0) * 0.5 + 0.5;
                let theta = dy.atan2(dx) + std::f64::consts::PI;
                let ring_row = ((r / iris_r) * 23.0).min(23.0) as usize;
                let fa =
                    fibres_a[ring_row * 720 + ((theta / std::f64::consts::TAU * 719.0) as usize)];
                let fb =
                    fibres_b[ring_row * 360 + ((theta / std::f64::consts::TAU * 359.0) as usize)];
                let collarette = (-((r / ppm - collarette_mm) / 0.25).powi(2)).exp();
                let iris = appearance.iris_level
                    * (1.0 + appearance.iris_texture * (0.7 * f64::from(fa) + 0.5 * f64::from(fb)))
                    * (1.0 - 0.25 * collarette)
                    * (1.0 + 0.35 * appearance.iris_texture * f64::from(crypts[i]))
                    * (1.0 - 0.25 * (r / iris_r).powi(4));
                let sclera_v = appearance.sclera_level * (1.0 + 0.05 * f64::from(sclera[i]));
                eye_texture[i] = (iris * (1.0 - limbus) + sclera_v * limbus) as f32;
            }
        }
        let skin = value_noise(w, h, 25.0, &mut rng);
        let skin_texture = skin
            .iter()
            .map(|v| (appearance.skin_level * (1.0 + 0.08 * f64::from(*v))) as f32)
            .collect();
        // What belongs to the instrument comes from its own seed.
        let mut irng = SplitMix64::new(appearance.instrument_seed ^ 0x1257_0F5D);
        let half_diag = (width_sq * width_sq + (h * h) as f64).sqrt() / 2.0;
        let stop_r = lerp(&mut irng, 0.8, 1.0) * half_diag;
        let mut shading = vec![1.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let dx = (x as f64 + 0.5) * instrument.pixel_aspect - width_sq / 2.0;
                let dy = y as f64 + 0.5 - h as f64 / 2.0;
                let r = (dx * dx + dy * dy).sqrt();
                let mut g = 1.0 - appearance.vignetting * (r / half_diag).powi(2);
                if appearance.field_stop {
                    g *= (((stop_r - r) / 2.0).clamp(-1.0, 1.0) * 0.5 + 0.5) * 0.97 + 0.03;
                }
                shading[y * w + x] = g as f32;
            }
        }
        let osd = appearance.overlay.then(|| OsdLayout::draw(w, h, &mut irng));
        let mut overlay = osd
            .as_ref()
            .map_or_else(|| vec![0u8; w * h], |o| o.static_marks(w, h));
        if let Some(o) = &osd {
            for (m, r) in overlay.iter_mut().zip(o.readings_marks(w, h, &mut rng)) {
                *m = (*m).max(r);
            }
        }
        // The LEDs are the instrument's; their reflections sit where its geometry puts them.
        let glints_mm = (0..appearance.glints)
            .map(|k| {
                let a = lerp(&mut irng, 0.0, std::f64::consts::TAU);
                let r = if k == 0 && appearance.glint_near_centre {
                    lerp(&mut irng, 0.0, 0.25)
                } else {
                    lerp(&mut irng, 0.3, 3.2)
                };
                (r * a.cos(), r * a.sin())
            })
            .collect();
        let lashes = (0..appearance.lashes)
            .map(|_| {
                (
                    lerp(&mut rng, -1.1, 1.1),
                    lerp(&mut rng, 0.4, appearance.lash_length_mm.max(0.4)),
                    lerp(&mut rng, -0.5, 0.5),
                )
            })
            .collect();
        let ring_harmonics = [0; 3].map(|_| {
            let a = lerp(&mut rng, 0.0, std::f64::consts::TAU);
            let amp = appearance.ring_gaps * lerp(&mut rng, 0.2, 0.6);
            (amp * a.cos(), amp * a.sin())
        });
        // Sum of four 16-bit uniforms: close to Gaussian, much cheaper than Box–Muller.
        let noise_field = (0..4 * w * h)
            .map(|_| {
                let bits = rng.next_u64();
                let sum: f64 = (0..4).map(|k| ((bits >> (16 * k)) & 0xFFFF) as f64).sum();
                ((sum / 65535.0 - 2.0) * 1.732 * appearance.noise) as f32
            })
            .collect();
        let overlay_keep = overlay
            .iter()
            .map(|o| if *o == 0 { 1.0 } else { 0.0 })
            .collect();
        let overlay_set = overlay
            .iter()
            .map(|o| match o {
                1 => appearance.osd_level as f32,
                2 => 0.03,
                _ => 0.0,
            })
            .collect();
        AutorefractorSim {
            instrument,
            appearance,
            width_sq,
            eye_texture,
            tex_size,
            skin_texture,
            shading,
            overlay_keep,
            overlay_set,
            osd,
            noise_field,
            glints_mm,
            lashes,
            ring_harmonics,
        }
    }

    fn pupil_centre_sq(&self, eye: &EyeState) -> (f64, f64) {
        let (a, ppm) = (&self.appearance, self.instrument.px_per_mm);
        (
            self.width_sq / 2.0 + (a.misalign_x_mm + eye.gaze_x_mm) * ppm,
            self.instrument.height as f64 / 2.0 + (a.misalign_y_mm + eye.gaze_y_mm) * ppm,
        )
    }

    /// The frame's geometry in square pixels (first field).
    pub fn truth(&self, eye: &EyeState) -> FrameTruth {
        let (px, py) = self.pupil_centre_sq(eye);
        let ppm = self.instrument.px_per_mm;
        let inst = &self.instrument;
        FrameTruth {
            pupil_x_px: px,
            pupil_y_px: py,
            pupil_diameter_px: eye.pupil_mm * ppm,
            ring_x_px: px + self.appearance.ring_offset_x_mm * ppm,
            ring_y_px: py + self.appearance.ring_offset_y_mm * ppm,
            ring_axis_diameter_px: inst.ring_diameter_px(eye.sphere_d),
            ring_cross_diameter_px: inst.ring_diameter_px(eye.sphere_d + eye.cylinder_d),
        }
    }

    /// Renders one 8-bit frame; `frame_index` numbers the frame (its noise, gain flicker and time code).
    pub fn render(&self, eye: &EyeState, frame_index: u64) -> GrayFrame {
        self.quantized(self.blurred(eye), frame_index)
    }

    /// Finishes a blurred frame into 8 bits.
    fn quantized(&self, mut blurred: Vec<f32>, frame_index: u64) -> GrayFrame {
        self.finish_frame(&mut blurred, frame_index);
        GrayFrame::from_unit_f32(self.instrument.width, self.instrument.height, &blurred)
    }

    /// The scene before glints, lashes, shading and blur, for rows `y0..y1` and columns
    /// `x0..x1` of `out` (a full frame).
    fn raster(&self, eye: &EyeState, out: &mut [f32], (x0, x1, y0, y1): Window) {
        let inst = &self.instrument;
        let a = &self.appearance;
        let (w, h) = (inst.width, inst.height);
        let ppm = inst.px_per_mm;
        let par = inst.pixel_aspect;
        let truth = self.truth(eye);
        let pupil_r = truth.pupil_diameter_px / 2.0;
        // Ring ellipse: semi-axes along the cylinder axis (u) and across it (v).
        let (ring_u, ring_v) = (
            (truth.ring_axis_diameter_px / 2.0).max(1.0),
            (truth.ring_cross_diameter_px / 2.0).max(1.0),
        );
        let axis = eye.axis_deg.to_radians();
        // Image y points down: an axis counter-clockwise on screen is (cos, −sin).
        let (ca, sa) = (axis.cos(), -axis.sin());
        let ring_sigma = a.ring_sigma_px
            + a.ring_defocus_sigma_px_per_d * (eye.refraction_d() - a.ring_focus_d).abs();
        let ghost_r = a.ghost_diameter_px / 2.0;
        let iris_r = a.iris_radius_mm * ppm;
        let (cr_c, cr_s) = (a.crescent_angle_rad.cos(), a.crescent_angle_rad.sin());
        let tex_c = self.tex_size as f64 / 2.0;
        // Axes r·√(1+e) and r/√(1+e): their mean is the pupil diameter.
        let stretch = (1.0 + a.pupil_ellipticity).sqrt();
        debug_assert_eq!(out.len(), w * h);
        let _ = h;
        for y in y0..y1 {
            let field = y % 2 == 1;
            let (sx, sy) = if field {
                (eye.field_shift_x_mm * ppm, eye.field_shift_y_mm * ppm)
            } else {
                (0.0, 0.0)
            };
            let (pcx, pcy) = (truth.pupil_x_px + sx, truth.pupil_y_px + sy);
            let (rcx, rcy) = (truth.ring_x_px + sx, truth.ring_y_px + sy);
            let yy = y as f64 + 0.5;
            let upper_open = pcy - a.upper_lid_mm * ppm;
            let lower = pcy + a.lower_lid_mm * ppm;
            let closure =
                (eye.lid_closure + if field { eye.field_lid_change } else { 0.0 }).clamp(0.0, 1.0);
            let upper_base = upper_open + (lower - upper_open) * closure;
            for x in x0..x1 {
                let xx = (x as f64 + 0.5) * par;
                let i = y * w + x;
                let (dx, dy) = (xx - pcx, yy - pcy);
                let across = (dx / iris_r).powi(2);
                let lid_top = upper_base + 0.35 * iris_r * across * (1.0 - closure);
                let lid_bottom = lower - 0.25 * iris_r * across;
                let skin = self.skin_texture[i];
                let value = if yy < lid_top || yy > lid_bottom {
                    // Lid margin shading: darker right at the margin.
                    let margin = (yy - lid_top).abs().min((yy - lid_bottom).abs());
                    f64::from(skin) * (1.0 - 0.25 * (-margin / 4.0).exp())
                } else {
                    let tx = (dx + tex_c) as isize;
                    let ty = (dy + tex_c) as isize;
                    let base = if tx >= 0
                        && ty >= 0
                        && (tx as usize) < self.tex_size
                        && (ty as usize) < self.tex_size
                    {
                        f64::from(self.eye_texture[ty as usize * self.tex_size + tx as usize])
                    } else {
                        a.sclera_level
                    };
                    let (pdx, pdy) = (dx / stretch, dy * stretch);
                    let d = (pdx * pdx + pdy * pdy).sqrt();
                    if d > pupil_r + 6.0 * a.pupil_edge_px + 6.0 {
                        base
                    } else {
                        let t = ((d - pupil_r) / a.pupil_edge_px).clamp(-0.5, 0.5) + 0.5;
                        let ruff = if d > pupil_r {
                            a.ruff_depth * (-((d - pupil_r) / 2.5).powi(2)).exp()
                        } else {
                            0.0
                        };
                        let outside = base * (1.0 - ruff);
                        let along = if d > 0.0 {
                            (dx * cr_c + dy * cr_s) / pupil_r
                        } else {
                            0.0
                        };
                        let mut inside = a.pupil_level * (1.0 + 0.1 * f64::from(skin - 0.7))
                            + a.crescent * along.max(0.0).powi(2)
                            + a.fundus_glow * (1.0 - (d / pupil_r).powi(2)).max(0.0);
                        let (rx, ry) = (xx - rcx, yy - rcy);
                        let (u, v) = (rx * ca + ry * sa, -rx * sa + ry * ca);
                        let rho = ((u / ring_u).powi(2) + (v / ring_v).powi(2)).sqrt();
                        let r = (rx * rx + ry * ry).sqrt();
                        if rho > 0.0 {
                            let dist = (rho - 1.0) * r / rho;
                            if dist.abs() < 4.0 * ring_sigma {
                                let (c1, s1) = (rx / r.max(1e-9), ry / r.max(1e-9));
                                let (c2, s2) = (c1 * c1 - s1 * s1, 2.0 * c1 * s1);
                                let (c3, s3) = (c2 * c1 - s2 * s1, s2 * c1 + c2 * s1);
                                let hm = &self.ring_harmonics;
                                let gaps = (1.0
                                    + hm[0].0 * c1
                                    + hm[0].1 * s1
                                    + hm[1].0 * c2
                                    + hm[1].1 * s2
                                    + hm[2].0 * c3
                                    + hm[2].1 * s3)
                                    .clamp(0.1, 1.5);
                                let beads = if a.ring_beads > 0 {
                                    // cos(N·θ) by the Chebyshev recurrence on cos θ.
                                    let (mut t0, mut t1) = (1.0, c1);
                                    for _ in 1..a.ring_beads {
                                        (t0, t1) = (t1, 2.0 * c1 * t1 - t0);
                                    }
                                    1.0 - a.bead_depth * 0.5 * (1.0 - t1)
                                } else {
                                    1.0
                                };
                                inside += a.ring_level
                                    * beads
                                    * gaps
                                    * (-dist * dist / (2.0 * ring_sigma * ring_sigma)).exp();
                            }
                            let ghost = if a.ghost_on_pupil {
                                (dx * dx + dy * dy).sqrt() - ghost_r
                            } else {
                                r - ghost_r
                            };
                            if ghost.abs() < 4.0 {
                                inside += a.ghost_level * (-ghost * ghost / 2.0).exp();
                            }
                        }
                        inside * (1.0 - t) + outside * t
                    }
                };
                out[i] = value as f32;
            }
        }
    }
    /// The pre-blur frame: the scene with glints, lashes and shading, in a window.
    fn pre_blur(&self, eye: &EyeState, out: &mut [f32], window: Window) {
        let truth = self.truth(eye);
        self.raster(eye, out, window);
        self.draw_glints(out, &truth, eye, window);
        self.draw_lashes(out, &truth, eye, window);
        let w = self.instrument.width;
        let (x0, x1, y0, y1) = window;
        for y in y0..y1 {
            for x in x0..x1 {
                out[y * w + x] *= self.shading[y * w + x];
            }
        }
    }

    fn blur_sigmas(&self) -> (f64, f64) {
        let a = &self.appearance;
        (a.blur_px / self.instrument.pixel_aspect, a.blur_px / 2.0)
    }

    /// Gain, overlay, time code, sensor noise and the capture chain, in place on the blurred
    /// frame; `frame` numbers the frame (its noise, flicker and time code). The noise is a
    /// window of a precomputed field twice the frame's size, at an offset drawn per frame,
    /// plus a line jitter per row: per-pixel statistics as fresh draws, at a fraction of
    /// the cost.
    fn finish_frame(&self, out: &mut [f32], frame: u64) {
        let a = &self.appearance;
        let (w, h) = (self.instrument.width, self.instrument.height);
        let mut rng = SplitMix64::new(frame ^ a.seed.rotate_left(17));
        let (ox, oy) = (
            (rng.next_u64() % w as u64) as usize,
            (rng.next_u64() % h as u64) as usize,
        );
        let (gain, offset) = a.capture.gain(&mut rng);
        for y in 0..h {
            let jitter = (a.line_jitter * (rng.uniform() * 2.0 - 1.0)) as f32;
            let row = y * w..(y + 1) * w;
            let start = (oy + y) * 2 * w + ox;
            let noise = &self.noise_field[start..start + w];
            let (keep, set) = (
                &self.overlay_keep[row.clone()],
                &self.overlay_set[row.clone()],
            );
            for (((v, n), k), s) in out[row].iter_mut().zip(noise).zip(keep).zip(set) {
                *v = (*v * gain + offset) * k + s + n + jitter;
            }
        }
        if let Some(text) = self.osd.as_ref().and_then(|o| o.timecode_text(frame)) {
            let layout = self.osd.as_ref().map_or(2, |o| o.scale);
            let at = self.osd.as_ref().map_or((0, 0), |o| o.timecode_at(w, h));
            let mut marks = vec![0u8; w * h];
            draw_text(&mut marks, w, h, at, layout, &text);
            for (v, m) in out.iter_mut().zip(&marks) {
                if *m == 1 {
                    *v = a.osd_level as f32;
                }
            }
        }
        a.capture.after_capture(out, w, h, &mut rng);
    }

    fn full_window(&self) -> Window {
        (0, self.instrument.width, 0, self.instrument.height)
    }

    /// Renders one frame as 0..1 intensities: every pixel, the reference path.
    pub fn render_unit(&self, eye: &EyeState, frame_index: u64) -> Vec<f32> {
        let mut out = self.blurred(eye);
        self.finish_frame(&mut out, frame_index);
        out
    }

    /// The frame before overlay and noise, every pixel drawn.
    fn blurred(&self, eye: &EyeState) -> Vec<f32> {
        let (w, h) = (self.instrument.width, self.instrument.height);
        let mut out = vec![0.0f32; w * h];
        self.pre_blur(eye, &mut out, self.full_window());
        let (sx, sy) = self.blur_sigmas();
        gaussian_blur(&mut out, w, h, sx, sy);
        out
    }

    fn draw_glints(&self, out: &mut [f32], truth: &FrameTruth, eye: &EyeState, window: Window) {
        let (w, h) = (self.instrument.width, self.instrument.height);
        let (ppm, par) = (self.instrument.px_per_mm, self.instrument.pixel_aspect);
        let r = self.appearance.glint_radius_px;
        for (gx, gy) in &self.glints_mm {
            // Corneal reflections move about half as far as the pupil when the eye turns.
            let cx = truth.pupil_x_px + (gx - 0.5 * eye.gaze_x_mm) * ppm;
            let cy = truth.pupil_y_px + (gy - 0.5 * eye.gaze_y_mm) * ppm;
            let reach = 3.0 * r;
            let (x0, x1) = (
                (((cx - reach) / par).max(0.0) as usize).max(window.0),
                ((((cx + reach) / par).max(0.0) as usize + 1).min(w)).min(window.1),
            );
            let (y0, y1) = (
                ((cy - reach).max(0.0) as usize).max(window.2),
                (((cy + reach).max(0.0) as usize + 1).min(h)).min(window.3),
            );
            for y in y0..y1 {
                for x in x0..x1 {
                    let (dx, dy) = ((x as f64 + 0.5) * par - cx, y as f64 + 0.5 - cy);
                    let g = (-(dx * dx + dy * dy) / (2.0 * r * r)).exp() * 1.6;
                    let v = &mut out[y * w + x];
                    *v = v.max(g.min(1.0) as f32);
                }
            }
        }
    }

    fn draw_lashes(&self, out: &mut [f32], truth: &FrameTruth, eye: &EyeState, window: Window) {
        let (w, h) = (self.instrument.width, self.instrument.height);
        let (ppm, par) = (self.instrument.px_per_mm, self.instrument.pixel_aspect);
        let a = &self.appearance;
        let iris_r = a.iris_radius_mm * ppm;
        let upper_open = truth.pupil_y_px - a.upper_lid_mm * ppm;
        let lower = truth.pupil_y_px + a.lower_lid_mm * ppm;
        let base = upper_open + (lower - upper_open) * eye.lid_closure.clamp(0.0, 1.0);
        for (along, length_mm, slant) in &self.lashes {
            let x_root = truth.pupil_x_px + along * iris_r;
            let y_root = base + 0.35 * iris_r * along * along * (1.0 - eye.lid_closure);
            let len = length_mm * ppm;
            let steps = (len * 2.0) as usize;
            for s in 0..steps {
                let t = s as f64 / 2.0;
                let (x, y) = (x_root + slant * t, y_root + t);
                let (xi, yi) = ((x / par) as isize, y as isize);
                let inside = |v: isize, lo: usize, hi: usize| v >= lo as isize && v < hi as isize;
                if inside(xi, window.0, window.1.min(w)) && inside(yi, window.2, window.3.min(h)) {
                    let v = &mut out[yi as usize * w + xi as usize];
                    *v *= 0.35;
                }
            }
        }
    }
}

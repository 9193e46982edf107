//! Scripted eye behaviour for simulated autorefractor clips: a refraction programme (trial
//! lenses for calibration, or accommodation steps with latency, lag and
//! microfluctuations), pupil size, blinks, saccades seen field by field, lid droops that
//! move between the fields, and astigmatism; and writing a clip as frames plus ground
//! truth.
//!
//! Numbers from the literature summarised in docs/extraction.md: blinks ~15/min lasting
//! 150–400 ms (Bentivoglio et al. 1997), accommodation latency ~0.35 s and τ ~0.3 s
//! (Campbell & Westheimer 1960), microfluctuations of a low-frequency (< 0.6 Hz) and a
//! 1–2.3 Hz component (Winn & Gilmartin 1992), near-reflex pupil constriction ~0.4 mm/D,
//! hippus ~0.1–0.3 mm; saccade durations from the main sequence (Bahill, Clark & Stark
//! 1975).

use std::path::Path;

use std::f64::consts::TAU;

use rayon::prelude::*;

use crate::base::rng::SplitMix64;
use crate::hardware::camera::FrameError;
use crate::hardware::camera::image_dir::TIMESTAMPS_FILE;
use crate::hardware::camera::recorder::{FrameCompression, encode_png};
use crate::hardware::sim::autorefractor::{Appearance, AutorefractorSim, EyeState};

/// What the refraction does over the clip.
#[derive(Debug, Clone, PartialEq)]
pub enum RefractionProgram {
    /// Calibration with trial lenses: each level held for `seconds_per_level`, with a new
    /// artificial-pupil size (3.5–7 mm) at each level.
    TrialLenses {
        levels_d: Vec<f64>,
        seconds_per_level: f64,
    },
    /// A subject accommodating to targets that change every 2.5–4 s, from `far_d` to up to
    /// 2 D nearer, with latency, first-order dynamics and microfluctuations.
    Accommodation { far_d: f64 },
}

/// How to script a clip.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipOptions {
    pub frames: usize,
    pub fps: f64,
    pub seed: u64,
    pub program: RefractionProgram,
    pub blinks_per_min: f64,
    pub saccades_per_min: f64,
    pub lid_droops_per_min: f64,
    /// Give the eye a constant astigmatism (−0.25 to −1 D, random axis).
    pub astigmatism: bool,
    /// Pupil sizes drawn: the artificial pupils of a trial-lens clip, the subject's resting
    /// pupil of an accommodation clip (it then constricts with accommodation), mm.
    pub pupil_range_mm: (f64, f64),
}

impl ClipOptions {
    /// A clip of an accommodating subject with blinks, saccades and lid droops.
    pub fn accommodation(frames: usize, seed: u64) -> Self {
        ClipOptions {
            frames,
            fps: 30.0,
            seed,
            program: RefractionProgram::Accommodation { far_d: -0.5 },
            blinks_per_min: 15.0,
            saccades_per_min: 20.0,
            lid_droops_per_min: 3.0,
            astigmatism: true,
            pupil_range_mm: (4.8, 6.4),
        }
    }

    /// A trial-lens calibration clip over −4..+2 D in 1 D steps (2 s each), no events.
    pub fn trial_lenses(seed: u64) -> Self {
        ClipOptions {
            frames: 7 * 60,
            fps: 30.0,
            seed,
            program: RefractionProgram::TrialLenses {
                levels_d: vec![-4.0, -3.0, -2.0, -1.0, 0.0, 1.0, 2.0],
                seconds_per_level: 2.0,
            },
            blinks_per_min: 0.0,
            saccades_per_min: 0.0,
            lid_droops_per_min: 0.0,
            astigmatism: false,
            pupil_range_mm: (3.5, 7.0),
        }
    }
}

/// One scripted frame and what is happening in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClipFrame {
    pub t_s: f64,
    pub eye: EyeState,
    /// The lid covers at least `BLINK_COVER` of the pupil's height in either field (the
    /// lid closing, closed or opening, or a droop that deep).
    pub blink: bool,
    /// The eye rotates during the frame (a saccade).
    pub saccade: bool,
    /// The share of the pupil's height the upper lid covers, the larger of the two fields.
    pub lid_cover: f64,
    /// Neither a blink nor a saccade, nor next to one.
    pub good: bool,
}

/// A lid covering this share of the pupil's height makes a frame a blink frame (lids
/// outside a blink cover at most a quarter of the pupil).
const BLINK_COVER: f64 = 0.3;

/// Where the upper lid's margin is (mm below the pupil centre; negative is above).
pub fn lid_margin_mm(a: &Appearance, closure: f64) -> f64 {
    -a.upper_lid_mm + (a.upper_lid_mm + a.lower_lid_mm) * closure
}

/// Lid closure at `phase` (0..1) of a blink: closes in 30 % of it, stays closed 20 %,
/// opens in 50 %.
pub fn blink_closure(phase: f64) -> f64 {
    if phase < 0.3 {
        phase / 0.3
    } else if phase < 0.5 {
        1.0
    } else {
        1.0 - (phase - 0.5) / 0.5
    }
}

/// The closure that puts the lid margin at `margin_mm` below the pupil centre.
fn closure_for_margin(a: &Appearance, margin_mm: f64) -> f64 {
    ((margin_mm + a.upper_lid_mm) / (a.upper_lid_mm + a.lower_lid_mm)).clamp(0.0, 1.0)
}

/// Scripts the eye over a clip.
pub fn script_clip(options: &ClipOptions, appearance: &Appearance) -> Vec<ClipFrame> {
    let mut rng = SplitMix64::new(options.seed ^ 0xC11F_5C41);
    let dt = 1.0 / options.fps;
    let n = options.frames;
    let (cyl, axis) = if options.astigmatism {
        (-0.25 - 0.75 * rng.uniform(), 180.0 * rng.uniform())
    } else {
        (0.0, 0.0)
    };
    // Refraction (spherical equivalent) and pupil per frame.
    let mut refraction = vec![0.0; n];
    let mut pupil = vec![5.0; n];
    match &options.program {
        RefractionProgram::TrialLenses {
            levels_d,
            seconds_per_level,
        } => {
            let per = (seconds_per_level * options.fps).round().max(1.0) as usize;
            let (lo, hi) = options.pupil_range_mm;
            let sizes: Vec<f64> = levels_d
                .iter()
                .map(|_| lo + (hi - lo) * rng.uniform())
                .collect();
            for i in 0..n {
                let level = (i / per).min(levels_d.len().saturating_sub(1));
                refraction[i] = levels_d.get(level).copied().unwrap_or(0.0);
                pupil[i] = sizes.get(level).copied().unwrap_or(5.0);
            }
        }
        RefractionProgram::Accommodation { far_d } => {
            let (lo, hi) = options.pupil_range_mm;
            let base_pupil = lo + (hi - lo) * rng.uniform();
            let (lf_phase, hf_phase) = (rng.uniform() * TAU, rng.uniform() * TAU);
            let (lf_hz, hf_hz) = (0.2 + 0.3 * rng.uniform(), 1.2 + 0.9 * rng.uniform());
            let mut next_change = 0.5;
            let mut pending: Vec<(f64, f64)> = Vec::new(); // (time the eye starts, demand)
            let mut response: f64 = 0.0;
            let mut demand = 0.0;
            for i in 0..n {
                let t = i as f64 * dt;
                if t >= next_change {
                    let target = [0.0, 0.6, 1.0, 1.4, 2.0][(rng.uniform() * 5.0) as usize % 5];
                    pending.push((t + 0.3 + 0.1 * rng.uniform(), target));
                    next_change = t + 2.5 + 1.5 * rng.uniform();
                }
                while let Some(&(start, d)) = pending.first() {
                    if start <= t {
                        demand = d;
                        pending.remove(0);
                    } else {
                        break;
                    }
                }
                let tau = 0.3;
                response += (0.85 * demand - response) * (1.0 - (-dt / tau).exp());
                let fluct = 0.06 * (TAU * lf_hz * t + lf_phase).sin()
                    + 0.03 * (TAU * hf_hz * t + hf_phase).sin()
                    + 0.01 * rng.normal();
                refraction[i] = far_d - response + fluct;
                pupil[i] =
                    (base_pupil - 0.4 * response + 0.12 * (TAU * 0.25 * t).sin()).max(lo.min(3.2));
            }
        }
    }
    let mut frames: Vec<ClipFrame> = (0..n)
        .map(|i| ClipFrame {
            t_s: i as f64 * dt,
            eye: EyeState {
                pupil_mm: pupil[i],
                sphere_d: refraction[i] - cyl / 2.0,
                cylinder_d: cyl,
                axis_deg: axis,
                ..EyeState::steady(0.0)
            },
            blink: false,
            saccade: false,
            lid_cover: 0.0,
            good: true,
        })
        .collect();
    script_saccades(&mut frames, options, &mut rng);
    script_lids(&mut frames, options, appearance, &mut rng);
    let events: Vec<bool> = frames.iter().map(|f| f.blink || f.saccade).collect();
    for (i, f) in frames.iter_mut().enumerate() {
        let (lo, hi) = (i.saturating_sub(1), (i + 2).min(n));
        f.good = !events[lo..hi].iter().any(|e| *e);
    }
    frames
}

/// Saccades: onsets at the options' rate, amplitudes log-uniform from 0.1 to 1.2 mm of
/// pupil travel (0.5–6°; smaller fixational movements shift the picture by under a
/// tenth of a millimetre), lasting as the main sequence says (21 ms + 2.2 ms per degree),
/// with a smooth velocity profile. Each field is exposed over the half frame before it
/// is read out (the second half a frame after the first) and drawn where the eye was in
/// the middle of its exposure; a frame is a saccade frame when the eye moves during
/// either field's exposure.
fn script_saccades(frames: &mut [ClipFrame], options: &ClipOptions, rng: &mut SplitMix64) {
    const MM_PER_DEG: f64 = 0.21;
    let dt = 1.0 / options.fps;
    let n = frames.len();
    /// (start s, duration s, from, to): gaze in mm.
    type Saccade = (f64, f64, (f64, f64), (f64, f64));
    let mut saccades: Vec<Saccade> = Vec::new();
    let (mut gx, mut gy) = (0.0f64, 0.0f64);
    let mut free_from = 0.0;
    for i in 0..n {
        let t = i as f64 * dt;
        if t < free_from || rng.uniform() >= options.saccades_per_min / 60.0 * dt {
            continue;
        }
        let amplitude_mm = 0.1 * (1.2f64 / 0.1).powf(rng.uniform());
        let (tx, ty) = (0..20)
            .map(|_| rng.uniform() * TAU)
            .map(|a| (gx + amplitude_mm * a.cos(), gy + amplitude_mm * a.sin()))
            .find(|(x, y)| x.abs() <= 1.0 && y.abs() <= 0.6)
            // Near the edge of the range: the same amplitude towards the middle (or, from
            // the middle, sideways).
            .unwrap_or_else(|| {
                let d = gx.hypot(gy);
                if d < 1e-9 {
                    (amplitude_mm.min(1.0), 0.0)
                } else {
                    (gx - amplitude_mm * gx / d, gy - amplitude_mm * gy / d)
                }
            });
        let start = t + rng.uniform() * dt;
        let duration = 0.021 + 0.0022 * (tx - gx).hypot(ty - gy) / MM_PER_DEG;
        saccades.push((start, duration, (gx, gy), (tx, ty)));
        (gx, gy) = (tx, ty);
        free_from = start + duration + 0.15;
    }
    let at = |t: f64| {
        let mut position = (0.0, 0.0);
        for &(start, duration, from, to) in &saccades {
            if t < start {
                break;
            }
            let u = ((t - start) / duration).min(1.0);
            let s = 0.5 * (1.0 - (std::f64::consts::PI * u).cos());
            position = (from.0 + (to.0 - from.0) * s, from.1 + (to.1 - from.1) * s);
        }
        position
    };
    for (i, f) in frames.iter_mut().enumerate() {
        let t = i as f64 * dt;
        // Each field integrates the light of the half frame before its read-out; it is
        // drawn where the eye was in the middle of that.
        let (a, b) = (at(t - 0.25 * dt), at(t + 0.25 * dt));
        f.eye.gaze_x_mm = a.0;
        f.eye.gaze_y_mm = a.1;
        f.eye.field_shift_x_mm = b.0 - a.0;
        f.eye.field_shift_y_mm = b.1 - a.1;
        f.saccade = saccades.iter().any(|&(start, duration, _, _)| {
            start < t + 0.5 * dt && start + duration > t - 0.5 * dt
        });
    }
}

/// Lid droops and blinks. A droop lowers the upper lid over 3 frames to cover a share of
/// the pupil's height (three in four droops 5–27 %, as lids do outside blinks; the rest
/// 32–50 %), holds it 0.6–1.5 s and raises it again; a blink closes the lid in 30 % of its
/// 150–400 ms and reopens it. The second field sees the lid half a frame later.
fn script_lids(
    frames: &mut [ClipFrame],
    options: &ClipOptions,
    appearance: &Appearance,
    rng: &mut SplitMix64,
) {
    let dt = 1.0 / options.fps;
    let n = frames.len();
    // The closure at every half frame: index 2i is frame i's first field, 2i+1 its second.
    let mut closure = vec![0.0f64; 2 * n + 1];
    let mut i = 0;
    while i < n {
        if rng.uniform() < options.lid_droops_per_min / 60.0 * dt {
            let len = ((0.6 + 0.9 * rng.uniform()) * options.fps) as usize;
            let cover = if rng.uniform() < 0.75 {
                0.05 + 0.22 * rng.uniform()
            } else {
                0.32 + 0.18 * rng.uniform()
            };
            let r = frames[i].eye.pupil_mm / 2.0;
            let target = closure_for_margin(appearance, -r + 2.0 * r * cover);
            for h in 0..(2 * len).min(2 * (n - i)) {
                let k = h as f64 / 2.0;
                let ramp = ((k + 1.0) / 3.0)
                    .min((len as f64 - k) / 3.0)
                    .clamp(0.0, 1.0);
                let c = &mut closure[2 * i + h];
                *c = c.max(target * ramp);
            }
            i += len;
            continue;
        }
        i += 1;
    }
    let mut i = 0;
    while i < n {
        if rng.uniform() < options.blinks_per_min / 60.0 * dt {
            let dur = 0.15 + 0.25 * rng.uniform();
            let len = (dur * options.fps).ceil() as usize;
            for h in 0..(2 * len).min(2 * (n - i)) {
                let c = &mut closure[2 * i + h];
                *c = c.max(blink_closure(h as f64 * 0.5 * dt / dur));
            }
            i += len + 1;
            continue;
        }
        i += 1;
    }
    for (i, f) in frames.iter_mut().enumerate() {
        let (a, b) = (closure[2 * i], closure[2 * i + 1]);
        f.eye.lid_closure = a;
        f.eye.field_lid_change = b - a;
        let r = f.eye.pupil_mm / 2.0;
        let cover = |c: f64| ((lid_margin_mm(appearance, c) + r) / (2.0 * r)).clamp(0.0, 1.0);
        f.lid_cover = cover(a).max(cover(b));
        f.blink = f.lid_cover >= BLINK_COVER;
    }
}

/// Header of the simulated clip's `truth.csv`. Its first columns are TRUTH.csv's, so it
/// can be given to `accom calibrate` directly.
const TRUTH_HEADER: &str = "frame,refraction_d,pupil_mm,t_s,sphere_d,cylinder_d,axis_deg,blink,saccade,lid_cover,good,lid_closure,gaze_x_mm,gaze_y_mm";

/// Renders and writes a clip: `frame_NNNNNN.png`, `timestamps.csv` and `truth.csv`.
/// `progress` is called with the count of frames written.
pub fn write_clip(
    dir: &Path,
    sim: &AutorefractorSim,
    clip: &[ClipFrame],
    progress: &(dyn Fn(usize) + Sync),
) -> Result<(), FrameError> {
    let write = |path: &Path, source| FrameError::Write {
        path: path.to_path_buf(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(|e| write(dir, e))?;
    let done = std::sync::atomic::AtomicUsize::new(0);
    clip.par_iter().enumerate().try_for_each(|(i, f)| {
        let image = sim.render(&f.eye, i as u64);
        let path = dir.join(format!("frame_{i:06}.png"));
        let png = encode_png(&image, FrameCompression::Fast)
            .map_err(|e| write(&path, std::io::Error::other(e.to_string())))?;
        std::fs::write(&path, png).map_err(|e| write(&path, e))?;
        progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
        Ok(())
    })?;
    let mut times = Vec::with_capacity(clip.len());
    let mut truth = Vec::with_capacity(clip.len());
    for (i, f) in clip.iter().enumerate() {
        times.push([i.to_string(), format!("{:.6}", f.t_s)]);
        let e = &f.eye;
        truth.push([
            i.to_string(),
            format!("{:.5}", e.refraction_d()),
            format!("{:.5}", e.pupil_mm),
            format!("{:.6}", f.t_s),
            format!("{:.5}", e.sphere_d),
            format!("{:.5}", e.cylinder_d),
            format!("{:.2}", e.axis_deg),
            u8::from(f.blink).to_string(),
            u8::from(f.saccade).to_string(),
            format!("{:.3}", f.lid_cover),
            u8::from(f.good).to_string(),
            format!("{:.4}", e.lid_closure),
            format!("{:.4}", e.gaze_x_mm),
            format!("{:.4}", e.gaze_y_mm),
        ]);
    }
    let times = crate::base::table::write_records(&["frame", "t_s"], times);
    let truth_header: Vec<&str> = TRUTH_HEADER.split(',').collect();
    let truth = crate::base::table::write_records(&truth_header, truth);
    let tpath = dir.join(TIMESTAMPS_FILE);
    std::fs::write(&tpath, times).map_err(|e| write(&tpath, e))?;
    let truth_path = dir.join("truth.csv");
    std::fs::write(&truth_path, truth).map_err(|e| write(&truth_path, e))?;
    Ok(())
}

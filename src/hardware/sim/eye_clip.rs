//! Scripted eye behaviour for simulated autorefractor clips: a refraction programme (trial
//! lenses for calibration, or accommodation steps with latency, lag and
//! microfluctuations), pupil size, blinks, saccades with interlace combing, lid droops and
//! astigmatism; and writing a clip as frames plus ground truth.
//!
//! Numbers from `../shared/reference/autorefractor.md` §6: blink rate ~15/min lasting
//! 150–400 ms, accommodation latency ~0.35 s and τ ~0.3 s, microfluctuations of a
//! low-frequency (< 0.6 Hz) and a 1–2.3 Hz component, near-reflex pupil constriction
//! ~0.4 mm/D, hippus ~0.1–0.3 mm.

use std::path::Path;

use std::f64::consts::TAU;

use rayon::prelude::*;

use super::autorefractor::{Appearance, AutorefractorSim, EyeState};
use crate::base::rng::SplitMix64;
use crate::hardware::camera::FrameError;
use crate::hardware::camera::image_dir::TIMESTAMPS_FILE;
use crate::hardware::camera::recorder::{FrameCompression, encode_png};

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
    /// The lid reaches into the pupil during a blink.
    pub blink: bool,
    /// The eye is moving (a saccade).
    pub saccade: bool,
    /// A lid droop reaches into the pupil.
    pub lid: bool,
    /// No blink, saccade or lid event within 5 frames.
    pub good: bool,
}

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
            let mut target = 0.0;
            let mut next_change = 0.5;
            let mut pending: Vec<(f64, f64)> = Vec::new(); // (time the eye starts, demand)
            let mut response: f64 = 0.0;
            let mut demand = 0.0;
            for i in 0..n {
                let t = i as f64 * dt;
                if t >= next_change {
                    target = [0.0, 0.6, 1.0, 1.4, 2.0][(rng.uniform() * 5.0) as usize % 5];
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
            let _ = target;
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
            lid: false,
            good: true,
        })
        .collect();
    // Saccades: the gaze moves to a new position over two frames (combing while moving).
    let (mut gx, mut gy) = (0.0f64, 0.0f64);
    let mut i = 0;
    while i < n {
        if rng.uniform() < options.saccades_per_min / 60.0 * dt {
            let (tx, ty) = loop {
                let (x, y) = (
                    (rng.uniform() * 2.0 - 1.0) * 1.0,
                    (rng.uniform() * 2.0 - 1.0) * 0.6,
                );
                if (x - gx).hypot(y - gy) > 0.25 {
                    break (x, y);
                }
            };
            for (k, f) in [0.35, 0.85].into_iter().enumerate() {
                if i + k < n {
                    let (x, y) = (gx + (tx - gx) * f, gy + (ty - gy) * f);
                    let fr = &mut frames[i + k];
                    fr.eye.gaze_x_mm = x;
                    fr.eye.gaze_y_mm = y;
                    // Half a frame of the movement between the fields.
                    fr.eye.field_shift_x_mm = (tx - gx) * 0.25;
                    fr.eye.field_shift_y_mm = (ty - gy) * 0.25;
                    fr.saccade = true;
                }
            }
            (gx, gy) = (tx, ty);
            i += 2;
            continue;
        }
        frames[i].eye.gaze_x_mm = gx;
        frames[i].eye.gaze_y_mm = gy;
        i += 1;
    }
    // Lid droops: the upper lid lowers to cover 25–55 % of the pupil for 0.6–1.5 s.
    let mut i = 0;
    while i < n {
        if rng.uniform() < options.lid_droops_per_min / 60.0 * dt {
            let len = ((0.6 + 0.9 * rng.uniform()) * options.fps) as usize;
            let cover = 0.25 + 0.3 * rng.uniform();
            for k in 0..len.min(n - i) {
                let f = &mut frames[i + k];
                let ramp = ((k as f64 + 1.0) / 3.0)
                    .min(((len - k) as f64) / 3.0)
                    .min(1.0);
                let r = f.eye.pupil_mm / 2.0;
                let margin = -r + 2.0 * r * cover;
                let target = closure_for_margin(appearance, margin);
                f.eye.lid_closure = f.eye.lid_closure.max(target * ramp);
                f.lid = lid_margin_mm(appearance, f.eye.lid_closure) > -r;
            }
            i += len;
            continue;
        }
        i += 1;
    }
    // Blinks.
    let mut i = 0;
    while i < n {
        if rng.uniform() < options.blinks_per_min / 60.0 * dt {
            let dur = 0.15 + 0.25 * rng.uniform();
            let len = (dur * options.fps).ceil() as usize;
            for k in 0..len.min(n - i) {
                let closure = blink_closure(k as f64 * dt / dur);
                let f = &mut frames[i + k];
                f.eye.lid_closure = f.eye.lid_closure.max(closure);
                f.blink = lid_margin_mm(appearance, f.eye.lid_closure) > -f.eye.pupil_mm / 2.0;
            }
            i += len + 1;
            continue;
        }
        i += 1;
    }
    let events: Vec<bool> = frames
        .iter()
        .map(|f| f.blink || f.saccade || f.lid)
        .collect();
    for (i, f) in frames.iter_mut().enumerate() {
        let (lo, hi) = (i.saturating_sub(5), (i + 6).min(n));
        f.good = !events[lo..hi].iter().any(|e| *e);
    }
    frames
}

/// Header of the simulated clip's `truth.csv`. Its first columns are TRUTH.csv's, so it
/// can be given to `accom calibrate` directly.
pub const TRUTH_HEADER: &str = "frame,refraction_d,pupil_mm,t_s,sphere_d,cylinder_d,axis_deg,blink,saccade,lid,good,lid_closure,gaze_x_mm,gaze_y_mm";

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
            u8::from(f.lid).to_string(),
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

//! Accuracy against ground truth (simulated clips): refraction and pupil errors on frames
//! kept, and the rejection rates of blink frames and of good frames.

use crate::extract::pipeline::FrameRecord;

/// The truth of one frame as the evaluation needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTruthRow {
    pub frame: usize,
    pub refraction_d: f64,
    pub pupil_mm: f64,
    /// The lid is closing, closed or opening.
    pub blink: bool,
    /// The eye is moving.
    pub saccade: bool,
    /// Neither a blink nor a saccade, nor next to one.
    pub good: bool,
}

/// What the evaluation found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Accuracy {
    pub frames: usize,
    pub kept: usize,
    pub refraction_rms_d: f64,
    /// Refraction error after removing the mean error (precision).
    pub refraction_sd_d: f64,
    pub pupil_rms_mm: f64,
    pub blink_frames: usize,
    pub blink_rejected_fraction: f64,
    pub good_frames: usize,
    pub good_rejected_fraction: f64,
    /// Kept frames that are blink frames (should be none).
    pub blink_kept: usize,
    pub saccade_frames: usize,
    /// Kept frames that are saccade frames (should be none).
    pub saccade_kept: usize,
}

/// Compares records with the truth, frame by frame.
pub fn evaluate(records: &[FrameRecord], truth: &[FrameTruthRow]) -> Accuracy {
    let mut acc = Accuracy {
        frames: truth.len(),
        ..Accuracy::default()
    };
    let (mut ref_err, mut pupil_err) = (Vec::new(), Vec::new());
    let (mut blink_rej, mut good_rej) = (0usize, 0usize);
    for t in truth {
        let Some(r) = records.get(t.frame).filter(|r| r.frame == t.frame) else {
            continue;
        };
        if t.blink {
            acc.blink_frames += 1;
            if r.valid() {
                acc.blink_kept += 1;
            } else {
                blink_rej += 1;
            }
        }
        if t.saccade {
            acc.saccade_frames += 1;
            acc.saccade_kept += usize::from(r.valid());
        }
        if t.good {
            acc.good_frames += 1;
            if !r.valid() {
                good_rej += 1;
            }
        }
        if r.valid() {
            acc.kept += 1;
            if let Some(m) = r.refraction.map(|x| x.m_d) {
                ref_err.push(m - t.refraction_d);
            }
            if let Some(p) = r.pupil_mm {
                pupil_err.push(p - t.pupil_mm);
            }
        }
    }
    let rms = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len().max(1) as f64).sqrt();
    acc.refraction_rms_d = rms(&ref_err);
    let mean = ref_err.iter().sum::<f64>() / ref_err.len().max(1) as f64;
    let centred: Vec<f64> = ref_err.iter().map(|e| e - mean).collect();
    acc.refraction_sd_d = rms(&centred);
    acc.pupil_rms_mm = rms(&pupil_err);
    acc.blink_rejected_fraction = blink_rej as f64 / acc.blink_frames.max(1) as f64;
    acc.good_rejected_fraction = good_rej as f64 / acc.good_frames.max(1) as f64;
    acc
}

/// The evaluation truth of a scripted (simulated) clip, frame by frame.
pub fn clip_truth(clip: &[crate::simulation::eye_clip::ClipFrame]) -> Vec<FrameTruthRow> {
    clip.iter()
        .enumerate()
        .map(|(i, f)| FrameTruthRow {
            frame: i,
            refraction_d: f.eye.refraction_d(),
            pupil_mm: f.eye.pupil_mm,
            blink: f.blink,
            saccade: f.saccade,
            good: f.good,
        })
        .collect()
}

/// TRUTH.csv rows (known refraction and pupil size) of a scripted clip, for calibration.
pub fn calibration_truth(
    clip: &[crate::simulation::eye_clip::ClipFrame],
) -> Vec<crate::extract::truth::TruthRow> {
    clip.iter()
        .enumerate()
        .map(|(i, f)| crate::extract::truth::TruthRow {
            frame: i,
            refraction_d: Some(f.eye.refraction_d()),
            pupil_mm: Some(f.eye.pupil_mm),
        })
        .collect()
}

/// One simulated instrument tried the way a lab would meet a new one: calibrated on its
/// own trial-lens recording, then used on other subjects.
#[derive(Debug)]
pub struct InstrumentTrial {
    pub instrument: crate::simulation::family::SimInstrument,
    pub calibrated: crate::extract::calibrate::Calibrated,
    /// One entry per subject's session, in order.
    pub sessions: Vec<SessionAccuracy>,
}

/// What kind of session a simulated subject gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionKind {
    /// The instrument's usual picture, an accommodating subject.
    Usual,
    /// Noisier, blurrier, more compressed, a dimmer ring, a small pupil, lids over the
    /// ring, lashes and frequent saccades ([`SimInstrument::hard_subject`]).
    ///
    /// [`SimInstrument::hard_subject`]: crate::simulation::family::SimInstrument::hard_subject
    Hard,
}

impl SessionKind {
    pub fn as_str(self) -> &'static str {
        match self {
            SessionKind::Usual => "usual",
            SessionKind::Hard => "hard",
        }
    }
}

/// One subject's session on a trial instrument.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SessionAccuracy {
    pub kind: SessionKind,
    pub accuracy: Accuracy,
}

/// A simulated clip as a lab would have it: frames with their times.
pub struct RenderedClip<'a> {
    /// `cal`, `subjectK` or `hardK`.
    pub name: String,
    pub sim: &'a crate::hardware::sim::AutorefractorSim,
    pub clip: &'a [crate::simulation::eye_clip::ClipFrame],
}

/// Draws instrument `seed` of the simulated family, calibrates it on its trial-lens
/// recording (as `accom calibrate` does) and extracts one `frames`-frame session per entry
/// of `sessions`, each another subject, with that calibration. `on_clip` sees every clip
/// (to write it).
pub fn trial_instrument(
    seed: u64,
    frames: usize,
    sessions: &[SessionKind],
    on_clip: &mut dyn FnMut(&RenderedClip),
) -> Result<InstrumentTrial, crate::extract::ExtractError> {
    use crate::hardware::sim::AutorefractorSim;
    use crate::simulation::eye_clip::script_clip;
    use crate::simulation::family::SimInstrument;
    let family = SimInstrument::draw(seed);
    let cal_eye = family.subject(seed * 1000 + 1);
    let cal_sim = AutorefractorSim::new(family.instrument.clone(), cal_eye.clone());
    let cal_options = family.calibration_clip(seed * 1000 + 2);
    let cal_clip = script_clip(&cal_options, &cal_eye);
    on_clip(&RenderedClip {
        name: "cal".into(),
        sim: &cal_sim,
        clip: &cal_clip,
    });
    let calibrated = crate::extract::calibrate::calibrate(
        &render(&cal_sim, &cal_clip),
        &calibration_truth(&cal_clip),
        None,
        Some(cal_options.fps),
    )?;
    let options =
        crate::extract::pipeline::ExtractOptions::calibrated(calibrated.fit.calibration.clone());
    let mut accuracies = Vec::new();
    for (k, kind) in sessions.iter().enumerate() {
        let subject_seed = seed * 1000 + 10 + k as u64;
        let (eye, clip_options) = match kind {
            SessionKind::Usual => (
                family.subject(subject_seed),
                family.subject_clip(frames, subject_seed),
            ),
            SessionKind::Hard => (
                family.hard_subject(subject_seed),
                family.hard_subject_clip(frames, subject_seed),
            ),
        };
        let sim = AutorefractorSim::new(family.instrument.clone(), eye.clone());
        let clip = script_clip(&clip_options, &eye);
        on_clip(&RenderedClip {
            name: format!("{}{k}", kind.as_str()),
            sim: &sim,
            clip: &clip,
        });
        let records = crate::extract::pipeline::extract_frames(&render(&sim, &clip), &options);
        accuracies.push(SessionAccuracy {
            kind: *kind,
            accuracy: evaluate(&records, &clip_truth(&clip)),
        });
    }
    Ok(InstrumentTrial {
        instrument: family,
        calibrated,
        sessions: accuracies,
    })
}

fn render(
    sim: &crate::hardware::sim::AutorefractorSim,
    clip: &[crate::simulation::eye_clip::ClipFrame],
) -> Vec<(f64, crate::hardware::camera::GrayFrame)> {
    use rayon::prelude::*;
    clip.par_iter()
        .enumerate()
        .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
        .collect()
}

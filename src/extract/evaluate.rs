//! Accuracy against ground truth (simulated clips): refraction and pupil errors on frames
//! kept, and the rejection rates of blink frames and of good frames.

use super::pipeline::FrameRecord;

/// The truth of one frame as the evaluation needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTruthRow {
    pub frame: usize,
    pub refraction_d: f64,
    pub pupil_mm: f64,
    /// The lid is closing, closed or opening.
    pub blink: bool,
    /// No blink, saccade, lid droop or combing within `guard` frames.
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
pub fn clip_truth(clip: &[crate::hardware::sim::eye_clip::ClipFrame]) -> Vec<FrameTruthRow> {
    clip.iter()
        .enumerate()
        .map(|(i, f)| FrameTruthRow {
            frame: i,
            refraction_d: f.eye.refraction_d(),
            pupil_mm: f.eye.pupil_mm,
            blink: f.blink,
            good: f.good,
        })
        .collect()
}

/// TRUTH.csv rows (known refraction and pupil size) of a scripted clip, for calibration.
pub fn calibration_truth(
    clip: &[crate::hardware::sim::eye_clip::ClipFrame],
) -> Vec<super::calibration::TruthRow> {
    clip.iter()
        .enumerate()
        .map(|(i, f)| super::calibration::TruthRow {
            frame: i,
            refraction_d: Some(f.eye.refraction_d()),
            pupil_mm: Some(f.eye.pupil_mm),
        })
        .collect()
}

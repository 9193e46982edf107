//! Temporal rules: what one frame cannot show. A pupil centre that jumps from the previous
//! frame (saccade), frames within a guard margin of a blink, and refraction or pupil size
//! far from the running median of the neighbouring valid frames.

use super::{Detail, Reason, Verdict};
use crate::base::robust::median;

/// Thresholds of the temporal rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityOptions {
    /// Frames within this time of a blink are rejected (`blink_margin`).
    pub blink_margin_s: f64,
    /// A pupil centre moving more than this since the previous frame is a saccade.
    pub saccade_mm: f64,
    /// Rejection threshold against the running median of refraction.
    pub outlier_d: f64,
    /// Rejection threshold against the running median of pupil diameter.
    pub outlier_mm: f64,
    /// Half-width of the running median window.
    pub median_half_window_s: f64,
}

impl Default for QualityOptions {
    fn default() -> Self {
        QualityOptions {
            blink_margin_s: 0.05,
            saccade_mm: 0.12,
            outlier_d: 0.5,
            outlier_mm: 0.4,
            median_half_window_s: 0.25,
        }
    }
}

/// One frame as the temporal rules see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TemporalInput {
    pub t_s: f64,
    pub verdict: Verdict,
    /// Pupil centre in mm (square pixels over the pupil scale), when a pupil was found.
    pub centre_mm: Option<(f64, f64)>,
    pub refraction_d: Option<f64>,
    pub pupil_mm: Option<f64>,
    /// The upper lid reaches into the pupil.
    pub lid_in_pupil: bool,
}

/// Applies the temporal rules to frames in time order; returns the final verdicts. A frame
/// keeps the first reason it was given.
pub fn apply(frames: &[TemporalInput], options: &QualityOptions) -> Vec<Verdict> {
    let mut verdicts: Vec<Verdict> = frames.iter().map(|f| f.verdict).collect();
    let frame_gap_s = {
        let mut dts: Vec<f64> = frames
            .windows(2)
            .map(|w| w[1].t_s - w[0].t_s)
            .filter(|d| *d > 0.0)
            .collect();
        if dts.is_empty() {
            1.0 / 30.0
        } else {
            crate::base::robust::high_median(&mut dts)
        }
    };
    // Saccades: a centre jump from the previous frame (consecutive frames only).
    for i in 1..frames.len() {
        let (a, b) = (&frames[i - 1], &frames[i]);
        if b.t_s - a.t_s > 1.5 * frame_gap_s {
            continue;
        }
        if let (Some(p), Some(q)) = (a.centre_mm, b.centre_mm)
            && (p.0 - q.0).hypot(p.1 - q.1) > options.saccade_mm
            && verdicts[i].reason == Reason::Ok
        {
            let mm = (p.0 - q.0).hypot(p.1 - q.1);
            verdicts[i] = Verdict::new(Reason::Saccade, Detail::CentreJump { mm });
        }
    }
    // A blink lasts as long as the lid reaches into the pupil: grow each run of blink
    // frames over the neighbouring frames where the lid still covers part of the pupil,
    // and over up to three where the ring cannot be measured (the lid closing and opening
    // before its margin shows); not further, or a clipped ring would pass for a blink.
    for i in 0..frames.len() {
        if verdicts[i].reason != Reason::Blink || verdicts[i].detail == Detail::BlinkSpread {
            continue;
        }
        for range in [
            Box::new((0..i).rev()) as Box<dyn Iterator<Item = usize>>,
            Box::new(i + 1..frames.len()),
        ] {
            for (step, j) in range.enumerate() {
                let lid = frames[j].lid_in_pupil || verdicts[j].reason == Reason::Lid;
                let unmeasurable =
                    step < 3 && matches!(verdicts[j].reason, Reason::PoorFit | Reason::NoRing);
                if verdicts[j].reason == Reason::Blink || !(lid || unmeasurable) {
                    break;
                }
                verdicts[j] = Verdict::new(Reason::Blink, Detail::BlinkSpread);
            }
        }
    }
    // Guard margins around blinks.
    let blink_times: Vec<f64> = frames
        .iter()
        .zip(&verdicts)
        .filter(|(_, v)| v.reason == Reason::Blink)
        .map(|(f, _)| f.t_s)
        .collect();
    if !blink_times.is_empty() {
        let mut k = 0;
        for (f, v) in frames.iter().zip(verdicts.iter_mut()) {
            while k + 1 < blink_times.len() && blink_times[k + 1] <= f.t_s {
                k += 1;
            }
            let near = [blink_times.get(k), blink_times.get(k + 1)]
                .into_iter()
                .flatten()
                .any(|t| (t - f.t_s).abs() <= options.blink_margin_s + 1e-9);
            if near && v.reason == Reason::Ok {
                *v = Verdict::new(Reason::BlinkMargin, Detail::NearBlink);
            }
        }
    }
    // Outliers against the running median of the still-valid neighbours.
    let valid: Vec<usize> = (0..frames.len())
        .filter(|i| verdicts[*i].reason == Reason::Ok)
        .collect();
    let mut outliers = Vec::new();
    let (mut lo, mut hi) = (0, 0);
    for &i in &valid {
        let t = frames[i].t_s;
        while frames[valid[lo]].t_s < t - options.median_half_window_s {
            lo += 1;
        }
        while hi + 1 < valid.len() && frames[valid[hi + 1]].t_s <= t + options.median_half_window_s
        {
            hi += 1;
        }
        let window = &valid[lo..=hi.max(lo)];
        if window.len() < 5 {
            continue;
        }
        // The frame's distance from the median of its window, when it is beyond `limit`.
        let check = |get: fn(&TemporalInput) -> Option<f64>, limit: f64| {
            let own = get(&frames[i])?;
            let mut values: Vec<f64> = window.iter().filter_map(|j| get(&frames[*j])).collect();
            if values.len() < 5 {
                return None;
            }
            let off = own - median(&mut values);
            (off.abs() > limit).then_some(off)
        };
        if let Some(d) = check(|f| f.refraction_d, options.outlier_d) {
            outliers.push((i, Detail::RefractionOutlier { d }));
        } else if let Some(mm) = check(|f| f.pupil_mm, options.outlier_mm) {
            outliers.push((i, Detail::PupilOutlier { mm }));
        }
    }
    for (i, detail) in outliers {
        verdicts[i] = Verdict::new(Reason::Outlier, detail);
    }
    verdicts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steady(n: usize) -> Vec<TemporalInput> {
        (0..n)
            .map(|i| TemporalInput {
                t_s: i as f64 / 30.0,
                verdict: Verdict::OK,
                centre_mm: Some((0.0, 0.0)),
                refraction_d: Some(-1.0),
                pupil_mm: Some(5.0),
                lid_in_pupil: false,
            })
            .collect()
    }

    #[test]
    fn blink_margins_cover_one_frame_each_side_at_30_hz() {
        let mut f = steady(40);
        for x in &mut f[15..20] {
            x.verdict = Verdict::new(Reason::Blink, Detail::None);
            x.centre_mm = None;
        }
        let r: Vec<Reason> = apply(&f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect();
        assert_eq!(r[13], Reason::Ok);
        for i in [14, 20] {
            assert_eq!(r[i], Reason::BlinkMargin, "frame {i}");
        }
        assert_eq!(r[21], Reason::Ok);
    }

    #[test]
    fn a_blink_extends_over_frames_where_the_lid_still_covers_the_pupil() {
        let mut f = steady(40);
        f[15].verdict = Verdict::new(Reason::Blink, Detail::None);
        for i in [13, 14, 16, 17, 18] {
            f[i].lid_in_pupil = true;
        }
        f[30].lid_in_pupil = true; // a lid droop far from any blink is no blink
        let r: Vec<Reason> = apply(&f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect();
        assert!(r[13..=18].iter().all(|x| *x == Reason::Blink), "{r:?}");
        assert_eq!(r[12], Reason::BlinkMargin);
        assert_eq!(r[19], Reason::BlinkMargin);
        assert_eq!(r[20], Reason::Ok);
        assert_eq!(r[30], Reason::Ok);
    }

    #[test]
    fn a_centre_jump_is_a_saccade_and_the_new_position_is_fine() {
        let mut f = steady(30);
        for x in f.iter_mut().skip(10) {
            x.centre_mm = Some((0.5, 0.0));
        }
        let r: Vec<Reason> = apply(&f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect();
        assert_eq!(r[10], Reason::Saccade);
        assert!(r[9].is_valid() && r[11].is_valid());
    }

    #[test]
    fn a_single_refraction_spike_is_an_outlier_but_a_step_is_not() {
        let mut f = steady(60);
        f[20].refraction_d = Some(0.2);
        for x in f.iter_mut().skip(40) {
            x.refraction_d = Some(-2.0);
        }
        let r: Vec<Reason> = apply(&f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect();
        assert_eq!(r[20], Reason::Outlier);
        assert!(
            r.iter().enumerate().all(|(i, r)| i == 20 || r.is_valid()),
            "{r:?}"
        );
    }
}

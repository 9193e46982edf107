//! Temporal rules: what one frame cannot show. The eye moving (a saccade): between the
//! frame's two fields, or between two frames (then both go), judged field by field on the
//! ring's centre against the local drift; a ring whose size
//! changes between the fields (a lens swapped during the frame); frames within a guard
//! margin of a blink; a cylinder far from the clip's (an eye's astigmatism hardly changes
//! within a session; a ring fit that took part of a lid's margin for the ring changes it
//! by a dioptre or more, and a run of such frames fools a running median); and refraction
//! or pupil size far from the running median of the neighbouring valid frames.
//!
//! Movement is judged against what the measurements can tell: a move must exceed four
//! standard errors of the two fits and a floor, after taking away the clip's median field
//! offset (a capture card may offset its fields by a fraction of a line). Which field is
//! exposed first is not assumed: between frames the nearest pair of fields counts (in a
//! movement the fields next to each other in time are the nearest).
//!
//! Past 600 lines with its tests: one job, the verdicts only a clip's sequence can give;
//! the rules share the frames' timeline and each one's test builds the same steady clip.

use super::{Detail, Reason, Verdict};
use crate::base::robust::median;

/// Thresholds of the temporal rules.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityOptions {
    /// Frames within this time of a blink are rejected (`blink_margin`).
    pub blink_margin_s: f64,
    /// A pupil centre moving more than this between frames is a saccade (when either
    /// frame has no ring to compare).
    pub saccade_mm: f64,
    /// The least move of the ring's centre, between fields or frames, that counts as the
    /// eye moving (a move must also exceed four standard errors).
    pub ring_saccade_mm: f64,
    /// The least change of the ring's size between a frame's fields that rejects it.
    pub field_change_d: f64,
    /// Rejection threshold against the running median of refraction.
    pub outlier_d: f64,
    /// Rejection threshold against the running median of pupil diameter.
    pub outlier_mm: f64,
    /// Half-width of the running median window.
    pub median_half_window_s: f64,
    /// The least distance of a frame's cylinder vector from the clip's median that
    /// rejects it, D (the limit grows to five standard deviations of the clip's scatter).
    pub cylinder_change_d: f64,
}

impl Default for QualityOptions {
    fn default() -> Self {
        QualityOptions {
            blink_margin_s: 0.05,
            saccade_mm: 0.12,
            ring_saccade_mm: 0.02,
            field_change_d: 0.3,
            outlier_d: 0.5,
            outlier_mm: 0.4,
            median_half_window_s: 0.25,
            cylinder_change_d: 1.0,
        }
    }
}

/// A measured position and its standard error (per axis), mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Position {
    pub xy_mm: (f64, f64),
    pub se_mm: f64,
}

impl Position {
    fn minus(&self, d: (f64, f64)) -> Position {
        Position {
            xy_mm: (self.xy_mm.0 - d.0, self.xy_mm.1 - d.1),
            se_mm: self.se_mm,
        }
    }

    /// How far apart two positions are, and the standard error of that.
    fn distance(&self, other: &Position) -> (f64, f64) {
        (
            distance(self.xy_mm, other.xy_mm),
            self.se_mm.hypot(other.se_mm),
        )
    }
}

/// The ring's centre in each field of a frame (the even rows', the odd rows'), each fitted
/// with the frame's ellipse shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldCentres {
    pub centres: [Position; 2],
    /// The whole frame's centre error with its shape free: what the fields' shared shape
    /// adds to their error when they are compared with another frame's (it cancels
    /// between a frame's own two fields).
    pub shape_se_mm: f64,
}

/// One frame as the temporal rules see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TemporalInput {
    pub t_s: f64,
    pub verdict: Verdict,
    /// The ring's centre, when the ring was measured.
    pub ring_centre: Option<Position>,
    /// The pupil's centre in mm, when a pupil was found.
    pub pupil_centre_mm: Option<(f64, f64)>,
    /// The ring's centre in each field, when both showed enough of it.
    pub fields: Option<FieldCentres>,
    /// The ring's change of size from the even rows' field to the odd rows', D, and its
    /// standard error.
    pub field_change_d: Option<(f64, f64)>,
    pub refraction_d: Option<f64>,
    /// The cylinder as a vector (see `Refraction::cylinder_vector_d`), D.
    pub cylinder_vector_d: Option<(f64, f64)>,
    pub pupil_mm: Option<f64>,
}

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

/// The frames in which the eye moved, with how far: between the frame's fields; between
/// the nearest fields of two frames (then both frames of the move); or, where a frame has
/// no field fits, between the ring centres, else the pupil centres. A slow drift (the head
/// settling, the eye drifting) is no saccade: moves are measured from the local drift, the
/// median move between neighbouring frames. Then rings that change size between the
/// fields.
fn saccades(
    frames: &[TemporalInput],
    options: &QualityOptions,
    frame_gap_s: f64,
    verdicts: &mut [Verdict],
) {
    let offsets: Vec<(f64, f64)> = frames
        .iter()
        .filter_map(|f| f.fields)
        .map(|f| {
            let [a, b] = f.centres;
            (b.xy_mm.0 - a.xy_mm.0, b.xy_mm.1 - a.xy_mm.1)
        })
        .collect();
    let typical = if offsets.is_empty() {
        (0.0, 0.0)
    } else {
        (
            median(&mut offsets.iter().map(|s| s.0).collect::<Vec<_>>()),
            median(&mut offsets.iter().map(|s| s.1).collect::<Vec<_>>()),
        )
    };
    // The move from each frame to the next (frame i's entry is the move from i − 1), and
    // the local drift: the median of the moves within five frames.
    let consecutive = |i: usize| frames[i].t_s - frames[i - 1].t_s <= 1.5 * frame_gap_s;
    let moves: Vec<Option<(f64, f64)>> = (0..frames.len())
        .map(|i| {
            (i > 0 && consecutive(i))
                .then(|| frames[i - 1].ring_centre.zip(frames[i].ring_centre))
                .flatten()
                .map(|(p, q)| (q.xy_mm.0 - p.xy_mm.0, q.xy_mm.1 - p.xy_mm.1))
        })
        .collect();
    let drift = |i: usize| {
        let near: Vec<(f64, f64)> = moves[i.saturating_sub(5)..(i + 6).min(moves.len())]
            .iter()
            .flatten()
            .copied()
            .collect();
        if near.len() < 3 {
            return (0.0, 0.0);
        }
        (
            median(&mut near.iter().map(|m| m.0).collect::<Vec<_>>()),
            median(&mut near.iter().map(|m| m.1).collect::<Vec<_>>()),
        )
    };
    let scaled = |d: (f64, f64), k: f64| (k * d.0, k * d.1);
    // Each field's centre on the even rows' footing.
    let fields = |f: &TemporalInput| {
        f.fields
            .map(|c| [c.centres[0], c.centres[1].minus(typical)])
    };
    // The same with the frame's shape error added, for comparing frames.
    let across_frames = |f: &TemporalInput| {
        f.fields.zip(fields(f)).map(|(c, [a, b])| {
            let widen = |p: Position| Position {
                se_mm: p.se_mm.hypot(c.shape_se_mm),
                ..p
            };
            [widen(a), widen(b)]
        })
    };
    let moved = |(mm, se): (f64, f64)| mm > options.ring_saccade_mm.max(4.0 * se);
    let mut moving: Vec<Option<Detail>> = vec![None; frames.len()];
    for (i, f) in frames.iter().enumerate() {
        // Half a frame of drift lies between the fields.
        if let Some([a, b]) = fields(f) {
            let d = a.distance(&b.minus(scaled(drift(i), 0.5)));
            if moved(d) {
                moving[i] = Some(Detail::FieldShift { mm: d.0 });
            }
        }
    }
    for i in 1..frames.len() {
        if !consecutive(i) {
            continue;
        }
        let (a, b) = (&frames[i - 1], &frames[i]);
        let drifted = drift(i);
        if let (Some(p), Some(q)) = (across_frames(a), across_frames(b)) {
            // The fields half a frame apart are the nearest pair once the drift between
            // them is allowed for (which is which depends on the field order).
            let nearest = [
                (0, 0, 1.0),
                (1, 1, 1.0),
                (1, 0, 0.5),
                (1, 0, 1.5),
                (0, 1, 0.5),
                (0, 1, 1.5),
            ]
            .iter()
            .map(|&(x, y, k)| p[x].distance(&q[y].minus(scaled(drifted, k))))
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .unwrap_or((0.0, 0.0));
            // The move happened between the two frames' exposures; which frame a
            // recording's clock gives it to depends on the field order, so both go.
            if moved(nearest) {
                for j in [i - 1, i] {
                    moving[j] = moving[j].or(Some(Detail::CentreJump { mm: nearest.0 }));
                }
            }
            continue;
        }
        let jump = match (a.ring_centre, b.ring_centre) {
            (Some(p), Some(q)) => Some(p.distance(&q.minus(drifted)))
                .filter(|d| moved(*d))
                .map(|d| d.0),
            _ => a
                .pupil_centre_mm
                .zip(b.pupil_centre_mm)
                .map(|(p, q)| distance(p, q))
                .filter(|mm| *mm > options.saccade_mm),
        };
        if let Some(mm) = jump {
            for j in [i - 1, i] {
                moving[j] = moving[j].or(Some(Detail::CentreJump { mm }));
            }
        }
    }
    for (v, m) in verdicts.iter_mut().zip(moving) {
        // A ring seen in two places by the two fields is imprecise as one ring: the eye
        // moving is the reason.
        let smeared = matches!(v.detail, Detail::RingImprecise { .. })
            && matches!(m, Some(Detail::FieldShift { .. }));
        if let Some(detail) = m
            && (v.reason == Reason::Ok || smeared)
        {
            *v = Verdict::new(Reason::Saccade, detail);
        }
    }
    let mut changes: Vec<f64> = frames
        .iter()
        .filter_map(|f| f.field_change_d.map(|c| c.0))
        .collect();
    let typical_change = median(&mut changes);
    for (f, v) in frames.iter().zip(verdicts.iter_mut()) {
        if let Some((change, se)) = f.field_change_d
            && v.reason == Reason::Ok
        {
            let d = change - typical_change;
            if d.abs() > options.field_change_d.max(4.0 * se) {
                *v = Verdict::new(Reason::Combing, Detail::FieldsDiffer { d });
            }
        }
    }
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
    saccades(frames, options, frame_gap_s, &mut verdicts);
    // A blink lasts as long as the lid hides the ring: grow each run of blink frames over
    // the neighbouring frames the lid made unmeasurable (`lid`), and over up to three where
    // the ring cannot be measured (the lid closing and opening before its margin shows);
    // not over a frame measured below a lid, and not further, or a clipped ring would pass
    // for a blink.
    for i in 0..frames.len() {
        if verdicts[i].reason != Reason::Blink || verdicts[i].detail == Detail::BlinkSpread {
            continue;
        }
        for range in [
            Box::new((0..i).rev()) as Box<dyn Iterator<Item = usize>>,
            Box::new(i + 1..frames.len()),
        ] {
            for (step, j) in range.enumerate() {
                let lid = verdicts[j].reason == Reason::Lid;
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
    cylinder_outliers(frames, options, &mut verdicts);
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

/// Valid frames whose cylinder vector is far from the median of the clip's valid frames:
/// further than `cylinder_change_d` and than five standard deviations of the clip's
/// scatter (from the median distance: for a round 2-D normal scatter it is 1.18 σ).
fn cylinder_outliers(frames: &[TemporalInput], options: &QualityOptions, verdicts: &mut [Verdict]) {
    let valid: Vec<(usize, (f64, f64))> = frames
        .iter()
        .enumerate()
        .filter(|(i, _)| verdicts[*i].reason == Reason::Ok)
        .filter_map(|(i, f)| Some((i, f.cylinder_vector_d?)))
        .collect();
    if valid.len() < 10 {
        return;
    }
    let centre = (
        median(&mut valid.iter().map(|(_, c)| c.0).collect::<Vec<_>>()),
        median(&mut valid.iter().map(|(_, c)| c.1).collect::<Vec<_>>()),
    );
    let distances: Vec<f64> = valid.iter().map(|(_, c)| distance(*c, centre)).collect();
    let sigma_d = median(&mut distances.clone()) / 1.1774;
    let limit_d = options.cylinder_change_d.max(5.0 * sigma_d);
    for ((i, _), d) in valid.into_iter().zip(distances) {
        if d > limit_d {
            verdicts[i] = Verdict::new(Reason::Outlier, Detail::CylinderOutlier { d, limit_d });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steady(n: usize) -> Vec<TemporalInput> {
        let still = Position {
            xy_mm: (0.0, 0.0),
            se_mm: 0.004,
        };
        (0..n)
            .map(|i| TemporalInput {
                t_s: i as f64 / 30.0,
                verdict: Verdict::OK,
                ring_centre: Some(Position {
                    xy_mm: (0.0, 0.0),
                    se_mm: 0.003,
                }),
                pupil_centre_mm: Some((0.1, 0.0)),
                fields: Some(FieldCentres {
                    centres: [still, still],
                    shape_se_mm: 0.003,
                }),
                field_change_d: Some((0.0, 0.02)),
                refraction_d: Some(-1.0),
                // An astigmatic eye's cylinder, measured with a little noise.
                cylinder_vector_d: Some((-0.8 + 0.03 * ((i * 7) % 5) as f64, 0.3)),
                pupil_mm: Some(5.0),
            })
            .collect()
    }

    #[test]
    fn a_run_of_frames_whose_cylinder_turned_is_rejected_and_only_those() {
        let mut f = steady(60);
        // Eight frames in a row whose ring fit took a lid's margin for part of the ring:
        // the cylinder turned by 90° (a run a running median would follow).
        for x in &mut f[30..38] {
            x.cylinder_vector_d = Some((0.8, -0.2));
        }
        let v = apply(&f, &QualityOptions::default());
        for (i, v) in v.iter().enumerate() {
            let expected = if (30..38).contains(&i) {
                "cylinder_off_clip_median"
            } else {
                ""
            };
            assert_eq!(v.detail.code(), expected, "frame {i}: {v:?}");
        }
        // A noisy clip (0.3 D of scatter) widens the limit past the floor: a frame 1.2 D
        // off is within five standard deviations.
        let mut noisy = steady(60);
        for (i, x) in noisy.iter_mut().enumerate() {
            let (c, s) = ((i as f64 * 2.4).cos(), (i as f64 * 2.4).sin());
            x.cylinder_vector_d = Some((-0.8 + 0.35 * c, 0.3 + 0.35 * s));
        }
        noisy[20].cylinder_vector_d = Some((-0.8 + 1.2, 0.3));
        let v = apply(&noisy, &QualityOptions::default());
        assert!(v.iter().all(|v| v.reason == Reason::Ok), "{v:?}");
    }

    #[test]
    fn blink_margins_cover_one_frame_each_side_at_30_hz() {
        let mut f = steady(40);
        for x in &mut f[15..20] {
            x.verdict = Verdict::new(Reason::Blink, Detail::None);
            x.ring_centre = None;
            x.pupil_centre_mm = None;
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
    fn a_blink_extends_over_frames_where_the_lid_hides_the_ring_but_not_over_measured_ones() {
        let mut f = steady(40);
        f[15].verdict = Verdict::new(Reason::Blink, Detail::None);
        let hidden = Verdict::new(Reason::Lid, Detail::LidOverPupil { cover: 0.4 });
        for i in [13, 14, 16, 17, 18] {
            f[i].verdict = hidden;
        }
        f[30].verdict = hidden; // a lid droop far from any blink is no blink
        let r: Vec<Reason> = apply(&f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect();
        assert!(r[13..=18].iter().all(|x| *x == Reason::Blink), "{r:?}");
        assert_eq!(r[12], Reason::BlinkMargin);
        assert_eq!(r[19], Reason::BlinkMargin);
        assert_eq!(r[20], Reason::Ok);
        assert_eq!(r[30], Reason::Lid);
    }

    fn at(x_mm: f64, se_mm: f64) -> Position {
        Position {
            xy_mm: (x_mm, 0.0),
            se_mm,
        }
    }

    fn reasons(f: &[TemporalInput]) -> Vec<Reason> {
        apply(f, &QualityOptions::default())
            .iter()
            .map(|v| v.reason)
            .collect()
    }

    #[test]
    fn a_move_between_two_frames_rejects_both() {
        let mut f = steady(30);
        for x in f.iter_mut().skip(10) {
            x.fields = Some(FieldCentres {
                centres: [at(0.05, 0.003), at(0.05, 0.003)],
                shape_se_mm: 0.003,
            });
            x.ring_centre = Some(at(0.05, 0.003));
        }
        let r = reasons(&f);
        // Frames 9 and 10, on either side of the move.
        assert_eq!(&r[9..=10], &[Reason::Saccade; 2]);
        assert_eq!(r.iter().filter(|x| !x.is_valid()).count(), 2, "{r:?}");
    }

    #[test]
    fn a_slow_drift_is_no_saccade() {
        // 0.012 mm a frame (0.36 mm/s, the head settling): above the floor frame to frame,
        // but the same every frame.
        let mut f = steady(40);
        for (i, x) in f.iter_mut().enumerate() {
            let p = at(0.012 * i as f64, 0.002);
            x.fields = Some(FieldCentres {
                centres: [p, at(0.012 * (i as f64 + 0.5), 0.002)],
                shape_se_mm: 0.003,
            });
            x.ring_centre = Some(p);
        }
        let r = reasons(&f);
        assert!(r.iter().all(|x| x.is_valid()), "{r:?}");
    }

    #[test]
    fn without_field_fits_a_ring_centre_jump_rejects_both_frames_of_it() {
        let mut f = steady(30);
        for (i, x) in f.iter_mut().enumerate() {
            x.fields = None;
            x.ring_centre = Some(at(if i < 10 { 0.0 } else { 0.05 }, 0.003));
        }
        let r = reasons(&f);
        assert_eq!(&r[9..=10], &[Reason::Saccade; 2]);
        assert_eq!(r.iter().filter(|x| !x.is_valid()).count(), 2, "{r:?}");
    }

    #[test]
    fn a_move_within_the_fits_errors_is_no_saccade() {
        let mut f = steady(30);
        for (i, x) in f.iter_mut().enumerate() {
            let p = at(if i < 10 { 0.0 } else { 0.05 }, 0.012);
            x.fields = Some(FieldCentres {
                centres: [p, p],
                shape_se_mm: 0.003,
            });
        }
        assert!(
            apply(&f, &QualityOptions::default())
                .iter()
                .all(Verdict::is_valid)
        );
    }

    #[test]
    fn the_eye_moving_between_the_fields_is_a_saccade_against_the_clips_own_offset() {
        let mut f = steady(30);
        // A card whose odd rows sit 0.04 mm to the right in every frame.
        for x in &mut f {
            x.fields = Some(FieldCentres {
                centres: [at(0.0, 0.004), at(0.04, 0.004)],
                shape_se_mm: 0.003,
            });
        }
        // The eye moving up by 0.06 mm between frame 12's fields; it stays there.
        f[12].fields = Some(FieldCentres {
            centres: [
                at(0.0, 0.004),
                Position {
                    xy_mm: (0.04, 0.06),
                    se_mm: 0.004,
                },
            ],
            shape_se_mm: 0.003,
        });
        for x in f.iter_mut().skip(13) {
            x.fields = Some(FieldCentres {
                centres: [
                    Position {
                        xy_mm: (0.0, 0.06),
                        se_mm: 0.004,
                    },
                    Position {
                        xy_mm: (0.04, 0.06),
                        se_mm: 0.004,
                    },
                ],
                shape_se_mm: 0.003,
            });
        }
        f[20].field_change_d = Some((0.8, 0.05));
        let v = apply(&f, &QualityOptions::default());
        assert_eq!(v[12].detail.code(), "eye_moved_between_fields", "{v:?}");
        // The frames after it stay where its second field was: no further move.
        assert_eq!(v[20].reason, Reason::Combing);
        assert_eq!(v.iter().filter(|x| !x.is_valid()).count(), 2, "{v:?}");
    }

    #[test]
    fn a_ring_imprecise_because_its_fields_disagree_is_a_saccade() {
        let mut f = steady(30);
        f[12].verdict = Verdict::new(
            Reason::PoorFit,
            Detail::RingImprecise {
                se_d: 0.2,
                limit_d: 0.1,
            },
        );
        f[12].fields = Some(FieldCentres {
            centres: [at(0.0, 0.004), at(0.08, 0.004)],
            shape_se_mm: 0.003,
        });
        f[20].verdict = f[12].verdict; // imprecise with still fields stays as it is
        let v = apply(&f, &QualityOptions::default());
        assert_eq!(v[12].detail.code(), "eye_moved_between_fields", "{v:?}");
        assert_eq!(v[20].detail.code(), "ring_imprecise", "{v:?}");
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

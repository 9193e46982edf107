//! `accom calibrate` over a recording: learn what the instrument looks like, then fit the
//! ring and pupil scales the way extraction will measure them.
//!
//! 1. Detect every frame without a prior (every size the frame can hold), with the pixel
//!    aspect given or the frame size's.
//! 2. Estimate the pixel aspect from the rings (capture cards differ: 8/9 and 10/11 both
//!    occur at 720×480): across the trial lenses a ring grows and shrinks by the same factor
//!    in both directions, so its width against its height over all frames gives the
//!    aspect. Adopt a standard value when the estimate is precise (se < 0.4 %) and within
//!    it; check a given one against it. Pupils are only a witness (real ones are not round).
//! 3. Fit the ring line and pupil scale (frames far off the line left out), learn the
//!    instrument's appearance ([`InstrumentModel::learn`]).
//! 4. Detect again with what was learned, as `accom extract` will, and fit again: the
//!    calibration then describes the measurements extraction makes.

use super::calibration::{AspectSource, Capture};
use super::calibration_fit::{CalibrationFit, fit_calibration};
use super::instrument::{InstrumentModel, LearnFrame, Scales};
use super::pipeline::{ExtractOptions, FrameRecord, extract_frames, overlay_sample};
use super::quality::QualityOptions;
use super::truth::TruthRow;
use super::{ExtractError, pixel_aspect_for};
use crate::base::robust::high_median;
use crate::hardware::camera::GrayFrame;
use crate::hardware::camera::image_dir::ImageDir;

/// Pixel aspects that capture formats use (square, NTSC BT.601, NTSC 720-across-4:3, PAL).
const STANDARD_ASPECTS: [f64; 5] = [1.0, 10.0 / 11.0, 8.0 / 9.0, 12.0 / 11.0, 16.0 / 15.0];

/// How the pixel aspect was decided, with what the ring and the pupils said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AspectEstimate {
    pub used: f64,
    pub source: AspectSource,
    /// The aspect the rings across the trial lenses imply, with its standard error.
    pub from_rings: Option<(f64, f64)>,
    /// The aspect that would make the pupils round (a witness: pupils are not quite round).
    pub from_pupils: Option<f64>,
}

/// Everything calibration found.
#[derive(Debug)]
pub struct Calibrated {
    pub fit: CalibrationFit,
    pub aspect: AspectEstimate,
    /// The final pass's records (what extraction with this calibration makes of the clip).
    pub records: Vec<FrameRecord>,
    pub warnings: Vec<String>,
}

/// Frames of a clip with their times, checked to be one size.
pub fn load_clip(dir: &ImageDir) -> Result<Vec<(f64, GrayFrame)>, ExtractError> {
    let mut frames: Vec<(f64, GrayFrame)> = Vec::with_capacity(dir.len());
    for (i, entry) in dir.entries().iter().enumerate() {
        let f = dir.load(i)?;
        if let Some((_, first)) = frames.first()
            && (f.width, f.height) != (first.width, first.height)
        {
            return Err(ExtractError::MixedSizes {
                path: entry.path.clone(),
                size: (f.width, f.height),
                first: (first.width, first.height),
            });
        }
        frames.push((entry.t_s, f));
    }
    Ok(frames)
}

/// Extents of an ellipse along image x and y (full widths).
fn extents(e: &super::ellipse::Ellipse) -> (f64, f64) {
    let (a, b, t) = (e.semi_major, e.semi_minor, e.angle_rad);
    (
        2.0 * (a * a * t.cos().powi(2) + b * b * t.sin().powi(2)).sqrt(),
        2.0 * (a * a * t.sin().powi(2) + b * b * t.cos().powi(2)).sqrt(),
    )
}

/// The aspect that makes the recording's pupils round, from frames detected with
/// `assumed`: `(aspect, frames)`. Pupils are not quite round, so this is a witness, not
/// a measurement.
fn aspect_from_pupils(records: &[FrameRecord], assumed: f64) -> Option<(f64, usize)> {
    let ratios: Vec<f64> = records
        .iter()
        .filter_map(|r| r.detection?.pupil?.height_over_width)
        .collect();
    (ratios.len() >= 5).then(|| (assumed * high_median(&mut ratios.clone()), ratios.len()))
}

/// The aspect from the ring across trial lenses: a lens changes the ring's extent along
/// x and along y by the same slope × sphere, while astigmatism adds a constant to one of
/// them; so the x extent regressed on the y extent has the slope `assumed / true aspect`.
/// `(aspect, standard error, frames)`; `None` when the rings' sizes span less than 8 px.
fn aspect_from_rings(records: &[FrameRecord], assumed: f64) -> Option<(f64, f64, usize)> {
    let (x, y): (Vec<f64>, Vec<f64>) = records
        .iter()
        .filter(|r| r.valid())
        .filter_map(|r| r.detection?.ring.map(|g| extents(&g.ellipse)))
        .unzip();
    let n = y.len();
    if n < 8 {
        return None;
    }
    let (my, mx) = (
        y.iter().sum::<f64>() / n as f64,
        x.iter().sum::<f64>() / n as f64,
    );
    let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
    let (lo, hi) = y
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(*v), h.max(*v))
        });
    if hi - lo < 8.0 {
        return None;
    }
    let sxy: f64 = x.iter().zip(&y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let k = sxy / syy;
    let residual: f64 = x
        .iter()
        .zip(&y)
        .map(|(a, b)| (a - mx - k * (b - my)).powi(2))
        .sum::<f64>()
        / (n - 2) as f64;
    let se_k = (residual / syy).sqrt();
    let aspect = assumed / k;
    Some((aspect, aspect * se_k / k, n))
}

/// Calibrates from a recording with known values.
pub fn calibrate(
    frames: &[(f64, GrayFrame)],
    truth: &[TruthRow],
    given_aspect: Option<f64>,
    frame_rate_hz: Option<f64>,
) -> Result<Calibrated, ExtractError> {
    let Some((_, first)) = frames.first() else {
        return Err(ExtractError::NotEnough {
            what: "calibration".into(),
            problem: "the recording has no frames".into(),
        });
    };
    let (width, height) = (first.width, first.height);
    let mut warnings = Vec::new();
    let assumed = given_aspect.unwrap_or_else(|| pixel_aspect_for(width, height));
    // The trial lenses step the refraction at once, which the running-median outlier rule
    // would reject; the fit leaves out frames far off its line instead.
    let quality = QualityOptions {
        outlier_d: f64::INFINITY,
        outlier_mm: f64::INFINITY,
        ..QualityOptions::default()
    };
    let unprimed = |aspect: f64| ExtractOptions {
        pixel_aspect: Some(aspect),
        quality,
        ..ExtractOptions::default()
    };
    let mut records = extract_frames(frames, &unprimed(assumed));
    let from_rings = aspect_from_rings(&records, assumed);
    let from_rings = from_rings.filter(|(_, se, _)| *se < 0.004);
    let from_pupils = aspect_from_pupils(&records, assumed);
    let mut aspect = AspectEstimate {
        used: assumed,
        source: if given_aspect.is_some() {
            AspectSource::Given
        } else {
            AspectSource::FrameSize
        },
        from_rings: from_rings.map(|(a, se, _)| (a, se)),
        from_pupils: from_pupils.map(|(a, _)| a),
    };
    let nearest_standard = |a: f64| {
        STANDARD_ASPECTS
            .into_iter()
            .min_by(|x, y| (a / x - 1.0).abs().total_cmp(&(a / y - 1.0).abs()))
            .unwrap_or(1.0)
    };
    match (from_rings, given_aspect) {
        (Some((estimate, se, n)), Some(given)) => {
            let off = estimate / given - 1.0;
            if off.abs() > (3.0 * se / estimate).max(0.012) {
                warnings.push(format!(
                    "the rings of this recording ({n} frames) imply a pixel aspect of \
                        {estimate:.4} ± {se:.4}, not the {given:.4} given ({:+.1} %); check the \
                        capture card's sampling",
                    100.0 * off
                ));
            }
        }
        (Some((estimate, se, n)), None) => {
            let standard = nearest_standard(estimate);
            let fits = (estimate / standard - 1.0).abs() < (2.0 * se / estimate).max(0.008);
            if fits && (standard / assumed - 1.0).abs() > 1e-6 {
                aspect.used = standard;
                aspect.source = AspectSource::Estimated;
                records = extract_frames(frames, &unprimed(standard));
            } else if !fits {
                warnings.push(format!(
                    "the rings of this recording ({n} frames) imply a pixel aspect of \
                        {estimate:.4} ± {se:.4}, which is no standard capture format; kept \
                        {assumed:.4} (give --pixel-aspect to choose)"
                ));
            }
        }
        (None, None) => {
            if let Some((estimate, n)) = from_pupils {
                let standard = nearest_standard(estimate);
                if (standard / assumed - 1.0).abs() > 1e-6
                    && (estimate / standard - 1.0).abs() < 0.004
                {
                    warnings.push(format!(
                        "the pupils of this recording ({n} frames) are round at a pixel aspect of \
                            {estimate:.4}, near {standard:.4}, not the {assumed:.4} used; pupils are \
                            not quite round, so it was kept: give --pixel-aspect if your capture card \
                            samples that way"
                    ));
                }
            }
        }
        (None, Some(_)) => {}
    }
    let measures: Vec<_> = records.iter().map(FrameRecord::raw_measure).collect();
    let first_fit = fit_calibration(&measures, truth, aspect.used)?;
    let truth_at: std::collections::HashMap<usize, f64> = truth
        .iter()
        .filter_map(|t| Some((t.frame, t.refraction_d?)))
        .collect();
    let learn: Vec<LearnFrame> = records
        .iter()
        .filter_map(|r| {
            Some(LearnFrame {
                detection: r.detection?,
                valid: r.valid(),
                refraction_d: truth_at.get(&r.frame).copied(),
            })
        })
        .collect();
    let sample: Vec<GrayFrame> = overlay_sample(frames.len())
        .into_iter()
        .map(|i| frames[i].1.clone())
        .collect();
    let scales = Scales {
        pixel_aspect: aspect.used,
        px_per_mm: (first_fit.pupil_frames >= 2).then_some(first_fit.calibration.px_per_mm),
        ring_slope_px_per_d: first_fit.calibration.ring_slope_px_per_d,
    };
    let instrument = InstrumentModel::learn(&learn, &sample, &scales).ok_or_else(|| {
        ExtractError::NotEnough {
            what: "calibration".into(),
            problem: "no frame had both a pupil and a ring to learn the instrument from".into(),
        }
    })?;
    // Measure again as extraction will, and fit what it measures.
    let mut primed_calibration = first_fit.calibration.clone();
    primed_calibration.instrument = Some(instrument.clone());
    let primed = ExtractOptions {
        pixel_aspect: Some(aspect.used),
        quality,
        ..ExtractOptions::calibrated(primed_calibration)
    };
    let records = extract_frames(frames, &primed);
    let measures: Vec<_> = records.iter().map(FrameRecord::raw_measure).collect();
    let mut fit = fit_calibration(&measures, truth, aspect.used)?;
    fit.calibration.capture = Some(Capture {
        width_px: width,
        height_px: height,
        aspect_source: aspect.source,
        frame_rate_hz,
    });
    fit.calibration.instrument = Some(instrument);
    Ok(Calibrated {
        fit,
        aspect,
        records,
        warnings,
    })
}

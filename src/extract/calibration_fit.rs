//! The fit `accom calibrate` makes from frames with known values: ring diameter against
//! refraction (a robust line, its nonlinearity checked against a quadratic), pixels per mm
//! from the pupils, and the calibration TOML written from it (`CalibrationFit::to_toml`).

use std::collections::BTreeMap;
use std::path::Path;

use super::calibration::Calibration;
use super::truth::TruthRow;
use super::{ExtractError, Reason};
use crate::base::file_error::FileError;
use crate::base::robust::high_median;

/// The measured ring and pupil of one frame, in square pixels, as calibration needs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMeasure {
    pub frame: usize,
    pub reason: Reason,
    pub ring_diameter_px: Option<f64>,
    pub pupil_diameter_px: Option<f64>,
}

/// Statistics of one known refraction level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelStat {
    pub refraction_d: f64,
    pub frames: usize,
    pub mean_diameter_px: f64,
    pub sd_diameter_px: f64,
    /// Mean of (calibrated − known) refraction at this level.
    pub residual_d: f64,
}

/// A fitted calibration with what the fit says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationFit {
    pub calibration: Calibration,
    pub ring_frames: usize,
    /// Frames whose ring was far off the line (a wrong detection), left out of the fit.
    pub ring_outliers: usize,
    pub ring_rms_d: f64,
    pub ring_max_residual_d: f64,
    pub range_d: (f64, f64),
    /// Largest difference between a quadratic and the linear fit within the range, D.
    pub nonlinearity_d: f64,
    pub levels: Vec<LevelStat>,
    pub pupil_frames: usize,
    pub pupil_rms_mm: f64,
    pub rejected_frames: usize,
    pub warnings: Vec<String>,
}

fn least_squares(x: &[f64], y: &[f64], degree: usize) -> Option<Vec<f64>> {
    // Normal equations (degree ≤ 2).
    let n = x.len();
    let k = degree + 1;
    if n < k + 1 {
        return None;
    }
    let mut a = vec![vec![0.0; k]; k];
    let mut b = vec![0.0; k];
    for (xi, yi) in x.iter().zip(y) {
        let pows: Vec<f64> = (0..k).map(|p| xi.powi(p as i32)).collect();
        for r in 0..k {
            b[r] += pows[r] * yi;
            for c in 0..k {
                a[r][c] += pows[r] * pows[c];
            }
        }
    }
    // Gaussian elimination with partial pivoting.
    for col in 0..k {
        let piv = (col..k).max_by(|i, j| a[*i][col].abs().total_cmp(&a[*j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..k {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col].clone();
            for (x, p) in a[row].iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut coef = vec![0.0; k];
    for r in (0..k).rev() {
        let s: f64 = (r + 1..k).map(|c| a[r][c] * coef[c]).sum();
        coef[r] = (b[r] - s) / a[r][r];
    }
    Some(coef)
}

/// The ring line fitted with frames far off it (wrong detections) left out: residuals
/// beyond 4 robust standard deviations (at least 1.5 px) are dropped and the line refitted.
fn robust_line(x: &[f64], y: &[f64]) -> Option<(f64, f64, Vec<bool>)> {
    let mut keep = vec![true; x.len()];
    let mut line = least_squares(x, y, 1)?;
    for _ in 0..4 {
        let residuals: Vec<f64> = x
            .iter()
            .zip(y)
            .map(|(xi, yi)| yi - (line[0] + line[1] * xi))
            .collect();
        let mad = high_median(
            &mut residuals
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(r, _)| r.abs())
                .collect::<Vec<f64>>(),
        );
        let limit = (4.0 * 1.4826 * mad).max(1.5);
        let next: Vec<bool> = residuals.iter().map(|r| r.abs() <= limit).collect();
        let (kx, ky): (Vec<f64>, Vec<f64>) = x
            .iter()
            .zip(y)
            .zip(&next)
            .filter(|(_, k)| **k)
            .map(|((a, b), _)| (*a, *b))
            .unzip();
        let refit = least_squares(&kx, &ky, 1)?;
        let changed = next != keep;
        keep = next;
        line = refit;
        if !changed {
            break;
        }
    }
    Some((line[0], line[1], keep))
}

/// Fits the calibration from measured frames and their known values. Frames the extractor
/// rejected are left out and counted.
pub fn fit_calibration(
    measures: &[RawMeasure],
    truth: &[TruthRow],
    pixel_aspect: f64,
) -> Result<CalibrationFit, ExtractError> {
    let by_frame: BTreeMap<usize, &RawMeasure> = measures.iter().map(|m| (m.frame, m)).collect();
    let (mut ring_x, mut ring_y, mut pupil_mm, mut pupil_px) = (vec![], vec![], vec![], vec![]);
    let mut rejected = 0;
    for t in truth {
        let Some(m) = by_frame.get(&t.frame) else {
            continue;
        };
        if !m.reason.is_valid() {
            rejected += 1;
            continue;
        }
        if let (Some(r), Some(d)) = (t.refraction_d, m.ring_diameter_px) {
            ring_x.push(r);
            ring_y.push(d);
        }
        if let (Some(mm), Some(px)) = (t.pupil_mm, m.pupil_diameter_px) {
            pupil_mm.push(mm);
            pupil_px.push(px);
        }
    }
    let span = |x: &[f64]| {
        let lo = x.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo, hi)
    };
    let (lo, hi) = span(&ring_x);
    let not_enough = |n: usize, spread: f64| ExtractError::NotEnough {
        what: "ring calibration".into(),
        problem: format!(
            "{n} usable frames spanning {spread:.2} D; record at least 4 good frames over ≥ 0.5 D \
             (trial lenses over about −4 to +2 D)"
        ),
    };
    if ring_x.len() < 4 || (hi - lo).is_nan() || hi - lo < 0.5 {
        return Err(not_enough(
            ring_x.len(),
            if ring_x.is_empty() { 0.0 } else { hi - lo },
        ));
    }
    let (intercept, slope, keep) =
        robust_line(&ring_x, &ring_y).ok_or_else(|| ExtractError::NotEnough {
            what: "ring calibration".into(),
            problem: "the known refractions do not vary".into(),
        })?;
    let ring_outliers = keep.iter().filter(|k| !**k).count();
    let (ring_x, ring_y): (Vec<f64>, Vec<f64>) = ring_x
        .iter()
        .zip(&ring_y)
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|((a, b), _)| (*a, *b))
        .unzip();
    let (lo, hi) = span(&ring_x);
    if ring_x.len() < 4 || hi - lo < 0.5 {
        return Err(not_enough(ring_x.len(), hi - lo));
    }
    let predict = |d: f64| (d - intercept) / slope;
    let residuals: Vec<f64> = ring_x
        .iter()
        .zip(&ring_y)
        .map(|(x, y)| predict(*y) - x)
        .collect();
    let ring_rms_d = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
    let ring_max_residual_d = residuals.iter().fold(0.0f64, |m, r| m.max(r.abs()));
    let nonlinearity_d = least_squares(&ring_x, &ring_y, 2).map_or(0.0, |q| {
        (0..=50)
            .map(|i| lo + (hi - lo) * i as f64 / 50.0)
            .map(|x| {
                ((q[0] + q[1] * x + q[2] * x * x) - (intercept + slope * x)).abs() / slope.abs()
            })
            .fold(0.0, f64::max)
    });
    let mut levels: BTreeMap<i64, Vec<(f64, f64)>> = BTreeMap::new();
    for (x, y) in ring_x.iter().zip(&ring_y) {
        // Levels to the nearest 0.25 D: a subject's readings vary about a trial lens.
        levels
            .entry((x * 4.0).round() as i64)
            .or_default()
            .push((*x, *y));
    }
    let levels: Vec<LevelStat> = levels
        .values()
        .map(|v| {
            let n = v.len() as f64;
            let mean = v.iter().map(|p| p.1).sum::<f64>() / n;
            let mean_x = v.iter().map(|p| p.0).sum::<f64>() / n;
            let sd =
                (v.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
            LevelStat {
                refraction_d: mean_x,
                frames: v.len(),
                mean_diameter_px: mean,
                sd_diameter_px: sd,
                residual_d: predict(mean) - mean_x,
            }
        })
        .collect();
    let mut warnings = Vec::new();
    if ring_outliers > 0 {
        warnings.push(format!(
            "{ring_outliers} frames' rings were far off the fitted line and left out (wrong \
             detections; `accom calibrate --explain DIR` shows them)"
        ));
    }
    if nonlinearity_d > 0.1 {
        warnings.push(format!(
            "ring size is not linear in refraction: a quadratic departs from the line by {nonlinearity_d:.2} D \
             within {lo:+.2}..{hi:+.2} D; calibrate over a narrower range or check the trial lenses' \
             magnification"
        ));
    }
    if levels.len() < 3 {
        warnings.push(format!(
            "only {} refraction levels: linearity cannot be checked; use at least 3",
            levels.len()
        ));
    }
    let px_per_mm = if pupil_mm.len() >= 2 {
        // Through the origin, with frames far off the median ratio left out.
        let ratio = high_median(
            &mut pupil_px
                .iter()
                .zip(&pupil_mm)
                .map(|(p, m)| p / m)
                .collect::<Vec<f64>>(),
        );
        let (kp, km): (Vec<f64>, Vec<f64>) = pupil_px
            .iter()
            .zip(&pupil_mm)
            .filter(|(p, m)| (*p / *m / ratio - 1.0).abs() < 0.1)
            .map(|(p, m)| (*p, *m))
            .unzip();
        kp.iter().zip(&km).map(|(p, m)| p * m).sum::<f64>() / km.iter().map(|m| m * m).sum::<f64>()
    } else {
        warnings.push(
            "no frames with a known pupil size: px_per_mm kept at the nominal 38 px/mm; calibrate \
             it with an artificial pupil or a scale at the eye plane"
                .into(),
        );
        Calibration::NOMINAL.px_per_mm
    };
    let pupil_rms_mm = if pupil_mm.is_empty() {
        f64::NAN
    } else {
        (pupil_px
            .iter()
            .zip(&pupil_mm)
            .map(|(p, m)| (p / px_per_mm - m).powi(2))
            .sum::<f64>()
            / pupil_mm.len() as f64)
            .sqrt()
    };
    Ok(CalibrationFit {
        calibration: Calibration {
            ring_intercept_px: intercept,
            ring_slope_px_per_d: slope,
            px_per_mm,
            pixel_aspect: Some(pixel_aspect),
            capture: None,
            instrument: None,
            calibrated_range_d: Some((lo, hi)),
        },
        ring_frames: ring_x.len(),
        ring_outliers,
        ring_rms_d,
        ring_max_residual_d,
        range_d: (lo, hi),
        nonlinearity_d,
        levels,
        pupil_frames: pupil_mm.len(),
        pupil_rms_mm,
        rejected_frames: rejected,
        warnings,
    })
}

fn pair(v: (f64, f64)) -> String {
    format!("[{:.3}, {:.3}]", v.0, v.1)
}

impl CalibrationFit {
    /// The calibration TOML (what `accom extract --calibration` reads), with the fit's
    /// statistics in a `[fit]` table for the record.
    fn to_toml(&self) -> String {
        let c = &self.calibration;
        let mut s = String::from(
            "# accom calibrate: ring diameter (square px) = intercept_px + slope_px_per_d × refraction (D)\n",
        );
        s.push_str(&format!(
            "[ring]\nintercept_px = {:.6}\nslope_px_per_d = {:.6}\n\n[pupil]\npx_per_mm = {:.6}\n\n[capture]\npixel_aspect = {:.9}\n",
            c.ring_intercept_px,
            c.ring_slope_px_per_d,
            c.px_per_mm,
            c.pixel_aspect.unwrap_or(1.0)
        ));
        if let Some(cap) = &c.capture {
            s.push_str(&format!(
                "pixel_aspect_source = \"{}\"\nwidth_px = {}\nheight_px = {}\n",
                cap.aspect_source.as_str(),
                cap.width_px,
                cap.height_px
            ));
            if let Some(f) = cap.frame_rate_hz {
                s.push_str(&format!("frame_rate_hz = {f:.6}\n"));
            }
        }
        if let Some(i) = &c.instrument {
            s.push_str(
                "\n# What calibration learned of this instrument's picture (square px, levels 0..1);\n\
                 # `accom extract` searches these sizes and says when a clip looks different.\n[instrument]\n",
            );
            s.push_str(&format!(
                "pupil_search_diameter_px = {}\npupil_min_score = {:.4}\nring_search_diameter_px = {}\n\
                 ring_max_offset_px = {:.3}\nring_prominence = {:.4}\n",
                pair(i.pupil_search_diameter_px),
                i.pupil_min_score,
                pair(i.ring_search_diameter_px),
                i.ring_max_offset_px,
                i.ring_prominence,
            ));
            if let Some(w) = i.ring_width_px {
                s.push_str(&format!("ring_width_px = {w:.3}\n"));
            }
            if let Some(g) = i.ghost {
                s.push_str(&format!(
                    "ghost_ring_diameter_px = {:.3}\nghost_ring_scatter_px = {:.3}\n",
                    g.diameter_px, g.scatter_px
                ));
                if let Some(p) = g.prominence {
                    s.push_str(&format!("ghost_ring_prominence = {p:.4}\n"));
                }
                if let Some(c) = g.centre {
                    s.push_str(&format!("ghost_ring_centred_on = \"{}\"\n", c.as_str()));
                }
            }
            s.push_str(&format!(
                "pupil_level = {:.4}\niris_level = {:.4}\nactive_area_px = [{}, {}, {}, {}]\n",
                i.pupil_level,
                i.iris_level,
                i.active_area_px.0,
                i.active_area_px.1,
                i.active_area_px.2,
                i.active_area_px.3
            ));
            if let Some(f) = i.field_stop {
                s.push_str(&format!(
                    "field_stop_px = [{:.2}, {:.2}, {:.2}]\n",
                    f.cx, f.cy, f.r
                ));
            }
            if let Some(o) = &i.overlay {
                let rows: Vec<String> = o.to_rows().iter().map(|r| format!("  \"{r}\",")).collect();
                s.push_str(&format!("overlay_rows = [\n{}\n]\n", rows.join("\n")));
            }
        }
        s.push_str(&format!(
            "\n[fit]\nring_frames = {}\nring_outliers = {}\nring_rms_d = {:.4}\nring_max_residual_d = {:.4}\nrange_d = [{:.3}, {:.3}]\nnonlinearity_d = {:.4}\npupil_frames = {}\npupil_rms_mm = {}\nrejected_frames = {}\n",
            self.ring_frames,
            self.ring_outliers,
            self.ring_rms_d,
            self.ring_max_residual_d,
            self.range_d.0,
            self.range_d.1,
            self.nonlinearity_d,
            self.pupil_frames,
            if self.pupil_rms_mm.is_finite() { format!("{:.4}", self.pupil_rms_mm) } else { "nan".into() },
            self.rejected_frames
        ));
        s
    }

    pub fn save(&self, path: &Path) -> Result<(), ExtractError> {
        crate::base::atomic_file::write(path, self.to_toml().as_bytes())
            .map_err(|source| ExtractError::File(FileError::write(path, source)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `accom calibrate` writes, `accom extract` reads back the same (to the printed
    /// precision): the scales, the capture and the whole learned instrument with its mask.
    #[test]
    fn calibration_with_an_instrument_round_trips_through_its_toml() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/hardware/sim-autorefractor-calibration.toml"
        ));
        let read = Calibration::load(path).unwrap();
        let instrument = read.instrument.clone().expect("the file has [instrument]");
        assert!(instrument.overlay.as_ref().is_some_and(|m| m.count() > 100));
        let fit = CalibrationFit {
            calibration: read.clone(),
            ring_frames: 10,
            ring_outliers: 0,
            ring_rms_d: 0.01,
            ring_max_residual_d: 0.02,
            range_d: (-4.0, 2.0),
            nonlinearity_d: 0.001,
            levels: Vec::new(),
            pupil_frames: 10,
            pupil_rms_mm: 0.001,
            rejected_frames: 0,
            warnings: Vec::new(),
        };
        let again = Calibration::parse(path, &fit.to_toml()).unwrap();
        assert_eq!(again.capture, read.capture);
        assert_eq!(again.instrument, read.instrument);
        assert!((again.ring_slope_px_per_d - read.ring_slope_px_per_d).abs() < 1e-6);
        // A value out of its range is named with its line.
        let bad = fit
            .to_toml()
            .replace("pupil_min_score = ", "pupil_min_score = 7");
        let err = Calibration::parse(path, &bad).unwrap_err().to_string();
        assert!(err.contains("instrument.pupil_min_score"), "{err}");
    }
}

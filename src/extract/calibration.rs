//! Ring size → refraction and pixels → mm: the calibration TOML that `accom extract` reads,
//! and the fit that `accom calibrate` makes from frames with known values (TRUTH.csv).
//!
//! Model (`../shared/reference/autorefractor.md` §3): the ring's diameter in a meridian is
//! linear in that meridian's refraction, `d = intercept + slope · R`, in square pixels; the
//! mean diameter (sum of the semi-axes) then gives the spherical equivalent M. Pupil
//! diameter is `px_per_mm` times its size in mm.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::ellipse::Ellipse;
use super::{ExtractError, Reason};
use crate::hardware::rig::line_at;

/// A validated calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    pub ring_intercept_px: f64,
    pub ring_slope_px_per_d: f64,
    pub px_per_mm: f64,
    /// The capture's pixel aspect the calibration was made with (None: from the frame size).
    pub pixel_aspect: Option<f64>,
}

/// Refraction from a ring ellipse, minus-cylinder form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refraction {
    /// Spherical equivalent M = sphere + cylinder / 2.
    pub m_d: f64,
    pub sphere_d: f64,
    pub cylinder_d: f64,
    /// Axis, degrees counter-clockwise from image right, 0..180.
    pub axis_deg: f64,
}

impl Calibration {
    /// Scales used by the temporal rules when no calibration is given (typical of
    /// WV-500 video digitised at 640×480: 38 px/mm, 5 px per dioptre).
    pub const NOMINAL: Calibration = Calibration {
        ring_intercept_px: 62.0,
        ring_slope_px_per_d: 5.0,
        px_per_mm: 38.0,
        pixel_aspect: None,
    };

    pub fn refraction(&self, ring: &Ellipse) -> Refraction {
        let meridian = |semi: f64| (2.0 * semi - self.ring_intercept_px) / self.ring_slope_px_per_d;
        let (r_major, r_minor) = (meridian(ring.semi_major), meridian(ring.semi_minor));
        let (sphere, cyl, axis_image) = if r_major >= r_minor {
            (r_major, r_minor - r_major, ring.angle_rad)
        } else {
            (
                r_minor,
                r_major - r_minor,
                ring.angle_rad + std::f64::consts::FRAC_PI_2,
            )
        };
        Refraction {
            m_d: (r_major + r_minor) / 2.0,
            sphere_d: sphere,
            cylinder_d: cyl,
            // Image y points down: counter-clockwise on screen is a negative image angle.
            axis_deg: (-axis_image.to_degrees()).rem_euclid(180.0),
        }
    }

    pub fn pupil_mm(&self, diameter_px: f64) -> f64 {
        diameter_px / self.px_per_mm
    }

    /// Reads and validates a calibration TOML.
    pub fn load(path: &Path) -> Result<Calibration, ExtractError> {
        let text = std::fs::read_to_string(path).map_err(|source| ExtractError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Calibration, ExtractError> {
        let raw: RawCalibration = toml::from_str(text).map_err(|e| ExtractError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let invalid = |value: &Spanned<f64>, field: &str, problem: &str| ExtractError::Invalid {
            path: path.to_path_buf(),
            line: line_at(text, value.span().start),
            field: field.to_string(),
            problem: format!("{problem}, got {}", value.get_ref()),
        };
        let finite = |v: &Spanned<f64>, field: &str| {
            if v.get_ref().is_finite() {
                Ok(*v.get_ref())
            } else {
                Err(invalid(v, field, "must be a finite number"))
            }
        };
        let positive = |v: &Spanned<f64>, field: &str| {
            if v.get_ref().is_finite() && *v.get_ref() > 0.0 {
                Ok(*v.get_ref())
            } else {
                Err(invalid(v, field, "must be a positive number"))
            }
        };
        let slope = finite(&raw.ring.slope_px_per_d, "ring.slope_px_per_d")?;
        if slope.abs() < 0.1 {
            return Err(invalid(
                &raw.ring.slope_px_per_d,
                "ring.slope_px_per_d",
                "is too small to measure refraction with (|slope| ≥ 0.1 px/D); recalibrate over a wider range",
            ));
        }
        Ok(Calibration {
            ring_intercept_px: positive(&raw.ring.intercept_px, "ring.intercept_px")?,
            ring_slope_px_per_d: slope,
            px_per_mm: positive(&raw.pupil.px_per_mm, "pupil.px_per_mm")?,
            pixel_aspect: raw
                .capture
                .as_ref()
                .map(|c| positive(&c.pixel_aspect, "capture.pixel_aspect"))
                .transpose()?,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCalibration {
    ring: RawRing,
    pupil: RawPupil,
    capture: Option<RawCapture>,
    /// The fit's statistics, written for the record and not needed to extract.
    #[serde(rename = "fit")]
    _fit: Option<toml::Table>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRing {
    intercept_px: Spanned<f64>,
    slope_px_per_d: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPupil {
    px_per_mm: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCapture {
    pixel_aspect: Spanned<f64>,
}

/// One row of TRUTH.csv: known refraction and/or pupil size of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub frame: usize,
    pub refraction_d: Option<f64>,
    pub pupil_mm: Option<f64>,
}

/// Reads TRUTH.csv (`frame,refraction_d,pupil_mm`, either value may be empty; more
/// columns are ignored).
pub fn read_truth(path: &Path) -> Result<Vec<TruthRow>, ExtractError> {
    let text = std::fs::read_to_string(path).map_err(|source| ExtractError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let invalid = |line: usize, field: &str, problem: String| ExtractError::Invalid {
        path: path.to_path_buf(),
        line,
        field: field.to_string(),
        problem,
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| {
            invalid(
                1,
                "frame",
                "missing: the file is empty (need a `frame,refraction_d,pupil_mm` header)".into(),
            )
        })?
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let frame_col = col("frame")
        .ok_or_else(|| invalid(1, "frame", "column is missing from the header".into()))?;
    let (ref_col, pupil_col) = (col("refraction_d"), col("pupil_mm"));
    if ref_col.is_none() && pupil_col.is_none() {
        return Err(invalid(
            1,
            "refraction_d",
            "and `pupil_mm` are both missing: nothing to calibrate".into(),
        ));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let line_no = i + 2;
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let frame = fields
            .get(frame_col)
            .and_then(|f| f.parse::<usize>().ok())
            .ok_or_else(|| invalid(line_no, "frame", "is not a whole number".into()))?;
        let value = |c: Option<usize>, name: &str| -> Result<Option<f64>, ExtractError> {
            match c.and_then(|c| fields.get(c)).filter(|f| !f.is_empty()) {
                None => Ok(None),
                Some(f) => f
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .map(Some)
                    .ok_or_else(|| invalid(line_no, name, format!("`{f}` is not a number"))),
            }
        };
        rows.push(TruthRow {
            frame,
            refraction_d: value(ref_col, "refraction_d")?,
            pupil_mm: value(pupil_col, "pupil_mm")?,
        });
    }
    Ok(rows)
}

/// The measured ring and pupil of one frame, in square pixels, as calibration needs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMeasure {
    pub frame: usize,
    pub reason: Reason,
    pub ring_diameter_px: Option<f64>,
    pub pupil_diameter_px: Option<f64>,
}

/// Statistics of one known refraction level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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
    // Normal equations on centred x (degree ≤ 2).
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
    let lo = ring_x.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = ring_x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if ring_x.len() < 4 || (hi - lo).is_nan() || hi - lo < 0.5 {
        return Err(ExtractError::NotEnough {
            what: "ring calibration".into(),
            problem: format!(
                "{} usable frames spanning {:.2} D; record at least 4 good frames over ≥ 0.5 D \
                 (trial lenses over about −4 to +2 D)",
                ring_x.len(),
                if ring_x.is_empty() { 0.0 } else { hi - lo }
            ),
        });
    }
    let lin = least_squares(&ring_x, &ring_y, 1).ok_or_else(|| ExtractError::NotEnough {
        what: "ring calibration".into(),
        problem: "the known refractions do not vary".into(),
    })?;
    let (intercept, slope) = (lin[0], lin[1]);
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
        levels
            .entry((x * 1000.0).round() as i64)
            .or_default()
            .push((*x, *y));
    }
    let levels: Vec<LevelStat> = levels
        .values()
        .map(|v| {
            let n = v.len() as f64;
            let mean = v.iter().map(|p| p.1).sum::<f64>() / n;
            let sd =
                (v.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
            LevelStat {
                refraction_d: v[0].0,
                frames: v.len(),
                mean_diameter_px: mean,
                sd_diameter_px: sd,
                residual_d: predict(mean) - v[0].0,
            }
        })
        .collect();
    let mut warnings = Vec::new();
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
        pupil_px
            .iter()
            .zip(&pupil_mm)
            .map(|(p, m)| p * m)
            .sum::<f64>()
            / pupil_mm.iter().map(|m| m * m).sum::<f64>()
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
        },
        ring_frames: ring_x.len(),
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

impl CalibrationFit {
    /// The calibration TOML (what `accom extract --calibration` reads), with the fit's
    /// statistics in a `[fit]` table for the record.
    pub fn to_toml(&self) -> String {
        let c = &self.calibration;
        let mut s = String::from(
            "# accom calibrate: ring diameter (square px) = intercept_px + slope_px_per_d × refraction (D)\n",
        );
        s.push_str(&format!(
            "[ring]\nintercept_px = {:.6}\nslope_px_per_d = {:.6}\n\n[pupil]\npx_per_mm = {:.6}\n\n[capture]\npixel_aspect = {:.9}\n\n",
            c.ring_intercept_px,
            c.ring_slope_px_per_d,
            c.px_per_mm,
            c.pixel_aspect.unwrap_or(1.0)
        ));
        s.push_str(&format!(
            "[fit]\nring_frames = {}\nring_rms_d = {:.4}\nring_max_residual_d = {:.4}\nrange_d = [{:.3}, {:.3}]\nnonlinearity_d = {:.4}\npupil_frames = {}\npupil_rms_mm = {}\nrejected_frames = {}\n",
            self.ring_frames,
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
        crate::extract::pipeline::write_atomically(path, self.to_toml().as_bytes())
    }
}

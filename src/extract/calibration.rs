//! Ring size → refraction and pixels → mm: the calibration TOML that `accom extract` reads,
//! and the fit that `accom calibrate` makes from frames with known values (TRUTH.csv).
//!
//! Model (`docs/extraction.md`): the ring's diameter in a meridian is linear in that
//! meridian's refraction, `d = intercept + slope · R`, in square pixels (the slope's sign is
//! the instrument's: rings grow or shrink with refraction); the mean diameter (sum of the
//! semi-axes) then gives the spherical equivalent M. Pupil diameter is `px_per_mm` times
//! its size in mm. The file also carries the capture format and what calibration learned
//! of the instrument's picture ([`InstrumentModel`]).
//!
//! One file past 800 lines: the file format (parse with ranges, write) and the fit that
//! produces it change together; splitting them would split every field across two places.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use super::ellipse::{Circle, Ellipse};
use super::instrument::InstrumentModel;
use super::overlay_mask::OverlayMask;
use super::ring::{GhostCentre, GhostRing};
use super::{ExtractError, Reason};
use crate::base::fields::FieldError;
use crate::base::robust::high_median;

/// How the calibration's pixel aspect was decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AspectSource {
    /// From the frame size (720×480 → 10:11).
    FrameSize,
    /// Given by the user (`--pixel-aspect`).
    Given,
    /// Estimated from the rings across the trial lenses.
    Estimated,
}

impl AspectSource {
    pub fn as_str(self) -> &'static str {
        match self {
            AspectSource::FrameSize => "frame size",
            AspectSource::Given => "given",
            AspectSource::Estimated => "estimated",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        [
            AspectSource::FrameSize,
            AspectSource::Given,
            AspectSource::Estimated,
        ]
        .into_iter()
        .find(|a| a.as_str() == s)
    }
}

/// The capture format the calibration was made with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capture {
    pub width_px: usize,
    pub height_px: usize,
    pub aspect_source: AspectSource,
    pub frame_rate_hz: Option<f64>,
}

/// A validated calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub ring_intercept_px: f64,
    pub ring_slope_px_per_d: f64,
    pub px_per_mm: f64,
    /// The capture's pixel aspect the calibration was made with (None: from the frame size).
    pub pixel_aspect: Option<f64>,
    pub capture: Option<Capture>,
    pub instrument: Option<InstrumentModel>,
    /// The refractions the calibration was fitted over, D (`[fit] range_d`); outside it
    /// the linear fit is an extrapolation.
    pub calibrated_range_d: Option<(f64, f64)>,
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
        capture: None,
        instrument: None,
        calibrated_range_d: None,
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

    /// Reads and validates a calibration TOML (at most 16 MiB).
    pub fn load(path: &Path) -> Result<Calibration, ExtractError> {
        // The overlay mask makes a calibration larger than other configuration files.
        let text = crate::base::input_file::read_text(path, 16 << 20).map_err(|source| {
            ExtractError::Read {
                path: path.to_path_buf(),
                source,
            }
        })?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Calibration, ExtractError> {
        let raw: RawCalibration = crate::base::fields::parse_toml(path, text)?;
        let fields = Fields::new(path, text);
        let slope = fields.within(
            &raw.ring.slope_px_per_d,
            "ring.slope_px_per_d",
            "",
            (-1e4, 1e4),
        )?;
        if slope.abs() < 0.1 {
            return Err(fields.invalid(
                raw.ring.slope_px_per_d.span(),
                "ring.slope_px_per_d",
                format!(
                    "is too small to measure refraction with (|slope| ≥ 0.1 px/D), got {slope}; \
                     recalibrate over a wider range"
                ),
            ));
        }
        let capture = raw.capture.as_ref();
        let pixel_aspect = capture
            .map(|c| fields.within(&c.pixel_aspect, "capture.pixel_aspect", "", (0.5, 2.0)))
            .transpose()?;
        let capture = match capture {
            Some(c) => match (&c.width_px, &c.height_px) {
                (Some(w), Some(h)) => Some(Capture {
                    width_px: fields.count(w, "capture.width_px", (16, 8192))?,
                    height_px: fields.count(h, "capture.height_px", (16, 8192))?,
                    aspect_source: match &c.pixel_aspect_source {
                        None => AspectSource::FrameSize,
                        Some(s) => AspectSource::parse(s.get_ref()).ok_or_else(|| {
                            fields.invalid(
                                s.span(),
                                "capture.pixel_aspect_source",
                                format!(
                                    "must be \"frame size\", \"given\" or \"estimated\", got {:?}",
                                    s.get_ref()
                                ),
                            )
                        })?,
                    },
                    frame_rate_hz: c
                        .frame_rate_hz
                        .as_ref()
                        .map(|f| fields.within(f, "capture.frame_rate_hz", "", (1.0, 1000.0)))
                        .transpose()?,
                }),
                (None, None) => None,
                (Some(s), None) | (None, Some(s)) => {
                    return Err(fields.invalid(
                        s.span(),
                        "capture",
                        "needs both width_px and height_px, or neither".into(),
                    ));
                }
            },
            None => None,
        };
        let instrument = raw
            .instrument
            .as_ref()
            .map(|i| fields.instrument(i, capture.as_ref()))
            .transpose()?;
        Ok(Calibration {
            ring_intercept_px: fields.within(
                &raw.ring.intercept_px,
                "ring.intercept_px",
                "",
                (0.0, 1e5),
            )?,
            ring_slope_px_per_d: slope,
            px_per_mm: fields.within(&raw.pupil.px_per_mm, "pupil.px_per_mm", "", (1.0, 1e4))?,
            pixel_aspect,
            capture,
            instrument,
            calibrated_range_d: fitted_range_d(&fields, raw._fit.as_ref())?,
        })
    }
}

/// `[fit] range_d = [lo, hi]`, when the file has it.
fn fitted_range_d(
    fields: &Fields<'_>,
    fit: Option<&toml::Table>,
) -> Result<Option<(f64, f64)>, ExtractError> {
    let Some(value) = fit.and_then(|f| f.get("range_d")) else {
        return Ok(None);
    };
    let pair = value
        .as_array()
        .filter(|a| a.len() == 2)
        .and_then(|a| Some((number(&a[0])?, number(&a[1])?)))
        .filter(|(lo, hi)| lo.is_finite() && hi.is_finite() && lo <= hi && (hi - lo) <= 100.0);
    match pair {
        Some(range) => Ok(Some(range)),
        None => {
            // The record table keeps no spans: the field's line is found in the text.
            let at = fields.text().find("range_d").unwrap_or(0);
            Err(fields.invalid(
                at..at,
                "fit.range_d",
                format!("must be [lowest, highest] refraction in D, got {value}"),
            ))
        }
    }
}

fn number(v: &toml::Value) -> Option<f64> {
    v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
}

/// Field checks of one calibration file: each error names file, line and field, and the
/// range allowed.
type Fields<'a> = crate::base::fields::Fields<'a, ExtractError>;

/// The calibration file's own kinds of field (on top of the shared range checks).
trait CalibrationFields {
    fn range(
        &self,
        v: &Spanned<[f64; 2]>,
        field: &str,
        hi: f64,
    ) -> Result<(f64, f64), ExtractError>;
    fn instrument(
        &self,
        raw: &RawInstrument,
        capture: Option<&Capture>,
    ) -> Result<InstrumentModel, ExtractError>;
}

impl CalibrationFields for Fields<'_> {
    fn range(
        &self,
        v: &Spanned<[f64; 2]>,
        field: &str,
        hi: f64,
    ) -> Result<(f64, f64), ExtractError> {
        let [a, b] = *v.get_ref();
        if a.is_finite() && b.is_finite() && 0.0 < a && a < b && b <= hi {
            Ok((a, b))
        } else {
            Err(self.invalid(
                v.span(),
                field,
                format!("must be [low, high] with 0 < low < high ≤ {hi}, got [{a}, {b}]"),
            ))
        }
    }

    fn instrument(
        &self,
        raw: &RawInstrument,
        capture: Option<&Capture>,
    ) -> Result<InstrumentModel, ExtractError> {
        let Some(capture) = capture else {
            return Err(self.invalid(
                raw.pupil_search_diameter_px.span(),
                "instrument",
                "needs the [capture] table's width_px and height_px (the frames it was learned on)"
                    .into(),
            ));
        };
        let size = capture.width_px.max(capture.height_px) as f64 * 2.0;
        let active = *raw.active_area_px.get_ref();
        let (w, h) = (capture.width_px, capture.height_px);
        if !(active[0] < active[1] && active[1] <= w && active[2] < active[3] && active[3] <= h) {
            return Err(self.invalid(
                raw.active_area_px.span(),
                "instrument.active_area_px",
                format!(
                    "must be [x0, x1, y0, y1] within the {w}×{h} frame with x0 < x1 and y0 < y1, got {active:?}"
                ),
            ));
        }
        let field_stop = raw
            .field_stop_px
            .as_ref()
            .map(|f| {
                let [cx, cy, r] = *f.get_ref();
                if [cx, cy, r].iter().all(|v| v.is_finite()) && r > 0.0 && r <= size {
                    Ok(Circle { cx, cy, r })
                } else {
                    Err(self.invalid(
                        f.span(),
                        "instrument.field_stop_px",
                        format!(
                            "must be [cx, cy, r] with 0 < r ≤ {size}, got {:?}",
                            f.get_ref()
                        ),
                    ))
                }
            })
            .transpose()?;
        let overlay = raw
            .overlay_rows
            .as_ref()
            .map(|rows| {
                let texts: Vec<String> = rows.get_ref().clone();
                OverlayMask::from_rows(w, h, &texts).map_err(|problem| {
                    self.invalid(rows.span(), "instrument.overlay_rows", problem)
                })
            })
            .transpose()?;
        Ok(InstrumentModel {
            pupil_search_diameter_px: self.range(
                &raw.pupil_search_diameter_px,
                "instrument.pupil_search_diameter_px",
                size,
            )?,
            pupil_min_score: self.within(
                &raw.pupil_min_score,
                "instrument.pupil_min_score",
                "",
                (0.001, 1.0),
            )?,
            ring_search_diameter_px: self.range(
                &raw.ring_search_diameter_px,
                "instrument.ring_search_diameter_px",
                size,
            )?,
            ring_max_offset_px: self.within(
                &raw.ring_max_offset_px,
                "instrument.ring_max_offset_px",
                "",
                (0.0, size),
            )?,
            ring_prominence: self.within(
                &raw.ring_prominence,
                "instrument.ring_prominence",
                "",
                (0.0001, 1.0),
            )?,
            ring_width_px: raw
                .ring_width_px
                .as_ref()
                .map(|w| self.within(w, "instrument.ring_width_px", "", (0.05, size)))
                .transpose()?,
            ghost: raw
                .ghost_ring_diameter_px
                .as_ref()
                .map(|g| -> Result<GhostRing, ExtractError> {
                    Ok(GhostRing {
                        diameter_px: self.within(
                            g,
                            "instrument.ghost_ring_diameter_px",
                            "",
                            (1.0, size),
                        )?,
                        // Calibrations from before the scatter was learned: a pixel.
                        scatter_px: raw
                            .ghost_ring_scatter_px
                            .as_ref()
                            .map(|s| {
                                self.within(s, "instrument.ghost_ring_scatter_px", "", (0.0, size))
                            })
                            .transpose()?
                            .unwrap_or(1.0),
                        prominence: raw
                            .ghost_ring_prominence
                            .as_ref()
                            .map(|p| {
                                self.within(p, "instrument.ghost_ring_prominence", "", (0.0, 1.0))
                            })
                            .transpose()?,
                        centre: raw
                            .ghost_ring_centred_on
                            .as_ref()
                            .map(|c| match c.get_ref().as_str() {
                                "ring" => Ok(GhostCentre::Ring),
                                "pupil" => Ok(GhostCentre::Pupil),
                                _ => Err(self.invalid(
                                    c.span(),
                                    "instrument.ghost_ring_centred_on",
                                    "must be \"ring\" or \"pupil\"".into(),
                                )),
                            })
                            .transpose()?,
                    })
                })
                .transpose()?,
            pupil_level: self.within(&raw.pupil_level, "instrument.pupil_level", "", (0.0, 1.0))?,
            iris_level: self.within(&raw.iris_level, "instrument.iris_level", "", (0.0, 1.0))?,
            active_area_px: (active[0], active[1], active[2], active[3]),
            field_stop,
            overlay,
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCalibration {
    ring: RawRing,
    pupil: RawPupil,
    capture: Option<RawCapture>,
    instrument: Option<RawInstrument>,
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
    pixel_aspect_source: Option<Spanned<String>>,
    width_px: Option<Spanned<i64>>,
    height_px: Option<Spanned<i64>>,
    frame_rate_hz: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInstrument {
    pupil_search_diameter_px: Spanned<[f64; 2]>,
    pupil_min_score: Spanned<f64>,
    ring_search_diameter_px: Spanned<[f64; 2]>,
    ring_max_offset_px: Spanned<f64>,
    ring_prominence: Spanned<f64>,
    ring_width_px: Option<Spanned<f64>>,
    /// Written by accom before 2026-12 and no longer used (the ring's precision decides
    /// instead); accepted so older calibrations still load.
    #[serde(rename = "ring_scatter_limit_px")]
    _ring_scatter_limit_px: Option<toml::Value>,
    ghost_ring_diameter_px: Option<Spanned<f64>>,
    ghost_ring_scatter_px: Option<Spanned<f64>>,
    ghost_ring_prominence: Option<Spanned<f64>>,
    ghost_ring_centred_on: Option<Spanned<String>>,
    pupil_level: Spanned<f64>,
    iris_level: Spanned<f64>,
    active_area_px: Spanned<[usize; 4]>,
    field_stop_px: Option<Spanned<[f64; 3]>>,
    overlay_rows: Option<Spanned<Vec<String>>>,
}

/// One row of TRUTH.csv: known refraction and/or pupil size of a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub frame: usize,
    pub refraction_d: Option<f64>,
    pub pupil_mm: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct RawTruthRow {
    frame: String,
    #[serde(default)]
    refraction_d: Option<String>,
    #[serde(default)]
    pupil_mm: Option<String>,
}

/// Most rows a TRUTH.csv may have (a day of 60 Hz video).
const MAX_TRUTH_ROWS: usize = 6_000_000;

/// Reads TRUTH.csv (`frame,refraction_d,pupil_mm`, either value may be empty; other
/// columns are ignored by name; quoting, a byte-order mark and CRLF are fine) for a clip
/// of `frames` frames, when known: a frame listed twice, or one the clip does not have, is
/// refused with its line.
pub fn read_truth(path: &Path, frames: Option<usize>) -> Result<Vec<TruthRow>, ExtractError> {
    let invalid = |line: usize, field: &str, problem: String| {
        ExtractError::Invalid(FieldError::at(path, line, field, problem))
    };
    let file = crate::base::input_file::open(path).map_err(|source| ExtractError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(file);
    let headers = reader
        .headers()
        .map_err(|e| invalid(1, "frame", format!("cannot read the header: {e}")))?
        .clone();
    let has = |name: &str| {
        headers
            .iter()
            .any(|h| h.trim_start_matches('\u{feff}') == name)
    };
    if !has("frame") {
        return Err(invalid(
            1,
            "frame",
            "column is missing from the header (need `frame,refraction_d,pupil_mm`)".into(),
        ));
    }
    if !has("refraction_d") && !has("pupil_mm") {
        return Err(invalid(
            1,
            "refraction_d",
            "and `pupil_mm` are both missing: nothing to calibrate".into(),
        ));
    }
    // A byte-order mark stays on the first header unless it is taken off.
    let cleaned: csv::StringRecord = headers
        .iter()
        .map(|h| h.trim_start_matches('\u{feff}'))
        .collect();
    reader.set_headers(cleaned);
    let mut rows = Vec::new();
    let mut first_line: std::collections::HashMap<usize, usize> = std::collections::HashMap::new();
    for (i, record) in reader.deserialize::<RawTruthRow>().enumerate() {
        let line = i + 2;
        let raw = record.map_err(|e| invalid(line, "frame", format!("unreadable row: {e}")))?;
        if rows.len() >= MAX_TRUTH_ROWS {
            return Err(invalid(
                line,
                "frame",
                format!("more than {MAX_TRUTH_ROWS} rows; is this a TRUTH.csv?"),
            ));
        }
        let frame = raw.frame.parse::<usize>().map_err(|_| {
            invalid(
                line,
                "frame",
                format!("`{}` is not a whole number", raw.frame),
            )
        })?;
        if let Some(first) = first_line.insert(frame, line) {
            return Err(invalid(
                line,
                "frame",
                format!("frame {frame} is listed again (first on line {first})"),
            ));
        }
        if let Some(n) = frames
            && frame >= n
        {
            return Err(invalid(
                line,
                "frame",
                format!(
                    "frame {frame} is not in the clip, whose frames are 0–{}",
                    n.saturating_sub(1)
                ),
            ));
        }
        let value = |v: &Option<String>, name: &str, lo: f64, hi: f64| match v
            .as_deref()
            .filter(|s| !s.is_empty())
        {
            None => Ok(None),
            Some(s) => s
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite() && (lo..=hi).contains(x))
                .map(Some)
                .ok_or_else(|| {
                    invalid(
                        line,
                        name,
                        format!("`{s}` is not a number from {lo} to {hi}"),
                    )
                }),
        };
        rows.push(TruthRow {
            frame,
            refraction_d: value(&raw.refraction_d, "refraction_d", -40.0, 40.0)?,
            pupil_mm: value(&raw.pupil_mm, "pupil_mm", 0.1, 20.0)?,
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
    pub fn to_toml(&self) -> String {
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
        crate::base::atomic_file::write(path, self.to_toml().as_bytes()).map_err(|source| {
            ExtractError::Write {
                path: path.to_path_buf(),
                source,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What `accom calibrate` writes, `accom extract` reads back the same (to the printed
    /// precision): the scales, the capture and the whole learned instrument with its mask.
    #[test]
    fn a_truth_file_listing_a_frame_twice_or_one_the_clip_lacks_is_refused_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("TRUTH.csv");
        let refused = |text: &str, frames: Option<usize>| {
            std::fs::write(&path, text).unwrap();
            read_truth(&path, frames).unwrap_err().to_string()
        };
        let twice = refused(
            "frame,refraction_d,pupil_mm\n0,-1,4\n1,-1,4\n0,-2,4\n",
            None,
        );
        assert!(
            twice.contains("line 4") && twice.contains("first on line 2"),
            "{twice}"
        );
        let beyond = refused("frame,refraction_d,pupil_mm\n0,-1,4\n51,-1,4\n", Some(51));
        assert!(
            beyond.contains("line 3") && beyond.contains("0–50"),
            "{beyond}"
        );
        std::fs::write(&path, "frame,refraction_d,pupil_mm\n0,-1,4\n50,-1,4\n").unwrap();
        assert_eq!(read_truth(&path, Some(51)).unwrap().len(), 2);
    }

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

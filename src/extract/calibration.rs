//! Ring size → refraction and pixels → mm: the calibration TOML that `accom extract` reads.
//!
//! Model (`docs/extraction.md`): the ring's diameter in a meridian is linear in that
//! meridian's refraction, `d = intercept + slope · R`, in square pixels (the slope's sign is
//! the instrument's: rings grow or shrink with refraction); the mean diameter (sum of the
//! semi-axes) then gives the spherical equivalent M. Pupil diameter is `px_per_mm` times
//! its size in mm. The file also carries the capture format and what calibration learned
//! of the instrument's picture ([`InstrumentModel`]). The fit that writes it is in
//! [`super::calibration_fit`], its truth file in [`super::truth`].

use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use super::ExtractError;
use super::ellipse::{Circle, Ellipse};
use super::instrument::InstrumentModel;
use super::overlay_mask::OverlayMask;
use super::ring::{GhostCentre, GhostRing};
use crate::base::file_error::FileError;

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

impl Refraction {
    /// The cylinder as a vector, `C·(cos 2α, sin 2α)`, D: two cylinders differ by the
    /// distance between their vectors whatever their axes (minus twice the power vector's
    /// J0 and J45).
    pub fn cylinder_vector_d(&self) -> (f64, f64) {
        let twice_axis = 2.0 * self.axis_deg.to_radians();
        (
            self.cylinder_d * twice_axis.cos(),
            self.cylinder_d * twice_axis.sin(),
        )
    }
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
        let text = crate::base::input_file::read_text(path, 16 << 20)
            .map_err(|source| ExtractError::File(FileError::read(path, source)))?;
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

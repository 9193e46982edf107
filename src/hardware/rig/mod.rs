//! Rig descriptions (`hardware/*.toml`): the camera, the display, the tunable lens and
//! the optical chain from the screen to the eye, read and validated into a typed `Rig`,
//! so a session asks for "stimulus at 2.1 D" and the rig computes the lens command.
//!
//! This file holds the typed rig and one validator per section; the raw schema is
//! `raw.rs`, the `[subject]` section `subject.rs`, the lens as a session drives it
//! `lens.rs`, the errors `error.rs`. The optical chain itself is `optics::chain`, and the
//! field checks are `base::fields`. (Past 600 lines because the typed sections and their
//! validators belong together: a validator is what gives its section's types their
//! guarantees.)

mod error;
mod lens;
mod pitch;
mod raw;
pub mod subject;

use raw::{RawCamera, RawDisplay, RawLens, RawMonitor, RawOptics, RawRig, RawSpectrum};

use error::Checker;
pub use error::RigError;
pub use lens::{CalibratedLens, CurrentCurve, LensDrive, LensSetting};
pub use pitch::{PITCH_RANGE_ARCMIN, PitchGeometry};

use std::path::{Path, PathBuf};

use toml::Spanned;

use crate::hardware::display::encoding::DisplayEncoding;
pub use crate::hardware::display::monitor_choice::MonitorChoice;
use crate::hardware::optotune::DriverConfig;
use crate::optics::Spectrum;
use crate::optics::chain::OpticalChain;

// ---- validated types ------------------------------------------------------------------

/// A validated rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub name: String,
    pub description: String,
    pub lens: LensSettings,
    pub chain: OpticalChain,
    pub display: Option<DisplaySpec>,
    pub camera: Option<CameraSettings>,
    pub subject: Option<subject::SubjectParams>,
}

/// Where the autorefractor's frames come from.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSettings {
    pub source: CameraSource,
    pub fps: f64,
    /// The camera's calibration file (resolved against the rig file's directory).
    pub calibration: Option<PathBuf>,
    /// How the session's recorder stores frames.
    pub compression: crate::hardware::camera::recorder::FrameCompression,
}

#[derive(Debug, Clone, PartialEq)]
pub enum CameraSource {
    /// A V4L2 capture device.
    Device {
        path: PathBuf,
        request: crate::hardware::camera::live::CaptureRequest,
    },
    /// Recorded frames played as a live camera at the camera's rate (a rehearsal of the
    /// rig without the autorefractor).
    Clip { dir: PathBuf },
    /// The simulated autorefractor filming the simulated subject.
    Simulated {
        instrument: crate::hardware::sim::autorefractor::Instrument,
        appearance_seed: u64,
    },
}

/// The display as the stimulus optics need it.
#[derive(Debug, Clone, PartialEq)]
pub struct DisplaySpec {
    pub width_px: usize,
    pub height_px: usize,
    /// The angle one pixel subtends at the eye, through the lenses: what every kernel and
    /// simulated eye uses.
    pub pitch_arcmin: f64,
    /// How `pitch_arcmin` follows from the rig file.
    pub pitch_geometry: PitchGeometry,
    /// R, G, B.
    pub primaries: [Spectrum; 3],
    /// Index of the primary the eye focuses at.
    pub reference_primary: usize,
    pub refresh_hz: f64,
    /// How linear levels become codes; `None` until the display is calibrated (the
    /// simulated rig's headless presenter does not need it, a window does).
    pub encoding: Option<DisplayEncoding>,
    pub presenter: PresenterKind,
}

/// What shows the stimuli.
#[derive(Debug, Clone, PartialEq)]
pub enum PresenterKind {
    /// Nothing on screen: flips on a refresh grid of the session clock (simulated rig).
    Headless,
    /// A full-screen window on a monitor.
    Window {
        monitor: MonitorChoice,
        /// Side of the photodiode patch, pixels.
        photodiode_px: Option<usize>,
    },
}

/// Sampling step of Gaussian primaries.
const SPECTRUM_STEP_NM: f64 = 5.0;

/// Where the lens driver is and how the tunable lens is driven.
#[derive(Debug, Clone, PartialEq)]
pub struct LensSettings {
    pub port: LensPort,
    pub driver: DriverConfig,
    pub drive: LensDrive,
    pub settle_ms: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub enum LensPort {
    Serial(String),
    /// The Lens Driver 4 emulator over a pseudo-terminal.
    Simulated,
}

// ---- loading and validation -----------------------------------------------------------

/// The study rig's file (`hardware/study-rig.toml`), built into accom so that commands
/// that only need its display (`render`, `stimuli report`) run from any folder.
const STUDY_RIG_TOML: &str = include_str!("../../../hardware/study-rig.toml");

impl Rig {
    /// The built-in study rig (`STUDY_RIG_TOML`).
    pub fn study() -> Rig {
        Rig::parse(
            Path::new("hardware/study-rig.toml (built in)"),
            STUDY_RIG_TOML,
        )
        .expect("the shipped study rig is valid (tests/rig_files.rs loads it)")
    }

    /// Reads and validates a rig file.
    pub fn load(path: &Path) -> Result<Rig, RigError> {
        let text =
            crate::base::input_file::read_text(path, crate::base::input_file::CONFIG_CAP_BYTES)
                .map_err(|source| RigError::Read {
                    path: path.to_path_buf(),
                    source,
                })?;
        Rig::parse(path, &text)
    }

    /// Parses and validates rig text; `path` is used in messages.
    pub fn parse(path: &Path, text: &str) -> Result<Rig, RigError> {
        let raw: RawRig = crate::base::fields::parse_toml(path, text)?;
        let check = Checker::new(path, text);
        let lens = Self::validate_lens(&check, &raw.lens)?;
        let chain = Self::validate_optics(&check, &raw.optics)?;
        let display = raw
            .display
            .as_ref()
            .map(|d| Self::validate_display(&check, d, &chain))
            .transpose()?;
        let camera = raw
            .camera
            .as_ref()
            .map(|c| Self::validate_camera(&check, c))
            .transpose()?;
        let subject = raw
            .subject
            .as_ref()
            .map(|s| s.validate(&check))
            .transpose()?;
        Ok(Rig {
            name: raw.name,
            description: raw.description,
            lens,
            chain,
            display,
            camera,
            subject,
        })
    }

    fn validate_camera(check: &Checker<'_>, raw: &RawCamera) -> Result<CameraSettings, RigError> {
        let fps = check.within(&raw.fps, "camera.fps", "frames per second", (1.0, 1000.0))?;
        if fps > 1000.0 {
            return Err(check.invalid(
                raw.fps.span(),
                "camera.fps",
                format!("{fps} frames/s is beyond any autorefractor camera; use at most 1000"),
            ));
        }
        use crate::hardware::sim::autorefractor::Instrument;
        let base = check.path().parent().unwrap_or(Path::new("."));
        let source = match raw.source.get_ref().as_str() {
            "sim" => {
                let instrument = match raw
                    .format
                    .as_ref()
                    .map(|f| (f.get_ref().as_str(), f.span()))
                {
                    None | Some(("vga", _)) => Instrument::vga(),
                    Some(("ntsc", _)) => Instrument::ntsc(),
                    Some((other, span)) => {
                        return Err(check.invalid(
                            span,
                            "camera.format",
                            format!("must be \"vga\" or \"ntsc\", got {other:?}"),
                        ));
                    }
                };
                CameraSource::Simulated {
                    instrument,
                    appearance_seed: raw.appearance_seed,
                }
            }
            "clip" => match &raw.clip {
                Some(dir) => CameraSource::Clip {
                    dir: base.join(dir.get_ref()),
                },
                None => {
                    return Err(check.invalid(
                        raw.source.span(),
                        "camera.clip",
                        "source = \"clip\" plays recorded frames; name their directory with \
                         clip = \"DIR\""
                            .into(),
                    ));
                }
            },
            device => CameraSource::Device {
                path: PathBuf::from(device),
                request: Self::capture_request(check, raw, fps)?,
            },
        };
        let sim = matches!(source, CameraSource::Simulated { .. });
        let device = matches!(source, CameraSource::Device { .. });
        let misplaced = [
            (
                raw.format.as_ref().map(|f| f.span()).filter(|_| !sim),
                "camera.format",
                "only the simulated camera (source = \"sim\") takes a format; a device delivers its own",
            ),
            (
                raw.clip
                    .as_ref()
                    .map(|f| f.span())
                    .filter(|_| !matches!(source, CameraSource::Clip { .. })),
                "camera.clip",
                "a clip directory needs source = \"clip\"",
            ),
            (
                raw.width_px.as_ref().map(|f| f.span()).filter(|_| !device),
                "camera.width_px",
                "only a capture device (source = \"/dev/videoN\") takes a size",
            ),
            (
                raw.height_px.as_ref().map(|f| f.span()).filter(|_| !device),
                "camera.height_px",
                "only a capture device (source = \"/dev/videoN\") takes a size",
            ),
            (
                raw.pixel_format
                    .as_ref()
                    .map(|f| f.span())
                    .filter(|_| !device),
                "camera.pixel_format",
                "only a capture device (source = \"/dev/videoN\") takes a pixel format",
            ),
        ];
        if let Some((Some(span), field, problem)) = misplaced.into_iter().find(|m| m.0.is_some()) {
            return Err(check.invalid(span, field, problem.into()));
        }
        use crate::hardware::camera::recorder::FrameCompression;
        let compression = match raw
            .frame_compression
            .as_ref()
            .map(|c| (c.get_ref().as_str(), c.span()))
        {
            None | Some(("none", _)) => FrameCompression::Stored,
            Some(("fast", _)) => FrameCompression::Fast,
            Some((other, span)) => {
                return Err(check.invalid(
                    span,
                    "camera.frame_compression",
                    format!("must be \"fast\" or \"none\", got {other:?}"),
                ));
            }
        };
        Ok(CameraSettings {
            source,
            fps,
            compression,
            calibration: raw.calibration.as_ref().map(|c| base.join(c)),
        })
    }

    fn capture_request(
        check: &Checker<'_>,
        raw: &RawCamera,
        fps: f64,
    ) -> Result<crate::hardware::camera::live::CaptureRequest, RigError> {
        use crate::hardware::camera::live::{CaptureRequest, PixelLayout};
        let mut size = [None, None];
        for (slot, value, field) in [
            (0, &raw.width_px, "camera.width_px"),
            (1, &raw.height_px, "camera.height_px"),
        ] {
            if let Some(v) = value {
                if !(16..=8192).contains(v.get_ref()) {
                    return Err(check.invalid(
                        v.span(),
                        field,
                        format!("must be 16 to 8192 pixels, got {}", v.get_ref()),
                    ));
                }
                size[slot] = Some(*v.get_ref());
            }
        }
        let layout = match &raw.pixel_format {
            None => None,
            Some(code) => {
                let mut padded = [b' '; 4];
                let bytes = code.get_ref().as_bytes();
                padded[..bytes.len().min(4)].copy_from_slice(&bytes[..bytes.len().min(4)]);
                match PixelLayout::from_fourcc(&padded).filter(|_| bytes.len() <= 4) {
                    Some(layout) => Some(layout),
                    None => {
                        return Err(check.invalid(
                            code.span(),
                            "camera.pixel_format",
                            format!(
                                "must be \"GREY\", \"Y16\", \"YUYV\" or \"UYVY\" (formats \
                                 with a grey image), got {:?}",
                                code.get_ref()
                            ),
                        ));
                    }
                }
            }
        };
        Ok(CaptureRequest {
            width_px: size[0],
            height_px: size[1],
            layout,
            fps: Some(fps),
        })
    }

    fn validate_display(
        check: &Checker<'_>,
        raw: &RawDisplay,
        chain: &OpticalChain,
    ) -> Result<DisplaySpec, RigError> {
        for (value, field) in [
            (&raw.width_px, "display.width_px"),
            (&raw.height_px, "display.height_px"),
        ] {
            if !(1..=16384).contains(value.get_ref()) {
                return Err(check.invalid(
                    value.span(),
                    field,
                    format!("must be 1 to 16384 pixels, got {}", value.get_ref()),
                ));
            }
        }
        let (pitch, pitch_geometry) = pitch::validate_pitch(check, raw, chain)?;
        let refresh_hz = check.within(
            &raw.refresh_hz,
            "display.refresh_hz",
            "hertz",
            (20.0, 500.0),
        )?;
        let reference_primary = match raw.reference_primary.get_ref().as_str() {
            "R" => 0,
            "G" => 1,
            "B" => 2,
            other => {
                return Err(check.invalid(
                    raw.reference_primary.span(),
                    "display.reference_primary",
                    format!("must be \"R\", \"G\" or \"B\", got {other:?}"),
                ));
            }
        };
        let spectrum = |raw: &Spanned<RawSpectrum>, name: &str| -> Result<Spectrum, RigError> {
            let field = format!("display.primaries.{name}");
            let s = raw.get_ref();
            let result = match (s.wavelength_nm, s.peak_nm, s.fwhm_nm, &s.samples) {
                (Some(nm), None, None, None) => Spectrum::line(nm),
                (None, Some(peak), Some(fwhm), None) => {
                    Spectrum::gaussian(peak, fwhm, (fwhm / 5.0).max(SPECTRUM_STEP_NM))
                }
                (None, None, None, Some(samples)) => {
                    Spectrum::new(samples.iter().map(|p| (p[0], p[1])).collect())
                }
                _ => {
                    return Err(check.invalid(
                        raw.span(),
                        &field,
                        "give exactly one of: wavelength_nm; peak_nm and fwhm_nm; samples".into(),
                    ));
                }
            };
            result.map_err(|e| check.invalid(raw.span(), &field, e.to_string()))
        };
        let encoding = match (&raw.gamma, &raw.lut) {
            (Some(_), Some(lut)) => {
                return Err(check.invalid(
                    lut.span(),
                    "display.lut",
                    "give either display.gamma or display.lut, not both".into(),
                ));
            }
            (Some(gamma), None) => {
                let values: [f64; 3] = gamma.get_ref().as_slice().try_into().map_err(|_| {
                    check.invalid(
                        gamma.span(),
                        "display.gamma",
                        format!(
                            "must be [R, G, B], three numbers; got {} values",
                            gamma.get_ref().len()
                        ),
                    )
                })?;
                Some(
                    DisplayEncoding::gamma(values)
                        .map_err(|e| check.invalid(gamma.span(), "display.gamma", e.to_string()))?,
                )
            }
            (None, Some(lut)) => {
                let base = check.path().parent().unwrap_or(Path::new("."));
                Some(
                    DisplayEncoding::load_table(&base.join(lut.get_ref()))
                        .map_err(|e| check.invalid(lut.span(), "display.lut", e.to_string()))?,
                )
            }
            (None, None) => None,
        };
        let presenter = Self::validate_presenter(check, raw, encoding.is_some())?;
        Ok(DisplaySpec {
            encoding,
            presenter,
            width_px: *raw.width_px.get_ref(),
            height_px: *raw.height_px.get_ref(),
            pitch_arcmin: pitch,
            pitch_geometry,
            primaries: [
                spectrum(&raw.primaries.R, "R")?,
                spectrum(&raw.primaries.G, "G")?,
                spectrum(&raw.primaries.B, "B")?,
            ],
            reference_primary,
            refresh_hz,
        })
    }

    fn validate_presenter(
        check: &Checker<'_>,
        raw: &RawDisplay,
        calibrated: bool,
    ) -> Result<PresenterKind, RigError> {
        let window_only = |span: std::ops::Range<usize>, field: &str| {
            check.invalid(
                span,
                field,
                "only a window (display.presenter = \"window\") has a monitor and a photodiode patch"
                    .into(),
            )
        };
        match raw
            .presenter
            .as_ref()
            .map(|p| (p.span(), p.get_ref().as_str()))
        {
            None | Some((_, "headless")) => {
                if let Some(m) = &raw.monitor {
                    return Err(window_only(m.span(), "display.monitor"));
                }
                if let Some(p) = &raw.photodiode_px {
                    return Err(window_only(p.span(), "display.photodiode_px"));
                }
                Ok(PresenterKind::Headless)
            }
            Some((span, "window")) => {
                if !calibrated {
                    return Err(check.invalid(
                        span,
                        "display.presenter",
                        "a window shows linear-light stimuli through the display's transfer \
                         function: give display.gamma = [R, G, B] or display.lut = \"TABLE.csv\" \
                         (`accom display lut` measures one)"
                            .into(),
                    ));
                }
                let photodiode_px = match &raw.photodiode_px {
                    Some(p) if *p.get_ref() > 512 => {
                        return Err(check.invalid(
                            p.span(),
                            "display.photodiode_px",
                            format!("must be 0 to 512 pixels, got {}", p.get_ref()),
                        ));
                    }
                    Some(p) if *p.get_ref() > 0 => Some(*p.get_ref()),
                    _ => None,
                };
                let monitor = match raw.monitor.as_ref().map(|m| m.get_ref()) {
                    None => MonitorChoice::Primary,
                    Some(RawMonitor::Index(i)) => MonitorChoice::Index(*i),
                    Some(RawMonitor::Name(name)) => MonitorChoice::Name(name.clone()),
                };
                Ok(PresenterKind::Window {
                    monitor,
                    photodiode_px,
                })
            }
            Some((span, other)) => Err(check.invalid(
                span,
                "display.presenter",
                format!("must be \"headless\" or \"window\", got {other:?}"),
            )),
        }
    }

    fn validate_lens(check: &Checker<'_>, raw: &RawLens) -> Result<LensSettings, RigError> {
        let timeout_ms = check.positive(&raw.timeout_ms, "lens.timeout_ms", "milliseconds")?;
        if timeout_ms > 10_000.0 {
            return Err(check.invalid(
                raw.timeout_ms.span(),
                "lens.timeout_ms",
                format!("{timeout_ms} ms is longer than any driver needs; use at most 10000"),
            ));
        }
        let settle_ms = check.positive(&raw.settle_ms, "lens.settle_ms", "milliseconds")?;
        if settle_ms > 1000.0 {
            return Err(check.invalid(
                raw.settle_ms.span(),
                "lens.settle_ms",
                format!("{settle_ms} ms: a tunable lens settles in tens of ms; use at most 1000"),
            ));
        }
        let [upper_c, lower_c] = *raw.temperature_limits_c.get_ref();
        if !(upper_c.abs() <= 120.0 && lower_c.abs() <= 120.0 && upper_c > lower_c) {
            return Err(check.invalid(
                raw.temperature_limits_c.span(),
                "lens.temperature_limits_c",
                format!(
                    "must be [upper, lower] within ±120 °C with upper > lower, got \
                     [{upper_c}, {lower_c}]"
                ),
            ));
        }
        let drive = match raw.drive.get_ref().as_str() {
            "focal-power" => LensDrive::FocalPower,
            "current-curve" => {
                let Some(curve) = &raw.curve else {
                    return Err(check.invalid(
                        raw.drive.span(),
                        "lens.drive",
                        "\"current-curve\" needs a [lens.curve] table with the measured points"
                            .into(),
                    ));
                };
                let c = curve.get_ref();
                let points = c.points.get_ref().iter().map(|p| (p[0], p[1])).collect();
                LensDrive::CurrentCurve(
                    CurrentCurve::new(points, c.reference_c, c.d_per_c).map_err(|problem| {
                        check.invalid(c.points.span(), "lens.curve.points", problem)
                    })?,
                )
            }
            other => {
                return Err(check.invalid(
                    raw.drive.span(),
                    "lens.drive",
                    format!("unknown drive {other:?}; use \"focal-power\" or \"current-curve\""),
                ));
            }
        };
        let port = match raw.port.as_str() {
            "sim" => LensPort::Simulated,
            path => LensPort::Serial(path.to_string()),
        };
        Ok(LensSettings {
            port,
            driver: DriverConfig {
                timeout: std::time::Duration::from_secs_f64(timeout_ms / 1000.0),
                temperature_limits_c: (upper_c, lower_c),
                ..DriverConfig::default()
            },
            drive,
            settle_ms,
        })
    }

    fn validate_optics(check: &Checker<'_>, raw: &RawOptics) -> Result<OpticalChain, RigError> {
        let screen_m =
            check.positive(&raw.screen_distance_m, "optics.screen_distance_m", "metres")?;
        let tunable_m = *raw.tunable_distance_m.get_ref();
        let mut fixed = Vec::new();
        let mut positions = vec![(
            tunable_m,
            raw.tunable_distance_m.span(),
            "optics.tunable_distance_m",
        )];
        for lens in &raw.fixed_lens {
            let power = *lens.power_d.get_ref();
            if !power.is_finite() {
                return Err(check.invalid(
                    lens.power_d.span(),
                    "optics.fixed_lens.power_d",
                    "must be a finite number of dioptres".into(),
                ));
            }
            let distance = *lens.distance_m.get_ref();
            positions.push((
                distance,
                lens.distance_m.span(),
                "optics.fixed_lens.distance_m",
            ));
            fixed.push((power, distance));
        }
        for (distance, span, field) in positions {
            if !(distance.is_finite() && distance >= 0.0 && distance < screen_m) {
                return Err(check.invalid(
                    span,
                    field,
                    format!(
                        "must be between the eye (0 m) and the screen ({screen_m} m), got {distance}"
                    ),
                ));
            }
        }
        let [min_d, max_d] = *raw.tunable_range_d.get_ref();
        if !(min_d.is_finite() && max_d.is_finite() && min_d < max_d) {
            return Err(check.invalid(
                raw.tunable_range_d.span(),
                "optics.tunable_range_d",
                format!("must be [min, max] with min < max, got [{min_d}, {max_d}]"),
            ));
        }
        let chain = OpticalChain {
            screen_distance_m: screen_m,
            tunable_distance_m: tunable_m,
            tunable_range_d: (min_d, max_d),
            fixed_lenses: fixed,
        };
        // The demand must be a finite, monotonic function of the tunable power, or no
        // single lens command corresponds to a requested distance.
        let samples: Vec<f64> = (0..=400)
            .map(|i| chain.demand_d(min_d + (max_d - min_d) * f64::from(i) / 400.0))
            .collect();
        let monotonic =
            samples.windows(2).all(|w| w[1] < w[0]) || samples.windows(2).all(|w| w[1] > w[0]);
        if samples.iter().any(|d| !d.is_finite()) || !monotonic {
            return Err(check.invalid(
                raw.tunable_range_d.span(),
                "optics.tunable_range_d",
                "within this range the chain forms an image at a lens or the eye (the demand \
                 jumps through infinity); narrow the range or move the lenses"
                    .into(),
            ));
        }
        Ok(chain)
    }
}

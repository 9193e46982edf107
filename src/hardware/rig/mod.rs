//! Rig descriptions (`hardware/*.toml`): the optical chain from the screen to the eye and
//! how the tunable lens is driven, so a session asks for "stimulus at 2.1 D" and the rig
//! computes the lens command.
//!
//! Paraxial thin-lens model. Distances are measured from the eye's entrance pupil toward
//! the screen. A stimulus at demand `A` dioptres needs `A` dioptres of accommodation: the
//! light reaching the eye has vergence `−A` (so a positive demand is nearer, as in the
//! study's `delta_d`).
//!
//! Still four jobs in one file (the schema and validation of every section but
//! `[subject]`, the optical chain, the current curve and `CalibratedLens`); splitting them
//! is the architecture issue's next step. The errors (`error.rs`), the field checks
//! (`fields.rs`) and the `[subject]` section (`subject.rs`) are apart.

mod error;
pub mod subject;

pub use error::RigError;

/// The rig file's field checks (shared with every config file's reader).
pub(crate) type Checker<'a> = crate::base::fields::Fields<'a, RigError>;

use std::borrow::BorrowMut;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::hardware::display::encoding::DisplayEncoding;
use crate::hardware::optotune::{DriveReading, DriverConfig, Optotune};
use crate::hardware::{DeviceError, FocusLens};
use crate::optics::Spectrum;

// ---- raw file format ------------------------------------------------------------------

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRig {
    name: String,
    #[serde(default)]
    description: String,
    lens: RawLens,
    optics: RawOptics,
    display: Option<RawDisplay>,
    camera: Option<RawCamera>,
    /// The simulated subject (only the simulated rig has one).
    subject: Option<subject::RawSubject>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    /// `"sim"` (the simulated autorefractor), `"clip"` (recorded frames played as a live
    /// camera) or a V4L2 device such as `/dev/video0`.
    source: Spanned<String>,
    /// With `source = "clip"`: the directory of frames, relative to the rig file.
    #[serde(default)]
    clip: Option<Spanned<String>>,
    /// A device's capture size (default: what the driver is set to).
    #[serde(default)]
    width_px: Option<Spanned<usize>>,
    #[serde(default)]
    height_px: Option<Spanned<usize>>,
    /// A device's pixel format: `"GREY"`, `"Y16"`, `"YUYV"` or `"UYVY"`.
    #[serde(default)]
    pixel_format: Option<Spanned<String>>,
    /// How recorded frames are stored: `"none"` (stored PNG, the default: extraction at
    /// the detector's speed) or `"fast"` (deflate: about 57 % of the disk, extraction
    /// about 1.7× slower).
    #[serde(default)]
    frame_compression: Option<Spanned<String>>,
    #[serde(default = "default_fps")]
    fps: Spanned<f64>,
    /// Capture format of the simulated autorefractor: `"vga"` (640×480) or `"ntsc"` (720×480).
    #[serde(default)]
    format: Option<Spanned<String>>,
    /// Seed of the simulated eye's appearance.
    #[serde(default)]
    appearance_seed: u64,
    /// `accom calibrate` output for this camera, relative to the rig file; `accom extract`
    /// uses it for sessions recorded on this rig.
    #[serde(default)]
    calibration: Option<String>,
}

fn default_fps() -> Spanned<f64> {
    Spanned::new(0..0, 30.0)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisplay {
    width_px: Spanned<usize>,
    height_px: Spanned<usize>,
    pitch_arcmin: Spanned<f64>,
    /// The primary the eye focuses at ("R", "G" or "B").
    #[serde(default = "default_reference")]
    reference_primary: Spanned<String>,
    /// Refresh rate: a shown image becomes visible at the next refresh.
    #[serde(default = "default_refresh_hz")]
    refresh_hz: Spanned<f64>,
    /// Transfer function: a gamma per primary [R, G, B] ...
    gamma: Option<Spanned<Vec<f64>>>,
    /// ... or a measured table (`code,R,G,B`), relative to the rig file.
    lut: Option<Spanned<String>>,
    /// "headless" (nothing on screen: the simulated rig) or "window" (full screen).
    #[serde(default)]
    presenter: Option<Spanned<String>>,
    /// The window's monitor: an index in the X server's list or its RandR name.
    #[serde(default)]
    monitor: Option<Spanned<RawMonitor>>,
    /// Side of the photodiode patch in the top-left corner, pixels (0 or absent: none).
    #[serde(default)]
    photodiode_px: Option<Spanned<usize>>,
    primaries: RawPrimaries,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RawMonitor {
    Index(usize),
    Name(String),
}

fn default_refresh_hz() -> Spanned<f64> {
    Spanned::new(0..0, 60.0)
}

fn default_reference() -> Spanned<String> {
    Spanned::new(0..0, "G".to_string())
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(non_snake_case)]
struct RawPrimaries {
    R: Spanned<RawSpectrum>,
    G: Spanned<RawSpectrum>,
    B: Spanned<RawSpectrum>,
}

/// One wavelength, a Gaussian line, or measured samples.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpectrum {
    wavelength_nm: Option<f64>,
    peak_nm: Option<f64>,
    fwhm_nm: Option<f64>,
    /// `[[nm, weight], ...]`, e.g. spectroradiometer readings.
    samples: Option<Vec<[f64; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLens {
    /// Serial port path, or `"sim"` for the Lens Driver 4 emulator.
    port: String,
    #[serde(default = "default_timeout_ms")]
    timeout_ms: Spanned<f64>,
    /// `"focal-power"` (the driver's own calibrated mode) or `"current-curve"`.
    drive: Spanned<String>,
    /// Upper and lower temperature limits for focal-power mode, °C.
    #[serde(default = "default_temperature_limits")]
    temperature_limits_c: Spanned<[f64; 2]>,
    /// Time the lens needs to settle after a step; a session sends a lens change this much
    /// before the stimulus onset it belongs to.
    #[serde(default = "default_settle_ms")]
    settle_ms: Spanned<f64>,
    curve: Option<Spanned<RawCurve>>,
}

fn default_settle_ms() -> Spanned<f64> {
    // The EL-10-30 settles in about 15 ms after a step (reference/optotune §6); margin.
    Spanned::new(0..0, 25.0)
}

fn default_timeout_ms() -> Spanned<f64> {
    Spanned::new(0..0, 200.0)
}

fn default_temperature_limits() -> Spanned<[f64; 2]> {
    Spanned::new(0..0, [45.0, 15.0])
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCurve {
    /// Temperature at which `points` were measured.
    reference_c: f64,
    /// Change of power with lens temperature at a fixed current (D/°C).
    d_per_c: f64,
    /// `[current_ma, power_d]` pairs, measured.
    points: Spanned<Vec<[f64; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOptics {
    screen_distance_m: Spanned<f64>,
    tunable_distance_m: Spanned<f64>,
    /// Usable range of the tunable lens's own power (min, max), D.
    tunable_range_d: Spanned<[f64; 2]>,
    #[serde(default)]
    fixed_lens: Vec<RawFixedLens>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFixedLens {
    power_d: Spanned<f64>,
    distance_m: Spanned<f64>,
}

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
    pub pitch_arcmin: f64,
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

/// Which monitor a window goes on.
#[derive(Debug, Clone, PartialEq)]
pub enum MonitorChoice {
    /// The X server's primary monitor (or its first).
    Primary,
    Index(usize),
    Name(String),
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

#[derive(Debug, Clone, PartialEq)]
pub enum LensDrive {
    /// The driver's focal-power mode (lens EEPROM calibration, temperature compensated).
    FocalPower,
    /// Current mode through a measured current→power curve.
    CurrentCurve(CurrentCurve),
}

/// A measured current→power curve with a temperature coefficient.
#[derive(Debug, Clone, PartialEq)]
pub struct CurrentCurve {
    /// (current_ma, power_d), increasing in current and strictly monotonic in power.
    points: Vec<(f64, f64)>,
    reference_c: f64,
    d_per_c: f64,
}

impl CurrentCurve {
    /// Builds a curve; points must be finite, increasing in current, monotonic in power.
    pub fn new(points: Vec<(f64, f64)>, reference_c: f64, d_per_c: f64) -> Result<Self, String> {
        if points.len() < 2 {
            return Err("needs at least two [current_ma, power_d] points".into());
        }
        if points.iter().any(|(i, p)| !i.is_finite() || !p.is_finite()) {
            return Err("every point must be a finite number".into());
        }
        if !reference_c.is_finite() || !d_per_c.is_finite() {
            return Err("reference_c and d_per_c must be finite".into());
        }
        if points.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err("currents must increase from point to point".into());
        }
        let rising = points[1].1 > points[0].1;
        if points
            .windows(2)
            .any(|w| (w[1].1 > w[0].1) != rising || w[1].1 == w[0].1)
        {
            return Err(
                "power must change monotonically with current (one current per power)".into(),
            );
        }
        Ok(CurrentCurve {
            points,
            reference_c,
            d_per_c,
        })
    }

    /// Power at a current and lens temperature (linear between measured points).
    pub fn power_d(&self, current_ma: f64, temperature_c: f64) -> f64 {
        interpolate(&self.points, current_ma) + self.d_per_c * (temperature_c - self.reference_c)
    }

    /// Current that gives `power_d` at `temperature_c`.
    pub fn current_ma(&self, power_d: f64, temperature_c: f64) -> Result<f64, RigError> {
        let at_reference = power_d - self.d_per_c * (temperature_c - self.reference_c);
        let swapped: Vec<(f64, f64)> = if self.points[1].1 > self.points[0].1 {
            self.points.iter().map(|&(i, p)| (p, i)).collect()
        } else {
            self.points.iter().rev().map(|&(i, p)| (p, i)).collect()
        };
        let (lo, hi) = (swapped[0].0, swapped[swapped.len() - 1].0);
        if !(lo..=hi).contains(&at_reference) {
            let shift = self.d_per_c * (temperature_c - self.reference_c);
            return Err(RigError::OffCurve {
                power_d,
                min_d: lo + shift,
                max_d: hi + shift,
                temperature_c,
            });
        }
        Ok(interpolate(&swapped, at_reference))
    }
}

/// Piecewise-linear interpolation in a table sorted by x, extrapolating the end segments.
fn interpolate(table: &[(f64, f64)], x: f64) -> f64 {
    let i = table
        .windows(2)
        .position(|w| x <= w[1].0)
        .unwrap_or(table.len() - 2);
    let ((x0, y0), (x1, y1)) = (table[i], table[i + 1]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

/// Thin lenses between the screen and the eye.
#[derive(Debug, Clone, PartialEq)]
pub struct OpticalChain {
    pub screen_distance_m: f64,
    pub tunable_distance_m: f64,
    /// Usable tunable-lens power (min, max).
    pub tunable_range_d: (f64, f64),
    /// (power_d, distance_m) of each fixed lens.
    pub fixed_lenses: Vec<(f64, f64)>,
}

/// One element of the chain during a trace.
struct Element {
    distance_m: f64,
    power_d: f64,
}

impl OpticalChain {
    /// Elements ordered from the screen toward the eye, with the tunable lens at `power_d`.
    fn elements(&self, tunable_power_d: f64) -> Vec<Element> {
        let mut elements: Vec<Element> = self
            .fixed_lenses
            .iter()
            .map(|&(power_d, distance_m)| Element {
                distance_m,
                power_d,
            })
            .collect();
        elements.push(Element {
            distance_m: self.tunable_distance_m,
            power_d: tunable_power_d,
        });
        elements.sort_by(|a, b| b.distance_m.total_cmp(&a.distance_m));
        elements
    }

    /// Ray-transfer (ABCD) matrix from the screen to the eye's entrance pupil.
    fn system_matrix(&self, tunable_power_d: f64) -> [[f64; 2]; 2] {
        let multiply = |a: [[f64; 2]; 2], b: [[f64; 2]; 2]| {
            [
                [
                    a[0][0] * b[0][0] + a[0][1] * b[1][0],
                    a[0][0] * b[0][1] + a[0][1] * b[1][1],
                ],
                [
                    a[1][0] * b[0][0] + a[1][1] * b[1][0],
                    a[1][0] * b[0][1] + a[1][1] * b[1][1],
                ],
            ]
        };
        let travel = |d: f64| [[1.0, d], [0.0, 1.0]];
        let lens = |p: f64| [[1.0, 0.0], [-p, 1.0]];
        let mut m = [[1.0, 0.0], [0.0, 1.0]];
        let mut position_m = self.screen_distance_m;
        for element in self.elements(tunable_power_d) {
            m = multiply(travel(position_m - element.distance_m), m);
            m = multiply(lens(element.power_d), m);
            position_m = element.distance_m;
        }
        multiply(travel(position_m), m)
    }

    /// Accommodative demand (D) of the screen seen through the chain.
    ///
    /// A ray leaving a screen point at angle `u` reaches the eye at height `B·u` and angle
    /// `D·u`, as if it came from `B/D` metres in front of the eye: the demand is `D/B`.
    pub fn demand_d(&self, tunable_power_d: f64) -> f64 {
        let m = self.system_matrix(tunable_power_d);
        m[1][1] / m[0][1]
    }

    /// Angular magnification of the screen through the chain, relative to the naked eye.
    /// A chief ray through the pupil centre leaves the screen at angle −y·A/B and reaches
    /// the eye at −y/B (det = 1), so the screen subtends `screen_distance / B` times more.
    pub fn magnification(&self, tunable_power_d: f64) -> f64 {
        self.screen_distance_m / self.system_matrix(tunable_power_d)[0][1]
    }

    /// How much to magnify an image shown at tunable power `to_d` so that its retinal size
    /// is what it was at `from_d` (Real Change trials).
    pub fn retinal_size_scale(&self, from_d: f64, to_d: f64) -> f64 {
        self.magnification(from_d) / self.magnification(to_d)
    }

    /// The demands the rig can present (min, max).
    pub fn reachable_range_d(&self) -> (f64, f64) {
        let (lo, hi) = self.tunable_range_d;
        let (a, b) = (self.demand_d(lo), self.demand_d(hi));
        (a.min(b), a.max(b))
    }

    /// Tunable-lens power that puts the stimulus at `demand_d`, or why it cannot be done.
    /// `what` names the request (e.g. the trial) in the error.
    pub fn tunable_power_for(&self, what: &str, demand_d: f64) -> Result<f64, RigError> {
        let (min_d, max_d) = self.reachable_range_d();
        if !demand_d.is_finite() || demand_d < min_d - 1e-9 || demand_d > max_d + 1e-9 {
            return Err(RigError::Unreachable {
                what: what.to_string(),
                demand_d,
                min_d,
                max_d,
            });
        }
        // Demand is monotonic in tunable power over the range (checked at validation).
        let (mut lo, mut hi) = self.tunable_range_d;
        let rising = self.demand_d(hi) > self.demand_d(lo);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if (self.demand_d(mid) < demand_d) == rising {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Ok(0.5 * (lo + hi))
    }

    /// Checks a list of requests (e.g. every trial of a protocol) before anything runs.
    pub fn check_reachable<'a>(
        &self,
        requests: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<(), RigError> {
        for (what, demand_d) in requests {
            self.tunable_power_for(what, demand_d)?;
        }
        Ok(())
    }
}

// ---- loading and validation -----------------------------------------------------------

impl Rig {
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
        let raw: RawRig = toml::from_str(text).map_err(|e| RigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let check = Checker::new(path, text);
        let lens = Self::validate_lens(&check, &raw.lens)?;
        let chain = Self::validate_optics(&check, &raw.optics)?;
        let display = raw
            .display
            .as_ref()
            .map(|d| Self::validate_display(&check, d))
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

    fn validate_display(check: &Checker<'_>, raw: &RawDisplay) -> Result<DisplaySpec, RigError> {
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
        let pitch = check.within(
            &raw.pitch_arcmin,
            "display.pitch_arcmin",
            "arcmin",
            (0.05, 60.0),
        )?;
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

// ---- the lens as the session uses it --------------------------------------------------

/// What the rig did to put a stimulus at a distance, for the journal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensSetting {
    pub demand_d: f64,
    pub tunable_power_d: f64,
    pub reading: DriveReading,
    pub temperature_c: Option<f64>,
    pub magnification: f64,
}

/// The Optotune driver with the rig's calibration: speaks in stimulus distances. Holds
/// the driver owned (a session) or borrowed (a one-off command).
pub struct CalibratedLens<D: BorrowMut<Optotune> = Optotune> {
    driver: D,
    drive: LensDrive,
    chain: OpticalChain,
}

impl<D: BorrowMut<Optotune>> CalibratedLens<D> {
    pub fn new(driver: D, drive: LensDrive, chain: OpticalChain) -> Self {
        CalibratedLens {
            driver,
            drive,
            chain,
        }
    }

    pub fn driver(&mut self) -> &mut Optotune {
        self.driver.borrow_mut()
    }

    pub fn chain(&self) -> &OpticalChain {
        &self.chain
    }

    /// Puts the stimulus at `demand_d` dioptres; `what` names the request in errors.
    pub fn set_stimulus_d(&mut self, what: &str, demand_d: f64) -> Result<LensSetting, RigError> {
        let tunable_power_d = self.chain.tunable_power_for(what, demand_d)?;
        let (reading, temperature_c) = self.drive_tunable(tunable_power_d)?;
        Ok(LensSetting {
            demand_d,
            tunable_power_d,
            reading,
            temperature_c,
            magnification: self.chain.magnification(tunable_power_d),
        })
    }

    fn drive_tunable(&mut self, power_d: f64) -> Result<(DriveReading, Option<f64>), RigError> {
        match &self.drive {
            LensDrive::FocalPower => {
                Ok((self.driver.borrow_mut().set_focal_power_d(power_d)?, None))
            }
            LensDrive::CurrentCurve(curve) => {
                let driver = self.driver.borrow_mut();
                let temperature_c = driver.lens_temperature_c()?;
                let at_c = temperature_c.unwrap_or(curve.reference_c);
                let current_ma = curve.current_ma(power_d, at_c)?;
                let mut reading = driver.set_current_ma(current_ma)?;
                reading.power_d = Some(curve.power_d(reading.current_ma, at_c));
                Ok((reading, temperature_c))
            }
        }
    }
}

impl<D: BorrowMut<Optotune>> FocusLens for CalibratedLens<D> {
    fn set_power_d(&mut self, power_d: f64) -> Result<f64, DeviceError> {
        match self.drive_tunable(power_d) {
            Ok((reading, _)) => Ok(reading.power_d.unwrap_or(power_d)),
            Err(RigError::Device(e)) => Err(e),
            Err(other) => Err(DeviceError::OutOfRange {
                device: "tunable lens".into(),
                attempted: other.to_string(),
                value: power_d,
                min: self.chain.tunable_range_d.0,
                max: self.chain.tunable_range_d.1,
                unit: "D",
            }),
        }
    }

    fn temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        self.driver().lens_temperature_c()
    }

    fn go_safe(&mut self) -> Result<(), DeviceError> {
        self.driver().go_to_safe_state()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain_at_eye(screen_m: f64, fixed: f64) -> OpticalChain {
        OpticalChain {
            screen_distance_m: screen_m,
            tunable_distance_m: 0.0,
            tunable_range_d: (-5.0, 15.0),
            fixed_lenses: vec![(fixed, 0.0)],
        }
    }

    #[test]
    fn lenses_at_the_eye_add_their_powers() {
        // Screen at 1 m, lenses at the eye: demand = 1/s − (P_fixed + P_tunable).
        let chain = chain_at_eye(1.0, -10.0);
        assert!((chain.demand_d(0.0) - 11.0).abs() < 1e-12);
        assert!((chain.demand_d(10.5) - 0.5).abs() < 1e-12);
        assert!((chain.magnification(0.0) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn vergence_propagates_over_distance() {
        // A +5 D lens 0.1 m in front of the eye, screen at 1 m: the screen's vergence at the
        // lens is −1/0.9, after it 5 − 1.111 = 3.889 D, converging to a point 0.2571 m
        // beyond the lens, i.e. 0.1571 m behind the eye: demand −1/0.1571 = −6.364 D.
        let chain = OpticalChain {
            screen_distance_m: 1.0,
            tunable_distance_m: 0.1,
            tunable_range_d: (0.0, 6.0),
            fixed_lenses: vec![],
        };
        let v = 5.0 - 1.0 / 0.9;
        let expected = -v / (1.0 - 0.1 * v);
        assert!((chain.demand_d(5.0) - expected).abs() < 1e-9);
        // Spectacle magnification of a thin lens at distance h: 1/(1 − h·P) over the
        // distance-corrected view; with the screen at finite distance it is s/B.
        let m = chain.magnification(5.0);
        let b = (1.0 - 0.1 * 5.0) * 0.9 + 0.1;
        assert!((m - 1.0 / b).abs() < 1e-9);
    }

    #[test]
    fn tunable_power_inverts_demand() {
        let chain = OpticalChain {
            screen_distance_m: 1.2,
            tunable_distance_m: 0.015,
            tunable_range_d: (-2.0, 14.0),
            fixed_lenses: vec![(-10.0, 0.03)],
        };
        let (min, max) = chain.reachable_range_d();
        for demand in [min, -1.0, 0.0, 1.5, 2.9, max] {
            let p = chain.tunable_power_for("test", demand).unwrap();
            assert!((chain.demand_d(p) - demand).abs() < 1e-9, "{demand}");
        }
    }

    #[test]
    fn unreachable_demand_names_the_request_and_the_range() {
        let chain = chain_at_eye(1.0, -10.0);
        let err = chain
            .check_reachable([("trial 3", 1.0), ("trial 17 (real-change +1.4 D)", 30.0)])
            .unwrap_err();
        let text = err.to_string();
        assert!(text.contains("trial 17 (real-change +1.4 D)"), "{text}");
        assert!(
            text.contains("30.00 D") && text.contains("-4.00 to 16.00 D"),
            "{text}"
        );
    }

    #[test]
    fn current_curve_interpolates_and_inverts_with_temperature() {
        let curve =
            CurrentCurve::new(vec![(0.0, 0.0), (100.0, 5.0), (200.0, 9.0)], 30.0, 0.04).unwrap();
        assert!((curve.power_d(50.0, 30.0) - 2.5).abs() < 1e-12);
        assert!((curve.power_d(150.0, 40.0) - 7.4).abs() < 1e-12);
        let i = curve.current_ma(7.4, 40.0).unwrap();
        assert!((i - 150.0).abs() < 1e-9);
        assert!(matches!(
            curve.current_ma(12.0, 30.0),
            Err(RigError::OffCurve { .. })
        ));
        assert!(CurrentCurve::new(vec![(0.0, 0.0), (10.0, 1.0), (20.0, 0.5)], 30.0, 0.0).is_err());
        assert!(CurrentCurve::new(vec![(0.0, 0.0)], 30.0, 0.0).is_err());
        assert!(CurrentCurve::new(vec![(0.0, 0.0), (0.0, 1.0)], 30.0, 0.0).is_err());
    }
}

//! The rig file as written: serde structs with spans (for errors that name the line) and
//! no unknown fields. `super` validates each section into typed values.

use serde::Deserialize;
use toml::Spanned;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRig {
    pub(super) name: String,
    #[serde(default)]
    pub(super) description: String,
    pub(super) lens: RawLens,
    pub(super) optics: RawOptics,
    pub(super) display: Option<RawDisplay>,
    pub(super) camera: Option<RawCamera>,
    /// The simulated subject (only the simulated rig has one).
    pub(super) subject: Option<super::subject::RawSubject>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCamera {
    /// `"sim"` (the simulated autorefractor), `"clip"` (recorded frames played as a live
    /// camera) or a V4L2 device such as `/dev/video0`.
    pub(super) source: Spanned<String>,
    /// With `source = "clip"`: the directory of frames, relative to the rig file.
    #[serde(default)]
    pub(super) clip: Option<Spanned<String>>,
    /// A device's capture size (default: what the driver is set to).
    #[serde(default)]
    pub(super) width_px: Option<Spanned<usize>>,
    #[serde(default)]
    pub(super) height_px: Option<Spanned<usize>>,
    /// A device's pixel format: `"GREY"`, `"Y16"`, `"YUYV"` or `"UYVY"`.
    #[serde(default)]
    pub(super) pixel_format: Option<Spanned<String>>,
    /// How recorded frames are stored: `"none"` (stored PNG, the default: extraction at
    /// the detector's speed) or `"fast"` (deflate: about 57 % of the disk, extraction
    /// about 1.7× slower).
    #[serde(default)]
    pub(super) frame_compression: Option<Spanned<String>>,
    #[serde(default = "default_fps")]
    pub(super) fps: Spanned<f64>,
    /// Capture format of the simulated autorefractor: `"vga"` (640×480) or `"ntsc"` (720×480).
    #[serde(default)]
    pub(super) format: Option<Spanned<String>>,
    /// Seed of the simulated eye's appearance.
    #[serde(default)]
    pub(super) appearance_seed: u64,
    /// `accom calibrate` output for this camera, relative to the rig file; `accom extract`
    /// uses it for sessions recorded on this rig.
    #[serde(default)]
    pub(super) calibration: Option<String>,
}

fn default_fps() -> Spanned<f64> {
    Spanned::new(0..0, 30.0)
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDisplay {
    pub(super) width_px: Spanned<usize>,
    pub(super) height_px: Spanned<usize>,
    pub(super) pitch_arcmin: Spanned<f64>,
    /// Where `pitch_arcmin` was measured: "through-lenses" (the angle the eye sees; the
    /// default) or "at-screen" (then `viewed_at_d` is needed: `pitch.rs`).
    #[serde(default)]
    pub(super) pitch_measured: Option<Spanned<String>>,
    #[serde(default)]
    pub(super) viewed_at_d: Option<Spanned<f64>>,
    /// The primary the eye focuses at ("R", "G" or "B").
    #[serde(default = "default_reference")]
    pub(super) reference_primary: Spanned<String>,
    /// Refresh rate: a shown image becomes visible at the next refresh.
    #[serde(default = "default_refresh_hz")]
    pub(super) refresh_hz: Spanned<f64>,
    /// Transfer function: a gamma per primary [R, G, B] ...
    pub(super) gamma: Option<Spanned<Vec<f64>>>,
    /// ... or a measured table (`code,R,G,B`), relative to the rig file.
    pub(super) lut: Option<Spanned<String>>,
    /// "headless" (nothing on screen: the simulated rig) or "window" (full screen).
    #[serde(default)]
    pub(super) presenter: Option<Spanned<String>>,
    /// The window's monitor: an index in the X server's list or its RandR name.
    #[serde(default)]
    pub(super) monitor: Option<Spanned<RawMonitor>>,
    /// Side of the photodiode patch in the top-left corner, pixels (0 or absent: none).
    #[serde(default)]
    pub(super) photodiode_px: Option<Spanned<usize>>,
    pub(super) primaries: RawPrimaries,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub(super) enum RawMonitor {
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
pub(super) struct RawPrimaries {
    pub(super) R: Spanned<RawSpectrum>,
    pub(super) G: Spanned<RawSpectrum>,
    pub(super) B: Spanned<RawSpectrum>,
}

/// One wavelength, a Gaussian line, or measured samples.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSpectrum {
    pub(super) wavelength_nm: Option<f64>,
    pub(super) peak_nm: Option<f64>,
    pub(super) fwhm_nm: Option<f64>,
    /// `[[nm, weight], ...]`, e.g. spectroradiometer readings.
    pub(super) samples: Option<Vec<[f64; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLens {
    /// Serial port path, or `"sim"` for the Lens Driver 4 emulator.
    pub(super) port: String,
    #[serde(default = "default_timeout_ms")]
    pub(super) timeout_ms: Spanned<f64>,
    /// `"focal-power"` (the driver's own calibrated mode) or `"current-curve"`.
    pub(super) drive: Spanned<String>,
    /// Upper and lower temperature limits for focal-power mode, °C.
    #[serde(default = "default_temperature_limits")]
    pub(super) temperature_limits_c: Spanned<[f64; 2]>,
    /// Time the lens needs to settle after a step; a session sends a lens change this much
    /// before the stimulus onset it belongs to.
    #[serde(default = "default_settle_ms")]
    pub(super) settle_ms: Spanned<f64>,
    pub(super) curve: Option<Spanned<RawCurve>>,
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
pub(super) struct RawCurve {
    /// Temperature at which `points` were measured.
    pub(super) reference_c: f64,
    /// Change of power with lens temperature at a fixed current (D/°C).
    pub(super) d_per_c: f64,
    /// `[current_ma, power_d]` pairs, measured.
    pub(super) points: Spanned<Vec<[f64; 2]>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawOptics {
    pub(super) screen_distance_m: Spanned<f64>,
    pub(super) tunable_distance_m: Spanned<f64>,
    /// Usable range of the tunable lens's own power (min, max), D.
    pub(super) tunable_range_d: Spanned<[f64; 2]>,
    #[serde(default)]
    pub(super) fixed_lens: Vec<RawFixedLens>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFixedLens {
    pub(super) power_d: Spanned<f64>,
    pub(super) distance_m: Spanned<f64>,
}

//! The rig file's `[subject]` section: as written, and validated into the parameters the
//! simulated subject (`simulation::subject`) runs on.

use serde::Deserialize;
use toml::Spanned;

use super::error::{Checker, RigError};

/// A validated simulated subject.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectParams {
    /// Spherical equivalent at zero accommodation.
    pub refraction_d: f64,
    pub cylinder_d: f64,
    pub axis_deg: f64,
    pub tonic_d: f64,
    pub gain: f64,
    pub latency_s: (f64, f64),
    pub tau_s: (f64, f64),
    /// Retinal contrast at which a cue has half its weight.
    pub contrast_threshold: f64,
    pub microfluctuation_rms_d: f64,
    pub microfluctuation_per_d: f64,
    pub pupil_mm: f64,
    pub pupil_mm_per_d: f64,
    pub hippus_mm: f64,
    pub blinks_per_min: f64,
    pub blink_s: (f64, f64),
    pub saccades_per_min: f64,
    pub blank_tau_s: f64,
    pub break_rest_s: f64,
    /// In a forced choice between two images, the logistic slope of the chance of choosing
    /// the first in the difference of their depth agreements (`simulation::depth_judgement`).
    pub depth_sensitivity: f64,
    pub choice_s: f64,
    /// How the eye weighs its cues to focus.
    pub cues: CueWeights,
    /// How the eye weighs its visual field: `None`, the whole image alike; `Some(e2_deg)`,
    /// each point by the cortical area given to it, (1 + eccentricity / e2)⁻² from the
    /// image's centre, where the fixation is (`simulation::retina`).
    pub central_field_e2_deg: Option<f64>,
}

/// The simulated eye's cues to focus (`[subject.cues]`): each cue's share of the drive
/// when it is fully reliable (the shares sum to 1), and how the eye weighs the display's
/// primaries into luminance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CueWeights {
    /// Even-error cue: the luminance contrast change the eye's own microfluctuations
    /// produce (hill-climbing).
    pub blur: f64,
    /// Odd-error cue from the S cones against L+M (blue primary against red and green).
    pub s_vs_lm: f64,
    /// Odd-error cue from the L cones against M (red primary against green).
    pub l_vs_m: f64,
    /// The primaries' (R, G, B) shares of the display's white luminance, summing to 1.
    pub luminance: [f64; 3],
}

/// The shares an eye with these cue weights starts from (see `hardware/sim-rig.toml` for
/// their sources).
pub const DEFAULT_CUE_WEIGHTS: CueWeights = CueWeights {
    blur: 0.15,
    s_vs_lm: 0.5,
    l_vs_m: 0.35,
    luminance: [0.2126, 0.7152, 0.0722],
};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSubject {
    refraction_d: Spanned<f64>,
    #[serde(default = "zero")]
    cylinder_d: Spanned<f64>,
    #[serde(default = "zero")]
    axis_deg: Spanned<f64>,
    tonic_d: Spanned<f64>,
    gain: Spanned<f64>,
    latency_s: Spanned<[f64; 2]>,
    tau_s: Spanned<[f64; 2]>,
    /// Retinal RMS contrast at which the signal has half its weight.
    contrast_threshold: Spanned<f64>,
    microfluctuation_rms_d: Spanned<f64>,
    /// Growth of the microfluctuation RMS per dioptre of accommodation.
    microfluctuation_per_d: Spanned<f64>,
    pupil_mm: Spanned<f64>,
    pupil_mm_per_d: Spanned<f64>,
    hippus_mm: Spanned<f64>,
    blinks_per_min: Spanned<f64>,
    blink_s: Spanned<[f64; 2]>,
    saccades_per_min: Spanned<f64>,
    /// Time constant of the drift toward the tonic level in a uniform field.
    blank_tau_s: Spanned<f64>,
    /// How long the subject rests at a break before pressing the key.
    break_rest_s: Spanned<f64>,
    /// In a forced choice, how strongly a difference in two images' depth agreement moves
    /// the answer (default `DEFAULT_DEPTH_SENSITIVITY`).
    #[serde(default = "default_depth_sensitivity")]
    depth_sensitivity: Spanned<f64>,
    /// How long the subject takes to answer a choice.
    #[serde(default = "default_choice_s")]
    choice_s: Spanned<f64>,
    /// The cues to focus and their weights (default `DEFAULT_CUE_WEIGHTS`).
    #[serde(default)]
    cues: Option<Spanned<RawCues>>,
    /// Weigh the visual field by cortical magnification with this E2, degrees (default:
    /// the whole image alike).
    #[serde(default)]
    central_field_e2_deg: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCues {
    blur: Spanned<f64>,
    s_vs_lm: Spanned<f64>,
    l_vs_m: Spanned<f64>,
    luminance: Spanned<[f64; 3]>,
}

/// The depth sensitivity a subject starts from (assumed: it makes a difference in agreement
/// of 0.27, ln 3 / 4, a 75 % choice; no published measure of it was found).
pub const DEFAULT_DEPTH_SENSITIVITY: f64 = 4.0;

fn default_depth_sensitivity() -> Spanned<f64> {
    Spanned::new(0..0, DEFAULT_DEPTH_SENSITIVITY)
}

fn default_choice_s() -> Spanned<f64> {
    Spanned::new(0..0, 0.8)
}

fn zero() -> Spanned<f64> {
    Spanned::new(0..0, 0.0)
}

impl RawSubject {
    pub(crate) fn validate(&self, check: &Checker<'_>) -> Result<SubjectParams, RigError> {
        let within = |v: &Spanned<f64>, field: &str, lo: f64, hi: f64, unit: &str| {
            let x = *v.get_ref();
            if x.is_finite() && (lo..=hi).contains(&x) {
                Ok(x)
            } else {
                Err(check.invalid(
                    v.span(),
                    &format!("subject.{field}"),
                    format!("must be {lo} to {hi} {unit}, got {x}"),
                ))
            }
        };
        let range = |v: &Spanned<[f64; 2]>, field: &str, lo: f64, hi: f64| {
            let [a, b] = *v.get_ref();
            if a.is_finite() && b.is_finite() && lo <= a && a <= b && b <= hi {
                Ok((a, b))
            } else {
                Err(check.invalid(
                    v.span(),
                    &format!("subject.{field}"),
                    format!(
                        "must be [min, max] seconds with {lo} ≤ min ≤ max ≤ {hi}, got [{a}, {b}]"
                    ),
                ))
            }
        };
        Ok(SubjectParams {
            refraction_d: within(&self.refraction_d, "refraction_d", -10.0, 10.0, "D")?,
            cylinder_d: within(&self.cylinder_d, "cylinder_d", -4.0, 0.0, "D")?,
            axis_deg: within(&self.axis_deg, "axis_deg", 0.0, 180.0, "degrees")?,
            tonic_d: within(&self.tonic_d, "tonic_d", 0.0, 3.0, "D")?,
            gain: within(&self.gain, "gain", 0.0, 1.5, "")?,
            latency_s: range(&self.latency_s, "latency_s", 0.0, 2.0)?,
            tau_s: range(&self.tau_s, "tau_s", 0.01, 3.0)?,
            contrast_threshold: within(
                &self.contrast_threshold,
                "contrast_threshold",
                1e-4,
                1.0,
                "",
            )?,
            microfluctuation_rms_d: within(
                &self.microfluctuation_rms_d,
                "microfluctuation_rms_d",
                0.0,
                1.0,
                "D",
            )?,
            microfluctuation_per_d: within(
                &self.microfluctuation_per_d,
                "microfluctuation_per_d",
                0.0,
                0.5,
                "D per D",
            )?,
            pupil_mm: within(&self.pupil_mm, "pupil_mm", 2.0, 8.0, "mm")?,
            pupil_mm_per_d: within(&self.pupil_mm_per_d, "pupil_mm_per_d", -1.5, 0.0, "mm/D")?,
            hippus_mm: within(&self.hippus_mm, "hippus_mm", 0.0, 1.0, "mm")?,
            blinks_per_min: within(
                &self.blinks_per_min,
                "blinks_per_min",
                0.0,
                60.0,
                "per minute",
            )?,
            blink_s: range(&self.blink_s, "blink_s", 0.05, 1.5)?,
            saccades_per_min: within(
                &self.saccades_per_min,
                "saccades_per_min",
                0.0,
                120.0,
                "per minute",
            )?,
            blank_tau_s: within(&self.blank_tau_s, "blank_tau_s", 0.01, 100.0, "s")?,
            break_rest_s: within(&self.break_rest_s, "break_rest_s", 0.0, 3600.0, "s")?,
            depth_sensitivity: within(
                &self.depth_sensitivity,
                "depth_sensitivity",
                0.0,
                100.0,
                "per unit of agreement",
            )?,
            choice_s: within(&self.choice_s, "choice_s", 0.0, 60.0, "s")?,
            cues: match &self.cues {
                None => DEFAULT_CUE_WEIGHTS,
                Some(raw) => raw.get_ref().validate(raw.span(), check)?,
            },
            central_field_e2_deg: self
                .central_field_e2_deg
                .as_ref()
                .map(|e2| within(e2, "central_field_e2_deg", 0.1, 60.0, "degrees"))
                .transpose()?,
        })
    }
}

impl RawCues {
    fn validate(
        &self,
        span: std::ops::Range<usize>,
        check: &Checker<'_>,
    ) -> Result<CueWeights, RigError> {
        let share = |v: &Spanned<f64>, field: &str| {
            let x = *v.get_ref();
            if x.is_finite() && (0.0..=1.0).contains(&x) {
                Ok(x)
            } else {
                Err(check.invalid(
                    v.span(),
                    &format!("subject.cues.{field}"),
                    format!("must be a share from 0 to 1, got {x}"),
                ))
            }
        };
        let weights = CueWeights {
            blur: share(&self.blur, "blur")?,
            s_vs_lm: share(&self.s_vs_lm, "s_vs_lm")?,
            l_vs_m: share(&self.l_vs_m, "l_vs_m")?,
            luminance: *self.luminance.get_ref(),
        };
        let total = weights.blur + weights.s_vs_lm + weights.l_vs_m;
        if (total - 1.0).abs() > 1e-6 {
            return Err(check.invalid(
                span,
                "subject.cues",
                format!(
                    "blur + s_vs_lm + l_vs_m must sum to 1 (each is a cue's share of the \
                     drive), got {total}"
                ),
            ));
        }
        let y = weights.luminance;
        let sum: f64 = y.iter().sum();
        if y.iter()
            .any(|v| !(v.is_finite() && (0.0..=1.0).contains(v)))
            || (sum - 1.0).abs() > 1e-3
            || y[0] + y[1] <= 0.0
        {
            return Err(check.invalid(
                self.luminance.span(),
                "subject.cues.luminance",
                format!(
                    "must be the R, G, B shares of the white luminance, each 0 to 1, summing \
                     to 1 with R or G above 0, got {y:?}"
                ),
            ));
        }
        Ok(weights)
    }
}

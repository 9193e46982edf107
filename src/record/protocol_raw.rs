//! A protocol file as written: the serde structs of both schemas (accommodation trials
//! with `[[condition]]`, forced-choice comparisons with `[comparison]`), every field with
//! its span so a problem names its line. Validated in `protocol`.

use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::base::fields::{TomlError, toml_error};
use crate::stimuli::EyeFocusGrid;

/// A protocol file as written, of either schema: a `[comparison]` table makes it a
/// forced-choice protocol. The text is parsed once; the schema is read from that tree.
#[derive(Debug)]
pub(super) enum RawProtocolFile {
    Accommodation(Box<RawProtocol>),
    Comparison(Box<RawComparisonProtocol>),
}

impl RawProtocolFile {
    /// Parses `text` (the contents of `path`); a problem names its line.
    pub(super) fn parse(path: &Path, text: &str) -> Result<RawProtocolFile, TomlError> {
        let error = |e: toml::de::Error| toml_error(path, text, &e);
        let document = toml::de::DeTable::parse(text).map_err(error)?;
        let comparison = document
            .get_ref()
            .keys()
            .any(|key| key.get_ref() == "comparison");
        let tree = toml::de::Deserializer::from(document);
        Ok(if comparison {
            RawProtocolFile::Comparison(Box::new(
                RawComparisonProtocol::deserialize(tree).map_err(error)?,
            ))
        } else {
            RawProtocolFile::Accommodation(Box::new(RawProtocol::deserialize(tree).map_err(error)?))
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawProtocol {
    pub(super) name: Spanned<String>,
    #[serde(default)]
    pub(super) description: String,
    /// Stimulus-set spec, relative to the protocol file; its images are looked up in
    /// `<spec dir>/<set name>/manifest.json` (where `accom stimuli build` puts them).
    pub(super) stimuli: Spanned<String>,
    pub(super) seed: Spanned<i64>,
    /// Distance of the fixation plane (and of every rendered stimulus), D.
    pub(super) fixation_d: Spanned<f64>,
    /// The number of trials the conditions must add up to.
    pub(super) trials: Option<Spanned<i64>>,
    pub(super) timing: RawTiming,
    #[serde(default)]
    pub(super) randomization: Option<RawRandomization>,
    #[serde(default)]
    pub(super) breaks: Option<RawBreaks>,
    pub(super) condition: Spanned<Vec<RawCondition>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTiming {
    pub(super) fixation_s: Spanned<f64>,
    pub(super) stimulus_s: Spanned<f64>,
    pub(super) blank_s: Spanned<f64>,
    pub(super) steady_fixation: Option<RawSteadyFixation>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSteadyFixation {
    pub(super) steady_s: Spanned<f64>,
    pub(super) tolerance_d: Spanned<f64>,
    pub(super) timeout_s: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRandomization {
    /// `full`, `blocked` or `counterbalanced`.
    pub(super) order: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawBreaks {
    pub(super) every_trials: Option<Spanned<i64>>,
    #[serde(default)]
    pub(super) between_blocks: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCondition {
    pub(super) name: Spanned<String>,
    /// `real-change` (the lens moves the screen), `rendered` (the image carries the blur),
    /// `closed-loop` (the image follows the eye's focus) or `follow-fixation` (the lens
    /// follows a scene's fixation ball, the scene rendered for it).
    pub(super) kind: Spanned<String>,
    pub(super) method: Option<Spanned<String>>,
    pub(super) deltas_d: Spanned<Vec<f64>>,
    pub(super) repeats: Spanned<i64>,
    /// Simulated pixel size in native pixels (the resolution experiment).
    pub(super) pixel_block: Option<Spanned<i64>>,
    /// A closed-loop condition: the eye's focus states it has images for.
    pub(super) eye_focus: Option<Spanned<EyeFocusGrid>>,
    /// A closed-loop condition: how far past the shown state's band the measured focus
    /// must go before the image turns, D.
    pub(super) hysteresis_d: Option<Spanned<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawComparisonProtocol {
    pub(super) name: Spanned<String>,
    #[serde(default)]
    pub(super) description: String,
    pub(super) stimuli: Spanned<String>,
    pub(super) seed: Spanned<i64>,
    pub(super) trials: Option<Spanned<i64>>,
    pub(super) timing: RawPairTiming,
    #[serde(default)]
    pub(super) breaks: Option<RawBreaks>,
    pub(super) comparison: RawComparison,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPairTiming {
    pub(super) ball_s: Spanned<f64>,
    pub(super) first_s: Spanned<f64>,
    pub(super) gap_s: Spanned<f64>,
    pub(super) second_s: Spanned<f64>,
    pub(super) after_s: Spanned<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawComparison {
    pub(super) focus_d: Spanned<Vec<f64>>,
    pub(super) pairs: Spanned<Vec<[String; 2]>>,
    #[serde(default = "both_orders")]
    pub(super) both_orders: bool,
    pub(super) repeats: Spanned<i64>,
    pub(super) low_contrast: Spanned<f64>,
    #[serde(default)]
    pub(super) question: Option<String>,
}

fn both_orders() -> bool {
    true
}

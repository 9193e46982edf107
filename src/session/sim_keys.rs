//! The simulated subject's keys: the continue key after its rest at a break, and its
//! answer to a forced choice, judged from the two images (`simulation::depth_judgement`),
//! with what it made of each image's depth written beside the frame truth.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use rayon::prelude::*;

use super::error::SessionError;
use super::runner::Keys;
use super::sim_rig::truth_write_error;
use crate::base::rng::SplitMix64;
use crate::hardware::DeviceError;
use crate::hardware::display::{Awaiting, ChoiceAsked, KeyPress, SubjectKey};
use crate::hardware::rig::subject::SubjectParams;
use crate::hardware::rig::{DisplaySpec, Rig};
use crate::record::protocol::Protocol;
use crate::record::schedule::Trial;
use crate::render::scene::load_png;
use crate::simulation::depth_judgement::{DepthJudgement, chance_first_chosen, judge_depth};
use crate::simulation::observer::Observer;
use crate::simulation::subject::pupil_mm_at;
use crate::stimuli::{Manifest, StimulusSpec};

/// The simulated subject's keys: it presses the continue key after resting `rest_ns` at a
/// break, and answers a choice after `choice_ns`, choosing the image whose colours read as
/// the depth it depicts (`simulation::depth_judgement`: each image's agreement, judged once
/// when the session starts; the first with the logistic chance of their difference).
pub struct SimKeys {
    pub rest_ns: u64,
    /// What it has been asked for, and since when.
    since: Option<(Awaiting, u64)>,
    /// When it last answered (a second poll at that instant is not a new question).
    answered_ns: Option<u64>,
    choice_ns: u64,
    /// How strongly a difference in agreement moves the choice.
    depth_sensitivity: f64,
    /// What the subject made of each image's depth, by image id.
    judged: BTreeMap<String, Option<DepthJudgement>>,
    asked: Option<ChoiceAsked>,
    rng: SplitMix64,
}

impl SimKeys {
    pub fn new(params: &SubjectParams, seed: u64) -> Self {
        SimKeys {
            rest_ns: (params.break_rest_s * 1e9) as u64,
            since: None,
            answered_ns: None,
            choice_ns: (params.choice_s * 1e9) as u64,
            depth_sensitivity: params.depth_sensitivity,
            judged: BTreeMap::new(),
            asked: None,
            rng: SplitMix64::new(seed),
        }
    }

    /// The subject's judgement of each image it may be asked to compare.
    pub fn with_judgements(self, judged: BTreeMap<String, Option<DepthJudgement>>) -> Self {
        SimKeys { judged, ..self }
    }

    fn judgement(&self, image: &str) -> Option<DepthJudgement> {
        self.judged.get(image).copied().flatten()
    }
}

impl Keys for SimKeys {
    fn poll(&mut self, now_ns: u64, awaiting: Awaiting) -> Option<KeyPress> {
        let wait_ns = match awaiting {
            Awaiting::Nothing => {
                self.since = None;
                return None;
            }
            Awaiting::Continue => self.rest_ns,
            Awaiting::Choice => self.choice_ns,
        };
        if self.answered_ns == Some(now_ns) {
            return None;
        }
        let since = match self.since {
            Some((asked, t)) if asked == awaiting => t,
            _ => {
                self.since = Some((awaiting, now_ns));
                now_ns
            }
        };
        if now_ns < since + wait_ns {
            return None;
        }
        self.since = None;
        self.answered_ns = Some(now_ns);
        let key = match (awaiting, self.asked.take()) {
            (Awaiting::Choice, Some(asked)) => {
                let chance = chance_first_chosen(
                    self.judgement(&asked.first_image),
                    self.judgement(&asked.second_image),
                    self.depth_sensitivity,
                );
                if self.rng.uniform() < chance {
                    SubjectKey::First
                } else {
                    SubjectKey::Second
                }
            }
            (Awaiting::Choice, None) => SubjectKey::First,
            _ => SubjectKey::Continue,
        };
        Some(KeyPress { t_ns: now_ns, key })
    }

    fn ask(&mut self, choice: &ChoiceAsked) {
        self.asked = Some(choice.clone());
    }
}

/// The display a simulated subject watches, and its primaries' mean wavelengths.
pub(crate) fn watched_display(rig: &Rig) -> Result<(&DisplaySpec, [f64; 3]), SessionError> {
    let display = rig.display.as_ref().ok_or_else(|| {
        SessionError::Unsupported("the simulated subject needs the rig's [display]".into())
    })?;
    Ok((display, [0, 1, 2].map(|c| display.primaries[c].mean_nm())))
}

/// What a simulated subject with `params` makes of the depth of every image the comparison
/// trials of `schedule` show (`simulation::depth_judgement`): each image fixated at its
/// focus distance, through the pupil it has there, against the depth its scene depicts
/// (`protocol`'s stimulus spec). Empty when no trial compares images; None for an image
/// of a scene without depth.
pub fn depth_judgements_of(
    schedule: &[Trial],
    protocol: &Protocol,
    rig: &Rig,
    params: &SubjectParams,
    manifest: &Manifest,
    manifest_dir: &Path,
) -> Result<BTreeMap<String, Option<DepthJudgement>>, SessionError> {
    let compared: BTreeSet<&str> = schedule
        .iter()
        .filter_map(|t| t.comparison.as_ref().map(|c| [&t.stimulus, &c.second]))
        .flatten()
        .map(String::as_str)
        .collect();
    if compared.is_empty() {
        return Ok(BTreeMap::new());
    }
    let (display, primary_nm) = watched_display(rig)?;
    let spec = StimulusSpec::load(&protocol.header.stimuli_spec)?;
    compared
        .into_par_iter()
        .filter_map(|id| manifest.images.get(id))
        .map(|image| {
            let path = manifest_dir.join(&image.file);
            let failed = |reason: String| DeviceError::File {
                device: "simulated subject".into(),
                attempted: format!("judging the depth of {}", image.id),
                path: path.clone(),
                reason,
            };
            let (Some(focus_d), Some(depth)) = (image.focus_d, spec.depth_map(image.focus_d)?)
            else {
                return Ok((image.id.clone(), None));
            };
            let rgb = load_png(&path).map_err(|e| failed(e.to_string()))?;
            let [r, g, b] = &rgb.planes;
            let depicted_defocus_d = depth.mapv(|d| (f64::from(d) - focus_d) as f32);
            let mut observer = Observer::new(
                primary_nm,
                params.cues,
                params.microfluctuation_rms_d,
                params.contrast_threshold,
            );
            let judged = judge_depth(
                &mut observer,
                [r, g, b],
                &depicted_defocus_d,
                display.pitch_arcmin,
                pupil_mm_at(params, focus_d, 0.0),
            )
            .map_err(|e| failed(e.to_string()))?;
            Ok((image.id.clone(), judged))
        })
        .collect()
}

/// One row of the simulated subject's depth truth (`SessionDir::sim_depth_truth_csv`).
#[derive(serde::Serialize)]
struct DepthTruthRow<'a> {
    image: &'a str,
    agreement: Option<f64>,
    slope: Option<f64>,
    tiles: Option<usize>,
}

/// Writes what the subject made of each compared image's depth to `path` (atomically;
/// empty fields for an image of a scene without depth).
pub fn write_depth_truth(
    path: &Path,
    judged: &BTreeMap<String, Option<DepthJudgement>>,
) -> Result<(), DeviceError> {
    let rows = judged.iter().map(|(image, j)| DepthTruthRow {
        image,
        agreement: j.map(|j| j.agreement),
        slope: j.map(|j| j.slope),
        tiles: j.map(|j| j.tiles),
    });
    crate::base::atomic_file::write(path, crate::base::table::write_rows(rows).as_bytes())
        .map_err(|e| truth_write_error(path, e))
}

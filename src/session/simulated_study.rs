//! A study simulated without the rig's devices: subjects drawn from a population
//! (`simulation::population`) run the protocol's trials on the same simulated eye the
//! simulated rig films, and their accommodation is measured the way extraction measures
//! it (per-frame noise and rejections), so that the paper's group statistics and the power
//! of a study of any size can be computed from hundreds of studies in minutes.
//!
//! What the fast path leaves out of a session on the simulated rig, and why that is
//! allowed: the lens driver's exchanges (the eye sees the power set; the driver's settle
//! is milliseconds), the flips' refresh quantisation (under 17 ms against a 0.5 s response
//! window), and the autorefractor's video with its extraction, replaced by the error
//! extraction makes on outside samples (`MEASUREMENT_SD_D`, `GOOD_FRAMES_REJECTED`) and
//! the rejection of every blink and saccade frame. `tests/simulated_study.rs` checks its
//! cell means against a full simulated session of the same subject.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use super::devices::retinal_images_of;
use super::error::SessionError;
use super::start::Prepared;
use crate::analysis::AnalysisError;
use crate::analysis::export::{ExportReport, export_traces, pixel_arcmin, write_table};
use crate::analysis::report::analyse;
use crate::analysis::traces::{
    ExportOptions, FrameSample, PairwiseFamily, SessionTraces, trace_trial,
};
use crate::base::columns::Column;
use crate::base::rng::SplitMix64;
use crate::base::table::write_rows;
use crate::hardware::rig::Rig;
use crate::hardware::rig::subject::SubjectParams;
use crate::hardware::sim::Appearance;
use crate::record::protocol::{Condition, ConditionKind, Protocol};
use crate::record::schedule::{self, Trial};
use crate::simulation::population::draw_subject;
use crate::simulation::retina::RetinalImage;
use crate::simulation::subject::{Sight, SimSubject};

/// The refraction error of one extracted frame, D (1 SD): the worst hard session from an
/// instrument extraction was not tuned to (S613h, 0.051 D RMS; docs/extraction.md).
pub const MEASUREMENT_SD_D: f64 = 0.05;
/// The share of good frames extraction rejects (the family bench's 2.61 %,
/// docs/extraction.md); blink and saccade frames are all rejected.
pub const GOOD_FRAMES_REJECTED: f64 = 0.026;
/// The test each study's detection is: a two-sided p below this after Bonferroni.
pub const ALPHA: f64 = 0.05;

/// A protocol ready to be run by simulated subjects without the rig's devices.
pub struct SimulatedStudy {
    protocol: Protocol,
    rig: Rig,
    base: SubjectParams,
    images: BTreeMap<String, Arc<RetinalImage>>,
    options: ExportOptions,
    /// The autorefractor's frame rate (the rig's camera).
    fps: f64,
}

/// One drawn subject's session in a simulated study.
pub struct SimulatedSubject {
    pub id: String,
    pub params: SubjectParams,
    pub traces: SessionTraces,
}

/// How often studies of one size found two conditions different at one change (a row
/// of `power.csv`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PowerRow {
    pub a: String,
    pub b: String,
    pub subjects: usize,
    /// Trials per subject in each cell of the compared conditions.
    pub trials_per_cell: usize,
    pub delta_d: f64,
    pub studies: usize,
    /// Studies whose paired test across subjects had p < `ALPHA` after Bonferroni.
    pub detected: usize,
    pub power: f64,
    /// The mean over studies of the group's mean difference a − b, in the measure's units.
    pub mean_difference: f64,
}

/// A row of `subjects.csv`: what was drawn for one subject.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct SubjectRow<'a> {
    subject: &'a str,
    gain: f64,
    tonic_d: f64,
    latency_min_s: f64,
    latency_max_s: f64,
    tau_min_s: f64,
    tau_max_s: f64,
    microfluctuation_rms_d: f64,
    pupil_mm_per_d: f64,
    hippus_mm: f64,
    blinks_per_min: f64,
    cue_blur: f64,
    cue_s_vs_lm: f64,
    cue_l_vs_m: f64,
}

impl SimulatedStudy {
    /// The protocol, rig and stimuli `prepare` loaded; the images reduced to what the eye
    /// sees. Refuses what the fast path cannot run.
    pub fn new(prepared: &Prepared, options: ExportOptions) -> Result<Self, SessionError> {
        let protocol = &prepared.protocol;
        let refuse = |why: &str| {
            Err(SessionError::Study(format!(
                "it runs accommodation protocols only, and {why}; run this one with \
                 `accom run --sim`"
            )))
        };
        if protocol.comparison.is_some() {
            return refuse("this one is a forced choice");
        }
        if protocol.timing.steady.is_some() {
            return refuse("this one starts its stimuli on steady fixation (live extraction)");
        }
        if protocol
            .conditions
            .iter()
            .any(|c| matches!(c.kind, ConditionKind::ClosedLoop { .. }))
        {
            return refuse("this one has closed-loop conditions (live extraction)");
        }
        let base = prepared.rig.subject.clone().ok_or_else(|| {
            SessionError::Study("the rig has no [subject] to draw subjects around".into())
        })?;
        let manifest_dir = prepared.manifest_path.parent().unwrap_or(Path::new("."));
        let fps = prepared.rig.camera.as_ref().map(|c| c.fps).ok_or_else(|| {
            SessionError::Study("the rig has no [camera] to measure the eye with".into())
        })?;
        let images = retinal_images_of(protocol, &prepared.rig, &prepared.manifest, manifest_dir)?;
        Ok(SimulatedStudy {
            protocol: protocol.clone(),
            rig: prepared.rig.clone(),
            base,
            images,
            options,
            fps,
        })
    }

    /// The rig's own subject (what `accom run --sim` runs).
    pub fn rig_subject(&self) -> &SubjectParams {
        &self.base
    }

    /// One session of `schedule` by a subject with `params`, measured as extraction would.
    pub fn session(
        &self,
        schedule: &[Trial],
        subject_id: &str,
        params: &SubjectParams,
        seed: u64,
    ) -> SessionTraces {
        let fps = self.fps;
        let timing = &self.protocol.timing;
        let image = |id: &str, power_d: f64| match self.images.get(id) {
            Some(image) => Sight::Image {
                screen_demand_d: self.rig.chain.demand_d(power_d),
                image: image.clone(),
            },
            None => Sight::Blank,
        };
        // What the eye sees, in time order, and each trial's stimulus onset.
        let mut sights: Vec<(f64, Sight)> = vec![(0.0, Sight::Blank)];
        let mut onsets = Vec::with_capacity(schedule.len());
        let mut t_s = SETUP_S;
        for trial in schedule {
            sights.push((
                t_s,
                image(trial.fixation_image(), trial.fixation_lens_power_d),
            ));
            t_s += timing.fixation_s;
            onsets.push(t_s);
            sights.push((t_s, image(&trial.stimulus, trial.lens_power_d)));
            t_s += timing.stimulus_s;
            sights.push((t_s, Sight::Blank));
            t_s += timing.blank_s;
            if trial.break_after {
                t_s += params.break_rest_s;
            }
        }
        let end_s = t_s;
        let mut subject = SimSubject::new(params.clone(), Appearance::nominal(seed), seed);
        let mut noise = SplitMix64::new(seed ^ 0x00E5_7AC7);
        let mut frames = Vec::with_capacity((end_s * fps) as usize + 1);
        let mut next = 0;
        for k in 0.. {
            let frame_s = k as f64 / fps;
            if frame_s >= end_s {
                break;
            }
            while next < sights.len() && sights[next].0 <= frame_s {
                subject.see(sights[next].0, &sights[next].1);
                next += 1;
            }
            let f = subject.frame_at(frame_s, fps);
            let rejected = noise.uniform() < GOOD_FRAMES_REJECTED;
            let measured_d = f.eye.refraction_d() + MEASUREMENT_SD_D * noise.normal();
            frames.push(FrameSample {
                t_s: frame_s,
                pupil_mm: Some(f.eye.pupil_mm),
                refraction_d: Some(measured_d),
                valid: !(f.blink || f.saccade || rejected),
            });
        }
        let trials = schedule
            .iter()
            .zip(&onsets)
            .map(|(trial, &onset)| trace_trial(trial, onset, &frames, timing, &self.options))
            .collect();
        SessionTraces {
            subject: subject_id.to_string(),
            session: format!("simulated-{seed}"),
            protocol: self.protocol.header.name.clone(),
            timing: *timing,
            fps,
            trials,
            pixel_arcmin: pixel_arcmin(
                &self.protocol,
                self.rig.display.as_ref().map(|d| d.pitch_arcmin),
            ),
            problems: Vec::new(),
        }
    }

    /// A study of `subjects` subjects drawn from the population seeded by `seed`, each
    /// running the protocol with its own schedule.
    pub fn study(&self, subjects: usize, seed: u64) -> Result<Vec<SimulatedSubject>, SessionError> {
        self.study_of(&self.protocol, subjects, seed)
    }

    fn study_of(
        &self,
        protocol: &Protocol,
        subjects: usize,
        seed: u64,
    ) -> Result<Vec<SimulatedSubject>, SessionError> {
        let drawn: Vec<(String, SubjectParams, u64, Vec<Trial>)> = (0..subjects)
            .map(|i| {
                let subject_seed = seed
                    .wrapping_mul(0x2545_F491_4F6C_DD1D)
                    .wrapping_add(i as u64 + 1);
                let trials = schedule::draw(protocol, &self.rig.chain, subject_seed)?;
                Ok((
                    format!("P{}", i + 1),
                    draw_subject(&self.base, seed, i),
                    subject_seed,
                    trials,
                ))
            })
            .collect::<Result<_, SessionError>>()?;
        Ok(drawn
            .into_par_iter()
            .map(|(id, params, subject_seed, trials)| SimulatedSubject {
                traces: self.session(&trials, &id, &params, subject_seed),
                id,
                params,
            })
            .collect())
    }

    /// How often `studies` simulated studies find conditions `a` and `b` different at
    /// each change, for each number of subjects in `subjects` and of trials per subject
    /// per cell in `trials_per_cell`: the repeated-measures analysis's paired t test across
    /// subjects, Bonferroni-corrected over the protocol's whole family (the pairs of all
    /// its conditions at one change, or at every change), as `accom export` reports it.
    /// The studies run the two conditions only: each trial starts from the eye settled on
    /// the fixation plane, so the other conditions' trials change nothing but the family.
    pub fn power(
        &self,
        (a, b): (&str, &str),
        subjects: &[usize],
        trials_per_cell: &[usize],
        studies: usize,
        seed: u64,
    ) -> Result<Vec<PowerRow>, SessionError> {
        self.check_pair((a, b))?;
        let mut rows = Vec::new();
        for &trials in trials_per_cell {
            let mut protocol = self.protocol.clone();
            protocol.conditions.retain(|c| c.name == a || c.name == b);
            for c in &mut protocol.conditions {
                c.repeats = trials;
            }
            protocol.trials = protocol.conditions.iter().map(Condition::trials).sum();
            for &n in subjects {
                let per_study = (0..studies)
                    .into_par_iter()
                    .map(|s| {
                        let study_seed = seed ^ (s as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03);
                        let study = self.study_of(&protocol, n, study_seed)?;
                        Ok(self.differences(&study, (a, b)))
                    })
                    .collect::<Result<Vec<_>, SessionError>>()?;
                let mut by_delta: BTreeMap<i64, (f64, usize, f64)> = BTreeMap::new();
                for study in &per_study {
                    for &(delta_d, difference, detected) in study {
                        let e = by_delta
                            .entry((delta_d * 1000.0).round() as i64)
                            .or_insert((delta_d, 0, 0.0));
                        e.1 += usize::from(detected);
                        e.2 += difference / studies as f64;
                    }
                }
                rows.extend(
                    by_delta
                        .into_values()
                        .map(|(delta_d, detected, mean)| PowerRow {
                            a: a.to_string(),
                            b: b.to_string(),
                            subjects: n,
                            trials_per_cell: trials,
                            delta_d,
                            studies,
                            detected,
                            power: detected as f64 / studies.max(1) as f64,
                            mean_difference: mean,
                        }),
                );
            }
        }
        Ok(rows)
    }

    /// Refuses a pair `power` cannot compare: a condition the protocol lacks, or one twice.
    pub fn check_pair(&self, (a, b): (&str, &str)) -> Result<(), SessionError> {
        for name in [a, b] {
            if !self.protocol.conditions.iter().any(|c| c.name == name) {
                return Err(SessionError::Study(format!(
                    "the protocol has no condition {name:?} to compare (it has {})",
                    self.condition_names().join(", ")
                )));
            }
        }
        if a == b {
            return Err(SessionError::Study(format!(
                "--compare needs two different conditions, got {a:?} twice"
            )));
        }
        Ok(())
    }

    fn condition_names(&self) -> Vec<String> {
        self.protocol
            .conditions
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    /// How many comparisons one Bonferroni correction of the whole protocol covers.
    fn family_size(&self) -> usize {
        let k = self.protocol.conditions.len();
        let pairs = k * k.saturating_sub(1) / 2;
        match self.options.family {
            PairwiseFamily::WithinChange => pairs,
            PairwiseFamily::AcrossChanges => {
                let mut deltas: Vec<f64> = self
                    .protocol
                    .conditions
                    .iter()
                    .flat_map(|c| c.deltas_d.iter().copied())
                    .collect();
                deltas.sort_by(f64::total_cmp);
                deltas.dedup_by(|x, y| (*x - *y).abs() < 1e-9);
                pairs * deltas.len()
            }
        }
    }

    /// Per change: the group's difference a − b and whether the study detected it.
    fn differences(
        &self,
        study: &[SimulatedSubject],
        (a, b): (&str, &str),
    ) -> Vec<(f64, f64, bool)> {
        let sessions: Vec<SessionTraces> = study.iter().map(|s| s.traces.clone()).collect();
        let o = &self.options;
        let stats = analyse(&sessions, o.measure, o.response_window_s, o.family);
        let Some(Ok(repeated)) = stats.first().map(|s| s.repeated.as_ref()) else {
            return Vec::new();
        };
        let family = self.family_size() as f64;
        repeated
            .families
            .iter()
            .filter_map(|f| f.delta_d.map(|d| (d, f)))
            .filter_map(|(d, f)| {
                f.comparisons.iter().find_map(|c| {
                    let sign = if (c.a.as_str(), c.b.as_str()) == (a, b) {
                        1.0
                    } else if (c.a.as_str(), c.b.as_str()) == (b, a) {
                        -1.0
                    } else {
                        return None;
                    };
                    let p = (c.p * family).min(1.0);
                    Some((d, sign * c.difference(), p < ALPHA))
                })
            })
            .collect()
    }
}

/// The grey screen before the first trial (the runner's setup second).
const SETUP_S: f64 = 1.0;

/// Writes a simulated study: the export of its subjects' sessions (what `accom export`
/// writes for real ones), `subjects.csv` with what was drawn for each, and `power.csv`
/// when there are rows; each table with its column sidecar.
pub fn write_study(
    out: &Path,
    study: &[SimulatedSubject],
    power: &[PowerRow],
    options: &ExportOptions,
) -> Result<ExportReport, SessionError> {
    let sessions: Vec<SessionTraces> = study.iter().map(|s| s.traces.clone()).collect();
    let mut report = export_traces(&sessions, out, options).map_err(export_error)?;
    let subjects = study.iter().map(|s| {
        let p = &s.params;
        SubjectRow {
            subject: &s.id,
            gain: p.gain,
            tonic_d: p.tonic_d,
            latency_min_s: p.latency_s.0,
            latency_max_s: p.latency_s.1,
            tau_min_s: p.tau_s.0,
            tau_max_s: p.tau_s.1,
            microfluctuation_rms_d: p.microfluctuation_rms_d,
            pupil_mm_per_d: p.pupil_mm_per_d,
            hippus_mm: p.hippus_mm,
            blinks_per_min: p.blinks_per_min,
            cue_blur: p.cues.blur,
            cue_s_vs_lm: p.cues.s_vs_lm,
            cue_l_vs_m: p.cues.l_vs_m,
        }
    });
    let path = out.join("subjects.csv");
    report
        .files
        .push(write_table(&path, &write_rows(subjects), SUBJECT_COLUMNS).map_err(export_error)?);
    if !power.is_empty() {
        let path = out.join("power.csv");
        report
            .files
            .push(write_table(&path, &write_rows(power), POWER_COLUMNS).map_err(export_error)?);
    }
    Ok(report)
}

fn export_error(e: AnalysisError) -> SessionError {
    SessionError::Export(Box::new(e))
}

const D: &str = "D";
const S: &str = "s";

const SUBJECT_COLUMNS: &[Column] = &[
    Column::plain("subject", "The drawn subject (P1, P2, …)."),
    Column::plain("gain", "Steady-state accommodation per dioptre of demand."),
    Column::with_units("tonic_d", D, "Resting accommodation."),
    Column::with_units("latency_min_s", S, "Shortest latency of a response."),
    Column::with_units("latency_max_s", S, "Longest latency of a response."),
    Column::with_units("tau_min_s", S, "Shortest first-order time constant."),
    Column::with_units("tau_max_s", S, "Longest first-order time constant."),
    Column::with_units("microfluctuation_rms_d", D, "RMS of the microfluctuations."),
    Column::with_units(
        "pupil_mm_per_d",
        "mm/D",
        "Pupil change per dioptre of accommodation.",
    ),
    Column::with_units("hippus_mm", "mm", "Amplitude of pupillary unrest."),
    Column::with_units("blinks_per_min", "1/min", "Blink rate."),
    Column::plain(
        "cue_blur",
        "The blur (even-error) cue's share of the drive.",
    ),
    Column::plain("cue_s_vs_lm", "The S against L+M comparison's share."),
    Column::plain("cue_l_vs_m", "The L against M comparison's share."),
];

const POWER_COLUMNS: &[Column] = &[
    Column::plain("a", "The first condition compared."),
    Column::plain("b", "The second condition compared."),
    Column::plain("subjects", "Subjects in each simulated study."),
    Column::plain(
        "trials_per_cell",
        "Trials per subject in each cell (condition × change) of the compared conditions.",
    ),
    Column::with_units("delta_d", D, "The change in focal demand."),
    Column::plain("studies", "Simulated studies of this size."),
    Column::plain(
        "detected",
        "Studies whose paired t test across subjects (the repeated-measures analysis) had \
         p < 0.05 after Bonferroni over the protocol's family (the pairs of all its \
         conditions at one change, as accom export's default).",
    ),
    Column::plain("power", "detected / studies."),
    Column::plain(
        "mean_difference",
        "Mean over studies of the group's mean a − b (the measure's units: D for response_d).",
    ),
];

//! A session's per-frame measurements aligned to its trials: what export tabulates and
//! plots and what the statistics analyse.

use std::collections::BTreeMap;
use std::path::Path;

use super::AnalysisError;
use crate::record::protocol::Timing;
use crate::record::schedule::Trial;

/// Which comparisons one Bonferroni correction covers, per change.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairwiseFamily {
    /// The pairs of conditions at one change (the paper's: each change is a question of
    /// its own); the comparison over all changes is its own family.
    WithinChange,
    /// Every pair at every change, one family (stricter: m = pairs × changes).
    AcrossChanges,
}

impl PairwiseFamily {
    pub fn describe(self) -> &'static str {
        match self {
            PairwiseFamily::WithinChange => {
                "within its family (the pairs at one change; the overall row group `all` is \
                 its own)"
            }
            PairwiseFamily::AcrossChanges => {
                "across every pair at every change as one family (the overall row group `all` \
                 is its own)"
            }
        }
    }
}

/// What each trial contributes to the statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Measure {
    /// Mean response over the window divided by the change (dimensionless): conditions
    /// are compared on one scale for near and far changes.
    Gain,
    /// Mean response over the window, dioptres, signed (nearer positive).
    Response,
}

impl Measure {
    pub fn name(self) -> &'static str {
        match self {
            Measure::Gain => "gain",
            Measure::Response => "response_d",
        }
    }
}

/// Windows and smoothing of the export.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExportOptions {
    /// Baseline: the last this-many seconds before stimulus onset.
    pub baseline_s: f64,
    /// Response window after onset, seconds.
    pub response_window_s: (f64, f64),
    /// Running-median window applied to each trace before the median across trials.
    pub smoothing_s: f64,
    /// What the statistics analyse per trial.
    pub measure: Measure,
    /// What the pairwise comparisons' Bonferroni correction covers.
    pub family: PairwiseFamily,
    /// Export a session that is not whole (trials missing, a damaged journal or frame
    /// index) instead of refusing it; what was left out is in the report.
    pub allow_incomplete: bool,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            baseline_s: 0.5,
            response_window_s: (0.5, 3.0),
            smoothing_s: 0.5,
            allow_incomplete: false,
            measure: Measure::Response,
            family: PairwiseFamily::WithinChange,
        }
    }
}

impl ExportOptions {
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let (a, b) = self.response_window_s;
        if !(self.baseline_s.is_finite() && self.baseline_s > 0.0) {
            return Err(AnalysisError::Options(format!(
                "the baseline window must be a positive number of seconds, got {}",
                self.baseline_s
            )));
        }
        if !(a.is_finite() && b.is_finite() && a < b) {
            return Err(AnalysisError::Options(format!(
                "the response window must be FROM,TO seconds with FROM < TO, got {a},{b}"
            )));
        }
        if !(self.smoothing_s.is_finite() && self.smoothing_s >= 0.0) {
            return Err(AnalysisError::Options(format!(
                "the smoothing window must be 0 or more seconds, got {}",
                self.smoothing_s
            )));
        }
        Ok(())
    }
}

/// One row of `derived/frames.csv` (its binding first five columns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSample {
    pub t_s: f64,
    pub pupil_mm: Option<f64>,
    pub refraction_d: Option<f64>,
    pub valid: bool,
}

/// Reads the columns of a FRAMES.csv that export uses (by name; others are ignored).
pub fn read_frames_csv(path: &Path) -> Result<Vec<FrameSample>, AnalysisError> {
    let text = crate::base::input_file::read_text(path, crate::base::input_file::TABLE_CAP_BYTES)
        .map_err(|source| AnalysisError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |line: usize, problem: String| AnalysisError::Bad {
        path: path.to_path_buf(),
        line,
        problem,
    };
    #[derive(serde::Deserialize)]
    struct Row {
        t_s: f64,
        pupil_mm: Option<f64>,
        refraction_d: Option<f64>,
        valid: u8,
    }
    let parsed = crate::base::table::read_rows::<Row>(
        path,
        &text,
        &["frame", "t_s", "pupil_mm", "refraction_d", "valid"],
    )
    .map_err(|e| bad(e.line, e.problem))?;
    let mut rows: Vec<FrameSample> = Vec::with_capacity(parsed.len());
    for crate::base::table::Row { line, value } in parsed {
        if !value.t_s.is_finite() || rows.last().is_some_and(|p| value.t_s < p.t_s) {
            return Err(bad(
                line,
                format!(
                    "frame time {} s is not finite or before the previous row's (frame times \
                     must not decrease)",
                    value.t_s
                ),
            ));
        }
        rows.push(FrameSample {
            t_s: value.t_s,
            pupil_mm: value.pupil_mm.filter(|v| v.is_finite()),
            refraction_d: value.refraction_d.filter(|v| v.is_finite()),
            valid: value.valid == 1,
        });
    }
    Ok(rows)
}

/// One sample of a trial's trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Relative to stimulus onset.
    pub t_s: f64,
    pub accommodation_d: Option<f64>,
    pub pupil_mm: Option<f64>,
    pub valid: bool,
}

/// A completed trial, aligned and summarised.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialTrace {
    pub trial: Trial,
    /// Stimulus onset on the session clock.
    pub onset_s: f64,
    pub baseline_d: Option<f64>,
    pub samples: Vec<TraceSample>,
    pub valid_fraction: f64,
    pub response_d: Option<f64>,
    pub gain: Option<f64>,
}

/// A session, ready to export.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionTraces {
    pub subject: String,
    pub session: String,
    pub protocol: String,
    pub timing: Timing,
    pub fps: f64,
    pub trials: Vec<TrialTrace>,
    /// Simulated pixel size of each rendered condition, arcmin (pixel block × the rig's
    /// display pitch); the resolution experiment's x axis.
    pub pixel_arcmin: BTreeMap<String, f64>,
    /// What is wrong with the session (exported with `allow_incomplete`).
    pub problems: Vec<String>,
}

pub(crate) fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Aligns one trial's frames to its onset.
pub fn trace_trial(
    trial: &Trial,
    onset_s: f64,
    frames: &[FrameSample],
    timing: &Timing,
    options: &ExportOptions,
) -> TrialTrace {
    let from = onset_s - timing.fixation_s;
    let to = onset_s + timing.stimulus_s + timing.blank_s;
    let start = frames.partition_point(|f| f.t_s < from);
    let end = frames.partition_point(|f| f.t_s < to);
    let window = &frames[start..end];
    let refraction = |f: &FrameSample| f.refraction_d.filter(|_| f.valid);
    let baseline_d = mean(
        window
            .iter()
            .filter(|f| f.t_s >= onset_s - options.baseline_s && f.t_s < onset_s)
            .filter_map(refraction),
    );
    let samples: Vec<TraceSample> = window
        .iter()
        .map(|f| {
            let accommodation_d = baseline_d.zip(refraction(f)).map(|(b, m)| b - m);
            TraceSample {
                t_s: f.t_s - onset_s,
                accommodation_d,
                pupil_mm: f.pupil_mm,
                valid: accommodation_d.is_some(),
            }
        })
        .collect();
    let valid_fraction = if samples.is_empty() {
        0.0
    } else {
        samples.iter().filter(|s| s.valid).count() as f64 / samples.len() as f64
    };
    let (w0, w1) = options.response_window_s;
    let response_d = mean(
        samples
            .iter()
            .filter(|s| s.t_s >= w0 && s.t_s < w1)
            .filter_map(|s| s.accommodation_d),
    );
    let gain = response_d
        .filter(|_| trial.delta_d.abs() > 1e-9)
        .map(|r| r / trial.delta_d);
    TrialTrace {
        trial: trial.clone(),
        onset_s,
        baseline_d,
        samples,
        valid_fraction,
        response_d,
        gain,
    }
}

/// A CSV field: the value to `decimals` places, or empty when absent or not finite.
pub(crate) fn opt(v: Option<f64>, decimals: usize) -> String {
    v.filter(|x| x.is_finite())
        .map(|x| format!("{x:.decimals$}"))
        .unwrap_or_default()
}

/// Column order of the study's figures; other conditions follow by name.
pub(crate) fn condition_rank(name: &str) -> (usize, String) {
    let rank = ["real-change", "defocus-only", "defocus-plus-lca"]
        .iter()
        .position(|c| *c == name)
        .unwrap_or(3);
    (rank, name.to_string())
}

/// A change of distance as tables and figures name it: one decimal, as the study's
/// (`+0.6 D`), or two where one would round it (`-0.75 D`, not `-0.8 D`).
pub(crate) fn change_label(delta_d: f64) -> String {
    if ((delta_d * 10.0).round() - delta_d * 10.0).abs() < 1e-6 {
        format!("{delta_d:+.1} D")
    } else {
        format!("{delta_d:+.2} D")
    }
}

pub(crate) fn title_of(condition: &str) -> String {
    match condition {
        "real-change" => "Real Change".into(),
        "defocus-only" => "Defocus Only".into(),
        "defocus-plus-lca" => "Defocus plus LCA".into(),
        // The closed-loop protocol's (protocols/chromablur-closed-loop.toml).
        "closed-loop-lca" => "Closed-loop Defocus plus LCA".into(),
        "closed-loop-defocus" => "Closed-loop Defocus Only".into(),
        other => other.to_string(),
    }
}

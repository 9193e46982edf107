//! The cells of an export: per subject × protocol × condition × change, every trial's
//! trace resampled and smoothed onto a common time base, their median and MAD, and the
//! response statistics; what the summary tables and the figures are drawn from.

use std::collections::BTreeMap;

use super::traces::{ExportOptions, SessionTraces, TrialTrace, mean};
use crate::record::protocol::Timing;

/// The median, or none of no values.
fn median(values: &mut [f64]) -> Option<f64> {
    (!values.is_empty()).then(|| crate::base::robust::median(values))
}

/// A trace on the cell's time base: `t_k = −fixation + k / fps`, each point the nearest
/// valid sample within half a frame, then a centred running median over `smoothing_s`.
fn resample(trace: &TrialTrace, times: &[f64], fps: f64, smoothing_s: f64) -> Vec<Option<f64>> {
    let half = 0.5 / fps;
    let mut j = 0;
    let raw: Vec<Option<f64>> = times
        .iter()
        .map(|&t| {
            while j + 1 < trace.samples.len() && trace.samples[j + 1].t_s <= t {
                j += 1;
            }
            [j, j + 1]
                .iter()
                .filter_map(|&k| trace.samples.get(k))
                .filter(|s| (s.t_s - t).abs() <= half)
                .min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs()))
                .and_then(|s| s.accommodation_d)
        })
        .collect();
    let reach = (smoothing_frames(smoothing_s, fps) - 1) / 2;
    (0..raw.len())
        .map(|k| {
            raw[k]?;
            let lo = k.saturating_sub(reach);
            let hi = (k + reach + 1).min(raw.len());
            let mut window: Vec<f64> = raw[lo..hi].iter().flatten().copied().collect();
            median(&mut window)
        })
        .collect()
}

/// The running median's window in frames: the odd count closest to `smoothing_s · fps`
/// (the shorter on a tie), at least 1 — 15 frames for the study's 500 ms at 30 Hz.
pub fn smoothing_frames(smoothing_s: f64, fps: f64) -> usize {
    let frames = (smoothing_s * fps).max(1.0);
    let below = (((frames - 1.0) / 2.0).floor() * 2.0 + 1.0).max(1.0);
    let above = below + 2.0;
    if above - frames < frames - below {
        above as usize
    } else {
        below as usize
    }
}

/// Per subject × protocol × condition × change: responses and the median trace.
#[derive(Debug, Clone, PartialEq)]
pub struct CellSummary {
    pub subject: String,
    pub protocol: String,
    pub condition: String,
    pub delta_d: f64,
    pub trials: usize,
    /// Trials with a response (a valid baseline and samples in the window).
    pub responses: usize,
    pub mean_response_d: Option<f64>,
    pub sd_response_d: Option<f64>,
    pub median_response_d: Option<f64>,
    pub gain: Option<f64>,
    pub times_s: Vec<f64>,
    pub median_d: Vec<Option<f64>>,
    pub mad_d: Vec<Option<f64>>,
    /// Each trial's resampled, smoothed trace (for the individual-trace plots).
    pub smoothed: Vec<Vec<Option<f64>>>,
    pub stimulus_s: f64,
}

pub fn summarize(sessions: &[SessionTraces], options: &ExportOptions) -> Vec<CellSummary> {
    type Key = (String, String, String, i64);
    let mut cells: BTreeMap<Key, (Vec<&TrialTrace>, Timing, f64)> = BTreeMap::new();
    for s in sessions {
        for t in &s.trials {
            let key = (
                s.subject.clone(),
                s.protocol.clone(),
                t.trial.condition.clone(),
                (t.trial.delta_d * 1e6).round() as i64,
            );
            cells
                .entry(key)
                .or_insert_with(|| (Vec::new(), s.timing, s.fps))
                .0
                .push(t);
        }
    }
    cells
        .into_iter()
        .map(
            |((subject, protocol, condition, _), (trials, timing, fps))| {
                let delta_d = trials[0].trial.delta_d;
                let n = ((timing.trial_s()) * fps).floor() as usize;
                let times_s: Vec<f64> = (0..n)
                    .map(|k| -timing.fixation_s + k as f64 / fps)
                    .collect();
                let smoothed: Vec<Vec<Option<f64>>> = trials
                    .iter()
                    .map(|t| resample(t, &times_s, fps, options.smoothing_s))
                    .collect();
                let mut median_d = Vec::with_capacity(n);
                let mut mad_d = Vec::with_capacity(n);
                for k in 0..n {
                    let mut at: Vec<f64> = smoothed.iter().filter_map(|s| s[k]).collect();
                    let m = median(&mut at);
                    median_d.push(m);
                    mad_d.push(m.and_then(|m| {
                        let mut dev: Vec<f64> = at.iter().map(|v| (v - m).abs()).collect();
                        median(&mut dev)
                    }));
                }
                let mut responses: Vec<f64> = trials.iter().filter_map(|t| t.response_d).collect();
                let mean_response_d = mean(responses.iter().copied());
                let sd_response_d = mean_response_d.filter(|_| responses.len() > 1).map(|m| {
                    (responses.iter().map(|r| (r - m).powi(2)).sum::<f64>()
                        / (responses.len() - 1) as f64)
                        .sqrt()
                });
                let median_response_d = median(&mut responses);
                CellSummary {
                    gain: mean_response_d
                        .filter(|_| delta_d.abs() > 1e-9)
                        .map(|m| m / delta_d),
                    subject,
                    protocol,
                    condition,
                    delta_d,
                    trials: trials.len(),
                    responses: responses.len(),
                    mean_response_d,
                    sd_response_d,
                    median_response_d,
                    times_s,
                    median_d,
                    mad_d,
                    smoothed,
                    stimulus_s: timing.stimulus_s,
                }
            },
        )
        .collect()
}

//! `accom export`: per-trial traces aligned to stimulus onset (`traces.csv`, docs/design.md §6),
//! per-trial responses (`trials.csv`), per-cell summaries (`summary.csv`) and median
//! traces (`median_traces.csv`), the statistics (`report`), and plots.
//!
//! Times come from the journal (each completed trial's stimulus onset, as flipped) and
//! from the frames' capture times (`derived/frames.csv`, written by `accom extract`), both
//! on the session clock. Accommodation is `baseline − refraction`, the baseline being the
//! mean valid refraction in the last `baseline_s` before onset, so a nearer stimulus gives
//! a positive response.
//!
//! Past 600 lines as one file: from extracted sessions to the export's tables and plots,
//! which share the per-cell summaries (tests in `export/tests.rs`). Aligning frames to
//! trials is `traces.rs`, the statistics `report.rs` and `stats.rs`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::AnalysisError;
use super::columns;
use super::report::{analyse, anova_csv, pairwise_csv, statistics_markdown};
use super::traces::{
    ExportOptions, SessionTraces, TrialTrace, condition_rank, mean, opt, read_frames_csv, title_of,
    trace_trial,
};
use crate::plot::{Panel, Series, XScale, grid_panels};
use crate::record::event::JournalEvent;
use crate::record::protocol::{ConditionKind, Protocol, Timing};
use crate::record::schedule::read_csv;
use crate::record::store::SessionInfo;
use crate::record::{SCHEDULE_CSV, SessionError, integrity};

/// A session to export and the per-frame measurements to use.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSource {
    pub dir: PathBuf,
    pub frames_csv: PathBuf,
}

impl SessionSource {
    /// The session with what `accom extract SESSION` wrote (`derived/frames.csv`).
    pub fn extracted(dir: &Path) -> Self {
        SessionSource {
            dir: dir.to_path_buf(),
            frames_csv: dir.join("derived").join("frames.csv"),
        }
    }
}

/// What to do with a session export refuses as not whole.
pub(crate) const EXPORT_HINT: &str = "resume it (`accom run --resume DIR`) if trials are \
    missing, or export what is there with --allow-incomplete";

/// Reads a session's schedule, journal, provenance and per-frame measurements.
pub fn load_session(
    source: &SessionSource,
    options: &ExportOptions,
) -> Result<SessionTraces, AnalysisError> {
    let dir = source.dir.as_path();
    let info = SessionInfo::load(dir)?;
    let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
    let schedule = read_csv(&dir.join(SCHEDULE_CSV))?;
    let (scan, problems) = integrity::check_session(dir, schedule.len())?;
    let problems = integrity::accept(dir, problems, options.allow_incomplete, EXPORT_HINT)
        .map_err(SessionError::from)?;
    let events = scan.entries();
    let frames_path = &source.frames_csv;
    if !frames_path.exists() {
        return Err(AnalysisError::NotExtracted {
            path: frames_path.clone(),
            session: dir.to_path_buf(),
        });
    }
    let frames = read_frames_csv(frames_path)?;
    // The last complete attempt of each trial (a re-run trial ended once).
    let mut onsets: BTreeMap<usize, f64> = BTreeMap::new();
    for e in &events {
        if let JournalEvent::TrialEnd(end) = &e.event {
            onsets.insert(end.trial, end.stimulus_onset_ns as f64 * 1e-9);
        }
    }
    let trials = schedule
        .iter()
        .filter_map(|t| {
            onsets
                .get(&t.trial)
                .map(|&onset| trace_trial(t, onset, &frames, &protocol.timing, options))
        })
        .collect();
    let pitch_arcmin = info.display_pitch_arcmin;
    let pixel_arcmin = protocol
        .conditions
        .iter()
        .filter_map(|c| match (c.kind, pitch_arcmin) {
            (
                ConditionKind::Rendered { pixel_block, .. }
                | ConditionKind::ClosedLoop { pixel_block, .. },
                Some(pitch),
            ) => Some((c.name.clone(), pixel_block as f64 * pitch)),
            // Real Change at simulated pixels is a curve too; at native pixels it stays
            // the dashed reference.
            (ConditionKind::RealChange { pixel_block }, Some(pitch)) if pixel_block > 1 => {
                Some((c.name.clone(), pixel_block as f64 * pitch))
            }
            _ => None,
        })
        .collect();
    Ok(SessionTraces {
        problems: problems.iter().map(|p| p.to_string()).collect(),
        pixel_arcmin,
        subject: info.subject,
        session: dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default(),
        protocol: info.protocol_name,
        timing: protocol.timing,
        fps: info.frames_fps,
        trials,
    })
}

/// Header of `traces.csv` (binding, docs/design.md §6).
pub const TRACES_HEADER: &str =
    "subject,session,trial,condition,delta_d,t_s,accommodation_d,pupil_mm,valid";

pub fn traces_csv(sessions: &[SessionTraces]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for s in sessions {
        for t in &s.trials {
            for x in &t.samples {
                rows.push(vec![
                    s.subject.to_string(),
                    s.session.to_string(),
                    t.trial.trial.to_string(),
                    t.trial.condition.to_string(),
                    t.trial.delta_d.to_string(),
                    format!("{:.4}", x.t_s),
                    opt(x.accommodation_d, 4),
                    opt(x.pupil_mm, 3),
                    u8::from(x.valid).to_string(),
                ]);
            }
        }
    }
    let header: Vec<&str> = TRACES_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

pub const TRIALS_HEADER: &str = "subject,session,trial,condition,method,delta_d,stimulus,lens_power_d,block,onset_s,baseline_refraction_d,valid_fraction,response_d,gain";

pub fn trials_csv(sessions: &[SessionTraces]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for s in sessions {
        for t in &s.trials {
            let tr = &t.trial;
            rows.push(vec![
                s.subject.to_string(),
                s.session.to_string(),
                tr.trial.to_string(),
                tr.condition.to_string(),
                tr.method.map_or("", |m| m.name()).to_string(),
                tr.delta_d.to_string(),
                tr.stimulus.to_string(),
                format!("{:.6}", tr.lens_power_d),
                tr.block.to_string(),
                format!("{:.6}", t.onset_s),
                opt(t.baseline_d, 4),
                format!("{:.3}", t.valid_fraction),
                opt(t.response_d, 4),
                opt(t.gain, 4),
            ]);
        }
    }
    let header: Vec<&str> = TRIALS_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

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

pub const SUMMARY_HEADER: &str = "subject,protocol,condition,delta_d,trials,mean_response_d,sd_response_d,median_response_d,gain";

pub fn summary_csv(cells: &[CellSummary]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for c in cells {
        rows.push(vec![
            c.subject.to_string(),
            c.protocol.to_string(),
            c.condition.to_string(),
            c.delta_d.to_string(),
            c.trials.to_string(),
            opt(c.mean_response_d, 4),
            opt(c.sd_response_d, 4),
            opt(c.median_response_d, 4),
            opt(c.gain, 4),
        ]);
    }
    let header: Vec<&str> = SUMMARY_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

pub const MEDIAN_TRACES_HEADER: &str =
    "subject,protocol,condition,delta_d,t_s,median_accommodation_d,mad_d,trials";

pub fn median_traces_csv(cells: &[CellSummary]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for c in cells {
        for (k, t) in c.times_s.iter().enumerate() {
            let n = c.smoothed.iter().filter(|s| s[k].is_some()).count();
            rows.push(vec![
                c.subject.to_string(),
                c.protocol.to_string(),
                c.condition.to_string(),
                c.delta_d.to_string(),
                format!("{:.4}", t),
                opt(c.median_d[k], 4),
                opt(c.mad_d[k], 4),
                n.to_string(),
            ]);
        }
    }
    let header: Vec<&str> = MEDIAN_TRACES_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

fn colour_of(condition: &str) -> plotters::style::RGBColor {
    match condition {
        "real-change" => plotters::style::RGBColor(20, 20, 20),
        "defocus-only" => plotters::style::RGBColor(200, 60, 40),
        "defocus-plus-lca" => plotters::style::RGBColor(30, 100, 200),
        _ => plotters::style::RGBColor(40, 150, 70),
    }
}

/// The changes of `cells`, nearest first, and their conditions in the figures' order.
fn layout(cells: &[&CellSummary]) -> (Vec<f64>, Vec<String>) {
    let mut conditions: Vec<String> = cells.iter().map(|c| c.condition.clone()).collect();
    conditions.sort_by_key(|c| condition_rank(c));
    conditions.dedup();
    let mut deltas: Vec<f64> = cells.iter().map(|c| c.delta_d).collect();
    deltas.sort_by(|a, b| b.total_cmp(a));
    deltas.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    (deltas, conditions)
}

/// The y range that shows every point and band of `series` and the change, with margins.
fn y_range_of(panels: &[Panel], deltas: &[f64]) -> (f64, f64) {
    let mut range = (-0.5f64, 0.5f64);
    for s in panels.iter().flat_map(|p| &p.series) {
        for v in s
            .points
            .iter()
            .map(|p| p.1)
            .chain(s.band.iter().flat_map(|b| [b.1, b.2]))
        {
            range = (range.0.min(v), range.1.max(v));
        }
    }
    for d in deltas {
        range = (range.0.min(d.min(0.0) - 0.2), range.1.max(d.max(0.0) + 0.2));
    }
    range
}

fn points(c: &CellSummary, values: &[Option<f64>]) -> Vec<(f64, f64)> {
    c.times_s
        .iter()
        .zip(values)
        .filter_map(|(t, v)| v.map(|v| (*t, v)))
        .collect()
}

/// The cell's median trace, with its MAD band unless the individual traces are drawn.
fn median_series(c: &CellSummary, label: String, with_band: bool) -> Series {
    let mut median = Series::line(label, points(c, &c.median_d), colour_of(&c.condition));
    if with_band {
        median.band = c
            .times_s
            .iter()
            .zip(c.median_d.iter().zip(&c.mad_d))
            .filter_map(|(t, (m, d))| m.zip(*d).map(|(m, d)| (*t, m - d, m + d)))
            .collect();
    }
    median
}

/// The stimulus step, dashed: 0 before onset, the change while shown, 0 after.
fn stimulus_series(c: &CellSummary) -> Series {
    let (t0, t1) = (c.times_s[0], *c.times_s.last().unwrap_or(&0.0));
    let delta = c.delta_d;
    let mut stimulus = Series::line(
        "stimulus",
        vec![
            (t0, 0.0),
            (0.0, 0.0),
            (0.0, delta),
            (c.stimulus_s, delta),
            (c.stimulus_s, 0.0),
            (t1, 0.0),
        ],
        plotters::style::RGBColor(120, 120, 120),
    );
    stimulus.dashed = true;
    stimulus
}

const TIME_AXIS: &str = "time from stimulus onset (s)";
const ACCOMMODATION_AXIS: &str = "accommodation (D), nearer positive";

/// The study's Fig. 8/9 layout (rows: changes, nearest first; columns: conditions) for one
/// subject and protocol: the median trace with its MAD band, or (`individual`) every
/// trial's smoothed trace with the median, and the stimulus step dashed.
pub fn plot_grid(
    path: &Path,
    cells: &[&CellSummary],
    individual: bool,
) -> Result<(), AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let mut panels = Vec::new();
    for &delta in &deltas {
        for condition in &conditions {
            let cell = cells
                .iter()
                .find(|c| c.condition == *condition && (c.delta_d - delta).abs() < 1e-9);
            let mut series = Vec::new();
            if let Some(c) = cell {
                if individual {
                    for s in &c.smoothed {
                        let mut line = Series::line(
                            "",
                            points(c, s),
                            plotters::style::RGBColor(150, 150, 150),
                        );
                        line.thin = true;
                        series.push(line);
                    }
                }
                series.push(median_series(
                    c,
                    format!("median of {}", c.trials),
                    !individual,
                ));
                series.push(stimulus_series(c));
            }
            panels.push(Panel {
                title: format!("{} {:+.1} D", title_of(condition), delta),
                series,
            });
        }
    }
    let y_range = y_range_of(&panels, &deltas);
    grid_panels(
        path,
        &panels,
        conditions.len(),
        TIME_AXIS,
        ACCOMMODATION_AXIS,
        y_range,
        XScale::Linear,
    )?;
    Ok(())
}

/// The study's Fig. 10 layout (the persistence experiment), useful for any protocol: one
/// panel per change with every condition's median trace and MAD band overlaid, so the
/// conditions are compared over the whole stimulus.
pub fn plot_conditions(path: &Path, cells: &[&CellSummary]) -> Result<(), AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let panels: Vec<Panel> = deltas
        .iter()
        .map(|&delta| {
            let at: Vec<&&CellSummary> = conditions
                .iter()
                .filter_map(|cond| {
                    cells
                        .iter()
                        .find(|c| c.condition == *cond && (c.delta_d - delta).abs() < 1e-9)
                })
                .collect();
            let mut series: Vec<Series> = at
                .iter()
                .map(|c| {
                    median_series(
                        c,
                        format!("{} ({})", title_of(&c.condition), c.trials),
                        true,
                    )
                })
                .collect();
            series.extend(at.first().map(|c| stimulus_series(c)));
            Panel {
                title: format!("change {delta:+.1} D: median and MAD"),
                series,
            }
        })
        .collect();
    let y_range = y_range_of(&panels, &deltas);
    grid_panels(
        path,
        &panels,
        deltas.len().min(3),
        TIME_AXIS,
        ACCOMMODATION_AXIS,
        y_range,
        XScale::Linear,
    )?;
    Ok(())
}

/// The study's Fig. 11 layout (the resolution experiment): per change, the mean gain
/// (± its standard error over trials) of each rendered condition against its simulated
/// pixel size on a log axis, with the conditions shown at native pixels only (Real
/// Change) drawn as dashed reference lines; Real Change at simulated pixels is a curve.
pub fn plot_resolution(
    path: &Path,
    cells: &[&CellSummary],
    pixel_arcmin: &BTreeMap<String, f64>,
) -> Result<(), AnalysisError> {
    let (deltas, conditions) = layout(cells);
    let gain_of = |c: &CellSummary| -> Option<(f64, f64)> {
        let gain = c.gain?;
        let sem = c
            .sd_response_d
            .filter(|_| c.responses > 1)
            .map_or(0.0, |sd| sd / c.delta_d.abs() / (c.responses as f64).sqrt());
        Some((gain, sem))
    };
    let sizes: Vec<f64> = pixel_arcmin.values().copied().collect();
    let (x0, x1) = sizes
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let mut y_range = (0.0f64, 1.1f64);
    let panels: Vec<Panel> = deltas
        .iter()
        .map(|&delta| {
            let at = |cond: &str| {
                cells
                    .iter()
                    .find(|c| c.condition == cond && (c.delta_d - delta).abs() < 1e-9)
            };
            // Rendered conditions grouped by their name without the pixel-size suffix.
            let mut rendered: BTreeMap<String, Vec<(f64, f64, f64)>> = BTreeMap::new();
            let mut series = Vec::new();
            for cond in &conditions {
                let Some((gain, sem)) = at(cond).and_then(|c| gain_of(c)) else {
                    continue;
                };
                y_range = (
                    y_range.0.min(gain - sem - 0.1),
                    y_range.1.max(gain + sem + 0.1),
                );
                match pixel_arcmin.get(cond) {
                    Some(&size) => {
                        let family = cond
                            .rsplit_once("-px")
                            .map_or(cond.as_str(), |(head, _)| head);
                        rendered
                            .entry(family.to_string())
                            .or_default()
                            .push((size, gain, sem));
                    }
                    None => {
                        let mut line = Series::line(
                            format!("{} at native pixels {gain:.2}", title_of(cond)),
                            vec![(x0, gain), (x1, gain)],
                            colour_of(cond),
                        );
                        line.dashed = true;
                        series.push(line);
                    }
                }
            }
            for (family, mut points) in rendered {
                points.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut s = Series::line(
                    title_of(&family),
                    points.iter().map(|p| (p.0, p.1)).collect(),
                    colour_of(&family),
                );
                s.markers = true;
                s.band = points.iter().map(|p| (p.0, p.1 - p.2, p.1 + p.2)).collect();
                series.push(s);
            }
            Panel {
                title: format!("change {delta:+.1} D: gain ± SE"),
                series,
            }
        })
        .collect();
    grid_panels(
        path,
        &panels,
        deltas.len().clamp(1, 3),
        "simulated pixel size (arcmin)",
        "gain (response / change)",
        y_range,
        XScale::Log2,
    )?;
    Ok(())
}

/// What an export wrote.
#[derive(Debug, Clone)]
pub struct ExportReport {
    pub files: Vec<PathBuf>,
    /// Per session with problems (exported with `allow_incomplete`): its directory name
    /// and what is wrong with it.
    pub incomplete: Vec<(String, Vec<String>)>,
    pub sessions: usize,
    pub trials: usize,
    pub samples: usize,
    /// The running median's window per frame rate: `(fps, frames)`.
    pub smoothing: Vec<(f64, usize)>,
}

fn write(path: &Path, text: &str) -> Result<PathBuf, AnalysisError> {
    crate::record::store::write_atomically(path, text.as_bytes())?;
    Ok(path.to_path_buf())
}

/// Writes a CSV table and its column sidecar beside it (`base::columns`).
pub(crate) fn write_table(
    path: &Path,
    text: &str,
    columns: &[crate::base::columns::Column],
) -> Result<PathBuf, AnalysisError> {
    let sidecar = crate::base::columns::sidecar_path(path);
    write(&sidecar, &crate::base::columns::sidecar_json(text, columns))?;
    write(path, text)
}

/// Exports sessions into `out`: the trace, trial and summary CSV files, the statistics
/// (`anova.csv`, `pairwise.csv`, `statistics.md`) and, per subject and protocol, the
/// figures in `out/plots/`.
pub fn export(
    sources: &[SessionSource],
    out: &Path,
    options: &ExportOptions,
) -> Result<ExportReport, AnalysisError> {
    options.validate()?;
    let sessions = sources
        .iter()
        .map(|d| load_session(d, options))
        .collect::<Result<Vec<_>, _>>()?;
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(|source| AnalysisError::Io {
        path: plots.clone(),
        source,
    })?;
    let cells = summarize(&sessions, options);
    let mut files = vec![
        write_table(
            &out.join("traces.csv"),
            &traces_csv(&sessions),
            columns::TRACES,
        )?,
        write_table(
            &out.join("trials.csv"),
            &trials_csv(&sessions),
            columns::TRIALS,
        )?,
        write_table(
            &out.join("summary.csv"),
            &summary_csv(&cells),
            columns::SUMMARY,
        )?,
        write_table(
            &out.join("median_traces.csv"),
            &median_traces_csv(&cells),
            columns::MEDIAN_TRACES,
        )?,
    ];
    let statistics = analyse(&sessions, options.measure, options.response_window_s);
    files.push(write_table(
        &out.join("anova.csv"),
        &anova_csv(&statistics),
        columns::ANOVA,
    )?);
    files.push(write_table(
        &out.join("pairwise.csv"),
        &pairwise_csv(&statistics),
        columns::PAIRWISE,
    )?);
    files.push(write(
        &out.join("statistics.md"),
        &statistics_markdown(&statistics),
    )?);
    let mut groups: BTreeMap<(String, String), Vec<&CellSummary>> = BTreeMap::new();
    for c in &cells {
        groups
            .entry((c.subject.clone(), c.protocol.clone()))
            .or_default()
            .push(c);
    }
    for ((subject, protocol), group) in groups {
        for (suffix, individual) in [("median", false), ("trials", true)] {
            let path = plots.join(format!("{subject}_{protocol}_{suffix}.png"));
            plot_grid(&path, &group, individual)?;
            files.push(path);
        }
        let path = plots.join(format!("{subject}_{protocol}_conditions.png"));
        plot_conditions(&path, &group)?;
        files.push(path);
        let pixel_arcmin = sessions
            .iter()
            .find(|s| s.subject == subject && s.protocol == protocol)
            .map(|s| s.pixel_arcmin.clone())
            .unwrap_or_default();
        let blocks_used: Vec<&f64> = group
            .iter()
            .filter_map(|c| pixel_arcmin.get(&c.condition))
            .collect();
        // Only a protocol that varies the pixel size has a resolution figure.
        if blocks_used
            .iter()
            .any(|&&x| (x - *blocks_used[0]).abs() > 1e-9)
        {
            let path = plots.join(format!("{subject}_{protocol}_resolution.png"));
            plot_resolution(&path, &group, &pixel_arcmin)?;
            files.push(path);
        }
    }
    Ok(ExportReport {
        files,
        incomplete: sessions
            .iter()
            .filter(|s| !s.problems.is_empty())
            .map(|s| (s.session.clone(), s.problems.clone()))
            .collect(),
        sessions: sessions.len(),
        trials: sessions.iter().map(|s| s.trials.len()).sum(),
        samples: sessions
            .iter()
            .flat_map(|s| &s.trials)
            .map(|t| t.samples.len())
            .sum(),
        smoothing: {
            let mut rates: Vec<f64> = sessions.iter().map(|s| s.fps).collect();
            rates.sort_by(f64::total_cmp);
            rates.dedup();
            rates
                .into_iter()
                .map(|fps| (fps, smoothing_frames(options.smoothing_s, fps)))
                .collect()
        },
    })
}

#[cfg(test)]
mod tests;

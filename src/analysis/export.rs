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
use super::cells::{CellSummary, smoothing_frames, summarize};
use super::columns;
use super::figures::{plot_conditions, plot_grid, plot_resolution};
use super::report::{analyse, anova_csv, pairwise_csv, statistics_markdown};
use super::traces::{ExportOptions, SessionTraces, opt, read_frames_csv, trace_trial};
use crate::record::event::JournalEvent;
use crate::record::protocol::{ConditionKind, Protocol};
use crate::record::schedule::read_csv;
use crate::record::session_dir::SessionDir;
use crate::record::store::SessionInfo;
use crate::record::{RecordError, integrity};

/// A session to export and the per-frame measurements to use.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSource {
    pub dir: SessionDir,
    pub frames_csv: PathBuf,
}

impl SessionSource {
    /// The session with what `accom extract SESSION` wrote (`derived/frames.csv`).
    pub fn extracted(dir: SessionDir) -> Self {
        SessionSource {
            frames_csv: dir.extracted_frames_csv(),
            dir,
        }
    }
}

/// What to do with a session export refuses as not whole.
pub(crate) const EXPORT_HINT: &str = "resume it (`accom run --resume DIR`) if trials are \
    missing, or export what is there with --allow-incomplete";

/// Reads a session's schedule, journal, provenance and per-frame measurements.
fn load_session(
    source: &SessionSource,
    options: &ExportOptions,
) -> Result<SessionTraces, AnalysisError> {
    let dir = &source.dir;
    let info = SessionInfo::load(dir)?;
    let protocol = Protocol::parse(Path::new(&info.protocol.path), &info.protocol.text)?;
    let schedule = read_csv(&dir.schedule_csv())?;
    let (scan, problems) = integrity::check_session(dir, schedule.len())?;
    let problems = integrity::accept(dir, problems, options.allow_incomplete, EXPORT_HINT)
        .map_err(RecordError::from)?;
    let events = scan.entries();
    let frames_path = &source.frames_csv;
    if !frames_path.exists() {
        return Err(AnalysisError::NotExtracted {
            path: frames_path.clone(),
            session: dir.root().to_path_buf(),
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
    let pixel_arcmin = pixel_arcmin(&protocol, info.display_pitch_arcmin);
    Ok(SessionTraces {
        problems: problems.iter().map(|p| p.to_string()).collect(),
        pixel_arcmin,
        subject: info.subject,
        session: dir.name(),
        protocol: info.protocol_name,
        timing: protocol.timing,
        fps: info.frames_fps,
        trials,
    })
}

/// The name of the figures of every subject's trials pooled (as `plots/all_choices.png`
/// of a forced choice).
const ALL_SUBJECTS: &str = "all";

/// Simulated pixel size of each rendered condition (and of Real Change at simulated
/// pixels), arcmin: the pixel block × the display's pitch.
pub fn pixel_arcmin(protocol: &Protocol, pitch_arcmin: Option<f64>) -> BTreeMap<String, f64> {
    protocol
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
        .collect()
}

/// Header of `traces.csv` (binding, docs/design.md §6).
const TRACES_HEADER: &str =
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
/// (`anova.csv`, `pairwise.csv`, `statistics.md`) and, per subject and protocol (and
/// pooled over several subjects of one protocol), the figures in `out/plots/`.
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
    export_traces(&sessions, out, options)
}

/// Writes the export of sessions already aligned to their trials (what `export` writes).
pub fn export_traces(
    sessions: &[SessionTraces],
    out: &Path,
    options: &ExportOptions,
) -> Result<ExportReport, AnalysisError> {
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(|source| AnalysisError::Io {
        path: plots.clone(),
        source,
    })?;
    let cells = summarize(sessions, options);
    let mut files = vec![
        write_table(
            &out.join("traces.csv"),
            &traces_csv(sessions),
            columns::TRACES,
        )?,
        write_table(
            &out.join("trials.csv"),
            &trials_csv(sessions),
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
    let statistics = analyse(
        sessions,
        options.measure,
        options.response_window_s,
        options.family,
    );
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
            files.extend(plot_grid(&path, &group, individual)?);
        }
        let path = plots.join(format!("{subject}_{protocol}_conditions.png"));
        files.extend(plot_conditions(&path, &group)?);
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
            files.extend(plot_resolution(&path, &group, &pixel_arcmin)?);
        }
    }
    // Several subjects of one protocol: their trials pooled into one figure of each kind.
    let mut protocols: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for s in sessions {
        protocols.entry(&s.protocol).or_default().push(&s.subject);
    }
    for (protocol, mut subjects) in protocols {
        subjects.sort_unstable();
        subjects.dedup();
        if subjects.len() < 2 {
            continue;
        }
        let pooled: Vec<SessionTraces> = sessions
            .iter()
            .filter(|s| s.protocol == protocol)
            .map(|s| SessionTraces {
                subject: ALL_SUBJECTS.into(),
                ..s.clone()
            })
            .collect();
        let cells = summarize(&pooled, options);
        let group: Vec<&CellSummary> = cells.iter().collect();
        let path = plots.join(format!("{ALL_SUBJECTS}_{protocol}_median.png"));
        files.extend(plot_grid(&path, &group, false)?);
        let path = plots.join(format!("{ALL_SUBJECTS}_{protocol}_conditions.png"));
        files.extend(plot_conditions(&path, &group)?);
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

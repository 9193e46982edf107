//! `accom export SESSION_DIR... [--out DIR]`: traces, trials, summaries and plots.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;

use accom::analysis::AnalysisError;
use accom::analysis::export::{SessionSource, export};
use accom::analysis::traces::ExportOptions;
use accom::analysis::traces::{Measure, PairwiseFamily};
use accom::extract::calibration::Calibration;
use accom::extract::pipeline::{ExtractOptions, extract_dir, write_atomically, write_frames_csv};
use accom::hardware::camera::image_dir::ImageDir;
use accom::record::session_dir::SessionDir;

use super::{CliError, count_bar};

#[derive(Debug, Args)]
pub(super) struct ExportArgs {
    /// Session directories (each extracted with `accom extract` first).
    #[arg(required = true)]
    sessions: Vec<PathBuf>,
    /// Where to write (default: SESSION/derived for one session; needed for several).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Baseline: the last S seconds before stimulus onset.
    #[arg(long, default_value_t = 0.5, value_name = "S", value_parser = super::within(0.01, 60.0))]
    baseline_s: f64,
    /// Response window after onset, FROM,TO seconds.
    #[arg(long, default_value = "0.5,3.0", value_name = "FROM,TO")]
    response_window_s: String,
    /// Running-median window of each trace before the median across trials, seconds.
    #[arg(long, default_value_t = 0.5, value_name = "S", value_parser = super::within(0.0, 10.0))]
    smoothing_s: f64,
    /// What the ANOVA and pairwise comparisons analyse per trial: `response` (the mean
    /// accommodation change over the window, dioptres, signed: the paper's measure) or
    /// `gain` (that divided by the change, one scale for near and far).
    #[arg(long, value_enum, default_value_t = MeasureArg::Response)]
    measure: MeasureArg,
    /// What each Bonferroni correction of the pairwise comparisons covers: `within-change`
    /// (the pairs at one change, as the paper tests each change) or `across-changes`
    /// (every pair at every change as one family, stricter).
    #[arg(long, value_enum, default_value_t = FamilyArg::WithinChange)]
    bonferroni: FamilyArg,
    /// Re-extract every session's recorded frames with this calibration first (the
    /// sessions' own `derived/frames.csv` is left alone); the new per-frame files go to
    /// OUT/reanalysis/, OUT defaulting to SESSION/derived/reanalysis-<UTC>/ for one session.
    #[arg(long, value_name = "CALIBRATION.toml")]
    reanalyse: Option<PathBuf>,
    /// Export sessions that are not whole (trials missing after a kill that was never
    /// resumed, a damaged journal or frame index) instead of refusing them; what was left
    /// out is printed.
    #[arg(long)]
    allow_incomplete: bool,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum FamilyArg {
    WithinChange,
    AcrossChanges,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum MeasureArg {
    Response,
    Gain,
}

pub(super) fn run(args: ExportArgs) -> Result<(), CliError> {
    // A glob over sessions may meet other things (a notes file, an export folder): with
    // a session among them, those are skipped with a word; alone, one is an error.
    let (mut sessions, others): (Vec<SessionDir>, Vec<SessionDir>) = args
        .sessions
        .iter()
        .map(SessionDir::at)
        .partition(SessionDir::holds_session);
    if sessions.is_empty() {
        // Export's own message names what is missing.
        sessions = others;
    } else {
        for other in &others {
            say!(
                "export: skipping {}: not a session folder (no session.toml)",
                other.root().display()
            );
        }
    }
    let window: Vec<f64> = args
        .response_window_s
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            CliError::bad_input("--response-window-s must be FROM,TO in seconds, e.g. 0.5,3.0")
        })?;
    let [from, to] = window[..] else {
        return Err(CliError::bad_input(
            "--response-window-s must be FROM,TO in seconds, e.g. 0.5,3.0",
        ));
    };
    let options = ExportOptions {
        baseline_s: args.baseline_s,
        response_window_s: (from, to),
        smoothing_s: args.smoothing_s,
        measure: match args.measure {
            MeasureArg::Gain => Measure::Gain,
            MeasureArg::Response => Measure::Response,
        },
        allow_incomplete: args.allow_incomplete,
        family: match args.bonferroni {
            FamilyArg::WithinChange => PairwiseFamily::WithinChange,
            FamilyArg::AcrossChanges => PairwiseFamily::AcrossChanges,
        },
    };
    let out = match (&args.out, sessions.as_slice()) {
        (Some(out), _) => out.clone(),
        (None, [one]) if args.reanalyse.is_some() => {
            one.reanalysis_dir(&accom::record::store::utc_now().0)
        }
        (None, [one]) => one.derived(),
        (None, _) => {
            return Err(CliError::bad_input(
                "several sessions: say where the export goes with --out DIR",
            ));
        }
    };
    // A session still being run or extracted would be exported half-written. (A directory
    // that is no session gets export's own message, and no lock file.)
    let _locks = sessions
        .iter()
        .filter(|d| d.holds_session())
        .map(|d| super::read_access(d, "export", args.out.as_deref()))
        .collect::<Result<Vec<_>, _>>()?;
    // Forced-choice sessions have answers, not accommodation traces.
    let comparisons = sessions
        .iter()
        .filter(|d| accom::analysis::choices::is_comparison_session(d))
        .count();
    if comparisons > 0 {
        if comparisons < sessions.len() {
            return Err(CliError::bad_input(
                "some sessions ran a forced-choice protocol and some did not; export them separately",
            ));
        }
        let files =
            accom::analysis::choices::export_choices(&sessions, &out, args.allow_incomplete)
                .map_err(|e| match e {
                    AnalysisError::Io { .. } | AnalysisError::Plot(_) => {
                        CliError::failed(e.to_string())
                    }
                    _ => CliError::bad_input(e.to_string()),
                })?;
        for file in &files {
            println!("{}", file.display());
        }
        say!("{} forced-choice sessions exported", sessions.len());
        return Ok(());
    }
    let sources = match &args.reanalyse {
        None => sessions.into_iter().map(SessionSource::extracted).collect(),
        Some(calibration) => reextract(&sessions, calibration, &out)?,
    };
    let started = Instant::now();
    let report = export(&sources, &out, &options).map_err(|e| match e {
        AnalysisError::Io { .. } | AnalysisError::Plot(_) => CliError::failed(e.to_string()),
        _ => CliError::bad_input(e.to_string()),
    })?;
    for file in &report.files {
        println!("{}", file.display());
    }
    for (session, problems) in &report.incomplete {
        say!("warning: {session} exported incomplete; left out or suspect:");
        for p in problems {
            say!("  {p}");
        }
    }
    let smoothing: Vec<String> = report
        .smoothing
        .iter()
        .map(|(fps, frames)| format!("{frames} frames at {fps} Hz"))
        .collect();
    say!(
        "{} sessions, {} trials, {} samples in {:.2} s; median traces smoothed by a running \
         median of {}",
        report.sessions,
        report.trials,
        report.samples,
        started.elapsed().as_secs_f64(),
        smoothing.join(", ")
    );
    Ok(())
}

/// Extracts each session's frames with `calibration` into `out/reanalysis/`, keeping a
/// copy of the calibration there, and returns the sources to export from.
fn reextract(
    sessions: &[SessionDir],
    calibration_path: &Path,
    out: &Path,
) -> Result<Vec<SessionSource>, CliError> {
    let calibration =
        Calibration::load(calibration_path).map_err(|e| CliError::bad_input(e.to_string()))?;
    let dir = out.join("reanalysis");
    let failed = |e: &dyn std::fmt::Display| CliError::failed(e.to_string());
    std::fs::create_dir_all(&dir).map_err(|e| failed(&format!("{}: {e}", dir.display())))?;
    let copy =
        accom::base::input_file::read(calibration_path, accom::base::input_file::CONFIG_CAP_BYTES)
            .map_err(|e| failed(&format!("{}: {e}", calibration_path.display())))?;
    write_atomically(&dir.join("calibration.toml"), &copy).map_err(|e| failed(&e))?;
    let options = ExtractOptions::calibrated(calibration);
    sessions
        .iter()
        .enumerate()
        .map(|(k, session)| {
            let frames = ImageDir::open(&session.frames(), None)
                .map_err(|e| CliError::bad_input(e.to_string()))?;
            let bar = count_bar(frames.len() as u64, "frames");
            let started = Instant::now();
            let extraction = extract_dir(&frames, &options, &|n| bar.set_position(n as u64));
            bar.finish_and_clear();
            let frames_csv_path = dir.join(format!("{k:02}_{}_frames.csv", session.name()));
            write_frames_csv(&frames_csv_path, &extraction.records).map_err(|e| failed(&e))?;
            say!(
                "re-extracted {} frames of {} in {:.1} s",
                extraction.records.len(),
                session.root().display(),
                started.elapsed().as_secs_f64()
            );
            Ok(SessionSource {
                dir: session.clone(),
                frames_csv: frames_csv_path,
            })
        })
        .collect()
}

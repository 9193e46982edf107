//! Analysis of recorded sessions: per-trial accommodation traces aligned to stimulus
//! onset, per-trial responses, per-condition median traces and summaries, plots.

pub mod cells;
pub mod choices;
pub mod columns;
pub mod comparisons;
pub mod distributions;
pub mod export;
pub mod figures;
pub mod report;
pub mod stats;
pub mod traces;

use std::path::PathBuf;

use crate::plot::PlotError;
use crate::record::RecordError;

/// What went wrong reading or exporting a session, and what to do about it.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}, line {line}: {problem}", path.display())]
    Bad {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("{}: no per-frame data; run `accom extract {}` first", path.display(), session.display())]
    NotExtracted { path: PathBuf, session: PathBuf },
    #[error("{0}")]
    Session(#[from] RecordError),
    #[error("{0}")]
    Plot(#[from] PlotError),
    #[error("{0}")]
    Options(String),
}

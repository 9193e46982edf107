//! Offline extraction of pupil size and refraction from autorefractor frames.
//!
//! Per frame ([`detect`]): the pupil and the ring reflex in square pixels. Then the
//! calibration turns ring size into refraction and pixels into mm ([`calibration`]), a
//! verdict per frame names why a frame is rejected, and temporal rules ([`quality`]) catch
//! what one frame cannot show (saccades, blink margins, outliers). [`pipeline`] runs it
//! over a directory or a video in parallel and writes FRAMES.csv (DESIGN §6).

pub mod calibration;
pub mod detect;
pub mod ellipse;
pub mod evaluate;
pub mod overlay;
pub mod pipeline;
pub mod quality;

use std::path::PathBuf;

use crate::hardware::camera::FrameError;

/// Why a frame is kept or rejected (the `reason` column of FRAMES.csv).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reason {
    Ok,
    /// No pupil: the lid is closed or closing.
    Blink,
    /// The upper lid covers part of the pupil and cuts the ring.
    Lid,
    /// The pupil centre jumped from the previous frame.
    Saccade,
    /// The two fields of the frame disagree (motion between them).
    Combing,
    /// A ring was found but the fit is poor (residuals, gaps, clipped by the pupil).
    PoorFit,
    /// The pupil was found but no ring in it.
    NoRing,
    /// Refraction or pupil far from the running median of its neighbours.
    Outlier,
    /// Within the guard margin around a blink.
    BlinkMargin,
    /// The file could not be read.
    Unreadable,
}

impl Reason {
    pub const ALL: [Reason; 10] = [
        Reason::Ok,
        Reason::Blink,
        Reason::Lid,
        Reason::Saccade,
        Reason::Combing,
        Reason::PoorFit,
        Reason::NoRing,
        Reason::Outlier,
        Reason::BlinkMargin,
        Reason::Unreadable,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Ok => "ok",
            Reason::Blink => "blink",
            Reason::Lid => "lid",
            Reason::Saccade => "saccade",
            Reason::Combing => "combing",
            Reason::PoorFit => "poor_fit",
            Reason::NoRing => "no_ring",
            Reason::Outlier => "outlier",
            Reason::BlinkMargin => "blink_margin",
            Reason::Unreadable => "unreadable",
        }
    }

    pub fn parse(s: &str) -> Option<Reason> {
        Reason::ALL.into_iter().find(|r| r.as_str() == s)
    }

    pub fn is_valid(self) -> bool {
        self == Reason::Ok
    }
}

/// What went wrong while extracting or calibrating.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExtractError {
    #[error(transparent)]
    Frames(#[from] FrameError),
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("{}:{line}: `{field}` {problem}", path.display())]
    Invalid {
        path: PathBuf,
        line: usize,
        field: String,
        problem: String,
    },
    #[error("{what}: {problem}")]
    NotEnough { what: String, problem: String },
}

/// Pixel aspect (width / height) of a capture format: 10:11 for NTSC Rec. 601 frames
/// (720 or 704 × 480/486), 12:11 for PAL (720 or 704 × 576), else square.
pub fn pixel_aspect_for(width: usize, height: usize) -> f64 {
    match (width, height) {
        (720 | 704, 480 | 486) => 10.0 / 11.0,
        (720 | 704, 576) => 12.0 / 11.0,
        _ => 1.0,
    }
}

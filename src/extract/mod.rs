//! Offline extraction of pupil size and refraction from autorefractor frames.
//!
//! Per frame ([`detect`]): the pupil and the ring reflex in square pixels. Then the
//! calibration turns ring size into refraction and pixels into mm ([`calibration`]), a
//! verdict per frame names why a frame is rejected, and temporal rules ([`quality`]) catch
//! what one frame cannot show (saccades, blink margins, outliers). [`pipeline`] runs it
//! over a directory or a video in parallel and writes FRAMES.csv (docs/design.md §6).

pub mod calibrate;
pub mod calibration;
pub mod calibration_fit;
pub mod columns;
pub mod detect;
pub mod ellipse;
pub mod ellipse_fit;
pub mod explain;
pub mod instrument;
pub mod lid;
pub mod live;
pub mod overlay;
pub mod overlay_mask;
pub mod pipeline;
pub mod pupil;
pub mod quality;
pub mod rays;
pub mod ring;
pub mod ring_profile;
pub mod truth;
pub mod view;

use std::path::PathBuf;

use crate::base::file_error::FileError;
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

/// Why a frame got its [`Reason`]: a short code (FRAMES.csv's `detail` column) and a
/// sentence for people (`accom extract --explain`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Detail {
    None,
    /// No pupil was found (the reason is `blink`).
    NoPupil(pupil::PupilFailure),
    /// The pupil was found, the ring not (`no_ring`).
    NoRing(ring::RingFailure),
    /// The lid hides too much of the ring to fit it (`lid`).
    LidOverRing(RingArc),
    /// The upper lid covers this share of the pupil's height: a blink closing or opening,
    /// or no ring left in view (`lid`).
    LidOverPupil {
        cover: f64,
    },
    /// The ring's size differs between the frame's two fields by this much beyond the
    /// clip's typical difference, D (`combing`).
    FieldsDiffer {
        d: f64,
    },
    /// The ring's centre moved this far between the frame's two fields (`saccade`).
    FieldShift {
        mm: f64,
    },
    /// Too little of the ring was seen to fix an ellipse (`poor_fit`).
    RingArcShort(RingArc),
    /// The points seen fix the ring's size only to this standard error (`poor_fit`).
    RingImprecise {
        se_d: f64,
        limit_d: f64,
    },
    /// Measured, but the ring has the size of the instrument's ghost ring: taken for the
    /// ring because it is as bright as one (`ok`).
    RingAtGhostSize,
    /// The ring's size is outside what the instrument produces over the calibrated
    /// range and 3 D beyond it (`poor_fit`).
    RingSizeOutOfRange {
        diameter_px: f64,
    },
    /// The ring is far from round (`poor_fit`).
    RingShape {
        axis_ratio: f64,
    },
    /// The eye's centre moved this far between this frame and a neighbour (`saccade`).
    CentreJump {
        mm: f64,
    },
    /// The lid is still in the pupil next to a blink (`blink`).
    BlinkSpread,
    /// Within the guard margin of a blink (`blink_margin`).
    NearBlink,
    /// Far from the running median of the neighbours (`outlier`).
    RefractionOutlier {
        d: f64,
    },
    PupilOutlier {
        mm: f64,
    },
    /// The cylinder (as a vector) this far from the clip's median, beyond the limit
    /// (`outlier`).
    CylinderOutlier {
        d: f64,
        limit_d: f64,
    },
    /// The file could not be read (`unreadable`).
    Unreadable,
    /// The frame's size differs from the clip's first frame (`unreadable`).
    OtherSize {
        width: usize,
        height: usize,
    },
}

impl Detail {
    pub fn code(&self) -> &'static str {
        match self {
            Detail::None => "",
            Detail::NoPupil(f) => f.code(),
            Detail::NoRing(f) => f.code(),
            Detail::LidOverRing(_) => "lid_over_ring",
            Detail::LidOverPupil { .. } => "lid_over_pupil",
            Detail::FieldsDiffer { .. } => "fields_differ",
            Detail::FieldShift { .. } => "eye_moved_between_fields",
            Detail::RingArcShort(_) => "ring_arc_short",
            Detail::RingImprecise { .. } => "ring_imprecise",
            Detail::RingAtGhostSize => "ring_at_ghost_size",
            Detail::RingSizeOutOfRange { .. } => "ring_size_out_of_range",
            Detail::RingShape { .. } => "ring_not_round",
            Detail::CentreJump { .. } => "centre_jump",
            Detail::BlinkSpread => "lid_next_to_blink",
            Detail::NearBlink => "within_blink_margin",
            Detail::RefractionOutlier { .. } => "refraction_off_running_median",
            Detail::PupilOutlier { .. } => "pupil_off_running_median",
            Detail::CylinderOutlier { .. } => "cylinder_off_clip_median",
            Detail::Unreadable => "unreadable_file",
            Detail::OtherSize { .. } => "frame_size_differs",
        }
    }

    pub fn describe(&self) -> String {
        match self {
            Detail::None => "measured".into(),
            Detail::NoPupil(f) => f.describe(),
            Detail::NoRing(f) => f.describe(),
            Detail::LidOverRing(arc) => format!("the upper lid hides the ring: {}", arc.describe()),
            Detail::LidOverPupil { cover } => format!(
                "the upper lid covers {:.0} % of the pupil's height (a blink, or no ring left in view)",
                100.0 * cover
            ),
            Detail::FieldsDiffer { d } => format!(
                "the ring's size differs by {d:+.2} D between the frame's two fields (a lens changed during the frame)"
            ),
            Detail::FieldShift { mm } => {
                format!("the eye moved {mm:.3} mm between the frame's two fields")
            }
            Detail::RingArcShort(arc) => format!("too little of the ring is seen: {}", arc.describe()),
            Detail::RingImprecise { se_d, limit_d } => format!(
                "the ring's points fix its size only to ±{se_d:.3} D (limit {limit_d:.3} D): a faint or noisy ring"
            ),
            Detail::RingSizeOutOfRange { diameter_px } => format!(
                "the ring is {diameter_px:.1} px across, outside the sizes this instrument makes"
            ),
            Detail::RingAtGhostSize => {
                "measured; the ring has the size of the instrument's ghost ring and was taken for the ring by its brightness".into()
            }
            Detail::RingShape { axis_ratio } => {
                format!("the ring's axes differ too much (ratio {axis_ratio:.2})")
            }
            Detail::CentreJump { mm } => {
                format!("the eye moved {mm:.3} mm between this frame and a neighbour")
            }
            Detail::BlinkSpread => "the lid is still in the pupil next to a blink".into(),
            Detail::NearBlink => "within the guard margin of a blink".into(),
            Detail::RefractionOutlier { d } => {
                format!("refraction {d:+.2} D from the running median of its neighbours")
            }
            Detail::PupilOutlier { mm } => {
                format!("pupil {mm:+.2} mm from the running median of its neighbours")
            }
            Detail::CylinderOutlier { d, limit_d } => format!(
                "cylinder {d:.2} D from the clip's median (limit {limit_d:.2} D): an eye's astigmatism does not change like that within a session"
            ),
            Detail::Unreadable => "the file could not be read".into(),
            Detail::OtherSize { width, height } => {
                format!("the frame is {width}×{height}, unlike the clip's first frame")
            }
        }
    }
}

/// What was seen of a ring that could not be fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RingArc {
    /// Share of the ring's rays whose ridge the fit used.
    pub used: f64,
    /// The widest stretch of the ring without a point, degrees.
    pub gap_deg: f64,
    /// Shares of the rays hidden by the upper lid and beyond the pupil's edge.
    pub hidden_by_lid: f64,
    pub hidden_by_edge: f64,
}

impl RingArc {
    fn describe(&self) -> String {
        format!(
            "{:.0} % of it used, a {:.0}° gap ({:.0} % hidden by the lid, {:.0} % beyond the pupil's edge)",
            100.0 * self.used,
            self.gap_deg,
            100.0 * self.hidden_by_lid,
            100.0 * self.hidden_by_edge
        )
    }
}

/// A frame's verdict: the reason and what led to it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Verdict {
    pub reason: Reason,
    pub detail: Detail,
}

impl Verdict {
    pub const OK: Verdict = Verdict {
        reason: Reason::Ok,
        detail: Detail::None,
    };

    pub fn new(reason: Reason, detail: Detail) -> Self {
        Verdict { reason, detail }
    }

    pub fn is_valid(&self) -> bool {
        self.reason.is_valid()
    }
}

/// What went wrong while extracting or calibrating.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExtractError {
    #[error(transparent)]
    Frames(#[from] FrameError),
    #[error(transparent)]
    File(#[from] FileError),
    #[error(transparent)]
    Parse(#[from] crate::base::fields::TomlError),
    #[error(transparent)]
    Invalid(#[from] crate::base::fields::FieldError),
    #[error("{what}: {problem}")]
    NotEnough { what: String, problem: String },
    #[error(
        "{}: the frame is {}×{} but the clip's first frame is {}×{}; a clip must hold frames of one size",
        path.display(), size.0, size.1, first.0, first.1
    )]
    MixedSizes {
        path: PathBuf,
        size: (usize, usize),
        first: (usize, usize),
    },
    #[error(
        "{}: the frames are {}×{} but {} was calibrated on {}×{} frames; calibrate this instrument \
            (accom calibrate) with a recording of this size",
        path.display(), size.0, size.1, calibration.display(), calibrated.0, calibrated.1
    )]
    NotCalibratedSize {
        path: PathBuf,
        size: (usize, usize),
        calibration: PathBuf,
        calibrated: (usize, usize),
    },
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

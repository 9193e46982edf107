//! What each column of FRAMES.csv means, written beside it as `frames.json` (the
//! BIDS-style sidecar of `base::columns`). Pixel columns are square pixels (x scaled by the
//! pixel aspect); `docs/extraction.md` says how each is measured.

use crate::base::columns::Column;

pub const FRAMES: &[Column] = &[
    Column::plain(
        "frame",
        "Position of the frame in name order (or in the video), from 0.",
    ),
    Column::with_units(
        "t_s",
        "s",
        "Capture time: the recorder's index or timestamps.csv, else frame / fps.",
    ),
    Column::with_units(
        "pupil_mm",
        "mm",
        "Pupil diameter (the fitted ellipse's mean diameter through the calibration's mm per pixel).",
    ),
    Column::with_units(
        "refraction_d",
        "D",
        "Spherical-equivalent refraction M = sphere + cylinder/2 from the ring's axes through the calibration; accommodation is a baseline minus it.",
    ),
    Column::levels(
        "valid",
        "Whether the frame's numbers count (reason = ok).",
        &[
            ("1", "measured and kept"),
            ("0", "rejected: see reason and detail"),
        ],
    ),
    Column::levels(
        "reason",
        "Why the frame was kept or rejected.",
        &[
            ("ok", "measured and kept"),
            ("blink", "the eye is closed or no pupil is found"),
            ("lid", "the upper lid covers the ring or the pupil"),
            ("saccade", "the pupil centre jumped between frames"),
            (
                "combing",
                "the two interlaced fields differ (the eye moved within the frame)",
            ),
            (
                "poor_fit",
                "the ring's points scatter, are few, or are not round",
            ),
            ("no_ring", "a pupil but no ring reflex"),
            ("outlier", "refraction or pupil far from the running median"),
            ("blink_margin", "within the margin around a blink"),
            (
                "unreadable",
                "the file could not be read, or differs in size",
            ),
        ],
    ),
    Column::with_units(
        "sphere_d",
        "D",
        "Sphere of the sphero-cylindrical refraction.",
    ),
    Column::with_units(
        "cylinder_d",
        "D",
        "Cylinder (minus-cylinder form) from the ring's elongation.",
    ),
    Column::with_units(
        "axis_deg",
        "deg",
        "Cylinder axis, counter-clockwise from image right as seen on screen, 0–180.",
    ),
    Column::with_units("pupil_x_px", "px", "Pupil centre, x from the left."),
    Column::with_units("pupil_y_px", "px", "Pupil centre, y from the top."),
    Column::with_units("pupil_diameter_px", "px", "Pupil's mean diameter."),
    Column::with_units("ring_x_px", "px", "Ring reflex centre, x from the left."),
    Column::with_units("ring_y_px", "px", "Ring reflex centre, y from the top."),
    Column::with_units(
        "ring_major_px",
        "px",
        "Ring ellipse's major axis (full length).",
    ),
    Column::with_units(
        "ring_minor_px",
        "px",
        "Ring ellipse's minor axis (full length).",
    ),
    Column::with_units(
        "ring_angle_deg",
        "deg",
        "Ring ellipse's major-axis angle from the x axis in image coordinates (y down).",
    ),
    Column::with_units(
        "ring_rms_px",
        "px",
        "RMS distance of the ring's edge points from the fitted ellipse.",
    ),
    Column::plain(
        "combing",
        "Interlace combing index around the pupil (about 0.5–1 when still); informational: frames are rejected by the two fields' own fits (eye_moved_between_fields, fields_differ).",
    ),
    Column::plain("file", "The frame's file name (empty for a video)."),
    Column::plain(
        "detail",
        "A finer code for the reason (e.g. lid_over_ring, ring_arc_short, refraction_off_running_median); empty when measured.",
    ),
    Column::plain(
        "ring_used",
        "Share of the ring's rays whose ridge the fit used (0–1); the rest hidden by the lid, beyond the pupil's edge, on a glint or off the fit.",
    ),
    Column::with_units(
        "ring_se_d",
        "D",
        "Standard error of the refraction from how well the ring's points fix its mean diameter (frames above 0.1 D are rejected as ring_imprecise).",
    ),
    Column::with_units(
        "ring_width_px",
        "px",
        "Width (standard deviation) of the ring's ridge.",
    ),
    Column::plain(
        "lid_cover",
        "Share of the pupil's height the upper lid covers at the pupil's centre (0 when it does not reach into the pupil).",
    ),
];

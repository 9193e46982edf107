//! What each column of the tables `accom export` writes means, written beside each as its
//! BIDS-style sidecar (`base::columns`). Columns that several tables share are defined once
//! (those the session folder's tables have too, in `record::columns`).

use crate::base::columns::Column;
use crate::record::columns::{
    BLOCK, CONDITION, DELTA_D, LENS_POWER_D, METHOD, PROTOCOL, SESSION, STIMULUS, SUBJECT, TRIAL,
};

const T_S: Column = Column::with_units("t_s", "s", "Time from stimulus onset (the flip).");
const MEASURE: Column = Column::levels(
    "measure",
    "The per-trial value analysed.",
    &[
        ("response_d", "mean accommodation in the response window"),
        ("gain", "response_d / delta_d"),
    ],
);
const MODEL: Column = Column::levels(
    "model",
    "The analysis of variance the row belongs to.",
    &[
        ("factorial", "trials as independent observations"),
        (
            "repeated-measures",
            "subjects as the random factor (cell means per subject)",
        ),
    ],
);

pub const TRACES: &[Column] = &[
    SUBJECT,
    SESSION,
    TRIAL,
    CONDITION,
    DELTA_D,
    T_S,
    Column::with_units(
        "accommodation_d",
        "D",
        "Accommodation: the trial's pre-stimulus baseline refraction minus this frame's (positive: focused nearer). Empty for a rejected frame.",
    ),
    Column::with_units("pupil_mm", "mm", "Pupil diameter."),
    Column::levels(
        "valid",
        "Whether the sample counts.",
        &[("1", "valid"), ("0", "rejected frame or no baseline")],
    ),
];

pub const TRIALS: &[Column] = &[
    SUBJECT,
    SESSION,
    TRIAL,
    CONDITION,
    METHOD,
    DELTA_D,
    STIMULUS,
    LENS_POWER_D,
    BLOCK,
    Column::with_units(
        "onset_s",
        "s",
        "Stimulus onset (the flip) on the session clock.",
    ),
    Column::with_units(
        "baseline_refraction_d",
        "D",
        "Mean valid refraction over the baseline window before onset (default 0.5 s).",
    ),
    Column::plain(
        "valid_fraction",
        "Fraction of the trial's samples that are valid, 0–1.",
    ),
    Column::with_units(
        "response_d",
        "D",
        "Mean accommodation over the response window (default 0.5–3 s after onset).",
    ),
    Column::plain("gain", "response_d / delta_d (empty when delta_d is 0)."),
];

pub const SUMMARY: &[Column] = &[
    SUBJECT,
    PROTOCOL,
    CONDITION,
    DELTA_D,
    Column::plain("trials", "Trials in the cell."),
    Column::with_units("mean_response_d", "D", "Mean of the trials' response_d."),
    Column::with_units(
        "sd_response_d",
        "D",
        "Sample standard deviation (n − 1) of the trials' response_d.",
    ),
    Column::with_units(
        "median_response_d",
        "D",
        "Median of the trials' response_d.",
    ),
    Column::plain("gain", "mean_response_d / delta_d."),
];

pub const MEDIAN_TRACES: &[Column] = &[
    SUBJECT,
    PROTOCOL,
    CONDITION,
    DELTA_D,
    T_S,
    Column::with_units(
        "median_accommodation_d",
        "D",
        "Median over the cell's trials of the running-median-smoothed accommodation at t_s.",
    ),
    Column::with_units(
        "mad_d",
        "D",
        "Median absolute deviation of those trials about the median.",
    ),
    Column::plain("trials", "Trials with a value at t_s."),
];

pub const ANOVA: &[Column] = &[
    PROTOCOL,
    MODEL,
    MEASURE,
    Column::plain(
        "term",
        "Effect: a factor, an interaction, or an error or total row.",
    ),
    Column::plain("df", "Degrees of freedom of the term."),
    Column::plain("ss", "Sum of squares (in the measure's units squared)."),
    Column::plain("ms", "Mean square, ss / df."),
    Column::plain("f", "F statistic, ms / the error term's ms."),
    Column::plain("p", "p value of F (uncorrected)."),
    Column::plain("error_term", "The term F is tested against."),
    Column::plain("df_error", "Degrees of freedom of the error term."),
    Column::plain(
        "epsilon_gg",
        "Greenhouse–Geisser epsilon (repeated measures; empty otherwise).",
    ),
    Column::plain(
        "p_gg",
        "p value with both degrees of freedom scaled by epsilon_gg.",
    ),
];

pub const PAIRWISE: &[Column] = &[
    PROTOCOL,
    MODEL,
    MEASURE,
    Column::with_units(
        "delta_d",
        "D",
        "The change the comparison is made at (empty: over all changes).",
    ),
    Column::plain("condition_a", "First condition compared."),
    Column::plain("condition_b", "Second condition compared."),
    Column::plain("mean_a", "Mean of the measure in condition_a."),
    Column::plain("mean_b", "Mean of the measure in condition_b."),
    Column::plain("difference", "mean_a − mean_b."),
    Column::plain(
        "se",
        "Standard error of the difference (repeated measures: of the subjects' paired differences; factorial: from the model's residual mean square).",
    ),
    Column::plain("t", "t statistic, difference / se."),
    Column::plain("df", "Degrees of freedom of t."),
    Column::plain("p", "Two-tailed p value (uncorrected)."),
    Column::plain(
        "p_bonferroni",
        "p times the comparisons in the family, at most 1.",
    ),
    Column::plain("comparisons", "Comparisons in the Bonferroni family."),
];

pub const ANSWERS: &[Column] = &[
    SUBJECT,
    PROTOCOL,
    TRIAL,
    Column::plain(
        "pairing",
        "The two methods compared, as first-vs-second of the pairing's name.",
    ),
    Column::with_units("focus_d", "D", "Focal distance the ball was shown at."),
    Column::plain("first_shown", "Method shown in the first interval."),
    Column::plain("second_shown", "Method shown in the second interval."),
    Column::plain("chosen_method", "Method the subject chose as giving depth."),
    Column::levels(
        "chose_pairing_first",
        "Whether the choice was the pairing's first method.",
        &[("1", "the pairing's first method"), ("0", "its second")],
    ),
    Column::with_units(
        "response_s",
        "s",
        "Time from the question to the key press.",
    ),
];

pub const CHOICES: &[Column] = &[
    Column::plain("first", "The pairing's first method."),
    Column::plain("second", "The pairing's second method."),
    Column::with_units(
        "focus_d",
        "D",
        "Focal distance, or `all` for every distance together.",
    ),
    Column::plain("n", "Answers."),
    Column::plain("chose_first", "Answers choosing the first method."),
    Column::plain("percent_first", "100 · chose_first / n."),
    Column::plain(
        "p_first_preferred_one_tailed",
        "Exact binomial p that the first method is chosen more often than half the time.",
    ),
];

//! What each column of the session folder's tables means (`schedule.csv`, `trials.csv`),
//! written beside each as its BIDS-style sidecar (`base::columns`). One definition per
//! column: the two tables share most of theirs.

use crate::base::columns::Column;

/// `trials.csv` outcomes.
pub const COMPLETE: &str = "complete";
pub const ABORTED: &str = "aborted";
pub const CUT_OFF: &str = "cut_off";

pub const SUBJECT: Column = Column::plain("subject", "Subject id the session was run for.");
pub const SESSION: Column = Column::plain("session", "Session folder name (<start>_<protocol>).");
pub const PROTOCOL: Column = Column::plain("protocol", "Protocol name.");
const SEED: Column = Column::plain(
    "seed",
    "Seed of the randomized schedule (the same seed gives the same trial order).",
);
const SIMULATED: Column = Column::levels(
    "simulated",
    "Whether the session ran on the simulated rig.",
    &[("1", "simulated rig"), ("0", "real devices")],
);
pub const TRIAL: Column = Column::plain("trial", "Trial number in the schedule, from 1.");
const ATTEMPT: Column = Column::plain(
    "attempt",
    "Attempt of this trial, from 1; a trial cut off (a kill, a crash) runs again as the next attempt.",
);
const OUTCOME: Column = Column::levels(
    "outcome",
    "How this attempt ended.",
    &[
        (
            COMPLETE,
            "the trial ran to its end (its trial_end is in the journal)",
        ),
        (
            ABORTED,
            "stopped by Ctrl-C, the Escape key or a device error; the session is incomplete",
        ),
        (
            CUT_OFF,
            "the process stopped without a word (killed, crashed); a resume runs it again",
        ),
    ],
);
pub const CONDITION: Column = Column::levels(
    "condition",
    "Experimental condition (a comparison session names the pairing).",
    &[
        (
            "real-change",
            "the tunable lens changes power; the image is sharp",
        ),
        (
            "defocus-only",
            "rendered defocus without the eye's chromatic aberration",
        ),
        (
            "defocus-plus-lca",
            "rendered defocus with the eye's chromatic aberration",
        ),
    ],
);
pub const METHOD: Column = Column::levels(
    "method",
    "Rendering method of the (first) stimulus; empty for real-change.",
    &[
        ("conventional", "defocus blur, the same in every primary"),
        (
            "chromablur",
            "defocus blur with the eye's longitudinal chromatic aberration",
        ),
        (
            "reverse",
            "chromablur with the chromatic aberration's sign reversed",
        ),
    ],
);
pub const DELTA_D: Column = Column::with_units(
    "delta_d",
    "D",
    "The stimulus's change in focal demand from fixation (positive: nearer).",
);
pub const STIMULUS: Column = Column::plain(
    "stimulus",
    "Image id in the stimulus manifest shown at stimulus onset.",
);
pub const LENS_POWER_D: Column = Column::with_units(
    "lens_power_d",
    "D",
    "Tunable-lens power in the stimulus phase.",
);
const FIXATION_LENS_POWER_D: Column = Column::with_units(
    "fixation_lens_power_d",
    "D",
    "Tunable-lens power in the fixation and blank phases.",
);
const STIMULUS_DEMAND_D: Column = Column::with_units(
    "stimulus_demand_d",
    "D",
    "Focal distance of the stimulus through the lenses (a comparison's focus distance).",
);
pub const BLOCK: Column = Column::plain("block", "Block of the schedule, from 1.");
const REPEAT: Column = Column::plain("repeat", "Repeat of this condition and change, from 1.");
const BREAK_AFTER: Column = Column::levels(
    "break_after",
    "Whether the subject gets a break after this trial.",
    &[("1", "a break follows"), ("0", "no break")],
);
const TRIAL_START_S: Column = Column::with_units(
    "trial_start_s",
    "s",
    "When the trial began, on the session clock (0 at session start; resumes continue it).",
);
const ONSET_REQUESTED_S: Column = Column::with_units(
    "onset_requested_s",
    "s",
    "When the stimulus was due on the screen, on the session clock.",
);
const ONSET_S: Column = Column::with_units(
    "onset_s",
    "s",
    "When the stimulus frame reached the screen (the flip's time), on the session clock; traces are timed from it.",
);
const ONSET_DELAY_MS: Column = Column::with_units(
    "onset_delay_ms",
    "ms",
    "onset_s minus onset_requested_s: how late the stimulus frame was.",
);
const ONSET_MISSED_REFRESHES: Column = Column::plain(
    "onset_missed_refreshes",
    "Refreshes between the one the stimulus frame was queued for and the one it reached (0: on time; empty: the display gives no frame counter).",
);
const LENS_SET_MS: Column = Column::with_units(
    "lens_set_ms",
    "ms",
    "How long the stimulus's lens command took to be acknowledged (empty: the lens did not change).",
);
const LENS_SETTLED_BEFORE_ONSET_MS: Column = Column::with_units(
    "lens_settled_before_onset_ms",
    "ms",
    "Stimulus onset minus the time the lens had settled (negative: it settled after onset; empty: the lens did not change).",
);
const TRIAL_END_S: Column = Column::with_units(
    "trial_end_s",
    "s",
    "When the trial ended, on the session clock (empty unless the outcome is complete).",
);
const FRAMES_ON_DISK: Column = Column::plain(
    "frames_on_disk",
    "Autorefractor frames stored when the trial ended, counted from session start.",
);
const SECOND_METHOD: Column = Column::plain(
    "second_method",
    "Comparison trials: rendering method of the second stimulus.",
);
const SECOND_STIMULUS: Column = Column::plain(
    "second_stimulus",
    "Comparison trials: image id of the second stimulus.",
);
const FIRST_LOW: Column = Column::plain(
    "first_low",
    "Comparison trials: image id of the low-contrast scene around the first stimulus.",
);
const SECOND_LOW: Column = Column::plain(
    "second_low",
    "Comparison trials: image id of the low-contrast scene after the second stimulus.",
);
const CHOSEN: Column = Column::levels(
    "chosen",
    "Comparison trials: the interval the subject chose.",
    &[
        ("first", "the first stimulus"),
        ("second", "the second stimulus"),
    ],
);
const CHOSEN_METHOD: Column = Column::plain(
    "chosen_method",
    "Comparison trials: the rendering method of the chosen stimulus.",
);
const RESPONSE_S: Column = Column::with_units(
    "response_s",
    "s",
    "Comparison trials: time from the question to the key press.",
);
pub const ACCOM_VERSION: Column =
    Column::plain("accom_version", "Version of accom that ran this attempt.");
pub const GIT_REVISION: Column = Column::plain(
    "git_revision",
    "Git revision of the accom build that ran this attempt.",
);

const FIXATION_IMAGE: Column = Column::plain(
    "fixation_image",
    "Follow-fixation trials: image id of the scene shown in the fixation phase, rendered for the ball at the fixation distance (empty: the fixation plane).",
);

/// Every column `schedule.csv` can have (the comparison columns only in a comparison
/// protocol's schedule, `fixation_image` only in one with a follow-fixation condition).
pub const SCHEDULE: &[Column] = &[
    TRIAL,
    CONDITION,
    METHOD,
    DELTA_D,
    STIMULUS,
    LENS_POWER_D,
    STIMULUS_DEMAND_D,
    FIXATION_LENS_POWER_D,
    BLOCK,
    REPEAT,
    BREAK_AFTER,
    SECOND_METHOD,
    SECOND_STIMULUS,
    FIRST_LOW,
    SECOND_LOW,
    FIXATION_IMAGE,
];

/// Every column `trials.csv` can have (the comparison columns only in a comparison
/// session).
pub const TRIALS: &[Column] = &[
    SUBJECT,
    SESSION,
    PROTOCOL,
    SEED,
    SIMULATED,
    TRIAL,
    ATTEMPT,
    OUTCOME,
    CONDITION,
    METHOD,
    DELTA_D,
    STIMULUS,
    LENS_POWER_D,
    FIXATION_LENS_POWER_D,
    STIMULUS_DEMAND_D,
    BLOCK,
    REPEAT,
    TRIAL_START_S,
    ONSET_REQUESTED_S,
    ONSET_S,
    ONSET_DELAY_MS,
    ONSET_MISSED_REFRESHES,
    LENS_SET_MS,
    LENS_SETTLED_BEFORE_ONSET_MS,
    TRIAL_END_S,
    FRAMES_ON_DISK,
    SECOND_METHOD,
    SECOND_STIMULUS,
    CHOSEN,
    CHOSEN_METHOD,
    RESPONSE_S,
    ACCOM_VERSION,
    GIT_REVISION,
];

//! `trials.csv` in the session folder: one row per started trial attempt, every
//! parameter on every row (as PsychoPy's trial handler writes), built from the journal
//! alone, so it can be rebuilt from any session and never disagrees with the journal.
//! Written at the end of every run and resume with its column sidecar `trials.json`.

use std::collections::BTreeMap;

use serde_json::Value;

use super::RecordError;
use super::columns::{ABORTED, COMPLETE, CUT_OFF, TRIALS as COLUMNS};
use super::event::{Entry, JournalEvent, PhaseOnset};
use super::journal::read_journal;
use crate::base::columns::{sidecar_json, sidecar_path};

#[derive(Debug, Default, serde::Serialize)]
struct TrialRow {
    subject: String,
    session: String,
    protocol: String,
    seed: String,
    simulated: String,
    trial: u64,
    attempt: u64,
    outcome: &'static str,
    condition: String,
    method: String,
    delta_d: String,
    stimulus: String,
    lens_power_d: String,
    fixation_lens_power_d: String,
    stimulus_demand_d: String,
    block: String,
    repeat: String,
    trial_start_s: String,
    onset_requested_s: String,
    onset_s: String,
    onset_delay_ms: String,
    onset_missed_refreshes: String,
    lens_set_ms: String,
    lens_settled_before_onset_ms: String,
    trial_end_s: String,
    frames_on_disk: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    second_method: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    second_stimulus: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    chosen: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    chosen_method: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    response_s: Option<String>,
    accom_version: String,
    git_revision: String,
}

/// A journal field as table text: strings as they are, numbers as JSON writes them,
/// booleans as 1/0, nothing for null or missing.
fn text(value: impl Into<Value>) -> String {
    match value.into() {
        Value::Null => String::new(),
        Value::String(s) => s,
        Value::Bool(b) => u8::from(b).to_string(),
        other => other.to_string(),
    }
}

fn ns_to_s(ns: u64) -> String {
    format!("{:.6}", ns as f64 * 1e-9)
}

fn ns_diff_ms(a_ns: u64, b_ns: u64) -> String {
    format!("{:.3}", (a_ns as f64 - b_ns as f64) * 1e-6)
}

/// The phase whose flip is the trial's stimulus onset (`first` in a comparison trial).
fn is_onset_phase(phase: &str) -> bool {
    phase == "stimulus" || phase == "first"
}

/// `trials.csv` text from a session's journal; `session` is the folder's name.
pub fn trials_csv(events: &[Entry], session: &str) -> String {
    let comparison = events.iter().any(
        |e| matches!(&e.event, JournalEvent::TrialStart(start) if start.second_method.is_some()),
    );
    let mut common = TrialRow {
        session: session.to_string(),
        ..TrialRow::default()
    };
    let mut rows: Vec<TrialRow> = Vec::new();
    // The row of each trial's latest attempt, by trial.
    let mut open: BTreeMap<u64, usize> = BTreeMap::new();
    let mut lens_set: BTreeMap<u64, (u64, u64, u64)> = BTreeMap::new();
    for e in events {
        let trial = e.trial().map(|t| t as u64);
        let row = trial.and_then(|t| open.get(&t).copied());
        match &e.event {
            JournalEvent::SessionStart(start) => {
                common.subject = start.subject.clone();
                common.protocol = start.protocol.clone();
                common.seed = text(start.seed);
                common.simulated = text(start.simulated);
                common.accom_version = start.accom_version.clone();
                common.git_revision = start.git_revision.clone();
            }
            // A resume (maybe by another build): its attempts carry its version.
            JournalEvent::SessionResume(resume) => {
                common.accom_version = resume.accom_version.clone();
                common.git_revision = resume.git_revision.clone();
            }
            JournalEvent::TrialStart(start) => {
                let t = start.trial as u64;
                rows.push(TrialRow {
                    subject: common.subject.clone(),
                    session: common.session.clone(),
                    protocol: common.protocol.clone(),
                    seed: common.seed.clone(),
                    simulated: common.simulated.clone(),
                    trial: t,
                    attempt: start.attempt as u64,
                    outcome: CUT_OFF,
                    condition: start.condition.clone(),
                    method: text(start.method.clone()),
                    delta_d: text(start.delta_d),
                    stimulus: start.stimulus.clone(),
                    lens_power_d: text(start.lens_power_d),
                    fixation_lens_power_d: text(start.fixation_lens_power_d),
                    stimulus_demand_d: text(start.stimulus_demand_d),
                    block: text(start.block),
                    repeat: text(start.repeat),
                    trial_start_s: ns_to_s(e.t_ns),
                    second_method: comparison.then(|| text(start.second_method.clone())),
                    second_stimulus: comparison.then(|| text(start.second_stimulus.clone())),
                    chosen: comparison.then(String::new),
                    chosen_method: comparison.then(String::new),
                    response_s: comparison.then(String::new),
                    accom_version: common.accom_version.clone(),
                    git_revision: common.git_revision.clone(),
                    ..TrialRow::default()
                });
                open.insert(t, rows.len() - 1);
                lens_set.remove(&t);
            }
            JournalEvent::LensSet(set) if set.purpose == "stimulus" => {
                if let Some(t) = trial {
                    lens_set.insert(t, (set.commanded_ns, set.done_ns, set.settled_ns));
                }
            }
            JournalEvent::PhaseOnset(PhaseOnset {
                phase,
                requested_ns: Some(requested),
                flip,
                ..
            }) if is_onset_phase(phase) => {
                let Some(r) = row else { continue };
                let (requested, visible) = (*requested, flip.visible_ns);
                let row = &mut rows[r];
                row.onset_requested_s = ns_to_s(requested);
                row.onset_s = ns_to_s(visible);
                row.onset_delay_ms = ns_diff_ms(visible, requested);
                row.onset_missed_refreshes = text(flip.missed_refreshes);
                if let Some((commanded, done, settled)) = trial.and_then(|t| lens_set.get(&t)) {
                    row.lens_set_ms = ns_diff_ms(*done, *commanded);
                    row.lens_settled_before_onset_ms = ns_diff_ms(visible, *settled);
                }
            }
            JournalEvent::Choice(choice) => {
                let Some(r) = row else { continue };
                let row = &mut rows[r];
                row.chosen = Some(choice.chosen.clone());
                row.chosen_method = Some(choice.chosen_method.clone());
                row.response_s = Some(format!("{:.6}", choice.response_s));
            }
            JournalEvent::TrialEnd(end) => {
                let Some(r) = row else { continue };
                let row = &mut rows[r];
                row.outcome = COMPLETE;
                row.trial_end_s = ns_to_s(e.t_ns);
                row.frames_on_disk = text(end.frames_on_disk);
            }
            JournalEvent::TrialAborted { .. } => {
                if let Some(r) = row
                    && rows[r].outcome == CUT_OFF
                {
                    rows[r].outcome = ABORTED;
                }
            }
            _ => {}
        }
    }
    crate::base::table::write_rows(rows)
}

/// Writes `trials.csv` and `trials.json` into a session folder from its journal.
pub fn write(dir: &super::session_dir::SessionDir) -> Result<(), RecordError> {
    let events = read_journal(&dir.events_jsonl())?;
    let csv = trials_csv(&events, &dir.name());
    let path = dir.trials_csv();
    super::store::write_atomically(&path, csv.as_bytes())?;
    super::store::write_atomically(&sidecar_path(&path), sidecar_json(&csv, COLUMNS).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::base::columns::undescribed;
    use crate::base::table::{Row, read_rows};
    use serde_json::json;

    /// Journal lines as a reader gets them (each must be a whole event of its kind).
    fn journal(lines: &[Value]) -> Vec<Entry> {
        lines
            .iter()
            .map(|l| serde_json::from_value(l.clone()).unwrap_or_else(|e| panic!("{l}: {e}")))
            .collect()
    }

    #[derive(Debug, serde::Deserialize)]
    struct Back {
        trial: u64,
        attempt: u64,
        outcome: String,
        onset_s: Option<f64>,
        onset_delay_ms: Option<f64>,
        lens_settled_before_onset_ms: Option<f64>,
        accom_version: String,
    }

    #[test]
    fn a_cut_off_attempt_a_complete_rerun_and_an_aborted_trial_each_get_a_row() {
        let events = journal(&[
            json!({"seq":0,"t_ns":0,"kind":"session_start","subject":"s1","protocol":"p",
                   "seed":7,"trials":2,"simulated":true,"accom_version":"0.1.0","git_revision":"abc"}),
            json!({"seq":1,"t_ns":1_000_000_000u64,"kind":"trial_start","trial":1,
                   "condition":"real-change","method":null,"stimulus":"sharp","lens_power_d":1.5,
                   "fixation_lens_power_d":0.5,"stimulus_demand_d":2.5,"block":1,"repeat":1,
                   "attempt":1,"delta_d":1.0}),
            json!({"seq":2,"t_ns":5_000_000_000u64,"kind":"session_resume","first_trial":1,
                   "trials_complete":0,"previous_end":"killed","forced":false,"changed":[],
                   "accom_version":"0.2.0","git_revision":"def"}),
            json!({"seq":3,"t_ns":5_000_000_000u64,"kind":"trial_start","trial":1,
                   "condition":"real-change","method":null,"stimulus":"sharp","lens_power_d":1.5,
                   "fixation_lens_power_d":0.5,"stimulus_demand_d":2.5,"block":1,"repeat":1,
                   "attempt":2,"delta_d":1.0}),
            json!({"seq":4,"t_ns":6_000_000_000u64,"kind":"lens_set","trial":1,"purpose":"stimulus",
                   "power_d":1.5,"readback_d":1.5,"commanded_ns":6_000_000_000u64,"done_ns":6_002_000_000u64,
                   "settled_ns":6_012_000_000u64}),
            json!({"seq":5,"t_ns":6_100_000_000u64,"kind":"phase_onset","trial":1,
                   "phase":"stimulus","screen":"sharp","requested_ns":6_020_000_000u64,
                   "visible_ns":6_030_000_000u64}),
            json!({"seq":6,"t_ns":9_000_000_000u64,"kind":"trial_end","trial":1,
                   "stimulus_onset_ns":6_030_000_000u64,"frames_on_disk":120}),
            json!({"seq":7,"t_ns":9_000_000_001u64,"kind":"trial_start","trial":2,
                   "condition":"defocus-plus-lca","method":"chromablur","stimulus":"cb",
                   "lens_power_d":0.5,"fixation_lens_power_d":1.5,"stimulus_demand_d":0.5,
                   "block":1,"repeat":1,"attempt":1,"delta_d":-1.0}),
            json!({"seq":8,"t_ns":9_500_000_000u64,"kind":"trial_aborted","trial":2,
                   "reason":"interrupted (Ctrl-C or a termination signal)"}),
        ]);
        let csv = trials_csv(&events, "2026_p");
        assert!(undescribed(&csv, COLUMNS).is_empty(), "{csv}");
        let rows: Vec<Row<Back>> =
            read_rows(std::path::Path::new("trials.csv"), &csv, &[]).unwrap();
        let rows: Vec<Back> = rows.into_iter().map(|r| r.value).collect();
        assert_eq!(rows.len(), 3, "{csv}");
        assert_eq!((rows[0].trial, rows[0].attempt), (1, 1));
        assert_eq!(rows[0].outcome, CUT_OFF);
        assert_eq!(rows[0].accom_version, "0.1.0");
        assert_eq!((rows[1].attempt, rows[1].outcome.as_str()), (2, COMPLETE));
        assert_eq!(rows[1].accom_version, "0.2.0");
        assert_eq!(rows[1].onset_s, Some(6.03));
        assert_eq!(rows[1].onset_delay_ms, Some(10.0));
        assert_eq!(rows[1].lens_settled_before_onset_ms, Some(18.0));
        assert_eq!(rows[2].outcome, ABORTED);
        assert_eq!(rows[2].onset_s, None);
        assert!(
            csv.lines()
                .all(|l| l.starts_with("s1,2026_p,p,7,1,") || l.starts_with("subject"))
        );
        assert!(!csv.contains("chosen"), "not a comparison session: {csv}");
    }

    #[test]
    fn a_comparison_session_has_the_choice_on_its_row() {
        let events = journal(&[
            json!({"seq":0,"t_ns":0,"kind":"session_start","subject":"s","protocol":"depth",
                   "seed":1,"trials":1,"simulated":false,"accom_version":"0.1.0","git_revision":"abc"}),
            json!({"seq":1,"t_ns":10,"kind":"trial_start","trial":1,"condition":"chromablur-vs-conventional",
                   "method":"chromablur","stimulus":"a","lens_power_d":0.0,"attempt":1,
                   "fixation_lens_power_d":0.0,"stimulus_demand_d":2.0,"block":1,"repeat":1,
                   "second_method":"conventional","focus_d":2.0,"second_stimulus":"b"}),
            json!({"seq":2,"t_ns":20,"kind":"phase_onset","trial":1,"phase":"first","screen":"a",
                   "requested_ns":15_000_000,"visible_ns":20_000_000,"missed_refreshes":0}),
            json!({"seq":3,"t_ns":30,"kind":"choice","trial":1,"chosen":"second",
                   "pairing":"chromablur-vs-conventional","focus_d":2.0,"pressed_ns":29,
                   "first_method":"chromablur","second_method":"conventional",
                   "chosen_method":"conventional","response_s":0.75}),
            json!({"seq":4,"t_ns":40,"kind":"trial_end","trial":1,"stimulus_onset_ns":20,
                   "frames_on_disk":3}),
        ]);
        let csv = trials_csv(&events, "x");
        assert!(undescribed(&csv, COLUMNS).is_empty(), "{csv}");
        let header = csv.lines().next().unwrap();
        assert!(header.contains("chosen_method"), "{header}");
        let row = csv.lines().nth(1).unwrap();
        assert!(
            row.contains(",conventional,b,second,conventional,0.750000,"),
            "{row}"
        );
        assert!(row.contains(",2.0,"), "focus distance as the demand: {row}");
        assert!(row.contains(",0.015000,0.020000,5.000,0,"), "{row}");
    }
}

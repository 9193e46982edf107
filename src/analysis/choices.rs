//! Two-alternative forced choices (the perceived-depth experiment): per pairing of
//! rendering methods, how often its first member was chosen as looking more realistically
//! deep, with an exact one-tailed binomial test against 50 % — overall and at each focus
//! distance — as CSV, markdown and a bar plot laid out like the study's Fig. 13.

use std::path::{Path, PathBuf};

use super::AnalysisError;
use super::distributions::{Tail, binomial_test};
use super::export::write_table;
use crate::plot::{Bar, PlotError, bar_chart};
use crate::record::event::JournalEvent;
use crate::record::integrity;
use crate::record::session_dir::SessionDir;
use crate::record::store::{SessionInfo, write_atomically};

/// One answer: which pairing (its members in the protocol's order), at which distance,
/// and whether the pairing's first member was chosen (whatever order they were shown in).
#[derive(Debug, Clone, PartialEq)]
pub struct Choice {
    pub first: String,
    pub second: String,
    pub focus_d: f64,
    pub chose_first: bool,
}

/// Answers to one pairing, overall (`focus_d` None) or at one distance.
#[derive(Debug, Clone, PartialEq)]
pub struct PairingResult {
    pub first: String,
    pub second: String,
    pub focus_d: Option<f64>,
    pub n: u64,
    pub chose_first: u64,
    pub percent_first: f64,
    /// One-tailed `P(X ≥ chose_first)` for X ~ Binomial(n, ½): the first member preferred.
    pub p_first_preferred: f64,
}

/// Pairings in order of first appearance; per pairing the overall result, then one per
/// distance in increasing order.
pub fn summarise(choices: &[Choice]) -> Vec<PairingResult> {
    let mut pairings: Vec<(String, String)> = Vec::new();
    for c in choices {
        let key = (c.first.clone(), c.second.clone());
        if !pairings.contains(&key) {
            pairings.push(key);
        }
    }
    let result = |first: &str, second: &str, focus_d: Option<f64>| {
        let picked: Vec<bool> = choices
            .iter()
            .filter(|c| c.first == first && c.second == second)
            .filter(|c| focus_d.is_none_or(|d| (c.focus_d - d).abs() < 1e-9))
            .map(|c| c.chose_first)
            .collect();
        let n = picked.len() as u64;
        let k = picked.iter().filter(|&&b| b).count() as u64;
        PairingResult {
            first: first.to_string(),
            second: second.to_string(),
            focus_d,
            n,
            chose_first: k,
            percent_first: if n > 0 {
                100.0 * k as f64 / n as f64
            } else {
                f64::NAN
            },
            p_first_preferred: binomial_test(k, n, 0.5, Tail::Greater),
        }
    };
    let mut out = Vec::new();
    for (first, second) in &pairings {
        out.push(result(first, second, None));
        let mut distances: Vec<f64> = choices
            .iter()
            .filter(|c| &c.first == first && &c.second == second)
            .map(|c| c.focus_d)
            .collect();
        distances.sort_by(f64::total_cmp);
        distances.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        out.extend(
            distances
                .into_iter()
                .map(|d| result(first, second, Some(d))),
        );
    }
    out
}

/// Whether a session ran a comparison protocol (its schedule has the second stimulus).
pub fn is_comparison_session(dir: &SessionDir) -> bool {
    crate::base::input_file::read_text(
        &dir.schedule_csv(),
        crate::base::input_file::TABLE_CAP_BYTES,
    )
    .is_ok_and(|s| {
        s.lines()
            .next()
            .is_some_and(|h| h.contains("second_stimulus"))
    })
}

/// One answered trial as the journal has it.
#[derive(Debug, Clone, PartialEq)]
struct AnsweredTrial {
    pub subject: String,
    pub protocol: String,
    pub trial: u64,
    pub choice: Choice,
    pub first_shown: String,
    pub second_shown: String,
    pub chosen_method: String,
    pub response_s: f64,
}

/// The answers a session's journal holds (`choice` events; a trial run twice counts its
/// last answer).
fn read_answers(dir: &SessionDir) -> Result<Vec<AnsweredTrial>, AnalysisError> {
    let info = SessionInfo::load(dir)?;
    let events = crate::record::journal::read_journal(&dir.events_jsonl())?;
    let mut answers: Vec<AnsweredTrial> = Vec::new();
    for (line, e) in events.iter().enumerate() {
        let JournalEvent::Choice(c) = &e.event else {
            continue;
        };
        let (first, second) = c
            .pairing
            .split_once("-vs-")
            .ok_or_else(|| AnalysisError::Bad {
                path: dir.events_jsonl(),
                line: line + 1,
                problem: "the pairing is not FIRST-vs-SECOND".into(),
            })?;
        let answer = AnsweredTrial {
            subject: info.subject.clone(),
            protocol: info.protocol_name.clone(),
            trial: c.trial as u64,
            choice: Choice {
                first: first.to_string(),
                second: second.to_string(),
                focus_d: c.focus_d,
                chose_first: c.chosen_method == first,
            },
            first_shown: c.first_method.clone(),
            second_shown: c.second_method.clone(),
            chosen_method: c.chosen_method.clone(),
            response_s: c.response_s,
        };
        answers.retain(|a| a.trial != answer.trial);
        answers.push(answer);
    }
    answers.sort_by_key(|a| a.trial);
    Ok(answers)
}

pub const ANSWERS_HEADER: &str = "subject,protocol,trial,pairing,focus_d,first_shown,second_shown,chosen_method,chose_pairing_first,response_s";

/// Exports comparison sessions: every answer (`choices.csv`), per pairing and distance
/// (`depth_choices.csv`, `depth_choices.md`) and the bar plot per subject and protocol
/// (`plots/<subject>_<protocol>_choices.png`), plus all subjects together when several.
/// A session that is not whole is refused unless `allow_incomplete`.
pub fn export_choices(
    dirs: &[SessionDir],
    out: &Path,
    allow_incomplete: bool,
) -> Result<Vec<PathBuf>, AnalysisError> {
    let mut answers = Vec::new();
    for dir in dirs {
        let trials = crate::record::schedule::read_csv(&dir.schedule_csv())?.len();
        let (_, problems) = integrity::check_session(dir, trials)?;
        integrity::accept(dir, problems, allow_incomplete, super::export::EXPORT_HINT)
            .map_err(crate::record::RecordError::from)?;
        answers.extend(read_answers(dir)?);
    }
    let plots = out.join("plots");
    std::fs::create_dir_all(&plots).map_err(|source| AnalysisError::Io {
        path: plots.clone(),
        source,
    })?;
    let write = |path: PathBuf, text: &str| -> Result<PathBuf, AnalysisError> {
        write_atomically(&path, text.as_bytes())?;
        Ok(path)
    };
    let header: Vec<&str> = ANSWERS_HEADER.split(',').collect();
    let rows = crate::base::table::write_records(
        &header,
        answers.iter().map(|a| {
            [
                a.subject.clone(),
                a.protocol.clone(),
                a.trial.to_string(),
                format!("{}-vs-{}", a.choice.first, a.choice.second),
                a.choice.focus_d.to_string(),
                a.first_shown.clone(),
                a.second_shown.clone(),
                a.chosen_method.clone(),
                u8::from(a.choice.chose_first).to_string(),
                format!("{:.3}", a.response_s),
            ]
        }),
    );
    let all: Vec<Choice> = answers.iter().map(|a| a.choice.clone()).collect();
    let results = summarise(&all);
    let mut files = vec![
        write_table(&out.join("choices.csv"), &rows, super::columns::ANSWERS)?,
        write_table(
            &out.join("depth_choices.csv"),
            &choices_csv(&results),
            super::columns::CHOICES,
        )?,
        write(
            out.join("depth_choices.md"),
            &choices_markdown("Perceived depth: forced choices", &results),
        )?,
    ];
    let mut groups: Vec<(String, String)> = answers
        .iter()
        .map(|a| (a.subject.clone(), a.protocol.clone()))
        .collect();
    groups.sort();
    groups.dedup();
    for (subject, protocol) in &groups {
        let mine: Vec<Choice> = answers
            .iter()
            .filter(|a| &a.subject == subject && &a.protocol == protocol)
            .map(|a| a.choice.clone())
            .collect();
        let path = plots.join(format!("{subject}_{protocol}_choices.png"));
        files.extend(plot_choices(
            &path,
            &format!("{subject}: {protocol}"),
            &summarise(&mine),
        )?);
    }
    if groups.len() > 1 {
        let path = plots.join("all_choices.png");
        files.extend(plot_choices(&path, "all subjects", &results)?);
    }
    Ok(files)
}

pub const CHOICES_HEADER: &str =
    "first,second,focus_d,n,chose_first,percent_first,p_first_preferred_one_tailed";

pub fn choices_csv(results: &[PairingResult]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for r in results {
        rows.push(vec![
            r.first.to_string(),
            r.second.to_string(),
            r.focus_d
                .map_or("all".to_string(), |d| format!("{d}"))
                .to_string(),
            r.n.to_string(),
            r.chose_first.to_string(),
            format!("{:.2}", r.percent_first),
            format!("{:.6}", r.p_first_preferred),
        ]);
    }
    let header: Vec<&str> = CHOICES_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

pub fn choices_markdown(title: &str, results: &[PairingResult]) -> String {
    let mut out = format!(
        "# {title}\n\nPercentage of trials on which the first member of each pairing was chosen \
         as looking more realistically deep, with the exact one-tailed binomial test against \
         50 % (`*`: p < 0.05).\n\n| pairing | distance (D) | n | chose first | % | p (one-tailed) |\n\
         | --- | --- | --- | --- | --- | --- |\n"
    );
    for r in results {
        out.push_str(&format!(
            "| {} vs {} | {} | {} | {} | {:.1} | {:.4}{} |\n",
            r.first,
            r.second,
            r.focus_d.map_or("all".to_string(), |d| format!("{d}")),
            r.n,
            r.chose_first,
            r.percent_first,
            r.p_first_preferred,
            if r.p_first_preferred < 0.05 { " *" } else { "" }
        ));
    }
    out
}

/// The overall result of each pairing as a bar (± one binomial standard error), with the
/// 50 % chance level dashed.
/// Returns the files written (PNG and SVG).
fn plot_choices(
    path: &Path,
    title: &str,
    results: &[PairingResult],
) -> Result<Vec<PathBuf>, PlotError> {
    let bars: Vec<Bar> = results
        .iter()
        .filter(|r| r.focus_d.is_none() && r.n > 0)
        .map(|r| {
            let p = r.percent_first / 100.0;
            let se = 100.0 * (p * (1.0 - p) / r.n as f64).sqrt();
            Bar {
                label: format!("{} vs {}", r.first, r.second),
                value: r.percent_first,
                low: (r.percent_first - se).max(0.0),
                high: (r.percent_first + se).min(100.0),
                marked: r.p_first_preferred < 0.05,
            }
        })
        .collect();
    bar_chart(
        path,
        title,
        &bars,
        "chose the first (%)",
        (0.0, 100.0),
        Some(50.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answers(first: &str, second: &str, focus_d: f64, yes: usize, no: usize) -> Vec<Choice> {
        (0..yes + no)
            .map(|i| Choice {
                first: first.into(),
                second: second.into(),
                focus_d,
                chose_first: i < yes,
            })
            .collect()
    }

    #[test]
    fn fifteen_of_twenty_is_the_exact_one_tailed_binomial() {
        let mut choices = answers("chromablur", "conventional", 0.5, 8, 2);
        choices.extend(answers("chromablur", "conventional", 2.0, 7, 3));
        choices.extend(answers("conventional", "reverse", 0.5, 5, 5));
        let results = summarise(&choices);
        assert_eq!(results.len(), 5);
        let all = &results[0];
        assert_eq!((all.focus_d, all.n, all.chose_first), (None, 20, 15));
        assert_eq!(all.percent_first, 75.0);
        // Σ_{k=15}^{20} C(20, k) / 2^20 = 21700 / 1048576.
        assert!((all.p_first_preferred - 21700.0 / 1048576.0).abs() < 1e-12);
        // 8 of 10: (45 + 10 + 1) / 1024.
        assert_eq!(results[1].focus_d, Some(0.5));
        assert!((results[1].p_first_preferred - 56.0 / 1024.0).abs() < 1e-12);
        assert_eq!(results[2].focus_d, Some(2.0));
        // 5 of 10: P(X ≥ 5) = 638 / 1024.
        let even = &results[3];
        assert_eq!((even.first.as_str(), even.n), ("conventional", 10));
        assert!((even.p_first_preferred - 638.0 / 1024.0).abs() < 1e-12);
        let csv = choices_csv(&results);
        assert!(csv.starts_with(CHOICES_HEADER));
        assert!(
            csv.contains("chromablur,conventional,all,20,15,75.00,0.020695"),
            "{csv}"
        );
        let md = choices_markdown("t", &results);
        assert!(
            md.contains("| chromablur vs conventional | all | 20 | 15 | 75.0 | 0.0207 * |"),
            "{md}"
        );
        assert!(
            md.contains("| conventional vs reverse | all | 10 | 5 | 50.0 | 0.6230 |"),
            "{md}"
        );
    }

    #[test]
    fn the_bar_plot_is_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("choices.png");
        let mut choices = answers("chromablur", "conventional", 1.0, 15, 5);
        choices.extend(answers("chromablur", "reverse", 1.0, 17, 3));
        choices.extend(answers("conventional", "reverse", 1.0, 9, 11));
        let files = plot_choices(&path, "perceived depth", &summarise(&choices)).unwrap();
        assert_eq!(files, [path.clone(), dir.path().join("choices.svg")]);
        let svg = std::fs::read_to_string(&files[1]).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.contains("chromablur vs reverse"),
            "{svg}"
        );
        let image = image::open(&path).unwrap().to_rgb8();
        let inked = image.pixels().filter(|p| p.0 != [255, 255, 255]).count();
        assert!(inked as f64 > 0.05 * (image.width() * image.height()) as f64);
    }
}

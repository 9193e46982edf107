//! The study's statistics on exported trials, per protocol: an ANOVA of each trial's
//! response over the response window with factors subject, condition and change, pairwise
//! comparisons of the conditions with Bonferroni correction, and (with two or more
//! subjects) the within-subject repeated-measures ANOVA on per-subject cell means.
//! Written as `anova.csv`, `pairwise.csv` and `statistics.md`.
//!
//! One file past 600 lines (with its tests): the statistics of one export, from the trials
//! to the three files they are written to.

use std::collections::BTreeMap;

use super::comparisons::{Comparison, marginal_comparisons, paired_comparisons, sample_mean_sd};
use super::stats::{AnovaRow, Factor, Observation, factorial_anova, repeated_measures_anova};
use super::traces::{
    Measure, PairwiseFamily, SessionTraces, change_label, condition_rank, opt, title_of,
};

/// Comparisons of the conditions, overall or at one change.
#[derive(Debug, Clone, PartialEq)]
pub struct Family {
    /// `None`: marginal over changes (and subjects).
    pub delta_d: Option<f64>,
    pub comparisons: Vec<Comparison>,
}

/// One analysis of one protocol.
#[derive(Debug, Clone, PartialEq)]
pub struct Analysis {
    pub model: &'static str,
    pub rows: Vec<AnovaRow>,
    pub families: Vec<Family>,
}

/// Mean, SD and count of the measure per condition × change (pooled over subjects).
#[derive(Debug, Clone, PartialEq)]
pub struct CellRow {
    pub condition: String,
    pub delta_d: f64,
    pub n: usize,
    pub mean: f64,
    pub sd: f64,
}

/// Everything computed for one protocol; an analysis that cannot be run says why.
#[derive(Debug, Clone, PartialEq)]
pub struct ProtocolStatistics {
    pub protocol: String,
    pub measure: Measure,
    pub window_s: (f64, f64),
    pub family: PairwiseFamily,
    pub subjects: Vec<String>,
    pub used: usize,
    pub excluded: usize,
    pub cells: Vec<CellRow>,
    pub factorial: Result<Analysis, String>,
    pub repeated: Result<Analysis, String>,
}

const FACTORIAL: &str = "factorial";
const REPEATED: &str = "repeated-measures";

/// Runs the statistics for every protocol among `sessions`.
pub fn analyse(
    sessions: &[SessionTraces],
    measure: Measure,
    window_s: (f64, f64),
    family: PairwiseFamily,
) -> Vec<ProtocolStatistics> {
    let mut by_protocol: BTreeMap<&str, Vec<&SessionTraces>> = BTreeMap::new();
    for s in sessions {
        by_protocol.entry(&s.protocol).or_default().push(s);
    }
    by_protocol
        .into_iter()
        .map(|(protocol, sessions)| {
            analyse_protocol(protocol, &sessions, measure, window_s, family)
        })
        .collect()
}

/// One Bonferroni family of every comparison at every change (the overall one apart).
fn pool_changes(families: &mut [Family]) {
    let m: usize = families
        .iter()
        .filter(|f| f.delta_d.is_some())
        .map(|f| f.comparisons.len())
        .sum();
    for c in families
        .iter_mut()
        .filter(|f| f.delta_d.is_some())
        .flat_map(|f| f.comparisons.iter_mut())
    {
        c.comparisons = m;
        c.p_bonferroni = (c.p * m as f64).min(1.0);
    }
}

fn analyse_protocol(
    protocol: &str,
    sessions: &[&SessionTraces],
    measure: Measure,
    window_s: (f64, f64),
    family: PairwiseFamily,
) -> ProtocolStatistics {
    let mut subjects: Vec<String> = sessions.iter().map(|s| s.subject.clone()).collect();
    subjects.sort();
    subjects.dedup();
    let mut conditions: Vec<String> = Vec::new();
    let mut deltas: Vec<f64> = Vec::new();
    let mut data: Vec<(usize, String, f64, f64)> = Vec::new();
    let mut excluded = 0;
    for s in sessions {
        let subject = subjects.iter().position(|x| *x == s.subject).unwrap_or(0);
        for t in &s.trials {
            let value = match measure {
                Measure::Gain => t.gain,
                Measure::Response => t.response_d,
            };
            match value {
                Some(v) if v.is_finite() => {
                    conditions.push(t.trial.condition.clone());
                    deltas.push(t.trial.delta_d);
                    data.push((subject, t.trial.condition.clone(), t.trial.delta_d, v));
                }
                _ => excluded += 1,
            }
        }
    }
    conditions.sort_by_key(|c| condition_rank(c));
    conditions.dedup();
    deltas.sort_by(f64::total_cmp);
    deltas.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    let delta_index = |d: f64| {
        deltas
            .iter()
            .position(|x| (x - d).abs() < 1e-9)
            .unwrap_or(0)
    };
    let condition_index = |c: &str| conditions.iter().position(|x| x == c).unwrap_or(0);

    let mut cells = Vec::new();
    for c in &conditions {
        for &d in &deltas {
            let values: Vec<f64> = data
                .iter()
                .filter(|x| x.1 == *c && (x.2 - d).abs() < 1e-9)
                .map(|x| x.3)
                .collect();
            if values.is_empty() {
                continue;
            }
            let n = values.len();
            let (mean, sd) = sample_mean_sd(&values);
            let sd = if n > 1 { sd } else { f64::NAN };
            cells.push(CellRow {
                condition: c.clone(),
                delta_d: d,
                n,
                mean,
                sd,
            });
        }
    }

    let condition_factor = Factor::new("condition", conditions.clone());
    let delta_factor = Factor::new("change", deltas.iter().map(|&d| change_label(d)).collect());
    let with_subject = subjects.len() > 1;
    let mut factors = Vec::new();
    if with_subject {
        factors.push(Factor::new("subject", subjects.clone()));
    }
    factors.push(condition_factor.clone());
    factors.push(delta_factor.clone());
    let offset = usize::from(with_subject);
    let observations: Vec<Observation> = data
        .iter()
        .map(|(s, c, d, v)| {
            let mut levels = Vec::new();
            if with_subject {
                levels.push(*s);
            }
            levels.push(condition_index(c));
            levels.push(delta_index(*d));
            Observation { levels, y: *v }
        })
        .collect();
    let mut factorial = if conditions.len() < 2 {
        Err("fewer than two conditions".to_string())
    } else {
        factorial_anova(&factors, &observations)
            .map_err(|e| e.to_string())
            .and_then(|rows| {
                let residual = rows.last().cloned().ok_or("no residual")?;
                if residual.df < 1.0 {
                    return Err("no residual degrees of freedom (one trial per cell)".into());
                }
                let mut families = vec![Family {
                    delta_d: None,
                    comparisons: marginal_comparisons(
                        &factors,
                        &observations,
                        offset,
                        None,
                        &residual,
                    ),
                }];
                for (k, &d) in deltas.iter().enumerate() {
                    families.push(Family {
                        delta_d: Some(d),
                        comparisons: marginal_comparisons(
                            &factors,
                            &observations,
                            offset,
                            Some((offset + 1, k)),
                            &residual,
                        ),
                    });
                }
                Ok(Analysis {
                    model: FACTORIAL,
                    rows,
                    families,
                })
            })
    };

    let mut repeated = if !with_subject {
        Err(format!(
            "needs two or more subjects (have {}); export several subjects' sessions together",
            subjects.len()
        ))
    } else if conditions.len() < 2 {
        Err("fewer than two conditions".to_string())
    } else {
        // Per-subject cell means, condition-major.
        let means: Vec<Vec<f64>> = (0..subjects.len())
            .map(|s| {
                let mut out = Vec::with_capacity(conditions.len() * deltas.len());
                for c in &conditions {
                    for &d in &deltas {
                        let v: Vec<f64> = data
                            .iter()
                            .filter(|x| x.0 == s && x.1 == *c && (x.2 - d).abs() < 1e-9)
                            .map(|x| x.3)
                            .collect();
                        out.push(if v.is_empty() {
                            f64::NAN
                        } else {
                            v.iter().sum::<f64>() / v.len() as f64
                        });
                    }
                }
                out
            })
            .collect();
        repeated_measures_anova(
            &[condition_factor.clone(), delta_factor.clone()],
            &subjects,
            &means,
        )
        .map_err(|e| e.to_string())
        .and_then(|rows| {
            let nd = deltas.len();
            let per_condition = |cell_of: &dyn Fn(usize) -> Vec<usize>| -> Vec<Vec<f64>> {
                (0..conditions.len())
                    .map(|c| {
                        means
                            .iter()
                            .map(|row| {
                                let idx = cell_of(c);
                                idx.iter().map(|&i| row[i]).sum::<f64>() / idx.len() as f64
                            })
                            .collect()
                    })
                    .collect()
            };
            let mut families = vec![Family {
                delta_d: None,
                comparisons: paired_comparisons(
                    &conditions,
                    &per_condition(&|c| (0..nd).map(|k| c * nd + k).collect()),
                )
                .map_err(|e| e.to_string())?,
            }];
            for (k, &d) in deltas.iter().enumerate() {
                families.push(Family {
                    delta_d: Some(d),
                    comparisons: paired_comparisons(
                        &conditions,
                        &per_condition(&|c| vec![c * nd + k]),
                    )
                    .map_err(|e| e.to_string())?,
                });
            }
            Ok(Analysis {
                model: REPEATED,
                rows,
                families,
            })
        })
    };

    if family == PairwiseFamily::AcrossChanges {
        for analysis in [&mut factorial, &mut repeated].into_iter().flatten() {
            pool_changes(&mut analysis.families);
        }
    }
    ProtocolStatistics {
        protocol: protocol.to_string(),
        measure,
        window_s,
        family,
        subjects,
        used: data.len(),
        excluded,
        cells,
        factorial,
        repeated,
    }
}

fn p_value(p: f64) -> String {
    if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

pub const ANOVA_HEADER: &str =
    "protocol,model,measure,term,df,ss,ms,f,p,error_term,df_error,epsilon_gg,p_gg";

pub fn anova_csv(all: &[ProtocolStatistics]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for s in all {
        for analysis in [&s.factorial, &s.repeated].into_iter().flatten() {
            for r in &analysis.rows {
                rows.push(vec![
                    s.protocol.to_string(),
                    analysis.model.to_string(),
                    s.measure.name().to_string(),
                    r.term.to_string(),
                    r.df.to_string(),
                    opt(Some(r.ss), 6),
                    opt(Some(r.ms), 6),
                    opt(r.f, 4),
                    r.p.map(p_value).unwrap_or_default().to_string(),
                    r.error_term.clone().unwrap_or_default().to_string(),
                    opt(r.df_error, 0),
                    opt(r.epsilon_gg, 4),
                    r.p_gg.map(p_value).unwrap_or_default().to_string(),
                ]);
            }
        }
    }
    let header: Vec<&str> = ANOVA_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

pub const PAIRWISE_HEADER: &str = "protocol,model,measure,delta_d,condition_a,condition_b,mean_a,mean_b,difference,se,t,df,p,p_bonferroni,comparisons";

pub fn pairwise_csv(all: &[ProtocolStatistics]) -> String {
    let mut rows: Vec<Vec<String>> = Vec::new();
    for s in all {
        for analysis in [&s.factorial, &s.repeated].into_iter().flatten() {
            for family in &analysis.families {
                for c in &family.comparisons {
                    rows.push(vec![
                        s.protocol.to_string(),
                        analysis.model.to_string(),
                        s.measure.name().to_string(),
                        family
                            .delta_d
                            .map(|d| d.to_string())
                            .unwrap_or_default()
                            .to_string(),
                        c.a.to_string(),
                        c.b.to_string(),
                        format!("{:.4}", c.mean_a),
                        format!("{:.4}", c.mean_b),
                        format!("{:.4}", c.difference()),
                        format!("{:.4}", c.se),
                        format!("{:.3}", c.t),
                        opt(Some(c.df), 0),
                        p_value(c.p),
                        p_value(c.p_bonferroni),
                        c.comparisons.to_string(),
                    ]);
                }
            }
        }
    }
    let header: Vec<&str> = PAIRWISE_HEADER.split(',').collect();
    crate::base::table::write_records(&header, rows)
}

fn markdown_anova(out: &mut String, analysis: &Analysis) {
    let repeated = analysis.model == REPEATED;
    out.push_str(if repeated {
        "| term | df | SS | MS | F | p | ε (GG) | p (GG) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n"
    } else {
        "| term | df | SS | MS | F | p |\n|---|---:|---:|---:|---:|---:|\n"
    });
    for r in &analysis.rows {
        let mut line = format!(
            "| {} | {} | {:.4} | {:.4} | {} | {} |",
            r.term,
            r.df,
            r.ss,
            r.ms,
            opt(r.f, 2),
            r.p.map(p_value).unwrap_or_default()
        );
        if repeated {
            line.push_str(&format!(
                " {} | {} |",
                opt(r.epsilon_gg, 3),
                r.p_gg.map(p_value).unwrap_or_default()
            ));
        }
        out.push_str(&line);
        out.push('\n');
    }
    out.push('\n');
}

fn markdown_families(out: &mut String, analysis: &Analysis, family: PairwiseFamily) {
    out.push_str(
        "| change | A | B | mean A | mean B | A − B | SE | t | df | p | p (Bonferroni) |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for family in &analysis.families {
        let at = family
            .delta_d
            .map(change_label)
            .unwrap_or_else(|| "all".into());
        for c in &family.comparisons {
            let flag = if c.p_bonferroni < 0.05 { " *" } else { "" };
            out.push_str(&format!(
                "| {at} | {} | {} | {:.3} | {:.3} | {:+.3} | {:.3} | {:.2} | {} | {} | {}{flag} |\n",
                title_of(&c.a),
                title_of(&c.b),
                c.mean_a,
                c.mean_b,
                c.difference(),
                c.se,
                c.t,
                opt(Some(c.df), 0),
                p_value(c.p),
                p_value(c.p_bonferroni),
            ));
        }
    }
    out.push_str(&format!(
        "\n`*`: p < 0.05 after Bonferroni correction {} (`--bonferroni`).\n\n",
        family.describe()
    ));
}

/// The markdown report: what was analysed, the cell table, each analysis's ANOVA table
/// and pairwise comparisons (or why it could not run).
pub fn statistics_markdown(all: &[ProtocolStatistics]) -> String {
    let mut out = String::from("# Statistics\n\n");
    for s in all {
        out.push_str(&format!(
            "## Protocol `{}`\n\nMeasure: **{}** — each trial's mean accommodation over \
             {:.2}–{:.2} s after stimulus onset{}. Subjects: {} ({}). Trials analysed: {}; \
             left out for lack of a valid baseline or response: {}.\n\n",
            s.protocol,
            s.measure.name(),
            s.window_s.0,
            s.window_s.1,
            if s.measure == Measure::Gain {
                ", divided by the change"
            } else {
                ", dioptres, nearer positive"
            },
            s.subjects.len(),
            s.subjects.join(", "),
            s.used,
            s.excluded
        ));
        out.push_str("| condition | change | n | mean | SD |\n|---|---:|---:|---:|---:|\n");
        for c in &s.cells {
            out.push_str(&format!(
                "| {} | {} | {} | {:.3} | {} |\n",
                title_of(&c.condition),
                change_label(c.delta_d),
                c.n,
                c.mean,
                opt(Some(c.sd), 3)
            ));
        }
        out.push('\n');
        out.push_str(&format!(
            "### ANOVA of trials ({} as fixed factors)\n\n\
             Type III sums of squares, tested against the trial-to-trial residual; \
             comparisons of estimated marginal means with the residual mean square.\n\n",
            if s.subjects.len() > 1 {
                "subject, condition and change"
            } else {
                "condition and change; one subject"
            }
        ));
        match &s.factorial {
            Ok(a) => {
                markdown_anova(&mut out, a);
                markdown_families(&mut out, a, s.family);
            }
            Err(why) => out.push_str(&format!("Not run: {why}.\n\n")),
        }
        out.push_str(
            "### Repeated-measures ANOVA (condition × change within subjects)\n\n\
             On per-subject cell means; each term tested against its interaction with \
             subjects, with the Greenhouse–Geisser correction; comparisons by paired t tests \
             across subjects.\n\n",
        );
        match &s.repeated {
            Ok(a) => {
                markdown_anova(&mut out, a);
                markdown_families(&mut out, a, s.family);
            }
            Err(why) => out.push_str(&format!("Not run: {why}.\n\n")),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::traces::TrialTrace;
    use crate::record::protocol::Timing;
    use crate::record::schedule::Trial;

    #[test]
    fn a_change_is_named_with_the_decimals_it_needs() {
        assert_eq!(change_label(0.6), "+0.6 D");
        assert_eq!(change_label(-1.4), "-1.4 D");
        assert_eq!(change_label(-0.75), "-0.75 D");
        assert_eq!(change_label(1.5), "+1.5 D");
    }

    /// Sessions of `subjects` whose trials respond with known gains per condition, plus a
    /// subject offset and a deterministic ±0.05 wobble; one trial lacks a response.
    fn sessions(subjects: usize, repeats: usize) -> Vec<SessionTraces> {
        let gains = [
            ("real-change", 0.8),
            ("defocus-only", 0.05),
            ("defocus-plus-lca", 0.6),
        ];
        (0..subjects)
            .map(|s| {
                let mut trials = Vec::new();
                for (c, (condition, gain)) in gains.iter().enumerate() {
                    for (d, delta_d) in [-1.0, 1.0, 0.5].into_iter().enumerate() {
                        for r in 0..repeats {
                            let wobble = 0.05 * if (s + c + d + r) % 2 == 0 { 1.0 } else { -1.0 };
                            let g = gain + 0.02 * s as f64 + wobble;
                            let missing = s == 0 && c == 0 && d == 0 && r == 0;
                            trials.push(TrialTrace {
                                trial: Trial {
                                    trial: trials.len() + 1,
                                    condition: condition.to_string(),
                                    method: None,
                                    delta_d,
                                    stimulus: "x".into(),
                                    lens_power_d: 0.0,
                                    stimulus_demand_d: 1.5,
                                    fixation_lens_power_d: 0.0,
                                    block: 1,
                                    repeat: r + 1,
                                    break_after: false,
                                    comparison: None,
                                    fixation_scene: None,
                                },
                                onset_s: 0.0,
                                baseline_d: Some(0.0),
                                samples: Vec::new(),
                                valid_fraction: 1.0,
                                response_d: (!missing).then_some(g * delta_d),
                                gain: (!missing).then_some(g),
                            });
                        }
                    }
                }
                SessionTraces {
                    subject: format!("s{s}"),
                    session: format!("session{s}"),
                    protocol: "p".into(),
                    timing: Timing {
                        fixation_s: 1.0,
                        stimulus_s: 3.0,
                        blank_s: 1.0,
                        pair: None,
                        steady: None,
                    },
                    fps: 30.0,
                    trials,
                    pixel_arcmin: Default::default(),
                    problems: Vec::new(),
                }
            })
            .collect()
    }

    #[test]
    fn known_gains_give_known_cells_and_significant_condition_effects() {
        let all = analyse(
            &sessions(4, 3),
            Measure::Gain,
            (0.5, 3.0),
            PairwiseFamily::WithinChange,
        );
        assert_eq!(all.len(), 1);
        let s = &all[0];
        assert_eq!(s.used, 4 * 3 * 3 * 3 - 1);
        assert_eq!(s.excluded, 1);
        let cell = s
            .cells
            .iter()
            .find(|c| c.condition == "defocus-only" && c.delta_d == 0.5)
            .unwrap();
        assert_eq!(cell.n, 12);
        // Mean gain 0.05 plus the mean subject offset 0.03; the wobble cancels.
        assert!((cell.mean - 0.08).abs() < 0.01, "{}", cell.mean);
        let factorial = s.factorial.as_ref().unwrap();
        let repeated = s.repeated.as_ref().unwrap();
        for analysis in [factorial, repeated] {
            let condition = analysis
                .rows
                .iter()
                .find(|r| r.term == "condition")
                .unwrap();
            assert!(
                condition.p.unwrap() < 1e-6,
                "{}: {condition:?}",
                analysis.model
            );
            // Overall, Real Change beats Defocus Only by 0.75 of gain, significantly.
            let overall = &analysis.families[0];
            assert_eq!(overall.delta_d, None);
            let rc_do = &overall.comparisons[0];
            assert_eq!(
                (rc_do.a.as_str(), rc_do.b.as_str()),
                ("real-change", "defocus-only")
            );
            assert!(
                (rc_do.difference() - 0.75).abs() < 0.02,
                "{}",
                rc_do.difference()
            );
            assert!(rc_do.p_bonferroni < 1e-4 && rc_do.comparisons == 3);
            // One family per change besides the overall one.
            assert_eq!(analysis.families.len(), 4);
        }
        // Subjects enter the trial-level model as a factor.
        assert!(
            factorial
                .rows
                .iter()
                .any(|r| r.term == "subject × condition")
        );
        let csv = anova_csv(&all);
        // Factorial: 7 terms and the residual; repeated: subjects and 3 terms with errors.
        assert_eq!(csv.lines().count(), 1 + 8 + 7);
        assert_eq!(pairwise_csv(&all).lines().count(), 1 + 2 * 4 * 3);
        let md = statistics_markdown(&all);
        assert!(md.contains("Subjects: 4 (s0, s1, s2, s3)"));
        assert!(md.contains("| Real Change | Defocus Only |"));
        assert!(
            md.contains("the pairs at one change"),
            "the family is stated"
        );
        // One family across the changes: each per-change p multiplied by every pair at
        // every change; the overall family and the uncorrected p stay as they were.
        let pooled = analyse(
            &sessions(4, 3),
            Measure::Gain,
            (0.5, 3.0),
            PairwiseFamily::AcrossChanges,
        );
        for (a, b) in [
            (&all[0].factorial, &pooled[0].factorial),
            (&all[0].repeated, &pooled[0].repeated),
        ] {
            let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
            let m: usize = a.families[1..].iter().map(|f| f.comparisons.len()).sum();
            assert_eq!(m, 3 * 3);
            assert_eq!(a.families[0], b.families[0]);
            for (fa, fb) in a.families[1..].iter().zip(&b.families[1..]) {
                for (ca, cb) in fa.comparisons.iter().zip(&fb.comparisons) {
                    assert_eq!((ca.p, cb.comparisons), (cb.p, m));
                    assert_eq!(cb.p_bonferroni, (ca.p * m as f64).min(1.0));
                    assert!(cb.p_bonferroni >= ca.p_bonferroni);
                }
            }
        }
        assert!(statistics_markdown(&pooled).contains("every pair at every change"));
    }

    #[test]
    fn one_subject_runs_the_trial_level_analysis_and_says_why_not_the_other() {
        let all = analyse(
            &sessions(1, 2),
            Measure::Response,
            (0.5, 3.0),
            PairwiseFamily::WithinChange,
        );
        let s = &all[0];
        let factorial = s.factorial.as_ref().unwrap();
        assert!(factorial.rows.iter().all(|r| !r.term.contains("subject")));
        assert!(
            s.repeated
                .as_ref()
                .unwrap_err()
                .contains("two or more subjects")
        );
        // Signed responses: the change explains most of the variance.
        let change = factorial.rows.iter().find(|r| r.term == "change").unwrap();
        assert!(change.p.unwrap() < 1e-6);
        // One repeat per cell: the trial without a response empties its cell, and the
        // analysis says which cell rather than fitting a rank-deficient model.
        let none = analyse(
            &sessions(1, 1),
            Measure::Gain,
            (0.5, 3.0),
            PairwiseFamily::WithinChange,
        );
        let why = none[0].factorial.as_ref().unwrap_err();
        assert!(
            why.contains("condition = real-change, change = -1.0 D"),
            "{why}"
        );
    }
}

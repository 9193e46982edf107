//! Analysis of variance for the study: fixed-effects factorial by least squares with Type
//! III sums of squares, and within-subject repeated measures with the Greenhouse–Geisser
//! correction; tested against textbook tables. The distribution functions are
//! `distributions`, the pairwise comparisons `comparisons`.
//!
//! Past 600 lines with its tests: the factorial and the repeated-measures analyses share
//! the design's coding (terms, cells, marginal means) and its least-squares fit.

use super::distributions::f_survival;

/// What a statistical analysis could not do, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("cell {cell} has no observations; every combination of factor levels needs data")]
    EmptyCell { cell: String },
    #[error("{what}: need at least {needed}, have {have}")]
    TooFew {
        what: String,
        needed: usize,
        have: usize,
    },
    #[error("observation {index} is not a finite number")]
    NotFinite { index: usize },
}

/// One line of an ANOVA table. An error line has no F.
#[derive(Debug, Clone, PartialEq)]
pub struct AnovaRow {
    pub term: String,
    pub df: f64,
    pub ss: f64,
    pub ms: f64,
    pub f: Option<f64>,
    pub p: Option<f64>,
    /// The line this term is tested against.
    pub error_term: Option<String>,
    pub df_error: Option<f64>,
    /// Greenhouse–Geisser ε and the p value with both dfs scaled by it (repeated measures).
    pub epsilon_gg: Option<f64>,
    pub p_gg: Option<f64>,
}

impl AnovaRow {
    fn error(term: String, df: f64, ss: f64) -> Self {
        AnovaRow {
            term,
            df,
            ss,
            ms: if df > 0.0 { ss / df } else { f64::NAN },
            f: None,
            p: None,
            error_term: None,
            df_error: None,
            epsilon_gg: None,
            p_gg: None,
        }
    }

    fn tested(term: String, df: f64, ss: f64, error: &AnovaRow) -> Self {
        let ms = ss / df;
        let testable = error.df > 0.0 && error.ms > 0.0;
        let f = testable.then(|| ms / error.ms);
        AnovaRow {
            term,
            df,
            ss,
            ms,
            f,
            p: f.map(|f| f_survival(f, df, error.df)),
            error_term: Some(error.term.clone()),
            df_error: Some(error.df),
            epsilon_gg: None,
            p_gg: None,
        }
    }
}

/// A factor of a design: its name and level labels.
#[derive(Debug, Clone, PartialEq)]
pub struct Factor {
    pub name: String,
    pub levels: Vec<String>,
}

impl Factor {
    pub fn new(name: impl Into<String>, levels: Vec<String>) -> Self {
        Factor {
            name: name.into(),
            levels,
        }
    }
}

/// An observation: its level index in each factor and its value.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub levels: Vec<usize>,
    pub y: f64,
}

/// The terms of a full factorial of `k` factors (bit masks), main effects first, then
/// two-way interactions, and so on.
fn factorial_terms(k: usize) -> Vec<u32> {
    let mut terms: Vec<u32> = (1..(1u32 << k)).collect();
    terms.sort_by_key(|t| (t.count_ones(), t.reverse_bits()));
    terms
}

fn term_name(factors: &[Factor], term: u32) -> String {
    factors
        .iter()
        .enumerate()
        .filter(|(i, _)| term & (1 << i) != 0)
        .map(|(_, f)| f.name.as_str())
        .collect::<Vec<_>>()
        .join(" × ")
}

fn term_df(factors: &[Factor], term: u32) -> usize {
    factors
        .iter()
        .enumerate()
        .filter(|(i, _)| term & (1 << i) != 0)
        .map(|(_, f)| f.levels.len().saturating_sub(1))
        .product()
}

fn check_finite(observations: &[Observation]) -> Result<(), StatsError> {
    match observations.iter().position(|o| !o.y.is_finite()) {
        Some(index) => Err(StatsError::NotFinite { index }),
        None => Ok(()),
    }
}

/// Residual sum of squares of the least-squares fit of `y` on `columns`, by modified
/// Gram–Schmidt with reorthogonalisation; columns dependent on earlier ones are skipped.
/// Returns the RSS and the rank.
fn least_squares_rss(columns: &[Vec<f64>], y: &[f64]) -> (f64, usize) {
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(columns.len());
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    for column in columns {
        let norm0 = dot(column, column).sqrt();
        let mut v = column.clone();
        for _ in 0..2 {
            for q in &basis {
                let c = dot(q, &v);
                v.iter_mut().zip(q).for_each(|(x, q)| *x -= c * q);
            }
        }
        let norm = dot(&v, &v).sqrt();
        if norm > 1e-9 * norm0.max(1.0) {
            v.iter_mut().for_each(|x| *x /= norm);
            basis.push(v);
        }
    }
    let mut r = y.to_vec();
    for q in &basis {
        let c = dot(q, &r);
        r.iter_mut().zip(q).for_each(|(x, q)| *x -= c * q);
    }
    (dot(&r, &r), basis.len())
}

/// Effect (sum-to-zero) coding of one term for one observation: the product over the
/// term's factors of each factor's code, `e_j` for levels below the last, all −1 for the last.
fn term_codes(factors: &[Factor], term: u32, levels: &[usize]) -> Vec<f64> {
    let mut codes = vec![1.0];
    for (i, factor) in factors.iter().enumerate() {
        if term & (1 << i) == 0 {
            continue;
        }
        let last = factor.levels.len() - 1;
        let code: Vec<f64> = (0..last)
            .map(|j| {
                if levels[i] == last {
                    -1.0
                } else {
                    f64::from(u8::from(levels[i] == j))
                }
            })
            .collect();
        codes = codes
            .iter()
            .flat_map(|a| code.iter().map(move |b| a * b))
            .collect();
    }
    codes
}

pub(super) fn cell_index(factors: &[Factor], levels: &[usize]) -> usize {
    factors
        .iter()
        .zip(levels)
        .fold(0, |index, (f, &l)| index * f.levels.len() + l)
}

fn cell_label(factors: &[Factor], cell: usize) -> String {
    let mut rest = cell;
    let mut parts: Vec<String> = Vec::new();
    for f in factors.iter().rev() {
        let n = f.levels.len();
        parts.push(format!("{} = {}", f.name, f.levels[rest % n]));
        rest /= n;
    }
    parts.reverse();
    parts.join(", ")
}

/// Fixed-effects full-factorial ANOVA of possibly unbalanced data: each term's Type III
/// sum of squares (the increase in residual SS when its effect-coded columns are dropped
/// from the full model), tested against the residual (within-cell) mean square.
pub fn factorial_anova(
    factors: &[Factor],
    observations: &[Observation],
) -> Result<Vec<AnovaRow>, StatsError> {
    check_finite(observations)?;
    let cells: usize = factors.iter().map(|f| f.levels.len()).product();
    let mut counts = vec![0usize; cells];
    for o in observations {
        counts[cell_index(factors, &o.levels)] += 1;
    }
    if let Some(empty) = counts.iter().position(|&c| c == 0) {
        return Err(StatsError::EmptyCell {
            cell: cell_label(factors, empty),
        });
    }
    let terms = factorial_terms(factors.len());
    let y: Vec<f64> = observations.iter().map(|o| o.y).collect();
    let columns_of = |term: u32| -> Vec<Vec<f64>> {
        let codes: Vec<Vec<f64>> = observations
            .iter()
            .map(|o| term_codes(factors, term, &o.levels))
            .collect();
        (0..codes.first().map_or(0, Vec::len))
            .map(|j| codes.iter().map(|c| c[j]).collect())
            .collect()
    };
    let blocks: Vec<Vec<Vec<f64>>> = terms.iter().map(|&t| columns_of(t)).collect();
    let model = |without: Option<usize>| -> (f64, usize) {
        let mut columns = vec![vec![1.0; observations.len()]];
        for (i, block) in blocks.iter().enumerate() {
            if Some(i) != without {
                columns.extend(block.iter().cloned());
            }
        }
        least_squares_rss(&columns, &y)
    };
    let (rss, rank) = model(None);
    let residual = AnovaRow::error(
        "residual".into(),
        (observations.len() - rank) as f64,
        rss.max(0.0),
    );
    let mut rows: Vec<AnovaRow> = terms
        .iter()
        .enumerate()
        .map(|(i, &term)| {
            let ss = (model(Some(i)).0 - rss).max(0.0);
            AnovaRow::tested(
                term_name(factors, term),
                term_df(factors, term) as f64,
                ss,
                &residual,
            )
        })
        .collect();
    rows.push(residual);
    Ok(rows)
}

/// The level of each factor of a cell index (row-major over `sizes`).
fn cell_levels(sizes: &[usize], cell: usize) -> Vec<usize> {
    let mut rest = cell;
    let mut levels = vec![0; sizes.len()];
    for (i, n) in sizes.iter().enumerate().rev() {
        levels[i] = rest % n;
        rest /= n;
    }
    levels
}

/// The index of `levels` among the cells of the factors in `mask` (row-major).
fn project(sizes: &[usize], mask: u32, levels: &[usize]) -> usize {
    sizes
        .iter()
        .enumerate()
        .filter(|(i, _)| mask & (1 << i) != 0)
        .fold(0, |index, (i, n)| index * n + levels[i])
}

/// Means of `values` (one per cell, row-major over `sizes`) over the factors not in `mask`.
fn marginal_means(sizes: &[usize], values: &[f64], mask: u32) -> Vec<f64> {
    let m: usize = sizes
        .iter()
        .enumerate()
        .filter(|(i, _)| mask & (1 << i) != 0)
        .map(|(_, n)| n)
        .product();
    let mut sums = vec![0.0; m];
    for (cell, v) in values.iter().enumerate() {
        sums[project(sizes, mask, &cell_levels(sizes, cell))] += v;
    }
    let per = (values.len() / m) as f64;
    sums.into_iter().map(|s| s / per).collect()
}

/// Sums of squares of every term of a balanced full factorial with one value per cell
/// (`values` in row-major order of `factors`), weighted by `replicates` per cell: the
/// inclusion–exclusion of marginal means. The simple reference for `factorial_anova` on
/// balanced data, and the engine of `repeated_measures_anova`.
fn balanced_sums_of_squares(
    factors: &[Factor],
    values: &[f64],
    replicates: usize,
) -> Vec<(u32, f64)> {
    let sizes: Vec<usize> = factors.iter().map(|f| f.levels.len()).collect();
    let cells: usize = sizes.iter().product();
    let all = (1u32 << sizes.len()) - 1;
    let means: Vec<Vec<f64>> = (0..=all)
        .map(|mask| marginal_means(&sizes, values, mask))
        .collect();
    factorial_terms(sizes.len())
        .into_iter()
        .map(|term| {
            let m = means[term as usize].len();
            let mut effects = vec![0.0; m];
            let mut seen = vec![false; m];
            for cell in 0..cells {
                let levels = cell_levels(&sizes, cell);
                let at = project(&sizes, term, &levels);
                if seen[at] {
                    continue;
                }
                seen[at] = true;
                // Sum over subsets of the term, signed by what is left out.
                let mut sub = term;
                loop {
                    let sign = if (term & !sub).count_ones() % 2 == 0 {
                        1.0
                    } else {
                        -1.0
                    };
                    effects[at] += sign * means[sub as usize][project(&sizes, sub, &levels)];
                    if sub == 0 {
                        break;
                    }
                    sub = (sub - 1) & term;
                }
            }
            let ss = (cells / m * replicates) as f64 * effects.iter().map(|e| e * e).sum::<f64>();
            (term, ss)
        })
        .collect()
}

/// Orthonormal Helmert contrasts for `n` levels: `n × (n−1)`, columns sum to zero.
fn helmert(n: usize) -> Vec<Vec<f64>> {
    (0..n)
        .map(|level| {
            (1..n)
                .map(|j| {
                    let scale = 1.0 / ((j * (j + 1)) as f64).sqrt();
                    match level.cmp(&j) {
                        std::cmp::Ordering::Less => scale,
                        std::cmp::Ordering::Equal => -(j as f64) * scale,
                        std::cmp::Ordering::Greater => 0.0,
                    }
                })
                .collect()
        })
        .collect()
}

/// Greenhouse–Geisser ε of one within-subject term from each subject's means over the
/// term's cells (`scores[s][cell]`, cells in row-major order of `sizes`):
/// `ε = tr(Σ)² / (k · tr(Σ²))` with `Σ` the covariance of orthonormal contrasts.
fn greenhouse_geisser(scores: &[Vec<f64>], sizes: &[usize]) -> f64 {
    let contrasts = sizes.iter().fold(vec![vec![1.0]], |acc, &n| {
        let h = helmert(n);
        let mut out = Vec::with_capacity(acc.len() * n);
        for row in &acc {
            for hr in &h {
                out.push(
                    row.iter()
                        .flat_map(|a| hr.iter().map(move |b| a * b))
                        .collect(),
                );
            }
        }
        out
    });
    let k = contrasts[0].len();
    if k < 2 || scores.len() < 2 {
        return 1.0;
    }
    let z: Vec<Vec<f64>> = scores
        .iter()
        .map(|s| {
            (0..k)
                .map(|j| s.iter().zip(&contrasts).map(|(v, c)| v * c[j]).sum())
                .collect()
        })
        .collect();
    let n = z.len() as f64;
    let mean: Vec<f64> = (0..k)
        .map(|j| z.iter().map(|r| r[j]).sum::<f64>() / n)
        .collect();
    let cov: Vec<Vec<f64>> = (0..k)
        .map(|a| {
            (0..k)
                .map(|b| {
                    z.iter()
                        .map(|r| (r[a] - mean[a]) * (r[b] - mean[b]))
                        .sum::<f64>()
                        / (n - 1.0)
                })
                .collect()
        })
        .collect();
    let trace: f64 = (0..k).map(|j| cov[j][j]).sum();
    let trace_sq: f64 = cov.iter().flatten().map(|v| v * v).sum();
    if trace_sq <= 0.0 {
        return 1.0;
    }
    (trace * trace / (k as f64 * trace_sq)).clamp(1.0 / k as f64, 1.0)
}

/// Within-subject (repeated-measures) ANOVA: `values[s]` holds subject `s`'s value in every
/// cell of the `within` factors (row-major), one value per cell (average repeated trials
/// first). Each term is tested against its interaction with subjects, with the
/// Greenhouse–Geisser ε and corrected p for terms of more than one df. Rows: subjects,
/// then each term followed by its error line.
pub fn repeated_measures_anova(
    within: &[Factor],
    subjects: &[String],
    values: &[Vec<f64>],
) -> Result<Vec<AnovaRow>, StatsError> {
    if subjects.len() < 2 {
        return Err(StatsError::TooFew {
            what: "repeated-measures ANOVA: subjects".into(),
            needed: 2,
            have: subjects.len(),
        });
    }
    let cells: usize = within.iter().map(|f| f.levels.len()).product();
    for (s, row) in values.iter().enumerate() {
        if let Some(cell) = row.iter().position(|v| !v.is_finite()) {
            return Err(StatsError::EmptyCell {
                cell: format!("subject = {}, {}", subjects[s], cell_label(within, cell)),
            });
        }
        if row.len() != cells {
            return Err(StatsError::TooFew {
                what: format!("cells of subject {}", subjects[s]),
                needed: cells,
                have: row.len(),
            });
        }
    }
    let mut factors = vec![Factor::new("subject", subjects.to_vec())];
    factors.extend(within.iter().cloned());
    let flat: Vec<f64> = values.iter().flatten().copied().collect();
    let ss: std::collections::BTreeMap<u32, f64> = balanced_sums_of_squares(&factors, &flat, 1)
        .into_iter()
        .collect();
    let subject_df = (subjects.len() - 1) as f64;
    let mut rows = vec![AnovaRow::error("subject".into(), subject_df, ss[&1])];
    let sizes: Vec<usize> = within.iter().map(|f| f.levels.len()).collect();
    for term in factorial_terms(within.len()) {
        let full = term << 1;
        let name = term_name(&factors, full);
        let df = term_df(&factors, full) as f64;
        let error = AnovaRow::error(
            format!("{name} × subject"),
            df * subject_df,
            ss[&(full | 1)],
        );
        let mut row = AnovaRow::tested(name, df, ss[&full], &error);
        // Each subject's means over the term's cells, for the sphericity correction.
        let term_sizes: Vec<usize> = sizes
            .iter()
            .enumerate()
            .filter(|(i, _)| term & (1 << i) != 0)
            .map(|(_, n)| *n)
            .collect();
        let scores: Vec<Vec<f64>> = values
            .iter()
            .map(|row| marginal_means(&sizes, row, term))
            .collect();
        let epsilon = greenhouse_geisser(&scores, &term_sizes);
        row.epsilon_gg = Some(epsilon);
        row.p_gg = row
            .f
            .map(|f| f_survival(f, df * epsilon, error.df * epsilon));
        rows.push(row);
        rows.push(error);
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::comparisons::marginal_comparisons;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn levels(names: &[&str]) -> Vec<String> {
        names.iter().map(|s| s.to_string()).collect()
    }

    /// Doncaster & Davey (2007), *Analysis of Variance and Covariance*, model 7.2: a
    /// three-factor cross-factored unreplicated design (A: 3 levels, B: 2, C: 4).
    const DONCASTER_7_2: [f64; 24] = [
        4.5924, -0.5488, 6.1605, 2.3374, 5.1873, 3.3579, 6.3092, 3.2831, 7.3809, 9.2085, 13.1147,
        15.2654, 12.4188, 14.3951, 8.5986, 3.4945, 21.3220, 25.0426, 22.6600, 24.1283, 16.5927,
        10.2129, 9.8934, 10.0203,
    ];

    #[test]
    fn repeated_measures_reproduces_a_textbook_table() {
        // Model 7.2(ii): A and C fixed, B a random block — a two-factor within-subject
        // design with B as the two subjects. Published: SS A 745.36, B 91.65, B×A 186.37,
        // C 9.07, C×A 33.09, C×B 66.51, C×B×A 71.51; F(A) = 4.00, p 0.200; F(C) = 0.14,
        // p 0.932; F(C×A) = 0.46, p 0.815.
        let a = Factor::new("A", levels(&["1", "2", "3"]));
        let c = Factor::new("C", levels(&["1", "2", "3", "4"]));
        let subjects = levels(&["B1", "B2"]);
        // Data order is A, B, C; regroup per subject B as (A, C) cells.
        let values: Vec<Vec<f64>> = (0..2)
            .map(|b| {
                (0..3)
                    .flat_map(|ai| (0..4).map(move |ci| DONCASTER_7_2[ai * 8 + b * 4 + ci]))
                    .collect()
            })
            .collect();
        let rows = repeated_measures_anova(&[a, c], &subjects, &values).unwrap();
        let find = |name: &str| rows.iter().find(|r| r.term == name).unwrap();
        let expect = [
            ("subject", 91.65),
            ("A", 745.36),
            ("A × subject", 186.37),
            ("C", 9.07),
            ("C × subject", 66.51),
            ("A × C", 33.09),
            ("A × C × subject", 71.51),
        ];
        for (term, ss) in expect {
            assert!(close(find(term).ss, ss, 0.006), "{term}: {}", find(term).ss);
        }
        for (term, f, p) in [
            ("A", 4.00, 0.200),
            ("C", 0.14, 0.932),
            ("A × C", 0.46, 0.815),
        ] {
            let row = find(term);
            assert!(close(row.f.unwrap(), f, 0.006), "{term}: F {:?}", row.f);
            assert!(close(row.p.unwrap(), p, 0.0006), "{term}: p {:?}", row.p);
        }
        assert_eq!(find("A × C").df, 6.0);
        assert_eq!(find("A × C × subject").df, 6.0);
        // With two subjects the contrast covariance has rank one: ε is its lower bound.
        assert!(close(find("A").epsilon_gg.unwrap(), 0.5, 1e-12));
        assert!(close(find("C").epsilon_gg.unwrap(), 1.0 / 3.0, 1e-12));
    }

    /// Doncaster & Davey (2007) model 3.4 data: A (3) × B (2) × C (2), two replicates.
    const DONCASTER_3_4: [f64; 24] = [
        -3.8558, 4.4076, -4.1752, 1.4913, 5.9699, 5.2141, 9.1467, 5.8209, 9.4082, 6.0296, 15.3014,
        12.1900, 6.9754, 14.3012, 10.4266, 2.3707, 19.1834, 18.3855, 23.3385, 21.9134, 16.4482,
        11.6765, 17.9727, 15.1760,
    ];

    fn doncaster_3_4() -> (Vec<Factor>, Vec<Observation>) {
        let factors = vec![
            Factor::new("A", levels(&["1", "2", "3"])),
            Factor::new("B", levels(&["1", "2"])),
            Factor::new("C", levels(&["1", "2"])),
        ];
        let observations = DONCASTER_3_4
            .iter()
            .enumerate()
            .map(|(i, &y)| Observation {
                levels: vec![i / 8, (i / 4) % 2, (i / 2) % 2],
                y,
            })
            .collect();
        (factors, observations)
    }

    #[test]
    fn factorial_anova_reproduces_a_textbook_table() {
        // Published (model 3.4, balanced): SS A 905.27, B 0.19, B×A 167.65, C within B×A
        // 81.56 (= C + C×A + C×B + C×B×A when C is crossed), residual 142.47 on 12 df,
        // total 1297.13.
        let (factors, observations) = doncaster_3_4();
        let rows = factorial_anova(&factors, &observations).unwrap();
        let ss = |name: &str| rows.iter().find(|r| r.term == name).unwrap().ss;
        assert!(close(ss("A"), 905.27, 0.006));
        assert!(close(ss("B"), 0.19, 0.006));
        assert!(close(ss("A × B"), 167.65, 0.006));
        let c_within = ss("C") + ss("A × C") + ss("B × C") + ss("A × B × C");
        assert!(close(c_within, 81.56, 0.006), "{c_within}");
        let residual = rows.last().unwrap();
        assert!(close(residual.ss, 142.47, 0.006));
        assert_eq!(residual.df, 12.0);
        let total: f64 = rows.iter().map(|r| r.ss).sum();
        assert!(close(total, 1297.13, 0.006));
        // Published F of A against the residual, as in model 3.4(iv): 452.63 / 11.87.
        let a = rows.iter().find(|r| r.term == "A").unwrap();
        assert!(close(a.f.unwrap(), 452.63 / (142.47 / 12.0), 0.01));
    }

    #[test]
    fn factorial_least_squares_equals_the_balanced_formula() {
        let (factors, observations) = doncaster_3_4();
        let rows = factorial_anova(&factors, &observations).unwrap();
        // Cell means with two replicates each.
        let means: Vec<f64> = DONCASTER_3_4
            .chunks(2)
            .map(|pair| 0.5 * (pair[0] + pair[1]))
            .collect();
        for (term, ss) in balanced_sums_of_squares(&factors, &means, 2) {
            let name = term_name(&factors, term);
            let row = rows.iter().find(|r| r.term == name).unwrap();
            assert!(
                close(row.ss, ss, 1e-8 * ss.max(1.0)),
                "{name}: {} vs {ss}",
                row.ss
            );
        }
    }

    #[test]
    fn unbalanced_data_and_empty_cells() {
        let (factors, mut observations) = doncaster_3_4();
        // Dropping one replicate leaves a valid, unbalanced design with 11 residual df.
        observations.remove(5);
        let rows = factorial_anova(&factors, &observations).unwrap();
        assert_eq!(rows.last().unwrap().df, 11.0);
        assert!(rows.iter().all(|r| r.ss.is_finite() && r.ss >= 0.0));
        // Dropping the other replicate of that cell empties it: a clear error.
        observations.remove(4);
        let error = factorial_anova(&factors, &observations).unwrap_err();
        assert_eq!(
            error,
            StatsError::EmptyCell {
                cell: "A = 1, B = 2, C = 1".into()
            }
        );
        observations[0].y = f64::NAN;
        assert_eq!(
            factorial_anova(&factors, &observations).unwrap_err(),
            StatsError::NotFinite { index: 0 }
        );
    }

    #[test]
    fn sphericity_epsilon_is_one_under_compound_symmetry() {
        // Subject offsets plus level effects, no subject × level interaction beyond an
        // exchangeable pattern: ε = 1.
        let factor = Factor::new("level", levels(&["a", "b", "c", "d"]));
        let subjects = levels(&["s1", "s2", "s3", "s4", "s5"]);
        let offsets = [0.0, 1.0, -2.0, 0.5, 3.0];
        let noise = [
            [0.3, -0.1, -0.1, -0.1],
            [-0.1, 0.3, -0.1, -0.1],
            [-0.1, -0.1, 0.3, -0.1],
            [-0.1, -0.1, -0.1, 0.3],
            [0.0, 0.0, 0.0, 0.0],
        ];
        let values: Vec<Vec<f64>> = (0..5)
            .map(|s| {
                (0..4)
                    .map(|l| offsets[s] + l as f64 + noise[s][l])
                    .collect()
            })
            .collect();
        let rows = repeated_measures_anova(&[factor], &subjects, &values).unwrap();
        let level = rows.iter().find(|r| r.term == "level").unwrap();
        assert!(
            close(level.epsilon_gg.unwrap(), 1.0, 1e-9),
            "{:?}",
            level.epsilon_gg
        );
        assert!(close(level.p_gg.unwrap(), level.p.unwrap(), 1e-12));
        let error = repeated_measures_anova(
            &[Factor::new("x", levels(&["a", "b"]))],
            &subjects[..1],
            &values[..1],
        );
        assert!(matches!(error, Err(StatsError::TooFew { .. })));
    }

    #[test]
    fn marginal_means_of_a_balanced_design_are_level_means() {
        let (factors, observations) = doncaster_3_4();
        let rows = factorial_anova(&factors, &observations).unwrap();
        let residual = rows.last().unwrap();
        let family = marginal_comparisons(&factors, &observations, 0, None, residual);
        assert_eq!(family.len(), 3);
        let level_mean = |a: usize| DONCASTER_3_4[a * 8..a * 8 + 8].iter().sum::<f64>() / 8.0;
        let first = &family[0];
        assert!(close(first.mean_a, level_mean(0), 1e-12));
        assert!(close(first.mean_b, level_mean(1), 1e-12));
        // Balanced: se = √(MS_residual · (1/8 + 1/8)).
        assert!(close(first.se, (residual.ms * 0.25).sqrt(), 1e-12));
        assert_eq!(first.df, 12.0);
        assert!(
            family
                .iter()
                .all(|c| c.comparisons == 3 && c.p_bonferroni >= c.p)
        );
        // Within one level of B the means are over that level's cells only.
        let at = marginal_comparisons(&factors, &observations, 0, Some((1, 0)), residual);
        let a0_b0 = DONCASTER_3_4[0..4].iter().sum::<f64>() / 4.0;
        assert!(close(at[0].mean_a, a0_b0, 1e-12));
    }
}

//! Pairwise comparisons of conditions: paired t tests across subjects and comparisons of
//! marginal means against an ANOVA's residual, each family Bonferroni-corrected.

use super::distributions::t_two_sided;
use super::stats::{AnovaRow, Factor, Observation, StatsError, cell_index};

/// One pairwise comparison, with its Bonferroni-corrected p.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub a: String,
    pub b: String,
    pub mean_a: f64,
    pub mean_b: f64,
    pub se: f64,
    pub t: f64,
    pub df: f64,
    pub p: f64,
    pub p_bonferroni: f64,
    pub comparisons: usize,
}

impl Comparison {
    pub fn difference(&self) -> f64 {
        self.mean_a - self.mean_b
    }
}

/// Mean and sample standard deviation (n − 1; 0 for a single value).
pub(crate) fn sample_mean_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// A paired t test of `a` against `b` (same subjects, same order).
fn paired_t(a: &[f64], b: &[f64]) -> Result<(f64, f64, f64), StatsError> {
    if a.len() < 2 || a.len() != b.len() {
        return Err(StatsError::TooFew {
            what: "paired t test: pairs".into(),
            needed: 2,
            have: a.len().min(b.len()),
        });
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let (mean, sd) = sample_mean_sd(&d);
    let se = sd / (d.len() as f64).sqrt();
    let t = mean / se;
    Ok((t, se, (d.len() - 1) as f64))
}

/// Applies the Bonferroni correction to a family of comparisons.
pub fn bonferroni(mut family: Vec<Comparison>) -> Vec<Comparison> {
    let m = family.len();
    for c in &mut family {
        c.comparisons = m;
        c.p_bonferroni = (c.p * m as f64).min(1.0);
    }
    family
}

/// Every pair of `levels` compared by paired t tests on per-subject values
/// (`values[level][subject]`), Bonferroni-corrected as one family.
pub fn paired_comparisons(
    levels: &[String],
    values: &[Vec<f64>],
) -> Result<Vec<Comparison>, StatsError> {
    let mut family = Vec::new();
    for i in 0..levels.len() {
        for j in i + 1..levels.len() {
            let (t, se, df) = paired_t(&values[i], &values[j])?;
            let n = values[i].len() as f64;
            family.push(Comparison {
                a: levels[i].clone(),
                b: levels[j].clone(),
                mean_a: values[i].iter().sum::<f64>() / n,
                mean_b: values[j].iter().sum::<f64>() / n,
                se,
                t,
                df,
                p: t_two_sided(t, df),
                p_bonferroni: 0.0,
                comparisons: 0,
            });
        }
    }
    Ok(bonferroni(family))
}

/// Every pair of levels of factor `factor` compared by their estimated marginal means
/// (the unweighted mean of the cell means over the other factors, or over the cells where
/// `at = (factor, level)` holds), with standard errors from the fitted model's residual
/// mean square and its df; Bonferroni-corrected as one family. Cells must be non-empty
/// (as `factorial_anova` checks).
pub fn marginal_comparisons(
    factors: &[Factor],
    observations: &[Observation],
    factor: usize,
    at: Option<(usize, usize)>,
    residual: &AnovaRow,
) -> Vec<Comparison> {
    let cells: usize = factors.iter().map(|f| f.levels.len()).product();
    let mut sums = vec![(0.0, 0usize); cells];
    let mut levels_of_cell: Vec<Vec<usize>> = vec![Vec::new(); cells];
    for o in observations {
        let c = cell_index(factors, &o.levels);
        sums[c].0 += o.y;
        sums[c].1 += 1;
        levels_of_cell[c] = o.levels.clone();
    }
    // (sum of cell means, sum of 1/n, cells) per level of the factor.
    let mut per_level = vec![(0.0, 0.0, 0usize); factors[factor].levels.len()];
    for (c, &(sum, n)) in sums.iter().enumerate() {
        let levels = &levels_of_cell[c];
        if n == 0 || at.is_some_and(|(f, l)| levels[f] != l) {
            continue;
        }
        let entry = &mut per_level[levels[factor]];
        entry.0 += sum / n as f64;
        entry.1 += 1.0 / n as f64;
        entry.2 += 1;
    }
    let names = &factors[factor].levels;
    let mut family = Vec::new();
    for i in 0..names.len() {
        for j in i + 1..names.len() {
            let (a, b) = (per_level[i], per_level[j]);
            if a.2 == 0 || b.2 == 0 {
                continue;
            }
            let (mean_a, mean_b) = (a.0 / a.2 as f64, b.0 / b.2 as f64);
            let se = (residual.ms * (a.1 / (a.2 * a.2) as f64 + b.1 / (b.2 * b.2) as f64)).sqrt();
            let t = (mean_a - mean_b) / se;
            family.push(Comparison {
                a: names[i].clone(),
                b: names[j].clone(),
                mean_a,
                mean_b,
                se,
                t,
                df: residual.df,
                p: t_two_sided(t, residual.df),
                p_bonferroni: 0.0,
                comparisons: 0,
            });
        }
    }
    bonferroni(family)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn paired_t_and_bonferroni_match_hand_computation() {
        // Differences 1, 2, 3: mean 2, sd 1, se 1/√3, t = 2√3 on 2 df.
        let (t, se, df) = paired_t(&[2.0, 4.0, 6.0], &[1.0, 2.0, 3.0]).unwrap();
        assert!(close(t, 2.0 * 3f64.sqrt(), 1e-12));
        assert!(close(se, 1.0 / 3f64.sqrt(), 1e-12));
        assert_eq!(df, 2.0);
        let family = bonferroni(vec![
            Comparison {
                a: "x".into(),
                b: "y".into(),
                mean_a: 0.0,
                mean_b: 0.0,
                se: 1.0,
                t: 0.0,
                df: 1.0,
                p: 0.02,
                p_bonferroni: 0.0,
                comparisons: 0,
            };
            3
        ]);
        assert!(
            family
                .iter()
                .all(|c| close(c.p_bonferroni, 0.06, 1e-15) && c.comparisons == 3)
        );
    }
}

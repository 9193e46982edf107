//! Statistics for the study's analyses: analysis of variance (fixed-effects factorial by
//! least squares with Type III sums of squares, and within-subject repeated measures with
//! the Greenhouse–Geisser correction), t tests with Bonferroni correction, exact binomial
//! tests for forced-choice data, and the distribution functions they need.
//!
//! One file past 800 lines (with its tests): the analyses share the least-squares fit and
//! the distribution functions, tested here against closed forms and tabled values.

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

// ---------------------------------------------------------------- distribution functions

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, nine terms; relative error below 1e-14).
pub fn ln_gamma(x: f64) -> f64 {
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection keeps the series in its accurate range.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let sum = COEFFICIENTS[1..]
        .iter()
        .enumerate()
        .fold(COEFFICIENTS[0], |s, (i, c)| s + c / (x + i as f64 + 1.0));
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// The regularized incomplete beta function `I_x(a, b)`, by its continued fraction
/// (modified Lentz), using the symmetry `I_x(a,b) = 1 − I_{1−x}(b,a)` where that converges
/// faster.
pub fn regularized_beta(x: f64, a: f64, b: f64) -> f64 {
    if x.is_nan() || a.is_nan() || b.is_nan() {
        return f64::NAN;
    }
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let front =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        front * beta_fraction(x, a, b) / a
    } else {
        1.0 - front * beta_fraction(1.0 - x, b, a) / b
    }
}

fn beta_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let clamp = |v: f64| if v.abs() < TINY { TINY } else { v };
    let mut c = 1.0;
    let mut d = 1.0 / clamp(1.0 - (a + b) * x / (a + 1.0));
    let mut h = d;
    for m in 1..=500 {
        let m = m as f64;
        let even = m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m));
        d = 1.0 / clamp(1.0 + even * d);
        c = clamp(1.0 + even / c);
        h *= d * c;
        let odd = -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0));
        d = 1.0 / clamp(1.0 + odd * d);
        c = clamp(1.0 + odd / c);
        let step = d * c;
        h *= step;
        if (step - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// `P(F > f)` for the F distribution with `(df1, df2)` degrees of freedom.
pub fn f_survival(f: f64, df1: f64, df2: f64) -> f64 {
    if f <= 0.0 {
        return 1.0;
    }
    if f.is_infinite() {
        return 0.0;
    }
    regularized_beta(df2 / (df2 + df1 * f), df2 / 2.0, df1 / 2.0)
}

/// Two-sided `P(|T| > |t|)` for Student's t with `df` degrees of freedom.
pub fn t_two_sided(t: f64, df: f64) -> f64 {
    if t.is_infinite() {
        return 0.0;
    }
    regularized_beta(df / (df + t * t), df / 2.0, 0.5)
}

/// Which outcomes count as at least as extreme as the one observed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tail {
    /// `P(X ≥ k)`: more successes than chance (the study's one-tailed test).
    Greater,
    /// `P(X ≤ k)`.
    Less,
    /// Outcomes no more probable than `k` (as R's `binom.test`).
    TwoSided,
}

fn binomial_pmf(k: u64, n: u64, p: f64) -> f64 {
    if p <= 0.0 {
        return f64::from(u8::from(k == 0));
    }
    if p >= 1.0 {
        return f64::from(u8::from(k == n));
    }
    let (k_f, n_f) = (k as f64, n as f64);
    (ln_gamma(n_f + 1.0) - ln_gamma(k_f + 1.0) - ln_gamma(n_f - k_f + 1.0)
        + k_f * p.ln()
        + (n_f - k_f) * (1.0 - p).ln())
    .exp()
}

/// Exact binomial test of `successes` out of `n` against the chance rate `p0`.
pub fn binomial_test(successes: u64, n: u64, p0: f64, tail: Tail) -> f64 {
    let successes = successes.min(n);
    let p = match tail {
        Tail::Greater => (successes..=n).map(|k| binomial_pmf(k, n, p0)).sum(),
        Tail::Less => (0..=successes).map(|k| binomial_pmf(k, n, p0)).sum(),
        Tail::TwoSided => {
            // Outcomes within a relative 1e-7 of the observed probability count as equal,
            // so that symmetric outcomes are not split by rounding.
            let observed = binomial_pmf(successes, n, p0) * (1.0 + 1e-7);
            (0..=n)
                .map(|k| binomial_pmf(k, n, p0))
                .filter(|&q| q <= observed)
                .sum::<f64>()
        }
    };
    p.min(1.0)
}

// ---------------------------------------------------------------- analysis of variance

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

fn cell_index(factors: &[Factor], levels: &[usize]) -> usize {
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
pub fn balanced_sums_of_squares(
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

// ---------------------------------------------------------------- comparisons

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
pub fn paired_t(a: &[f64], b: &[f64]) -> Result<(f64, f64, f64), StatsError> {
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
    fn ln_gamma_matches_factorials_and_half_integers() {
        let mut factorial = 1.0f64;
        for n in 1..25 {
            assert!(close(
                ln_gamma(n as f64),
                factorial.ln(),
                1e-12 * factorial.ln().max(1.0)
            ));
            factorial *= n as f64;
        }
        // Γ(1/2) = √π, Γ(0.1) from the reflection branch.
        assert!(close(ln_gamma(0.5), 0.5 * std::f64::consts::PI.ln(), 1e-13));
        assert!(close(ln_gamma(0.1), 9.513_507_698_668_732f64.ln(), 1e-12));
    }

    #[test]
    fn regularized_beta_matches_closed_forms() {
        for &x in &[1e-6, 0.01, 0.3, 0.5, 0.77, 0.999] {
            assert!(close(regularized_beta(x, 1.0, 1.0), x, 1e-13));
            assert!(close(regularized_beta(x, 3.0, 1.0), x.powi(3), 1e-13));
            assert!(close(
                regularized_beta(x, 1.0, 4.0),
                1.0 - (1.0 - x).powi(4),
                1e-13
            ));
            // Symmetry.
            let a = regularized_beta(x, 2.5, 7.0);
            let b = regularized_beta(1.0 - x, 7.0, 2.5);
            assert!(close(a + b, 1.0, 1e-13));
        }
        assert_eq!(regularized_beta(0.0, 2.0, 3.0), 0.0);
        assert_eq!(regularized_beta(1.0, 2.0, 3.0), 1.0);
        assert!(regularized_beta(f64::NAN, 2.0, 3.0).is_nan());
    }

    #[test]
    fn f_and_t_tails_match_closed_forms_and_tables() {
        // F(2, ν): P(F > f) = (1 + 2f/ν)^(−ν/2).
        for &(f, nu) in &[(4.0, 2.0), (0.3, 5.0), (7.5, 12.0), (50.0, 30.0)] {
            let exact = (1.0f64 + 2.0 * f / nu).powf(-nu / 2.0);
            assert!(
                close(f_survival(f, 2.0, nu), exact, 1e-12),
                "F({f}; 2, {nu})"
            );
        }
        // t with 1 df is Cauchy; with 2 df p = 1 − |t|/√(2 + t²).
        for &t in &[0.1, 1.0, 3.0, 40.0] {
            let cauchy = 1.0 - 2.0 / std::f64::consts::PI * f64::atan(t);
            assert!(close(t_two_sided(t, 1.0), cauchy, 1e-12));
            assert!(close(
                t_two_sided(-t, 2.0),
                1.0 - t / (2.0 + t * t).sqrt(),
                1e-12
            ));
        }
        // Tabled 5 % critical values (three decimals): F(3, 20) = 3.098, t(10) = 2.228,
        // F(1, ν) = t(ν)².
        assert!(close(f_survival(3.098, 3.0, 20.0), 0.05, 2e-4));
        assert!(close(t_two_sided(2.228, 10.0), 0.05, 2e-4));
        assert!(close(
            f_survival(2.228f64.powi(2), 1.0, 10.0),
            t_two_sided(2.228, 10.0),
            1e-12
        ));
        assert_eq!(f_survival(0.0, 3.0, 4.0), 1.0);
        assert_eq!(f_survival(f64::INFINITY, 3.0, 4.0), 0.0);
    }

    #[test]
    fn binomial_tests_give_exact_tail_sums() {
        // 8 of 10 at chance 1/2: P(X ≥ 8) = (45 + 10 + 1) / 1024.
        assert!(close(
            binomial_test(8, 10, 0.5, Tail::Greater),
            56.0 / 1024.0,
            1e-14
        ));
        assert!(close(
            binomial_test(2, 10, 0.5, Tail::Less),
            56.0 / 1024.0,
            1e-14
        ));
        assert!(close(
            binomial_test(8, 10, 0.5, Tail::TwoSided),
            112.0 / 1024.0,
            1e-14
        ));
        assert!(close(binomial_test(5, 10, 0.5, Tail::TwoSided), 1.0, 1e-14));
        // 20 of 20: 2^-20; and the tails of a fair coin at 0 successes.
        assert!(close(
            binomial_test(20, 20, 0.5, Tail::Greater),
            0.5f64.powi(20),
            1e-18
        ));
        assert!(close(binomial_test(0, 20, 0.5, Tail::Greater), 1.0, 1e-12));
        // An unfair chance rate: 3 of 4 at p = 0.25, P(X ≥ 3) = 4·(1/4)³(3/4) + (1/4)⁴.
        assert!(close(
            binomial_test(3, 4, 0.25, Tail::Greater),
            4.0 * 0.25f64.powi(3) * 0.75 + 0.25f64.powi(4),
            1e-15
        ));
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

//! The distribution functions the study's tests need: `ln Γ`, the regularized incomplete
//! beta function and from it the F and t tails, and exact binomial tail sums for
//! forced-choice data; tested against closed forms and tabled values.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, nine terms; relative error below 1e-14).
fn ln_gamma(x: f64) -> f64 {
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
fn regularized_beta(x: f64, a: f64, b: f64) -> f64 {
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
}

//! Medians, for robust levels and spreads (detection thresholds, calibration fits,
//! per-cell summaries). Two kinds, because callers differ in what they need:
//! [`median`] is the textbook one (the mean of the two middle values of an even count);
//! [`high_median`] is the upper of the two, found in linear time without sorting, for
//! the per-frame detector's hot paths where a half-sample difference does not matter.
//! Both give NaN for no values. [`nearest_rank`] is the quantile of sorted values that
//! latency summaries report (p50, p99, max).

use std::cmp::Ordering;

/// The `q` quantile (0 < q ≤ 1) of ascending `sorted` values by nearest rank: the
/// smallest value with at least a fraction `q` of them at or below it; `None` for none.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    (n > 0).then(|| sorted[((q * n as f64).ceil() as usize).clamp(1, n) - 1])
}

/// A float a median can be taken of.
pub trait Sample: Copy {
    const NAN: Self;
    fn order(&self, other: &Self) -> Ordering;
    fn midpoint(self, other: Self) -> Self;
}

impl Sample for f64 {
    const NAN: Self = f64::NAN;
    fn order(&self, other: &Self) -> Ordering {
        self.total_cmp(other)
    }
    fn midpoint(self, other: Self) -> Self {
        0.5 * (self + other)
    }
}

impl Sample for f32 {
    const NAN: Self = f32::NAN;
    fn order(&self, other: &Self) -> Ordering {
        self.total_cmp(other)
    }
    fn midpoint(self, other: Self) -> Self {
        0.5 * (self + other)
    }
}

/// The median; sorts `values` in place.
pub fn median<T: Sample>(values: &mut [T]) -> T {
    values.sort_by(T::order);
    let n = values.len();
    match n {
        0 => T::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => values[n / 2 - 1].midpoint(values[n / 2]),
    }
}

/// The upper median (the `n/2`-th smallest, 0-based); reorders `values` in linear time.
pub fn high_median<T: Sample>(values: &mut [T]) -> T {
    if values.is_empty() {
        return T::NAN;
    }
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, T::order).1
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The order statistic by the definition: sort a copy, index it.
    fn sorted(values: &[f64]) -> Vec<f64> {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        v
    }

    #[test]
    fn medians_of_odd_even_and_empty_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(high_median(&mut [4.0, 1.0, 3.0, 2.0]), 3.0);
        assert_eq!(high_median(&mut [5.0f32, -1.0, 0.5]), 0.5);
        assert_eq!(median(&mut [7.0f32]), 7.0);
        assert!(median::<f64>(&mut []).is_nan());
        assert!(high_median::<f32>(&mut []).is_nan());
    }

    #[test]
    fn high_median_is_the_sorted_middle_on_prime_and_tied_counts() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        for n in [1, 2, 7, 13, 101, 1009] {
            let values: Vec<f64> = (0..n)
                .map(|_| {
                    state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
                    ((state >> 40) % 17) as f64 // many ties
                })
                .collect();
            let s = sorted(&values);
            assert_eq!(high_median(&mut values.clone()), s[n / 2], "n = {n}");
            let expected = if n % 2 == 1 {
                s[n / 2]
            } else {
                0.5 * (s[n / 2 - 1] + s[n / 2])
            };
            assert_eq!(median(&mut values.clone()), expected, "n = {n}");
        }
    }
}

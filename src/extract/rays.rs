//! Sampling along rays from a centre, shared by the pupil, ring and lid passes: the ray
//! directions, a profile's smoothing and peaks, and how much of the circle a set of points
//! leaves without a sample.

use super::ellipse::Point;

/// Up to `keep` local maxima of `values` (index, value), strongest first, above `min`.
pub(super) fn local_maxima(values: &[f32], min: f32, keep: usize) -> Vec<(usize, f32)> {
    let mut peaks: Vec<(usize, f32)> = (1..values.len().saturating_sub(1))
        .filter(|&k| {
            let v = values[k];
            v > min && v >= values[k - 1] && v > values[k + 1]
        })
        .map(|k| (k, values[k]))
        .collect();
    if peaks.len() > keep && keep > 0 {
        peaks.select_nth_unstable_by(keep - 1, |a, b| b.1.total_cmp(&a.1));
        peaks.truncate(keep);
    }
    peaks.sort_by(|a, b| b.1.total_cmp(&a.1));
    peaks
}

/// `n` unit vectors at equal angles from +x, by rotation (no trigonometry per ray).
pub(super) fn unit_rays(n: usize) -> impl Iterator<Item = (f64, f64)> {
    let step = std::f64::consts::TAU / n.max(1) as f64;
    let (c, s) = (step.cos(), step.sin());
    (0..n).scan((1.0f64, 0.0f64), move |u, _| {
        let out = *u;
        *u = (u.0 * c - u.1 * s, u.0 * s + u.1 * c);
        Some(out)
    })
}

/// `out` = `p` smoothed with [1 2 1]/4 (ends repeated).
pub(super) fn smooth3(p: &[f32], out: &mut Vec<f32>) {
    out.clear();
    if p.is_empty() {
        return;
    }
    out.extend((0..p.len()).map(|k| {
        let a = p[k.saturating_sub(1)];
        let c = p[(k + 1).min(p.len() - 1)];
        (a + 2.0 * p[k] + c) / 4.0
    }));
}

/// Largest angle without a sample, degrees, of points around `centre`.
pub(super) fn max_gap_deg(points: impl Iterator<Item = Point>, centre: Point) -> f64 {
    let mut angles: Vec<f64> = points
        .map(|p| (p.1 - centre.1).atan2(p.0 - centre.0))
        .collect();
    if angles.len() < 2 {
        return 360.0;
    }
    angles.sort_by(f64::total_cmp);
    let mut gap = angles[0] + std::f64::consts::TAU - angles[angles.len() - 1];
    for w in angles.windows(2) {
        gap = gap.max(w[1] - w[0]);
    }
    gap.to_degrees()
}

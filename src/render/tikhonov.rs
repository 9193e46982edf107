//! Tikhonov closed form `argmin ||k ∗ D − I||² + λ||Γ D||²`, then clipped to 0..1.
//! Circular: exact. Replicate: solved on a replicate-padded grid and cropped (the padding
//! makes the periodic solution behave like the replicate one near the edges).

use rayon::prelude::*;
use rustfft::num_complex::Complex;

use super::conv::{Boundary, transfer_function};
use super::plane::{Filter, Plane, row_major};
use crate::base::fft::RealFft2;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Prior {
    Identity,
    Gradient,
}

/// `|Γ|²` of the forward difference along one axis of `n` samples, at its first `count`
/// frequencies: the gradient symbol is the sum of the two axes'.
fn axis_symbol(n: usize, count: usize) -> Vec<f32> {
    (0..count)
        .map(|k| (2.0 - 2.0 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()) as f32)
        .collect()
}

/// `|Γ|²` of the forward-difference gradient at each frequency of the transposed half layout.
pub fn gradient_symbol(plan: &RealFft2<f32>) -> Vec<f32> {
    let (sx, sy) = (
        axis_symbol(plan.w, plan.half_w()),
        axis_symbol(plan.h, plan.h),
    );
    let mut out = Vec::with_capacity(plan.spectrum_len());
    for x in &sx {
        out.extend(sy.iter().map(|y| x + y));
    }
    out
}

/// Solves and clips. `lambda` = 0 with a kernel that has spectral zeros leaves those
/// frequencies at 0 rather than dividing by zero.
pub fn tikhonov(
    target: &Plane,
    filter: &Filter,
    boundary: Boundary,
    prior: Prior,
    lambda: f64,
) -> Plane {
    let (h, w) = target.dim();
    let (big_h, big_w, top, left) = super::conv::fft_grid(h, w, filter, boundary);
    let plan = RealFft2::planned(big_h, big_w);
    let otf = transfer_function(&plan, filter);
    let big = match boundary {
        Boundary::Circular => row_major(target),
        Boundary::Replicate => super::conv::replicate_pad(target, big_h, big_w, top, left).into(),
    };
    // Each spectrum column (transposed half layout: column x holds the h frequencies of
    // x) solved while the FFT has it in cache, the prior's symbol summed from its two
    // axes on the fly.
    let (sx, sy) = match prior {
        Prior::Identity => (vec![1.0; plan.half_w()], vec![0.0; big_h]),
        Prior::Gradient => (axis_symbol(big_w, plan.half_w()), axis_symbol(big_h, big_h)),
    };
    let lambda = lambda as f32;
    let mut solved = vec![0.0f32; big.len()];
    plan.filter(&big, &mut solved, |kx, column| {
        let k_column = &otf[kx * big_h..(kx + 1) * big_h];
        let gx = sx[kx];
        for ((s, k), gy) in column.iter_mut().zip(k_column).zip(&sy) {
            let denominator = k.norm_sqr() + lambda * (gx + gy);
            *s = if denominator > 1e-12 {
                k.conj() * *s / denominator
            } else {
                Complex::new(0.0, 0.0)
            };
        }
    });
    let scale = 1.0 / (big_h * big_w) as f32;
    if (big_h, big_w) == (h, w) {
        // Circular: the grid is the image, scaled and clipped in place.
        solved
            .par_iter_mut()
            .for_each(|v| *v = (*v * scale).clamp(0.0, 1.0));
        return Plane::from_shape_vec((h, w), solved).expect("h × w pixels");
    }
    let mut display = vec![0.0f32; h * w];
    display.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
        let source = &solved[(r + top) * big_w + left..][..w];
        for (d, v) in row.iter_mut().zip(source) {
            *d = (v * scale).clamp(0.0, 1.0);
        }
    });
    Plane::from_shape_vec((h, w), display).expect("h × w pixels")
}

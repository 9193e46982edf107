//! Tikhonov closed form `argmin ||k ∗ D − I||² + λ||Γ D||²`, then clipped to 0..1.
//! Circular: exact. Replicate: solved on a replicate-padded grid and cropped (the padding
//! makes the periodic solution behave like the replicate one near the edges).

use rustfft::num_complex::Complex;

use super::conv::{Boundary, transfer_function};
use super::plane::{Filter, Plane, row_major};
use crate::base::fft::RealFft2;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prior {
    Identity,
    Gradient,
}

/// `|Γ|²` of the forward-difference gradient at each frequency of the transposed half layout.
pub fn gradient_symbol(plan: &RealFft2<f32>) -> Vec<f32> {
    let (h, w) = (plan.h, plan.w);
    let axis = |n: usize, count: usize| -> Vec<f32> {
        (0..count)
            .map(|k| (2.0 - 2.0 * (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()) as f32)
            .collect()
    };
    let (sx, sy) = (axis(w, plan.half_w()), axis(h, h));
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
    let mut big = match boundary {
        Boundary::Circular => row_major(target).into_owned(),
        Boundary::Replicate => super::conv::replicate_pad(target, big_h, big_w, top, left),
    };
    let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
    plan.forward(&big, &mut spectrum);
    let symbol = match prior {
        Prior::Identity => vec![1.0; plan.spectrum_len()],
        Prior::Gradient => gradient_symbol(&plan),
    };
    let lambda = lambda as f32;
    for ((s, k), g) in spectrum.iter_mut().zip(&otf).zip(&symbol) {
        let denominator = k.norm_sqr() + lambda * g;
        *s = if denominator > 1e-12 {
            k.conj() * *s / denominator
        } else {
            Complex::new(0.0, 0.0)
        };
    }
    plan.inverse(&mut spectrum, &mut big);
    let scale = 1.0 / (big_h * big_w) as f32;
    Plane::from_shape_fn((h, w), |(r, c)| {
        (big[(r + top) * big_w + c + left] * scale).clamp(0.0, 1.0)
    })
}

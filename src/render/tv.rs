//! Forward differences and total variation (docs/design.md §7).
//!
//! Circular: differences wrap. Replicate: no difference past the last pixel (it is 0).
//! Anisotropic TV is `Σ |dx| + |dy|`, isotropic `Σ sqrt(dx² + dy²)`.

use super::conv::Boundary;
use super::plane::{Plane, from_row_major, row_major};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TvKind {
    Anisotropic,
    Isotropic,
}

/// Indices of the right and lower neighbours of `(r, c)` whose differences exist.
fn neighbours(
    r: usize,
    c: usize,
    h: usize,
    w: usize,
    boundary: Boundary,
) -> (Option<usize>, Option<usize>) {
    let circular = boundary == Boundary::Circular;
    let i = r * w + c;
    let right = if c + 1 < w {
        Some(i + 1)
    } else if circular {
        Some(r * w)
    } else {
        None
    };
    let down = if r + 1 < h {
        Some(i + w)
    } else if circular {
        Some(c)
    } else {
        None
    };
    (right, down)
}

/// (dx, dy) forward differences.
pub fn gradient(x: &Plane, boundary: Boundary) -> (Vec<f32>, Vec<f32>) {
    let (h, w) = x.dim();
    let x = row_major(x);
    let mut dx = vec![0.0; h * w];
    let mut dy = vec![0.0; h * w];
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let (right, down) = neighbours(r, c, h, w, boundary);
            if let Some(j) = right {
                dx[i] = x[j] - x[i];
            }
            if let Some(j) = down {
                dy[i] = x[j] - x[i];
            }
        }
    }
    (dx, dy)
}

/// The adjoint of [`gradient`]: `∇ᵀ(px, py)`.
pub fn gradient_adjoint(px: &[f32], py: &[f32], h: usize, w: usize, boundary: Boundary) -> Plane {
    let mut out = vec![0.0f32; h * w];
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            let (right, down) = neighbours(r, c, h, w, boundary);
            // dx[i] = x[j] − x[i]: contributes +px[i] to j and −px[i] to i.
            if let Some(j) = right {
                out[j] += px[i];
                out[i] -= px[i];
            }
            if let Some(j) = down {
                out[j] += py[i];
                out[i] -= py[i];
            }
        }
    }
    from_row_major(h, w, out)
}

pub fn total_variation(x: &Plane, boundary: Boundary, kind: TvKind) -> f64 {
    let (dx, dy) = gradient(x, boundary);
    dx.iter()
        .zip(&dy)
        .map(|(a, b)| {
            let (a, b) = (f64::from(*a), f64::from(*b));
            match kind {
                TvKind::Anisotropic => a.abs() + b.abs(),
                TvKind::Isotropic => (a * a + b * b).sqrt(),
            }
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_dimensional_signals_have_one_difference_per_sample() {
        let x = ndarray::array![[0.0f32, 1.0, 1.0, 0.5]];
        // Circular: |1| + |0| + |−0.5| + |−0.5| (wrap) = 2; replicate: 1.5.
        assert_eq!(
            total_variation(&x, Boundary::Circular, TvKind::Anisotropic),
            2.0
        );
        assert_eq!(
            total_variation(&x, Boundary::Replicate, TvKind::Anisotropic),
            1.5
        );
        assert_eq!(
            total_variation(&x, Boundary::Replicate, TvKind::Isotropic),
            1.5
        );
    }

    #[test]
    fn isotropic_tv_of_a_diagonal_step() {
        let x = Plane::from_shape_fn((2, 2), |(r, c)| if r == 1 && c == 1 { 1.0 } else { 0.0 });
        // Replicate: only (0,0) has both differences 0; (0,1) has dy = 1, (1,0) dx = 1.
        let iso = total_variation(&x, Boundary::Replicate, TvKind::Isotropic);
        assert!((iso - 2.0).abs() < 1e-12);
    }

    #[test]
    fn gradient_adjoint_identity() {
        let x = Plane::from_shape_fn((5, 7), |(r, c)| ((r * 7 + c) as f32 * 0.37).sin());
        let p = Plane::from_shape_fn((5, 7), |(r, c)| ((r + 2 * c) as f32 * 0.11).cos());
        let q = Plane::from_shape_fn((5, 7), |(r, c)| ((3 * r + c) as f32 * 0.23).sin());
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            let (dx, dy) = gradient(&x, boundary);
            let lhs: f32 = dx.iter().zip(&p).map(|(a, b)| a * b).sum::<f32>()
                + dy.iter().zip(&q).map(|(a, b)| a * b).sum::<f32>();
            let gt = gradient_adjoint(&row_major(&p), &row_major(&q), 5, 7, boundary);
            let rhs: f32 = x.iter().zip(&gt).map(|(a, b)| a * b).sum();
            assert!((lhs - rhs).abs() < 1e-4, "{boundary:?}");
        }
    }
}

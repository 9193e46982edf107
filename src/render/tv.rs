//! Forward differences and total variation (docs/design.md §7).
//!
//! Circular: differences wrap. Replicate: no difference past the last pixel (it is 0).
//! Anisotropic TV is `Σ |dx| + |dy|`, isotropic `Σ sqrt(dx² + dy²)`.

use super::conv::Boundary;
use rayon::prelude::*;

use super::plane::{Plane, from_row_major, row_major};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TvKind {
    Anisotropic,
    Isotropic,
}

/// The grid's size and boundary, as the row kernels need them.
#[derive(Clone, Copy)]
pub(super) struct Shape {
    pub h: usize,
    pub w: usize,
    pub circular: bool,
}

impl Shape {
    pub(super) fn new(h: usize, w: usize, boundary: Boundary) -> Shape {
        Shape {
            h,
            w,
            circular: boundary == Boundary::Circular,
        }
    }
}

/// Forward differences of row `r` of `x` (row-major) into `gx`, `gy`.
#[inline(always)]
pub(super) fn gradient_row(gx: &mut [f32], gy: &mut [f32], x: &[f32], shape: Shape, r: usize) {
    let w = shape.w;
    let row = &x[r * w..(r + 1) * w];
    gradient_of_rows(gx, gy, row, row_below(x, shape, r), shape.circular);
}

/// The row whose difference with row `r` is row `r`'s `gy` (see [`row_below_index`]).
pub(super) fn row_below(x: &[f32], shape: Shape, r: usize) -> Option<&[f32]> {
    let w = shape.w;
    row_below_index(r, shape).map(|b| &x[b * w..(b + 1) * w])
}

/// The index of the row below row `r`: the next one, wrapping with circular boundaries;
/// none for the bottom row otherwise.
pub(super) fn row_below_index(r: usize, shape: Shape) -> Option<usize> {
    if r + 1 < shape.h {
        Some(r + 1)
    } else if shape.circular {
        Some(0)
    } else {
        None
    }
}

/// The row whose `py` enters row `r`'s adjoint: the one above, wrapping with circular
/// boundaries; none for the top row otherwise.
pub(super) fn row_above(r: usize, shape: Shape) -> Option<usize> {
    if r > 0 {
        Some(r - 1)
    } else if shape.circular {
        Some(shape.h - 1)
    } else {
        None
    }
}

/// [`gradient_row`] from the row itself and the row below it (see [`row_below`]).
#[inline(always)]
pub(super) fn gradient_of_rows(
    gx: &mut [f32],
    gy: &mut [f32],
    row: &[f32],
    below: Option<&[f32]>,
    circular: bool,
) {
    let w = row.len();
    for c in 0..w - 1 {
        gx[c] = row[c + 1] - row[c];
    }
    gx[w - 1] = if circular { row[0] - row[w - 1] } else { 0.0 };
    match below {
        Some(b) => {
            for c in 0..w {
                gy[c] = b[c] - row[c];
            }
        }
        None => gy.iter_mut().for_each(|g| *g = 0.0),
    }
}

/// Three fields on the grid: `(px, py, q)`.
pub(super) type Fields<'a> = (&'a [f32], &'a [f32], &'a [f32]);

/// `out = q + ∇ᵀ(px, py)` for row `r`, branch-free in the interior; with replicate
/// boundaries the differences past the last pixel do not exist, so their `px`, `py` are
/// ignored whatever they hold.
pub(super) fn adjoint_row(out: &mut [f32], shape: Shape, r: usize, (px, py, q): Fields<'_>) {
    let w = shape.w;
    let row = r * w..(r + 1) * w;
    let up = row_above(r, shape).map(|a| &py[a * w..(a + 1) * w]);
    adjoint_of_rows(
        out,
        shape,
        r,
        (&px[row.clone()], &py[row.clone()], &q[row]),
        up,
    );
}

/// [`adjoint_row`] from row `r`'s own fields and `up`, the row above's `py` (where the
/// boundary has one): `None` leaves its term out, for a caller that adds it later.
#[inline(always)]
pub(super) fn adjoint_of_rows(
    out: &mut [f32],
    shape: Shape,
    r: usize,
    (pxr, pyr, qr): Fields<'_>,
    up: Option<&[f32]>,
) {
    let Shape { h, w, circular } = shape;
    let (out, pxr, pyr, qr) = (&mut out[..w], &pxr[..w], &pyr[..w], &qr[..w]);
    for c in 0..w {
        out[c] = qr[c] - pxr[c] - pyr[c];
    }
    for c in 1..w {
        out[c] += pxr[c - 1];
    }
    if circular {
        out[0] += pxr[w - 1];
    } else {
        out[w - 1] += pxr[w - 1];
        if r == h - 1 {
            for c in 0..w {
                out[c] += pyr[c];
            }
        }
    }
    if let Some(up) = up {
        for (o, u) in out.iter_mut().zip(&up[..w]) {
            *o += u;
        }
    }
}

/// Scratch rows for [`normal_row`]: each of the image's width.
pub(super) struct NormalRows {
    gx: Vec<f32>,
    gy: Vec<f32>,
    gy_above: Vec<f32>,
    zero: Vec<f32>,
}

impl NormalRows {
    pub(super) fn new(w: usize) -> NormalRows {
        let row = || vec![0.0; w];
        NormalRows {
            gx: row(),
            gy: row(),
            gy_above: row(),
            zero: row(),
        }
    }
}

/// Row `r` of `∇ᵀ∇x`, value for value what [`gradient`] then [`gradient_adjoint`] give,
/// from the row, its neighbours and `rows` instead of two gradient planes.
pub(super) fn normal_row(
    out: &mut [f32],
    x: &[f32],
    shape: Shape,
    r: usize,
    rows: &mut NormalRows,
) {
    let NormalRows {
        gx,
        gy,
        gy_above,
        zero,
    } = rows;
    gradient_row(gx, gy, x, shape, r);
    // The row above's `gy` is this row less that one, as `gradient_row` takes it.
    let w = shape.w;
    let up = row_above(r, shape).map(|a| {
        let (this, above) = (&x[r * w..(r + 1) * w], &x[a * w..(a + 1) * w]);
        for ((g, t), u) in gy_above.iter_mut().zip(this).zip(above) {
            *g = t - u;
        }
        &gy_above[..]
    });
    adjoint_of_rows(out, shape, r, (gx, gy, zero), up);
}

/// (dx, dy) forward differences.
pub fn gradient(x: &Plane, boundary: Boundary) -> (Vec<f32>, Vec<f32>) {
    let (h, w) = x.dim();
    let shape = Shape::new(h, w, boundary);
    let x = row_major(x);
    let mut dx = vec![0.0; h * w];
    let mut dy = vec![0.0; h * w];
    dx.par_chunks_mut(w)
        .zip(dy.par_chunks_mut(w))
        .enumerate()
        .for_each(|(r, (gx, gy))| gradient_row(gx, gy, &x, shape, r));
    (dx, dy)
}

/// The adjoint of [`gradient`]: `∇ᵀ(px, py)`.
pub fn gradient_adjoint(px: &[f32], py: &[f32], h: usize, w: usize, boundary: Boundary) -> Plane {
    let shape = Shape::new(h, w, boundary);
    let zero = vec![0.0f32; h * w];
    let mut out = vec![0.0f32; h * w];
    out.par_chunks_mut(w)
        .enumerate()
        .for_each(|(r, o)| adjoint_row(o, shape, r, (px, py, &zero)));
    from_row_major(h, w, out)
}

pub fn total_variation(x: &Plane, boundary: Boundary, kind: TvKind) -> f64 {
    let (h, w) = x.dim();
    let shape = Shape::new(h, w, boundary);
    let x = row_major(x);
    // Row by row, each row's differences in a scratch row (no full gradient planes); the
    // rows' sums added in row order, so the value does not depend on the threads.
    let rows: Vec<f64> = (0..h)
        .into_par_iter()
        .map_init(
            || (vec![0.0f32; w], vec![0.0f32; w]),
            |(gx, gy), r| {
                gradient_row(gx, gy, &x, shape, r);
                let (gx, gy) = (&gx[..w], &gy[..w]);
                let (a, b) = (|c: usize| f64::from(gx[c]), |c: usize| f64::from(gy[c]));
                match kind {
                    TvKind::Anisotropic => sum_in_lanes(w, |c| a(c).abs() + b(c).abs()),
                    TvKind::Isotropic => sum_in_lanes(w, |c| (a(c) * a(c) + b(c) * b(c)).sqrt()),
                }
            },
        )
        .collect();
    rows.iter().sum()
}

/// `Σ term(i)` for `i < n` in four interleaved partial sums, added at the end: the loop
/// vectorises (one running sum cannot), and the order is fixed, so the value is too.
#[inline(always)]
pub(super) fn sum_in_lanes(n: usize, term: impl Fn(usize) -> f64) -> f64 {
    let mut lanes = [0.0f64; 4];
    let whole = n - n % 4;
    for i in (0..whole).step_by(4) {
        for (lane, sum) in lanes.iter_mut().enumerate() {
            *sum += term(i + lane);
        }
    }
    for (lane, i) in (whole..n).enumerate() {
        lanes[lane] += term(i);
    }
    (lanes[0] + lanes[1]) + (lanes[2] + lanes[3])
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

    #[test]
    fn the_row_by_row_normal_operator_is_the_gradients_adjoint_of_the_gradient() {
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            for (h, w) in [(1, 6), (6, 1), (2, 2), (7, 11)] {
                let x = Plane::from_shape_fn((h, w), |(r, c)| ((r * w + c) as f32 * 0.37).sin());
                let (dx, dy) = gradient(&x, boundary);
                let expected = gradient_adjoint(&dx, &dy, h, w, boundary);
                let shape = Shape::new(h, w, boundary);
                let mut rows = NormalRows::new(w);
                let mut out = vec![f32::NAN; w];
                for r in 0..h {
                    normal_row(&mut out, &row_major(&x), shape, r, &mut rows);
                    let want = expected.row(r);
                    let same = want
                        .iter()
                        .zip(&out)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "{boundary:?} {h}×{w} row {r}: {want} vs {out:?}");
                }
            }
        }
    }
}

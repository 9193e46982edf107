//! ADMM's per-pixel state and the pass that updates it: the splits `z₁ = ∇D` (TV) and
//! `z₂ = D` (the box), their scaled duals and the change of z that the dual residual
//! needs, one plane per field so the pass vectorises. The pass is fused: each row's ∇x,
//! its z- and u-updates and its share of the next right-hand side
//! `v = ∇ᵀ(z₁ − u₁) + (z₂ − u₂)` are computed while the row is in cache, so `z − u` is
//! never stored and `v` needs no pass of its own.

use std::ops::Range;

use rayon::prelude::*;

use super::conv::Boundary;
use super::plane::{Plane, row_major};
use super::tv::{Shape, adjoint_of_rows, gradient, gradient_row};

/// Rows per band of the fused pass: a band runs top to bottom on one thread, handing each
/// row's `py` to the next; the first row of each band gets the row above's afterwards.
const BAND_ROWS: usize = 16;

/// Per-pixel ADMM state, one plane per field (so the row pass vectorises): the splits
/// `z₁ = ∇D`, `z₂ = D`, their scaled duals, and the change of `z` on check iterations
/// (the dual residual).
pub(super) struct State {
    pub(super) z1x: Vec<f32>,
    pub(super) z1y: Vec<f32>,
    pub(super) z2: Vec<f32>,
    pub(super) u1x: Vec<f32>,
    pub(super) u1y: Vec<f32>,
    pub(super) u2: Vec<f32>,
    pub(super) dz1x: Vec<f32>,
    pub(super) dz1y: Vec<f32>,
    pub(super) dz2: Vec<f32>,
}

/// Some consecutive rows of [`State`]: z₁ₓ, z₁ᵧ, z₂; their duals; their changes.
pub(super) struct Rows<'a> {
    z: [&'a mut [f32]; 3],
    u: [&'a mut [f32]; 3],
    dz: [&'a mut [f32]; 3],
}

impl Rows<'_> {
    /// Row `i` of these rows (`w` pixels each).
    fn row(&mut self, i: usize, w: usize) -> Rows<'_> {
        fn part<'a>(planes: &'a mut [&mut [f32]; 3], at: &Range<usize>) -> [&'a mut [f32]; 3] {
            planes.each_mut().map(|p| &mut p[at.clone()])
        }
        let at = i * w..(i + 1) * w;
        Rows {
            z: part(&mut self.z, &at),
            u: part(&mut self.u, &at),
            dz: part(&mut self.dz, &at),
        }
    }
}

/// A row's scratch in the fused pass: `∇x`, the residual terms, `z − u` of this row and
/// the row above's `py`.
struct Scratch {
    gx: Vec<f32>,
    gy: Vec<f32>,
    residual: Vec<f32>,
    px: Vec<f32>,
    py: Vec<f32>,
    q: Vec<f32>,
    py_above: Vec<f32>,
}

impl Scratch {
    fn new(w: usize) -> Scratch {
        let row = vec![0.0f32; w];
        Scratch {
            gx: row.clone(),
            gy: row.clone(),
            residual: row.clone(),
            px: row.clone(),
            py: row.clone(),
            q: row.clone(),
            py_above: row,
        }
    }
}

impl State {
    /// z₁ = ∇x, z₂ = x, u = 0.
    pub(super) fn new(x: &Plane, boundary: Boundary) -> State {
        let (z1x, z1y) = gradient(x, boundary);
        let z2 = row_major(x).into_owned();
        let zeros = vec![0.0f32; z2.len()];
        State {
            z1x,
            z1y,
            z2,
            u1x: zeros.clone(),
            u1y: zeros.clone(),
            u2: zeros.clone(),
            dz1x: zeros.clone(),
            dz1y: zeros.clone(),
            dz2: zeros,
        }
    }

    fn par_bands(&mut self, len: usize) -> impl IndexedParallelIterator<Item = Rows<'_>> {
        (
            self.z1x.par_chunks_mut(len),
            self.z1y.par_chunks_mut(len),
            self.z2.par_chunks_mut(len),
            self.u1x.par_chunks_mut(len),
            self.u1y.par_chunks_mut(len),
            self.u2.par_chunks_mut(len),
            self.dz1x.par_chunks_mut(len),
            self.dz1y.par_chunks_mut(len),
            self.dz2.par_chunks_mut(len),
        )
            .into_par_iter()
            .map(|(z1x, z1y, z2, u1x, u1y, u2, dz1x, dz1y, dz2)| Rows {
                z: [z1x, z1y, z2],
                u: [u1x, u1y, u2],
                dz: [dz1x, dz1y, dz2],
            })
    }

    /// `v = ∇ᵀ(z₁ − u₁) + (z₂ − u₂)`, the D-update's right-hand side (less its data term
    /// and the factor ρ), from the state as it is.
    pub(super) fn right_hand_side(&self, v: &mut [f32], shape: Shape) {
        let w = shape.w;
        let difference = |out: &mut [f32], z: &[f32], u: &[f32], r: usize| {
            let at = r * w..(r + 1) * w;
            for ((o, z), u) in out.iter_mut().zip(&z[at.clone()]).zip(&u[at]) {
                *o = z - u;
            }
        };
        v.par_chunks_mut(w).enumerate().for_each_init(
            || Scratch::new(w),
            |s, (r, out)| {
                difference(&mut s.px, &self.z1x, &self.u1x, r);
                difference(&mut s.py, &self.z1y, &self.u1y, r);
                difference(&mut s.q, &self.z2, &self.u2, r);
                let above = row_above(r, shape);
                if let Some(a) = above {
                    difference(&mut s.py_above, &self.z1y, &self.u1y, a);
                }
                adjoint_of_rows(
                    out,
                    shape,
                    r,
                    (&s.px, &s.py, &s.q),
                    above.map(|_| &s.py_above[..]),
                );
            },
        );
    }

    /// The z- and u-updates at the relaxed point (TV shrink, isotropic or a soft
    /// threshold at `t = ψ/ρ`; the box clip) from `x`, fused with `∇x` and with the next
    /// right-hand side, written to `v`. On `CHECK` iterations also the change of z, and
    /// the squared primal residual is returned (0 otherwise).
    pub(super) fn update<const ISOTROPIC: bool, const CHECK: bool>(
        &mut self,
        x: &[f32],
        v: &mut [f32],
        shape: Shape,
        alpha: f32,
        t: f32,
    ) -> f64 {
        let w = shape.w;
        let primal_sq = self
            .par_bands(BAND_ROWS * w)
            .zip(v.par_chunks_mut(BAND_ROWS * w))
            .enumerate()
            .map_init(
                || Scratch::new(w),
                |s, (band, (mut rows, v_band))| {
                    let mut sum = 0.0f64;
                    for (i, out) in v_band.chunks_mut(w).enumerate() {
                        let r = band * BAND_ROWS + i;
                        gradient_row(&mut s.gx, &mut s.gy, x, shape, r);
                        let Rows { z, u, dz } = rows.row(i, w);
                        sum += f64::from(z_kernel::<ISOTROPIC, CHECK>(
                            z,
                            u,
                            dz,
                            [&mut s.px, &mut s.py, &mut s.q, &mut s.residual],
                            [&x[r * w..(r + 1) * w], &s.gx, &s.gy],
                            alpha,
                            t,
                        ));
                        let above = (i > 0).then_some(&s.py_above[..]);
                        adjoint_of_rows(out, shape, r, (&s.px, &s.py, &s.q), above);
                        std::mem::swap(&mut s.py, &mut s.py_above);
                    }
                    sum
                },
            )
            .sum::<f64>();
        // The first row of each band: the row above's `py` (z₁ᵧ − u₁ᵧ, now final).
        v.par_chunks_mut(BAND_ROWS * w)
            .enumerate()
            .for_each(|(band, v_band)| {
                if let Some(a) = row_above(band * BAND_ROWS, shape) {
                    let at = a * w..(a + 1) * w;
                    for ((o, z), u) in v_band[..w]
                        .iter_mut()
                        .zip(&self.z1y[at.clone()])
                        .zip(&self.u1y[at])
                    {
                        *o += z - u;
                    }
                }
            });
        primal_sq
    }

    /// Scaled duals `u = y/ρ` change inversely with ρ, and the right-hand side `v` with
    /// them.
    pub(super) fn rescale_duals(&mut self, inverse_factor: f32, v: &mut [f32], shape: Shape) {
        for u in [&mut self.u1x, &mut self.u1y, &mut self.u2] {
            u.par_iter_mut().for_each(|u| *u *= inverse_factor);
        }
        self.right_hand_side(v, shape);
    }
}

/// The row whose `py` enters row `r`'s adjoint: the one above, wrapping with circular
/// boundaries; none for the top row otherwise.
fn row_above(r: usize, shape: Shape) -> Option<usize> {
    if r > 0 {
        Some(r - 1)
    } else if shape.circular {
        Some(shape.h - 1)
    } else {
        None
    }
}

/// One row of [`State::update`]: z, u and (on `CHECK`) dz in place, `z − u` into `px`,
/// `py`, `q`, the squared residual terms into `residual` and their sum returned. Its
/// slices arrive as parameters, which tells the compiler they do not overlap (fields of
/// a struct would not), and the loop is branch-free (min/max, not `clamp` with a
/// variable bound, which asserts), so it vectorises.
#[inline]
fn z_kernel<const ISOTROPIC: bool, const CHECK: bool>(
    [z1x, z1y, z2]: [&mut [f32]; 3],
    [u1x, u1y, u2]: [&mut [f32]; 3],
    [dz1x, dz1y, dz2]: [&mut [f32]; 3],
    [px, py, q, residual]: [&mut [f32]; 4],
    [x, gx, gy]: [&[f32]; 3],
    alpha: f32,
    t: f32,
) -> f32 {
    let n = x.len();
    let (gx, gy) = (&gx[..n], &gy[..n]);
    let (z1x, z1y, z2) = (&mut z1x[..n], &mut z1y[..n], &mut z2[..n]);
    let (u1x, u1y, u2) = (&mut u1x[..n], &mut u1y[..n], &mut u2[..n]);
    let (px, py, q) = (&mut px[..n], &mut py[..n], &mut q[..n]);
    let (dz1x, dz1y, dz2) = (&mut dz1x[..n], &mut dz1y[..n], &mut dz2[..n]);
    let residual = &mut residual[..n];
    for c in 0..n {
        let ax = alpha * gx[c] + (1.0 - alpha) * z1x[c];
        let ay = alpha * gy[c] + (1.0 - alpha) * z1y[c];
        let (sx_in, sy_in) = (ax + u1x[c], ay + u1y[c]);
        let (sx, sy) = if ISOTROPIC {
            let m = (sx_in * sx_in + sy_in * sy_in).sqrt();
            let k = (1.0 - t / m.max(f32::MIN_POSITIVE)).max(0.0);
            (k * sx_in, k * sy_in)
        } else {
            (sx_in - sx_in.max(-t).min(t), sy_in - sy_in.max(-t).min(t))
        };
        let a2 = alpha * x[c] + (1.0 - alpha) * z2[c];
        let new_z2 = (a2 + u2[c]).clamp(0.0, 1.0);
        let (new_u1x, new_u1y, new_u2) = (u1x[c] + ax - sx, u1y[c] + ay - sy, u2[c] + a2 - new_z2);
        if CHECK {
            dz1x[c] = sx - z1x[c];
            dz1y[c] = sy - z1y[c];
            dz2[c] = new_z2 - z2[c];
            let (ex, ey, e2) = (gx[c] - sx, gy[c] - sy, x[c] - new_z2);
            residual[c] = ex * ex + ey * ey + e2 * e2;
        }
        z1x[c] = sx;
        z1y[c] = sy;
        z2[c] = new_z2;
        u1x[c] = new_u1x;
        u1y[c] = new_u1y;
        u2[c] = new_u2;
        px[c] = sx - new_u1x;
        py[c] = sy - new_u1y;
        q[c] = new_z2 - new_u2;
    }
    if !CHECK {
        return 0.0;
    }
    // Lane-wise partial sums: one f32 accumulator is a serial dependency the compiler
    // may not reorder, and would keep the loop above scalar.
    let mut lanes = [0.0f32; 8];
    let chunks = residual.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().sum();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += v;
        }
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::tv::adjoint_row;

    /// The fused pass's `v` against the plain adjoint of `z − u` after it, on heights that
    /// are not a multiple of the band, one row, and both boundaries.
    #[test]
    fn the_fused_right_hand_side_is_the_adjoint_of_z_minus_u() {
        for (h, w) in [(1, 5), (2, 3), (17, 4), (33, 7), (16, 1)] {
            for boundary in [Boundary::Circular, Boundary::Replicate] {
                let shape = Shape::new(h, w, boundary);
                let wave =
                    |a: f32| Plane::from_shape_fn((h, w), |(r, c)| ((r * w + c) as f32 * a).sin());
                let mut state = State::new(&wave(0.7).mapv(|v| 0.5 + 0.4 * v), boundary);
                let x = wave(0.31);
                let mut v = vec![f32::NAN; h * w];
                // Twice, so the duals are not zero the second time.
                for _ in 0..2 {
                    state.update::<true, true>(&row_major(&x), &mut v, shape, 1.6, 0.05);
                }
                let minus = |z: &[f32], u: &[f32]| -> Vec<f32> {
                    z.iter().zip(u).map(|(z, u)| z - u).collect()
                };
                let (px, py, q) = (
                    minus(&state.z1x, &state.u1x),
                    minus(&state.z1y, &state.u1y),
                    minus(&state.z2, &state.u2),
                );
                let mut fresh = vec![0.0f32; h * w];
                state.right_hand_side(&mut fresh, shape);
                for r in 0..h {
                    let mut expected = vec![0.0f32; w];
                    adjoint_row(&mut expected, shape, r, (&px, &py, &q));
                    for c in 0..w {
                        let (fused, plain) = (v[r * w + c], expected[c]);
                        assert!(
                            (fused - plain).abs() < 1e-6,
                            "{h}x{w} {boundary:?} at {r},{c}: {fused} against {plain}"
                        );
                        assert!(
                            (fresh[r * w + c] - plain).abs() < 1e-6,
                            "{h}x{w} {boundary:?}"
                        );
                    }
                }
            }
        }
    }
}

//! ADMM's per-pixel state and the row pass that updates it: the splits `z₁ = ∇D` (TV)
//! and `z₂ = D` (the box), their scaled duals, `z − u` for the next D-update, and the
//! change of z that the dual residual needs. One plane per field, so the pass vectorises.

use rayon::prelude::*;

use super::conv::Boundary;
use super::plane::{Plane, row_major};
use super::tv::gradient;

/// Per-pixel ADMM state, one plane per field (so the row pass vectorises): the splits
/// `z₁ = ∇D`, `z₂ = D`, their scaled duals, `z − u` for the next right-hand side, and
/// the change of `z` on check iterations (the dual residual).
pub(super) struct State {
    pub(super) z1x: Vec<f32>,
    pub(super) z1y: Vec<f32>,
    pub(super) z2: Vec<f32>,
    pub(super) u1x: Vec<f32>,
    pub(super) u1y: Vec<f32>,
    pub(super) u2: Vec<f32>,
    pub(super) px: Vec<f32>,
    pub(super) py: Vec<f32>,
    pub(super) q: Vec<f32>,
    pub(super) dz1x: Vec<f32>,
    pub(super) dz1y: Vec<f32>,
    pub(super) dz2: Vec<f32>,
}

/// One row of [`State`].
pub(super) struct Row<'a> {
    pub(super) z1x: &'a mut [f32],
    pub(super) z1y: &'a mut [f32],
    pub(super) z2: &'a mut [f32],
    pub(super) u1x: &'a mut [f32],
    pub(super) u1y: &'a mut [f32],
    pub(super) u2: &'a mut [f32],
    pub(super) px: &'a mut [f32],
    pub(super) py: &'a mut [f32],
    pub(super) q: &'a mut [f32],
    pub(super) dz1x: &'a mut [f32],
    pub(super) dz1y: &'a mut [f32],
    pub(super) dz2: &'a mut [f32],
}

impl State {
    /// z₁ = ∇x, z₂ = x, u = 0.
    pub(super) fn new(x: &Plane, boundary: Boundary) -> State {
        let (z1x, z1y) = gradient(x, boundary);
        let z2 = row_major(x).into_owned();
        let zeros = vec![0.0f32; z2.len()];
        State {
            px: z1x.clone(),
            py: z1y.clone(),
            q: z2.clone(),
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

    pub(super) fn par_rows(&mut self, w: usize) -> impl IndexedParallelIterator<Item = Row<'_>> {
        (
            self.z1x.par_chunks_mut(w),
            self.z1y.par_chunks_mut(w),
            self.z2.par_chunks_mut(w),
            self.u1x.par_chunks_mut(w),
            self.u1y.par_chunks_mut(w),
            self.u2.par_chunks_mut(w),
            self.px.par_chunks_mut(w),
            self.py.par_chunks_mut(w),
            self.q.par_chunks_mut(w),
            self.dz1x.par_chunks_mut(w),
            self.dz1y.par_chunks_mut(w),
            self.dz2.par_chunks_mut(w),
        )
            .into_par_iter()
            .map(
                |(z1x, z1y, z2, u1x, u1y, u2, px, py, q, dz1x, dz1y, dz2)| Row {
                    z1x,
                    z1y,
                    z2,
                    u1x,
                    u1y,
                    u2,
                    px,
                    py,
                    q,
                    dz1x,
                    dz1y,
                    dz2,
                },
            )
    }

    /// Scaled duals `u = y/ρ` change inversely with ρ; `z − u` changes with them.
    pub(super) fn rescale_duals(&mut self, inverse_factor: f32, w: usize) {
        self.par_rows(w).for_each(|row| {
            for i in 0..row.z1x.len() {
                row.u1x[i] *= inverse_factor;
                row.u1y[i] *= inverse_factor;
                row.u2[i] *= inverse_factor;
                row.px[i] = row.z1x[i] - row.u1x[i];
                row.py[i] = row.z1y[i] - row.u1y[i];
                row.q[i] = row.z2[i] - row.u2[i];
            }
        });
    }
}

/// The z- and u-updates of one row at the relaxed point, from the row's `x` and `∇x`:
/// TV shrink (`ISOTROPIC` or soft threshold at `t = ψ/ρ`), the box clip, `z − u` for the
/// next right-hand side; on `CHECK` iterations also the change of z and the squared
/// primal residual (returned, summed from `residual`, a row of scratch; 0 otherwise).
pub(super) fn z_row<const ISOTROPIC: bool, const CHECK: bool>(
    row: Row<'_>,
    x: &[f32],
    gx: &[f32],
    gy: &[f32],
    residual: &mut [f32],
    alpha: f32,
    t: f32,
) -> f64 {
    let Row {
        z1x,
        z1y,
        z2,
        u1x,
        u1y,
        u2,
        px,
        py,
        q,
        dz1x,
        dz1y,
        dz2,
    } = row;
    f64::from(z_kernel::<ISOTROPIC, CHECK>(
        [z1x, z1y, z2],
        [u1x, u1y, u2],
        [px, py, q],
        [dz1x, dz1y, dz2, residual],
        [x, gx, gy],
        alpha,
        t,
    ))
}

/// [`z_row`]'s loop. Its slices arrive as parameters, which tells the compiler they do
/// not overlap (fields of a struct would not), and the loop is branch-free (min/max, not
/// `clamp` with a variable bound, which asserts), so it vectorises.
#[inline]
fn z_kernel<const ISOTROPIC: bool, const CHECK: bool>(
    [z1x, z1y, z2]: [&mut [f32]; 3],
    [u1x, u1y, u2]: [&mut [f32]; 3],
    [px, py, q]: [&mut [f32]; 3],
    [dz1x, dz1y, dz2, residual]: [&mut [f32]; 4],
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

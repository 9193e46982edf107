//! ADMM's per-pixel state and the pass that updates it: the splits `z₁ = ∇D` (TV) and
//! `z₂ = D` (the box) with their scaled duals `u`, one plane per field so the pass
//! vectorises. The pass is fused: each row's ∇x, its z- and u-updates and its share of the
//! next right-hand side `v = ∇ᵀ(z₁ − u₁) + (z₂ − u₂)` are computed while the row is in
//! cache, so `z − u` is never stored and `v` needs no pass of its own.
//!
//! The solver is bound by memory traffic, so between checks the state is one plane per
//! split, not two: with over-relaxation α the next z-update needs z and u only as
//! `w = (1 − α)·z + u` (its input is `s = α·∇x + w`; then `z⁺ = prox(s)`, `u⁺ = s − z⁺`,
//! `w⁺ = s − α·z⁺` and `z⁺ − u⁺ = 2·z⁺ − s`). z itself is written only on the iteration
//! before a check and on the check, whose pass computes the change of z and the dual
//! residual `∇ᵀΔz₁ + Δz₂` row by row (Δz is never stored); on a check iteration z and
//! `u = w − (1 − α)·z` are at hand.
//!
//! With circular boundaries the pass also owns the ends of the D-update's transforms
//! ([`Frame::Spectrum`]): each band's x comes back from the column stage as the band
//! starts, and its v goes to the forward row transforms as it ends, so neither x nor v
//! is a plane in memory between passes. Bands meet at seams (a band's first row needs
//! the row above's `py`), finished after all bands ran.
//!
//! Past 600 lines as one file: the state, the pass in both frames and their seams change
//! together (a row's fields, the band loop and the fix-up are one computation). The tests
//! that check it against the textbook updates are `splits/tests.rs`.

use std::ops::Range;

use rayon::prelude::*;

use super::conv::Boundary;
use super::plane::{Plane, row_major};
use rustfft::num_complex::Complex;

use super::tv::{
    Shape, TvKind, adjoint_of_rows, gradient, gradient_of_rows, row_above, row_below,
    row_below_index,
};
use crate::base::fft::{RealFft2, RowScratch};
use crate::base::simd::{Avx2, Kernel, wide};

/// Rows per band of the fused pass: a band runs top to bottom on one thread, handing each
/// row's `py` to the next; the first row of each band gets the row above's afterwards.
const BAND_ROWS: usize = 16;

/// Per-pixel ADMM state, one plane per field (so the row pass vectorises): `w = (1 − α)z + u`
/// for the splits `z₁ = ∇D`, `z₂ = D`, and z as of the last pass that kept it.
pub(super) struct State {
    pub(super) w1x: Vec<f32>,
    pub(super) w1y: Vec<f32>,
    pub(super) w2: Vec<f32>,
    pub(super) z1x: Vec<f32>,
    pub(super) z1y: Vec<f32>,
    pub(super) z2: Vec<f32>,
    alpha: f32,
    /// Each band's seams with its neighbours, [`SEAM_ROWS`] rows of `w` per band.
    seams: Vec<f32>,
    /// The row pass's vector width, chosen when the state is made.
    avx2: Option<Avx2>,
}

/// The rows a band leaves for the fix-up after all bands ran: its last row's `py` (for
/// the next band's first `v` row); on checks its last row's change of `py` and its first
/// row's dual-residual terms without the row above's share; in the spectrum its first
/// `v` row without the row above's share.
const SEAM_ROWS: usize = 4;
const LAST_PY: usize = 0;
const LAST_DPY: usize = 1;
const FIRST_DUAL: usize = 2;
const FIRST_V: usize = 3;

/// Where [`State::update`] finds x and leaves v.
pub(super) enum Frame<'a> {
    /// x given, v written (the replicate boundary's conjugate gradients need v).
    Space { x: &'a [f32], v: &'a mut [f32] },
    /// x from the circular D-update's column stage, v to its row stage.
    Spectrum(Spectrum<'a>),
}

/// x and v on spectra: the pass takes x band by band from `columns` (the output of
/// [`RealFft2::columns`]) and leaves v's forward row stage in `rows`; x is written only
/// where `write_x` asks for it (checks and the objective history read it).
pub(super) struct Spectrum<'a> {
    pub(super) plan: &'a RealFft2<f32>,
    pub(super) columns: &'a [Complex<f32>],
    pub(super) rows: &'a mut [Complex<f32>],
    pub(super) x: &'a mut [f32],
    pub(super) write_x: bool,
}

/// One thread's band of x (and the row below), v and row-transform scratch.
struct BandBuffers {
    x_band: Vec<f32>,
    v_band: Vec<f32>,
    fft: RowScratch<f32>,
}

impl BandBuffers {
    fn new(plan: &RealFft2<f32>, w: usize) -> BandBuffers {
        BandBuffers {
            x_band: vec![0.0; (BAND_ROWS + 1) * w],
            v_band: vec![0.0; BAND_ROWS * w],
            fft: plan.row_scratch(),
        }
    }
}

/// Squared residuals of a check pass: primal `||∇x − z₁||² + ||x − z₂||²` and dual
/// `||∇ᵀΔz₁ + Δz₂||²` (Boyd et al. 2011, §3.3, before the factor ρ).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct Residuals {
    pub(super) primal_sq: f64,
    pub(super) dual_sq: f64,
}

impl std::ops::Add for Residuals {
    type Output = Residuals;
    fn add(self, other: Residuals) -> Residuals {
        Residuals {
            primal_sq: self.primal_sq + other.primal_sq,
            dual_sq: self.dual_sq + other.dual_sq,
        }
    }
}

impl std::iter::Sum for Residuals {
    fn sum<I: Iterator<Item = Residuals>>(iter: I) -> Residuals {
        iter.fold(Residuals::default(), |a, b| a + b)
    }
}

/// What a pass of [`State::update`] does besides the update: nothing (the common pass),
/// keep z (the pass before a check), or check (keep z and compute the residuals).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum PassKind {
    Plain,
    KeepZ,
    Check,
}

/// Some consecutive rows of [`State`]: w₁ₓ, w₁ᵧ, w₂; z.
pub(super) struct Rows<'a> {
    w: [&'a mut [f32]; 3],
    z: [&'a mut [f32]; 3],
}

impl Rows<'_> {
    /// Row `i` of these rows (`w` pixels each).
    fn row(&mut self, i: usize, w: usize) -> Rows<'_> {
        fn part<'a>(planes: &'a mut [&mut [f32]; 3], at: &Range<usize>) -> [&'a mut [f32]; 3] {
            planes.each_mut().map(|p| &mut p[at.clone()])
        }
        let at = i * w..(i + 1) * w;
        Rows {
            w: part(&mut self.w, &at),
            z: part(&mut self.z, &at),
        }
    }
}

/// A row's scratch in the fused pass: `∇x`, the primal residual terms, `z − u` of this
/// row and the row above's `py`; on checks the change of z, the row above's change of
/// `py` and the dual residual terms.
struct Scratch {
    gx: Vec<f32>,
    gy: Vec<f32>,
    residual: Vec<f32>,
    px: Vec<f32>,
    py: Vec<f32>,
    q: Vec<f32>,
    py_above: Vec<f32>,
    dpx: Vec<f32>,
    dpy: Vec<f32>,
    dq: Vec<f32>,
    dpy_above: Vec<f32>,
    dual: Vec<f32>,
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
            py_above: row.clone(),
            dpx: row.clone(),
            dpy: row.clone(),
            dq: row.clone(),
            dpy_above: row.clone(),
            dual: row,
        }
    }
}

impl State {
    /// z₁ = ∇x, z₂ = x, u = 0 for over-relaxation `alpha`.
    pub(super) fn new(x: &Plane, boundary: Boundary, alpha: f32) -> State {
        let (z1x, z1y) = gradient(x, boundary);
        let z2 = row_major(x).into_owned();
        let combined = |z: &[f32]| z.iter().map(|z| (1.0 - alpha) * z).collect::<Vec<f32>>();
        let (h, w) = x.dim();
        State {
            seams: vec![0.0; h.div_ceil(BAND_ROWS) * SEAM_ROWS * w],
            w1x: combined(&z1x),
            w1y: combined(&z1y),
            w2: combined(&z2),
            z1x,
            z1y,
            z2,
            alpha,
            avx2: Avx2::detect(),
        }
    }

    /// The scaled TV duals `u₁ = w₁ − (1 − α)·z₁`, valid after a pass that kept z.
    #[cfg(test)]
    pub(super) fn tv_duals(&self) -> (Vec<f32>, Vec<f32>) {
        let mut duals = (vec![0.0; self.w1x.len()], vec![0.0; self.w1y.len()]);
        self.tv_duals_into(1.0, &mut duals.0, &mut duals.1);
        duals
    }

    /// `scale·u₁` into `yx`, `yy` (see [`State::tv_duals`]).
    pub(super) fn tv_duals_into(&self, scale: f32, yx: &mut [f32], yy: &mut [f32]) {
        let beta = 1.0 - self.alpha;
        let dual = |out: &mut [f32], w: &[f32], z: &[f32]| {
            out.par_iter_mut()
                .zip(w.par_iter().zip(z))
                .for_each(|(o, (w, z))| *o = (w - beta * z) * scale);
        };
        dual(yx, &self.w1x, &self.z1x);
        dual(yy, &self.w1y, &self.z1y);
    }

    fn par_bands(&mut self, len: usize) -> impl IndexedParallelIterator<Item = Rows<'_>> {
        (
            self.w1x.par_chunks_mut(len),
            self.w1y.par_chunks_mut(len),
            self.w2.par_chunks_mut(len),
            self.z1x.par_chunks_mut(len),
            self.z1y.par_chunks_mut(len),
            self.z2.par_chunks_mut(len),
        )
            .into_par_iter()
            .map(|(w1x, w1y, w2, z1x, z1y, z2)| Rows {
                w: [w1x, w1y, w2],
                z: [z1x, z1y, z2],
            })
    }

    /// `v = ∇ᵀ(z₁ − u₁) + (z₂ − u₂)`, the D-update's right-hand side (less its data term
    /// and the factor ρ), from the state as it is after a pass that kept z:
    /// `z − u = (2 − α)·z − w`.
    pub(super) fn right_hand_side(&self, v: &mut [f32], shape: Shape) {
        let w = shape.w;
        let gamma = 2.0 - self.alpha;
        let difference = |out: &mut [f32], z: &[f32], combined: &[f32], r: usize| {
            let at = r * w..(r + 1) * w;
            for ((o, z), c) in out.iter_mut().zip(&z[at.clone()]).zip(&combined[at]) {
                *o = gamma * z - c;
            }
        };
        v.par_chunks_mut(w).enumerate().for_each_init(
            || Scratch::new(w),
            |s, (r, out)| {
                difference(&mut s.px, &self.z1x, &self.w1x, r);
                difference(&mut s.py, &self.z1y, &self.w1y, r);
                difference(&mut s.q, &self.z2, &self.w2, r);
                let above = row_above(r, shape);
                if let Some(a) = above {
                    difference(&mut s.py_above, &self.z1y, &self.w1y, a);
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

    /// [`State::update`] for a TV kind and a pass kind.
    pub(super) fn pass(
        &mut self,
        tv: TvKind,
        kind: PassKind,
        frame: Frame<'_>,
        shape: Shape,
        t: f32,
    ) -> Residuals {
        let isotropic = tv == TvKind::Isotropic;
        match (isotropic, kind) {
            (true, PassKind::Plain) => self.update::<true, false, false>(frame, shape, t),
            (true, PassKind::KeepZ) => self.update::<true, true, false>(frame, shape, t),
            (true, PassKind::Check) => self.update::<true, true, true>(frame, shape, t),
            (false, PassKind::Plain) => self.update::<false, false, false>(frame, shape, t),
            (false, PassKind::KeepZ) => self.update::<false, true, false>(frame, shape, t),
            (false, PassKind::Check) => self.update::<false, true, true>(frame, shape, t),
        }
    }

    /// The z- and u-updates at the relaxed point (TV shrink, isotropic or a soft
    /// threshold at `t = ψ/ρ`; the box clip) from x, fused with `∇x` and with the next
    /// right-hand side v, x and v as `frame` has them. `KEEP` writes z; `CHECK` (which
    /// needs the previous pass to have kept z) also returns the squared residuals (zero
    /// otherwise).
    fn update<const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool>(
        &mut self,
        frame: Frame<'_>,
        shape: Shape,
        t: f32,
    ) -> Residuals {
        match frame {
            Frame::Space { x, v } => self.update_in_space::<ISOTROPIC, KEEP, CHECK>(x, v, shape, t),
            Frame::Spectrum(spectrum) => {
                self.update_in_spectrum::<ISOTROPIC, KEEP, CHECK>(spectrum, shape, t)
            }
        }
    }

    fn update_in_space<const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool>(
        &mut self,
        x: &[f32],
        v: &mut [f32],
        shape: Shape,
        t: f32,
    ) -> Residuals {
        let w = shape.w;
        let (alpha, avx2) = (self.alpha, self.avx2);
        let mut seams = std::mem::take(&mut self.seams);
        let mut residuals = self
            .par_bands(BAND_ROWS * w)
            .zip(v.par_chunks_mut(BAND_ROWS * w))
            .zip(seams.par_chunks_mut(SEAM_ROWS * w))
            .enumerate()
            .map_init(
                || Scratch::new(w),
                |s, (band, ((rows, v_band), seam))| {
                    let r0 = band * BAND_ROWS;
                    let count = v_band.len() / w;
                    wide(
                        avx2,
                        BandPass::<ISOTROPIC, KEEP, CHECK> {
                            rows,
                            v_band,
                            seam,
                            scratch: s,
                            band,
                            x_rows: &x[r0 * w..(r0 + count) * w],
                            x_below: row_below(x, shape, r0 + count - 1),
                            shape,
                            alpha,
                            t,
                        },
                    )
                },
            )
            .sum::<Residuals>();
        let seams_in = &seams[..];
        residuals.dual_sq += v
            .par_chunks_mut(BAND_ROWS * w)
            .enumerate()
            .map(|(band, v_band)| {
                finish_first_row::<CHECK>(&mut v_band[..w], seams_in, band, shape)
            })
            .sum::<f64>();
        self.seams = seams;
        residuals
    }

    /// [`State::update`] with x from the D-update's column stage, each band's rows (and
    /// the row below) transformed back as the band starts, and v going straight to its
    /// row transforms: neither x (unless asked for) nor v is written to memory.
    fn update_in_spectrum<const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool>(
        &mut self,
        spectrum: Spectrum<'_>,
        shape: Shape,
        t: f32,
    ) -> Residuals {
        let Spectrum {
            plan,
            columns,
            rows,
            x,
            write_x,
        } = spectrum;
        let (h, w, hw) = (shape.h, shape.w, plan.half_w());
        assert!(x.len() == h * w && rows.len() == h * hw && columns.len() == h * hw);
        let (alpha, avx2) = (self.alpha, self.avx2);
        let mut seams = std::mem::take(&mut self.seams);
        let mut residuals = self
            .par_bands(BAND_ROWS * w)
            .zip(rows.par_chunks_mut(BAND_ROWS * hw))
            .zip(x.par_chunks_mut(BAND_ROWS * w))
            .zip(seams.par_chunks_mut(SEAM_ROWS * w))
            .enumerate()
            .map_init(
                || (Scratch::new(w), BandBuffers::new(plan, w)),
                |(s, buffers), (band, (((state_rows, spectra), x_out), seam))| {
                    let r0 = band * BAND_ROWS;
                    let count = x_out.len() / w;
                    let BandBuffers {
                        x_band,
                        v_band,
                        fft,
                    } = buffers;
                    let x_band = &mut x_band[..(count + 1) * w];
                    // The band's rows, and in the same gather the row below where it follows.
                    let below = row_below_index(r0 + count - 1, shape);
                    if below == Some(r0 + count) {
                        plan.inverse_rows(columns, r0, x_band, fft);
                    } else {
                        let (x_rows, x_below) = x_band.split_at_mut(count * w);
                        plan.inverse_rows(columns, r0, x_rows, fft);
                        if let Some(below) = below {
                            plan.inverse_rows(columns, below, x_below, fft);
                        }
                    }
                    let x_band = &x_band[..];
                    if write_x {
                        x_out.copy_from_slice(&x_band[..count * w]);
                    }
                    let v_band = &mut v_band[..count * w];
                    let band_residuals = wide(
                        avx2,
                        BandPass::<ISOTROPIC, KEEP, CHECK> {
                            rows: state_rows,
                            v_band,
                            seam,
                            scratch: s,
                            band,
                            x_rows: &x_band[..count * w],
                            x_below: below.map(|_| &x_band[count * w..]),
                            shape,
                            alpha,
                            t,
                        },
                    );
                    // The first row waits for the row above's `py`.
                    seam_row_mut(seam, FIRST_V, w).copy_from_slice(&v_band[..w]);
                    for (row, out) in v_band.chunks_mut(w).zip(spectra.chunks_mut(hw)).skip(1) {
                        plan.forward_row(row, out, fft);
                    }
                    band_residuals
                },
            )
            .sum::<Residuals>();
        let seams_in = &seams[..];
        residuals.dual_sq += rows
            .par_chunks_mut(BAND_ROWS * hw)
            .enumerate()
            .map_init(
                || (vec![0.0f32; w], plan.row_scratch()),
                |(first, fft), (band, spectra)| {
                    let (own, _) = band_seams(seams_in, band, shape);
                    first.copy_from_slice(seam_row(own, FIRST_V, w));
                    let dual_sq = finish_first_row::<CHECK>(first, seams_in, band, shape);
                    plan.forward_row(first, &mut spectra[..hw], fft);
                    dual_sq
                },
            )
            .sum::<f64>();
        self.seams = seams;
        residuals
    }

    /// Scaled duals `u = y/ρ` change inversely with ρ, and `w` and the right-hand side
    /// `v` with them; after a pass that kept z.
    pub(super) fn rescale_duals(&mut self, inverse_factor: f32, v: &mut [f32], shape: Shape) {
        let beta = 1.0 - self.alpha;
        for (w, z) in [
            (&mut self.w1x, &self.z1x),
            (&mut self.w1y, &self.z1y),
            (&mut self.w2, &self.z2),
        ] {
            w.par_iter_mut()
                .zip(z)
                .for_each(|(w, z)| *w = beta * z + (*w - beta * z) * inverse_factor);
        }
        self.right_hand_side(v, shape);
    }
}

/// One band of [`State::update`], top to bottom: each row's ∇x, z-kernel and adjoint,
/// the last row's `py` into `seam`; on `CHECK` the band's squared residuals, its first
/// row's dual terms and its last row's change of `py` into `seam` for the fix-up.
struct BandPass<'a, 'b, const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool> {
    rows: Rows<'a>,
    v_band: &'a mut [f32],
    seam: &'a mut [f32],
    scratch: &'b mut Scratch,
    band: usize,
    /// x on the band's rows, and on the row below its last (where the boundary has one).
    x_rows: &'b [f32],
    x_below: Option<&'b [f32]>,
    shape: Shape,
    alpha: f32,
    t: f32,
}

impl<const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool> Kernel
    for BandPass<'_, '_, ISOTROPIC, KEEP, CHECK>
{
    type Output = Residuals;
    #[inline(always)]
    fn run(self) -> Residuals {
        let (mut rows, s, shape) = (self.rows, self.scratch, self.shape);
        let (x_rows, w) = (self.x_rows, shape.w);
        let count = x_rows.len() / w;
        let mut residuals = Residuals::default();
        let seam = self.seam;
        for (i, out) in self.v_band.chunks_mut(w).enumerate() {
            let r = self.band * BAND_ROWS + i;
            let x_row = &x_rows[i * w..(i + 1) * w];
            let below = if i + 1 < count {
                Some(&x_rows[(i + 1) * w..(i + 2) * w])
            } else {
                self.x_below
            };
            gradient_of_rows(&mut s.gx, &mut s.gy, x_row, below, shape.circular);
            let Rows { w: combined, z } = rows.row(i, w);
            residuals.primal_sq += f64::from(z_kernel::<ISOTROPIC, KEEP, CHECK>(
                combined,
                z,
                [&mut s.dpx, &mut s.dpy, &mut s.dq],
                [&mut s.px, &mut s.py, &mut s.q, &mut s.residual],
                [x_row, &s.gx, &s.gy],
                self.alpha,
                self.t,
            ));
            let above = (i > 0).then_some(&s.py_above[..]);
            adjoint_of_rows(out, shape, r, (&s.px, &s.py, &s.q), above);
            std::mem::swap(&mut s.py, &mut s.py_above);
            if CHECK {
                // ∇ᵀΔz₁ + Δz₂, the same adjoint; the first row's waits for the row above.
                let above = (i > 0).then_some(&s.dpy_above[..]);
                adjoint_of_rows(&mut s.dual, shape, r, (&s.dpx, &s.dpy, &s.dq), above);
                if i == 0 {
                    seam_row_mut(seam, FIRST_DUAL, w).copy_from_slice(&s.dual);
                } else {
                    residuals.dual_sq += f64::from(lane_sum(&s.dual, |d| d * d));
                }
                std::mem::swap(&mut s.dpy, &mut s.dpy_above);
            }
        }
        seam_row_mut(seam, LAST_PY, w).copy_from_slice(&s.py_above);
        if CHECK {
            seam_row_mut(seam, LAST_DPY, w).copy_from_slice(&s.dpy_above);
        }
        residuals
    }
}

/// The seams of `band` and of the band above its first row (where the boundary has one).
fn band_seams(seams: &[f32], band: usize, shape: Shape) -> (&[f32], Option<&[f32]>) {
    let len = SEAM_ROWS * shape.w;
    let bands = seams.len() / len;
    let own = &seams[band * len..][..len];
    let above = row_above(band * BAND_ROWS, shape).map(|_| {
        let above = (band + bands - 1) % bands;
        &seams[above * len..][..len]
    });
    (own, above)
}

/// Band `band`'s first `v` row finished with the row above's `py` from its seam; on
/// `CHECK` returns the row's share of the squared dual residual.
fn finish_first_row<const CHECK: bool>(
    first_v: &mut [f32],
    seams: &[f32],
    band: usize,
    shape: Shape,
) -> f64 {
    let w = shape.w;
    let (own, above) = band_seams(seams, band, shape);
    if let Some(above) = above {
        for (o, py) in first_v.iter_mut().zip(seam_row(above, LAST_PY, w)) {
            *o += py;
        }
    }
    if CHECK {
        first_row_dual_sq(own, above, w)
    } else {
        0.0
    }
}

/// A band's first row's share of the squared dual residual, with the row above's change
/// of `py` from its seam.
fn first_row_dual_sq(own: &[f32], above: Option<&[f32]>, w: usize) -> f64 {
    let first_dual = seam_row(own, FIRST_DUAL, w);
    match above {
        Some(above) => first_dual
            .iter()
            .zip(seam_row(above, LAST_DPY, w))
            .map(|(d, dpy)| f64::from(d + dpy).powi(2))
            .sum(),
        None => first_dual.iter().map(|d| f64::from(*d).powi(2)).sum(),
    }
}

/// Row `k` of a band's seam.
fn seam_row(seam: &[f32], k: usize, w: usize) -> &[f32] {
    &seam[k * w..(k + 1) * w]
}

fn seam_row_mut(seam: &mut [f32], k: usize, w: usize) -> &mut [f32] {
    &mut seam[k * w..(k + 1) * w]
}

/// One row of [`State::update`]: w in place, z written on `KEEP` (on `CHECK` after its
/// change went to `dz`), `z − u` into `px`, `py`, `q`, on `CHECK` the squared primal
/// residual terms into `residual` and their sum returned. Its slices arrive as parameters, which
/// tells the compiler they do not overlap (fields of a struct would not), and the loop is
/// branch-free (min/max, not `clamp` with a variable bound, which asserts), so it
/// vectorises.
#[inline(always)]
fn z_kernel<const ISOTROPIC: bool, const KEEP: bool, const CHECK: bool>(
    [w1x, w1y, w2]: [&mut [f32]; 3],
    [z1x, z1y, z2]: [&mut [f32]; 3],
    [dz1x, dz1y, dz2]: [&mut [f32]; 3],
    [px, py, q, residual]: [&mut [f32]; 4],
    [x, gx, gy]: [&[f32]; 3],
    alpha: f32,
    t: f32,
) -> f32 {
    let n = x.len();
    let (gx, gy) = (&gx[..n], &gy[..n]);
    let (w1x, w1y, w2) = (&mut w1x[..n], &mut w1y[..n], &mut w2[..n]);
    let (z1x, z1y, z2) = (&mut z1x[..n], &mut z1y[..n], &mut z2[..n]);
    let (px, py, q) = (&mut px[..n], &mut py[..n], &mut q[..n]);
    let (dz1x, dz1y, dz2) = (&mut dz1x[..n], &mut dz1y[..n], &mut dz2[..n]);
    let residual = &mut residual[..n];
    for c in 0..n {
        // s = α·∇x + (1 − α)·z + u: the relaxed point plus the scaled dual.
        let (sx_in, sy_in) = (alpha * gx[c] + w1x[c], alpha * gy[c] + w1y[c]);
        let (sx, sy) = if ISOTROPIC {
            let m = (sx_in * sx_in + sy_in * sy_in).sqrt();
            let k = (1.0 - t / m.max(f32::MIN_POSITIVE)).max(0.0);
            (k * sx_in, k * sy_in)
        } else {
            (sx_in - sx_in.max(-t).min(t), sy_in - sy_in.max(-t).min(t))
        };
        let s2 = alpha * x[c] + w2[c];
        let new_z2 = s2.clamp(0.0, 1.0);
        if CHECK {
            dz1x[c] = sx - z1x[c];
            dz1y[c] = sy - z1y[c];
            dz2[c] = new_z2 - z2[c];
            let (ex, ey, e2) = (gx[c] - sx, gy[c] - sy, x[c] - new_z2);
            residual[c] = ex * ex + ey * ey + e2 * e2;
        }
        if KEEP {
            z1x[c] = sx;
            z1y[c] = sy;
            z2[c] = new_z2;
        }
        w1x[c] = sx_in - alpha * sx;
        w1y[c] = sy_in - alpha * sy;
        w2[c] = s2 - alpha * new_z2;
        px[c] = 2.0 * sx - sx_in;
        py[c] = 2.0 * sy - sy_in;
        q[c] = 2.0 * new_z2 - s2;
    }
    if !CHECK {
        return 0.0;
    }
    lane_sum(residual, |v| v)
}

/// `Σ f(v)` in eight lane-wise partial sums: one f32 accumulator is a serial dependency
/// the compiler may not reorder, and would keep the loop scalar.
#[inline(always)]
fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().map(|v| f(*v)).sum();
    for chunk in chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += f(*v);
        }
    }
    lanes.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests;

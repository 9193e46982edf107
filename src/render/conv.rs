//! True convolution `(k ∗ D)[i] = Σ_m k[c+m]·D[i−m]` (docs/design.md §7), with circular or
//! replicate boundaries: a direct reference and an FFT fast path, tested against each other.

use std::ops::Range;
use std::sync::{Arc, LazyLock, Mutex, PoisonError};

use rayon::prelude::*;
use rustfft::num_complex::Complex;

use super::plane::{Filter, Plane, from_row_major, row_major};
use crate::base::fft::{RealFft2, fast_size};

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Boundary {
    /// Indices wrap.
    Circular,
    /// `D[i−m]` is taken at the nearest edge pixel.
    Replicate,
}

/// Direct convolution, the slow reference.
#[cfg(any(test, feature = "oracles"))]
pub fn convolve_direct(plane: &Plane, filter: &Filter, boundary: Boundary) -> Plane {
    let (cr, cc) = filter.centre();
    let (h, w) = (plane.nrows() as isize, plane.ncols() as isize);
    Plane::from_shape_fn(plane.dim(), |(r, c)| {
        let mut acc = 0.0f64;
        for ((kr, kc), weight) in filter.weights().indexed_iter() {
            let (mr, mc) = (kr as isize - cr as isize, kc as isize - cc as isize);
            let (sr, sc) = (r as isize - mr, c as isize - mc);
            let (sr, sc) = match boundary {
                Boundary::Circular => (sr.rem_euclid(h), sc.rem_euclid(w)),
                Boundary::Replicate => (sr.clamp(0, h - 1), sc.clamp(0, w - 1)),
            };
            acc += weight * f64::from(plane[[sr as usize, sc as usize]]);
        }
        acc as f32
    })
}

/// FFT convolution with one filter on images of one size, planned once.
pub struct Convolver {
    pub h: usize,
    pub w: usize,
    pub boundary: Boundary,
    /// Padded (FFT) size and the top/left padding.
    big_h: usize,
    big_w: usize,
    top: usize,
    left: usize,
    plan: Arc<RealFft2<f32>>,
    /// Transfer function of the filter on the FFT grid (transposed half layout).
    otf: Arc<[Complex<f32>]>,
}

impl Convolver {
    pub fn new(h: usize, w: usize, filter: &Filter, boundary: Boundary) -> Convolver {
        let (big_h, big_w, top, left) = fft_grid(h, w, filter, boundary);
        let plan = RealFft2::planned(big_h, big_w);
        let otf = transfer_function(&plan, filter);
        Convolver {
            h,
            w,
            boundary,
            big_h,
            big_w,
            top,
            left,
            plan,
            otf,
        }
    }

    pub fn plan(&self) -> &RealFft2<f32> {
        &self.plan
    }

    pub fn otf(&self) -> &[Complex<f32>] {
        &self.otf
    }

    /// Each image row's pixels and the part of the grid they sit on.
    fn image_rows(&self) -> impl Iterator<Item = (Range<usize>, Range<usize>)> + '_ {
        (0..self.h).map(|r| {
            let at = (r + self.top) * self.big_w + self.left;
            (r * self.w..(r + 1) * self.w, at..at + self.w)
        })
    }

    /// The transpose of padding, scaled: every grid value summed into the image pixel it
    /// was copied from (in grid order, so the sums do not depend on the threads).
    fn fold(&self, big: &[f32], scale: f32, out: &mut [f32]) {
        let (h, w, big_w) = (self.h, self.w, self.big_w);
        let (left, right) = (self.left, self.left + w);
        out.par_chunks_mut(w).enumerate().for_each(|(r, acc)| {
            acc.fill(0.0);
            // The grid rows that replicate image row r: the padding above the first row
            // and below the last are copies of them.
            let first = if r == 0 { 0 } else { r + self.top };
            let last = if r + 1 == h {
                self.big_h
            } else {
                r + self.top + 1
            };
            for grid_row in big[first * big_w..last * big_w].chunks_exact(big_w) {
                for v in &grid_row[..left] {
                    acc[0] += v * scale;
                }
                for (a, v) in acc.iter_mut().zip(&grid_row[left..right]) {
                    *a += v * scale;
                }
                for v in &grid_row[right..] {
                    acc[w - 1] += v * scale;
                }
            }
        });
    }

    fn filter_into(&self, big: &[f32], out: &mut [f32], conjugate: bool) {
        let h = self.plan.h;
        self.plan.filter(big, out, |kx, column| {
            let otf = &self.otf[kx * h..(kx + 1) * h];
            for (s, k) in column.iter_mut().zip(otf) {
                *s *= if conjugate { k.conj() } else { *k };
            }
        });
    }

    fn scale(&self) -> f32 {
        1.0 / (self.big_h * self.big_w) as f32
    }

    /// `k ∗ D`.
    pub fn apply(&self, plane: &Plane) -> Plane {
        let mut out = vec![0.0; self.h * self.w];
        self.apply_into(&row_major(plane), &mut self.grid_scratch(), &mut out);
        from_row_major(self.h, self.w, out)
    }

    /// The adjoint of [`Convolver::apply`] (correlation, then the transpose of padding).
    pub fn adjoint(&self, plane: &Plane) -> Plane {
        let mut out = vec![0.0; self.h * self.w];
        self.adjoint_into(&row_major(plane), &mut self.grid_scratch(), &mut out);
        from_row_major(self.h, self.w, out)
    }

    /// [`Convolver::apply`] of the row-major image `x` into `out`, value for value, in
    /// `scratch` instead of fresh planes.
    pub fn apply_into(&self, x: &[f32], scratch: &mut GridScratch, out: &mut [f32]) {
        let scale = self.scale();
        match self.boundary {
            // The grid is the image: filtered straight into `out`.
            Boundary::Circular => {
                self.filter_into(x, out, false);
                out.iter_mut().for_each(|v| *v *= scale);
            }
            Boundary::Replicate => {
                let GridScratch { input, output, .. } = scratch;
                replicate_pad_into(x, self.w, self.big_w, self.top, self.left, input);
                self.filter_into(input, output, false);
                for (in_image, on_grid) in self.image_rows() {
                    out[in_image]
                        .iter_mut()
                        .zip(&output[on_grid])
                        .for_each(|(o, v)| *o = v * scale);
                }
            }
        }
    }

    /// [`Convolver::adjoint`] of the row-major image `x` into `out`, value for value, in
    /// `scratch` instead of fresh planes.
    pub fn adjoint_into(&self, x: &[f32], scratch: &mut GridScratch, out: &mut [f32]) {
        let scale = self.scale();
        match self.boundary {
            Boundary::Circular => {
                self.filter_into(x, out, true);
                out.iter_mut().for_each(|v| *v *= scale);
            }
            Boundary::Replicate => {
                let GridScratch { input, output, .. } = scratch;
                input.fill(0.0);
                for (in_image, on_grid) in self.image_rows() {
                    input[on_grid].copy_from_slice(&x[in_image]);
                }
                self.filter_into(input, output, true);
                self.fold(output, scale, out);
            }
        }
    }

    /// Scratch for [`Convolver::apply_into`], [`Convolver::adjoint_into`] and
    /// [`Convolver::normal_into`]: two planes on the FFT grid where it is padded (a
    /// circular grid is the image, filtered in place), and the image's plane
    /// `normal_into` passes between its halves, sized at its first use.
    pub fn grid_scratch(&self) -> GridScratch {
        let len = match self.boundary {
            Boundary::Circular => 0,
            Boundary::Replicate => self.big_h * self.big_w,
        };
        GridScratch {
            input: vec![0.0; len],
            output: vec![0.0; len],
            image: Vec::new(),
        }
    }

    /// `out = Kᵀ K x` (a row-major image), [`Convolver::adjoint`] of
    /// [`Convolver::apply`] value for value, in `scratch` instead of fresh planes: an
    /// iterative solver applies it every step.
    pub fn normal_into(&self, x: &[f32], scratch: &mut GridScratch, out: &mut [f32]) {
        let mut blurred = std::mem::take(&mut scratch.image);
        blurred.resize(self.h * self.w, 0.0);
        self.apply_into(x, scratch, &mut blurred);
        self.adjoint_into(&blurred, scratch, out);
        scratch.image = blurred;
    }
}

/// Planes on a [`Convolver`]'s FFT grid and one of the image's size, kept between calls
/// (see [`Convolver::grid_scratch`]).
pub struct GridScratch {
    input: Vec<f32>,
    output: Vec<f32>,
    image: Vec<f32>,
}

/// The FFT grid for an `h × w` image: itself (circular), or padded by the kernel's reach
/// on each side to a fast size (replicate). Returns (grid h, grid w, top, left).
pub fn fft_grid(
    h: usize,
    w: usize,
    filter: &Filter,
    boundary: Boundary,
) -> (usize, usize, usize, usize) {
    let (rr, rc) = filter.reach();
    match boundary {
        Boundary::Circular => (h, w, 0, 0),
        Boundary::Replicate => (fast_size(h + 2 * rr), fast_size(w + 2 * rc), rr, rc),
    }
}

/// `plane` placed at (`top`, `left`) in a `big_h × big_w` grid, edges replicated outward.
pub fn replicate_pad(
    plane: &Plane,
    big_h: usize,
    big_w: usize,
    top: usize,
    left: usize,
) -> Vec<f32> {
    let mut out = vec![0.0; big_h * big_w];
    replicate_pad_into(&row_major(plane), plane.ncols(), big_w, top, left, &mut out);
    out
}

/// [`replicate_pad`] of the row-major image `pixels` (rows of `w`) into `out`, a grid of
/// rows of `big_w`.
fn replicate_pad_into(
    pixels: &[f32],
    w: usize,
    big_w: usize,
    top: usize,
    left: usize,
    out: &mut [f32],
) {
    let h = pixels.len() / w;
    let right = big_w - left - w;
    for (r, grid_row) in out.chunks_exact_mut(big_w).enumerate() {
        let sr = (r as isize - top as isize).clamp(0, h as isize - 1) as usize;
        let row = &pixels[sr * w..(sr + 1) * w];
        let (first, last) = (row[0], row[w - 1]);
        grid_row[..left].fill(first);
        grid_row[left..left + w].copy_from_slice(row);
        grid_row[left + w..left + w + right].fill(last);
    }
}

/// Transfer functions kept by [`transfer_function`]; past this many the cache starts
/// afresh (8 MB each at 1920×1080).
const KEPT_TRANSFER_FUNCTIONS: usize = 8;

type TransferCache = Mutex<Vec<((usize, usize), Filter, Arc<[Complex<f32>]>)>>;
static TRANSFER_FUNCTIONS: LazyLock<TransferCache> = LazyLock::new(Mutex::default);

/// The filter's transfer function on `plan`'s grid: `k[c+m]` placed at index `m` (wrapped).
/// Computed once per filter and grid and shared: a stimulus set convolves and solves with
/// the same screen kernel image after image, and a solver called again with one kernel
/// (a bench, `accom solve` on many targets) would otherwise pay an FFT each time.
pub fn transfer_function(plan: &RealFft2<f32>, filter: &Filter) -> Arc<[Complex<f32>]> {
    let grid = (plan.h, plan.w);
    let cache = || {
        TRANSFER_FUNCTIONS
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    };
    if let Some((_, _, otf)) = cache().iter().find(|(g, f, _)| *g == grid && f == filter) {
        return otf.clone();
    }
    let otf: Arc<[Complex<f32>]> = computed_transfer_function(plan, filter).into();
    let mut kept = cache();
    if kept.len() >= KEPT_TRANSFER_FUNCTIONS {
        kept.clear();
    }
    kept.push((grid, filter.clone(), otf.clone()));
    otf
}

fn computed_transfer_function(plan: &RealFft2<f32>, filter: &Filter) -> Vec<Complex<f32>> {
    let (big_h, big_w, half_w) = (plan.h, plan.w, plan.half_w());
    let (cr, cc) = filter.centre();
    // The kernel's rows on the grid (a kernel larger than the grid wraps onto itself, as
    // circular convolution does); every other row is zero and so is its transform, so
    // only these rows go through the row stage.
    let mut embedded: std::collections::BTreeMap<usize, Vec<f32>> = Default::default();
    for ((kr, kc), weight) in filter.weights().indexed_iter() {
        let r = (kr as isize - cr as isize).rem_euclid(big_h as isize) as usize;
        let c = (kc as isize - cc as isize).rem_euclid(big_w as isize) as usize;
        embedded.entry(r).or_insert_with(|| vec![0.0; big_w])[c] += *weight as f32;
    }
    let mut rows = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
    let mut scratch = plan.row_scratch();
    for (r, mut row) in embedded {
        plan.forward_row(&mut row, &mut rows[r * half_w..][..half_w], &mut scratch);
    }
    let mut otf = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
    plan.columns_forward(&rows, &mut otf);
    otf
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::plane::rms_diff;
    use ndarray::Array2;

    pub(crate) fn noise(h: usize, w: usize, seed: u64) -> Plane {
        let mut s = seed;
        Plane::from_shape_fn((h, w), |_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / ((1u64 << 24) as f32)
        })
    }

    fn asymmetric_filter() -> Filter {
        Filter::new(ndarray::array![
            [0.0, 0.1, 0.0, 0.0, 0.0],
            [0.05, 0.3, 0.1, 0.0, 0.2],
            [0.0, 0.0, 0.15, 0.1, 0.0],
        ])
        .unwrap()
    }

    #[test]
    fn shared_transfer_functions_are_never_mixed_up_between_filters_or_grids() {
        let a = asymmetric_filter();
        let b = Filter::new(ndarray::array![[0.25, 0.5, 0.25]]).unwrap();
        let (small, large) = (RealFft2::planned(12, 10), RealFft2::planned(13, 17));
        for (plan, filter) in [(&small, &a), (&small, &b), (&large, &a), (&large, &b)] {
            // Asked twice (the second usually from the cache: other tests running in
            // parallel may have cleared it), the filter's own spectrum on that grid.
            for _ in 0..2 {
                let shared = transfer_function(plan, filter);
                assert_eq!(*shared, *computed_transfer_function(plan, filter));
            }
        }
        assert_ne!(
            *transfer_function(&small, &a),
            *transfer_function(&small, &b)
        );
    }

    #[test]
    fn the_transfer_function_from_the_kernels_rows_alone_is_the_full_transform() {
        // Tall, wide and wrapping kernels on even, odd and prime grids: the same bits as
        // the forward transform of the whole embedded image.
        let tall = Filter::new(Array2::from_shape_fn((9, 3), |(r, c)| {
            (r * 3 + c + 1) as f64
        }))
        .unwrap();
        for filter in [asymmetric_filter(), tall] {
            for (h, w) in [(12, 10), (13, 17), (5, 4), (7, 2)] {
                let plan = RealFft2::planned(h, w);
                let (cr, cc) = filter.centre();
                let mut embedded = vec![0.0f32; h * w];
                for ((kr, kc), weight) in filter.weights().indexed_iter() {
                    let r = (kr as isize - cr as isize).rem_euclid(h as isize) as usize;
                    let c = (kc as isize - cc as isize).rem_euclid(w as isize) as usize;
                    embedded[r * w + c] += *weight as f32;
                }
                let mut full = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
                plan.forward(&embedded, &mut full);
                assert_eq!(computed_transfer_function(&plan, &filter), full, "{h}×{w}");
            }
        }
    }

    #[test]
    fn fft_matches_direct_for_both_boundaries_and_odd_prime_sizes() {
        let filter = asymmetric_filter();
        for (h, w) in [(1, 13), (7, 11), (13, 17), (16, 9)] {
            let plane = noise(h, w, 7);
            for boundary in [Boundary::Circular, Boundary::Replicate] {
                let direct = convolve_direct(&plane, &filter, boundary);
                let fast = Convolver::new(h, w, &filter, boundary).apply(&plane);
                assert!(rms_diff(&direct, &fast) < 1e-6, "{h}x{w} {boundary:?}");
            }
        }
    }

    #[test]
    fn convolution_is_not_correlation() {
        // A kernel with its weight right of centre shifts the image right.
        let filter = Filter::new(ndarray::array![[0.0, 0.0, 1.0]]).unwrap();
        let plane = ndarray::array![[0.0f32, 1.0, 2.0, 3.0, 4.0]];
        let out = convolve_direct(&plane, &filter, Boundary::Circular);
        assert_eq!(out, ndarray::array![[4.0, 0.0, 1.0, 2.0, 3.0]]);
    }

    #[test]
    fn the_normal_operator_in_scratch_is_adjoint_after_apply_bit_for_bit() {
        // One row, one column, prime sides, and a grid past the FFT's parallel threshold;
        // the scratch reused across calls and planes.
        let filter = asymmetric_filter();
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            for (h, w) in [(1, 9), (9, 1), (13, 17), (131, 137)] {
                let conv = Convolver::new(h, w, &filter, boundary);
                let mut scratch = conv.grid_scratch();
                for seed in [3, 4] {
                    let x = noise(h, w, seed);
                    let expected = conv.adjoint(&conv.apply(&x));
                    let mut out = vec![f32::NAN; h * w];
                    conv.normal_into(&row_major(&x), &mut scratch, &mut out);
                    let same = expected
                        .iter()
                        .zip(&out)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "{boundary:?} {h}×{w} seed {seed}");
                }
            }
        }
    }

    #[test]
    fn adjoint_satisfies_the_inner_product_identity() {
        let filter = asymmetric_filter();
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            let conv = Convolver::new(9, 14, &filter, boundary);
            let x = noise(9, 14, 1);
            let y = noise(9, 14, 2);
            let kx = conv.apply(&x);
            let kty = conv.adjoint(&y);
            let lhs: f64 = kx.iter().zip(&y).map(|(a, b)| f64::from(a * b)).sum();
            let rhs: f64 = x.iter().zip(&kty).map(|(a, b)| f64::from(a * b)).sum();
            assert!(
                (lhs - rhs).abs() < 1e-4 * lhs.abs(),
                "{boundary:?}: {lhs} vs {rhs}"
            );
        }
    }
}

//! Two-dimensional FFTs on row-major arrays, planned once and run in parallel.
//!
//! [`RealFft2`] transforms a real `h × w` image to its half spectrum, stored *transposed*:
//! `spectrum[kx * h + ky]` for `kx in 0..w/2+1`, `ky in 0..h`. Pointwise products of
//! spectra don't care about the layout, and skipping the transpose back saves a pass.
//! [`Fft2`] is the complex transform in the ordinary layout, for PSF computation.
//! Both are unnormalised forward and inverse; callers divide by `h·w` where needed.
//!
//! Past 600 lines as one file: the plans, the stages a filter is made of (the row stage,
//! the column strips, the row bands) and the gathers between them share the transposed
//! layout and change together; a fifth of the file is tests.

use std::any::TypeId;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::{Arc, LazyLock, Mutex, PoisonError};

use rayon::prelude::*;
use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftNum, FftPlanner};

use super::real_rows::EvenRows;
use super::simd::Avx;

/// Below this many elements the work is done on one thread.
const PARALLEL_MIN: usize = 1 << 14;

/// Columns (rows) a filter gathers at once: 16 complex f32 are two cache lines, and a
/// strip of 1080 such rows (138 KB) stays in L2 through its transforms.
const STRIP: usize = 16;

/// `pieces.for_each_init(init, body)` over `elements` values: split across threads when
/// there are at least [`PARALLEL_MIN`], else left whole, so a small transform runs on
/// the calling thread with one `init`.
fn each_piece<P, S>(
    elements: usize,
    pieces: P,
    init: impl Fn() -> S + Send + Sync,
    body: impl Fn(&mut S, P::Item) + Send + Sync,
) where
    P: IndexedParallelIterator,
{
    let whole = if elements >= PARALLEL_MIN {
        1
    } else {
        pieces.len().max(1)
    };
    pieces.with_min_len(whole).for_each_init(init, body);
}

/// Blocked transpose of a `rows × cols` row-major matrix into `out` (`cols × rows`).
pub fn transpose<T: Copy + Send + Sync>(input: &[T], rows: usize, cols: usize, out: &mut [T]) {
    const BLOCK: usize = 32;
    assert_eq!(input.len(), rows * cols);
    assert_eq!(out.len(), rows * cols);
    let body = |(block_col, out_chunk): (usize, &mut [T])| {
        // out rows [block_col*BLOCK, ..) correspond to input columns.
        let c0 = block_col * BLOCK;
        let c_count = out_chunk.len() / rows;
        for r0 in (0..rows).step_by(BLOCK) {
            let r1 = (r0 + BLOCK).min(rows);
            for dc in 0..c_count {
                let c = c0 + dc;
                for r in r0..r1 {
                    out_chunk[dc * rows + r] = input[r * cols + c];
                }
            }
        }
    };
    let blocks = out.par_chunks_mut(BLOCK * rows).enumerate();
    each_piece(rows * cols, blocks, || (), |(), block| body(block));
}

/// Complex 2-D FFT of an `h × w` row-major array, in place.
pub struct Fft2<T: FftNum> {
    h: usize,
    w: usize,
    rows_fwd: Arc<dyn Fft<T>>,
    rows_inv: Arc<dyn Fft<T>>,
    cols_fwd: Arc<dyn Fft<T>>,
    cols_inv: Arc<dyn Fft<T>>,
}

impl<T: FftNum> Fft2<T> {
    pub fn new(h: usize, w: usize) -> Self {
        let mut planner = FftPlanner::new();
        Fft2 {
            h,
            w,
            rows_fwd: planner.plan_fft_forward(w),
            rows_inv: planner.plan_fft_inverse(w),
            cols_fwd: planner.plan_fft_forward(h),
            cols_inv: planner.plan_fft_inverse(h),
        }
    }

    pub fn forward(&self, data: &mut [Complex<T>]) {
        self.run(data, &self.rows_fwd, &self.cols_fwd);
    }

    pub fn inverse(&self, data: &mut [Complex<T>]) {
        self.run(data, &self.rows_inv, &self.cols_inv);
    }

    fn run(&self, data: &mut [Complex<T>], rows: &Arc<dyn Fft<T>>, cols: &Arc<dyn Fft<T>>) {
        let (h, w) = (self.h, self.w);
        assert_eq!(data.len(), h * w);
        batch_fft(data, w, rows);
        let mut t = vec![Complex::new(T::zero(), T::zero()); h * w];
        transpose(data, h, w, &mut t);
        batch_fft(&mut t, h, cols);
        transpose(&t, w, h, data);
    }
}

/// Runs `fft` on every `len`-long chunk of `data`, in parallel for large inputs.
fn batch_fft<T: FftNum>(data: &mut [Complex<T>], len: usize, fft: &Arc<dyn Fft<T>>) {
    let scratch_len = fft.get_inplace_scratch_len();
    let zero = Complex::new(T::zero(), T::zero());
    each_piece(
        data.len(),
        data.par_chunks_mut(len),
        || vec![zero; scratch_len],
        |scratch, row| fft.process_with_scratch(row, scratch),
    );
}

/// Real-to-complex 2-D FFT of an `h × w` image, spectrum in transposed half layout.
/// The row-stage buffer is kept between calls: an ADMM solve transforms the same size
/// twice per iteration, and a fresh 8 MB buffer each time costs its page faults.
pub struct RealFft2<T: FftNum> {
    pub h: usize,
    pub w: usize,
    r2c: Arc<dyn RealToComplex<T>>,
    c2r: Arc<dyn ComplexToReal<T>>,
    cols_fwd: Arc<dyn Fft<T>>,
    cols_inv: Arc<dyn Fft<T>>,
    /// The row transforms with a vectorised split (f32, even widths, AVX), else realfft's.
    even_rows: Option<EvenRows>,
    /// The gathers' vector path, where the CPU has it (found once, at planning).
    avx: Option<Avx>,
    /// Spare `h × (w/2+1)` row-stage buffers, one per concurrent caller at most.
    spare_rows: Mutex<Vec<Vec<Complex<T>>>>,
}

/// Row-stage buffers kept per plan (more concurrent callers allocate): a filter takes
/// two, and the three primaries of one image are solved at once on one plan.
const SPARE_ROWS: usize = 8;
/// Plans kept by [`RealFft2::planned`]; past this many sizes the cache starts afresh.
const PLANNED_SIZES: usize = 16;

type PlanCache = Mutex<HashMap<(usize, usize), Arc<RealFft2<f32>>>>;
static PLANS: LazyLock<PlanCache> = LazyLock::new(Mutex::default);

impl RealFft2<f32> {
    /// The f32 plan for `h × w`, planned once per process and shared by every caller
    /// (convolvers, solvers, the simulated retina).
    pub fn planned(h: usize, w: usize) -> Arc<RealFft2<f32>> {
        let mut plans = PLANS.lock().unwrap_or_else(PoisonError::into_inner);
        if plans.len() >= PLANNED_SIZES && !plans.contains_key(&(h, w)) {
            plans.clear();
        }
        plans
            .entry((h, w))
            .or_insert_with(|| Arc::new(RealFft2::new(h, w)))
            .clone()
    }
}

impl<T: FftNum> RealFft2<T> {
    pub fn new(h: usize, w: usize) -> Self {
        let avx = Avx::detect();
        let mut real = RealFftPlanner::<T>::new();
        let mut complex = FftPlanner::<T>::new();
        RealFft2 {
            h,
            w,
            r2c: real.plan_fft_forward(w),
            c2r: real.plan_fft_inverse(w),
            cols_fwd: complex.plan_fft_forward(h),
            cols_inv: complex.plan_fft_inverse(h),
            even_rows: EvenRows::new::<T>(w, avx),
            avx,
            spare_rows: Mutex::default(),
        }
    }

    /// A row-stage buffer; every element is overwritten before it is read.
    fn take_rows(&self) -> Vec<Complex<T>> {
        let spare = self
            .spare_rows
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop();
        spare.unwrap_or_else(|| vec![Complex::new(T::zero(), T::zero()); self.h * self.half_w()])
    }

    fn give_rows(&self, rows: Vec<Complex<T>>) {
        let mut spare = self
            .spare_rows
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if spare.len() < SPARE_ROWS {
            spare.push(rows);
        }
    }

    /// Number of complex values in a spectrum.
    pub fn spectrum_len(&self) -> usize {
        (self.w / 2 + 1) * self.h
    }

    /// Half width of the spectrum (`w/2 + 1`).
    pub fn half_w(&self) -> usize {
        self.w / 2 + 1
    }

    /// Forward transform of `image` (`h × w`) into `spectrum` (transposed half layout).
    pub fn forward(&self, image: &[T], spectrum: &mut [Complex<T>]) {
        assert_eq!(spectrum.len(), self.spectrum_len());
        let mut rows = self.take_rows();
        self.rows_forward(image, &mut rows);
        self.columns_forward(&rows, spectrum);
        self.give_rows(rows);
    }

    /// The column stage of [`RealFft2::forward`]: from the row stage's output `rows`
    /// (`h` rows of `w/2+1`, e.g. made by [`RealFft2::forward_row`] for only the rows
    /// that are not zero), the spectrum in the transposed half layout.
    pub fn columns_forward(&self, rows: &[Complex<T>], spectrum: &mut [Complex<T>]) {
        assert_eq!(spectrum.len(), self.spectrum_len());
        transpose(rows, self.h, self.half_w(), spectrum);
        batch_fft(spectrum, self.h, &self.cols_fwd);
    }

    /// Inverse transform (unnormalised: the result is `h·w` times the image).
    /// `spectrum` is used as scratch and left modified.
    pub fn inverse(&self, spectrum: &mut [Complex<T>], image: &mut [T]) {
        assert_eq!(spectrum.len(), self.spectrum_len());
        batch_fft(spectrum, self.h, &self.cols_inv);
        let mut rows = self.take_rows();
        transpose(spectrum, self.half_w(), self.h, &mut rows);
        self.rows_inverse(&mut rows, image);
        self.give_rows(rows);
    }

    /// `output = inverse(f(forward(input)))` (unnormalised, like [`RealFft2::inverse`]),
    /// where `f(kx, column)` changes spectrum column `kx` (its `h` frequencies `ky`, the
    /// transposed layout's `spectrum[kx * h ..][..h]`) in place. The spectrum is never
    /// transposed as a whole: the forward row stage, [`RealFft2::columns`] and
    /// [`RealFft2::inverse_rows`] band by band. One pass over the spectrum each way
    /// instead of five, for filters, solves and anything else diagonal in it.
    pub fn filter<F>(&self, input: &[T], output: &mut [T], f: F)
    where
        F: Fn(usize, &mut [Complex<T>]) + Sync,
    {
        let (h, w) = (self.h, self.w);
        assert_eq!(output.len(), h * w);
        let mut rows = self.take_rows();
        let mut columns = self.take_rows();
        self.rows_forward(input, &mut rows);
        self.columns(&rows, &mut columns, f);
        self.give_rows(rows);
        let columns_in = &columns[..];
        let band = |scratch: &mut RowScratch<T>, (b, out): (usize, &mut [T])| {
            self.inverse_rows(columns_in, b * STRIP, out, scratch);
        };
        let bands = output.par_chunks_mut(STRIP * w).enumerate();
        each_piece(h * w, bands, || self.row_scratch(), band);
        self.give_rows(columns);
    }

    /// The middle of [`RealFft2::filter`]: from the forward row stage's output `rows`
    /// (`h` rows of `w/2+1`), each spectrum column transformed, changed by `f`
    /// and transformed back into `columns` (transposed layout), a strip of `STRIP`
    /// columns at a time gathered from `rows` while its rows are in cache.
    pub fn columns<F>(&self, rows: &[Complex<T>], columns: &mut [Complex<T>], f: F)
    where
        F: Fn(usize, &mut [Complex<T>]) + Sync,
    {
        let (h, hw) = (self.h, self.half_w());
        assert_eq!(rows.len(), self.spectrum_len());
        assert_eq!(columns.len(), self.spectrum_len());
        let scratch_len = self
            .cols_fwd
            .get_inplace_scratch_len()
            .max(self.cols_inv.get_inplace_scratch_len());
        let zero = Complex::new(T::zero(), T::zero());
        let strip = |scratch: &mut Vec<Complex<T>>, (s, out): (usize, &mut [Complex<T>])| {
            let (c0, count) = (s * STRIP, out.len() / h);
            gather_transposed(self.avx, rows, (hw, c0, count), out, h);
            for (dc, column) in out.chunks_mut(h).enumerate() {
                self.cols_fwd.process_with_scratch(column, scratch);
                f(c0 + dc, column);
                self.cols_inv.process_with_scratch(column, scratch);
            }
        };
        let strips = columns.par_chunks_mut(STRIP * h).enumerate();
        each_piece(hw * h, strips, || vec![zero; scratch_len], strip);
    }

    /// Scratch for [`RealFft2::inverse_rows`] and [`RealFft2::forward_row`], one per thread.
    pub fn row_scratch(&self) -> RowScratch<T> {
        let own = self.even_rows.as_ref().map_or(0, EvenRows::scratch_len);
        let len = own
            .max(self.c2r.get_scratch_len())
            .max(self.r2c.get_scratch_len());
        RowScratch {
            gathered: Vec::new(),
            transform: vec![Complex::new(T::zero(), T::zero()); len],
        }
    }

    /// The end of [`RealFft2::filter`] for image rows `first..first + out.len() / w`:
    /// their half spectra gathered from `columns` (the output of [`RealFft2::columns`])
    /// and transformed back to real rows in `out`.
    pub fn inverse_rows(
        &self,
        columns: &[Complex<T>],
        first: usize,
        out: &mut [T],
        scratch: &mut RowScratch<T>,
    ) {
        let (h, w, hw) = (self.h, self.w, self.half_w());
        let count = out.len() / w;
        assert!(out.len() == count * w && first + count <= h);
        assert_eq!(columns.len(), self.spectrum_len());
        let RowScratch {
            gathered,
            transform,
        } = scratch;
        gathered.resize(count * hw, Complex::new(T::zero(), T::zero()));
        gather_transposed(self.avx, columns, (h, first, count), gathered, hw);
        for (src, dst) in gathered.chunks_mut(hw).zip(out.chunks_mut(w)) {
            self.inverse_row(src, dst, transform);
        }
    }

    /// One row of the forward row stage: `row`'s half spectrum into `out` (`w/2+1`
    /// values); `row` is used as scratch.
    pub fn forward_row(&self, row: &mut [T], out: &mut [Complex<T>], scratch: &mut RowScratch<T>) {
        let scratch = &mut scratch.transform;
        if let Some((rows, row, out, scratch)) = self.even_rows_f32(row, out, scratch) {
            return rows.forward(row, out, scratch);
        }
        self.r2c
            .process_with_scratch(row, out, scratch)
            .expect("lengths are planned");
    }

    /// The row stage of the forward transform: each image row's half spectrum.
    pub fn rows_forward(&self, image: &[T], rows: &mut [Complex<T>]) {
        let (w, hw) = (self.w, self.half_w());
        assert_eq!(image.len(), self.h * w);
        each_piece(
            image.len(),
            image.par_chunks(w).zip(rows.par_chunks_mut(hw)),
            || (vec![T::zero(); w], self.row_scratch()),
            |(input, scratch), (src, dst)| {
                input.copy_from_slice(src);
                self.forward_row(input, dst, scratch);
            },
        );
    }

    /// The row stage of the inverse transform; `rows` is used as scratch.
    fn rows_inverse(&self, rows: &mut [Complex<T>], image: &mut [T]) {
        let (w, hw) = (self.w, self.half_w());
        assert_eq!(image.len(), self.h * w);
        each_piece(
            image.len(),
            rows.par_chunks_mut(hw).zip(image.par_chunks_mut(w)),
            || self.row_scratch(),
            |scratch, (src, dst)| self.inverse_row(src, dst, &mut scratch.transform),
        );
    }

    /// One row's inverse real transform; `src` is used as scratch.
    fn inverse_row(&self, src: &mut [Complex<T>], dst: &mut [T], scratch: &mut [Complex<T>]) {
        // The DC term (and Nyquist for even widths) of a real row's spectrum is real;
        // rounding leaves tiny imaginary parts that realfft rejects.
        src[0].im = T::zero();
        if self.w.is_multiple_of(2) {
            src[self.half_w() - 1].im = T::zero();
        }
        if let Some((rows, src, dst, scratch)) = self.even_rows_f32(src, dst, scratch) {
            return rows.inverse(src, dst, scratch);
        }
        self.c2r
            .process_with_scratch(src, dst, scratch)
            .expect("lengths are planned");
    }

    /// The vectorised row transforms with a row's input, output and scratch as f32, where
    /// this plan has them (an f32 plan of even width on a CPU with AVX).
    fn even_rows_f32<'a, A: 'static, B: 'static, F: 'static, G: 'static>(
        &'a self,
        input: &'a mut [A],
        output: &'a mut [B],
        scratch: &'a mut [Complex<T>],
    ) -> Option<EvenRowsF32<'a, F, G>> {
        let rows = self.even_rows.as_ref()?;
        Some((
            rows,
            downcast(input)?,
            downcast(output)?,
            downcast(scratch)?,
        ))
    }
}

/// The vectorised row transforms with a row's input, output and scratch as f32.
type EvenRowsF32<'a, F, G> = (
    &'a EvenRows,
    &'a mut [F],
    &'a mut [G],
    &'a mut [Complex<f32>],
);

/// `values` as a slice of `F`, where `A` is `F` (a generic plan's f32 paths: [`EvenRows`]
/// exists only for f32 plans).
fn downcast<A: 'static, F: 'static>(values: &mut [A]) -> Option<&mut [F]> {
    // SAFETY: A and F are one type (same layout); the borrow is carried over.
    (TypeId::of::<A>() == TypeId::of::<F>())
        .then(|| unsafe { &mut *(values as *mut [A] as *mut [F]) })
}

/// [`downcast`], to read.
fn downcast_ref<A: 'static, F: 'static>(values: &[A]) -> Option<&[F]> {
    // SAFETY: A and F are one type (same layout); the borrow is carried over.
    (TypeId::of::<A>() == TypeId::of::<F>())
        .then(|| unsafe { &*(values as *const [A] as *const [F]) })
}

/// Per-thread buffers of the row stages run one row or band at a time.
pub struct RowScratch<T: FftNum> {
    gathered: Vec<Complex<T>>,
    transform: Vec<Complex<T>>,
}

/// The gathers of [`RealFft2::filter`]: `count` values from `offset` in each of the `n`
/// rows of `src` (row length `stride`), row `i`'s `j`-th value to `dst[j * n + i]`: a
/// block of columns gathered as rows of `n`. Complex f32 values go four by four through
/// AVX registers given the proof that the CPU has them; the scalar loop's stores, one
/// value to each of `count` rows, were a sixth of an ADMM solve's time.
fn gather_transposed<T: FftNum>(
    avx: Option<Avx>,
    src: &[Complex<T>],
    (stride, offset, count): (usize, usize, usize),
    dst: &mut [Complex<T>],
    n: usize,
) {
    if n == 0 || count == 0 {
        return;
    }
    assert!(offset + count <= stride && (n - 1) * stride + offset + count <= src.len());
    assert!(count * n <= dst.len());
    let mut first_left = 0;
    #[cfg(target_arch = "x86_64")]
    if let (Some(_), Some(src), Some(dst)) = (avx, downcast_ref(src), downcast(dst)) {
        // SAFETY: the token proves the CPU has AVX, and the bounds were asserted above.
        first_left = unsafe { gather_transposed_avx(src, (stride, offset, count), dst, n) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = avx;
    gather_transposed_scalar(src, (stride, offset, count), dst, n, first_left..n);
}

/// [`gather_transposed`] one value at a time, for source rows `rows`.
fn gather_transposed_scalar<T: Copy>(
    src: &[T],
    (stride, offset, count): (usize, usize, usize),
    dst: &mut [T],
    n: usize,
    rows: Range<usize>,
) {
    for i in rows {
        prefetch_lines(src, (i + AHEAD) * stride + offset, count);
        let from = &src[i * stride + offset..][..count];
        for (j, v) in from.iter().enumerate() {
            dst[j * n + i] = *v;
        }
    }
}

/// [`gather_transposed`] for complex f32, four source rows at a time while four are
/// left: 4 × 4 blocks loaded as four rows of four, transposed in registers, stored as four
/// runs of four. Returns the first source row left to do.
///
/// # Safety
/// The CPU has AVX, and the bounds [`gather_transposed`] asserts hold.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn gather_transposed_avx(
    src: &[Complex<f32>],
    (stride, offset, count): (usize, usize, usize),
    dst: &mut [Complex<f32>],
    n: usize,
) -> usize {
    use std::arch::x86_64::{
        _mm256_loadu_pd, _mm256_permute2f128_pd, _mm256_storeu_pd, _mm256_unpackhi_pd,
        _mm256_unpacklo_pd,
    };
    // Values moved as bits, one complex f32 as one f64 lane (unaligned loads and stores,
    // no arithmetic).
    let (from, to) = (src.as_ptr().cast::<f64>(), dst.as_mut_ptr().cast::<f64>());
    let mut i = 0;
    while i + 4 <= n {
        for k in 0..4 {
            prefetch_lines(src, (i + k + AHEAD) * stride + offset, count);
        }
        let row = |k: usize| (i + k) * stride + offset;
        let mut j = 0;
        while j + 4 <= count {
            // SAFETY: rows i..i + 4 < n and values j..j + 4 ≤ count are within the
            // asserted bounds of `src`, and their destinations within those of `dst`.
            unsafe {
                let (a, b, c, d) = (
                    _mm256_loadu_pd(from.add(row(0) + j)),
                    _mm256_loadu_pd(from.add(row(1) + j)),
                    _mm256_loadu_pd(from.add(row(2) + j)),
                    _mm256_loadu_pd(from.add(row(3) + j)),
                );
                // [a0 b0 a2 b2], [a1 b1 a3 b3], [c0 d0 c2 d2], [c1 d1 c3 d3].
                let (ab_even, ab_odd) = (_mm256_unpacklo_pd(a, b), _mm256_unpackhi_pd(a, b));
                let (cd_even, cd_odd) = (_mm256_unpacklo_pd(c, d), _mm256_unpackhi_pd(c, d));
                let out = |jj: usize| to.add((j + jj) * n + i);
                _mm256_storeu_pd(out(0), _mm256_permute2f128_pd::<0x20>(ab_even, cd_even));
                _mm256_storeu_pd(out(1), _mm256_permute2f128_pd::<0x20>(ab_odd, cd_odd));
                _mm256_storeu_pd(out(2), _mm256_permute2f128_pd::<0x31>(ab_even, cd_even));
                _mm256_storeu_pd(out(3), _mm256_permute2f128_pd::<0x31>(ab_odd, cd_odd));
            }
            j += 4;
        }
        for jj in j..count {
            for k in 0..4 {
                dst[jj * n + i + k] = src[row(k) + jj];
            }
        }
        i += 4;
    }
    i
}

/// Rows (columns) the gathers of [`RealFft2::filter`] prefetch ahead.
const AHEAD: usize = 8;

/// Asks the cache for the lines holding `data[at..at + count]` (those in bounds): the
/// gathers read a few lines a page apart, which hardware prefetchers do not follow.
#[inline(always)]
fn prefetch_lines<T>(data: &[T], at: usize, count: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let end = (at + count).min(data.len());
        let line = (64 / std::mem::size_of::<T>().max(1)).max(1);
        // The first element of each line-sized step and the last one (the run need not
        // start on a line).
        for i in (at..end).step_by(line).chain((at < end).then_some(end - 1)) {
            // SAFETY: a prefetch is a hint: it never faults and reads nothing into the program.
            unsafe { _mm_prefetch::<_MM_HINT_T0>((&raw const data[i]).cast()) };
        }
    }
}

/// Smallest n' ≥ n whose only prime factors are 2, 3 and 5 (fast FFT sizes).
pub fn fast_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut r = m;
        for p in [2, 3, 5] {
            while r.is_multiple_of(p) {
                r /= p;
            }
        }
        if r == 1 {
            return m;
        }
        m += 1;
    }
}

/// Naive 2-D DFT, the reference the fast paths are tested against.
#[cfg(test)]
fn naive_dft2(data: &[Complex<f64>], h: usize, w: usize, inverse: bool) -> Vec<Complex<f64>> {
    let sign = if inverse { 1.0 } else { -1.0 };
    let mut out = vec![Complex::new(0.0, 0.0); h * w];
    for ky in 0..h {
        for kx in 0..w {
            let mut acc = Complex::new(0.0, 0.0);
            for y in 0..h {
                for x in 0..w {
                    let phase = sign
                        * 2.0
                        * std::f64::consts::PI
                        * ((ky * y) as f64 / h as f64 + (kx * x) as f64 / w as f64);
                    acc += data[y * w + x] * Complex::new(phase.cos(), phase.sin());
                }
            }
            out[ky * w + kx] = acc;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64) / ((1u64 << 53) as f64) - 0.5
            })
            .collect()
    }

    #[test]
    fn complex_fft_matches_naive_dft_on_odd_and_prime_sizes() {
        for (h, w) in [(1, 7), (5, 7), (13, 11), (8, 12), (3, 1)] {
            let re = pseudo_random(h * w, 1);
            let im = pseudo_random(h * w, 2);
            let data: Vec<Complex<f64>> = re
                .iter()
                .zip(&im)
                .map(|(&r, &i)| Complex::new(r, i))
                .collect();
            let expected = naive_dft2(&data, h, w, false);
            let mut fast = data.clone();
            Fft2::new(h, w).forward(&mut fast);
            for (a, b) in fast.iter().zip(&expected) {
                assert!((a - b).norm() < 1e-10, "{h}x{w}");
            }
            Fft2::new(h, w).inverse(&mut fast);
            for (a, b) in fast.iter().zip(&data) {
                assert!((a / (h * w) as f64 - b).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn real_fft_matches_naive_dft_and_round_trips() {
        for (h, w) in [(1, 65), (7, 9), (11, 13), (6, 10), (200, 130)] {
            let image = pseudo_random(h * w, 3);
            let plan = RealFft2::<f64>::new(h, w);
            let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
            plan.forward(&image, &mut spectrum);
            if h * w < 2000 {
                let data: Vec<Complex<f64>> = image.iter().map(|&v| Complex::new(v, 0.0)).collect();
                let expected = naive_dft2(&data, h, w, false);
                for kx in 0..plan.half_w() {
                    for ky in 0..h {
                        let a = spectrum[kx * h + ky];
                        let b = expected[ky * w + kx];
                        assert!((a - b).norm() < 1e-10, "{h}x{w} at {ky},{kx}");
                    }
                }
            }
            let mut back = vec![0.0; h * w];
            plan.inverse(&mut spectrum, &mut back);
            for (a, b) in back.iter().zip(&image) {
                assert!((a / (h * w) as f64 - b).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn planned_plans_are_shared_and_reused_buffers_change_nothing() {
        let (h, w) = (36, 50);
        let plan = RealFft2::planned(h, w);
        assert!(Arc::ptr_eq(&plan, &RealFft2::planned(h, w)));
        let image: Vec<f32> = pseudo_random(h * w, 4).iter().map(|v| *v as f32).collect();
        let other: Vec<f32> = pseudo_random(h * w, 5).iter().map(|v| *v as f32).collect();
        let transform = |input: &[f32]| {
            let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
            plan.forward(input, &mut spectrum);
            let mut back = vec![0.0f32; h * w];
            plan.inverse(&mut spectrum.clone(), &mut back);
            (spectrum, back)
        };
        let first = transform(&image);
        // The second call runs on the buffers the first left behind (holding `other`'s).
        transform(&other);
        assert_eq!(transform(&image), first);
        for (a, b) in first.1.iter().zip(&image) {
            assert!((a / (h * w) as f32 - b).abs() < 1e-5);
        }
    }

    #[test]
    fn filter_is_forward_then_the_column_change_then_inverse() {
        // Odd, prime, one column or row, and (150 × 126) large enough to run in parallel,
        // with partial bands and strips.
        for (h, w) in [(7, 9), (13, 1), (1, 16), (131, 127), (150, 250), (33, 2)] {
            let plan = RealFft2::<f64>::new(h, w);
            let image = pseudo_random(h * w, 6);
            let change = |kx: usize, column: &mut [Complex<f64>]| {
                for (ky, v) in column.iter_mut().enumerate() {
                    *v *= Complex::new(1.0 / (1.0 + (kx + ky) as f64), 0.25 * ky as f64);
                }
            };
            let mut spectrum = vec![Complex::new(0.0, 0.0); plan.spectrum_len()];
            plan.forward(&image, &mut spectrum);
            spectrum
                .chunks_mut(h)
                .enumerate()
                .for_each(|(kx, column)| change(kx, column));
            let mut expected = vec![0.0; h * w];
            plan.inverse(&mut spectrum, &mut expected);
            let mut filtered = vec![0.0; h * w];
            plan.filter(&image, &mut filtered, change);
            for (a, b) in filtered.iter().zip(&expected) {
                assert!(
                    (a - b).abs() < 1e-9 * (h * w) as f64,
                    "{h}x{w}: {a} against {b}"
                );
            }
        }
    }

    /// The four-by-four register path against the scalar loop, on sizes that are and are
    /// not multiples of four, a block at the end of its rows, and one row or value.
    #[test]
    fn the_gathers_wide_path_moves_what_the_scalar_loop_moves() {
        for (n, stride, offset, count) in [
            (1080, 961, 16, 16),
            (961, 1080, 1072, 8),
            (17, 9, 3, 6),
            (5, 7, 0, 7),
            (3, 5, 4, 1),
            (1, 4, 1, 3),
            (13, 21, 2, 17),
        ] {
            let values = pseudo_random(n * stride * 2, 9);
            let src: Vec<Complex<f32>> = values
                .chunks(2)
                .map(|p| Complex::new(p[0] as f32, p[1] as f32))
                .collect();
            let mut wide = vec![Complex::new(f32::NAN, 0.0); count * n];
            let mut scalar = wide.clone();
            let mut unproven = wide.clone();
            gather_transposed(Avx::detect(), &src, (stride, offset, count), &mut wide, n);
            gather_transposed(None, &src, (stride, offset, count), &mut unproven, n);
            gather_transposed_scalar(&src, (stride, offset, count), &mut scalar, n, 0..n);
            assert!(
                wide == scalar && unproven == scalar,
                "{n} rows of {stride}, {count} from {offset}"
            );
            assert_eq!(
                scalar[(count - 1) * n + n - 1],
                src[(n - 1) * stride + offset + count - 1]
            );
        }
    }

    #[test]
    fn fast_sizes() {
        assert_eq!(fast_size(1), 1);
        assert_eq!(fast_size(7), 8);
        assert_eq!(fast_size(1080), 1080);
        assert_eq!(fast_size(1081), 1125);
        assert_eq!(fast_size(1921), 1944);
    }
}

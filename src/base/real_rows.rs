//! Real FFTs of single even-length f32 rows on CPUs with AVX, for [`super::fft::RealFft2`].
//! Like realfft, a row of `w = 2m` reals is read as `m` complex values, transformed by
//! rustfft at length `m`, and split into the half spectrum (the inverse runs the other
//! way). realfft's split loop is scalar, and its two loops were a seventh of an ADMM
//! solve; here the split runs four pairs at a time in AVX registers.
//!
//! The split, both ways, for each pair `a = X[k]`, `b = X[m − k]` (`0 < k < m − k`):
//! with `B = s·(Re(a + b), Im(a − b))`, `u = (Re(a − b), Im(a + b))` and a twiddle `τ`,
//! `X[k] ← B + u·τ` and `X[m − k] ← conj(B − u·τ)`. Forward: `s = ½`,
//! `τ = −i·½·e^(−2πik/w)`; inverse: `s = 1`, `τ = i·e^(2πik/w)` (realfft's factors,
//! folded into one formula).

use std::any::TypeId;
use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::simd::Avx;

/// The row transforms of one even width.
pub(super) struct EvenRows {
    /// Half the width: the length of the complex transforms.
    m: usize,
    forward: Arc<dyn Fft<f32>>,
    inverse: Arc<dyn Fft<f32>>,
    forward_twiddles: Vec<Complex<f32>>,
    inverse_twiddles: Vec<Complex<f32>>,
    /// What makes the vector split sound, found when the plan was made.
    avx: Avx,
}

impl EvenRows {
    /// The transforms for rows of `w` values of type `T`: only for f32, even `w ≥ 4`,
    /// and a CPU with AVX (else realfft's own).
    pub(super) fn new<T: 'static>(w: usize, avx: Option<Avx>) -> Option<EvenRows> {
        let avx = avx?;
        if TypeId::of::<T>() != TypeId::of::<f32>() || !w.is_multiple_of(2) || w < 4 {
            return None;
        }
        let m = w / 2;
        let mut planner = FftPlanner::<f32>::new();
        // Pairs k = 1..=(m − 1)/2; the twiddles in f64, rounded once.
        let twiddles = |sign: f64, scale: f64| -> Vec<Complex<f32>> {
            (1..=(m - 1) / 2)
                .map(|k| {
                    let angle = sign * 2.0 * std::f64::consts::PI * k as f64 / w as f64;
                    let t = Complex::new(angle.cos(), angle.sin()) * scale;
                    // Forward −i·t, inverse i·t: (re, im) → (−sign·im, sign·re).
                    let turned = Complex::new(-sign * t.im, sign * t.re);
                    Complex::new(turned.re as f32, turned.im as f32)
                })
                .collect()
        };
        Some(EvenRows {
            m,
            forward: planner.plan_fft_forward(m),
            inverse: planner.plan_fft_inverse(m),
            forward_twiddles: twiddles(-1.0, 0.5),
            inverse_twiddles: twiddles(1.0, 1.0),
            avx,
        })
    }

    /// Complex values of scratch [`EvenRows::forward`] and [`EvenRows::inverse`] need.
    pub(super) fn scratch_len(&self) -> usize {
        self.forward
            .get_outofplace_scratch_len()
            .max(self.inverse.get_outofplace_scratch_len())
    }

    /// `row`'s half spectrum into `out` (`m + 1` values); `row` is used as scratch.
    pub(super) fn forward(
        &self,
        row: &mut [f32],
        out: &mut [Complex<f32>],
        scratch: &mut [Complex<f32>],
    ) {
        let m = self.m;
        assert!(row.len() == 2 * m && out.len() == m + 1);
        self.forward
            .process_outofplace_with_scratch(as_complex(row), &mut out[..m], scratch);
        let z0 = out[0];
        out[0] = Complex::new(z0.re + z0.im, 0.0);
        out[m] = Complex::new(z0.re - z0.im, 0.0);
        split(self.avx, out, m, &self.forward_twiddles, 0.5);
        if m.is_multiple_of(2) {
            out[m / 2] = out[m / 2].conj();
        }
    }

    /// The real row (unnormalised: `w` times the row) of the half spectrum `spectrum`
    /// (`m + 1` values, the first and last taken as real), used as scratch.
    pub(super) fn inverse(
        &self,
        spectrum: &mut [Complex<f32>],
        row: &mut [f32],
        scratch: &mut [Complex<f32>],
    ) {
        let m = self.m;
        assert!(row.len() == 2 * m && spectrum.len() == m + 1);
        let (first, last) = (spectrum[0].re, spectrum[m].re);
        spectrum[0] = Complex::new(first + last, first - last);
        split(self.avx, spectrum, m, &self.inverse_twiddles, 1.0);
        if m.is_multiple_of(2) {
            spectrum[m / 2] = (spectrum[m / 2] * 2.0).conj();
        }
        self.inverse
            .process_outofplace_with_scratch(&mut spectrum[..m], as_complex(row), scratch);
    }
}

/// A row of `2m` reals as `m` complex values (re, im interleaved).
fn as_complex(row: &mut [f32]) -> &mut [Complex<f32>] {
    // SAFETY: `Complex<f32>` is `#[repr(C)]` with fields `re, im`: two f32 with the
    // alignment of one, so `2m` f32 are exactly `m` of them; the borrow is carried over.
    unsafe { std::slice::from_raw_parts_mut(row.as_mut_ptr().cast(), row.len() / 2) }
}

/// The split for pairs `k = 1..=twiddles.len()` of `data` (see the module header).
/// `_avx` is the proof that makes the vector loop sound: only a plan holding one calls this.
fn split(_avx: Avx, data: &mut [Complex<f32>], m: usize, twiddles: &[Complex<f32>], scale: f32) {
    assert!(2 * twiddles.len() < m && data.len() >= m);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the token proves the CPU has AVX; the pointers cover `data[..m]` and
    // `twiddles`, asserted above, and the loop stays within them.
    let k = unsafe { split_avx(data.as_mut_ptr(), m, twiddles, scale) };
    #[cfg(not(target_arch = "x86_64"))]
    let k = 1;
    for k in k..=twiddles.len() {
        let (a, b) = (data[k], data[m - k]);
        let (sum, diff) = (a + b, a - b);
        let base = Complex::new(sum.re, diff.im) * scale;
        let turned = Complex::new(diff.re, sum.im) * twiddles[k - 1];
        data[k] = base + turned;
        data[m - k] = (base - turned).conj();
    }
}

/// [`split`] four pairs at a time while four fit; returns the first pair left.
///
/// # Safety
/// The CPU has AVX, `data` points to at least `m` values, and `2·twiddles.len() < m`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn split_avx(
    data: *mut Complex<f32>,
    m: usize,
    twiddles: &[Complex<f32>],
    scale: f32,
) -> usize {
    use std::arch::x86_64::{
        _mm256_add_ps, _mm256_addsub_ps, _mm256_blend_ps, _mm256_loadu_ps, _mm256_movehdup_ps,
        _mm256_moveldup_ps, _mm256_mul_ps, _mm256_permute_ps, _mm256_permute2f128_ps,
        _mm256_set1_ps, _mm256_setr_ps, _mm256_storeu_ps, _mm256_sub_ps, _mm256_xor_ps,
    };
    // Four complex values in the opposite order: the halves swapped, then the pairs.
    macro_rules! reversed {
        ($v:expr) => {{
            let v = $v;
            _mm256_permute_ps::<0x4E>(_mm256_permute2f128_ps::<0x01>(v, v))
        }};
    }
    let scale = _mm256_set1_ps(scale);
    let conj = _mm256_setr_ps(0.0, -0.0, 0.0, -0.0, 0.0, -0.0, 0.0, -0.0);
    let data = data.cast::<f32>();
    let mut k = 1;
    while k + 3 <= twiddles.len() {
        // SAFETY: k + 3 ≤ len < m/2, so X[k..k + 4] and X[m − k − 3..m − k + 1] are within
        // `data[..m]` and apart; twiddles[k − 1..k + 3] exist.
        unsafe {
            let a = _mm256_loadu_ps(data.add(2 * k));
            let b = reversed!(_mm256_loadu_ps(data.add(2 * (m - k - 3))));
            let t = _mm256_loadu_ps(twiddles.as_ptr().add(k - 1).cast());
            let (sum, diff) = (_mm256_add_ps(a, b), _mm256_sub_ps(a, b));
            // Odd lanes (imaginary parts) from the second operand.
            let base = _mm256_mul_ps(scale, _mm256_blend_ps::<0xAA>(sum, diff));
            let u = _mm256_blend_ps::<0xAA>(diff, sum);
            // u·t: (u.re·t.re − u.im·t.im, u.re·t.im + u.im·t.re).
            let t_swapped = _mm256_permute_ps::<0xB1>(t);
            let turned = _mm256_addsub_ps(
                _mm256_mul_ps(_mm256_moveldup_ps(u), t),
                _mm256_mul_ps(_mm256_movehdup_ps(u), t_swapped),
            );
            _mm256_storeu_ps(data.add(2 * k), _mm256_add_ps(base, turned));
            let second = _mm256_xor_ps(_mm256_sub_ps(base, turned), conj);
            _mm256_storeu_ps(data.add(2 * (m - k - 3)), reversed!(second));
        }
        k += 4;
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use realfft::RealFftPlanner;

    /// Against realfft both ways, on widths whose half is even and odd, with pairs that
    /// fill the four-wide loop and pairs left to the scalar one.
    #[test]
    fn the_rows_match_realfft() {
        assert!(
            EvenRows::new::<f32>(8, None).is_none(),
            "no proof of AVX, no vector path"
        );
        let Some(avx) = Avx::detect() else {
            // No AVX: the even-row path cannot be chosen (RealFft2 uses realfft itself);
            // the run says that this test checked nothing else.
            eprintln!("SKIPPED the_rows_match_realfft: no AVX on this CPU");
            return;
        };
        let avx = Some(avx);
        assert!(EvenRows::new::<f64>(8, avx).is_none() && EvenRows::new::<f32>(9, avx).is_none());
        for w in [4, 6, 10, 16, 18, 30, 64, 126, 1920] {
            let rows = EvenRows::new::<f32>(w, avx).expect("even width, AVX");
            let mut planner = RealFftPlanner::<f32>::new();
            let (r2c, c2r) = (planner.plan_fft_forward(w), planner.plan_fft_inverse(w));
            let signal: Vec<f32> = (0..w)
                .map(|i| ((i * i + 3 * i) as f32 * 0.37).sin())
                .collect();
            let mut scratch = vec![Complex::new(0.0, 0.0); rows.scratch_len() + 64];
            let mut ours = vec![Complex::new(0.0, 0.0); w / 2 + 1];
            let mut theirs = ours.clone();
            rows.forward(&mut signal.clone(), &mut ours, &mut scratch);
            r2c.process(&mut signal.clone(), &mut theirs)
                .expect("planned");
            let off = ours
                .iter()
                .zip(&theirs)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f32::max);
            assert!(off < 2e-6 * w as f32, "forward, width {w}: off by {off}");
            let mut back = vec![0.0f32; w];
            let mut expected = vec![0.0f32; w];
            rows.inverse(&mut theirs.clone(), &mut back, &mut scratch);
            c2r.process(&mut theirs, &mut expected).expect("planned");
            let off = back
                .iter()
                .zip(&expected)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(off < 2e-6 * w as f32, "inverse, width {w}: off by {off}");
            for (a, b) in back.iter().zip(&signal) {
                assert!((a / w as f32 - b).abs() < 1e-5, "round trip, width {w}");
            }
        }
    }
}

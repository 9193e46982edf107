//! Wave-optics point-spread functions of a defocused eye, integrated over display pixels.
//!
//! Per wavelength: a circular pupil with an anti-aliased edge and the defocus phase
//! `2π/λ · d·r²/2`, FFT, `|·|²` — the intensity PSF sampled at a fine angular pitch
//! `p_f ≤ λ/(2A)` (the intensity PSF is band-limited to `A/λ`, so this pitch loses nothing).
//! The display pixel is a box: the PSF's transfer function is multiplied by the box's
//! sinc and the result sampled at the display pitch, which integrates over the pixel
//! exactly rather than by a midpoint rule. The field is made large enough for the
//! geometric blur disk plus diffraction tails (which is also the condition that the
//! defocus phase changes by less than π per pupil sample). Kernels sum to 1.
//!
//! Past 600 lines with its tests: the pupil field, the pixel integration, the field sizing
//! that refuses what cannot be sampled and the spectral sum are one computation, and its
//! analytic checks (Airy zero, axial Strehl, geometric limit, brute-force box) belong beside it.

use std::collections::HashMap;

use rustfft::num_complex::Complex;

use super::error::{OpticsError, RAD_PER_ARCMIN, positive, within};
use super::kernel::Kernel;
use super::lca::lca_d;
use crate::base::fft::{Fft2, fast_size};

/// Largest FFT side the PSF code will use before refusing: 8 mm at 20 D needs 6400 at
/// 550 nm and 9000 at 380 nm (a complex f64 field and its transpose, 2.6 GB at 9000).
const MAX_FIELD: usize = 9216;
/// Largest kernel side (odd) a request may ask for.
pub const MAX_KERNEL_SIZE: usize = 4095;
/// The pupils a PSF is computed for (the eye's range, with margin).
pub const MIN_PUPIL_MM: f64 = 0.1;
pub const MAX_PUPIL_MM: f64 = 12.0;
/// Display pixel pitches (as the rig file allows).
pub const MIN_PITCH_ARCMIN: f64 = 0.05;
pub const MAX_PITCH_ARCMIN: f64 = 60.0;
/// Defocus beyond this is no accommodation stimulus.
pub const MAX_DEFOCUS_D: f64 = 50.0;

/// The spectrum of a display primary: wavelengths with relative weights.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Spectrum {
    /// (wavelength_nm, weight), weights summing to 1.
    samples: Vec<(f64, f64)>,
    /// (peak_nm, fwhm_nm) of a Gaussian emission line, which can be sampled more finely
    /// or coarsely (`optics::spectral`); `None` for samples given as they are.
    gaussian: Option<(f64, f64)>,
}

impl Spectrum {
    pub fn new(samples: Vec<(f64, f64)>) -> Result<Spectrum, OpticsError> {
        let total: f64 = samples.iter().map(|s| s.1).filter(|w| *w > 0.0).sum();
        if samples.iter().any(|s| !s.0.is_finite() || !s.1.is_finite()) || total <= 0.0 {
            return Err(OpticsError::EmptySpectrum);
        }
        for &(nm, _) in &samples {
            lca_d(nm)?;
        }
        Ok(Spectrum {
            samples: samples
                .into_iter()
                .filter(|s| s.1 > 0.0)
                .map(|(nm, w)| (nm, w / total))
                .collect(),
            gaussian: None,
        })
    }

    pub fn line(wavelength_nm: f64) -> Result<Spectrum, OpticsError> {
        Spectrum::new(vec![(wavelength_nm, 1.0)])
    }

    /// A Gaussian emission line sampled every `step_nm` out to ±1.5 FWHM (99.8 % of it).
    pub fn gaussian(peak_nm: f64, fwhm_nm: f64, step_nm: f64) -> Result<Spectrum, OpticsError> {
        positive("fwhm_nm", fwhm_nm)?;
        positive("step_nm", step_nm)?;
        let n = (1.5 * fwhm_nm / step_nm).ceil() as i64;
        Spectrum::gaussian_samples(peak_nm, fwhm_nm, step_nm, n)
    }

    /// A Gaussian line at `peak_nm + i·step_nm` for `|i| ≤ half`, weighted by the line.
    pub(super) fn gaussian_samples(
        peak_nm: f64,
        fwhm_nm: f64,
        step_nm: f64,
        half: i64,
    ) -> Result<Spectrum, OpticsError> {
        let sigma = fwhm_nm / (8.0 * 2f64.ln()).sqrt();
        let mut spectrum = Spectrum::new(
            (-half..=half)
                .map(|i| {
                    let offset_nm = i as f64 * step_nm;
                    (
                        peak_nm + offset_nm,
                        (-0.5 * (offset_nm / sigma).powi(2)).exp(),
                    )
                })
                .collect(),
        )?;
        spectrum.gaussian = Some((peak_nm, fwhm_nm));
        Ok(spectrum)
    }

    /// `(peak_nm, fwhm_nm)` if this is a Gaussian line.
    pub fn gaussian_shape(&self) -> Option<(f64, f64)> {
        self.gaussian
    }

    pub fn samples(&self) -> &[(f64, f64)] {
        &self.samples
    }

    /// Weighted mean wavelength.
    pub fn mean_nm(&self) -> f64 {
        self.samples.iter().map(|(nm, w)| nm * w).sum()
    }
}

/// One wavelength of a PSF request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component {
    pub wavelength_nm: f64,
    pub weight: f64,
    pub defocus_d: f64,
}

/// What PSF to compute.
#[derive(Debug, Clone, PartialEq)]
pub struct PsfRequest {
    pub pupil_mm: f64,
    pub pitch_arcmin: f64,
    /// Odd kernel size in display pixels; `None` chooses one that holds the blur.
    pub size: Option<usize>,
    pub components: Vec<Component>,
}

/// What fixes a display primary's blur on the retina besides its spectrum: a surface at
/// `delta_d` from the screen seen through a `pupil_mm` pupil, the eye focused on the screen
/// at `reference_nm`, its LCA scaled by `lca_scale` (1 the eye's, −1 reversed, 0 none),
/// sampled at `pitch_arcmin`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrimaryBlur {
    pub pupil_mm: f64,
    pub delta_d: f64,
    pub reference_nm: f64,
    pub lca_scale: f64,
    pub pitch_arcmin: f64,
}

impl PsfRequest {
    pub fn monochromatic(
        pupil_mm: f64,
        defocus_d: f64,
        wavelength_nm: f64,
        pitch_arcmin: f64,
        size: Option<usize>,
    ) -> Self {
        PsfRequest {
            pupil_mm,
            pitch_arcmin,
            size,
            components: vec![Component {
                wavelength_nm,
                weight: 1.0,
                defocus_d,
            }],
        }
    }

    /// The PSF of a primary emitting `spectrum`, blurred as `blur` says.
    pub fn primary(
        blur: &PrimaryBlur,
        spectrum: &Spectrum,
        size: Option<usize>,
    ) -> Result<Self, OpticsError> {
        let PrimaryBlur {
            pupil_mm,
            delta_d,
            reference_nm,
            lca_scale,
            pitch_arcmin,
        } = *blur;
        let reference = lca_d(reference_nm)?;
        let components = spectrum
            .samples()
            .iter()
            .map(|&(nm, weight)| {
                Ok(Component {
                    wavelength_nm: nm,
                    weight,
                    defocus_d: delta_d + lca_scale * (lca_d(nm)? - reference),
                })
            })
            .collect::<Result<_, OpticsError>>()?;
        Ok(PsfRequest {
            pupil_mm,
            pitch_arcmin,
            size,
            components,
        })
    }

    /// Kernel size that holds the widest component's geometric disk plus tails.
    fn default_size(&self) -> usize {
        let widest = self
            .components
            .iter()
            .map(|c| blur_extent_rad(self.pupil_mm, c.defocus_d, c.wavelength_nm))
            .fold(0.0, f64::max);
        let px = widest / (self.pitch_arcmin * RAD_PER_ARCMIN);
        let size = px.ceil() as usize + 4;
        size | 1
    }
}

/// Angular extent to hold: the geometric blur diameter `A·|d|` plus six Airy radii.
fn blur_extent_rad(pupil_mm: f64, defocus_d: f64, wavelength_nm: f64) -> f64 {
    let a = pupil_mm * 1e-3;
    a * defocus_d.abs() + 6.0 * 1.22 * wavelength_nm * 1e-9 / a
}

/// Computes the pixel-integrated PSF.
pub fn wave_psf(request: &PsfRequest) -> Result<Kernel, OpticsError> {
    let size = checked_size(request)?;
    Monochromatic::new(request.pupil_mm, request.pitch_arcmin, size, false).sum(request)
}

/// Monochromatic kernels summed by weight; with `keep`, each (wavelength, defocus) is
/// computed once and kept for later sums (the nested samplings of `optics::spectral`).
pub(super) struct Monochromatic {
    pupil_mm: f64,
    pitch_arcmin: f64,
    size: usize,
    keep: bool,
    done: HashMap<(u64, u64), Vec<f64>>,
}

impl Monochromatic {
    pub(super) fn new(pupil_mm: f64, pitch_arcmin: f64, size: usize, keep: bool) -> Monochromatic {
        Monochromatic {
            pupil_mm,
            pitch_arcmin,
            size,
            keep,
            done: HashMap::new(),
        }
    }

    pub(super) fn sum(&mut self, request: &PsfRequest) -> Result<Kernel, OpticsError> {
        let mut total = vec![0.0; self.size * self.size];
        for c in &request.components {
            let key = (c.wavelength_nm.to_bits(), c.defocus_d.to_bits());
            let add = |total: &mut [f64], k: &[f64]| {
                for (t, v) in total.iter_mut().zip(k) {
                    *t += c.weight * v;
                }
            };
            if let Some(k) = self.done.get(&key) {
                add(&mut total, k);
                continue;
            }
            let k = monochromatic(
                self.pupil_mm,
                c.defocus_d,
                c.wavelength_nm,
                self.pitch_arcmin,
                self.size,
            )?;
            add(&mut total, &k);
            if self.keep {
                self.done.insert(key, k);
            }
        }
        Ok(Kernel::normalised(self.size, total))
    }
}

/// The request's kernel size, once its ranges are checked and every component's field
/// is known to fit (before anything is allocated).
pub(super) fn checked_size(request: &PsfRequest) -> Result<usize, OpticsError> {
    // Ranges first: a kernel's size follows from them, and is allocated below.
    within("pupil_mm", request.pupil_mm, MIN_PUPIL_MM, MAX_PUPIL_MM)?;
    within(
        "pitch_arcmin",
        request.pitch_arcmin,
        MIN_PITCH_ARCMIN,
        MAX_PITCH_ARCMIN,
    )?;
    if request.components.is_empty() {
        return Err(OpticsError::EmptySpectrum);
    }
    for c in &request.components {
        lca_d(c.wavelength_nm)?;
        within("defocus_d", c.defocus_d, -MAX_DEFOCUS_D, MAX_DEFOCUS_D)?;
    }
    if let Some(size) = request.size
        && (size % 2 == 0 || size > MAX_KERNEL_SIZE)
    {
        return Err(OpticsError::KernelSize {
            size,
            max: MAX_KERNEL_SIZE,
        });
    }
    // A default size too large for the field is refused here as a too-large PSF.
    let size = request.size.unwrap_or_else(|| request.default_size());
    for c in &request.components {
        fine_grid(
            request.pupil_mm,
            c.defocus_d,
            c.wavelength_nm,
            request.pitch_arcmin,
            size,
        )?;
    }
    Ok(size)
}

/// The fine sampling for one wavelength: oversampling factor and FFT side.
fn fine_grid(
    pupil_mm: f64,
    defocus_d: f64,
    wavelength_nm: f64,
    pitch_arcmin: f64,
    size: usize,
) -> Result<(usize, usize), OpticsError> {
    let a = pupil_mm * 1e-3;
    let lambda = wavelength_nm * 1e-9;
    let pitch = pitch_arcmin * RAD_PER_ARCMIN;
    let oversample = (pitch / (lambda / (2.0 * a))).ceil().max(1.0) as usize;
    let fine = pitch / oversample as f64;
    // Field: the kernel window, and the blur plus tails with a guard so the periodic
    // PSF does not wrap into the window.
    let window = size * oversample;
    let blur = (blur_extent_rad(pupil_mm, defocus_d, wavelength_nm) / fine).ceil() as usize;
    let needed = window.max(blur) + blur / 4 + 2 * oversample + 16;
    let n = fast_size(needed);
    if n > MAX_FIELD {
        return Err(OpticsError::TooLarge {
            needed: n,
            defocus_d,
            pupil_mm,
            blur_arcmin: blur_extent_rad(pupil_mm, defocus_d, wavelength_nm) / RAD_PER_ARCMIN,
            pitch_arcmin: fine / RAD_PER_ARCMIN,
        });
    }
    Ok((oversample, n))
}

/// One wavelength's kernel (`size × size`, row-major, summing to 1).
fn monochromatic(
    pupil_mm: f64,
    defocus_d: f64,
    wavelength_nm: f64,
    pitch_arcmin: f64,
    size: usize,
) -> Result<Vec<f64>, OpticsError> {
    let (oversample, n) = fine_grid(pupil_mm, defocus_d, wavelength_nm, pitch_arcmin, size)?;
    let lambda = wavelength_nm * 1e-9;
    let fine = pitch_arcmin * RAD_PER_ARCMIN / oversample as f64;
    // Pupil-plane sample spacing that gives PSF pitch `fine`: dx = λ / (n · fine).
    let dx = lambda / (n as f64 * fine);
    let radius = pupil_mm * 1e-3 / 2.0;
    let k = 2.0 * std::f64::consts::PI / lambda;
    // The pupil centred on index 0 (wrapped coordinates), so the PSF is centred there too.
    let coord = |i: usize| {
        let i = i as isize;
        let n = n as isize;
        (if i > n / 2 { i - n } else { i }) as f64 * dx
    };
    let mut field = vec![Complex::new(0.0, 0.0); n * n];
    for row in 0..n {
        let y = coord(row);
        if y.abs() > radius + dx {
            continue;
        }
        for col in 0..n {
            let x = coord(col);
            let r = (x * x + y * y).sqrt();
            // Area-weighted edge: the fraction of the sample inside the pupil, linear in r.
            let amplitude = ((radius - r) / dx + 0.5).clamp(0.0, 1.0);
            if amplitude > 0.0 {
                let phase = k * defocus_d * r * r / 2.0;
                field[row * n + col] = Complex::from_polar(amplitude, phase);
            }
        }
    }
    let fft = Fft2::<f64>::new(n, n);
    fft.forward(&mut field);
    // Intensity PSF at pitch `fine`, then its transfer function.
    for v in field.iter_mut() {
        *v = Complex::new(v.norm_sqr(), 0.0);
    }
    fft.forward(&mut field);
    // Box over one display pixel = `oversample` fine samples: multiply by its sinc.
    let sinc = |i: usize| {
        let f = coord(i) / dx / n as f64; // cycles per fine sample, in [-1/2, 1/2]
        let x = std::f64::consts::PI * f * oversample as f64;
        if x.abs() < 1e-12 { 1.0 } else { x.sin() / x }
    };
    let sincs: Vec<f64> = (0..n).map(sinc).collect();
    for row in 0..n {
        for col in 0..n {
            field[row * n + col] *= sincs[row] * sincs[col];
        }
    }
    fft.inverse(&mut field);
    let centre = (size / 2) as isize;
    let mut kernel = vec![0.0; size * size];
    for r in 0..size {
        for c in 0..size {
            let fr = ((r as isize - centre) * oversample as isize).rem_euclid(n as isize) as usize;
            let fc = ((c as isize - centre) * oversample as isize).rem_euclid(n as isize) as usize;
            // Clamp the tiny negative ringing of the band-limited reconstruction.
            kernel[r * size + c] = field[fr * n + fc].re.max(0.0);
        }
    }
    let sum: f64 = kernel.iter().sum();
    kernel.iter_mut().for_each(|v| *v /= sum);
    Ok(kernel)
}

#[cfg(test)]
/// The intensity PSF at a fine pitch (no pixel integration), centred at `(n/2, n/2)`,
/// normalised to sum 1; for tests against analytic results. `n` must be even.
fn fine_psf(
    pupil_mm: f64,
    defocus_d: f64,
    wavelength_nm: f64,
    fine_pitch_arcmin: f64,
    n: usize,
) -> Vec<f64> {
    assert!(
        n.is_multiple_of(2),
        "fine_psf centres by (−1)^(x+y), which needs an even n"
    );
    let lambda = wavelength_nm * 1e-9;
    let fine = fine_pitch_arcmin * RAD_PER_ARCMIN;
    let dx = lambda / (n as f64 * fine);
    let radius = pupil_mm * 1e-3 / 2.0;
    let k = 2.0 * std::f64::consts::PI / lambda;
    let coord = |i: usize| (i as f64 - (n / 2) as f64) * dx;
    let mut field = vec![Complex::new(0.0, 0.0); n * n];
    for row in 0..n {
        for col in 0..n {
            let (x, y) = (coord(col), coord(row));
            let r = (x * x + y * y).sqrt();
            let amplitude = ((radius - r) / dx + 0.5).clamp(0.0, 1.0);
            if amplitude > 0.0 {
                // (−1)^(row+col) centres the transform at (n/2, n/2) for even n.
                let sign = if (row + col) % 2 == 0 { 1.0 } else { -1.0 };
                field[row * n + col] =
                    Complex::from_polar(amplitude * sign, k * defocus_d * r * r / 2.0);
            }
        }
    }
    Fft2::<f64>::new(n, n).forward(&mut field);
    let mut psf: Vec<f64> = field.iter().map(|v| v.norm_sqr()).collect();
    let sum: f64 = psf.iter().sum();
    psf.iter_mut().for_each(|v| *v /= sum);
    psf
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Radius (arcmin) holding `fraction` of the energy of a centred kernel.
    fn encircled_radius(data: &[f64], n: usize, pitch: f64, fraction: f64) -> f64 {
        let c = (n / 2) as f64;
        let mut by_r: Vec<(f64, f64)> = (0..n * n)
            .map(|i| {
                let (r, cc) = ((i / n) as f64 - c, (i % n) as f64 - c);
                ((r * r + cc * cc).sqrt() * pitch, data[i])
            })
            .collect();
        by_r.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut acc = 0.0;
        for (r, v) in by_r {
            acc += v;
            if acc >= fraction {
                return r;
            }
        }
        f64::INFINITY
    }

    #[test]
    fn airy_first_zero_in_focus() {
        // 2 mm, 620 nm: first zero at 1.2197 λ/A = 1.30 arcmin.
        let n = 256;
        let pitch = 0.05;
        let psf = fine_psf(2.0, 0.0, 620.0, pitch, n);
        let c = n / 2;
        let profile: Vec<f64> = (0..60).map(|i| psf[c * n + c + i]).collect();
        let first_min = (1..59)
            .find(|&i| profile[i] < profile[i - 1] && profile[i] <= profile[i + 1])
            .unwrap();
        let zero_arcmin = first_min as f64 * pitch;
        let expected = 1.2197 * 620e-9 / 2e-3 / RAD_PER_ARCMIN;
        assert!(
            (zero_arcmin - expected).abs() < pitch,
            "{zero_arcmin} vs {expected}"
        );
    }

    #[test]
    fn axial_strehl_of_pure_defocus_is_sinc_squared() {
        // 6 mm, 0.1 D, 530 nm: exact Strehl 0.029 (reference sheet).
        let n = 512;
        let pitch = 0.05;
        let focused = fine_psf(6.0, 0.0, 530.0, pitch, n);
        let defocused = fine_psf(6.0, 0.1, 530.0, pitch, n);
        let c = (n / 2) * n + n / 2;
        let strehl = defocused[c] / focused[c];
        let w_edge = 0.1 * (3e-3f64).powi(2) / 2.0;
        let a = std::f64::consts::PI * w_edge / 530e-9;
        let expected = (a.sin() / a).powi(2);
        assert!((strehl - expected).abs() < 0.003, "{strehl} vs {expected}");
        assert!((expected - 0.029).abs() < 0.001);
    }

    #[test]
    fn blur_diameter_approaches_geometric_at_large_defocus() {
        // 6 mm, 3 D: r50 of the wave PSF within ~1 % of the geometric r/√2 = 21.88'.
        let kernel = wave_psf(&PsfRequest::monochromatic(6.0, 3.0, 530.0, 0.5, None)).unwrap();
        let r50 = encircled_radius(
            kernel.weights().as_slice().unwrap(),
            kernel.size(),
            0.5,
            0.5,
        );
        let geometric = 6e-3 * 3.0 / 2.0 / RAD_PER_ARCMIN / 2f64.sqrt();
        assert!(
            (r50 - geometric).abs() / geometric < 0.03,
            "{r50} vs {geometric}"
        );
    }

    #[test]
    fn kernels_conserve_energy_and_are_centred() {
        for (pupil, d) in [(6.0, 0.0), (6.0, 1.4), (2.0, 0.0), (2.0, 3.0), (6.0, -3.0)] {
            let k = wave_psf(&PsfRequest::monochromatic(pupil, d, 455.0, 1.1, None)).unwrap();
            let sum: f64 = k.weights().sum();
            assert!((sum - 1.0).abs() < 1e-12);
            assert!(k.weights().iter().all(|v| *v >= 0.0));
            assert_eq!(k.size() % 2, 1);
            // Symmetric under point reflection: the centre is at (size/2, size/2).
            let n = k.size();
            let data = k.weights().as_slice().unwrap();
            for i in 0..n * n {
                assert!((data[i] - data[n * n - 1 - i]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn zero_defocus_6mm_pixel_holds_most_energy() {
        // In focus at 6 mm one 1.1-arcmin pixel holds 0.90–0.91 of the energy; at 2 mm 0.65.
        let k6 = wave_psf(&PsfRequest::monochromatic(6.0, 0.0, 530.0, 1.1, Some(15))).unwrap();
        let k2 = wave_psf(&PsfRequest::monochromatic(2.0, 0.0, 530.0, 1.1, Some(15))).unwrap();
        let c6 = k6.at(7, 7);
        let c2 = k2.at(7, 7);
        assert!((0.86..0.93).contains(&c6), "6 mm centre {c6}");
        assert!((0.60..0.70).contains(&c2), "2 mm centre {c2}");
    }

    #[test]
    fn pixel_integration_matches_brute_force_box_sum() {
        // Reference: a very fine PSF summed over each display pixel (midpoint rule, m = 21).
        let (pupil, d, nm, pitch) = (2.0, 1.0, 530.0, 1.1);
        let m = 21;
        let fine = pitch / m as f64;
        // Even, so the (−1)^(x+y) trick centres the fine PSF at nn/2.
        let nn = 21 * 27 + 1;
        let psf = fine_psf(pupil, d, nm, fine, nn);
        let size = 9;
        let kernel = wave_psf(&PsfRequest::monochromatic(pupil, d, nm, pitch, Some(size))).unwrap();
        let c = nn / 2;
        let mut reference = vec![0.0; size * size];
        for r in 0..size {
            for col in 0..size {
                let mut acc = 0.0;
                for i in 0..m {
                    for j in 0..m {
                        let fr = c as isize + (r as isize - 4) * m as isize + i as isize - 10;
                        let fc = c as isize + (col as isize - 4) * m as isize + j as isize - 10;
                        acc += psf[fr as usize * nn + fc as usize];
                    }
                }
                reference[r * size + col] = acc;
            }
        }
        let s: f64 = reference.iter().sum();
        reference.iter_mut().for_each(|v| *v /= s);
        let peak = reference.iter().cloned().fold(0.0, f64::max);
        for (a, b) in kernel.weights().iter().zip(&reference) {
            assert!((a - b).abs() < 3e-3 * peak, "{a} vs {b}");
        }
    }

    #[test]
    fn spectral_primary_is_the_weighted_sum() {
        let spectrum = Spectrum::new(vec![(520.0, 1.0), (540.0, 3.0)]).unwrap();
        let blur = PrimaryBlur {
            pupil_mm: 6.0,
            delta_d: 0.5,
            reference_nm: 530.0,
            lca_scale: 1.0,
            pitch_arcmin: 1.1,
        };
        let request = PsfRequest::primary(&blur, &spectrum, Some(21)).unwrap();
        let combined = wave_psf(&request).unwrap();
        let parts: Vec<Kernel> = request
            .components
            .iter()
            .map(|c| {
                wave_psf(&PsfRequest::monochromatic(
                    6.0,
                    c.defocus_d,
                    c.wavelength_nm,
                    1.1,
                    Some(21),
                ))
                .unwrap()
            })
            .collect();
        let (a, b) = (parts[0].weights(), parts[1].weights());
        for ((combined, a), b) in combined.weights().iter().zip(a).zip(b) {
            let expected = 0.25 * a + 0.75 * b;
            assert!((combined - expected).abs() < 1e-12);
        }
        assert!((spectrum.mean_nm() - 535.0).abs() < 1e-12);
    }

    #[test]
    fn bad_requests_are_errors() {
        assert!(wave_psf(&PsfRequest::monochromatic(0.0, 1.0, 530.0, 1.1, None)).is_err());
        assert!(wave_psf(&PsfRequest::monochromatic(6.0, f64::NAN, 530.0, 1.1, None)).is_err());
        assert!(wave_psf(&PsfRequest::monochromatic(6.0, 1.0, 200.0, 1.1, None)).is_err());
        assert!(wave_psf(&PsfRequest::monochromatic(6.0, 1.0, 530.0, 1.1, Some(8))).is_err());
        assert!(matches!(
            wave_psf(&PsfRequest::monochromatic(6.0, 40.0, 455.0, 0.1, None)),
            Err(OpticsError::TooLarge { .. })
        ));
        // Out of range before anything is sized or allocated.
        for (pupil_mm, defocus_d, pitch_arcmin, size) in [
            (6.0, 1e6, 1.0, None),
            (6.0, 1.0, 1e-6, None),
            (0.01, 1.0, 1.0, None),
            (6.0, 1.0, 1.0, Some(100_001)),
        ] {
            let request = PsfRequest::monochromatic(pupil_mm, defocus_d, 550.0, pitch_arcmin, size);
            assert!(matches!(
                wave_psf(&request),
                Err(OpticsError::OutOfRange { .. } | OpticsError::KernelSize { .. })
            ));
        }
        assert!(Spectrum::new(vec![(530.0, 0.0)]).is_err());
    }
}

//! What the simulated observer sees of an image: its contrast on the retina per display
//! primary, through the eye's chromatic aberration, pupil and current focus, and the colour
//! signal that tells the eye which way to focus.
//!
//! An image is reduced once, when a session starts, to its power spectrum per primary in
//! radial frequency bands (1/8 octave, 0.25–27 cycles/degree at the display's pitch), as
//! contrast² relative to that primary's mean. The retinal contrast of a band at a focus
//! state is then that power times the squared MTF of the eye (`optics::mtf`: pillbox ×
//! diffraction) at the primary's own defocus, `d = (screen demand − accommodation) +
//! LCA(λ)` (Thibos et al. 1992, `optics::lca`; accommodation is referred to 580 nm, where
//! the LCA is zero).
//!
//! The colour signal follows the idea of Fincham (1951) and Kruger et al. (1993, Vision
//! Res. 33:1397): with the eye's LCA, short wavelengths focus in front of long ones, so
//! which of the two retinal images is sharper says on which side of the retina the image
//! lies — an odd-error cue that blur alone does not give. Here the short image is the
//! blue primary's (S cones) and the long image the mean of red and green (L and M cones);
//! in each band the signal is half the log ratio of short to long contrast², clamped at
//! ±1.5 (a band near an MTF zero says little), and the bands are averaged weighted by a
//! log-Gaussian sensitivity centred on 3 cycles/degree with a one-octave σ (accommodation
//! is driven best by middle spatial frequencies, about 3–5 c/deg: Owens 1980, Vision Res.
//! 20:159; the exact centre is assumed) times the band's geometric-mean contrast. The log
//! ratio makes the signal independent of blur that is the same in every primary: an
//! image blurred without colour (Defocus Only) has its null where a sharp one has it.
//! Positive: the short image is sharper, the image lies behind the retina, accommodate
//! more.

use ndarray::Array2;
use rustfft::num_complex::Complex;

use crate::base::fft::RealFft2;
use crate::optics::lca::lca_d;
use crate::optics::mtf::defocus_mtf;

/// Centre of the observer's spatial-frequency sensitivity, cycles/degree.
const BAND_CENTRE_CPD: f64 = 3.0;
/// Its standard deviation in octaves.
const BAND_SIGMA_OCTAVES: f64 = 1.0;
/// Radial bins per octave, and the range kept (the band's weight is < 10⁻³ outside).
const BINS_PER_OCTAVE: f64 = 8.0;
const LOWEST_CPD: f64 = 0.25;
const HIGHEST_CPD: f64 = 27.0;
/// Largest |half log ratio| one band contributes.
const BAND_SIGNAL_CLAMP: f64 = 1.5;

/// One radial band of an image's spectrum.
#[derive(Debug, Clone, PartialEq)]
struct Band {
    f_cpd: f64,
    sensitivity: f64,
    /// Contrast² of R, G, B in the band (relative to each primary's mean).
    power: [f64; 3],
}

/// The eye's refractive error at each primary relative to 580 nm, D.
fn primary_lca_d(primary_nm: [f64; 3]) -> Result<[f64; 3], RetinaError> {
    let lca_580 = lca_d(580.0)?;
    let mut out = [0.0; 3];
    for (lca, nm) in out.iter_mut().zip(primary_nm) {
        *lca = lca_d(nm)? - lca_580;
    }
    Ok(out)
}

/// How many radial bands span LOWEST_CPD to HIGHEST_CPD.
fn band_count() -> usize {
    ((HIGHEST_CPD / LOWEST_CPD).log2() * BINS_PER_OCTAVE).ceil() as usize
}

/// Radial band `b`, with no power yet.
fn band_at(b: usize) -> Band {
    let f_cpd = LOWEST_CPD * 2f64.powf((b as f64 + 0.5) / BINS_PER_OCTAVE);
    let octaves = (f_cpd / BAND_CENTRE_CPD).log2() / BAND_SIGMA_OCTAVES;
    Band {
        f_cpd,
        sensitivity: (-0.5 * octaves * octaves).exp(),
        power: [0.0; 3],
    }
}

/// An image as the simulated observer sees it (its spectrum per primary), with the eye's
/// LCA at the display's primaries.
#[derive(Debug, Clone, PartialEq)]
pub struct RetinalImage {
    bands: Vec<Band>,
    primary_nm: [f64; 3],
    /// The eye's refractive error at each primary relative to 580 nm, D.
    primary_lca_d: [f64; 3],
}

/// What the retina gets of an image at one focus state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetinalSignal {
    /// Sensitivity-weighted mean of the bands' half log ratio of short- to
    /// long-wavelength contrast² (positive: accommodate more).
    pub colour: f64,
    /// Sensitivity-weighted RMS contrast on the retina, mean of the primaries.
    pub contrast: f64,
}

/// What made an image unusable for the observer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetinaError {
    #[error("image planes differ in size or are empty ({0})")]
    Shape(String),
    #[error(
        "display pitch {0} arcmin must be a finite number from 0.1 to 60 (the rig's \
         display.pitch_arcmin)"
    )]
    Pitch(f64),
    #[error("primary wavelength: {0}")]
    Wavelength(#[from] crate::optics::OpticsError),
}

impl RetinalImage {
    /// Reduces linear R, G, B planes shown at `pitch_arcmin` per pixel; `primary_nm` are the
    /// primaries' mean wavelengths.
    pub fn new(
        planes: [&Array2<f32>; 3],
        pitch_arcmin: f64,
        primary_nm: [f64; 3],
    ) -> Result<RetinalImage, RetinaError> {
        let (h, w) = planes[0].dim();
        if h == 0 || w == 0 || planes.iter().any(|p| p.dim() != (h, w)) {
            let dims: Vec<_> = planes.iter().map(|p| format!("{:?}", p.dim())).collect();
            return Err(RetinaError::Shape(dims.join(", ")));
        }
        if !(pitch_arcmin.is_finite() && (0.1..=60.0).contains(&pitch_arcmin)) {
            return Err(RetinaError::Pitch(pitch_arcmin));
        }
        let primary_lca_d = primary_lca_d(primary_nm)?;
        let n_bins = band_count();
        let bin_of = |f_cpd: f64| -> Option<usize> {
            if !(LOWEST_CPD..HIGHEST_CPD).contains(&f_cpd) {
                return None;
            }
            Some(((f_cpd / LOWEST_CPD).log2() * BINS_PER_OCTAVE) as usize).filter(|b| *b < n_bins)
        };
        let fft = RealFft2::planned(h, w);
        let half_w = fft.half_w();
        let cpd_per_cycle_per_px = 60.0 / pitch_arcmin;
        let mut power = vec![[0.0f64; 3]; n_bins];
        let mut spectrum = vec![Complex::new(0.0f32, 0.0); fft.spectrum_len()];
        for (c, plane) in planes.iter().enumerate() {
            let pixels: Vec<f32> = plane.iter().copied().collect();
            let mean = pixels.iter().map(|v| f64::from(*v)).sum::<f64>() / (h * w) as f64;
            if mean <= 1e-9 {
                continue; // a black primary carries no contrast
            }
            fft.forward(&pixels, &mut spectrum);
            // Parseval: Σ|F|²/(h·w)² over the full spectrum is the variance; the half
            // spectrum counts its conjugate columns twice.
            let norm = 1.0 / ((h * w) as f64 * mean).powi(2);
            for kx in 0..half_w {
                let twice = kx != 0 && !(w % 2 == 0 && kx == w / 2);
                let fx = kx as f64 / w as f64;
                for ky in 0..h {
                    let fy = if ky <= h / 2 { ky } else { h - ky } as f64 / h as f64;
                    let f_cpd = fx.hypot(fy) * cpd_per_cycle_per_px;
                    if let Some(b) = bin_of(f_cpd) {
                        let v = spectrum[kx * h + ky].norm_sqr() as f64 * norm;
                        power[b][c] += if twice { 2.0 * v } else { v };
                    }
                }
            }
        }
        let bands = power
            .into_iter()
            .enumerate()
            .map(|(b, power)| Band {
                power,
                ..band_at(b)
            })
            .filter(|b| b.power.iter().any(|p| *p > 0.0))
            .collect();
        Ok(RetinalImage {
            bands,
            primary_nm,
            primary_lca_d,
        })
    }

    /// A scene with the 1/f amplitude spectrum of natural images, the same in every
    /// primary (equal power per octave), sharp on the screen: what the observer's sense of
    /// its own colour signal is calibrated on.
    pub fn natural(primary_nm: [f64; 3]) -> Result<RetinalImage, RetinaError> {
        Ok(RetinalImage {
            bands: (0..band_count())
                .map(|b| Band {
                    power: [1e-3; 3],
                    ..band_at(b)
                })
                .collect(),
            primary_nm,
            primary_lca_d: primary_lca_d(primary_nm)?,
        })
    }

    /// The primaries' mean wavelengths this image was reduced for.
    pub fn primary_nm(&self) -> [f64; 3] {
        self.primary_nm
    }

    /// The retinal signal with the screen `focus_error_d` dioptres nearer than the eye's
    /// focus (screen demand − accommodation) through a `pupil_mm` pupil.
    pub fn signal(&self, focus_error_d: f64, pupil_mm: f64) -> RetinalSignal {
        let (mut weighted, mut weights, mut contrast2) = (0.0, 0.0, 0.0);
        for band in &self.bands {
            let retinal = [0, 1, 2].map(|c| {
                let mtf = defocus_mtf(
                    band.f_cpd,
                    focus_error_d + self.primary_lca_d[c],
                    pupil_mm,
                    self.primary_nm[c],
                );
                band.power[c] * mtf * mtf
            });
            let long = (retinal[0] + retinal[1]) / 2.0;
            let short = retinal[2];
            contrast2 += band.sensitivity * (retinal[0] + retinal[1] + retinal[2]) / 3.0;
            let weight = band.sensitivity * (long * short).sqrt();
            if weight > 0.0 {
                let ratio = 0.5 * (short / long).ln();
                weighted += weight * ratio.clamp(-BAND_SIGNAL_CLAMP, BAND_SIGNAL_CLAMP);
                weights += weight;
            }
        }
        RetinalSignal {
            colour: if weights > 0.0 {
                weighted / weights
            } else {
                0.0
            },
            contrast: contrast2.sqrt(),
        }
    }

    /// The focus error at which the colour signal is zero, searched over ±`range_d`
    /// (None if it keeps one sign): where an eye that nulls the signal settles.
    pub fn null_focus_error_d(&self, pupil_mm: f64, range_d: f64) -> Option<f64> {
        let step = 0.01;
        let n = (2.0 * range_d / step).ceil() as usize;
        let at = |i: usize| -range_d + i as f64 * step;
        let mut previous = self.signal(at(0), pupil_mm).colour;
        // The crossing from negative to positive nearest 0 (the signal rises with the error
        // through its null; sidelobes can add far crossings).
        let mut best: Option<f64> = None;
        for i in 1..=n {
            let s = self.signal(at(i), pupil_mm).colour;
            if previous < 0.0 && s >= 0.0 {
                let e = at(i - 1) + step * (-previous) / (s - previous);
                if best.is_none_or(|b| e.abs() < b.abs()) {
                    best = Some(e);
                }
            }
            previous = s;
        }
        best
    }
}

/// How the observer reads its colour signal as a focus error: the inverse of the signal
/// against focus error for a sharp natural scene (`RetinalImage::natural`) at a reference
/// pupil, over the signal's monotonic range around its null. Beyond that range the signal
/// saturates (about ±0.55, 1 D either side of the null at 5.5 mm), so one look gives at
/// most that much and a larger error is closed in several. Near the null the signal grows
/// in proportion to the pupil (blur is pupil × defocus), so a signal at another pupil is
/// scaled to the reference pupil before it is read.
#[derive(Debug, Clone, PartialEq)]
pub struct FocusEstimator {
    primary_nm: [f64; 3],
    pupil_mm: f64,
    /// Focus error of the null (where a sharp scene is best focused for this eye).
    null_d: f64,
    /// (signal, focus error − null), signal strictly increasing.
    table: Vec<(f64, f64)>,
}

impl FocusEstimator {
    /// Primaries with no colour null (all alike, or outside the LCA formula's range) give
    /// an estimator that reads every signal as no error: such an eye gets no sign of focus.
    pub fn new(primary_nm: [f64; 3], pupil_mm: f64) -> FocusEstimator {
        let natural = RetinalImage::natural(primary_nm).ok();
        let null = natural
            .as_ref()
            .and_then(|n| n.null_focus_error_d(pupil_mm, 3.0).map(|null| (n, null)));
        let Some((natural, null_d)) = null else {
            return FocusEstimator {
                primary_nm,
                pupil_mm,
                null_d: 0.0,
                table: vec![(0.0, 0.0)],
            };
        };
        let step = 0.02;
        let signal = |e: f64| natural.signal(null_d + e, pupil_mm).colour;
        let mut above = vec![(0.0, 0.0)];
        let mut e = step;
        while e < 3.0 {
            let s = signal(e);
            if s <= above.last().map_or(0.0, |p| p.0) {
                break;
            }
            above.push((s, e));
            e += step;
        }
        let mut below = Vec::new();
        let mut e = -step;
        while e > -3.0 {
            let s = signal(e);
            if s >= below.last().map_or(0.0, |p: &(f64, f64)| p.0) {
                break;
            }
            below.push((s, e));
            e -= step;
        }
        below.reverse();
        below.extend(above);
        FocusEstimator {
            primary_nm,
            pupil_mm,
            null_d,
            table: below,
        }
    }

    /// The primaries it was made for.
    pub fn primary_nm(&self) -> [f64; 3] {
        self.primary_nm
    }

    /// Where a sharp scene's colour signal is zero (focus error, D).
    pub fn null_d(&self) -> f64 {
        self.null_d
    }

    /// The focus error beyond the null that `colour` signals at `pupil_mm` (clamped to the
    /// table's range).
    pub fn error_d(&self, colour: f64, pupil_mm: f64) -> f64 {
        let colour = colour * self.pupil_mm / pupil_mm.max(0.5);
        let t = &self.table;
        let (first, last) = (t[0], t[t.len() - 1]);
        if t.len() == 1 || colour <= first.0 {
            first.1
        } else if colour >= last.0 {
            last.1
        } else {
            let i = t.partition_point(|p| p.0 < colour);
            let (a, b) = (t[i - 1], t[i]);
            a.1 + (b.1 - a.1) * (colour - a.0) / (b.0 - a.0)
        }
    }
}

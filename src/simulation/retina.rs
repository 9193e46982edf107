//! What the simulated observer sees of an image: its contrast on the retina per display
//! primary, through the eye's chromatic aberration, pupil and current focus, and the
//! signals its cues to focus read from it (`observer` turns them into a focus error).
//!
//! An image is reduced once, when a session starts, to its power spectrum per primary in
//! radial frequency bands (1/8 octave, 0.25–27 cycles/degree at the display's pitch), as
//! contrast² relative to that primary's mean, and the primary's mean. The retinal contrast
//! of a band at a focus state is then that power times the squared MTF of the eye
//! (`optics::mtf`: pillbox × diffraction) at the primary's own defocus, `d = (screen
//! demand − accommodation) + LCA(λ)` (Thibos et al. 1992, `optics::lca`; accommodation is
//! referred to 580 nm, where the LCA is zero). The eye fixates the image's centre (a
//! scene's ball is there); the rig's `[subject] central_field_e2_deg` weighs each pixel's
//! contrast by its eccentricity first (`field_weights`), else the whole image counts alike.
//! The primaries' images are taken as in phase on the screen (the same scene in each): a
//! band's luminance amplitude is their signed amplitudes weighted by their shares of the
//! image's luminance.
//!
//! Three signals (Fincham 1951; Kruger et al. 1993, Vision Res. 33:1397; Rucker & Kruger
//! 2004, Vision Res. 44:2931, who found both chromatic and luminance pathways drive
//! accommodation):
//! - **luminance contrast** (the even-error cue's input): the sensitivity-weighted RMS of
//!   the luminance amplitude; blur lowers it whichever side of the retina the image lies;
//! - **S against L+M**: with the eye's LCA short wavelengths focus in front of long ones, so
//!   which of the blue image and the luminance-weighted red-and-green image is sharper says
//!   on which side of the retina the image lies (an odd-error cue blur alone does not give);
//! - **L against M**: the same between the red and the green image (red focuses behind).
//!
//! The cone images are approximated by the primaries (S by B, M by G, L by R): each cone
//! class's mixture of primaries is not modelled. In each band a chromatic signal is half
//! the log ratio of the two contrast², clamped at ±1.5 (a band near an MTF zero says
//! little), and the bands are averaged weighted by a log-Gaussian sensitivity centred on
//! 3 cycles/degree with a one-octave σ (accommodation is driven best by middle spatial
//! frequencies, about 3–5 c/deg: Owens 1980, Vision Res. 20:159; the exact centre is
//! assumed) times the band's geometric-mean contrast. The log ratio makes a chromatic
//! signal independent of blur that is the same in every primary. Positive: the shorter
//! image is sharper, the image lies behind the retina, accommodate more.

use ndarray::Array2;
use rustfft::num_complex::Complex;

use crate::base::fft::RealFft2;
use crate::optics::lca::lca_d;
use crate::optics::mtf::{diffraction_mtf, pillbox_mtf};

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
    /// Each primary's mean linear level (0 for a black primary).
    mean: [f64; 3],
}

/// One chromatic comparison's signal.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Comparison {
    /// Sensitivity-weighted mean of the bands' half log ratio of the shorter to the longer
    /// wavelength's contrast² (positive: accommodate more).
    pub signal: f64,
    /// Its usable contrast: the root of the summed weights (sensitivity × geometric-mean
    /// contrast²); 0 when either image has none.
    pub contrast: f64,
}

/// What the retina gets of an image at one focus state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetinalSignal {
    /// Sensitivity-weighted RMS luminance contrast on the retina.
    pub contrast: f64,
    /// The blue image against the luminance-weighted red and green.
    pub s_vs_lm: Comparison,
    /// The green image against the red.
    pub l_vs_m: Comparison,
}

/// Accumulates one chromatic comparison over the bands.
#[derive(Default, Clone, Copy)]
struct ComparisonSum {
    weighted: f64,
    weights: f64,
}

impl ComparisonSum {
    fn add(&mut self, sensitivity: f64, shorter2: f64, longer2: f64) {
        let weight = sensitivity * (shorter2 * longer2).sqrt();
        if weight > 0.0 {
            let ratio = 0.5 * (shorter2 / longer2).ln();
            self.weighted += weight * ratio.clamp(-BAND_SIGNAL_CLAMP, BAND_SIGNAL_CLAMP);
            self.weights += weight;
        }
    }

    fn comparison(&self) -> Comparison {
        Comparison {
            signal: if self.weights > 0.0 {
                self.weighted / self.weights
            } else {
                0.0
            },
            contrast: self.weights.sqrt(),
        }
    }
}

/// Each pixel's weight in the observer's view of a `h`×`w` image whose centre is fixated:
/// the cortical area given to its eccentricity E, (1 + E/E2)⁻² (cortical magnification
/// M ∝ 1/(1 + E/E2): Rovamo & Virsu 1979, Exp. Brain Res. 37:495; Horton & Hoyt 1991,
/// Arch. Ophthalmol. 109:816, E2 = 0.75°), scaled so that their mean square is 1 (a
/// texture the same everywhere keeps its contrast; a fixated centre counts for more than
/// the periphery). Row-major, as the planes.
fn field_weights(h: usize, w: usize, pitch_arcmin: f64, e2_deg: f64) -> Vec<f32> {
    let (cy, cx) = ((h as f64 - 1.0) / 2.0, (w as f64 - 1.0) / 2.0);
    let deg_per_px = pitch_arcmin / 60.0;
    let raw: Vec<f64> = (0..h * w)
        .map(|i| {
            let (y, x) = ((i / w) as f64 - cy, (i % w) as f64 - cx);
            (1.0 + x.hypot(y) * deg_per_px / e2_deg).powi(-2)
        })
        .collect();
    let rms = (raw.iter().map(|v| v * v).sum::<f64>() / raw.len() as f64).sqrt();
    raw.iter().map(|v| (v / rms) as f32).collect()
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
    /// primaries' mean wavelengths. With `central_field_e2_deg`, each pixel's contrast is
    /// weighed by its eccentricity from the image's centre (`field_weights`); without, the
    /// whole image alike.
    pub fn new(
        planes: [&Array2<f32>; 3],
        pitch_arcmin: f64,
        primary_nm: [f64; 3],
        central_field_e2_deg: Option<f64>,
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
        let mut means = [0.0f64; 3];
        let mut spectrum = vec![Complex::new(0.0f32, 0.0); fft.spectrum_len()];
        let weights = central_field_e2_deg.map(|e2| field_weights(h, w, pitch_arcmin, e2));
        for (c, plane) in planes.iter().enumerate() {
            let mut pixels: Vec<f32> = plane.iter().copied().collect();
            let mean = pixels.iter().map(|v| f64::from(*v)).sum::<f64>() / (h * w) as f64;
            if mean <= 1e-9 {
                continue; // a black primary carries no contrast
            }
            means[c] = mean;
            if let Some(weights) = &weights {
                for (p, wt) in pixels.iter_mut().zip(weights) {
                    *p = (mean + f64::from(*wt) * (f64::from(*p) - mean)) as f32;
                }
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
            mean: means,
        })
    }

    /// A scene with the 1/f amplitude spectrum of natural images, the same in every
    /// primary (equal power per octave), sharp on the screen: what the observer's reading
    /// of its cues is calibrated on.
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
            mean: [1.0; 3],
        })
    }

    /// The same image seen through a lens that scales the eye's LCA by `scale` (0: an
    /// achromatizing lens, −1: LCA reversed, 2: doubled), as in Kruger et al. 1993.
    #[cfg(test)]
    pub(crate) fn with_lca_scale(mut self, scale: f64) -> RetinalImage {
        for lca in &mut self.primary_lca_d {
            *lca *= scale;
        }
        self
    }

    /// The primaries' mean wavelengths this image was reduced for.
    pub fn primary_nm(&self) -> [f64; 3] {
        self.primary_nm
    }

    /// The retinal signal with the screen `focus_error_d` dioptres nearer than the eye's
    /// focus (screen demand − accommodation) through a `pupil_mm` pupil, the primaries
    /// weighted into luminance by `luminance` (their shares of the display's white).
    pub fn signal(&self, focus_error_d: f64, pupil_mm: f64, luminance: [f64; 3]) -> RetinalSignal {
        let [signal] = self.signals([focus_error_d], pupil_mm, luminance);
        signal
    }

    /// `signal` at several focus errors through one pupil (the pupil's diffraction
    /// limit computed once for all of them).
    pub fn signals<const N: usize>(
        &self,
        focus_errors_d: [f64; N],
        pupil_mm: f64,
        luminance: [f64; 3],
    ) -> [RetinalSignal; N] {
        // Each primary's share of this image's luminance, and of its red-and-green part.
        let level = [0, 1, 2].map(|c| luminance[c] * self.mean[c]);
        let total: f64 = level.iter().sum();
        let share = level.map(|l| if total > 0.0 { l / total } else { 0.0 });
        let long_total = level[0] + level[1];
        let long_share = [0, 1].map(|c| {
            if long_total > 0.0 {
                level[c] / long_total
            } else {
                0.0
            }
        });
        let mut sums = [(0.0, ComparisonSum::default(), ComparisonSum::default()); N];
        for band in &self.bands {
            let diffraction =
                [0, 1, 2].map(|c| diffraction_mtf(band.f_cpd, pupil_mm, self.primary_nm[c]));
            for (sum, &focus_error_d) in sums.iter_mut().zip(&focus_errors_d) {
                let (contrast2, s_vs_lm, l_vs_m) = sum;
                let amplitude = [0, 1, 2].map(|c| {
                    band.power[c].sqrt()
                        * (pillbox_mtf(band.f_cpd, focus_error_d + self.primary_lca_d[c], pupil_mm)
                            * diffraction[c])
                });
                let luminance_amplitude: f64 = (0..3).map(|c| share[c] * amplitude[c]).sum();
                *contrast2 += band.sensitivity * luminance_amplitude * luminance_amplitude;
                let long = long_share[0] * amplitude[0] + long_share[1] * amplitude[1];
                let [red2, green2, blue2] = amplitude.map(|a| a * a);
                s_vs_lm.add(band.sensitivity, blue2, long * long);
                l_vs_m.add(band.sensitivity, green2, red2);
            }
        }
        sums.map(|(contrast2, s_vs_lm, l_vs_m)| RetinalSignal {
            contrast: contrast2.sqrt(),
            s_vs_lm: s_vs_lm.comparison(),
            l_vs_m: l_vs_m.comparison(),
        })
    }
}

/// The crossing of `signal(e)` from negative to positive nearest 0 within ±`range_d` (the
/// signals rise with the error through their null; sidelobes can add far crossings).
pub fn null_of(range_d: f64, signal: impl Fn(f64) -> f64) -> Option<f64> {
    let step = 0.01;
    let n = (2.0 * range_d / step).ceil() as usize;
    let at = |i: usize| -range_d + i as f64 * step;
    let mut previous = signal(at(0));
    let mut best: Option<f64> = None;
    for i in 1..=n {
        let s = signal(at(i));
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

//! A primary's PSF with the fewest wavelength samples that meet an error budget.
//!
//! A display primary's PSF is the spectrum-weighted sum of monochromatic wave PSFs, each
//! a fine-grid FFT, so its cost is the number of wavelength samples. For a Gaussian
//! emission line the samples are nested: level `l` samples ±1.5 FWHM every FWHM/2ˡ
//! (7, 13, 25, 49 samples for l = 1…4; level 0 is the peak and ±1 FWHM), and each level
//! contains the one before, so refining costs only the new wavelengths. The error of a level is estimated by its distance from the
//! next finer one, in the worst-case retinal-image measure: `Σ|K_a − K_b| / 2` is the
//! largest change of any retinal-image pixel over all display images in [0, 1]
//! (in grey levels of an 8-bit display, ×255). The coarsest pair within the budget gives
//! the finer of the two, so the estimate is conservative. The full model (`Exact`) is the
//! finest level, 49 samples; spectra given as samples, and single lines, are used as
//! they are (they are their own full model).

use std::time::Instant;

use super::error::OpticsError;
use super::kernel::Kernel;
use super::psf::{
    MAX_PITCH_ARCMIN, MIN_PITCH_ARCMIN, Monochromatic, PrimaryBlur, PsfRequest, Spectrum,
    checked_size,
};

/// The default budget: a quarter of one 8-bit grey level in the retinal image.
pub const DEFAULT_KERNEL_ERROR_GREY: f64 = 0.25;
/// The budgets a spec or the command line may ask for, in grey levels.
pub const KERNEL_ERROR_RANGE_GREY: (f64, f64) = (0.001, 10.0);
/// The full model's level: a step of FWHM/16, 49 samples over ±1.5 FWHM.
const FINEST_LEVEL: i32 = 4;
const FIRST_LEVEL: i32 = 0;

/// How exactly a primary's PSF is computed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelBudget {
    /// The fewest nested samples whose estimated error is at most this many grey levels.
    Grey(f64),
    /// The full model (the finest sampling), whatever it costs.
    Exact,
}

impl Default for KernelBudget {
    fn default() -> Self {
        KernelBudget::Grey(DEFAULT_KERNEL_ERROR_GREY)
    }
}

/// The model a kernel was computed with, as the manifest records it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KernelModel {
    /// Which kernel: the defocus, LCA scale and pixel pitch it was asked for.
    pub delta_d: f64,
    pub lca_scale: f64,
    pub pitch_arcmin: f64,
    /// "wave": pixel-integrated wave-optics PSF, summed over wavelength samples.
    pub model: String,
    pub wavelength_samples: usize,
    /// The sampling step of a Gaussian line (none for a spectrum used as given).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub step_nm: Option<f64>,
    /// Estimated worst-case retinal-image error against the full model, 8-bit grey
    /// levels (0 where the model is the full one by construction).
    pub error_grey: f64,
    /// Computed with the full model.
    pub exact: bool,
    pub seconds: f64,
    /// A coarse kernel's fine twin: the pitch it was computed at and summed from in odd
    /// blocks (none for a kernel computed at its own pitch).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub summed_from_pitch_arcmin: Option<f64>,
}

/// The coarsest pitch computed directly. A coarser kernel (simulated pixels of the
/// resolution experiment, up to 35 arcmin) is the block sums of one at a pitch of at most
/// this: the direct field holds four whole coarse pixels of padding, which made the
/// wave search at 35.2 arcmin take 245 s an image (10 s so). The far tail past the fine
/// kernel's window is cut, as at the native pitch (docs/stimulus-solver.md).
const DIRECT_PITCH_MAX_ARCMIN: f64 = 2.5;

/// The kernel of a primary emitting `spectrum`, blurred as `blur` says, sampled in
/// wavelength as `budget` says.
pub fn primary_kernel(
    blur: PrimaryBlur,
    spectrum: &Spectrum,
    budget: KernelBudget,
) -> Result<(Kernel, KernelModel), OpticsError> {
    let pitch_arcmin = blur.pitch_arcmin;
    // The smallest odd number of fine pixels per coarse one that brings the pitch down to
    // the direct range (a pitch out of range goes to the direct path, whose checks refuse it).
    let per_side = if (MIN_PITCH_ARCMIN..=MAX_PITCH_ARCMIN).contains(&pitch_arcmin) {
        (pitch_arcmin / DIRECT_PITCH_MAX_ARCMIN).ceil().max(1.0) as usize | 1
    } else {
        1
    };
    let fine = PrimaryBlur {
        pitch_arcmin: pitch_arcmin / per_side as f64,
        ..blur
    };
    let (kernel, model) = direct_kernel(fine, spectrum, budget)?;
    if per_side == 1 {
        return Ok((kernel, model));
    }
    // The fine kernel's budget bounds the coarse one's: a block sum changes no retinal
    // pixel by more than the fine kernels' difference does.
    Ok((
        kernel.block_sums(per_side),
        KernelModel {
            pitch_arcmin,
            summed_from_pitch_arcmin: Some(model.pitch_arcmin),
            ..model
        },
    ))
}

/// [`primary_kernel`] computed at `blur.pitch_arcmin` itself.
fn direct_kernel(
    blur: PrimaryBlur,
    spectrum: &Spectrum,
    budget: KernelBudget,
) -> Result<(Kernel, KernelModel), OpticsError> {
    let started = Instant::now();
    let PrimaryBlur {
        pupil_mm,
        delta_d,
        lca_scale,
        pitch_arcmin,
        ..
    } = blur;
    let request = |spectrum: &Spectrum, size| PsfRequest::primary(&blur, spectrum, size);
    let model = |samples, step_nm, error_grey, exact, started: Instant| KernelModel {
        delta_d,
        lca_scale,
        pitch_arcmin,
        model: "wave".into(),
        wavelength_samples: samples,
        step_nm,
        error_grey,
        exact,
        seconds: started.elapsed().as_secs_f64(),
        summed_from_pitch_arcmin: None,
    };
    let Some((peak_nm, fwhm_nm)) = spectrum.gaussian_shape() else {
        let kernel = super::psf::wave_psf(&request(spectrum, None)?)?;
        let n = spectrum.samples().len();
        return Ok((kernel, model(n, None, 0.0, true, started)));
    };
    let level_spectrum = |level: i32| nested_gaussian(peak_nm, fwhm_nm, level);
    // Every level spans the same wavelengths, so the finest fixes the size, and its
    // check refuses a too-large field before any FFT runs.
    let finest = level_spectrum(FINEST_LEVEL)?;
    let size = checked_size(&request(&finest, None)?)?;
    // Keeping every wavelength's kernel for the finer levels saves half the FFTs; past a
    // GiB of kept kernels (huge kernels at fine pitches) they are recomputed instead.
    let kept_bytes = size * size * std::mem::size_of::<f64>() * finest.samples().len();
    let mut wavelengths = Monochromatic::new(pupil_mm, pitch_arcmin, size, kept_bytes <= 1 << 30);
    let mut level = FIRST_LEVEL;
    let mut coarser = wavelengths.sum(&request(&level_spectrum(level)?, Some(size))?)?;
    loop {
        level += 1;
        let spectrum = level_spectrum(level)?;
        let kernel = wavelengths.sum(&request(&spectrum, Some(size))?)?;
        let error_grey = worst_case_difference(&kernel, &coarser) * 255.0;
        let within = matches!(budget, KernelBudget::Grey(limit) if error_grey <= limit);
        if within || level == FINEST_LEVEL {
            let exact = level == FINEST_LEVEL;
            let n = spectrum.samples().len();
            let step_nm = Some(step(fwhm_nm, level));
            return Ok((kernel, model(n, step_nm, error_grey, exact, started)));
        }
        coarser = kernel;
    }
}

fn step(fwhm_nm: f64, level: i32) -> f64 {
    fwhm_nm / 2f64.powi(level)
}

/// Level `l` of a Gaussian line: every FWHM/2ˡ over ±1.5 FWHM (7, 13, 25, 49 samples for
/// l = 1…4), and at level 0 the peak and ±1 FWHM only (3 samples), so each level holds the
/// one before.
fn nested_gaussian(peak_nm: f64, fwhm_nm: f64, level: i32) -> Result<Spectrum, OpticsError> {
    let half = if level == 0 { 1 } else { 3 << (level - 1) };
    Spectrum::gaussian_samples(peak_nm, fwhm_nm, step(fwhm_nm, level), half)
}

/// `Σ|a − b| / 2` for kernels that each sum to 1: the largest change of a retinal-image
/// pixel over display images in [0, 1] (a fraction of full scale).
pub fn worst_case_difference(a: &Kernel, b: &Kernel) -> f64 {
    // Centred kernels of different sizes: the smaller one is zero outside its window.
    let (large, small) = if a.size() >= b.size() { (a, b) } else { (b, a) };
    let offset = large.centre() - small.centre();
    let inside = |i: usize| (offset..offset + small.size()).contains(&i);
    large
        .weights()
        .indexed_iter()
        .map(|((r, c), x)| {
            let y = if inside(r) && inside(c) {
                small.at(r - offset, c - offset)
            } else {
                0.0
            };
            (x - y).abs()
        })
        .sum::<f64>()
        / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::wave_psf;

    fn green() -> Spectrum {
        Spectrum::gaussian(530.0, 35.0, 7.0).unwrap()
    }

    /// The study's eye: a 6 mm pupil focused at 530 nm, on 1.1-arcmin pixels.
    fn eye(delta_d: f64, pitch_arcmin: f64) -> PrimaryBlur {
        PrimaryBlur {
            pupil_mm: 6.0,
            delta_d,
            reference_nm: 530.0,
            lca_scale: 1.0,
            pitch_arcmin,
        }
    }

    fn kernel(delta_d: f64, spectrum: &Spectrum, budget: KernelBudget) -> (Kernel, KernelModel) {
        primary_kernel(eye(delta_d, 1.1), spectrum, budget).unwrap()
    }

    #[test]
    fn a_coarse_kernel_from_fine_block_sums_is_the_direct_one() {
        // The resolution experiment's simulated pixels, even and odd blocks, in and out of
        // focus, against the wave PSF integrated over the coarse pixel directly.
        let blue = Spectrum::line(455.0).unwrap();
        for (pitch_arcmin, delta_d) in [(4.4, 0.0), (6.6, 1.4), (8.8, -1.4), (35.2, 3.0)] {
            let (derived, model) =
                primary_kernel(eye(delta_d, pitch_arcmin), &blue, KernelBudget::Exact).unwrap();
            assert_eq!(model.pitch_arcmin, pitch_arcmin);
            assert!(model.summed_from_pitch_arcmin.unwrap() <= DIRECT_PITCH_MAX_ARCMIN);
            let direct =
                wave_psf(&PsfRequest::primary(&eye(delta_d, pitch_arcmin), &blue, None).unwrap())
                    .unwrap();
            // Summed from a fine kernel over the direct one's window, it is the direct one.
            let per_side = (pitch_arcmin / model.summed_from_pitch_arcmin.unwrap()).round();
            let fine_pitch = pitch_arcmin / per_side;
            let per_side = per_side as usize;
            let same_window = wave_psf(
                &PsfRequest::primary(
                    &eye(delta_d, fine_pitch),
                    &blue,
                    Some(per_side * direct.size()),
                )
                .unwrap(),
            )
            .unwrap()
            .block_sums(per_side);
            let identity_grey = worst_case_difference(&same_window, &direct) * 255.0;
            assert!(
                identity_grey < 0.05,
                "{pitch_arcmin}′ at {delta_d} D: {identity_grey} grey levels"
            );
            // The default window is the fine pitch's (blur, six Airy radii and four fine
            // pixels, as for every native kernel), so the far tail past it is cut: the
            // cost of the cheaper kernel, stated in docs/stimulus-solver.md.
            let tail_grey = worst_case_difference(&derived, &direct) * 255.0;
            assert!(
                tail_grey < 1.0,
                "{pitch_arcmin}′ at {delta_d} D: the cut tail, {tail_grey} grey levels"
            );
        }
    }

    #[test]
    fn levels_are_nested() {
        let counts: Vec<usize> = (FIRST_LEVEL..=FINEST_LEVEL)
            .map(|level| nested_gaussian(530.0, 35.0, level).unwrap().samples().len())
            .collect();
        assert_eq!(counts, [3, 7, 13, 25, 49]);
        for level in FIRST_LEVEL..FINEST_LEVEL {
            let coarse = nested_gaussian(530.0, 35.0, level).unwrap();
            let fine = nested_gaussian(530.0, 35.0, level + 1).unwrap();
            for (nm, _) in coarse.samples() {
                assert!(fine.samples().iter().any(|(f, _)| f == nm), "{nm}");
            }
        }
        // The full model is the line as a rig file samples it, at FWHM/16.
        let finest = nested_gaussian(530.0, 35.0, FINEST_LEVEL).unwrap();
        let given = Spectrum::gaussian(530.0, 35.0, 35.0 / 16.0).unwrap();
        for ((a, wa), (b, wb)) in finest.samples().iter().zip(given.samples()) {
            assert!((a - b).abs() < 1e-9 && (wa - wb).abs() < 1e-12);
        }
    }

    #[test]
    fn the_chosen_kernel_is_within_its_budget_of_the_full_model() {
        // The estimate is checked against the full model itself, on the study rig's
        // primaries (the green one the widest) at and away from focus.
        for (spectrum, reference) in [
            (Spectrum::gaussian(455.0, 20.0, 5.0).unwrap(), 530.0),
            (green(), 530.0),
        ] {
            for delta_d in [0.0, -1.4] {
                let run = |budget| {
                    let blur = PrimaryBlur {
                        reference_nm: reference,
                        ..eye(delta_d, 1.1)
                    };
                    primary_kernel(blur, &spectrum, budget).unwrap()
                };
                let (full, full_model) = run(KernelBudget::Exact);
                assert!(full_model.exact && full_model.wavelength_samples == 49);
                for budget_grey in [2.0, 0.05] {
                    let (chosen, model) = run(KernelBudget::Grey(budget_grey));
                    let true_error = worst_case_difference(&chosen, &full) * 255.0;
                    assert!(
                        model.error_grey <= budget_grey || model.exact,
                        "{delta_d} D: estimate {} over budget {budget_grey}",
                        model.error_grey
                    );
                    assert!(
                        true_error <= budget_grey,
                        "{delta_d} D, budget {budget_grey}: true error {true_error} g \
                         with {} samples",
                        model.wavelength_samples
                    );
                }
            }
        }
    }

    #[test]
    fn a_looser_budget_takes_no_more_samples() {
        let mut last = 0;
        for budget in [0.01, 0.1, 1.0, 10.0] {
            let (_, model) = kernel(0.6, &green(), KernelBudget::Grey(budget));
            if last > 0 {
                assert!(model.wavelength_samples <= last);
            }
            last = model.wavelength_samples;
        }
        // At 10 grey levels the first comparison (7 against 13 samples) already passes.
        assert_eq!(last, 13);
    }

    #[test]
    fn a_spectrum_given_as_samples_is_its_own_full_model() {
        let spectrum = Spectrum::new(vec![(520.0, 1.0), (540.0, 3.0)]).unwrap();
        let (k, model) = kernel(0.5, &spectrum, KernelBudget::default());
        let request = PsfRequest::primary(&eye(0.5, 1.1), &spectrum, None).unwrap();
        assert_eq!(k, wave_psf(&request).unwrap());
        assert_eq!(
            (model.wavelength_samples, model.error_grey, model.exact),
            (2, 0.0, true)
        );
    }

    #[test]
    fn a_field_too_large_is_refused() {
        let spectrum = Spectrum::gaussian(530.0, 35.0, 7.0).unwrap();
        let blur = PrimaryBlur {
            pupil_mm: 8.0,
            ..eye(40.0, 0.1)
        };
        let result = primary_kernel(blur, &spectrum, KernelBudget::Exact);
        assert!(matches!(result, Err(OpticsError::TooLarge { .. })));
    }
}

//! The defocused eye's modulation transfer: a geometric pillbox times the diffraction limit
//! of its pupil, as a function of spatial frequency in cycles per degree (apart, so that a
//! caller reading several focus states through one pupil computes the limit once).
//!
//! The product is the usual cheap approximation to the defocused-pupil MTF (Hopkins'
//! exact form differs near the first zero of the pillbox, where both are small). What
//! reads it, the simulated observer's cues, uses ratios of contrast — between primaries
//! at one frequency (its chromatic cues), between two focus states (its blur cue) — so
//! the error largely cancels.

use std::f64::consts::PI;

/// Bessel function of the first kind, order 1: the polynomial approximations of
/// Abramowitz & Stegun 9.4.4 (|x| ≤ 3, error < 1.3·10⁻⁸ in J₁(x)/x) and 9.4.6 (|x| > 3).
fn bessel_j1(x: f64) -> f64 {
    let ax = x.abs();
    let value = if ax <= 3.0 {
        let y = (ax / 3.0).powi(2);
        let over_x = 0.5
            + y * (-0.562_499_85
                + y * (0.210_935_73
                    + y * (-0.039_542_89
                        + y * (0.004_433_19 + y * (-0.000_317_61 + y * 0.000_011_09)))));
        ax * over_x
    } else {
        let y = 3.0 / ax;
        let f1 = 0.797_884_56
            + y * (0.000_001_56
                + y * (0.016_596_67
                    + y * (0.000_171_05
                        + y * (-0.002_495_11 + y * (0.001_136_53 + y * -0.000_200_33)))));
        let theta1 = ax - 2.356_194_49
            + y * (0.124_996_12
                + y * (0.000_056_50
                    + y * (-0.006_378_79
                        + y * (0.000_743_48 + y * (0.000_798_24 + y * -0.000_291_66)))));
        f1 * theta1.cos() / ax.sqrt()
    };
    if x < 0.0 { -value } else { value }
}

/// Cycles per radian in one cycle per degree.
const CPR_PER_CPD: f64 = 180.0 / PI;

/// Transfer of a geometric blur disc: `2 J₁(z)/z` with `z = π β f`, where the disc's
/// angular diameter is `β = pupil · |defocus|` (1 mm × 1 D = 1 mrad). Negative between
/// the first and second zeros (contrast reversal).
pub fn pillbox_mtf(f_cpd: f64, defocus_d: f64, pupil_mm: f64) -> f64 {
    let beta_rad = pupil_mm * 1e-3 * defocus_d.abs();
    let z = PI * beta_rad * f_cpd * CPR_PER_CPD;
    if z < 1e-6 {
        1.0 - z * z / 8.0
    } else {
        2.0 * bessel_j1(z) / z
    }
}

/// Diffraction-limited transfer of a circular pupil at `wavelength_nm`, zero from the
/// cut-off `pupil/λ` (cycles per radian) on.
pub fn diffraction_mtf(f_cpd: f64, pupil_mm: f64, wavelength_nm: f64) -> f64 {
    let cutoff_cpr = pupil_mm * 1e-3 / (wavelength_nm * 1e-9);
    let s = (f_cpd * CPR_PER_CPD / cutoff_cpr).clamp(0.0, 1.0);
    2.0 / PI * (s.acos() - s * (1.0 - s * s).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::error::RAD_PER_ARCMIN;
    use crate::optics::pillbox::pillbox;

    #[test]
    fn j1_matches_the_published_table() {
        // Abramowitz & Stegun Table 9.1 and the first three zeros (9.5).
        for (x, j1) in [
            (0.5, 0.242_268_457_7),
            (1.0, 0.440_050_585_7),
            (2.0, 0.576_724_807_8),
            (3.0, 0.339_058_958_5),
            (5.0, -0.327_579_137_6),
            (10.0, 0.043_472_746_2),
            (17.0, -0.097_668_492_3),
            (-2.0, -0.576_724_807_8),
        ] {
            assert!(
                (bessel_j1(x) - j1).abs() < 2e-7,
                "J1({x}) = {}",
                bessel_j1(x)
            );
        }
        for zero in [3.831_705_970_2, 7.015_586_669_8, 10.173_468_135_1] {
            assert!(bessel_j1(zero).abs() < 2e-7, "J1({zero})");
        }
        assert_eq!(bessel_j1(0.0), 0.0);
    }

    #[test]
    fn pillbox_mtf_is_the_transform_of_the_pillbox_kernel() {
        // A 6 mm pupil at 1 D on 0.5-arcmin pixels: the kernel's DFT along one axis at a
        // few frequencies against the closed form.
        let pitch_arcmin = 0.5;
        let kernel = pillbox(6.0, 1.0, pitch_arcmin).unwrap();
        let w = kernel.weights();
        let c = kernel.centre() as f64;
        for f_cpd in [0.5, 1.0, 2.0, 3.0, 5.0] {
            let cycles_per_px = f_cpd * pitch_arcmin / 60.0;
            let dft: f64 = w
                .indexed_iter()
                .map(|((_, col), v)| v * (2.0 * PI * cycles_per_px * (col as f64 - c)).cos())
                .sum();
            let closed = pillbox_mtf(f_cpd, 1.0, 6.0);
            assert!(
                (dft - closed).abs() < 0.02,
                "{f_cpd} cpd: {dft} vs {closed}"
            );
        }
        // The first zero: 1.2197 / β.
        let beta_deg = 6e-3 / RAD_PER_ARCMIN / 60.0;
        assert!(pillbox_mtf(1.2197 / beta_deg, 1.0, 6.0).abs() < 1e-4);
    }

    #[test]
    fn in_focus_and_diffraction_limits() {
        assert_eq!(pillbox_mtf(10.0, 0.0, 6.0), 1.0);
        assert!((pillbox_mtf(4.0, -0.7, 5.0) - pillbox_mtf(4.0, 0.7, 5.0)).abs() < 1e-15);
        assert!((diffraction_mtf(0.0, 3.0, 555.0) - 1.0).abs() < 1e-12);
        // Cut-off of a 3 mm pupil at 555 nm: 94.4 cycles per degree.
        assert!(diffraction_mtf(94.0, 3.0, 555.0) < 1e-3);
        assert_eq!(diffraction_mtf(95.0, 3.0, 555.0), 0.0);
        let defocused = |d: f64| pillbox_mtf(3.0, d, 6.0) * diffraction_mtf(3.0, 6.0, 455.0);
        assert!(defocused(0.5) < defocused(0.2));
    }
}

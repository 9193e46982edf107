//! Longitudinal chromatic aberration of the eye (Thibos et al. 1992 as used by the study).

use super::error::{OpticsError, finite};

/// Refractive error of the eye at `wavelength_nm` relative to 580 nm, in dioptres:
/// `D(λ) = 1.731 − 633.46/(λ − 214.10)`. Negative (eye too strong) at short wavelengths.
pub fn lca_d(wavelength_nm: f64) -> Result<f64, OpticsError> {
    if !(380.0..=780.0).contains(&wavelength_nm) {
        return Err(OpticsError::Wavelength(wavelength_nm));
    }
    Ok(1.731 - 633.46 / (wavelength_nm - 214.10))
}

/// Defocus seen at `wavelength_nm` for a surface at `delta_d` (positive nearer) with the
/// eye focused on the screen at `reference_nm` (docs/design.md §3):
/// `d = delta_d + LCA(λ) − LCA(λ_ref)`.
pub fn primary_defocus_d(
    delta_d: f64,
    wavelength_nm: f64,
    reference_nm: f64,
) -> Result<f64, OpticsError> {
    finite("delta_d", delta_d)?;
    Ok(delta_d + lca_d(wavelength_nm)? - lca_d(reference_nm)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_from_the_reference_sheet() {
        assert!(lca_d(580.0).unwrap().abs() < 2e-3);
        assert!((lca_d(455.0).unwrap() + 0.899).abs() < 1e-3);
        assert!((lca_d(530.0).unwrap() + 0.274).abs() < 1e-3);
        assert!((lca_d(620.0).unwrap() - 0.170).abs() < 1e-3);
    }

    #[test]
    fn wavelengths_outside_the_visible_are_errors() {
        assert!(lca_d(214.1).is_err());
        assert!(lca_d(379.9).is_err());
        assert!(lca_d(f64::NAN).is_err());
        assert!(lca_d(1000.0).is_err());
    }

    #[test]
    fn blue_blurs_more_for_farther_surfaces_red_for_nearer() {
        // Green in focus. A farther surface (delta < 0): blue's defocus is larger.
        let far = -0.5;
        let blue = primary_defocus_d(far, 455.0, 530.0).unwrap().abs();
        let red = primary_defocus_d(far, 620.0, 530.0).unwrap().abs();
        assert!(blue > red, "far: blue {blue} red {red}");
        let near = 0.5;
        let blue = primary_defocus_d(near, 455.0, 530.0).unwrap().abs();
        let red = primary_defocus_d(near, 620.0, 530.0).unwrap().abs();
        assert!(red > blue, "near: blue {blue} red {red}");
    }
}

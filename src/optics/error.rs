//! What optics refuses, and the argument checks every optics function shares; the angle
//! unit they share. (Its own file so the modules of `optics` need nothing of its
//! `mod.rs`, which re-exports them.)

/// Radians per arcminute.
pub const RAD_PER_ARCMIN: f64 = std::f64::consts::PI / (180.0 * 60.0);

/// What an optics request got wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OpticsError {
    #[error(
        "wavelength {0} nm is outside 380–780 nm, where the eye's LCA formula holds \
         (it has a pole at 214.1 nm)"
    )]
    Wavelength(f64),
    #[error("{what} must be a finite number greater than 0, got {value}")]
    NotPositive { what: &'static str, value: f64 },
    #[error("{what} must be finite, got {value}")]
    NotFinite { what: &'static str, value: f64 },
    #[error("kernel size must be odd, 1 to {max}, got {size}")]
    KernelSize { size: usize, max: usize },
    #[error(
        "the PSF would need a {needed}×{needed} FFT (defocus {defocus_d} D at {pupil_mm} mm \
         spans {blur_arcmin:.0} arcmin at {pitch_arcmin:.3} arcmin sampling); ask for less \
         defocus, a smaller pupil or a smaller kernel"
    )]
    TooLarge {
        needed: usize,
        defocus_d: f64,
        pupil_mm: f64,
        blur_arcmin: f64,
        pitch_arcmin: f64,
    },
    #[error("a spectrum needs at least one wavelength with a positive weight")]
    EmptySpectrum,
    #[error("{what} must be {lo} to {hi}, got {value}")]
    OutOfRange {
        what: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
}

/// `value` if it lies in `[lo, hi]` (NaN does not).
pub(crate) fn within(what: &'static str, value: f64, lo: f64, hi: f64) -> Result<f64, OpticsError> {
    if (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(OpticsError::OutOfRange {
            what,
            value,
            lo,
            hi,
        })
    }
}

pub(crate) fn positive(what: &'static str, value: f64) -> Result<f64, OpticsError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(OpticsError::NotPositive { what, value })
    }
}

pub(crate) fn finite(what: &'static str, value: f64) -> Result<f64, OpticsError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(OpticsError::NotFinite { what, value })
    }
}

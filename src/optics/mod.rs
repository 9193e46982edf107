//! Physics with no I/O: the eye's chromatic aberration, defocus blur, wave-optics PSFs.
//!
//! Units: dioptres (D) for powers and defocus, nm for wavelengths, mm for the pupil,
//! arcmin for angles on the display.

pub mod chain;
pub mod error;
pub mod kernel;
pub mod lca;
pub mod method;
pub mod mtf;
pub mod pillbox;
pub mod psf;
pub mod spectral;

pub use error::{OpticsError, RAD_PER_ARCMIN};
pub use kernel::Kernel;
pub use lca::{lca_d, primary_defocus_d};
pub use psf::{PrimaryBlur, PsfRequest, Spectrum, wave_psf};

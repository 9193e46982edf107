//! `accom psf`: a pixel-integrated wave-optics PSF as `.npy`.

use std::path::PathBuf;

use clap::Args;

use accom::base::npy::{NpyArray, write_npy};
use accom::optics::psf::{
    MAX_DEFOCUS_D, MAX_KERNEL_SIZE, MAX_PITCH_ARCMIN, MAX_PUPIL_MM, MIN_PITCH_ARCMIN, MIN_PUPIL_MM,
};
use accom::optics::{PsfRequest, wave_psf};

use super::{CliError, count_within, within};

/// The ranges are the library's ([`accom::optics::psf`]), so `accom psf` and a stimulus set
/// refuse the same requests.
#[derive(Debug, Args)]
pub(super) struct PsfArgs {
    /// Pupil diameter.
    #[arg(long, allow_negative_numbers = true, value_parser = within(MIN_PUPIL_MM, MAX_PUPIL_MM))]
    pupil_mm: f64,
    /// Defocus; positive is the eye focused beyond the image.
    #[arg(long, allow_negative_numbers = true, value_parser = within(-MAX_DEFOCUS_D, MAX_DEFOCUS_D))]
    defocus_d: f64,
    /// Wavelength (the eye's LCA formula holds over 380–780 nm).
    #[arg(long, value_parser = within(380.0, 780.0))]
    wavelength_nm: f64,
    /// Display pixel pitch; the PSF is integrated over each pixel.
    #[arg(long, value_parser = within(MIN_PITCH_ARCMIN, MAX_PITCH_ARCMIN))]
    pitch_arcmin: f64,
    /// Odd kernel size in pixels (default: large enough for the blur and its tails).
    #[arg(long, value_parser = count_within(1, MAX_KERNEL_SIZE))]
    size: Option<usize>,
    /// Where to write the kernel (.npy, float64, rows × columns).
    #[arg(long)]
    out: PathBuf,
}

pub(super) fn run(args: PsfArgs) -> Result<(), CliError> {
    let request = PsfRequest::monochromatic(
        args.pupil_mm,
        args.defocus_d,
        args.wavelength_nm,
        args.pitch_arcmin,
        args.size,
    );
    let kernel = wave_psf(&request).map_err(|e| CliError::bad_input(e.to_string()))?;
    write_npy(
        &args.out,
        &NpyArray {
            values: kernel.weights().clone(),
            one_dimensional: false,
        },
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    let c = kernel.centre();
    println!(
        "{}: {}×{} kernel, centre ({c}, {c}), sum {:.6}, peak {:.6}",
        args.out.display(),
        kernel.size(),
        kernel.size(),
        kernel.weights().iter().sum::<f64>(),
        kernel.at(c, c)
    );
    Ok(())
}

//! `accom psf`: a pixel-integrated wave-optics PSF as `.npy`.

use std::path::PathBuf;

use clap::Args;

use accom::optics::{PsfRequest, wave_psf};
use accom::render::npy::{Array2, write_npy};

use super::CliError;

#[derive(Debug, Args)]
pub struct PsfArgs {
    #[arg(long, allow_negative_numbers = true)]
    pupil_mm: f64,
    #[arg(long, allow_negative_numbers = true)]
    defocus_d: f64,
    #[arg(long)]
    wavelength_nm: f64,
    /// Display pixel pitch; the PSF is integrated over each pixel.
    #[arg(long)]
    pitch_arcmin: f64,
    /// Odd kernel size in pixels (default: large enough for the blur and its tails).
    #[arg(long)]
    size: Option<usize>,
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: PsfArgs) -> Result<(), CliError> {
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
        &Array2 {
            rows: kernel.size,
            cols: kernel.size,
            data: kernel.data.clone(),
            one_dimensional: false,
        },
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    let c = kernel.centre();
    println!(
        "{}: {}×{} kernel, centre ({c}, {c}), sum {:.6}, peak {:.6}",
        args.out.display(),
        kernel.size,
        kernel.size,
        kernel.data.iter().sum::<f64>(),
        kernel.at(c, c)
    );
    Ok(())
}

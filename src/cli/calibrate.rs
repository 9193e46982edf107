//! `accom calibrate`: ring size → refraction and pixels → mm from frames with known values.

use std::path::PathBuf;

use accom::extract::calibration::{fit_calibration, read_truth};
use accom::extract::pipeline::{ExtractOptions, extract_dir};
use accom::extract::pixel_aspect_for;
use accom::hardware::camera::image_dir::ImageDir;

use super::{CliError, count_bar};

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Frames of a calibration recording (trial lenses or a model eye).
    #[arg(long)]
    frames: PathBuf,
    /// TRUTH.csv: frame,refraction_d,pupil_mm (either value may be empty).
    #[arg(long)]
    truth: PathBuf,
    /// Calibration TOML to write (what `accom extract --calibration` reads).
    #[arg(long)]
    out: PathBuf,
    /// Frame rate when the directory has no timestamps.csv.
    #[arg(long)]
    fps: Option<f64>,
    /// Pixel width over height (default 10/11 for 720×480 captures, else 1).
    #[arg(long)]
    pixel_aspect: Option<f64>,
}

pub fn run(args: CalibrateArgs) -> Result<(), CliError> {
    let frames = ImageDir::open(&args.frames, args.fps.or(Some(30.0)))
        .map_err(|e| CliError::bad_input(e.to_string()))?;
    let truth = read_truth(&args.truth).map_err(|e| CliError::bad_input(e.to_string()))?;
    let first = frames
        .load(0)
        .map_err(|e| CliError::bad_input(e.to_string()))?;
    let aspect = args
        .pixel_aspect
        .unwrap_or_else(|| pixel_aspect_for(first.width, first.height));
    let options = ExtractOptions {
        pixel_aspect: Some(aspect),
        ..ExtractOptions::default()
    };
    let bar = count_bar(frames.len() as u64, "frames");
    let extraction = extract_dir(&frames, &options, &|n| bar.set_position(n as u64));
    bar.finish_and_clear();
    for (_, e) in &extraction.unreadable {
        eprintln!("error: {e}");
    }
    let measures: Vec<_> = extraction.records.iter().map(|r| r.raw_measure()).collect();
    let fit =
        fit_calibration(&measures, &truth, aspect).map_err(|e| CliError::failed(e.to_string()))?;
    fit.save(&args.out)
        .map_err(|e| CliError::failed(e.to_string()))?;
    let c = &fit.calibration;
    eprintln!(
        "ring diameter = {:.3} px + {:.4} px/D × refraction, from {} frames over {:+.2}..{:+.2} D; \
         residual RMS {:.4} D (max {:.4} D); non-linearity {:.3} D",
        c.ring_intercept_px,
        c.ring_slope_px_per_d,
        fit.ring_frames,
        fit.range_d.0,
        fit.range_d.1,
        fit.ring_rms_d,
        fit.ring_max_residual_d,
        fit.nonlinearity_d
    );
    eprintln!("refraction_d  frames  mean_diameter_px  sd_px  residual_d");
    for l in &fit.levels {
        eprintln!(
            "{:>+12.3}  {:>6}  {:>16.3}  {:>5.3}  {:>+10.4}",
            l.refraction_d, l.frames, l.mean_diameter_px, l.sd_diameter_px, l.residual_d
        );
    }
    eprintln!(
        "pupil: {:.3} px/mm from {} frames (RMS {:.4} mm); {} frames rejected by the extractor",
        c.px_per_mm, fit.pupil_frames, fit.pupil_rms_mm, fit.rejected_frames
    );
    for w in &fit.warnings {
        eprintln!("warning: {w}");
    }
    println!("{}", args.out.display());
    Ok(())
}

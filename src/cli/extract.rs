//! `accom extract`: per-frame pupil and refraction from autorefractor frames → FRAMES.csv.

use std::path::{Path, PathBuf};
use std::time::Instant;

use accom::extract::ExtractError;
use accom::extract::calibration::Calibration;
use accom::extract::overlay::write_overlay;
use accom::extract::pipeline::{
    ExtractOptions, Extraction, aspect_for, extract_dir, extract_video, frames_csv, reason_counts,
    write_atomically,
};
use accom::hardware::camera::image_dir::ImageDir;
use accom::hardware::camera::video::VideoFile;

use super::{CliError, count_bar};

#[derive(Debug, clap::Args)]
pub struct ExtractArgs {
    /// A session directory (reads SESSION/frames, writes SESSION/derived/frames.csv by default).
    session: Option<PathBuf>,
    /// A directory of frames (PNG, PGM or TIFF, sorted by name).
    #[arg(long, conflicts_with_all = ["session", "video"])]
    frames: Option<PathBuf>,
    /// A video file, decoded with ffmpeg (must be on PATH).
    #[arg(long, conflicts_with = "session")]
    video: Option<PathBuf>,
    /// Frame rate for the times when there is no timestamps.csv (t_s = frame / F).
    #[arg(long)]
    fps: Option<f64>,
    /// Calibration TOML from `accom calibrate`; without it pupil_mm and refraction_d stay empty.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Output FRAMES.csv.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write frames with the fitted pupil and ring drawn into this directory.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Write every Nth overlay only.
    #[arg(long, default_value_t = 1)]
    overlay_every: usize,
    /// Pixel width over height (default: from the calibration, else 10/11 for 720×480).
    #[arg(long)]
    pixel_aspect: Option<f64>,
    /// Do not learn a mask of the static on-screen overlay from the clip.
    #[arg(long)]
    no_overlay_mask: bool,
}

fn bad(e: ExtractError) -> CliError {
    match e {
        ExtractError::Frames(f) => CliError::bad_input(f.to_string()),
        ExtractError::Write { .. } => CliError::failed(e.to_string()),
        other => CliError::bad_input(other.to_string()),
    }
}

pub fn run(args: ExtractArgs) -> Result<(), CliError> {
    if let Some(f) = args.fps
        && !(f.is_finite() && f > 0.0)
    {
        return Err(CliError::bad_input(format!(
            "--fps must be a positive number, got {f}"
        )));
    }
    if let Some(a) = args.pixel_aspect
        && !(a.is_finite() && a > 0.0)
    {
        return Err(CliError::bad_input(format!(
            "--pixel-aspect must be a positive number, got {a}"
        )));
    }
    let calibration_path = match (&args.calibration, &args.session) {
        (Some(path), _) => Some(path.clone()),
        (None, Some(session)) => {
            let rig_calibration = accom::session::store::session_calibration(session)
                .map_err(|e| CliError::bad_input(e.to_string()))?;
            if let Some(path) = &rig_calibration {
                eprintln!("calibration: {} (the session's rig)", path.display());
            }
            rig_calibration
        }
        (None, None) => None,
    };
    let calibration = calibration_path
        .as_deref()
        .map(Calibration::load)
        .transpose()
        .map_err(bad)?;
    if calibration.is_none() {
        eprintln!(
            "warning: no --calibration: pupil_mm and refraction_d are left empty (run `accom calibrate` first)"
        );
    }
    let options = ExtractOptions {
        calibration,
        pixel_aspect: args.pixel_aspect,
        no_overlay_mask: args.no_overlay_mask,
        ..ExtractOptions::default()
    };
    let started = Instant::now();
    let (extraction, frames_dir, out) = if let Some(video) = &args.video {
        let out = args
            .out
            .clone()
            .ok_or_else(|| CliError::bad_input("--out FRAMES.csv is needed with --video"))?;
        let mut file = VideoFile::open(video, args.fps).map_err(|e| bad(e.into()))?;
        let bar = count_bar(0, "frames");
        let extraction =
            extract_video(&mut file, &options, &|n| bar.set_position(n as u64)).map_err(bad)?;
        bar.finish_and_clear();
        (extraction, None, out)
    } else {
        let (dir, default_out) = match (&args.frames, &args.session) {
            (Some(f), _) => (f.clone(), None),
            (None, Some(s)) => (s.join("frames"), Some(s.join("derived").join("frames.csv"))),
            (None, None) => {
                return Err(CliError::bad_input(
                    "give a SESSION_DIR, --frames DIR or --video FILE to extract from",
                ));
            }
        };
        let out = args
            .out
            .clone()
            .or(default_out)
            .ok_or_else(|| CliError::bad_input("--out FRAMES.csv is needed with --frames"))?;
        let frames = ImageDir::open(&dir, args.fps).map_err(|e| bad(e.into()))?;
        let bar = count_bar(frames.len() as u64, "frames");
        let extraction = extract_dir(&frames, &options, &|n| bar.set_position(n as u64));
        bar.finish_and_clear();
        (extraction, Some(frames), out)
    };
    let seconds = started.elapsed().as_secs_f64();
    write_atomically(&out, frames_csv(&extraction.records).as_bytes()).map_err(bad)?;
    if let (Some(dir), Some(frames)) = (&args.overlay, &frames_dir) {
        write_overlays(
            dir,
            frames,
            &extraction,
            &options,
            args.overlay_every.max(1),
        )?;
    }
    report(&extraction, &out, seconds);
    if extraction.unreadable.is_empty() {
        Ok(())
    } else {
        Err(CliError::failed(format!(
            "{} frames could not be read (listed above); FRAMES.csv marks them `unreadable`",
            extraction.unreadable.len()
        )))
    }
}

fn write_overlays(
    dir: &Path,
    frames: &ImageDir,
    extraction: &Extraction,
    options: &ExtractOptions,
    every: usize,
) -> Result<(), CliError> {
    use rayon::prelude::*;
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", dir.display())))?;
    let bar = count_bar(extraction.records.len().div_ceil(every) as u64, "overlays");
    extraction
        .records
        .par_iter()
        .step_by(every)
        .try_for_each(|record| {
            let Ok(frame) = frames.load(record.frame) else {
                return Ok(());
            };
            bar.inc(1);
            write_overlay(dir, &frame, record, aspect_for(options, &frame)).map_err(|e| {
                CliError::failed(format!(
                    "cannot write an overlay into {}: {e}",
                    dir.display()
                ))
            })
        })?;
    bar.finish_and_clear();
    Ok(())
}

fn report(extraction: &Extraction, out: &Path, seconds: f64) {
    for (_, error) in &extraction.unreadable {
        eprintln!("error: {error}");
    }
    let n = extraction.records.len();
    let valid = extraction.records.iter().filter(|r| r.valid()).count();
    eprintln!(
        "{n} frames in {seconds:.1} s ({:.0} frames/s): {valid} valid ({:.1} %); static overlay mask {} px",
        n as f64 / seconds.max(1e-9),
        100.0 * valid as f64 / n.max(1) as f64,
        extraction.masked_pixels
    );
    let counts: Vec<String> = reason_counts(&extraction.records)
        .into_iter()
        .map(|(r, c)| format!("{} {c}", r.as_str()))
        .collect();
    eprintln!("verdicts: {}", counts.join(", "));
    println!("{}", out.display());
}

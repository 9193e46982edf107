//! `accom extract`: per-frame pupil and refraction from autorefractor frames → FRAMES.csv.

use std::path::{Path, PathBuf};
use std::time::Instant;

use accom::base::file_error::FileError;
use accom::extract::ExtractError;
use accom::extract::calibration::Calibration;
use accom::extract::explain::{ReportFrames, explain, write_report};
use accom::extract::instrument::ClipAppearance;
use accom::extract::overlay::{overlay_name, write_overlay};
use accom::extract::pipeline::{
    ExtractOptions, Extraction, aspect_for, extract_dir, extract_video, overlay_sample,
    write_frames_csv,
};
use accom::hardware::camera::FrameError;
use accom::hardware::camera::image_dir::ImageDir;
use accom::hardware::camera::video::VideoFile;
use accom::record::session_dir::SessionDir;

use super::{CliError, count_bar};

#[derive(Debug, clap::Args)]
pub(super) struct ExtractArgs {
    /// A session directory (reads SESSION/frames, writes SESSION/derived/frames.csv by default).
    session: Option<PathBuf>,
    /// A directory of frames (PNG, PGM or TIFF, sorted by name).
    #[arg(long, conflicts_with_all = ["session", "video"])]
    frames: Option<PathBuf>,
    /// A video file, decoded with ffmpeg (must be on PATH).
    #[arg(long, conflicts_with = "session")]
    video: Option<PathBuf>,
    /// Frame rate for the times when there is no timestamps.csv (t_s = frame / F; default:
    /// the calibration's frame rate).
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
    #[arg(long, default_value_t = 1, value_parser = super::count_within(1, 1_000_000))]
    overlay_every: usize,
    /// Write a report of why frames were rejected (counts per stage and verdict, example
    /// overlays of each verdict, what differs from the calibration) into this directory.
    #[arg(long)]
    explain: Option<PathBuf>,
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
        ExtractError::File(FileError::Write { .. }) => CliError::failed(e.to_string()),
        other => CliError::bad_input(other.to_string()),
    }
}

/// Opens a frame directory; without timestamps or `--fps`, the calibration's frame rate.
fn open_dir(
    dir: &Path,
    fps: Option<f64>,
    calibration: Option<&Calibration>,
) -> Result<ImageDir, CliError> {
    match ImageDir::open(dir, fps) {
        Err(FrameError::Index { .. }) if fps.is_none() => {
            let rate = calibration
                .and_then(|c| c.capture)
                .and_then(|c| c.frame_rate_hz);
            match rate {
                Some(r) => {
                    say!("no timestamps.csv: frames at the calibration's {r} frames/s");
                    ImageDir::open(dir, Some(r)).map_err(|e| bad(e.into()))
                }
                None => ImageDir::open(dir, fps).map_err(|e| bad(e.into())),
            }
        }
        other => other.map_err(|e| bad(e.into())),
    }
}

pub(super) fn run(args: ExtractArgs) -> Result<(), CliError> {
    super::check_clip_options(args.fps, args.pixel_aspect)?;
    let session = args.session.as_ref().map(SessionDir::at);
    let calibration_path = match (&args.calibration, &session) {
        (Some(path), _) => Some(path.clone()),
        (None, Some(session)) => {
            let rig_calibration = accom::record::store::session_calibration(session)
                .map_err(|e| CliError::bad_input(e.to_string()))?;
            if let Some(path) = &rig_calibration {
                say!("calibration: {} (the session's rig)", path.display());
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
        say!(
            "warning: no --calibration: pupil_mm and refraction_d are left empty and every pupil \
             and ring size is searched (run `accom calibrate` first)"
        );
    }
    let mut options = match calibration.clone() {
        Some(c) => ExtractOptions::calibrated(c),
        None => ExtractOptions::default(),
    };
    options.pixel_aspect = args.pixel_aspect;
    options.no_overlay_mask = args.no_overlay_mask;
    // Extracting a session writes into it: not while a run or another command does.
    let _lock = match (&session, &args.frames, &args.video) {
        (Some(session), None, None) if session.holds_session() => {
            Some(super::read_access(session, "extract", args.out.as_deref())?)
        }
        _ => None,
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
        let (dir, default_out) = match (&args.frames, &session) {
            (Some(f), _) => (f.clone(), None),
            (None, Some(s)) => (s.frames(), Some(s.extracted_frames_csv())),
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
        let frames = open_dir(&dir, args.fps, calibration.as_ref())?;
        check_size(&frames, calibration.as_ref(), calibration_path.as_deref())?;
        let bar = count_bar(frames.len() as u64, "frames");
        let extraction = extract_dir(&frames, &options, &|n| bar.set_position(n as u64));
        bar.finish_and_clear();
        (extraction, Some(frames), out)
    };
    let seconds = started.elapsed().as_secs_f64();
    write_frames_csv(&out, &extraction.records).map_err(bad)?;
    if let (Some(dir), Some(frames)) = (&args.overlay, &frames_dir) {
        write_overlays(
            dir,
            frames,
            &extraction,
            &options,
            args.overlay_every.max(1),
        )?;
    }
    let notes = appearance_notes(&extraction, frames_dir.as_ref(), &options);
    report(&extraction, &out, seconds);
    for n in &notes {
        say!("warning: {n}");
    }
    if let Some(dir) = &args.explain {
        let why = explain(&extraction.records, 6);
        let aspect = frames_dir
            .as_ref()
            .and_then(|f| f.load(0).ok())
            .map_or(1.0, |f| aspect_for(&options, &f));
        let load = |i: usize| frames_dir.as_ref().and_then(|f| f.load(i).ok());
        let path = write_report(
            dir,
            "accom extract: what became of each frame",
            &why,
            &notes,
            &ReportFrames {
                records: &extraction.records,
                aspect,
                load: &load,
                overlay: extraction.overlay.as_ref(),
            },
        )
        .map_err(bad)?;
        say!("report: {}", path.display());
    }
    let mixed: Vec<String> = extraction
        .records
        .iter()
        .filter(|r| r.verdict.detail.code() == "frame_size_differs")
        .take(3)
        .map(|r| {
            format!(
                "frame {} ({}): {}",
                r.frame,
                r.file,
                r.verdict.detail.describe()
            )
        })
        .collect();
    if !mixed.is_empty() {
        return Err(CliError::bad_input(format!(
            "the clip holds frames of another size, marked `unreadable`: {}",
            mixed.join("; ")
        )));
    }
    if !extraction.unreadable.is_empty() {
        return Err(CliError::failed(format!(
            "{} frames could not be read (listed above); FRAMES.csv marks them `unreadable`",
            extraction.unreadable.len()
        )));
    }
    let readable = extraction.records.len() - extraction.unreadable.len();
    let with_pupil = extraction
        .records
        .iter()
        .filter(|r| r.detection.is_some_and(|d| d.pupil.is_some()))
        .count();
    if readable > 0 && with_pupil == 0 {
        return Err(CliError::failed(format!(
            "no pupil in any of the {readable} frames (FRAMES.csv marks them `blink`): is this \
             autorefractor video of an open eye, from the instrument calibrated? \
             `--explain DIR` shows what was searched"
        )));
    }
    Ok(())
}

/// A clip of another size than the calibration's frames is another instrument or capture.
fn check_size(
    frames: &ImageDir,
    calibration: Option<&Calibration>,
    path: Option<&Path>,
) -> Result<(), CliError> {
    let (Some(c), Some(path)) = (calibration.and_then(|c| c.capture), path) else {
        return Ok(());
    };
    let first = frames.load(0).map_err(|e| bad(e.into()))?;
    if (first.width, first.height) != (c.width_px, c.height_px) {
        return Err(bad(ExtractError::NotCalibratedSize {
            path: frames.entries()[0].path.clone(),
            size: (first.width, first.height),
            calibration: path.to_path_buf(),
            calibrated: (c.width_px, c.height_px),
        }));
    }
    Ok(())
}

/// What differs between the clip and the calibration's instrument.
fn appearance_notes(
    extraction: &Extraction,
    frames: Option<&ImageDir>,
    options: &ExtractOptions,
) -> Vec<String> {
    let (Some(model), Some(frames)) = (
        options
            .calibration
            .as_ref()
            .and_then(|c| c.instrument.as_ref()),
        frames,
    ) else {
        return Vec::new();
    };
    let sample: Vec<_> = overlay_sample(frames.len())
        .into_iter()
        .filter_map(|i| frames.load(i).ok())
        .collect();
    let Some(first) = sample.first() else {
        return Vec::new();
    };
    let detections: Vec<_> = extraction
        .records
        .iter()
        .filter_map(|r| r.detection)
        .collect();
    let clip = ClipAppearance::of(&detections, &sample, aspect_for(options, first), model);
    model.compare(&clip)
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
            let path = dir.join(overlay_name(record));
            write_overlay(&path, &frame, record, aspect_for(options, &frame)).map_err(|e| {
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
        say!("error: {error}");
    }
    let n = extraction.records.len();
    let valid = extraction.records.iter().filter(|r| r.valid()).count();
    say!(
        "{n} frames in {seconds:.1} s ({:.0} frames/s): {valid} valid ({:.1} %); static overlay mask {} px",
        n as f64 / seconds.max(1e-9),
        100.0 * valid as f64 / n.max(1) as f64,
        extraction.masked_pixels()
    );
    say!("verdicts: {}", explain(&extraction.records, 0).summary());
    println!("{}", out.display());
}

//! `accom calibrate`: learn an instrument and fit ring size → refraction and pixels → mm
//! from a recording with known values.

use std::path::PathBuf;

use accom::base::file_error::FileError;
use accom::extract::ExtractError;
use accom::extract::calibrate::{calibrate, load_clip};
use accom::extract::explain::{ReportFrames, explain, write_report};
use accom::extract::truth::{TrialLenses, VERTEX_MM_RANGE, read_truth};
use accom::hardware::camera::image_dir::ImageDir;

use super::{CliError, within};

#[derive(Debug, clap::Args)]
pub(super) struct CalibrateArgs {
    /// Frames of a calibration recording (trial lenses or a model eye).
    #[arg(long)]
    frames: PathBuf,
    /// TRUTH.csv: frame,refraction_d,pupil_mm (either value may be empty); or
    /// frame,trial_lens_d,pupil_mm with the trial lens's power, converted with --vertex-mm.
    #[arg(long)]
    truth: PathBuf,
    /// Distance of the trial lens from the cornea, for a TRUTH.csv of `trial_lens_d`: the
    /// ocular refraction is −F/(1 − d·F) plus --base-refraction-d (docs/extraction.md).
    #[arg(long, value_parser = within(VERTEX_MM_RANGE.0, VERTEX_MM_RANGE.1))]
    vertex_mm: Option<f64>,
    /// The eye's own refraction with no trial lens (0 for a model eye or an emmetrope).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = within(-20.0, 20.0), requires = "vertex_mm")]
    base_refraction_d: f64,
    /// Calibration TOML to write (what `accom extract --calibration` reads).
    #[arg(long)]
    out: PathBuf,
    /// Frame rate when the directory has no timestamps.csv (stored in the calibration).
    #[arg(long)]
    fps: Option<f64>,
    /// Pixel width over height; checked against the rings across the trial lenses (default:
    /// estimated from them when precise, else 10/11 for 720×480 and 1 otherwise).
    #[arg(long)]
    pixel_aspect: Option<f64>,
    /// Write a report of why frames were rejected, with example overlays, into this directory.
    #[arg(long)]
    explain: Option<PathBuf>,
}

fn bad(e: ExtractError) -> CliError {
    match e {
        ExtractError::File(FileError::Write { .. }) | ExtractError::NotEnough { .. } => {
            CliError::failed(e.to_string())
        }
        other => CliError::bad_input(other.to_string()),
    }
}

pub(super) fn run(args: CalibrateArgs) -> Result<(), CliError> {
    super::check_clip_options(args.fps, args.pixel_aspect)?;
    let fps = args.fps.unwrap_or(30.0);
    let dir = ImageDir::open(&args.frames, Some(fps)).map_err(|e| bad(e.into()))?;
    let lenses = args.vertex_mm.map(|vertex_mm| TrialLenses {
        vertex_mm,
        base_refraction_d: args.base_refraction_d,
    });
    let truth = read_truth(&args.truth, Some(dir.len()), lenses).map_err(bad)?;
    say!("reading {} frames…", dir.len());
    let frames = load_clip(&dir).map_err(bad)?;
    say!("calibrating…");
    let outcome = match calibrate(&frames, &truth, args.pixel_aspect, Some(fps)) {
        Ok(o) => o,
        Err(e @ ExtractError::NotEnough { .. }) => {
            // Say why: what became of the frames TRUTH.csv lists.
            let records = accom::extract::pipeline::extract_frames(
                &frames,
                &accom::extract::pipeline::ExtractOptions {
                    pixel_aspect: args.pixel_aspect,
                    ..Default::default()
                },
            );
            let listed: Vec<_> = truth
                .iter()
                .filter_map(|t| records.get(t.frame).cloned())
                .collect();
            let why = explain(&listed, 6);
            if let Some(report_dir) = &args.explain {
                let aspect = args.pixel_aspect.unwrap_or_else(|| {
                    accom::extract::pixel_aspect_for(frames[0].1.width, frames[0].1.height)
                });
                let load = |i: usize| frames.get(i).map(|f| f.1.clone());
                let report = write_report(
                    report_dir,
                    "accom calibrate: why frames were not usable",
                    &explain(&records, 6),
                    &[],
                    &ReportFrames {
                        records: &records,
                        aspect,
                        load: &load,
                        overlay: None,
                    },
                )
                .map_err(bad)?;
                say!("report: {}", report.display());
            }
            return Err(CliError::failed(format!(
                "{e}\nof the {} frames in {}: {}{}",
                listed.len(),
                args.truth.display(),
                why.summary(),
                if args.explain.is_none() {
                    "\n(`--explain DIR` writes overlays of these frames and a report)"
                } else {
                    ""
                }
            )));
        }
        Err(e) => return Err(bad(e)),
    };
    let fit = &outcome.fit;
    fit.save(&args.out).map_err(bad)?;
    let c = &fit.calibration;
    let a = &outcome.aspect;
    say!(
        "pixel aspect {:.4} ({}){}{}",
        a.used,
        a.source.as_str(),
        a.from_rings.map_or(String::new(), |(r, se)| format!(
            "; the rings imply {r:.4} ± {se:.4}"
        )),
        a.from_pupils
            .map_or(String::new(), |p| format!("; round pupils at {p:.4}"))
    );
    say!(
        "ring diameter = {:.3} px {:+.4} px/D × refraction, from {} frames over {:+.2}..{:+.2} D; \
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
    say!("refraction_d  frames  mean_diameter_px  sd_px  residual_d");
    for l in &fit.levels {
        say!(
            "{:>+12.3}  {:>6}  {:>16.3}  {:>5.3}  {:>+10.4}",
            l.refraction_d,
            l.frames,
            l.mean_diameter_px,
            l.sd_diameter_px,
            l.residual_d
        );
    }
    say!(
        "pupil: {:.3} px/mm from {} frames (RMS {:.4} mm); {} frames rejected by the extractor",
        c.px_per_mm,
        fit.pupil_frames,
        fit.pupil_rms_mm,
        fit.rejected_frames
    );
    if let Some(i) = &c.instrument {
        say!(
            "instrument: pupils searched {:.0}–{:.0} px, rings {:.0}–{:.0} px (ridge {:.3} above the pupil){}{}; \
             overlay {} px",
            i.pupil_search_diameter_px.0,
            i.pupil_search_diameter_px.1,
            i.ring_search_diameter_px.0,
            i.ring_search_diameter_px.1,
            i.ring_prominence,
            i.ghost.map_or(String::new(), |g| format!(
                "; ghost ring {:.1} px (± {:.2})",
                g.diameter_px, g.scatter_px
            )),
            i.field_stop.map_or(String::new(), |f| format!(
                "; field stop r {:.0} px at ({:.0}, {:.0})",
                f.r, f.cx, f.cy
            )),
            i.overlay.as_ref().map_or(0, |o| o.count())
        );
    }
    let why = explain(&outcome.records, 6);
    say!("verdicts: {}", why.summary());
    for w in outcome.warnings.iter().chain(&fit.warnings) {
        say!("warning: {w}");
    }
    if let Some(report_dir) = &args.explain {
        let load = |i: usize| frames.get(i).map(|f| f.1.clone());
        let report = write_report(
            report_dir,
            "accom calibrate: verdicts on the calibration recording",
            &why,
            &[],
            &ReportFrames {
                records: &outcome.records,
                aspect: a.used,
                load: &load,
                overlay: fit
                    .calibration
                    .instrument
                    .as_ref()
                    .and_then(|i| i.overlay.as_ref()),
            },
        )
        .map_err(bad)?;
        say!("report: {}", report.display());
    }
    println!("{}", args.out.display());
    Ok(())
}

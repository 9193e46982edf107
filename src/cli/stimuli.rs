//! `accom stimuli build SPEC.toml [--out DIR]` and `accom stimuli report [--out DIR]`.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use accom::optics::method::Method;
use accom::optics::spectral::KernelBudget;
use accom::plot::{Panel, Series, line_panels};
use accom::render::defaults::DEFAULT_PSI;
use accom::render::report::{self, EdgeRow};
use accom::stimuli::{
    Manifest, Progress, StimulusSpec, build, contact_sheet, kernel_model_markdown,
    kernel_model_table,
};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct StimuliArgs {
    #[command(subcommand)]
    action: StimuliAction,
}

#[derive(Debug, Subcommand)]
enum StimuliAction {
    /// Build (or bring up to date) a stimulus set: 16-bit linear PNGs and manifest.json.
    Build {
        /// The stimulus-set spec (stimuli/*.toml).
        spec: PathBuf,
        /// Output directory (default: stimuli/<set name>/ beside the spec).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Compute the eye's kernels with the full model (the finest wavelength sampling)
        /// instead of the fewest samples within the spec's `kernel_error_grey`.
        #[arg(long)]
        exact: bool,
    },
    /// Fig. 5 of the study (edge error against defocus) and the solvers' speed against
    /// error; with --set, the contact sheet of each built set instead.
    Report {
        /// A stimulus-set spec whose built set (beside it) gets a contact sheet (every
        /// image, labelled with what it renders and its retinal error, in
        /// OUT/<set>-contact-sheet.png) and the table of its kernel models against the
        /// full model (OUT/<set>-kernel-models.csv and .md). Repeatable; only these are
        /// written.
        #[arg(long, value_name = "SPEC.toml")]
        set: Vec<PathBuf>,
        /// Where to write the figures and tables.
        #[arg(long, default_value = "stimuli/report")]
        out: PathBuf,
        /// Rig whose display and primaries to use (default: the study rig, built in).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// The eye's pupil diameter.
        #[arg(long, default_value_t = 6.0, value_parser = super::within(1.0, 10.0))]
        pupil_mm: f64,
        /// Size of the textured plane of the speed table (the study's: 1920x1080).
        #[arg(long, default_value = "1920x1080")]
        size: String,
        /// Iterations of the long run that defines the converged objective.
        #[arg(long, default_value_t = 1000, value_parser = super::count_within(1, 1_000_000))]
        converged_iterations: usize,
        /// Step of the edge-error defocus grid from −2 to +2 D (the study's: 0.1).
        #[arg(long, default_value_t = 0.1, value_parser = super::within(0.01, 1.0))]
        defocus_step: f64,
        /// Only the edge-error figure.
        #[arg(long)]
        skip_speed: bool,
    },
}

pub(super) fn run(args: StimuliArgs) -> Result<(), CliError> {
    match args.action {
        StimuliAction::Build { spec, out, exact } => run_build(&spec, out, exact),
        StimuliAction::Report { out, set, .. } if !set.is_empty() => run_sheets(&out, &set),
        StimuliAction::Report {
            out,
            set: _,
            rig,
            pupil_mm,
            size,
            converged_iterations,
            defocus_step,
            skip_speed,
        } => run_report(
            &out,
            rig.as_deref(),
            pupil_mm,
            &size,
            converged_iterations,
            defocus_step,
            skip_speed,
        ),
    }
}

/// Where `stimuli build SPEC` puts the set by default: `<set name>/` beside the spec.
fn default_set_dir(spec_path: &Path, spec: &StimulusSpec) -> PathBuf {
    spec_path
        .parent()
        .unwrap_or(Path::new("."))
        .join(&spec.name)
}

fn run_sheets(out: &Path, specs: &[PathBuf]) -> Result<(), CliError> {
    std::fs::create_dir_all(out)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", out.display())))?;
    for spec_path in specs {
        let spec = StimulusSpec::load(spec_path).map_err(|e| CliError::bad_input(e.to_string()))?;
        let path = out.join(format!("{}-contact-sheet.png", spec.name));
        let set_dir = default_set_dir(spec_path, &spec);
        let sheet = contact_sheet(&set_dir, &path).map_err(|e| CliError::failed(e.to_string()))?;
        println!(
            "{}: {} images on a {}×{} sheet, {}",
            spec.name,
            sheet.images,
            sheet.width_px,
            sheet.height_px,
            path.display()
        );
        // The sheet has read the manifest, so it is there.
        let manifest = Manifest::load(&set_dir.join("manifest.json"))
            .map_err(|e| CliError::failed(e.to_string()))?
            .ok_or_else(|| CliError::failed(format!("{} has no manifest", set_dir.display())))?;
        let spinner = ProgressBar::new_spinner();
        spinner.set_message(format!(
            "{}: kernels with the chosen and the full model",
            spec.name
        ));
        spinner.enable_steady_tick(std::time::Duration::from_millis(200));
        let rows =
            kernel_model_table(&spec, &manifest).map_err(|e| CliError::failed(e.to_string()))?;
        spinner.finish_and_clear();
        let stem = out.join(format!("{}-kernel-models", spec.name));
        write(
            &stem.with_extension("csv"),
            &accom::base::table::write_rows(&rows),
        )?;
        let markdown = kernel_model_markdown(&spec.name, &rows);
        write(&stem.with_extension("md"), &markdown)?;
        println!(
            "{}: {}",
            stem.with_extension("md").display(),
            markdown.lines().last().unwrap_or_default()
        );
    }
    Ok(())
}

fn run_build(spec_path: &Path, out: Option<PathBuf>, exact: bool) -> Result<(), CliError> {
    let mut spec = StimulusSpec::load(spec_path).map_err(|e| CliError::bad_input(e.to_string()))?;
    if exact {
        spec.kernel_budget = KernelBudget::Exact;
    }
    let out = out.unwrap_or_else(|| default_set_dir(spec_path, &spec));
    let bar = Mutex::new(None::<ProgressBar>);
    let progress = |p: Progress| {
        let mut bar = bar.lock().unwrap_or_else(|e| e.into_inner());
        match p {
            Progress::Planned { total, up_to_date } => {
                let b = ProgressBar::new((total - up_to_date) as u64);
                b.set_style(
                    ProgressStyle::with_template(
                        "{bar:40} {pos}/{len} images, {elapsed} ({eta} left) {msg}",
                    )
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
                );
                if up_to_date > 0 {
                    b.println(format!("{up_to_date} of {total} images are up to date"));
                }
                *bar = Some(b);
            }
            Progress::Finished { id, seconds } => {
                if let Some(b) = bar.as_ref() {
                    b.set_message(format!("{id} ({seconds:.1} s)"));
                    b.inc(1);
                }
            }
        }
    };
    let summary = build(&spec, &out, &progress).map_err(|e| CliError::failed(e.to_string()))?;
    if let Some(b) = bar.into_inner().unwrap_or_else(|e| e.into_inner()) {
        b.finish_and_clear();
    }
    println!(
        "{}: built {} images, {} up to date, in {:.1} s; manifest {}",
        out.display(),
        summary.built.len(),
        summary.up_to_date.len(),
        summary.seconds,
        out.join("manifest.json").display()
    );
    Ok(())
}

fn parse_size(text: &str) -> Result<(usize, usize), CliError> {
    let (w, h) = text.split_once('x').ok_or_else(|| {
        CliError::bad_input(format!("--size must look like 1920x1080, got {text:?}"))
    })?;
    match (w.parse::<usize>(), h.parse::<usize>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(CliError::bad_input(format!(
            "--size must look like 1920x1080, got {text:?}"
        ))),
    }
}

fn write(path: &Path, text: &str) -> Result<(), CliError> {
    std::fs::write(path, text)
        .map_err(|e| CliError::failed(format!("cannot write {}: {e}", path.display())))
}

fn run_report(
    out: &Path,
    rig_path: Option<&Path>,
    pupil_mm: f64,
    size: &str,
    converged_iterations: usize,
    defocus_step: f64,
    skip_speed: bool,
) -> Result<(), CliError> {
    let (w, h) = parse_size(size)?;
    if !(defocus_step > 0.0 && defocus_step <= 2.0) {
        return Err(CliError::bad_input("--defocus-step must be in (0, 2] D"));
    }
    let steps = (2.0 / defocus_step).round() as i32;
    let viewing = super::rig_viewing(rig_path, pupil_mm)?;
    std::fs::create_dir_all(out)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", out.display())))?;
    let spinner = ProgressBar::new_spinner();
    spinner.set_message("edge error against defocus (Fig. 5)");
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let defocus: Vec<f64> = (-steps..=steps)
        .map(|i| f64::from(i) * 2.0 / f64::from(steps))
        .collect();
    let rows = report::edge_error(&viewing, &defocus, DEFAULT_PSI, 3000)
        .map_err(|e| CliError::failed(e.to_string()))?;
    write(&out.join("edge_error.csv"), &report::edge_error_csv(&rows))?;
    plot_edge_error(&out.join("edge_error.png"), &rows)?;
    for problem in report::check_fig5_shape(&rows) {
        spinner.println(format!("warning: {problem}"));
    }
    if !skip_speed {
        spinner.set_message(format!("speed against error on a {w}×{h} textured plane"));
        let speed = report::speed_table(
            &viewing,
            h,
            w,
            &[1.4, -1.4],
            DEFAULT_PSI,
            converged_iterations,
        )
        .map_err(|e| CliError::failed(e.to_string()))?;
        write(&out.join("speed_error.csv"), &report::speed_csv(&speed))?;
        write(
            &out.join("speed_error.md"),
            &report::speed_markdown(&speed, h, w, DEFAULT_PSI),
        )?;
    }
    spinner.finish_and_clear();
    println!("wrote {}", out.display());
    for name in [
        "edge_error.csv",
        "edge_error.png",
        "edge_error.svg",
        "speed_error.csv",
        "speed_error.md",
    ] {
        if out.join(name).exists() {
            println!("  {name}");
        }
    }
    Ok(())
}

fn plot_edge_error(path: &Path, rows: &[EdgeRow]) -> Result<(), CliError> {
    let colours = [
        plotters::style::RGBColor(200, 30, 30),
        plotters::style::RGBColor(30, 140, 40),
        plotters::style::RGBColor(30, 60, 200),
    ];
    let y_max = rows.iter().map(|r| r.rms_error).fold(0.0, f64::max) * 1.1;
    let panels: Vec<Panel> = [Method::Conventional, Method::Chromablur]
        .iter()
        .map(|&method| Panel {
            title: match method {
                Method::Conventional => "Conventional (defocus only)".into(),
                _ => "ChromaBlur (defocus + LCA)".into(),
            },
            series: ["R", "G", "B"]
                .iter()
                .zip(colours)
                .map(|(p, colour)| {
                    Series::line(
                        format!("{p} primary"),
                        rows.iter()
                            .filter(|r| r.method == method && r.primary == *p)
                            .map(|r| (r.defocus_d, r.rms_error))
                            .collect(),
                        colour,
                    )
                })
                .collect(),
        })
        .collect();
    line_panels(
        path,
        &panels,
        "defocus (D), positive nearer",
        "RMS retinal error (0..1)",
        y_max.max(1e-3),
    )
    .map(drop)
    .map_err(|e| CliError::failed(e.to_string()))
}

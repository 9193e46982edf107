//! Command-line front end: one file per subcommand; arguments and printing only.

/// A message for the person at the terminal (progress, a summary, a note, a warning), on
/// stderr unless `-q` asked for errors only. Results stay on stdout; errors are printed
/// by `main` whatever the flags.
macro_rules! say {
    ($($arg:tt)*) => {
        if !$crate::cli::quiet() {
            eprintln!($($arg)*);
        }
    };
}

mod archive;
mod calibrate;
mod camera;
mod completions;
#[cfg(feature = "window")]
mod display;
mod export;
mod extract;
mod huge_pages;
mod lens;
mod man;
mod monitor;
mod psf;
mod render;
mod replay;
mod run;
mod signals;
mod sim_frames;
mod sim_lens;
mod simulate_study;
mod solve;
mod stimuli;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use clap::{Parser, Subcommand};

use accom::hardware::rig::RigError;
use accom::hardware::{DeviceError, DeviceErrorKind};
use accom::render::defaults::{
    DEFAULT_ITERATIONS, DEFAULT_PSI, DEFAULT_TOLERANCE, MAX_ITERATIONS, PSI_RANGE, RHO_RANGE,
    TOLERANCE_RANGE,
};

/// `--version`: the package version, the git revision it was built from and the cargo
/// features built in (a lab reports all three with its data).
const LONG_VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (git ",
    env!("ACCOM_GIT_REVISION"),
    "; features: ",
    env!("ACCOM_FEATURES"),
    ")"
);

#[derive(Debug, Parser)]
#[command(
    name = "accom",
    version = LONG_VERSION,
    about = "Lab controller for accommodation studies"
)]
pub(crate) struct Cli {
    /// More messages on the terminal: -v progress notes (info), -vv debug details (for a
    /// session, every lens exchange). Overrides ACCOM_LOG.
    #[arg(short, long, global = true, action = clap::ArgAction::Count, conflicts_with = "quiet")]
    verbose: u8,
    /// Only errors on the terminal: no progress, notes, warnings or summaries (results a
    /// command prints on stdout, such as a session's folder, stay).
    #[arg(short, long, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Talk to the Optotune Lens Driver 4 (or its emulator).
    Lens(lens::LensArgs),
    /// Run the Lens Driver 4 emulator on a pseudo-terminal until Ctrl-C.
    SimLens(sim_lens::SimLensArgs),
    /// A pixel-integrated wave-optics PSF as .npy.
    Psf(psf::PsfArgs),
    /// Solve min Σ((k∗D)−I)² + ψ·TV(D), 0 ≤ D ≤ 1, on .npy arrays; prints the objective.
    Solve(solve::SolveArgs),
    /// Render one stimulus from an image.
    Render(render::RenderArgs),
    /// Build stimulus sets, or the stimulus report.
    Stimuli(stimuli::StimuliArgs),
    /// Run a session: a protocol on a rig (or the simulated rig), or resume one.
    Run(run::RunArgs),
    /// Check a recorded session against a rig: schedule, flips and lens sets.
    Replay(replay::ReplayArgs),
    /// Per-trial traces, summaries and plots from extracted sessions.
    Export(export::ExportArgs),
    /// Per-frame pupil and refraction from autorefractor frames or video → FRAMES.csv.
    Extract(extract::ExtractArgs),
    /// Pack a session's frames into one lossless file (SESSION/frames.tiff), verified.
    Archive(archive::ArchiveArgs),
    /// Fit ring size → refraction and pixels → mm from frames with known values.
    Calibrate(calibrate::CalibrateArgs),
    /// Write a clip of the simulated autorefractor, with ground truth.
    SimFrames(sim_frames::SimFramesArgs),
    /// A study of simulated subjects drawn from a population, exported, and the power of
    /// studies of other sizes (no devices, no video: minutes, not hours).
    SimulateStudy(simulate_study::SimulateStudyArgs),
    /// Find the capture device and check that it records at its rate without drops.
    Camera(camera::CameraArgs),
    /// Check and calibrate the stimulus display: monitors, test patterns, LUT.
    #[cfg(feature = "window")]
    Display(display::DisplayArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(completions::CompletionsArgs),
    /// Write the manual pages (accom.1 and one per subcommand).
    Man(man::ManArgs),
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum BoundaryArg {
    Circular,
    Replicate,
}

impl BoundaryArg {
    /// The library's default ([`accom::render::defaults::DEFAULT_BOUNDARY`]), for every
    /// command that takes `--boundary`.
    pub fn default_value() -> BoundaryArg {
        match accom::render::defaults::DEFAULT_BOUNDARY {
            accom::render::conv::Boundary::Circular => BoundaryArg::Circular,
            accom::render::conv::Boundary::Replicate => BoundaryArg::Replicate,
        }
    }
}

impl From<BoundaryArg> for accom::render::conv::Boundary {
    fn from(b: BoundaryArg) -> Self {
        match b {
            BoundaryArg::Circular => accom::render::conv::Boundary::Circular,
            BoundaryArg::Replicate => accom::render::conv::Boundary::Replicate,
        }
    }
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum TvArg {
    Anisotropic,
    Isotropic,
}

/// The solver's weights and limits, shared by `accom solve` and `accom render` (one set
/// of defaults: `accom::render::defaults`).
#[derive(Debug, clap::Args)]
pub(crate) struct SolverParams {
    /// TV weight ψ (Tikhonov: the weight of its gradient prior).
    #[arg(long, default_value_t = DEFAULT_PSI, value_parser = within(PSI_RANGE.0, PSI_RANGE.1))]
    pub psi: f64,
    /// ADMM's starting penalty ρ [default: 10·ψ, at least 0.002·max|K̂|²].
    #[arg(long, value_parser = within(RHO_RANGE.0, RHO_RANGE.1))]
    pub rho: Option<f64>,
    /// Iteration cap; ADMM stops earlier when its certified gap meets --tolerance.
    #[arg(long, default_value_t = DEFAULT_ITERATIONS, value_parser = count_within(1, MAX_ITERATIONS))]
    pub iters: usize,
    /// ADMM stops when its certified gap to the optimum is at most this fraction of the
    /// optimum (and a tenth of the way from showing the target to the optimum).
    #[arg(long, default_value_t = DEFAULT_TOLERANCE, value_parser = within(TOLERANCE_RANGE.0, TOLERANCE_RANGE.1))]
    pub tolerance: f64,
    /// Keep ρ fixed and do not over-relax (plain ADMM), instead of balancing ρ against the
    /// residuals with α = 1.6.
    #[arg(long)]
    pub fixed_rho: bool,
    /// Total variation: isotropic (√(dx²+dy²)) or anisotropic (|dx|+|dy|).
    #[arg(long, value_enum, default_value_t = TvArg::Isotropic)]
    pub tv: TvArg,
}

impl SolverParams {
    /// ADMM's options from the command line: the library's defaults unless given.
    pub(crate) fn admm_options(&self) -> accom::render::admm::AdmmOptions {
        let defaults = accom::render::admm::AdmmOptions::default();
        accom::render::admm::AdmmOptions {
            rho: self.rho,
            max_iterations: self.iters,
            tolerance: self.tolerance,
            adaptive_rho: !self.fixed_rho,
            relaxation: if self.fixed_rho {
                1.0
            } else {
                defaults.relaxation
            },
            ..defaults
        }
    }
}

impl From<TvArg> for accom::render::tv::TvKind {
    fn from(t: TvArg) -> Self {
        match t {
            TvArg::Anisotropic => accom::render::tv::TvKind::Anisotropic,
            TvArg::Isotropic => accom::render::tv::TvKind::Isotropic,
        }
    }
}

/// What a device check (`accom camera test`, `accom display test`) opens and how long it
/// runs.
#[derive(Debug, clap::Args)]
pub(crate) struct DeviceCheck {
    /// The rig file whose device to check.
    #[arg(long)]
    pub rig: std::path::PathBuf,
    /// How long the check runs, s (the display's patterns: each pattern).
    #[arg(long, default_value_t = 10.0, value_parser = within(0.1, 3600.0))]
    pub seconds: f64,
}

/// A clap parser for a number in `[lo, hi]`: anything else (NaN included) is refused with
/// the range, exit code 2, before the command starts.
pub(crate) fn within(
    lo: f64,
    hi: f64,
) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync {
    move |text| match text.trim().parse::<f64>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("must be a number from {lo} to {hi}")),
    }
}

/// A clap parser for a whole number in `[lo, hi]`.
pub(crate) fn count_within(
    lo: usize,
    hi: usize,
) -> impl Fn(&str) -> Result<usize, String> + Clone + Send + Sync {
    move |text| match text.trim().parse::<usize>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("must be a whole number from {lo} to {hi}")),
    }
}

/// A failed command: its message and exit code.
pub(crate) struct CliError {
    pub code: i32,
    pub message: String,
}

impl CliError {
    pub(crate) fn bad_input(message: impl Into<String>) -> Self {
        CliError {
            code: 2,
            message: message.into(),
        }
    }

    pub(crate) fn failed(message: impl Into<String>) -> Self {
        CliError {
            code: 1,
            message: message.into(),
        }
    }
}

impl From<DeviceError> for CliError {
    fn from(error: DeviceError) -> Self {
        // A value outside the device's range is bad input; the rest is the work failing.
        let code = if error.kind() == DeviceErrorKind::OutOfRange {
            2
        } else {
            1
        };
        CliError {
            code,
            message: error.to_string(),
        }
    }
}

impl From<RigError> for CliError {
    fn from(error: RigError) -> Self {
        match error {
            RigError::Device(e) => e.into(),
            other => CliError::bad_input(other.to_string()),
        }
    }
}

/// Whether `-q` was given: only errors on the terminal.
static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub(crate) fn quiet() -> bool {
    QUIET.load(std::sync::atomic::Ordering::Relaxed)
}

pub(crate) fn run(cli: Cli) -> Result<(), CliError> {
    QUIET.store(cli.quiet, std::sync::atomic::Ordering::Relaxed);
    signals::raise_open_file_limit();
    if matches!(
        cli.command,
        Command::Solve(_) | Command::Render(_) | Command::Stimuli(_)
    ) {
        huge_pages::enable();
    }
    match cli.command {
        Command::Lens(args) => lens::run(args),
        Command::SimLens(args) => sim_lens::run(args),
        Command::Psf(args) => psf::run(args),
        Command::Solve(args) => solve::run(args),
        Command::Render(args) => render::run(args),
        Command::Stimuli(args) => stimuli::run(args),
        Command::Run(args) => run::run(args),
        Command::Export(args) => export::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Extract(args) => extract::run(args),
        Command::Archive(args) => archive::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::SimFrames(args) => sim_frames::run(args),
        Command::SimulateStudy(args) => simulate_study::run(args),
        Command::Camera(args) => camera::run(args),
        #[cfg(feature = "window")]
        Command::Display(args) => display::run(args),
        Command::Completions(args) => completions::run(args),
        Command::Man(args) => man::run(args),
    }
}

/// The frame-rate and pixel-aspect options that `calibrate` and `extract` share, checked
/// before anything is read.
pub(crate) fn check_clip_options(
    fps: Option<f64>,
    pixel_aspect: Option<f64>,
) -> Result<(), CliError> {
    if let Some(f) = fps
        && !(f.is_finite() && (1.0..=1000.0).contains(&f))
    {
        return Err(CliError::bad_input(format!(
            "--fps must be a number from 1 to 1000, got {f}"
        )));
    }
    if let Some(a) = pixel_aspect
        && !(a.is_finite() && (0.5..=2.0).contains(&a))
    {
        return Err(CliError::bad_input(format!(
            "--pixel-aspect must be a number from 0.5 to 2, got {a}"
        )));
    }
    Ok(())
}

/// The viewing geometry of a rig's display at `pupil_mm`: the rig file's, or the built-in
/// study rig's when no file is named.
pub(crate) fn rig_viewing(
    rig_path: Option<&std::path::Path>,
    pupil_mm: f64,
) -> Result<accom::render::methods::Viewing, CliError> {
    let (rig, name) = match rig_path {
        Some(path) => (
            accom::hardware::rig::Rig::load(path)?,
            path.display().to_string(),
        ),
        None => (
            accom::hardware::rig::Rig::study(),
            "the study rig".to_string(),
        ),
    };
    let display = rig.display.ok_or_else(|| {
        CliError::bad_input(format!(
            "{name} has no [display] section; add one (see docs/design.md §6)"
        ))
    })?;
    Ok(accom::render::methods::Viewing::new(
        display.pitch_arcmin,
        pupil_mm,
        display.primaries.clone(),
        display.primaries[display.reference_primary].mean_nm(),
    ))
}

/// The progress bar on the terminal, if one is drawn: log lines are written around it.
static ACTIVE_BAR: std::sync::Mutex<Option<indicatif::ProgressBar>> = std::sync::Mutex::new(None);

/// stderr for log lines: hides the progress bar while a line is written (otherwise the
/// bar's redraw overwrites it), then draws it again.
struct AroundTheBar;

impl std::io::Write for AroundTheBar {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let bar = ACTIVE_BAR.lock().ok().and_then(|b| b.clone());
        match bar {
            Some(bar) => bar.suspend(|| std::io::stderr().write(buf)),
            None => std::io::stderr().write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// The log level: -q errors only, -v info, -vv debug; else `ACCOM_LOG` (a tracing filter,
/// e.g. `debug`), else warnings.
fn log_filter(cli: &Cli) -> tracing_subscriber::EnvFilter {
    let level = match (cli.quiet, cli.verbose) {
        (true, _) => Some("error"),
        (false, 0) => None,
        (false, 1) => Some("info"),
        (false, _) => Some("debug"),
    };
    match level {
        Some(level) => tracing_subscriber::EnvFilter::new(level),
        None => tracing_subscriber::EnvFilter::try_from_env("ACCOM_LOG")
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
    }
}

/// Logs to stderr, around the progress bar; `-vv` or `ACCOM_LOG=debug` shows every lens
/// exchange.
pub(crate) fn init_logging(cli: &Cli) {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(log_filter(cli))
        .with_writer(|| AroundTheBar)
        .try_init();
}

/// The access a command that reads `session` (and writes only to `out`, when given) holds
/// while it runs: the session's lock, or on a medium it cannot write, none (said on the
/// terminal). On such a medium the command needs `out`: its default is inside the session.
pub(crate) fn read_access(
    session: &accom::record::session_dir::SessionDir,
    what: &str,
    out: Option<&std::path::Path>,
) -> Result<accom::record::lock::ReadAccess, CliError> {
    use accom::record::lock::ReadAccess;
    let access = ReadAccess::acquire(session, what).map_err(|e| CliError::failed(e.to_string()))?;
    if let ReadAccess::ReadOnly { reason, .. } = &access {
        if out.is_none() {
            return Err(CliError::bad_input(format!(
                "{} cannot be written ({reason}); its results would go inside it: say where \
                 they go with --out",
                session.root().display()
            )));
        }
        say!(
            "note: {} cannot be written ({reason}); it is read without its lock (no run can \
             be writing it)",
            session.root().display()
        );
    }
    Ok(access)
}

pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
    signals::interrupt_flag()
}

/// The exit code of a command that failed after a termination signal (128 + its number),
/// with the signal's name.
pub(crate) fn interrupted_by() -> Option<(i32, &'static str)> {
    signals::received()
}

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub(crate) fn count_bar(len: u64, unit: &str) -> indicatif::ProgressBar {
    let bar = if quiet() {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(len)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {unit}, {{elapsed}} ({{per_sec}}, {{eta}} left)"
        ))
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    if let Ok(mut active) = ACTIVE_BAR.lock() {
        *active = Some(bar.clone());
    }
    bar
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Options and subcommands under `command` that `--help` would show without a word.
    fn undocumented(command: &clap::Command, path: &str, found: &mut Vec<String>) {
        for arg in command.get_arguments() {
            let id = arg.get_id().as_str();
            if arg.is_hide_set() || id == "help" || id == "version" {
                continue;
            }
            if arg.get_help().is_none() && arg.get_long_help().is_none() {
                found.push(format!("{path} {id}"));
            }
        }
        for sub in command.get_subcommands() {
            let sub_path = format!("{path} {}", sub.get_name());
            if sub.get_about().is_none() && sub.get_name() != "help" {
                found.push(format!("{sub_path} (the subcommand)"));
            }
            undocumented(sub, &sub_path, found);
        }
    }

    #[test]
    fn every_option_and_subcommand_has_help_text() {
        let command = Cli::command();
        command.clone().debug_assert();
        let mut found = Vec::new();
        undocumented(&command, "accom", &mut found);
        assert!(found.is_empty(), "no help text: {found:#?}");
    }

    #[test]
    fn version_names_the_revision_and_the_features() {
        let version = Cli::command().render_version();
        assert!(version.contains(env!("CARGO_PKG_VERSION")), "{version}");
        assert!(version.contains("git "), "{version}");
        // This test binary is built with the default features at least.
        assert!(
            version.contains("features: ")
                && (cfg!(not(feature = "window")) || version.contains("window")),
            "{version}"
        );
    }
}

//! `accom simulate-study PROTOCOL.toml [--sim | --rig FILE] [--subjects N] [--seed N]
//! [--out DIR] [--studies N --compare A,B --power-subjects LIST --power-trials LIST]`:
//! a study of subjects drawn from a population, run without the rig's devices, exported,
//! and the power of studies of other sizes.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use accom::analysis::traces::ExportOptions;
use accom::session::locate::simulated_rig;
use accom::session::simulated_study::{SimulatedStudy, write_study};
use accom::session::start::prepare;

use super::CliError;
use super::run::session_error;

#[derive(Debug, Args)]
pub(super) struct SimulateStudyArgs {
    /// The protocol (an accommodation protocol: no forced choice, closed loop or
    /// steady-fixation start).
    protocol: PathBuf,
    /// The rig file whose [subject] the population is drawn around (default: the
    /// simulated rig `accom run --sim` uses).
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Subjects in the study.
    #[arg(long, default_value_t = 5, value_parser = super::count_within(2, 100))]
    subjects: usize,
    /// Seed of the population, the schedules and the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where the study's export, subjects.csv and power.csv go.
    #[arg(long, default_value = "simulated-study")]
    out: PathBuf,
    /// Simulated studies per size for power.csv (0: no power analysis).
    #[arg(long, default_value_t = 0, value_parser = super::count_within(0, 10_000))]
    studies: usize,
    /// The two conditions whose difference the power is for.
    #[arg(
        long,
        default_value = "defocus-plus-lca,defocus-only",
        value_name = "A,B"
    )]
    compare: String,
    /// Study sizes (subjects) for power.csv.
    #[arg(long, default_value = "3,5,8", value_name = "LIST")]
    power_subjects: String,
    /// Trials per subject in each cell (condition × change) of the two compared
    /// conditions, for power.csv.
    #[arg(long, default_value = "3,6,12", value_name = "LIST")]
    power_trials: String,
}

/// A comma-separated list of counts within `lo..=hi`.
fn counts(option: &str, text: &str, lo: usize, hi: usize) -> Result<Vec<usize>, CliError> {
    let bad = || {
        CliError::bad_input(format!(
            "{option} must be a comma-separated list of whole numbers from {lo} to {hi}, got \
             {text:?}"
        ))
    };
    let values: Vec<usize> = text
        .split(',')
        .map(|v| v.trim().parse::<usize>().map_err(|_| bad()))
        .collect::<Result<_, _>>()?;
    if values.is_empty() || values.iter().any(|v| !(lo..=hi).contains(v)) {
        return Err(bad());
    }
    Ok(values)
}

pub(super) fn run(args: SimulateStudyArgs) -> Result<(), CliError> {
    let power_subjects = counts("--power-subjects", &args.power_subjects, 2, 100)?;
    let power_trials = counts("--power-trials", &args.power_trials, 1, 200)?;
    let compare: Vec<&str> = args.compare.split(',').map(str::trim).collect();
    let [a, b] = compare[..] else {
        return Err(CliError::bad_input(format!(
            "--compare must be two condition names A,B, got {:?}",
            args.compare
        )));
    };
    let rig = match &args.rig {
        Some(rig) => rig.clone(),
        None => simulated_rig(&args.protocol).map_err(session_error)?,
    };
    let started = Instant::now();
    let prepared = prepare(&args.protocol, &rig, Some(args.seed)).map_err(session_error)?;
    let options = ExportOptions::default();
    let study = SimulatedStudy::new(&prepared, options).map_err(session_error)?;
    if args.studies > 0 {
        study.check_pair((a, b)).map_err(session_error)?;
    }
    let subjects = study
        .study(args.subjects, args.seed)
        .map_err(session_error)?;
    say!(
        "simulate-study: {} subjects × {} trials in {:.1} s",
        subjects.len(),
        prepared.schedule.len(),
        started.elapsed().as_secs_f64()
    );
    let power = if args.studies > 0 {
        let started = Instant::now();
        let rows = study
            .power(
                (a, b),
                &power_subjects,
                &power_trials,
                args.studies,
                args.seed,
            )
            .map_err(session_error)?;
        say!(
            "simulate-study: power from {} studies per size in {:.1} s",
            args.studies,
            started.elapsed().as_secs_f64()
        );
        rows
    } else {
        Vec::new()
    };
    let report = write_study(&args.out, &subjects, &power, &options).map_err(session_error)?;
    for row in &power {
        say!(
            "  {a} − {b} at {:+.1} D: {} subjects × {} trials per cell: power {:.2} (mean \
             difference {:+.3})",
            row.delta_d,
            row.subjects,
            row.trials_per_cell,
            row.power,
            row.mean_difference
        );
    }
    say!(
        "simulate-study: wrote {} files to {}",
        report.files.len(),
        args.out.display()
    );
    println!("{}", args.out.display());
    Ok(())
}

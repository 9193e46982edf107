//! The extractor on simulated instruments it has not seen: each seed draws an instrument
//! (`simulation::family`), calibrates on one subject's trial-lens recording the way
//! `accom calibrate` does, then measures other subjects on that instrument against their
//! ground truth: a usual session and a hard one (noisier, blurrier, more compressed, a
//! dimmer ring, a small pupil, lids over the ring, lashes, frequent saccades) by default.
//!
//! cargo run --release --example extract_accuracy -- [--seeds A..B] [--frames N]
//!     [--sessions usual,hard,...] [--write DIR]   (also write each clip as PNG frames
//!     with truth.csv)

use accom::simulation::evaluate::{Accuracy, RenderedClip, SessionKind, trial_instrument};
use accom::simulation::eye_clip::write_clip;

fn summary(label: &str, all: &[Accuracy]) {
    let n = all.len().max(1) as f64;
    let rms = |f: fn(&Accuracy) -> f64| (all.iter().map(|a| f(a).powi(2)).sum::<f64>() / n).sqrt();
    let worst = |f: fn(&Accuracy) -> f64| all.iter().map(f).fold(0.0, f64::max);
    let sum = |f: fn(&Accuracy) -> usize| all.iter().map(f).sum::<usize>();
    let good_rejected: f64 = all
        .iter()
        .map(|a| a.good_rejected_fraction * a.good_frames as f64)
        .sum();
    println!(
        "# {label}: {} clips: refraction RMS {:.4} D (worst clip {:.4}), pupil RMS {:.4} mm (worst {:.4}), \
         blink frames kept {} of {}, saccade frames kept {} of {}, good frames rejected {:.2} % of {} (worst clip {:.2} %)",
        all.len(),
        rms(|a| a.refraction_rms_d),
        worst(|a| a.refraction_rms_d),
        rms(|a| a.pupil_rms_mm),
        worst(|a| a.pupil_rms_mm),
        sum(|a| a.blink_kept),
        sum(|a| a.blink_frames),
        sum(|a| a.saccade_kept),
        sum(|a| a.saccade_frames),
        100.0 * good_rejected / sum(|a| a.good_frames).max(1) as f64,
        sum(|a| a.good_frames),
        100.0 * worst(|a| a.good_rejected_fraction)
    );
}

/// What to measure: which instruments, how long a session, which kinds of session.
#[derive(clap::Parser)]
struct Args {
    /// Instrument seeds, `A..B` (B excluded).
    #[arg(long, default_value = "0..20", value_parser = seed_range)]
    seeds: (u64, u64),
    /// Frames per session.
    #[arg(long, default_value_t = 600)]
    frames: usize,
    /// Session kinds, comma-separated.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "usual,hard")]
    sessions: Vec<Kind>,
    /// Also write each clip here as PNG frames with truth.csv.
    #[arg(long)]
    write: Option<std::path::PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Kind {
    Usual,
    Hard,
}

fn seed_range(text: &str) -> Result<(u64, u64), String> {
    let (a, b) = text.split_once("..").ok_or("give the seeds as A..B")?;
    let parse = |v: &str| v.parse::<u64>().map_err(|e| format!("{v}: {e}"));
    Ok((parse(a)?, parse(b)?))
}

fn main() {
    let Args {
        seeds: (s0, s1),
        frames,
        sessions,
        write,
    } = clap::Parser::parse();
    let sessions: Vec<SessionKind> = sessions
        .into_iter()
        .map(|k| match k {
            Kind::Usual => SessionKind::Usual,
            Kind::Hard => SessionKind::Hard,
        })
        .collect();
    println!(
        "instrument,session,kind,frames,kept,refraction_rms_d,pupil_rms_mm,blink_frames,blink_kept,saccade_frames,saccade_kept,good_frames,good_rejected,cal_rms_d,aspect_used,description"
    );
    let mut all: Vec<(SessionKind, Accuracy)> = Vec::new();
    let mut failed = 0;
    for seed in s0..s1 {
        let mut save = |c: &RenderedClip| {
            if let Some(dir) = &write {
                let _ = write_clip(
                    &dir.join(format!("instrument{seed}_{}", c.name)),
                    c.sim,
                    c.clip,
                    &|_| {},
                );
            }
        };
        let trial = match trial_instrument(seed, frames, &sessions, &mut save) {
            Ok(t) => t,
            Err(e) => {
                println!("{seed},,,,,,,,,,,,,,,calibration failed: {e}");
                failed += 1;
                continue;
            }
        };
        for (k, s) in trial.sessions.iter().enumerate() {
            let acc = &s.accuracy;
            println!(
                "{seed},{k},{},{},{},{:.4},{:.4},{},{},{},{},{},{:.4},{:.4},{:.4} ({}),{}",
                s.kind.as_str(),
                acc.frames,
                acc.kept,
                acc.refraction_rms_d,
                acc.pupil_rms_mm,
                acc.blink_frames,
                acc.blink_kept,
                acc.saccade_frames,
                acc.saccade_kept,
                acc.good_frames,
                acc.good_rejected_fraction,
                trial.calibrated.fit.ring_rms_d,
                trial.calibrated.aspect.used,
                trial.calibrated.aspect.source.as_str(),
                trial.instrument.describe()
            );
            all.push((s.kind, *acc));
        }
    }
    println!("# {failed} calibrations failed");
    for kind in [SessionKind::Usual, SessionKind::Hard] {
        let of_kind: Vec<Accuracy> = all
            .iter()
            .filter(|(k, _)| *k == kind)
            .map(|(_, a)| *a)
            .collect();
        if !of_kind.is_empty() {
            summary(kind.as_str(), &of_kind);
        }
    }
}

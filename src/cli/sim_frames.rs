//! `accom sim-frames`: a clip from the simulated autorefractor, with its ground truth.

use std::path::PathBuf;

use accom::hardware::sim::{Appearance, AutorefractorSim, Instrument};
use accom::simulation::eye_clip::{ClipOptions, script_clip, write_clip};

use super::{CliError, count_bar};

#[derive(Debug, clap::Args)]
pub(super) struct SimFramesArgs {
    /// Directory to write frame_NNNNNN.png, timestamps.csv and truth.csv into.
    #[arg(long)]
    out: PathBuf,
    /// Number of frames (30 per second). Ignored for --trial-lenses. (`--frames` names a
    /// folder of frames elsewhere; here it is still accepted for this count.)
    #[arg(long, alias = "frames", default_value_t = 300, value_parser = super::count_within(1, 1_000_000))]
    count: usize,
    /// Seed of the eye's and instrument's appearance and of the behaviour.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A calibration recording: trial lenses −4..+2 D in 1 D steps, 2 s each, no events.
    #[arg(long)]
    trial_lenses: bool,
    /// 720×480 NTSC frames with 10:11 pixels instead of 640×480.
    #[arg(long)]
    ntsc: bool,
    /// Draw the appearance from wider ranges than the extractor was tuned on.
    #[arg(long)]
    extended: bool,
}

pub(super) fn run(args: SimFramesArgs) -> Result<(), CliError> {
    if args.count == 0 {
        return Err(CliError::bad_input("--count must be at least 1"));
    }
    let instrument = if args.ntsc {
        Instrument::ntsc()
    } else {
        Instrument::vga()
    };
    let appearance = if args.extended {
        Appearance::extended(args.seed)
    } else {
        Appearance::nominal(args.seed)
    };
    let sim = AutorefractorSim::new(instrument, appearance.clone());
    let options = if args.trial_lenses {
        ClipOptions::trial_lenses(args.seed)
    } else {
        ClipOptions::accommodation(args.count, args.seed)
    };
    let clip = script_clip(&options, &appearance);
    let bar = count_bar(clip.len() as u64, "frames");
    write_clip(&args.out, &sim, &clip, &|n| bar.set_position(n as u64))
        .map_err(|e| CliError::failed(e.to_string()))?;
    bar.finish_and_clear();
    say!(
        "{} frames of a simulated WV-500 view ({}×{}); ground truth in truth.csv",
        clip.len(),
        sim.instrument.width,
        sim.instrument.height
    );
    println!("{}", args.out.display());
    Ok(())
}

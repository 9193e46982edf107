//! Can the recorder keep up with the autorefractor? Records simulated 720×480 frames into a
//! temporary `frames/` directory, either as fast as it can (`--frames N`) or paced at
//! 30 Hz (`--paced`), and reports frames/s, drops and disk use.
//!
//! cargo run --release --example record_throughput -- --frames 36000 [--paced] [--dir D]

use std::time::{Duration, Instant};

use accom::hardware::camera::Frame;
use accom::hardware::camera::recorder::{FrameRecorder, Pushed, RecorderOptions};
use accom::hardware::sim::{Appearance, AutorefractorSim, EyeState, Instrument};

/// How many frames, how fast, where.
#[derive(clap::Parser)]
struct Args {
    /// Frames to record.
    #[arg(long, default_value_t = 3000)]
    frames: u64,
    /// Push at the camera's 29.97 Hz instead of as fast as the recorder takes them.
    #[arg(long)]
    paced: bool,
    /// Where the temporary `frames/` goes (the disk under test).
    #[arg(long, default_value = ".")]
    dir: std::path::PathBuf,
}

fn main() {
    let Args {
        frames: n,
        paced,
        dir,
    } = clap::Parser::parse();
    let tmp = tempfile::tempdir_in(dir).expect("temporary directory");
    let dir = tmp.path().join("frames");
    let sim = AutorefractorSim::new(Instrument::ntsc(), Appearance::nominal(5));
    // A few frames with different noise, cycled: encoding cost is that of real content.
    let images: Vec<_> = (0..8)
        .map(|i| sim.render(&EyeState::steady(-1.0), i))
        .collect();
    let recorder = FrameRecorder::create(&dir, RecorderOptions::default()).expect("recorder");
    let period = Duration::from_nanos(33_366_667);
    let started = Instant::now();
    let mut dropped = 0u64;
    for seq in 0..n {
        if paced {
            let due = period * seq as u32;
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let frame = std::sync::Arc::new(Frame {
            sequence: seq,
            t_ns: seq * 33_366_667,
            image: images[seq as usize % images.len()].clone(),
        });
        if paced {
            if recorder.push(frame).expect("push") == Pushed::Dropped {
                dropped += 1;
            }
        } else {
            // Unpaced: wait for room, to measure how many frames/s the disk path sustains.
            while recorder.push(frame.clone()).expect("push") == Pushed::Dropped {
                std::thread::sleep(Duration::from_micros(500));
            }
        }
    }
    let stats = recorder.finish().expect("finish");
    let seconds = started.elapsed().as_secs_f64();
    println!(
        "{n} frames 720x480 {}: {seconds:.1} s, {:.0} frames/s, dropped {dropped} (the recorder counted {}), {:.1} KB/frame, {:.2} GB per 20-min session at 29.97 Hz",
        if paced {
            "paced at 29.97 Hz"
        } else {
            "unpaced"
        },
        n as f64 / seconds,
        stats.dropped,
        stats.bytes as f64 / stats.written.max(1) as f64 / 1e3,
        stats.bytes as f64 / stats.written.max(1) as f64 * 29.97 * 1200.0 / 1e9
    );
}

//! Extractor speed per frame (640×480 and 720×480) for its main knobs, and the speed-vs-error
//! table. Run: `cargo bench --bench extract` (the table is printed before the timings;
//! `EXTRACT_TABLE=only cargo bench --bench extract` prints just the table,
//! `EXTRACT_TABLE=skip` just the timings).
//!
//! The table measures each setting on simulated clips (three seeds, calibrated on a trial-lens
//! clip, 300 accommodation frames each): refraction RMS error, pupil RMS error, good frames
//! rejected, and single-thread frames per second (detection only, frames in memory).

use std::time::Instant;

use criterion::Criterion;

use accom::extract::calibration::{TruthRow, fit_calibration};
use accom::extract::detect::{DetectorOptions, FrameView, detect};
use accom::extract::evaluate::{FrameTruthRow, calibration_truth, clip_truth, evaluate};
use accom::extract::pipeline::{ExtractOptions, extract_frames};
use accom::hardware::camera::GrayFrame;
use accom::hardware::camera::recorder::FrameCompression;
use accom::hardware::sim::eye_clip::{ClipOptions, script_clip};
use accom::hardware::sim::{Appearance, AutorefractorSim, EyeState, Instrument};

fn settings() -> Vec<(&'static str, DetectorOptions)> {
    let d = DetectorOptions::default();
    vec![
        (
            "rays 60/45, ransac 40",
            DetectorOptions {
                ring_rays: 60,
                pupil_rays: 45,
                ransac_iterations: 40,
                ..d.clone()
            },
        ),
        ("default: rays 90/60, ransac 60", d.clone()),
        (
            "rays 120/90, ransac 60",
            DetectorOptions {
                ring_rays: 120,
                pupil_rays: 90,
                ransac_iterations: 60,
                ..d.clone()
            },
        ),
        (
            "rays 240/180, ransac 160",
            DetectorOptions {
                ring_rays: 240,
                pupil_rays: 180,
                ransac_iterations: 160,
                ..d
            },
        ),
    ]
}

struct Clip {
    calibration: Vec<(f64, GrayFrame)>,
    calibration_truth: Vec<TruthRow>,
    frames: Vec<(f64, GrayFrame)>,
    truth: Vec<FrameTruthRow>,
}

fn clip(seed: u64, frames: usize) -> Clip {
    let appearance = Appearance::nominal(seed);
    let sim = AutorefractorSim::new(Instrument::vga(), appearance.clone());
    let cal = script_clip(&ClipOptions::trial_lenses(seed), &appearance);
    let acc = script_clip(
        &ClipOptions::accommodation(frames, seed + 1000),
        &appearance,
    );
    Clip {
        calibration: cal
            .iter()
            .enumerate()
            .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
            .collect(),
        calibration_truth: calibration_truth(&cal),
        frames: acc
            .iter()
            .enumerate()
            .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
            .collect(),
        truth: clip_truth(&acc),
    }
}

fn table(seeds: u64, frames: usize, all_settings: bool) {
    let clips: Vec<Clip> = (0..seeds).map(|s| clip(s, frames)).collect();
    println!(
        "| setting | refraction RMS (D) | pupil RMS (mm) | good frames rejected | frames/s, one core |"
    );
    println!("|---|---|---|---|---|");
    let chosen: Vec<_> = settings()
        .into_iter()
        .filter(|(n, _)| all_settings || n.starts_with("default"))
        .collect();
    for (name, detector) in chosen {
        let (mut ref2, mut pupil2, mut good, mut good_rej, mut n) = (0.0, 0.0, 0usize, 0.0, 0usize);
        let (mut detected, mut seconds) = (0usize, 0.0);
        for c in &clips {
            let base = ExtractOptions {
                detector: detector.clone(),
                ..ExtractOptions::default()
            };
            let raw = extract_frames(&c.calibration, &base);
            let measures: Vec<_> = raw.iter().map(|r| r.raw_measure()).collect();
            let Ok(fit) = fit_calibration(&measures, &c.calibration_truth, 1.0) else {
                println!("| {name} | calibration failed | | | |");
                continue;
            };
            let options = ExtractOptions {
                calibration: Some(fit.calibration),
                ..base
            };
            let acc = evaluate(&extract_frames(&c.frames, &options), &c.truth);
            ref2 += acc.refraction_rms_d.powi(2);
            pupil2 += acc.pupil_rms_mm.powi(2);
            good += acc.good_frames;
            good_rej += acc.good_rejected_fraction * acc.good_frames as f64;
            n += 1;
            let started = Instant::now();
            for (_, f) in &c.frames {
                std::hint::black_box(detect(&FrameView::new(f, 1.0, None), &detector));
            }
            seconds += started.elapsed().as_secs_f64();
            detected += c.frames.len();
        }
        let n = n.max(1) as f64;
        println!(
            "| {name} | {:.4} | {:.4} | {:.2} % | {:.0} |",
            (ref2 / n).sqrt(),
            (pupil2 / n).sqrt(),
            100.0 * good_rej / good.max(1) as f64,
            detected as f64 / seconds
        );
    }
}

fn bench(c: &mut Criterion) {
    for (label, instrument) in [
        ("640x480", Instrument::vga()),
        ("720x480", Instrument::ntsc()),
    ] {
        let sim = AutorefractorSim::new(instrument.clone(), Appearance::nominal(3));
        let frame = sim.render(&EyeState::steady(-1.0), 1);
        let aspect = instrument.pixel_aspect;
        let mut group = c.benchmark_group(format!("detect_{label}"));
        for (name, detector) in settings() {
            group.bench_function(name, |b| {
                b.iter(|| detect(&FrameView::new(&frame, aspect, None), &detector))
            });
        }
        group.finish();
    }
    let sim = AutorefractorSim::new(Instrument::vga(), Appearance::nominal(3));
    let frame = sim.render(&EyeState::steady(-1.0), 1);
    for (name, compression) in [
        ("decode_png_fast_640x480", FrameCompression::Fast),
        ("decode_png_stored_640x480", FrameCompression::Stored),
    ] {
        let png = accom::hardware::camera::recorder::encode_png(&frame, compression).unwrap();
        c.bench_function(name, |b| {
            b.iter(|| image::load_from_memory_with_format(&png, image::ImageFormat::Png).unwrap())
        });
    }
    c.bench_function("render_sim_frame_640x480", |b| {
        b.iter(|| sim.render(&EyeState::steady(-1.0), 7))
    });
    // The simulated rig's path: gaze and lids as the cached frame, new pupil and refraction.
    let cache = sim.cache_for(&EyeState::steady(-1.0));
    let eye = EyeState {
        pupil_mm: 4.6,
        ..EyeState::steady(-1.7)
    };
    c.bench_function("render_sim_frame_640x480_cached", |b| {
        b.iter(|| sim.render_cached(&cache, &eye, 7))
    });
    c.bench_function("render_sim_frame_640x480_cached_and_encode_png", |b| {
        b.iter(|| {
            accom::hardware::camera::recorder::encode_png(
                &sim.render_cached(&cache, &eye, 7),
                FrameCompression::Fast,
            )
            .unwrap()
        })
    });
}

fn main() {
    let benching = std::env::args().any(|a| a == "--bench");
    // EXTRACT_TABLE=only prints just the table, EXTRACT_TABLE=skip just times.
    let mode = std::env::var("EXTRACT_TABLE").unwrap_or_default();
    if mode != "skip" {
        // Under `cargo test` (no --bench) one setting on one short clip keeps the check cheap.
        if benching {
            table(3, 300, true)
        } else {
            table(1, 30, false)
        }
    }
    if mode == "only" {
        return;
    }
    let mut criterion = Criterion::default().configure_from_args();
    bench(&mut criterion);
    criterion.final_summary();
}

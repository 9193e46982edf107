//! Extractor speed per frame, the speed-vs-error table, and live extraction's latency.
//! Run: `cargo bench --bench extract` (the table and the live latency are printed before
//! the timings; `EXTRACT_TABLE=only cargo bench --bench extract` prints just those,
//! `EXTRACT_TABLE=skip` just the timings).
//!
//! Frames come from simulated instruments the extractor was not tuned on
//! (`simulation::family`), each calibrated on its own trial-lens clip as `accom calibrate`
//! does. Timings are per frame of what extraction does: detection from the previous frame's
//! pupil (`detect_tracked`, the usual case) and the full search (a clip's first frame, and
//! after a blink or a failed fit).

use std::time::Instant;

use criterion::Criterion;

use accom::extract::calibrate::calibrate;
use accom::extract::detect::{DetectorOptions, detect, detect_tracked};
use accom::extract::pipeline::{ExtractOptions, extract_frames};
use accom::extract::pupil::PupilFit;
use accom::extract::view::FrameView;
use accom::hardware::camera::recorder::FrameCompression;
use accom::hardware::camera::{Frame, GrayFrame};
use accom::hardware::sim::{AutorefractorSim, EyeState};
use accom::simulation::evaluate::{calibration_truth, clip_truth, evaluate};
use accom::simulation::eye_clip::{ClipFrame, script_clip};
use accom::simulation::family::SimInstrument;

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

fn render(sim: &AutorefractorSim, clip: &[ClipFrame]) -> Vec<(f64, GrayFrame)> {
    use rayon::prelude::*;
    clip.par_iter()
        .enumerate()
        .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
        .collect()
}

/// One simulated instrument calibrated on its trial-lens clip, and a subject clip on it.
struct Case {
    options: ExtractOptions,
    aspect: f64,
    frames: Vec<(f64, GrayFrame)>,
    clip: Vec<ClipFrame>,
}

fn case(seed: u64, frames: usize, hard: bool) -> Option<Case> {
    let family = SimInstrument::draw(seed);
    let eye = family.subject(seed * 1000 + 1);
    let sim = AutorefractorSim::new(family.instrument.clone(), eye.clone());
    let cal = script_clip(&family.calibration_clip(seed * 1000 + 2), &eye);
    let fit = calibrate(
        &render(&sim, &cal),
        &calibration_truth(&cal),
        None,
        Some(30.0),
    )
    .ok()?
    .fit;
    let (subject, clip) = if hard {
        (
            family.hard_subject(seed * 1000 + 10),
            family.hard_subject_clip(frames, seed * 1000 + 10),
        )
    } else {
        (
            family.subject(seed * 1000 + 10),
            family.subject_clip(frames, seed * 1000 + 10),
        )
    };
    let sim = AutorefractorSim::new(family.instrument.clone(), subject.clone());
    let clip = script_clip(&clip, &subject);
    Some(Case {
        aspect: fit.calibration.pixel_aspect.unwrap_or(1.0),
        options: ExtractOptions::calibrated(fit.calibration),
        frames: render(&sim, &clip),
        clip,
    })
}

/// Detection over a clip the way extraction runs it on one core: each frame from the
/// previous frame's pupil.
fn detect_clip(frames: &[(f64, GrayFrame)], aspect: f64, detector: &DetectorOptions) {
    let mut previous: Option<PupilFit> = None;
    for (_, f) in frames {
        let d = detect_tracked(
            &FrameView::new(f, aspect, None),
            detector,
            previous.as_ref(),
        );
        previous = d.pupil;
        std::hint::black_box(d);
    }
}

fn table(seeds: u64, frames: usize, all_settings: bool) {
    let cases: Vec<Case> = (0..seeds).filter_map(|s| case(s, frames, false)).collect();
    println!(
        "| setting | refraction RMS (D) | pupil RMS (mm) | good frames rejected | frames/s, one core |"
    );
    println!("|---|---|---|---|---|");
    let chosen: Vec<_> = settings()
        .into_iter()
        .filter(|(n, _)| all_settings || n.starts_with("default"))
        .collect();
    for (name, detector) in chosen {
        let (mut ref2, mut pupil2, mut good, mut good_rej) = (0.0, 0.0, 0usize, 0.0);
        let (mut detected, mut seconds) = (0usize, 0.0);
        for c in &cases {
            let options = ExtractOptions {
                detector: DetectorOptions {
                    prior: c.options.detector.prior,
                    ..detector.clone()
                },
                ..c.options.clone()
            };
            let acc = evaluate(&extract_frames(&c.frames, &options), &clip_truth(&c.clip));
            ref2 += acc.refraction_rms_d.powi(2);
            pupil2 += acc.pupil_rms_mm.powi(2);
            good += acc.good_frames;
            good_rej += acc.good_rejected_fraction * acc.good_frames as f64;
            let started = Instant::now();
            detect_clip(&c.frames, c.aspect, &options.detector);
            seconds += started.elapsed().as_secs_f64();
            detected += c.frames.len();
        }
        let n = cases.len().max(1) as f64;
        println!(
            "| {name} | {:.4} | {:.4} | {:.2} % | {:.0} |",
            (ref2 / n).sqrt(),
            (pupil2 / n).sqrt(),
            100.0 * good_rej / good.max(1) as f64,
            detected as f64 / seconds
        );
    }
}

/// Live extraction as a session runs it: frames offered at the camera's 30 frames/s to
/// the worker, each timed from the offer to the end of its measurement; p50 and p99.
fn live_latency(frames: usize) {
    use accom::extract::live::{LiveExtractor, LiveOptions};
    let Some(case) = case(3, frames, false) else {
        return;
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let live = LiveExtractor::start(
        case.options.clone(),
        LiveOptions::default(),
        Box::new(move |m| {
            let _ = tx.send(m.latency.as_secs_f64() * 1e3);
        }),
    );
    let period = std::time::Duration::from_secs_f64(1.0 / 30.0);
    let start = Instant::now();
    for (k, (t_s, image)) in case.frames.iter().enumerate() {
        if let Some(wait) = (start + period * k as u32).checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        live.offer(std::sync::Arc::new(Frame {
            sequence: k as u64,
            t_ns: (t_s * 1e9) as u64,
            image: image.clone(),
        }));
    }
    let counts = live.finish();
    let mut ms: Vec<f64> = rx.iter().collect();
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((q * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
    println!(
        "live extraction, 640x480 at 30 frames/s: {} frames offered, {} measured, {} skipped; \
         latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        counts.offered,
        counts.measured,
        counts.skipped,
        at(0.5),
        at(0.99),
        at(1.0)
    );
}

fn bench(c: &mut Criterion) {
    // A 640×480 and a 720×480 instrument of the family (seeds 3 and 1), and a hard session
    // (lid droops, saccades, a dim blurred ring) on the first.
    for (label, seed, hard) in [
        ("640x480", 3, false),
        ("720x480", 1, false),
        ("640x480_hard", 3, true),
    ] {
        let Some(case) = case(seed, 120, hard) else {
            continue;
        };
        let detector = case.options.detector.clone();
        let mut group = c.benchmark_group(format!("extract_{label}"));
        group.throughput(criterion::Throughput::Elements(case.frames.len() as u64));
        group.bench_function("tracked_clip_of_120_frames", |b| {
            b.iter(|| detect_clip(&case.frames, case.aspect, &detector))
        });
        group.finish();
        let frame = &case.frames[10].1;
        c.bench_function(&format!("extract_{label}/full_search_one_frame"), |b| {
            b.iter(|| detect(&FrameView::new(frame, case.aspect, None), &detector))
        });
    }
    let family = SimInstrument::draw(3);
    let sim = AutorefractorSim::new(family.instrument.clone(), family.subject(3));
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
            table(6, 300, true);
            live_latency(900);
        } else {
            table(1, 30, false);
            live_latency(30);
        }
    }
    if mode == "only" {
        return;
    }
    let mut criterion = Criterion::default().configure_from_args();
    bench(&mut criterion);
    criterion.final_summary();
}

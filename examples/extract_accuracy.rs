//! Accuracy of the extractor on simulated clips: for each seed, a trial-lens calibration
//! clip calibrates the extractor, then an accommodation clip (blinks, saccades, lid
//! droops, astigmatism) is measured against its ground truth.
//!
//! cargo run --release --example extract_accuracy -- [--extended] [--ntsc] [--seeds A..B] [--frames N]

use accom::extract::calibration::fit_calibration;
use accom::extract::evaluate::{calibration_truth, clip_truth, evaluate};
use accom::extract::pipeline::{ExtractOptions, extract_frames};
use accom::hardware::camera::GrayFrame;
use accom::hardware::sim::eye_clip::{ClipFrame, ClipOptions, script_clip};
use accom::hardware::sim::{Appearance, AutorefractorSim, Instrument};
use accom::render::scene::SplitMix64;

fn render(sim: &AutorefractorSim, clip: &[ClipFrame]) -> Vec<(f64, GrayFrame)> {
    use rayon::prelude::*;
    clip.par_iter()
        .enumerate()
        .map(|(i, f)| (f.t_s, sim.render(&f.eye, i as u64)))
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let extended = args.iter().any(|a| a == "--extended");
    let ntsc = args.iter().any(|a| a == "--ntsc");
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let (s0, s1) = value("--seeds")
        .and_then(|s| {
            s.split_once("..")
                .map(|(a, b)| (a.parse().unwrap_or(0), b.parse().unwrap_or(8)))
        })
        .unwrap_or((0u64, 8u64));
    let frames: usize = value("--frames")
        .and_then(|v| v.parse().ok())
        .unwrap_or(900);
    println!(
        "seed,px_per_mm,kept,refraction_rms_d,refraction_sd_d,pupil_rms_mm,blink_frames,blink_rejected,good_frames,good_rejected,cal_rms_d"
    );
    let mut all = Vec::new();
    for seed in s0..s1 {
        let mut rng = SplitMix64::new(seed * 7919 + 1);
        let base = if ntsc {
            Instrument::ntsc()
        } else {
            Instrument::vga()
        };
        let instrument = Instrument {
            px_per_mm: 32.0 + 12.0 * rng.uniform(),
            ring_intercept_px: 55.0 + 15.0 * rng.uniform(),
            ring_slope_px_per_d: 4.0 + 2.0 * rng.uniform(),
            ..base
        };
        let appearance = if extended {
            Appearance::extended(seed)
        } else {
            Appearance::nominal(seed)
        };
        let sim = AutorefractorSim::new(instrument.clone(), appearance.clone());
        let cal_clip = script_clip(&ClipOptions::trial_lenses(seed), &appearance);
        let cal_frames = render(&sim, &cal_clip);
        let raw = extract_frames(&cal_frames, &ExtractOptions::default());
        let truth = calibration_truth(&cal_clip);
        let measures: Vec<_> = raw.iter().map(|r| r.raw_measure()).collect();
        let aspect = accom::extract::pixel_aspect_for(instrument.width, instrument.height);
        let fit = match fit_calibration(&measures, &truth, aspect) {
            Ok(f) => f,
            Err(e) => {
                println!("{seed},calibration failed: {e}");
                continue;
            }
        };
        let clip = script_clip(
            &ClipOptions::accommodation(frames, seed + 1000),
            &appearance,
        );
        let clip_frames = render(&sim, &clip);
        let options = ExtractOptions {
            calibration: Some(fit.calibration),
            ..ExtractOptions::default()
        };
        let records = extract_frames(&clip_frames, &options);
        let truth = clip_truth(&clip);
        let acc = evaluate(&records, &truth);
        if std::env::var("VERBOSE").is_ok() {
            for (r, t) in records.iter().zip(&clip) {
                let err = r
                    .refraction
                    .map_or(0.0, |x| (x.m_d - t.eye.refraction_d()).abs());
                if r.valid() && err > 0.1 {
                    eprintln!(
                        "seed {seed} frame {} error {err:.3} D det {:?}",
                        r.frame, r.detection
                    );
                }
                if (!r.valid() && t.good) || (r.valid() && t.blink) {
                    let dir = std::path::Path::new("/tmp/accdbg");
                    let _ = std::fs::create_dir_all(dir);
                    let _ = accom::extract::overlay::write_overlay(
                        dir,
                        &clip_frames[r.frame].1,
                        r,
                        aspect,
                    );
                    eprintln!(
                        "truth lid {:.3} blink {} lidflag {} ",
                        t.eye.lid_closure, t.blink, t.lid
                    );
                    let lo = r.frame.saturating_sub(6);
                    for k in lo..(r.frame + 7).min(records.len()) {
                        eprintln!(
                            "   {k} {:?} lid {:.2} truth-blink {} margin {:?}",
                            records[k].reason,
                            clip[k].eye.lid_closure,
                            clip[k].blink,
                            records[k]
                                .detection
                                .and_then(|d| d.pupil)
                                .map(|p| p.lid_margin_y)
                        );
                    }
                    eprintln!(
                        "seed {seed} frame {} rejected: {:?} det {:?}",
                        r.frame, r.reason, r.detection
                    );
                }
            }
        }
        println!(
            "{seed},{:.1},{},{:.4},{:.4},{:.4},{},{:.4},{},{:.4},{:.4}",
            instrument.px_per_mm,
            acc.kept,
            acc.refraction_rms_d,
            acc.refraction_sd_d,
            acc.pupil_rms_mm,
            acc.blink_frames,
            acc.blink_rejected_fraction,
            acc.good_frames,
            acc.good_rejected_fraction,
            fit.ring_rms_d
        );
        all.push(acc);
    }
    let n = all.len().max(1) as f64;
    let rms = |f: fn(&accom::extract::evaluate::Accuracy) -> f64| {
        (all.iter().map(|a| f(a).powi(2)).sum::<f64>() / n).sqrt()
    };
    let blink: usize = all.iter().map(|a| a.blink_frames).sum();
    let blink_rej: f64 = all
        .iter()
        .map(|a| a.blink_rejected_fraction * a.blink_frames as f64)
        .sum();
    let good: usize = all.iter().map(|a| a.good_frames).sum();
    let good_rej: f64 = all
        .iter()
        .map(|a| a.good_rejected_fraction * a.good_frames as f64)
        .sum();
    println!(
        "# overall: refraction RMS {:.4} D, pupil RMS {:.4} mm, blink frames rejected {:.2} % of {blink}, good frames rejected {:.2} % of {good}",
        rms(|a| a.refraction_rms_d),
        rms(|a| a.pupil_rms_mm),
        100.0 * blink_rej / blink.max(1) as f64,
        100.0 * good_rej / good.max(1) as f64
    );
}

//! Extraction over a clip: per-frame detection in parallel (rayon), the single-frame
//! verdict, calibration, the temporal rules, and FRAMES.csv.
//!
//! Past 600 lines with its tests: one job, a clip's frames to its rows; each stage is
//! small and lives elsewhere, this file orders them and carries each frame's record.

use std::path::Path;

use rayon::prelude::*;

use super::calibration::{Calibration, Refraction};
use super::calibration_fit::RawMeasure;
use super::detect::{Detection, DetectorOptions, detect_tracked};
use super::overlay_mask::OverlayMask;
use super::pupil::PupilFit;
use super::quality::{FieldCentres, Position, QualityOptions, TemporalInput, apply};
use super::view::FrameView;
use super::{Detail, ExtractError, Reason, RingArc, Verdict, pixel_aspect_for};
use crate::base::file_error::FileError;
use crate::hardware::camera::image_dir::ImageDir;
use crate::hardware::camera::video::VideoFile;
use crate::hardware::camera::{FrameError, GrayFrame};

/// Everything `extract` can be told.
#[derive(Debug, Clone, Default)]
pub struct ExtractOptions {
    pub detector: DetectorOptions,
    pub quality: QualityOptions,
    /// Without one, pupil_mm and refraction_d stay empty and the rules use nominal scales.
    pub calibration: Option<Calibration>,
    /// Overrides the calibration's and the frame size's pixel aspect.
    pub pixel_aspect: Option<f64>,
    /// Skip learning the static OSD mask from a sample of frames.
    pub no_overlay_mask: bool,
}

impl ExtractOptions {
    /// The options for a calibrated clip: the detector searches what the calibration
    /// learned of the instrument.
    pub fn calibrated(calibration: Calibration) -> Self {
        ExtractOptions {
            detector: DetectorOptions {
                prior: calibration.instrument.as_ref().map(|i| i.search_prior()),
                ..DetectorOptions::default()
            },
            calibration: Some(calibration),
            ..ExtractOptions::default()
        }
    }
}

/// One frame's result: the FRAMES.csv row.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    pub frame: usize,
    pub t_s: f64,
    pub file: String,
    pub detection: Option<Detection>,
    pub verdict: Verdict,
    pub pupil_mm: Option<f64>,
    pub refraction: Option<Refraction>,
    /// Standard error of the refraction, from the ring's fit (with the calibration's
    /// slope, or the nominal one).
    pub refraction_se_d: Option<f64>,
}

impl FrameRecord {
    pub fn valid(&self) -> bool {
        self.verdict.is_valid()
    }

    pub fn reason(&self) -> Reason {
        self.verdict.reason
    }

    pub fn ring_diameter_px(&self) -> Option<f64> {
        self.detection?.ring.map(|r| r.ellipse.mean_diameter())
    }

    pub fn pupil_diameter_px(&self) -> Option<f64> {
        self.detection?.pupil.map(|p| p.ellipse.mean_diameter())
    }

    pub fn raw_measure(&self) -> RawMeasure {
        RawMeasure {
            frame: self.frame,
            reason: self.verdict.reason,
            ring_diameter_px: self.ring_diameter_px(),
            pupil_diameter_px: self.pupil_diameter_px(),
        }
    }
}

/// A lid covering this share of the pupil's height is closing or opening in a blink, or
/// droops further than a lid does outside one (a quarter of the pupil at most).
const LID_BLINK_COVER: f64 = 0.3;

/// The ring's visible arc must span this much of its circumference, with no gap wider
/// than [`MAX_RING_GAP_DEG`], to fix an ellipse.
const MIN_RING_USED: f64 = 0.3;
const MAX_RING_GAP_DEG: f64 = 170.0;

/// The ring's change of diameter per dioptre: the calibration's, else a nominal one.
fn ring_slope_px_per_d(options: &ExtractOptions) -> f64 {
    options
        .calibration
        .as_ref()
        .map_or(Calibration::NOMINAL.ring_slope_px_per_d, |c| {
            c.ring_slope_px_per_d
        })
}

/// The verdict one frame allows on its own.
pub fn single_frame_verdict(d: &Detection, options: &ExtractOptions) -> Verdict {
    let Some(pupil) = d.pupil else {
        let failure = d
            .pupil_failure
            .unwrap_or(super::pupil::PupilFailure::NoCandidate { best_score: 0.0 });
        return Verdict::new(Reason::Blink, Detail::NoPupil(failure));
    };
    if let Some(lid) = pupil.lid
        && (lid.cover_fraction >= LID_BLINK_COVER || d.ring.is_none())
    {
        return Verdict::new(
            Reason::Lid,
            Detail::LidOverPupil {
                cover: lid.cover_fraction,
            },
        );
    }
    let Some(ring) = d.ring else {
        let failure = d.ring_failure.unwrap_or(super::ring::RingFailure::NoRidge);
        return Verdict::new(Reason::NoRing, Detail::NoRing(failure));
    };
    let e = &ring.ellipse;
    // A ring the instrument cannot make (a look-alike inside a wrong pupil).
    if let Some(range) = options
        .calibration
        .as_ref()
        .and_then(|c| c.instrument.as_ref())
        .map(|i| i.ring_search_diameter_px)
        && !(range.0..=range.1).contains(&e.mean_diameter())
    {
        return Verdict::new(
            Reason::PoorFit,
            Detail::RingSizeOutOfRange {
                diameter_px: e.mean_diameter(),
            },
        );
    }
    // What was seen of the ring must fix an ellipse; the lid is named when it hid more of
    // the ring than the pupil's edge did.
    if ring.inlier_fraction < MIN_RING_USED || ring.max_gap_deg > MAX_RING_GAP_DEG {
        let arc = RingArc {
            used: ring.inlier_fraction,
            gap_deg: ring.max_gap_deg,
            hidden_by_lid: ring.hidden_by_lid,
            hidden_by_edge: ring.hidden_by_edge,
        };
        return if ring.hidden_by_lid > ring.hidden_by_edge {
            Verdict::new(Reason::Lid, Detail::LidOverRing(arc))
        } else {
            Verdict::new(Reason::PoorFit, Detail::RingArcShort(arc))
        };
    }
    let se_d = ring.diameter_se_px / ring_slope_px_per_d(options).abs();
    let limit_d = options.detector.ring_precision_limit_d;
    if se_d.is_nan() || se_d > limit_d {
        return Verdict::new(Reason::PoorFit, Detail::RingImprecise { se_d, limit_d });
    }
    let axis_ratio = e.semi_minor / e.semi_major;
    if axis_ratio < 0.7 {
        return Verdict::new(Reason::PoorFit, Detail::RingShape { axis_ratio });
    }
    if ring.at_ghost_size {
        return Verdict::new(Reason::Ok, Detail::RingAtGhostSize);
    }
    Verdict::OK
}

/// Frames measured one after the other, each from the pupil of the frame before (see
/// [`detect_tracked`]); chunks of this many are measured in parallel, so a result does not
/// depend on how many threads there are.
const TRACKING_CHUNK: usize = 32;

/// Detects, judges and calibrates one frame (the temporal rules come later); `previous`
/// is the pupil of the frame before, when it had one.
pub fn measure_frame(
    frame: usize,
    t_s: f64,
    file: String,
    image: Result<&GrayFrame, &FrameError>,
    options: &ExtractOptions,
    mask: Option<&[bool]>,
    previous: Option<&PupilFit>,
) -> FrameRecord {
    let Ok(image) = image else {
        return FrameRecord {
            frame,
            t_s,
            file,
            detection: None,
            verdict: Verdict::new(Reason::Unreadable, Detail::Unreadable),
            pupil_mm: None,
            refraction: None,
            refraction_se_d: None,
        };
    };
    let aspect = aspect_for(options, image);
    let view = FrameView::new(image, aspect, mask);
    let detection = detect_tracked(&view, &options.detector, previous);
    let verdict = single_frame_verdict(&detection, options);
    let cal = options.calibration.as_ref();
    FrameRecord {
        frame,
        t_s,
        file,
        pupil_mm: cal
            .zip(detection.pupil)
            .map(|(c, p)| c.pupil_mm(p.ellipse.mean_diameter())),
        refraction: cal
            .zip(detection.ring)
            .map(|(c, r)| c.refraction(&r.ellipse)),
        refraction_se_d: detection
            .ring
            .map(|r| r.diameter_se_px / ring_slope_px_per_d(options).abs()),
        detection: Some(detection),
        verdict,
    }
}

/// The pixel aspect used for a frame: the option, else the calibration's, else the format's.
pub fn aspect_for(options: &ExtractOptions, image: &GrayFrame) -> f64 {
    options
        .pixel_aspect
        .or(options.calibration.as_ref().and_then(|c| c.pixel_aspect))
        .unwrap_or_else(|| pixel_aspect_for(image.width, image.height))
}

/// Applies the temporal rules to records in frame order.
fn finish_records(records: &mut [FrameRecord], options: &ExtractOptions) {
    let scale = options.calibration.clone().unwrap_or(Calibration::NOMINAL);
    let inputs: Vec<TemporalInput> = records
        .iter()
        .map(|r| {
            let pupil = r.detection.and_then(|d| d.pupil);
            let fields = r.detection.and_then(|d| d.ring).and_then(|g| g.fields);
            let refraction = r
                .detection
                .and_then(|d| d.ring)
                .map(|g| scale.refraction(&g.ellipse));
            let mm = scale.px_per_mm;
            TemporalInput {
                t_s: r.t_s,
                verdict: r.verdict,
                ring_centre: r.detection.and_then(|d| d.ring).map(|g| Position {
                    xy_mm: (g.ellipse.cx / mm, g.ellipse.cy / mm),
                    se_mm: g.centre_se_px / mm,
                }),
                pupil_centre_mm: pupil.map(|p| (p.ellipse.cx / mm, p.ellipse.cy / mm)),
                fields: r.detection.and_then(|d| d.ring).and_then(|g| {
                    let f = g.fields?;
                    let at = |k: usize| Position {
                        xy_mm: (f.centres[k].0 / mm, f.centres[k].1 / mm),
                        se_mm: f.centre_se_px[k] / mm,
                    };
                    Some(FieldCentres {
                        centres: [at(0), at(1)],
                        shape_se_mm: g.centre_se_px / mm,
                    })
                }),
                field_change_d: fields.map(|f| {
                    (
                        (f.diameters[1] - f.diameters[0]) / scale.ring_slope_px_per_d,
                        f.diameter_se_px[0].hypot(f.diameter_se_px[1])
                            / scale.ring_slope_px_per_d.abs(),
                    )
                }),
                refraction_d: refraction.map(|f| f.m_d),
                cylinder_vector_d: refraction.map(|f| f.cylinder_vector_d()),
                pupil_mm: pupil.map(|p| scale.pupil_mm(p.ellipse.mean_diameter())),
            }
        })
        .collect();
    for (record, verdict) in records.iter_mut().zip(apply(&inputs, &options.quality)) {
        record.verdict = verdict;
    }
}

/// A clip's extraction: every frame's record, and the frames that could not be read.
#[derive(Debug)]
pub struct Extraction {
    pub records: Vec<FrameRecord>,
    pub unreadable: Vec<(usize, FrameError)>,
    /// The overlay masked (the calibration's and the clip's).
    pub overlay: Option<OverlayMask>,
}

impl Extraction {
    /// Pixels masked as static OSD.
    pub fn masked_pixels(&self) -> usize {
        self.overlay.as_ref().map_or(0, OverlayMask::count)
    }
}

fn name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Up to 25 frames spread over the clip, for the static-overlay mask.
pub fn overlay_sample(n: usize) -> Vec<usize> {
    let k = n.min(25);
    (0..k).map(|i| i * n / k.max(1)).collect()
}

/// The overlay to mask: what this clip's frames show, with the calibration's (the
/// instrument's) where this clip is bright and still too, unless masking is off. The
/// calibration's is not taken whole: a still model eye's glints and lashes look like
/// overlay there, and are elsewhere in a subject's clip.
fn overlay_for(sample: &[GrayFrame], options: &ExtractOptions) -> Option<OverlayMask> {
    if options.no_overlay_mask {
        return None;
    }
    let learned = OverlayMask::learn(sample).map(|mut m| {
        clear_rings(&mut m, sample, options);
        m
    });
    let known = options
        .calibration
        .as_ref()
        .and_then(|c| c.instrument.as_ref())
        .and_then(|i| i.overlay.as_ref())
        .zip(OverlayMask::bright_and_still(sample))
        .map(|(k, still)| k.intersection(&still));
    match (known, learned) {
        (Some(k), Some(l)) => Some(k.union(&l)),
        (k, l) => k.or(l),
    }
}

/// Clears a learned overlay along the rings of up to three sampled frames that it hides
/// in large part: a still eye's ring is bright and constant like the overlay, and masked
/// it could not be measured. A ring the overlay merely crosses (a reticle line) keeps the
/// mask: cleared there, the line would show wherever a moving eye later puts its ring.
fn clear_rings(mask: &mut OverlayMask, sample: &[GrayFrame], options: &ExtractOptions) {
    let step = (sample.len() / 3).max(1);
    let rings: Vec<(super::ellipse::Ellipse, f64)> = sample
        .iter()
        .step_by(step)
        .take(3)
        .filter_map(|f| {
            let view = FrameView::new(f, aspect_for(options, f), None);
            super::detect::detect(&view, &options.detector)
                .ring
                .map(|r| (r.ellipse, 2.5 * r.width_px + 3.0))
        })
        .collect();
    let aspect = sample.first().map_or(1.0, |f| aspect_for(options, f));
    // The share of a ring's centre line under the mask.
    let hidden = |e: &super::ellipse::Ellipse| {
        let n = 360;
        let under = (0..n)
            .filter(|k| {
                let t = std::f64::consts::TAU * *k as f64 / n as f64;
                let r = e.radius_towards(t.cos(), t.sin());
                let (x, y) = (e.cx + r * t.cos(), e.cy + r * t.sin());
                x >= 0.0 && y >= 0.0 && mask.contains((x / aspect) as usize, y as usize)
            })
            .count();
        under as f64 / n as f64
    };
    let rings: Vec<_> = rings
        .into_iter()
        .filter(|(e, _)| hidden(e) >= 0.2)
        .collect();
    if rings.is_empty() {
        return;
    }
    mask.clear_where(&|x, y| {
        let p = ((x as f64 + 0.5) * aspect, y as f64 + 0.5);
        rings
            .iter()
            .any(|(e, reach)| e.radial_distance(p).abs() <= *reach)
    });
}

/// Extracts every frame of a directory; `progress` is called with the count of frames done.
pub fn extract_dir(
    dir: &ImageDir,
    options: &ExtractOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Extraction {
    let sample: Vec<GrayFrame> = overlay_sample(dir.len())
        .into_iter()
        .filter_map(|i| dir.load(i).ok())
        .collect();
    let overlay = overlay_for(&sample, options);
    let blocks = overlay.as_ref().map(OverlayMask::blocks);
    let size = sample.first().map(|f| (f.width, f.height));
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(FrameRecord, Option<FrameError>)> = (0..dir.len().div_ceil(TRACKING_CHUNK))
        .into_par_iter()
        .flat_map_iter(|chunk| {
            let mut previous: Option<PupilFit> = None;
            let frames = chunk * TRACKING_CHUNK..((chunk + 1) * TRACKING_CHUNK).min(dir.len());
            let (blocks, done) = (&blocks, &done);
            frames.map(move |i| {
                let entry = &dir.entries()[i];
                let loaded = dir.load(i);
                let mut record = measure_frame(
                    i,
                    entry.t_s,
                    name_of(&entry.path),
                    loaded.as_ref(),
                    options,
                    blocks.as_deref(),
                    previous.as_ref(),
                );
                if let (Ok(f), Some(first)) = (&loaded, size)
                    && (f.width, f.height) != first
                {
                    record.verdict = Verdict::new(
                        Reason::Unreadable,
                        Detail::OtherSize {
                            width: f.width,
                            height: f.height,
                        },
                    );
                    record.pupil_mm = None;
                    record.refraction = None;
                }
                previous = record.detection.and_then(|d| d.pupil);
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                (record, loaded.err())
            })
        })
        .collect();
    let mut unreadable = Vec::new();
    let mut records = Vec::with_capacity(results.len());
    for (record, error) in results {
        if let Some(e) = error {
            unreadable.push((record.frame, e));
        }
        records.push(record);
    }
    retrack_gaps(&mut records, options, blocks.as_deref(), &|i| {
        dir.load(i).ok()
    });
    finish_records(&mut records, options);
    Extraction {
        records,
        unreadable,
        overlay,
    }
}

/// How many frames back (or ahead) a lost frame looks for a pupil to track from: past a
/// saccade's one or two frames whose fields disagree too much to fit.
const RETRACK_REACH: usize = 3;

/// Measures again, from a neighbour's pupil, the frames in which no pupil was found near
/// frames in which one was (up to [`RETRACK_REACH`] frames away), outwards from each: a
/// chunk's first frame has no frame before it to track from, and where the full search
/// is fooled (a lid over part of a small pupil in a dark iris, a very large pupil whose
/// ring interior looks like a pupil) tracking from either side still finds the pupil.
/// `image(k)` is frame `k` of `records` again.
fn retrack_gaps(
    records: &mut [FrameRecord],
    options: &ExtractOptions,
    blocks: Option<&[bool]>,
    image: &dyn Fn(usize) -> Option<GrayFrame>,
) {
    let lost = |r: &FrameRecord| {
        r.verdict.reason == Reason::Blink && r.detection.is_some_and(|d| d.pupil.is_none())
    };
    let pupil = |r: &FrameRecord| r.detection.and_then(|d| d.pupil);
    let n = records.len();
    for forward in [true, false] {
        let order: Vec<usize> = if forward {
            (1..n).collect()
        } else {
            (0..n.saturating_sub(1)).rev().collect()
        };
        for i in order {
            if !lost(&records[i]) {
                continue;
            }
            let Some(previous) = (1..=RETRACK_REACH)
                .filter_map(|d| {
                    if forward {
                        i.checked_sub(d)
                    } else {
                        Some(i + d)
                    }
                })
                .filter(|&j| j < n)
                .find_map(|j| pupil(&records[j]))
            else {
                continue;
            };
            let Some(frame) = image(i) else {
                continue;
            };
            let r = &records[i];
            let again = measure_frame(
                r.frame,
                r.t_s,
                r.file.clone(),
                Ok(&frame),
                options,
                blocks,
                Some(&previous),
            );
            if pupil(&again).is_some() {
                records[i] = again;
            }
        }
    }
}

/// Measures frames held in memory, [`TRACKING_CHUNK`] at a time in parallel; `base` is
/// the first frame's index.
fn measure_in_chunks(
    frames: &[(f64, GrayFrame)],
    base: usize,
    options: &ExtractOptions,
    blocks: Option<&[bool]>,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<FrameRecord> {
    let done = std::sync::atomic::AtomicUsize::new(base);
    let mut records: Vec<FrameRecord> = frames
        .par_chunks(TRACKING_CHUNK)
        .enumerate()
        .flat_map_iter(|(c, chunk)| {
            let mut previous: Option<PupilFit> = None;
            let done = &done;
            chunk.iter().enumerate().map(move |(k, (t_s, image))| {
                let record = measure_frame(
                    base + c * TRACKING_CHUNK + k,
                    *t_s,
                    String::new(),
                    Ok(image),
                    options,
                    blocks,
                    previous.as_ref(),
                );
                previous = record.detection.and_then(|d| d.pupil);
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                record
            })
        })
        .collect();
    retrack_gaps(&mut records, options, blocks, &|k| {
        frames.get(k).map(|f| f.1.clone())
    });
    records
}

/// Extracts frames held in memory (`(t_s, frame)` in order), e.g. rendered by the simulator.
pub fn extract_frames(frames: &[(f64, GrayFrame)], options: &ExtractOptions) -> Vec<FrameRecord> {
    let sample: Vec<GrayFrame> = overlay_sample(frames.len())
        .into_iter()
        .map(|i| frames[i].1.clone())
        .collect();
    let blocks = overlay_for(&sample, options).map(|m| m.blocks());
    let mut records = measure_in_chunks(frames, 0, options, blocks.as_deref(), &|_| {});
    finish_records(&mut records, options);
    records
}

/// Extracts every frame of a video (decoded by ffmpeg), 256 frames at a time in parallel.
pub fn extract_video(
    video: &mut VideoFile,
    options: &ExtractOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Extraction, ExtractError> {
    let mut records = Vec::new();
    let mut overlay: Option<OverlayMask> = None;
    let mut blocks: Option<Vec<bool>> = None;
    let mut first_chunk = true;
    loop {
        let mut chunk = Vec::with_capacity(256);
        while chunk.len() < 256 {
            match video.read_frame()? {
                Some(f) => chunk.push(f),
                None => break,
            }
        }
        if chunk.is_empty() {
            break;
        }
        if first_chunk {
            let sample: Vec<GrayFrame> = overlay_sample(chunk.len())
                .into_iter()
                .map(|i| chunk[i].1.clone())
                .collect();
            overlay = overlay_for(&sample, options);
            blocks = overlay.as_ref().map(OverlayMask::blocks);
        }
        first_chunk = false;
        let base = records.len();
        let mut part = measure_in_chunks(&chunk, base, options, blocks.as_deref(), progress);
        records.append(&mut part);
    }
    finish_records(&mut records, options);
    Ok(Extraction {
        records,
        unreadable: Vec::new(),
        overlay,
    })
}

/// One FRAMES.csv row (docs/design.md §6: the first five columns are binding). Pixel columns are
/// square pixels (x scaled by the pixel aspect).
#[derive(Debug, serde::Serialize)]
struct FramesRow<'a> {
    frame: usize,
    t_s: String,
    pupil_mm: String,
    refraction_d: String,
    valid: u8,
    reason: &'static str,
    sphere_d: String,
    cylinder_d: String,
    axis_deg: String,
    pupil_x_px: String,
    pupil_y_px: String,
    pupil_diameter_px: String,
    ring_x_px: String,
    ring_y_px: String,
    ring_major_px: String,
    ring_minor_px: String,
    ring_angle_deg: String,
    ring_rms_px: String,
    combing: String,
    file: &'a str,
    detail: &'static str,
    ring_used: String,
    ring_se_d: String,
    ring_width_px: String,
    lid_cover: String,
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or(String::new(), |x| format!("{x:.digits$}"))
}

/// FRAMES.csv text.
pub fn frames_csv(records: &[FrameRecord]) -> String {
    let mut writer = csv::Writer::from_writer(Vec::with_capacity(records.len() * 180 + 256));
    for r in records {
        let pupil = r.detection.and_then(|d| d.pupil).map(|p| p.ellipse);
        let ring = r.detection.and_then(|d| d.ring);
        let re = r.refraction;
        let row = FramesRow {
            frame: r.frame,
            t_s: format!("{:.6}", r.t_s),
            pupil_mm: opt(r.pupil_mm, 4),
            refraction_d: opt(re.map(|x| x.m_d), 4),
            valid: u8::from(r.valid()),
            reason: r.verdict.reason.as_str(),
            sphere_d: opt(re.map(|x| x.sphere_d), 4),
            cylinder_d: opt(re.map(|x| x.cylinder_d), 4),
            axis_deg: opt(re.map(|x| x.axis_deg), 1),
            pupil_x_px: opt(pupil.map(|p| p.cx), 3),
            pupil_y_px: opt(pupil.map(|p| p.cy), 3),
            pupil_diameter_px: opt(pupil.map(|p| p.mean_diameter()), 3),
            ring_x_px: opt(ring.map(|g| g.ellipse.cx), 3),
            ring_y_px: opt(ring.map(|g| g.ellipse.cy), 3),
            ring_major_px: opt(ring.map(|g| 2.0 * g.ellipse.semi_major), 3),
            ring_minor_px: opt(ring.map(|g| 2.0 * g.ellipse.semi_minor), 3),
            ring_angle_deg: opt(ring.map(|g| g.ellipse.angle_rad.to_degrees()), 1),
            ring_rms_px: opt(ring.map(|g| g.rms_px), 3),
            combing: opt(r.detection.map(|d| d.combing), 3),
            file: &r.file,
            detail: r.verdict.detail.code(),
            ring_used: opt(ring.map(|g| g.inlier_fraction), 3),
            ring_se_d: opt(r.refraction_se_d, 4),
            ring_width_px: opt(ring.map(|g| g.width_px), 3),
            lid_cover: opt(
                r.detection
                    .and_then(|d| d.pupil)
                    .map(|p| p.lid.map_or(0.0, |l| l.cover_fraction)),
                3,
            ),
        };
        // Writing into memory cannot fail.
        let _ = writer.serialize(row);
    }
    let bytes = writer.into_inner().unwrap_or_default();
    String::from_utf8(bytes).unwrap_or_default()
}

/// Writes FRAMES.csv at `path` and its column sidecar beside it (`frames.json` for
/// `frames.csv`).
pub fn write_frames_csv(path: &Path, records: &[FrameRecord]) -> Result<(), ExtractError> {
    let csv = frames_csv(records);
    let sidecar = crate::base::columns::sidecar_json(&csv, super::columns::FRAMES);
    write_atomically(
        &crate::base::columns::sidecar_path(path),
        sidecar.as_bytes(),
    )?;
    write_atomically(path, csv.as_bytes())
}

/// Writes a file so that readers see the old or the new content, never half of it.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ExtractError> {
    crate::base::atomic_file::write(path, bytes)
        .map_err(|source| ExtractError::File(FileError::write(path, source)))
}

//! Extraction over a clip: per-frame detection in parallel (rayon), the single-frame
//! verdict, calibration, the temporal rules, and FRAMES.csv.

use std::path::Path;

use rayon::prelude::*;

use super::calibration::{Calibration, RawMeasure, Refraction};
use super::detect::{Detection, DetectorOptions, FrameView, detect, static_overlay_mask};
use super::quality::{QualityOptions, TemporalInput, apply};
use super::{ExtractError, Reason, pixel_aspect_for};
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

/// One frame's result: the FRAMES.csv row.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    pub frame: usize,
    pub t_s: f64,
    pub file: String,
    pub detection: Option<Detection>,
    pub reason: Reason,
    pub pupil_mm: Option<f64>,
    pub refraction: Option<Refraction>,
}

impl FrameRecord {
    pub fn valid(&self) -> bool {
        self.reason.is_valid()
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
            reason: self.reason,
            ring_diameter_px: self.ring_diameter_px(),
            pupil_diameter_px: self.pupil_diameter_px(),
        }
    }
}

/// The verdict one frame allows on its own.
pub fn single_frame_reason(d: &Detection, options: &DetectorOptions) -> Reason {
    let Some(pupil) = d.pupil else {
        // A clear ring means the eye is open: the pupil edge alone failed.
        let clear_ring = d
            .ring
            .is_some_and(|r| r.inlier_fraction >= 0.7 && r.rms_px <= 0.2);
        return if clear_ring {
            Reason::PoorFit
        } else {
            Reason::Blink
        };
    };
    let lid_cuts = |top_y: f64| pupil.lid_margin_y.is_some_and(|y| y > top_y - 2.0);
    let Some(ring) = d.ring else {
        return if lid_cuts(pupil.ellipse.cy) {
            Reason::Lid
        } else {
            Reason::NoRing
        };
    };
    let e = &ring.ellipse;
    if lid_cuts(e.cy - e.semi_major) {
        return Reason::Lid;
    }
    if d.combing > options.comb_threshold {
        return Reason::Combing;
    }
    // The ring must lie inside the pupil, or its size is clipped.
    let offset = (e.cx - pupil.ellipse.cx).hypot(e.cy - pupil.ellipse.cy);
    if offset + e.semi_major + 1.0 > pupil.ellipse.semi_minor
        || ring.rms_px > 0.3
        || ring.inlier_fraction < 0.5
        || e.semi_minor < 0.8 * e.semi_major
        || ring.max_gap_deg > 150.0
    {
        return Reason::PoorFit;
    }
    Reason::Ok
}

/// Detects, judges and calibrates one frame (the temporal rules come later).
pub fn measure_frame(
    frame: usize,
    t_s: f64,
    file: String,
    image: Result<&GrayFrame, &FrameError>,
    options: &ExtractOptions,
    mask: Option<&[bool]>,
) -> FrameRecord {
    let Ok(image) = image else {
        return FrameRecord {
            frame,
            t_s,
            file,
            detection: None,
            reason: Reason::Unreadable,
            pupil_mm: None,
            refraction: None,
        };
    };
    let aspect = aspect_for(options, image);
    let view = FrameView::new(image, aspect, mask);
    let detection = detect(&view, &options.detector);
    let reason = single_frame_reason(&detection, &options.detector);
    let cal = options.calibration;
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
        detection: Some(detection),
        reason,
    }
}

/// The pixel aspect used for a frame: the option, else the calibration's, else the format's.
pub fn aspect_for(options: &ExtractOptions, image: &GrayFrame) -> f64 {
    options
        .pixel_aspect
        .or(options.calibration.and_then(|c| c.pixel_aspect))
        .unwrap_or_else(|| pixel_aspect_for(image.width, image.height))
}

/// Applies the temporal rules to records in frame order.
pub fn finish_records(records: &mut [FrameRecord], options: &ExtractOptions) {
    let scale = options.calibration.unwrap_or(Calibration::NOMINAL);
    let inputs: Vec<TemporalInput> = records
        .iter()
        .map(|r| {
            let pupil = r.detection.and_then(|d| d.pupil);
            TemporalInput {
                t_s: r.t_s,
                reason: r.reason,
                // The ring's centre is the more precise position when there is one.
                centre_mm: r
                    .detection
                    .and_then(|d| d.ring.map(|g| g.ellipse).or(pupil.map(|p| p.ellipse)))
                    .map(|e| (e.cx / scale.px_per_mm, e.cy / scale.px_per_mm)),
                refraction_d: r
                    .detection
                    .and_then(|d| d.ring)
                    .map(|g| scale.refraction(&g.ellipse).m_d),
                pupil_mm: pupil.map(|p| scale.pupil_mm(p.ellipse.mean_diameter())),
                lid_in_pupil: pupil.is_some_and(|p| p.lid_margin_y.is_some()),
            }
        })
        .collect();
    for (record, reason) in records.iter_mut().zip(apply(&inputs, &options.quality)) {
        record.reason = reason;
    }
}

/// A clip's extraction: every frame's record, and the frames that could not be read.
#[derive(Debug)]
pub struct Extraction {
    pub records: Vec<FrameRecord>,
    pub unreadable: Vec<(usize, FrameError)>,
    /// Pixels masked as static OSD.
    pub masked_pixels: usize,
}

fn name_of(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Up to 25 frames spread over the clip, for the static-overlay mask.
fn overlay_sample(n: usize) -> Vec<usize> {
    let k = n.min(25);
    (0..k).map(|i| i * n / k.max(1)).collect()
}

/// Extracts every frame of a directory; `progress` is called with the count of frames done.
pub fn extract_dir(
    dir: &ImageDir,
    options: &ExtractOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Extraction {
    let sample: Vec<GrayFrame> = if options.no_overlay_mask {
        Vec::new()
    } else {
        overlay_sample(dir.len())
            .into_iter()
            .filter_map(|i| dir.load(i).ok())
            .collect()
    };
    let mask = static_overlay_mask(&sample);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(FrameRecord, Option<FrameError>)> = (0..dir.len())
        .into_par_iter()
        .map(|i| {
            let entry = &dir.entries()[i];
            let loaded = dir.load(i);
            let record = measure_frame(
                i,
                entry.t_s,
                name_of(&entry.path),
                loaded.as_ref(),
                options,
                mask.as_deref(),
            );
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            (record, loaded.err())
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
    finish_records(&mut records, options);
    Extraction {
        records,
        unreadable,
        masked_pixels: mask.map_or(0, |m| m.iter().filter(|v| **v).count()),
    }
}

/// Extracts frames held in memory (`(t_s, frame)` in order), e.g. rendered by the simulator.
pub fn extract_frames(frames: &[(f64, GrayFrame)], options: &ExtractOptions) -> Vec<FrameRecord> {
    let mask = if options.no_overlay_mask {
        None
    } else {
        let sample: Vec<GrayFrame> = overlay_sample(frames.len())
            .into_iter()
            .map(|i| frames[i].1.clone())
            .collect();
        static_overlay_mask(&sample)
    };
    let mut records: Vec<FrameRecord> = frames
        .par_iter()
        .enumerate()
        .map(|(i, (t_s, image))| {
            measure_frame(i, *t_s, String::new(), Ok(image), options, mask.as_deref())
        })
        .collect();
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
    let mut mask: Option<Vec<bool>> = None;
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
        if first_chunk && !options.no_overlay_mask {
            let sample: Vec<GrayFrame> = overlay_sample(chunk.len())
                .into_iter()
                .map(|i| chunk[i].1.clone())
                .collect();
            mask = static_overlay_mask(&sample);
        }
        first_chunk = false;
        let base = records.len();
        let done = std::sync::atomic::AtomicUsize::new(base);
        let mut part: Vec<FrameRecord> = chunk
            .par_iter()
            .enumerate()
            .map(|(k, (t_s, image))| {
                let r = measure_frame(
                    base + k,
                    *t_s,
                    String::new(),
                    Ok(image),
                    options,
                    mask.as_deref(),
                );
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                r
            })
            .collect();
        records.append(&mut part);
    }
    finish_records(&mut records, options);
    Ok(Extraction {
        records,
        unreadable: Vec::new(),
        masked_pixels: mask.map_or(0, |m| m.iter().filter(|v| **v).count()),
    })
}

/// The FRAMES.csv header (DESIGN §6: the first five columns are binding).
pub const FRAMES_HEADER: &str = "frame,t_s,pupil_mm,refraction_d,valid,reason,sphere_d,cylinder_d,axis_deg,\
pupil_x_px,pupil_y_px,pupil_diameter_px,ring_x_px,ring_y_px,ring_major_px,ring_minor_px,ring_angle_deg,\
ring_rms_px,combing,file";

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or(String::new(), |x| format!("{x:.digits$}"))
}

/// FRAMES.csv text. Pixel columns are square pixels (x scaled by the pixel aspect).
pub fn frames_csv(records: &[FrameRecord]) -> String {
    let mut s = String::with_capacity(records.len() * 160 + 256);
    s.push_str(FRAMES_HEADER);
    s.push('\n');
    for r in records {
        let pupil = r.detection.and_then(|d| d.pupil).map(|p| p.ellipse);
        let ring = r.detection.and_then(|d| d.ring);
        let re = r.refraction;
        let fields = [
            r.frame.to_string(),
            format!("{:.6}", r.t_s),
            opt(r.pupil_mm, 4),
            opt(re.map(|x| x.m_d), 4),
            u8::from(r.valid()).to_string(),
            r.reason.as_str().to_string(),
            opt(re.map(|x| x.sphere_d), 4),
            opt(re.map(|x| x.cylinder_d), 4),
            opt(re.map(|x| x.axis_deg), 1),
            opt(pupil.map(|p| p.cx), 3),
            opt(pupil.map(|p| p.cy), 3),
            opt(pupil.map(|p| p.mean_diameter()), 3),
            opt(ring.map(|g| g.ellipse.cx), 3),
            opt(ring.map(|g| g.ellipse.cy), 3),
            opt(ring.map(|g| 2.0 * g.ellipse.semi_major), 3),
            opt(ring.map(|g| 2.0 * g.ellipse.semi_minor), 3),
            opt(ring.map(|g| g.ellipse.angle_rad.to_degrees()), 1),
            opt(ring.map(|g| g.rms_px), 3),
            opt(r.detection.map(|d| d.combing), 3),
            r.file.clone(),
        ];
        s.push_str(&fields.join(","));
        s.push('\n');
    }
    s
}

/// Writes a file so that readers see the old or the new content, never half of it.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), ExtractError> {
    crate::atomic_file::write(path, bytes).map_err(|source| ExtractError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Counts of each reason.
pub fn reason_counts(records: &[FrameRecord]) -> Vec<(Reason, usize)> {
    Reason::ALL
        .into_iter()
        .map(|r| (r, records.iter().filter(|x| x.reason == r).count()))
        .filter(|(_, n)| *n > 0)
        .collect()
}

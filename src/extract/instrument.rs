//! What an autorefractor's picture looks like, learned by `accom calibrate` from the
//! calibration recording and stored in the calibration file, so `accom extract` searches
//! what this instrument produces and can say when a clip does not look like it.
//!
//! Learned: the pupil and ring sizes to search (the pupil from a physiological 1.6–9 mm at
//! the calibrated scale, the ring from the diameters the trial lenses produced, widened by
//! 3 D), how far the ring sits from the pupil's centre, how prominent and how wide its
//! ridge is, a fixed-size ghost ring (a circle of ridges whose size stays
//! put while the trial lenses change the ring), the pupil and iris levels, the picture's
//! active area and circular field stop, and the burned-in overlay.

use super::detect::{Detection, SearchPrior};
use super::ellipse::{Circle, RayCandidates, ransac_circle, strongest_on_circle};
use super::overlay_mask::OverlayMask;
use super::ring::{GhostCentre, GhostRing, RingPrior};
use crate::base::robust::median;
use crate::hardware::camera::GrayFrame;

/// The learned appearance of one instrument (sizes in square pixels, levels 0..1).
#[derive(Debug, Clone, PartialEq)]
pub struct InstrumentModel {
    pub pupil_search_diameter_px: (f64, f64),
    pub pupil_min_score: f64,
    pub ring_search_diameter_px: (f64, f64),
    pub ring_max_offset_px: f64,
    pub ring_prominence: f64,
    /// The ring's ridge width (standard deviation) in the calibration recording: rings
    /// blurrier than this are measured smaller, and are corrected to it (see
    /// [`super::ring::RingPrior::width_px`]). `None` in calibrations from before it was
    /// learned.
    pub ring_width_px: Option<f64>,
    pub ghost: Option<GhostRing>,
    pub pupil_level: f64,
    pub iris_level: f64,
    /// Columns `x0..x1` and rows `y0..y1` (raw pixels) that are not black.
    pub active_area_px: (usize, usize, usize, usize),
    /// A circular field stop, square pixels.
    pub field_stop: Option<Circle>,
    pub overlay: Option<OverlayMask>,
}

/// One calibration frame as learning needs it.
#[derive(Debug, Clone, Copy)]
pub struct LearnFrame {
    pub detection: Detection,
    /// The extractor kept the frame.
    pub valid: bool,
    /// The known refraction, where TRUTH.csv gives one.
    pub refraction_d: Option<f64>,
}

/// What is known of the instrument when learning its appearance.
#[derive(Debug, Clone, Copy)]
pub struct Scales {
    pub pixel_aspect: f64,
    pub px_per_mm: Option<f64>,
    pub ring_slope_px_per_d: f64,
}

/// Pupil diameters a subject can have, mm (constricted to dilated, with margin).
const PUPIL_RANGE_MM: (f64, f64) = (1.6, 9.0);
/// How far beyond the calibrated refractions a ring is searched for, D.
const RING_MARGIN_D: f64 = 3.0;

impl InstrumentModel {
    /// What the detector searches for on this instrument.
    pub fn search_prior(&self) -> SearchPrior {
        SearchPrior {
            pupil_diameter_px: self.pupil_search_diameter_px,
            min_pupil_score: self.pupil_min_score as f32,
            ring: RingPrior {
                min_diameter_px: self.ring_search_diameter_px.0,
                max_diameter_px: self.ring_search_diameter_px.1,
                max_offset_px: self.ring_max_offset_px,
                ghost: self.ghost,
                prominence: Some(self.ring_prominence),
                width_px: self.ring_width_px,
            },
        }
    }

    /// Learns the appearance from a calibration recording's detections (made without a
    /// prior) and frames sampled over it. `None` when no frame was measured.
    pub fn learn(frames: &[LearnFrame], sample: &[GrayFrame], scales: &Scales) -> Option<Self> {
        let valid: Vec<&Detection> = frames
            .iter()
            .filter(|f| f.valid)
            .map(|f| &f.detection)
            .collect();
        let pupils: Vec<_> = valid.iter().filter_map(|d| d.pupil).collect();
        let rings: Vec<_> = valid.iter().filter_map(|d| d.ring).collect();
        if pupils.is_empty() || rings.is_empty() {
            return None;
        }
        let first = sample.first()?;
        let frame_limit =
            0.96 * (first.width as f64 * scales.pixel_aspect).min(first.height as f64);
        let pupil_d: Vec<f64> = pupils.iter().map(|p| p.ellipse.mean_diameter()).collect();
        let (pd_lo, pd_hi) = min_max(&pupil_d);
        let pupil_search = match scales.px_per_mm {
            Some(ppm) => (PUPIL_RANGE_MM.0 * ppm, PUPIL_RANGE_MM.1 * ppm),
            None => (0.4 * pd_lo, 1.6 * pd_hi),
        };
        let pupil_search = (
            pupil_search.0.max(16.0),
            pupil_search
                .1
                .min(frame_limit)
                .max(pupil_search.0.max(16.0) + 4.0),
        );
        let mut scores: Vec<f64> = valid
            .iter()
            .filter_map(|d| d.candidate.map(|c| f64::from(c.score)))
            .collect();
        let pupil_min_score = (0.25 * median(&mut scores)).clamp(0.02, 0.08);
        let ring_d: Vec<f64> = rings.iter().map(|r| r.ellipse.mean_diameter()).collect();
        let (rd_lo, rd_hi) = min_max(&ring_d);
        let widen = |d: f64| (scales.ring_slope_px_per_d.abs() * RING_MARGIN_D).max(0.15 * d);
        let ring_search = ((rd_lo - widen(rd_lo)).max(4.0), rd_hi + widen(rd_hi));
        let offsets: Vec<f64> = valid
            .iter()
            .filter_map(|d| {
                let (p, r) = (d.pupil?.ellipse, d.ring?.ellipse);
                Some((p.cx - r.cx).hypot(p.cy - r.cy))
            })
            .collect();
        let (_, offset_max) = min_max(&offsets);
        let ring_max_offset_px = (2.0 * offset_max + 3.0)
            .max(scales.px_per_mm.map_or(0.0, |ppm| 0.4 * ppm))
            .max(0.2 * median(&mut ring_d.clone()));
        let ring_prominence = median(&mut rings.iter().map(|r| r.prominence).collect::<Vec<f64>>());
        let ring_width_px = median(&mut rings.iter().map(|r| r.width_px).collect::<Vec<f64>>());
        let (active_area_px, field_stop) = active_area(sample, scales.pixel_aspect);
        Some(InstrumentModel {
            pupil_search_diameter_px: pupil_search,
            pupil_min_score,
            ring_search_diameter_px: ring_search,
            ring_max_offset_px,
            ring_prominence,
            ring_width_px: Some(ring_width_px),
            ghost: ghost_ring(frames),
            pupil_level: median(&mut pupils.iter().map(|p| p.pupil_level).collect::<Vec<f64>>()),
            iris_level: median(&mut pupils.iter().map(|p| p.iris_level).collect::<Vec<f64>>()),
            active_area_px,
            field_stop,
            overlay: OverlayMask::learn(sample).filter(|m| m.count() > 0),
        })
    }

    /// Differences between a clip and this instrument, each a sentence saying what
    /// differs; empty when the clip looks like the calibration recording.
    pub fn compare(&self, clip: &ClipAppearance) -> Vec<String> {
        let mut out = Vec::new();
        if clip.frames == 0 {
            return out;
        }
        let found = clip.pupils as f64 / clip.frames as f64;
        if found < 0.5 {
            out.push(format!(
                "a pupil was found in only {:.0} % of the frames; most common failure: {}",
                100.0 * found,
                clip.common_failure.as_deref().unwrap_or("none")
            ));
        }
        if clip.pupils > 0 {
            let calibrated = self.iris_level - self.pupil_level;
            let seen = clip.iris_level - clip.pupil_level;
            if calibrated > 0.0 && !(0.4..=2.5).contains(&(seen / calibrated)) {
                out.push(format!(
                    "the iris stands {seen:.2} above the pupil here, {calibrated:.2} in the calibration \
                     recording (pupil {:.2} vs {:.2}, iris {:.2} vs {:.2}): other lighting, gain or instrument?",
                    clip.pupil_level, self.pupil_level, clip.iris_level, self.iris_level
                ));
            }
        }
        if clip.rings > 0 {
            let outside = clip.rings_outside_range as f64 / clip.rings as f64;
            if outside > 0.1 {
                out.push(format!(
                    "{:.0} % of the rings are outside the calibrated {:.0}–{:.0} px: refraction beyond \
                     the calibration's range, or another instrument",
                    100.0 * outside,
                    self.ring_search_diameter_px.0,
                    self.ring_search_diameter_px.1
                ));
            }
        }
        if let (Some(known), Some(seen)) = (&self.overlay, &clip.overlay) {
            let kept = known.overlap_with(seen);
            if kept < 0.5 {
                out.push(format!(
                    "only {:.0} % of the calibration recording's burned-in overlay is in this clip: \
                     another instrument or display mode?",
                    100.0 * kept
                ));
            }
        }
        match (&self.field_stop, &clip.field_stop) {
            (Some(a), Some(b)) => {
                let moved = (a.cx - b.cx).hypot(a.cy - b.cy);
                if moved > 0.05 * a.r || (a.r - b.r).abs() > 0.05 * a.r {
                    out.push(format!(
                        "the field stop is at ({:.0}, {:.0}) r {:.0} px here, ({:.0}, {:.0}) r {:.0} px \
                         in the calibration recording",
                        b.cx, b.cy, b.r, a.cx, a.cy, a.r
                    ));
                }
            }
            (Some(_), None) => out.push(
                "the calibration recording has a circular field stop and this clip has none".into(),
            ),
            (None, Some(_)) => out.push(
                "this clip has a circular field stop and the calibration recording has none".into(),
            ),
            (None, None) => {}
        }
        out
    }
}

fn min_max(v: &[f64]) -> (f64, f64) {
    v.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(*x), hi.max(*x))
        })
}

/// A circle of ridges whose size stays put while the trial lenses change the ring: seen as
/// the second circle in at least a quarter of the frames, and near that size in 30 % of the
/// frames with a ring, spread over at least two lenses 1.5 D or more apart. A reflection
/// inside the instrument, not the ring.
fn ghost_ring(frames: &[LearnFrame]) -> Option<GhostRing> {
    /// One circle of ridges in a calibration frame.
    struct Seen {
        diameter_px: f64,
        refraction_d: f64,
        /// As the second circle: its prominence, and how far its centre is from the ring's
        /// and from the pupil's.
        second: Option<(f64, f64, f64)>,
    }
    let circles: Vec<Seen> = frames
        .iter()
        .filter_map(|f| {
            let (pupil, ring) = (f.detection.pupil?, f.detection.ring?);
            let r = f.refraction_d?;
            let (e, p) = (ring.ellipse, pupil.ellipse);
            Some(
                std::iter::once(Seen {
                    diameter_px: e.mean_diameter(),
                    refraction_d: r,
                    second: None,
                })
                .chain(ring.other_circle.map(|o| Seen {
                    diameter_px: 2.0 * o.circle.r,
                    refraction_d: r,
                    second: Some((
                        o.prominence,
                        (o.circle.cx - e.cx).hypot(o.circle.cy - e.cy),
                        (o.circle.cx - p.cx).hypot(o.circle.cy - p.cy),
                    )),
                })),
            )
        })
        .flatten()
        .collect();
    let frames_with_ring = frames
        .iter()
        .filter(|f| f.detection.ring.is_some() && f.refraction_d.is_some())
        .count();
    if frames_with_ring < 6 {
        return None;
    }
    let mut best: Option<(usize, GhostRing)> = None;
    for seen in &circles {
        if seen.second.is_none() {
            continue;
        }
        let d = seen.diameter_px;
        let near: Vec<&Seen> = circles
            .iter()
            .filter(|c| (c.diameter_px - d).abs() <= 1.5)
            .collect();
        let as_second: Vec<(f64, f64, f64)> = near.iter().filter_map(|c| c.second).collect();
        // Lenses (to the nearest 0.5 D) with at least two frames near this size.
        let mut lenses: Vec<i64> = near
            .iter()
            .map(|c| (c.refraction_d * 2.0).round() as i64)
            .collect();
        lenses.sort_unstable();
        let mut counted: Vec<i64> = Vec::new();
        for w in lenses.windows(2) {
            if w[0] == w[1] && counted.last() != Some(&w[0]) {
                counted.push(w[0]);
            }
        }
        let spread = counted
            .last()
            .zip(counted.first())
            .map_or(0, |(hi, lo)| hi - lo);
        if as_second.len() >= 3
            && as_second.len() as f64 >= 0.25 * frames_with_ring as f64
            && counted.len() >= 2
            && spread >= 3
            && near.len() as f64 >= 0.3 * frames_with_ring as f64
            && best.as_ref().is_none_or(|(n, _)| near.len() > *n)
        {
            let mut diameters: Vec<f64> = near.iter().map(|c| c.diameter_px).collect();
            let centre = median(&mut diameters);
            let mut deviations: Vec<f64> = diameters.iter().map(|e| (e - centre).abs()).collect();
            let column = |k: usize| {
                median(
                    &mut as_second
                        .iter()
                        .map(|s| [s.0, s.1, s.2][k])
                        .collect::<Vec<f64>>(),
                )
            };
            let (prominence, from_ring, from_pupil) = (column(0), column(1), column(2));
            // Centred on whichever it keeps closer to (a pixel or two, where the other is
            // off by the ring's offset from the pupil).
            let on = if from_ring.min(from_pupil) < 3.0 && (from_ring - from_pupil).abs() > 1.0 {
                Some(if from_ring < from_pupil {
                    GhostCentre::Ring
                } else {
                    GhostCentre::Pupil
                })
            } else {
                None
            };
            best = Some((
                near.len(),
                GhostRing {
                    diameter_px: centre,
                    scatter_px: (1.4826 * median(&mut deviations)).max(0.1),
                    prominence: Some(prominence),
                    centre: on,
                },
            ));
        }
    }
    best.map(|(_, g)| g)
}

/// The picture's non-black area, and a circular field stop when its edge is a circle.
fn active_area(
    sample: &[GrayFrame],
    pixel_aspect: f64,
) -> ((usize, usize, usize, usize), Option<Circle>) {
    let Some(first) = sample.first() else {
        return ((0, 0, 0, 0), None);
    };
    let (w, h) = (first.width, first.height);
    let full = ((0, w, 0, h), None);
    let same: Vec<&GrayFrame> = sample
        .iter()
        .filter(|f| f.width == w && f.height == h)
        .collect();
    if same.is_empty() || w < 16 || h < 16 {
        return full;
    }
    let mut brightest = vec![0f32; w * h];
    for f in &same {
        for (b, v) in brightest.iter_mut().zip(f.to_unit_f32()) {
            *b = b.max(v);
        }
    }
    let typical = crate::base::robust::high_median(&mut brightest.clone());
    // Black is well below the typical level of the picture in every frame.
    let threshold = (0.35 * typical).max(0.04);
    let active = |x: usize, y: usize| brightest[y * w + x] > threshold;
    let col_active = |x: usize| (0..h).filter(|y| active(x, *y)).count() > h / 20;
    let row_active = |y: usize| (0..w).filter(|x| active(*x, y)).count() > w / 20;
    let x0 = (0..w).find(|x| col_active(*x)).unwrap_or(0);
    let x1 = (0..w).rev().find(|x| col_active(*x)).map_or(w, |x| x + 1);
    let y0 = (0..h).find(|y| row_active(*y)).unwrap_or(0);
    let y1 = (0..h).rev().find(|y| row_active(*y)).map_or(h, |y| y + 1);
    if x1 <= x0 || y1 <= y0 {
        return full;
    }
    // The edge of the active area along rays from its middle: a circle, or not.
    let (cx, cy) = (0.5 * (x0 + x1) as f64, 0.5 * (y0 + y1) as f64);
    let reach = ((x1 - x0) as f64).hypot((y1 - y0) as f64);
    let mut rays: Vec<RayCandidates> = Vec::new();
    let mut touching_frame = 0;
    for k in 0..72 {
        let t = k as f64 * std::f64::consts::TAU / 72.0;
        let (ux, uy) = (t.cos(), t.sin());
        let mut last_active = None;
        let mut r = 0.0;
        while r < reach {
            let (x, y) = (cx + r * ux, cy + r * uy);
            if x < 0.0 || y < 0.0 || x >= w as f64 || y >= h as f64 {
                break;
            }
            if active(x as usize, y as usize) {
                last_active = Some((x, y));
            }
            r += 1.0;
        }
        if let Some((x, y)) = last_active {
            let at_frame_edge = x < 2.0 || y < 2.0 || x > w as f64 - 3.0 || y > h as f64 - 3.0;
            if at_frame_edge {
                touching_frame += 1;
            } else {
                rays.push(
                    vec![((x + 0.5) * pixel_aspect, y + 0.5)]
                        .into_iter()
                        .map(|p| (p, 1.0))
                        .collect(),
                );
            }
        }
    }
    let area = (x0, x1, y0, y1);
    if rays.len() < 24 || touching_frame > 48 {
        return (area, None);
    }
    let stop = ransac_circle(&rays, 3.0, 120).filter(|c| {
        let on = strongest_on_circle(&rays, c, 3.0)
            .iter()
            .filter(|p| p.is_some())
            .count();
        on as f64 >= 0.7 * rays.len() as f64
    });
    (area, stop)
}

/// What a clip's frames look like, for [`InstrumentModel::compare`].
#[derive(Debug, Clone, Default)]
pub struct ClipAppearance {
    pub frames: usize,
    pub pupils: usize,
    pub rings: usize,
    pub rings_outside_range: usize,
    pub pupil_level: f64,
    pub iris_level: f64,
    /// The most frequent reason no pupil was found, described.
    pub common_failure: Option<String>,
    pub overlay: Option<OverlayMask>,
    pub field_stop: Option<Circle>,
}

impl ClipAppearance {
    /// Summarises a clip's detections and sampled frames against an instrument's ranges.
    pub fn of(
        detections: &[Detection],
        sample: &[GrayFrame],
        pixel_aspect: f64,
        model: &InstrumentModel,
    ) -> Self {
        let pupils: Vec<_> = detections.iter().filter_map(|d| d.pupil).collect();
        let rings: Vec<_> = detections.iter().filter_map(|d| d.ring).collect();
        let (lo, hi) = model.ring_search_diameter_px;
        let mut failures: Vec<(&'static str, String)> = detections
            .iter()
            .filter_map(|d| d.pupil_failure.map(|f| (f.code(), f.describe())))
            .collect();
        failures.sort_by_key(|(c, _)| *c);
        let mut common: Option<(usize, String)> = None;
        let mut k = 0;
        while k < failures.len() {
            let code = failures[k].0;
            let n = failures[k..].iter().take_while(|(c, _)| *c == code).count();
            if common.as_ref().is_none_or(|(m, _)| n > *m) {
                common = Some((n, format!("{code} ({})", failures[k].1)));
            }
            k += n;
        }
        ClipAppearance {
            frames: detections.len(),
            pupils: pupils.len(),
            rings: rings.len(),
            rings_outside_range: rings
                .iter()
                .filter(|r| {
                    let d = r.ellipse.mean_diameter();
                    d < lo || d > hi
                })
                .count(),
            pupil_level: median(&mut pupils.iter().map(|p| p.pupil_level).collect::<Vec<f64>>()),
            iris_level: median(&mut pupils.iter().map(|p| p.iris_level).collect::<Vec<f64>>()),
            common_failure: common.map(|(_, s)| s),
            overlay: OverlayMask::learn(sample),
            field_stop: active_area(sample, pixel_aspect).1,
        }
    }
}

//! Why frames were rejected: counts per stage (candidate, pupil, ring, fit checks, temporal
//! rules), per verdict and detail with a sentence each, and a few example frames of every
//! verdict spread over the clip (for overlay images), as the report that `accom extract
//! --explain DIR` and `accom calibrate --explain DIR` write.

use std::collections::BTreeMap;

use super::Reason;
use super::pipeline::FrameRecord;
use crate::base::file_error::FileError;

/// Frames that passed each stage of the extractor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageCounts {
    pub frames: usize,
    pub readable: usize,
    pub candidate: usize,
    pub pupil: usize,
    pub ring: usize,
    /// Kept by the single-frame checks (lid, combing, ring fit).
    pub single_frame_ok: usize,
    /// Kept after the temporal rules too.
    pub valid: usize,
}

/// One verdict with one detail: how often, an example sentence, example frames.
#[derive(Debug, Clone, PartialEq)]
pub struct VerdictGroup {
    pub reason: Reason,
    pub detail_code: &'static str,
    pub count: usize,
    /// The description of the group's first frame.
    pub example: String,
    /// Up to `per_group` frames spread over the group.
    pub frames: Vec<usize>,
}

/// The diagnosis of one extraction.
#[derive(Debug, Clone, PartialEq)]
pub struct Explanation {
    pub stages: StageCounts,
    /// Most frequent first.
    pub groups: Vec<VerdictGroup>,
}

/// Groups records by verdict and detail, keeping up to `per_group` example frames each.
pub fn explain(records: &[FrameRecord], per_group: usize) -> Explanation {
    let mut stages = StageCounts {
        frames: records.len(),
        ..StageCounts::default()
    };
    let mut groups: BTreeMap<(&'static str, &'static str), (Reason, Vec<usize>, String)> =
        BTreeMap::new();
    for r in records {
        if r.reason() != Reason::Unreadable {
            stages.readable += 1;
        }
        if let Some(d) = &r.detection {
            stages.candidate += usize::from(d.candidate.is_some());
            stages.pupil += usize::from(d.pupil.is_some());
            stages.ring += usize::from(d.ring.is_some());
        }
        stages.valid += usize::from(r.valid());
        // The temporal rules only reject frames the single-frame checks kept.
        stages.single_frame_ok += usize::from(matches!(
            r.reason(),
            Reason::Ok | Reason::Saccade | Reason::BlinkMargin | Reason::Outlier
        ));
        let key = (r.reason().as_str(), r.verdict.detail.code());
        groups
            .entry(key)
            .or_insert_with(|| (r.reason(), Vec::new(), r.verdict.detail.describe()))
            .1
            .push(r.frame);
    }
    let mut groups: Vec<VerdictGroup> = groups
        .into_iter()
        .map(|((_, code), (reason, frames, example))| {
            let n = frames.len();
            let k = per_group.min(n);
            VerdictGroup {
                reason,
                detail_code: code,
                count: n,
                example,
                frames: (0..k).map(|i| frames[i * n / k.max(1)]).collect(),
            }
        })
        .collect();
    groups.sort_by(|a, b| b.count.cmp(&a.count).then(a.detail_code.cmp(b.detail_code)));
    Explanation { stages, groups }
}

/// What to do about the most common rejections.
fn advice(reason: Reason, detail: &str) -> Option<&'static str> {
    Some(match (reason, detail) {
        (Reason::Blink, "no_pupil_candidate") => {
            "if the eye is open in these frames, the pupil is not darker than the iris all \
             around it, or is outside the calibrated size range: check the overlays, and \
             recalibrate on this instrument"
        }
        (Reason::Blink, "pupil_edge_not_closed") => {
            "a pupil-like region was found but its edge was not seen all round: lids, lashes \
             or a pupil at the frame's edge"
        }
        (Reason::NoRing, _) => {
            "the ring is dim, outside the calibrated size range, or hidden: check focus and \
             alignment of the instrument, and that refraction stays within the calibration's range"
        }
        (Reason::PoorFit, "ring_arc_short") => {
            "too little of the ring is inside the pupil or clear of glints: normal for \
             constricted pupils; a brighter room or a larger pupil helps"
        }
        (Reason::Lid, "lid_over_ring") => {
            "the upper lid hides most of the ring: ask the subject to open wide, or raise \
             the lid with tape"
        }
        (Reason::PoorFit, "ring_imprecise") => {
            "the ring is too faint, blurred or noisy for its size to be measured to 0.1 D: \
             check the instrument's focus and the capture's gain"
        }
        (Reason::Saccade, _) => {
            "the eye moved during or between frames: normal during saccades; many of them \
             mean the fixation target is not held"
        }
        (Reason::Combing, _) => "the ring's size changed between the two fields: a lens change",
        _ => return None,
    })
}

impl Explanation {
    /// The report as markdown; `overlay_dir` names where the example overlays were written
    /// (one folder per verdict and detail), `notes` are added under "What differs".
    pub fn markdown(&self, title: &str, overlay_dir: Option<&str>, notes: &[String]) -> String {
        let s = &self.stages;
        let pct = |n: usize| 100.0 * n as f64 / s.frames.max(1) as f64;
        let mut out = format!("# {title}\n\n## Frames through each stage\n\n");
        out.push_str("| stage | frames | of all |\n|---|---|---|\n");
        for (name, n) in [
            ("frames", s.frames),
            ("readable", s.readable),
            ("a pupil candidate", s.candidate),
            ("pupil fitted", s.pupil),
            ("ring fitted", s.ring),
            ("kept by the single-frame checks", s.single_frame_ok),
            ("kept after the temporal rules (valid)", s.valid),
        ] {
            out.push_str(&format!("| {name} | {n} | {:.1} % |\n", pct(n)));
        }
        out.push_str("\n## Verdicts\n\n| verdict | detail | frames | example | what to do |\n|---|---|---|---|---|\n");
        for g in &self.groups {
            out.push_str(&format!(
                "| {} | {} | {} ({:.1} %) | {} | {} |\n",
                g.reason.as_str(),
                if g.detail_code.is_empty() {
                    "—"
                } else {
                    g.detail_code
                },
                g.count,
                pct(g.count),
                g.example,
                advice(g.reason, g.detail_code).unwrap_or("")
            ));
        }
        if !notes.is_empty() {
            out.push_str("\n## What differs from the calibration\n\n");
            for n in notes {
                out.push_str(&format!("- {n}\n"));
            }
        }
        if let Some(dir) = overlay_dir {
            out.push_str(&format!(
                "\n## Example frames\n\nOverlays in `{dir}/VERDICT/DETAIL/NNNNNN.png`: the pupil candidate \
                 (yellow), the fitted pupil (green), the ring (red when kept, orange when not), the \
                 lid margin (blue dashes).\n\n"
            ));
            for g in &self.groups {
                let frames: Vec<String> = g.frames.iter().map(|f| f.to_string()).collect();
                out.push_str(&format!(
                    "- {} / {}: frames {}\n",
                    g.reason.as_str(),
                    if g.detail_code.is_empty() {
                        "ok"
                    } else {
                        g.detail_code
                    },
                    frames.join(", ")
                ));
            }
        }
        out
    }

    /// One line per group, most frequent first: "blink 30 (no_pupil_candidate 28, …)".
    pub fn summary(&self) -> String {
        let mut by_reason: Vec<(Reason, usize, Vec<String>)> = Vec::new();
        for g in &self.groups {
            let detail = if g.detail_code.is_empty() {
                None
            } else {
                Some(format!("{} {}", g.detail_code, g.count))
            };
            match by_reason.iter_mut().find(|(r, _, _)| *r == g.reason) {
                Some((_, n, details)) => {
                    *n += g.count;
                    details.extend(detail);
                }
                None => by_reason.push((g.reason, g.count, detail.into_iter().collect())),
            }
        }
        by_reason
            .iter()
            .map(|(r, n, d)| {
                if d.is_empty() {
                    format!("{} {n}", r.as_str())
                } else {
                    format!("{} {n} ({})", r.as_str(), d.join(", "))
                }
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// The frames a report shows: the records, how to load a frame by its index, its pixel
/// aspect, and the overlay mask that was applied.
pub struct ReportFrames<'a> {
    pub records: &'a [FrameRecord],
    pub aspect: f64,
    pub load: &'a (dyn Fn(usize) -> Option<crate::hardware::camera::GrayFrame> + Sync),
    pub overlay: Option<&'a super::overlay_mask::OverlayMask>,
}

/// Writes `DIR/report.md`, the example overlays (`DIR/VERDICT/DETAIL/NNNNNN.png`) and the
/// overlay mask (`DIR/overlay_mask.png`). Returns the report's path.
pub fn write_report(
    dir: &std::path::Path,
    title: &str,
    explanation: &Explanation,
    notes: &[String],
    frames: &ReportFrames,
) -> Result<std::path::PathBuf, super::ExtractError> {
    use rayon::prelude::*;
    let write_error = |path: &std::path::Path, e: std::io::Error| {
        super::ExtractError::File(FileError::write(path, e))
    };
    let jobs: Vec<(std::path::PathBuf, usize)> = explanation
        .groups
        .iter()
        .flat_map(|g| {
            let folder = dir
                .join(g.reason.as_str())
                .join(if g.detail_code.is_empty() {
                    "ok"
                } else {
                    g.detail_code
                });
            g.frames.iter().map(move |f| (folder.clone(), *f))
        })
        .collect();
    for (folder, _) in &jobs {
        std::fs::create_dir_all(folder).map_err(|e| write_error(folder, e))?;
    }
    jobs.par_iter().try_for_each(|(folder, frame)| {
        let (Some(record), Some(image)) = (frames.records.get(*frame), (frames.load)(*frame))
        else {
            return Ok(());
        };
        let path = folder.join(format!("{frame:06}.png"));
        super::overlay::write_overlay(&path, &image, record, frames.aspect).map_err(|e| {
            super::ExtractError::File(FileError::write(
                &path,
                std::io::Error::other(e.to_string()),
            ))
        })
    })?;
    let mut text = explanation.markdown(title, Some(&dir.display().to_string()), notes);
    // What the detector did not look at: a mask grown over the eye would hide the pupil.
    if let (Some(mask), Some(first)) = (frames.overlay, (frames.load)(0)) {
        let path = dir.join("overlay_mask.png");
        super::overlay::write_mask_overlay(&path, &first, mask).map_err(|e| {
            super::ExtractError::File(FileError::write(
                &path,
                std::io::Error::other(e.to_string()),
            ))
        })?;
        text.push_str(&format!(
            "\n## Static overlay mask\n\n{} pixels were ignored as burned-in overlay (magenta in \
             `overlay_mask.png`, drawn on the first frame). If the mask covers part of the eye, \
             rerun with `--no-overlay-mask`.\n",
            mask.count()
        ));
    }
    let report = dir.join("report.md");
    crate::base::atomic_file::write(&report, text.as_bytes())
        .map_err(|e| write_error(&report, e))?;
    Ok(report)
}

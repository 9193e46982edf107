//! A contact sheet of a built stimulus set: every image of the manifest, shrunk, shown
//! as a display would show it (sRGB), with a crop of its centre at full size under the
//! thumbnail when it was shrunk (pixel structure — simulated pixel blocks, speckle —
//! is lost in a thumbnail), labelled with its id, what it renders and its retinal error
//! per primary, so a scientist looks at a set before a subject does. Images are in
//! natural order of their ids (`px2` before `px16`).

use std::path::Path;

use super::error::StimulusError;
use super::manifest::{Manifest, ManifestImage};
use crate::base::file_error::FileError;
use crate::render::scene::{linear_to_srgb8, load_png};

/// Width of one thumbnail, pixels.
const THUMB_W: usize = 320;
/// Height of the label under it, and the gap around cells.
const LABEL_H: usize = 62;
const GAP: usize = 8;
const COLUMNS: usize = 4;
const LABEL_PX: f64 = 15.0;
/// Rows of the full-size centre crop shown under a shrunk thumbnail.
const CROP_H: usize = 96;

/// A key that orders ids naturally: runs of digits by their value, the rest as text.
fn natural_key(id: &str) -> Vec<(String, u128)> {
    let mut key = Vec::new();
    let mut rest = id;
    while !rest.is_empty() {
        let digits = rest
            .find(|c: char| !c.is_ascii_digit())
            .unwrap_or(rest.len());
        if digits > 0 {
            // Beyond u128 a run of digits orders as its text, which is still total.
            let value = rest[..digits].parse().unwrap_or(u128::MAX);
            key.push((String::new(), value));
            rest = &rest[digits..];
        } else {
            let text = rest
                .find(|c: char| c.is_ascii_digit())
                .unwrap_or(rest.len());
            key.push((rest[..text].to_string(), 0));
            rest = &rest[text..];
        }
    }
    key
}

/// What a written sheet holds.
#[derive(Debug, Clone, PartialEq)]
pub struct SheetSummary {
    pub images: usize,
    pub width_px: usize,
    pub height_px: usize,
}

/// The label lines of one image.
fn label(image: &ManifestImage) -> [String; 3] {
    let mut what = format!("{} {:+.2} D", image.method.name(), image.delta_d);
    if image.pixel_block > 1 {
        what.push_str(&format!(", {}-px blocks", image.pixel_block));
    }
    if let Some(focus) = image.focus_d {
        what.push_str(&format!(", focus {focus:.2} D"));
    }
    if image.contrast < 1.0 {
        what.push_str(&format!(", contrast {:.2}", image.contrast));
    }
    let errors: Vec<String> = image
        .primaries
        .iter()
        .map(|p| format!("{} {:.4}", p.primary, p.rms_vs_target))
        .collect();
    [
        image.id.clone(),
        what,
        format!("retinal RMS error {}", errors.join(" · ")),
    ]
}

/// Writes the contact sheet of the set whose manifest is in `set_dir` to `out` (PNG,
/// atomically). Images are in natural order of their ids.
pub fn contact_sheet(set_dir: &Path, out: &Path) -> Result<SheetSummary, StimulusError> {
    let manifest_path = set_dir.join("manifest.json");
    let manifest = Manifest::load(&manifest_path)?.ok_or_else(|| StimulusError::Manifest {
        path: manifest_path.clone(),
        message: "not found; build the set first (accom stimuli build SPEC.toml)".into(),
    })?;
    let mut images: Vec<&ManifestImage> = manifest.images.values().collect();
    images.sort_by_cached_key(|image| (natural_key(&image.id), image.id.clone()));
    let mut thumbs = Vec::with_capacity(images.len());
    for image in &images {
        let rgb = load_png(&set_dir.join(&image.file))?;
        let (h, w) = (rgb.h(), rgb.w());
        let scale = (w as f64 / THUMB_W as f64).max(1.0);
        let tw = ((w as f64 / scale).round() as usize).max(1);
        let th = ((h as f64 / scale).round() as usize).max(1);
        // Box average in linear light over the source pixels each thumbnail pixel covers.
        let mut pixels = vec![[0u8; 3]; tw * th];
        for ty in 0..th {
            let (y0, y1) = (ty * h / th, ((ty + 1) * h / th).max(ty * h / th + 1));
            for tx in 0..tw {
                let (x0, x1) = (tx * w / tw, ((tx + 1) * w / tw).max(tx * w / tw + 1));
                let n = ((y1 - y0) * (x1 - x0)) as f32;
                for (c, plane) in rgb.planes.iter().enumerate() {
                    let mut sum = 0.0f32;
                    for y in y0..y1.min(h) {
                        for x in x0..x1.min(w) {
                            sum += plane[[y, x]];
                        }
                    }
                    pixels[ty * tw + tx][c] = linear_to_srgb8(sum / n);
                }
            }
        }
        if scale > 1.0 {
            // The centre at full size under the thumbnail, as wide as it.
            let (cw, ch) = (THUMB_W.min(w), CROP_H.min(h));
            let (cx, cy) = ((w - cw) / 2, (h - ch) / 2);
            for y in 0..ch {
                for x in 0..tw {
                    let mut rgb8 = [255u8; 3];
                    if x < cw {
                        for (c, plane) in rgb.planes.iter().enumerate() {
                            rgb8[c] = linear_to_srgb8(plane[[cy + y, cx + x]]);
                        }
                    }
                    pixels.push(rgb8);
                }
            }
        }
        thumbs.push((tw, pixels.len() / tw, pixels));
    }
    let cell_h = thumbs.iter().map(|t| t.1).max().unwrap_or(1) + LABEL_H;
    let columns = COLUMNS.min(images.len().max(1));
    let rows = images.len().div_ceil(columns).max(1);
    let width = GAP + columns * (THUMB_W + GAP);
    let height = GAP + rows * (cell_h + GAP);
    let mut sheet = image::RgbImage::from_pixel(width as u32, height as u32, image::Rgb([255; 3]));
    for (i, ((tw, th, pixels), image)) in thumbs.iter().zip(&images).enumerate() {
        let (x0, y0) = (
            GAP + (i % columns) * (THUMB_W + GAP),
            GAP + (i / columns) * (cell_h + GAP),
        );
        for y in 0..*th {
            for x in 0..*tw {
                sheet.put_pixel(
                    (x0 + x) as u32,
                    (y0 + y) as u32,
                    image::Rgb(pixels[y * tw + x]),
                );
            }
        }
        let lines = label(image);
        let lines: Vec<&str> = lines.iter().map(String::as_str).collect();
        let coverage = crate::plot::text_coverage(THUMB_W, LABEL_H, &lines, LABEL_PX);
        let label_y = y0 + cell_h - LABEL_H;
        for y in 0..LABEL_H {
            for x in 0..THUMB_W {
                let ink = 255 - coverage[y * THUMB_W + x];
                sheet.put_pixel((x0 + x) as u32, (label_y + y) as u32, image::Rgb([ink; 3]));
            }
        }
    }
    let mut bytes = Vec::new();
    sheet
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| {
            StimulusError::File(FileError::write(out, std::io::Error::other(e.to_string())))
        })?;
    crate::base::atomic_file::write(out, &bytes)
        .map_err(|source| StimulusError::File(FileError::write(out, source)))?;
    Ok(SheetSummary {
        images: images.len(),
        width_px: width,
        height_px: height,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_sort_naturally() {
        let mut ids = vec![
            "resolution_px16_+1.0D",
            "resolution_px2_+1.0D",
            "resolution_px4_-1.0D",
            "chromablur_+1.0D",
            "chromablur_+0.6D",
            "resolution_px4_+1.0D",
        ];
        ids.sort_by_key(|id| (natural_key(id), id.to_string()));
        assert_eq!(
            ids,
            [
                "chromablur_+0.6D",
                "chromablur_+1.0D",
                "resolution_px2_+1.0D",
                "resolution_px4_+1.0D",
                "resolution_px4_-1.0D",
                "resolution_px16_+1.0D",
            ]
        );
    }
}

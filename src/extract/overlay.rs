//! Overlay images: the frame with the pupil candidate (yellow), the fitted pupil (green),
//! the ring (red, or orange when the frame is rejected) and the lid margin (blue dots)
//! drawn on it, so a person can check the extractor by eye.

use std::path::Path;

use super::ellipse::Ellipse;
use super::pipeline::FrameRecord;
use crate::hardware::camera::GrayFrame;

fn draw_ellipse(img: &mut image::RgbImage, e: &Ellipse, aspect: f64, colour: [u8; 3]) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let n = ((e.semi_major * 8.0) as usize).clamp(64, 4000);
    let (c, s) = (e.angle_rad.cos(), e.angle_rad.sin());
    for k in 0..n {
        let t = k as f64 * std::f64::consts::TAU / n as f64;
        let (u, v) = (e.semi_major * t.cos(), e.semi_minor * t.sin());
        let (x, y) = ((e.cx + u * c - v * s) / aspect, e.cy + u * s + v * c);
        let (xi, yi) = (x as i64, y as i64);
        if xi >= 0 && yi >= 0 && xi < w && yi < h {
            img.put_pixel(xi as u32, yi as u32, image::Rgb(colour));
        }
    }
    for d in -3i64..=3 {
        for (x, y) in [
            ((e.cx / aspect) as i64 + d, e.cy as i64),
            ((e.cx / aspect) as i64, e.cy as i64 + d),
        ] {
            if x >= 0 && y >= 0 && x < w && y < h {
                img.put_pixel(x as u32, y as u32, image::Rgb(colour));
            }
        }
    }
}

/// `frame` with the pixels of `mask` in magenta, for a report.
pub fn write_mask_overlay(
    path: &Path,
    frame: &GrayFrame,
    mask: &super::overlay_mask::OverlayMask,
) -> Result<(), image::ImageError> {
    let unit = frame.to_unit_f32();
    let img = image::RgbImage::from_fn(frame.width as u32, frame.height as u32, |x, y| {
        if mask.contains(x as usize, y as usize) {
            image::Rgb([255, 0, 255])
        } else {
            let v = (unit[y as usize * frame.width + x as usize] * 255.0) as u8;
            image::Rgb([v, v, v])
        }
    });
    img.save(path)
}

/// Writes the overlay of one frame to `path` (PNG).
pub fn write_overlay(
    path: &Path,
    frame: &GrayFrame,
    record: &FrameRecord,
    aspect: f64,
) -> Result<(), image::ImageError> {
    overlay_image(frame, record, aspect).save(path)
}

/// The frame with its record's fits drawn on it.
pub fn overlay_image(frame: &GrayFrame, record: &FrameRecord, aspect: f64) -> image::RgbImage {
    let unit = frame.to_unit_f32();
    let mut img = image::RgbImage::from_fn(frame.width as u32, frame.height as u32, |x, y| {
        let v = (unit[y as usize * frame.width + x as usize] * 255.0) as u8;
        image::Rgb([v, v, v])
    });
    if let Some(d) = record.detection {
        if let Some(c) = d.candidate {
            draw_ellipse(
                &mut img,
                &Ellipse::from_circle(c.circle),
                aspect,
                [230, 210, 40],
            );
        }
        if let Some(p) = d.pupil {
            draw_ellipse(&mut img, &p.ellipse, aspect, [40, 220, 60]);
            if let Some(lid) = p.lid {
                // The margin across the pupil, as dots where the columns found it.
                for (x, y) in lid.points() {
                    for d in -2i64..=2 {
                        let (xi, yi) = ((x / aspect) as i64 + d, y as i64);
                        if xi >= 0 && yi >= 0 && xi < img.width() as i64 && yi < img.height() as i64
                        {
                            img.put_pixel(xi as u32, yi as u32, image::Rgb([60, 120, 255]));
                        }
                    }
                }
            }
        }
        if let Some(r) = d.ring {
            let colour = if record.valid() {
                [255, 40, 40]
            } else {
                [255, 160, 0]
            };
            draw_ellipse(&mut img, &r.ellipse, aspect, colour);
        }
    }
    img
}

/// The overlay's file name inside an overlay directory: `NNNNNN_REASON.png`.
pub fn overlay_name(record: &FrameRecord) -> String {
    format!("{:06}_{}.png", record.frame, record.reason().as_str())
}

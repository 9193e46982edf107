//! Geometric blur: the pillbox of diameter `A·|d|` (radians), area-weighted over display
//! pixels so its edge is anti-aliased, and a slightly smoothed variant.

use super::error::{OpticsError, RAD_PER_ARCMIN, finite, positive};
use super::kernel::Kernel;

/// Sub-samples per pixel side when integrating the disk over an edge pixel.
const EDGE_SAMPLES: usize = 16;

/// Geometric pillbox for `defocus_d` at `pupil_mm`, on display pixels of `pitch_arcmin`.
/// Zero defocus is a delta kernel.
pub fn pillbox(pupil_mm: f64, defocus_d: f64, pitch_arcmin: f64) -> Result<Kernel, OpticsError> {
    positive("pupil_mm", pupil_mm)?;
    positive("pitch_arcmin", pitch_arcmin)?;
    finite("defocus_d", defocus_d)?;
    let radius_px = pupil_mm * 1e-3 * defocus_d.abs() / 2.0 / (pitch_arcmin * RAD_PER_ARCMIN);
    Ok(disk(radius_px))
}

/// A disk of `radius_px` pixels, each pixel weighted by the disk's area inside it.
pub fn disk(radius_px: f64) -> Kernel {
    if radius_px < 0.5 / EDGE_SAMPLES as f64 {
        return Kernel::delta();
    }
    let half = radius_px.ceil() as usize;
    let size = 2 * half + 1;
    let c = half as f64;
    let mut data = vec![0.0; size * size];
    let step = 1.0 / EDGE_SAMPLES as f64;
    for row in 0..size {
        for col in 0..size {
            let (y, x) = (row as f64 - c, col as f64 - c);
            // Nearest and farthest points of the pixel from the centre.
            let near = ((x.abs() - 0.5).max(0.0).powi(2) + (y.abs() - 0.5).max(0.0).powi(2)).sqrt();
            let far = ((x.abs() + 0.5).powi(2) + (y.abs() + 0.5).powi(2)).sqrt();
            data[row * size + col] = if far <= radius_px {
                1.0
            } else if near >= radius_px {
                0.0
            } else {
                let mut inside = 0usize;
                for i in 0..EDGE_SAMPLES {
                    for j in 0..EDGE_SAMPLES {
                        let sy = y - 0.5 + (i as f64 + 0.5) * step;
                        let sx = x - 0.5 + (j as f64 + 0.5) * step;
                        if sx * sx + sy * sy <= radius_px * radius_px {
                            inside += 1;
                        }
                    }
                }
                inside as f64 / (EDGE_SAMPLES * EDGE_SAMPLES) as f64
            };
        }
    }
    Kernel::normalised(size, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_defocus_is_a_delta() {
        assert_eq!(pillbox(6.0, 0.0, 1.1).unwrap(), Kernel::delta());
    }

    #[test]
    fn area_matches_the_disk() {
        // Before normalisation the weights add up to the disk's area in pixels.
        let radius: f64 = 7.3;
        let half = radius.ceil() as usize;
        let k = disk(radius);
        let peak = k.at(half, half);
        let area: f64 = k.weights().sum() / peak;
        assert!(
            (area - std::f64::consts::PI * radius * radius).abs() < 0.05 * radius,
            "{area}"
        );
    }

    #[test]
    fn diameter_is_pupil_times_defocus() {
        // 6 mm × 1 D = 6 mrad = 20.6 arcmin diameter: radius 9.4 px at 1.1 arcmin.
        let k = pillbox(6.0, 1.0, 1.1).unwrap();
        assert_eq!(k.size(), 2 * 10 + 1);
        assert!(k.at(10, 10 + 9) > 0.0 && k.at(10, 10 + 10) < k.at(10, 10));
    }
}

//! Scenes with depth: an image and a depth map → the retinal image per primary, by depth
//! layers blurred and composited back to front ("over", premultiplied by coverage).
//!
//! Each layer (pixels within one depth bin) is blurred with the kernel of its defocus
//! relative to where the eye is focused; its coverage is blurred alike, and nearer layers
//! cover farther ones by their blurred coverage. A flat depth map is one layer and gives
//! exactly the single-plane convolution. The known error is at occlusion edges, where the
//! depth jumps: an image with a depth map does not know what the near surface hides, so a
//! blurred far surface is missing the light that comes from behind the near edge, and a
//! blurred near edge spreads over a background that layering can only dim, not reveal.
//! `pupil_sampled` (built for the tests) is the reference that knows the whole scene (each layer complete):
//! the average of pinhole views through points of the pupil, composited front to back.

use std::ops::Range;

use super::RenderError;
use super::conv::{Boundary, Convolver};
use super::plane::{Filter, Plane, first_non_finite};
use crate::base::fft::fast_size;

/// A depth layer: its representative depth (dioptres from the eye) and its coverage (0..1).
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub depth_d: f64,
    pub coverage: Plane,
}

/// Splits a depth map (dioptres, larger = nearer) into layers `step_d` wide, far to near;
/// each pixel belongs to the layer whose centre is nearest its depth.
pub fn layers(depth_d: &Plane, step_d: f64) -> Result<Vec<Layer>, RenderError> {
    Ok(bins(depth_d, step_d)?
        .into_iter()
        .map(|b| Layer {
            depth_d: b as f64 * step_d,
            coverage: depth_d.mapv(|d| f32::from(u8::from(bin(d, step_d) == b))),
        })
        .collect())
}

/// The depths of the layers [`layers`] makes of `depth_d`, far to near, without their
/// coverage (what a build needs to know which kernels a scene will ask for).
pub fn layer_depths(depth_d: &Plane, step_d: f64) -> Result<Vec<f64>, RenderError> {
    Ok(bins(depth_d, step_d)?
        .into_iter()
        .map(|b| b as f64 * step_d)
        .collect())
}

/// The layer numbers present in `depth_d` (depth / `step_d`, rounded), ascending.
fn bins(depth_d: &Plane, step_d: f64) -> Result<Vec<i64>, RenderError> {
    if !(step_d.is_finite() && step_d > 0.0) {
        return Err(RenderError::Parameter {
            name: "layer step (D)",
            value: step_d,
            need: "a positive number of dioptres",
        });
    }
    if let Some(index) = first_non_finite(depth_d) {
        return Err(RenderError::NonFinite {
            what: "depth map",
            index,
        });
    }
    let mut bins: Vec<i64> = depth_d.iter().map(|&d| bin(d, step_d)).collect();
    bins.sort_unstable();
    bins.dedup();
    Ok(bins)
}

/// The layer a depth falls in: its number of steps, rounded.
fn bin(depth_d: f32, step_d: f64) -> i64 {
    (f64::from(depth_d) / step_d).round() as i64
}

/// The retinal image of `image` seen through `layers` (far to near), each blurred with
/// `kernel(layer depth)`: premultiplied colour and coverage blurred, composited over what
/// is behind, and normalised by the total coverage (so a flat scene is exactly `k ∗ image`).
pub fn layered_blur(
    image: &Plane,
    layers: &[Layer],
    mut kernel: impl FnMut(f64) -> Result<Filter, RenderError>,
    boundary: Boundary,
) -> Result<Plane, RenderError> {
    let (h, w) = image.dim();
    let mut colour = Plane::zeros((h, w));
    let mut alpha = Plane::zeros((h, w));
    for layer in layers {
        let filter = kernel(layer.depth_d)?;
        // Outside the rows and columns the layer's blur reaches it adds nothing and covers
        // nothing, so only that window is convolved and composited.
        let Some((rows, cols)) = reach(&layer.coverage, filter.reach(), boundary) else {
            continue;
        };
        let window = ndarray::s![rows.clone(), cols.clone()];
        let coverage = layer.coverage.slice(window).to_owned();
        let conv = Convolver::new(rows.len(), cols.len(), &filter, boundary);
        let premultiplied = &image.slice(window) * &coverage;
        let blurred = conv.apply(&premultiplied);
        let cover = conv.apply(&coverage);
        ndarray::Zip::from(colour.slice_mut(window))
            .and(alpha.slice_mut(window))
            .and(&blurred)
            .and(&cover)
            .for_each(|colour, alpha, blurred, cover| {
                let a = cover.clamp(0.0, 1.0);
                *colour = blurred + (1.0 - a) * *colour;
                *alpha = a + (1.0 - a) * *alpha;
            });
    }
    Ok(ndarray::Zip::from(&colour)
        .and(&alpha)
        .map_collect(|&colour, &a| if a > 1e-6 { colour / a } else { 0.0 }))
}

/// The rows and columns of the image a layer's blur reaches: its coverage's bounding box
/// grown by the kernel's reach, or `None` for a layer that covers nothing. Convolving only
/// that window is exact: everything outside the box is zero, so the window's own padding
/// (zeros replicated, or wrapped round from zeros) is what the whole image has there, and
/// where the window meets the image's edge it is padded as the image is. A circular
/// boundary wraps the blur round to the far side, so an axis that growth would carry past
/// an edge is taken whole; otherwise the window is its own FFT grid, grown to a fast size.
fn reach(
    coverage: &Plane,
    (reach_rows, reach_cols): (usize, usize),
    boundary: Boundary,
) -> Option<(Range<usize>, Range<usize>)> {
    let (h, w) = coverage.dim();
    let (mut rows, mut cols) = ((usize::MAX, 0), (usize::MAX, 0));
    for ((r, c), &a) in coverage.indexed_iter() {
        if a != 0.0 {
            rows = (rows.0.min(r), rows.1.max(r + 1));
            cols = (cols.0.min(c), cols.1.max(c + 1));
        }
    }
    if rows.0 == usize::MAX {
        return None;
    }
    let grow = |(first, end): (usize, usize), by: usize, len: usize| {
        let wraps = first < by || end + by > len;
        match boundary {
            Boundary::Circular if wraps => 0..len,
            // The window is its own FFT grid: grown (with more zeros) to a fast size.
            Boundary::Circular => {
                let size = fast_size(end - first + 2 * by).min(len);
                let end = (first - by + size).min(len);
                end - size..end
            }
            Boundary::Replicate => first.saturating_sub(by)..(end + by).min(len),
        }
    };
    Some((grow(rows, reach_rows, h), grow(cols, reach_cols, w)))
}

#[cfg(test)]
/// A complete layer of a scene: what it looks like everywhere (also behind nearer layers),
/// where it is opaque, and its defocus relative to the eye's focus (dioptres, + nearer).
struct SceneLayer<'a> {
    pub image: &'a Plane,
    pub coverage: &'a Plane,
    pub defocus_d: f64,
}

#[cfg(test)]
/// The geometric-optics retinal image of a layered scene: the mean over `samples` × `samples`
/// grid points inside a pupil of `pupil_mm` of the pinhole view through each, in which a layer
/// at defocus Δ appears shifted by (pupil position × Δ) radians and nearer layers (given
/// near to far) cover farther ones. Slow; the reference the layered model is measured by.
fn pupil_sampled(
    layers_near_to_far: &[SceneLayer<'_>],
    pupil_mm: f64,
    pitch_arcmin: f64,
    samples: usize,
) -> Plane {
    let first = &layers_near_to_far[0].image;
    let (h, w) = first.dim();
    let radius_m = pupil_mm * 1e-3 / 2.0;
    let pitch_rad = pitch_arcmin * crate::optics::RAD_PER_ARCMIN;
    let mut sum = Plane::zeros((h, w));
    let mut views = 0usize;
    let n = samples.max(1);
    for i in 0..n {
        for j in 0..n {
            let (ux, uy) = (
                ((i as f64 + 0.5) / n as f64 * 2.0 - 1.0) * radius_m,
                ((j as f64 + 0.5) / n as f64 * 2.0 - 1.0) * radius_m,
            );
            if ux * ux + uy * uy > radius_m * radius_m {
                continue;
            }
            views += 1;
            for r in 0..h {
                for c in 0..w {
                    let (mut acc, mut covered) = (0.0f64, 0.0f64);
                    for layer in layers_near_to_far {
                        let (dx, dy) = (
                            ux * layer.defocus_d / pitch_rad,
                            uy * layer.defocus_d / pitch_rad,
                        );
                        let (x, y) = (c as f64 - dx, r as f64 - dy);
                        let a = bilinear(layer.coverage, x, y);
                        acc += (1.0 - covered) * a * bilinear(layer.image, x, y);
                        covered += (1.0 - covered) * a;
                        if covered >= 1.0 - 1e-9 {
                            break;
                        }
                    }
                    sum[[r, c]] += acc as f32;
                }
            }
        }
    }
    sum / views.max(1) as f32
}

#[cfg(test)]
/// Bilinear sample with edge replication.
fn bilinear(plane: &Plane, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (h, w) = (plane.nrows() as isize, plane.ncols() as isize);
    let at = |yy: f64, xx: f64| {
        let (r, c) = ((yy as isize).clamp(0, h - 1), (xx as isize).clamp(0, w - 1));
        f64::from(plane[[r as usize, c as usize]])
    };
    let top = at(y0, x0) * (1.0 - fx) + at(y0, x0 + 1.0) * fx;
    let bottom = at(y0 + 1.0, x0) * (1.0 - fx) + at(y0 + 1.0, x0 + 1.0) * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optics::RAD_PER_ARCMIN;
    use crate::optics::pillbox::pillbox;
    use crate::render::plane::rms_diff;
    use crate::render::scene::noise_texture;

    const PUPIL_MM: f64 = 4.0;
    const PITCH: f64 = 1.1;

    fn geometric(delta_d: f64) -> Result<Filter, RenderError> {
        Ok(Filter::from(&pillbox(PUPIL_MM, delta_d, PITCH)?))
    }

    /// Blur radius in pixels of a pillbox at `delta_d`.
    fn radius_px(delta_d: f64) -> f64 {
        PUPIL_MM * 1e-3 * delta_d.abs() / 2.0 / (PITCH * RAD_PER_ARCMIN)
    }

    #[test]
    fn a_flat_depth_map_is_the_single_plane_convolution() {
        // Odd and prime sizes, defocus 0 (delta kernel) and a large one.
        let image = noise_texture(37, 53, 3, 1.0, 0.5, 0.2);
        for depth in [1.5f32, 3.0] {
            let depth_map = Plane::from_elem((37, 53), depth);
            let layers = layers(&depth_map, 0.1).unwrap();
            assert_eq!(layers.len(), 1);
            for boundary in [Boundary::Circular, Boundary::Replicate] {
                let focus = 1.5;
                let out =
                    layered_blur(&image, &layers, |d| geometric(d - focus), boundary).unwrap();
                let single = Convolver::new(
                    37,
                    53,
                    &geometric(f64::from(depth) - focus).unwrap(),
                    boundary,
                )
                .apply(&image);
                assert!(
                    rms_diff(&out, &single) < 1e-6,
                    "{}",
                    rms_diff(&out, &single)
                );
            }
        }
    }

    /// `layered_blur` composited over whole frames convolved directly: what the windows
    /// must reproduce.
    fn whole_frame_reference(
        image: &Plane,
        layers: &[Layer],
        focus: f64,
        boundary: Boundary,
    ) -> Plane {
        use crate::render::conv::convolve_direct;
        let mut colour = Plane::zeros(image.dim());
        let mut alpha = Plane::zeros(image.dim());
        for layer in layers {
            let filter = geometric(layer.depth_d - focus).unwrap();
            let blurred = convolve_direct(&(image * &layer.coverage), &filter, boundary);
            let cover = convolve_direct(&layer.coverage, &filter, boundary);
            ndarray::Zip::from(&mut colour)
                .and(&mut alpha)
                .and(&blurred)
                .and(&cover)
                .for_each(|colour, alpha, blurred, cover| {
                    let a = cover.clamp(0.0, 1.0);
                    *colour = blurred + (1.0 - a) * *colour;
                    *alpha = a + (1.0 - a) * *alpha;
                });
        }
        ndarray::Zip::from(&colour)
            .and(&alpha)
            .map_collect(|&colour, &a| if a > 1e-6 { colour / a } else { 0.0 })
    }

    #[test]
    fn convolving_each_layer_in_its_window_is_the_whole_frame_blur() {
        // A receding floor (bands of rows, as the chessboard), a blob in the middle, a
        // layer at the image's edge and corner, and a layer within its blur of both edges
        // (the circular boundary takes that axis whole); a prime size.
        let (h, w) = (61, 47);
        let image = noise_texture(h, w, 5, 1.0, 0.5, 0.2);
        let depth = Plane::from_shape_fn((h, w), |(r, c)| {
            if (25..32).contains(&r) && (20..28).contains(&c) {
                3.0
            } else if r < 4 && c < 6 {
                2.6
            } else {
                0.5 + 0.1 * (r / 6) as f32
            }
        });
        let layers = layers(&depth, 0.1).unwrap();
        assert!(layers.len() >= 10, "{}", layers.len());
        let depths: Vec<f64> = layers.iter().map(|l| l.depth_d).collect();
        assert_eq!(layer_depths(&depth, 0.1).unwrap(), depths);
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            for focus in [0.5, 1.5, 3.0] {
                let out =
                    layered_blur(&image, &layers, |d| geometric(d - focus), boundary).unwrap();
                let whole = whole_frame_reference(&image, &layers, focus, boundary);
                let worst = (&out - &whole).iter().fold(0.0f32, |m, v| m.max(v.abs()));
                assert!(worst < 1e-5, "{boundary:?} focus {focus}: {worst}");
            }
        }
    }

    #[test]
    fn bad_depth_maps_are_refused() {
        let mut depth = Plane::from_elem((8, 8), 1.0);
        depth[[1, 1]] = f32::NAN;
        assert!(matches!(
            layers(&depth, 0.1),
            Err(RenderError::NonFinite { index: 9, .. })
        ));
        assert!(layers(&Plane::from_elem((4, 4), 1.0), 0.0).is_err());
    }

    /// A near surface (left of column `edge`) in front of a far one; both complete.
    struct TwoPlanes {
        near: Plane,
        far: Plane,
        near_cover: Plane,
        depth: Plane,
        visible: Plane,
    }

    fn two_planes(h: usize, w: usize, edge: usize, near_d: f32, far_d: f32) -> TwoPlanes {
        let near = noise_texture(h, w, 11, 1.0, 0.6, 0.2);
        let far = noise_texture(h, w, 12, 1.0, 0.4, 0.2);
        let near_cover = Plane::from_shape_fn((h, w), |(_, c)| f32::from(u8::from(c < edge)));
        let depth = Plane::from_shape_fn((h, w), |(_, c)| if c < edge { near_d } else { far_d });
        let visible =
            Plane::from_shape_fn(
                (h, w),
                |(r, c)| {
                    if c < edge { near[[r, c]] } else { far[[r, c]] }
                },
            );
        TwoPlanes {
            near,
            far,
            near_cover,
            depth,
            visible,
        }
    }

    /// RMS of `a − b` over columns where `keep(column)`.
    fn rms_where(a: &Plane, b: &Plane, keep: impl Fn(usize) -> bool) -> f64 {
        let (mut s, mut n) = (0.0, 0usize);
        for r in 0..a.nrows() {
            for c in (0..a.ncols()).filter(|c| keep(*c)) {
                s += (f64::from(a[[r, c]]) - f64::from(b[[r, c]])).powi(2);
                n += 1;
            }
        }
        (s / n.max(1) as f64).sqrt()
    }

    /// The two-plane scene (near at 2 D, far at 0.5 D, the edge at column 48 of 96)
    /// blurred in 0.1 D layers for an eye focused at `focus` D.
    fn two_planes_seen_at(focus: f64) -> ((usize, usize, usize), TwoPlanes, Plane) {
        let (h, w, edge) = (40, 96, 48);
        let s = two_planes(h, w, edge, 2.0, 0.5);
        let layered = layered_blur(
            &s.visible,
            &layers(&s.depth, 0.1).unwrap(),
            |d| geometric(d - focus),
            Boundary::Replicate,
        )
        .unwrap();
        ((h, w, edge), s, layered)
    }

    /// What an eye focused at `focus` D sees of the two planes, the far one whole behind
    /// the near one (pupil-sampled).
    fn reference_seen_at(s: &TwoPlanes, focus: f64) -> Plane {
        let full = Plane::from_elem(s.far.dim(), 1.0);
        let layer = |image, coverage, depth_d: f64| SceneLayer {
            image,
            coverage,
            defocus_d: depth_d - focus,
        };
        pupil_sampled(
            &[
                layer(&s.near, &s.near_cover, 2.0),
                layer(&s.far, &full, 0.5),
            ],
            PUPIL_MM,
            PITCH,
            24,
        )
    }

    #[test]
    fn a_focused_near_surface_covers_a_blurred_far_one() {
        let focus = 2.0;
        let ((h, w, edge), s, layered) = two_planes_seen_at(focus);
        let far_blur = radius_px(0.5 - focus).ceil() as usize;
        // The near surface is in focus and opaque: exactly itself left of the edge.
        assert!(rms_where(&layered, &s.near, |c| c < edge) < 1e-6);
        // Right of the edge, farther than the blur radius: the far surface blurred.
        let far_blurred =
            Convolver::new(h, w, &geometric(0.5 - focus).unwrap(), Boundary::Replicate)
                .apply(&s.far);
        assert!(rms_where(&layered, &far_blurred, |c| c > edge + far_blur) < 1e-5);
        // Against the reference that knows the far surface behind the near one.
        let reference = reference_seen_at(&s, focus);
        let away = rms_where(&layered, &reference, |c| {
            c < edge || c > edge + far_blur + 1
        });
        let at_edge = rms_where(&layered, &reference, |c| {
            (edge..=edge + far_blur).contains(&c)
        });
        // Measured: 0.0007 away (the reference's pupil sampling), 0.021 at the edge (the
        // far light from behind the near edge, which an image with a depth map lacks).
        assert!(away < 0.002, "away from the edge {away}");
        assert!((0.005..0.05).contains(&at_edge), "at the edge {at_edge}");
    }

    #[test]
    fn a_blurred_near_edge_spreads_over_the_far_surface() {
        let focus = 0.5;
        let ((_, w, edge), s, layered) = two_planes_seen_at(focus);
        let near_blur = radius_px(2.0 - focus).ceil() as usize;
        // The far surface is in focus: itself beyond the near surface's blur.
        assert!(rms_where(&layered, &s.far, |c| c > edge + near_blur) < 1e-6);
        // The near edge's blur reaches past the edge, so the image differs from the sharp
        // far surface there.
        assert!(
            rms_where(&layered, &s.far, |c| (edge..edge + near_blur / 2)
                .contains(&c))
                > 0.02
        );
        let reference = reference_seen_at(&s, focus);
        let band = |c: usize| c + near_blur >= edge && c <= edge + near_blur;
        let away = rms_where(&layered, &reference, |c| !band(c) && c + 2 * near_blur < w);
        let at_edge = rms_where(&layered, &reference, band);
        // Measured: 0.0007 away, 0.024 at the edge (the hidden far surface the blurred
        // near edge should reveal).
        assert!(away < 0.002, "away from the edge {away}");
        assert!((0.005..0.06).contains(&at_edge), "at the edge {at_edge}");
    }
}

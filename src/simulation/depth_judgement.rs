//! Which of two images looks more realistically 3-D to the simulated subject, judged from
//! the images: how well the defocus its cues read in each part of an image agrees, in sign
//! and size, with the depth that part depicts.
//!
//! The subject fixates the ball, which is on the screen and in focus, so the eye's
//! white-light focus is on the screen. The image is cut into tiles; the observer reads each
//! tile as it reads a whole image when it accommodates (`observer`: blur by hill-climbing,
//! S against L+M, L against M), giving the defocus that tile appears to have (positive:
//! nearer than fixation). The depicted defocus of a tile is the scene's depth there less
//! the fixated distance. The image's agreement is
//! `1 − Σ w (read − depicted)² / Σ w depicted²` over the tiles, each weighed by its
//! luminance contrast's reliability and its size: 1 when every tile reads the depth it
//! depicts, 0 when none reads any (blur the same in every primary, Conventional), below 0
//! when they read it the wrong way (Reverse ChromaBlur). Tiles that straddle a depth edge
//! (the ball against the floor) are left out: one reading cannot stand for two depths.
//!
//! That a more realistic depth is the one whose chromatic defocus agrees with the depicted
//! depth is the paper's hypothesis (Cholewiak et al. 2017, §7), not an established model of
//! depth perception; how strongly a difference in agreement moves the choice is the
//! subject's `depth_sensitivity` (assumed).

use ndarray::s;

use super::observer::Observer;
use super::retina::{RetinaError, RetinalImage};
use crate::render::plane::Plane;

/// A tile's side is the image's shorter side over this, and at least `MIN_TILE_PX`.
const TILES_ACROSS_SHORT_SIDE: usize = 8;
const MIN_TILE_PX: usize = 32;
/// A tile whose depicted depth varies more than this (standard deviation) straddles an
/// edge and is not read, D.
const MAX_TILE_DEPTH_SD_D: f64 = 0.3;

/// What the subject made of one image's depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthJudgement {
    /// `1 − Σ w (read − depicted)² / Σ w depicted²` (1: every tile reads its depth).
    pub agreement: f64,
    /// The weighted least-squares slope of read against depicted defocus.
    pub slope: f64,
    /// Tiles read (of one depth each).
    pub tiles: usize,
}

/// Reads the image `planes` (linear R, G, B at `pitch_arcmin` per pixel) whose scene's
/// depth less the fixated distance is `depicted_defocus_d` per pixel, seen through a
/// `pupil_mm` pupil. None when no tile depicts any depth (nothing to agree with).
pub fn judge_depth(
    observer: &mut Observer,
    planes: [&Plane; 3],
    depicted_defocus_d: &Plane,
    pitch_arcmin: f64,
    pupil_mm: f64,
) -> Result<Option<DepthJudgement>, RetinaError> {
    let (h, w) = planes[0].dim();
    if depicted_defocus_d.dim() != (h, w) {
        return Err(RetinaError::Shape(format!(
            "image {h}×{w}, depth map {:?}",
            depicted_defocus_d.dim()
        )));
    }
    let tile = (h.min(w) / TILES_ACROSS_SHORT_SIDE)
        .max(MIN_TILE_PX)
        .min(h.min(w));
    let focus_d = observer.white_light_focus_d(pupil_mm);
    // (weight, read, depicted) per tile of one depth.
    let mut tiles = Vec::new();
    for r0 in (0..=h - tile).step_by(tile) {
        for c0 in (0..=w - tile).step_by(tile) {
            let window = s![r0..r0 + tile, c0..c0 + tile];
            let depth = depicted_defocus_d.slice(window);
            let n = depth.len() as f64;
            let mean = depth.iter().map(|v| f64::from(*v)).sum::<f64>() / n;
            let var = depth
                .iter()
                .map(|v| (f64::from(*v) - mean).powi(2))
                .sum::<f64>()
                / n;
            if var.sqrt() > MAX_TILE_DEPTH_SD_D {
                continue;
            }
            let [r, g, b] = planes.map(|p| p.slice(window).to_owned());
            let image = RetinalImage::new([&r, &g, &b], pitch_arcmin, observer.primary_nm(), None)?;
            let reading = observer.read(&image, focus_d, pupil_mm);
            tiles.push((reading.confidence, reading.error_d, mean));
        }
    }
    let depicted: f64 = tiles.iter().map(|(w, _, d)| w * d * d).sum();
    if depicted <= 1e-12 {
        return Ok(None);
    }
    let misfit: f64 = tiles.iter().map(|(w, r, d)| w * (r - d).powi(2)).sum();
    let along: f64 = tiles.iter().map(|(w, r, d)| w * r * d).sum();
    Ok(Some(DepthJudgement {
        agreement: 1.0 - misfit / depicted,
        slope: along / depicted,
        tiles: tiles.len(),
    }))
}

/// The probability that a subject of `sensitivity` chooses the first of two images with
/// these agreements as the more realistically deep (logistic in their difference; one
/// without a judgement counts as agreement 0, depth not read at all).
pub fn chance_first_chosen(
    first: Option<DepthJudgement>,
    second: Option<DepthJudgement>,
    sensitivity: f64,
) -> f64 {
    let agreement = |j: Option<DepthJudgement>| j.map_or(0.0, |j| j.agreement);
    1.0 / (1.0 + (-sensitivity * (agreement(first) - agreement(second))).exp())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hardware::rig::subject::DEFAULT_CUE_WEIGHTS;
    use crate::optics::lca::lca_d;
    use crate::optics::pillbox::pillbox;
    use crate::render::conv::{Boundary, Convolver};
    use crate::render::plane::Filter;
    use crate::render::scene::noise_texture;

    const PITCH_ARCMIN: f64 = 1.1;
    const PRIMARY_NM: [f64; 3] = [620.0, 530.0, 455.0];
    const SIZE: usize = 256;
    const PUPIL_MM: f64 = 5.0;

    /// A floor whose rows of tiles depict `(row band) → defocus` from −1 D (top) to +1 D
    /// (bottom), each band the texture as the retina gets it at that defocus with the
    /// eye's LCA scaled by `lca_sign` (1: ChromaBlur's target, 0: blur the same in every
    /// primary, −1: reversed), and its depicted defocus map.
    fn floor(lca_sign: f64) -> ([Plane; 3], Plane) {
        let sharp = noise_texture(SIZE, SIZE, 2017, 1.0, 0.5, 0.2);
        let band_px = SIZE / 8;
        let defocus_of = |band: usize| -1.0 + 2.0 * band as f64 / 7.0;
        let mut planes = [0, 1, 2].map(|_| Plane::zeros((SIZE, SIZE)));
        for band in 0..8 {
            for (c, nm) in PRIMARY_NM.iter().enumerate() {
                let lca = lca_d(*nm).unwrap() - lca_d(PRIMARY_NM[1]).unwrap();
                let kernel =
                    pillbox(PUPIL_MM, defocus_of(band) + lca_sign * lca, PITCH_ARCMIN).unwrap();
                let filter = Filter::new(kernel.into_weights()).unwrap();
                let blurred = Convolver::new(SIZE, SIZE, &filter, Boundary::Circular).apply(&sharp);
                let rows = s![band * band_px..(band + 1) * band_px, ..];
                planes[c].slice_mut(rows).assign(&blurred.slice(rows));
            }
        }
        let depth = Plane::from_shape_fn((SIZE, SIZE), |(r, _)| defocus_of(r / band_px) as f32);
        (planes, depth)
    }

    fn judged(lca_sign: f64) -> DepthJudgement {
        let (planes, depth) = floor(lca_sign);
        let mut eye = Observer::new(PRIMARY_NM, DEFAULT_CUE_WEIGHTS, 0.1, 0.005);
        let [r, g, b] = &planes;
        judge_depth(&mut eye, [r, g, b], &depth, PITCH_ARCMIN, PUPIL_MM)
            .unwrap()
            .expect("the floor depicts depth")
    }

    #[test]
    fn depth_read_from_the_colours_agrees_only_when_the_lca_is_the_eyes() {
        let (chromatic, flat, reversed) = (judged(1.0), judged(0.0), judged(-1.0));
        assert_eq!(chromatic.tiles, 64);
        // ChromaBlur's target reads the depicted depth with its sign, most of its size.
        assert!(
            chromatic.slope > 0.4 && chromatic.agreement > 0.3,
            "{chromatic:?}"
        );
        // The same blur in every primary says how far, not which way: no depth read.
        assert!(
            flat.slope.abs() < 0.15 && flat.agreement.abs() < 0.3,
            "{flat:?}"
        );
        // Reversed LCA reads the depth the wrong way: worse than none.
        assert!(
            reversed.slope < -0.3 && reversed.agreement < flat.agreement - 0.3,
            "{reversed:?}"
        );
        assert!(
            chance_first_chosen(Some(chromatic), Some(flat), 4.0) > 0.7
                && chance_first_chosen(Some(flat), Some(reversed), 4.0) > 0.7
        );
        assert_eq!(chance_first_chosen(None, None, 4.0), 0.5);
    }

    #[test]
    fn a_tile_across_a_depth_edge_or_a_scene_without_depth_is_not_read() {
        let (planes, mut depth) = floor(1.0);
        let mut eye = Observer::new(PRIMARY_NM, DEFAULT_CUE_WEIGHTS, 0.1, 0.005);
        let [r, g, b] = &planes;
        // A 3 D step inside the first tile.
        depth.slice_mut(s![..16, ..16]).fill(2.0);
        let j = judge_depth(&mut eye, [r, g, b], &depth, PITCH_ARCMIN, PUPIL_MM).unwrap();
        assert_eq!(j.unwrap().tiles, 63);
        let none = judge_depth(&mut eye, [r, g, b], &Plane::zeros((SIZE, SIZE)), 1.1, 5.0);
        assert_eq!(none.unwrap(), None);
        let wrong = judge_depth(&mut eye, [r, g, b], &Plane::zeros((3, 3)), 1.1, 5.0);
        assert!(matches!(wrong, Err(RetinaError::Shape(_))));
    }
}

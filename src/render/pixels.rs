//! Simulated pixels (the resolution experiment): an image shown in blocks of native
//! pixels, each block the mean of what it covers.

use super::plane::Plane;

/// Mean over `block × block` tiles (the last tiles may be partial).
pub fn block_average(plane: &Plane, block: usize) -> Plane {
    let (h, w) = (plane.nrows().div_ceil(block), plane.ncols().div_ceil(block));
    Plane::from_shape_fn((h, w), |(r, c)| {
        let mut sum = 0.0f64;
        let mut n = 0usize;
        for rr in r * block..((r + 1) * block).min(plane.nrows()) {
            for cc in c * block..((c + 1) * block).min(plane.ncols()) {
                sum += f64::from(plane[[rr, cc]]);
                n += 1;
            }
        }
        (sum / n as f64) as f32
    })
}

/// Each coarse pixel shown as a `block × block` tile, cropped to `h × w`.
pub fn replicate_up(coarse: &Plane, block: usize, h: usize, w: usize) -> Plane {
    Plane::from_shape_fn((h, w), |(r, c)| coarse[[r / block, c / block]])
}

/// Simulated pixels of `block` native pixels (the resolution experiment).
pub fn pixelate(plane: &Plane, block: usize) -> Plane {
    replicate_up(
        &block_average(plane, block),
        block,
        plane.nrows(),
        plane.ncols(),
    )
}

//! Images and filters as the solvers see them: `ndarray` arrays, axis 0 = rows (y).
//!
//! A [`Plane`] is any `Array2<f32>`; the solvers read its pixels in row-major order
//! ([`row_major`]), so an array in another memory order (a transpose, Fortran order) is
//! copied once rather than refused. A [`Filter`] is an `Array2<f64>` whose sides are odd,
//! checked when it is made.

use std::borrow::Cow;

use ndarray::Array2;

use super::RenderError;
use crate::optics::Kernel;

/// One channel of an image in linear light, nominally 0..1.
pub type Plane = Array2<f32>;

/// A plane from its pixels in row-major order; `pixels.len()` must be `h·w`.
pub(crate) fn from_row_major(h: usize, w: usize, pixels: Vec<f32>) -> Plane {
    Array2::from_shape_vec((h, w), pixels).expect("h·w pixels in row-major order")
}

/// The pixels in row-major order: borrowed when the array is stored that way (every
/// array accom makes is), copied otherwise.
pub fn row_major(plane: &Plane) -> Cow<'_, [f32]> {
    match plane.as_slice() {
        Some(pixels) => Cow::Borrowed(pixels),
        None => Cow::Owned(plane.iter().copied().collect()),
    }
}

/// The pixels of a plane accom made itself (in standard order by construction), mutably.
pub(crate) fn row_major_mut(plane: &mut Plane) -> &mut [f32] {
    plane
        .as_slice_mut()
        .expect("planes made by accom are in standard (row-major) order")
}

/// The plane clipped to the displayable range 0..1.
pub fn clipped(plane: &Plane) -> Plane {
    plane.mapv(|v| v.clamp(0.0, 1.0))
}

/// Root-mean-square difference between two planes of one shape.
pub fn rms_diff(a: &Plane, b: &Plane) -> f64 {
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    (sum / a.len() as f64).sqrt()
}

/// Row-major index of the first NaN or infinite pixel.
pub fn first_non_finite(plane: &Plane) -> Option<usize> {
    use rayon::prelude::*;
    const CHUNK: usize = 16 << 10;
    let pixels = row_major(plane);
    // Chunks tested without an early exit (so the test vectorises), in parallel; the
    // first bad chunk searched.
    let chunk = pixels
        .par_chunks(CHUNK)
        .position_first(|chunk| chunk.iter().fold(false, |bad, v| bad | !v.is_finite()))?;
    let start = chunk * CHUNK;
    pixels[start..]
        .iter()
        .position(|v| !v.is_finite())
        .map(|i| start + i)
}

/// A convolution kernel with odd sides, centred at `((h−1)/2, (w−1)/2)`, finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    weights: Array2<f64>,
}

impl Filter {
    /// Refuses what no solver can use: an even or empty side, or a non-finite weight.
    pub fn new(weights: Array2<f64>) -> Result<Filter, RenderError> {
        let (h, w) = weights.dim();
        if h % 2 == 0 || w % 2 == 0 {
            return Err(RenderError::KernelShape { h, w });
        }
        if let Some(index) = weights.iter().position(|v| !v.is_finite()) {
            return Err(RenderError::NonFinite {
                what: "kernel",
                index,
            });
        }
        Ok(Filter {
            weights: weights.as_standard_layout().into_owned(),
        })
    }

    pub fn delta() -> Filter {
        Filter {
            weights: Array2::ones((1, 1)),
        }
    }

    pub fn weights(&self) -> &Array2<f64> {
        &self.weights
    }

    pub fn h(&self) -> usize {
        self.weights.nrows()
    }

    pub fn w(&self) -> usize {
        self.weights.ncols()
    }

    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.weights[[r, c]]
    }

    pub fn centre(&self) -> (usize, usize) {
        ((self.h() - 1) / 2, (self.w() - 1) / 2)
    }

    /// Half-sizes (how far the kernel reaches from its centre).
    pub fn reach(&self) -> (usize, usize) {
        self.centre()
    }

    /// The kernel turned by 180° about its centre.
    pub fn point_reflected(&self) -> Filter {
        Filter {
            weights: self
                .weights
                .slice(ndarray::s![..;-1, ..;-1])
                .as_standard_layout()
                .into_owned(),
        }
    }
}

impl From<&Kernel> for Filter {
    fn from(kernel: &Kernel) -> Filter {
        // A kernel is odd, square and finite by construction.
        Filter {
            weights: kernel.weights().clone(),
        }
    }
}

/// An RGB image as three planes.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb {
    pub planes: [Plane; 3],
}

impl Rgb {
    pub fn h(&self) -> usize {
        self.planes[0].nrows()
    }

    pub fn w(&self) -> usize {
        self.planes[0].ncols()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_refuse_even_empty_and_non_finite_weights() {
        assert!(matches!(
            Filter::new(Array2::zeros((2, 3))),
            Err(RenderError::KernelShape { h: 2, w: 3 })
        ));
        assert!(matches!(
            Filter::new(Array2::zeros((0, 1))),
            Err(RenderError::KernelShape { .. })
        ));
        let mut weights = Array2::zeros((3, 3));
        weights[[1, 2]] = f64::NAN;
        assert!(matches!(
            Filter::new(weights),
            Err(RenderError::NonFinite { index: 5, .. })
        ));
    }

    #[test]
    fn planes_in_any_memory_order_read_in_row_major_order() {
        let plane = ndarray::array![[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]];
        assert!(matches!(row_major(&plane), Cow::Borrowed(_)));
        use ndarray::ShapeBuilder;
        let fortran =
            Array2::from_shape_vec((2, 3).f(), vec![1.0f32, 4.0, 2.0, 5.0, 3.0, 6.0]).unwrap();
        assert_eq!(fortran, plane);
        assert!(fortran.as_slice().is_none());
        assert_eq!(&*row_major(&fortran), &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }
}

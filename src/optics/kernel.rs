//! Blur kernels as `ndarray` arrays: odd, square, non-negative, summing to 1.

use ndarray::Array2;

/// An odd-sized square kernel, centred at `(size/2, size/2)`, non-negative, summing to 1.
#[derive(Debug, Clone, PartialEq)]
pub struct Kernel {
    weights: Array2<f64>,
}

impl Kernel {
    pub fn delta() -> Kernel {
        Kernel {
            weights: Array2::ones((1, 1)),
        }
    }

    /// The kernel of `size × size` row-major `weights`, scaled to sum to 1.
    pub(super) fn normalised(size: usize, weights: Vec<f64>) -> Kernel {
        debug_assert!(size % 2 == 1, "kernels have odd sides");
        let mut weights =
            Array2::from_shape_vec((size, size), weights).expect("size² weights, row-major");
        // Summed in row-major order, as kernels always were (stimuli stay bit-identical).
        let sum: f64 = weights.iter().sum();
        if sum > 0.0 {
            weights /= sum;
        }
        Kernel { weights }
    }

    pub fn weights(&self) -> &Array2<f64> {
        &self.weights
    }

    pub fn into_weights(self) -> Array2<f64> {
        self.weights
    }

    pub fn size(&self) -> usize {
        self.weights.nrows()
    }

    pub fn at(&self, row: usize, col: usize) -> f64 {
        self.weights[[row, col]]
    }

    pub fn centre(&self) -> usize {
        self.size() / 2
    }
}

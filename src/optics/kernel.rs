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

    /// The kernel at `m` times the pitch (`m` odd): each coarse pixel sums the `m × m` fine
    /// pixels it covers. A pixel-integrated kernel so summed is the one integrated over the
    /// coarse pixels, since an odd `m` puts every coarse pixel's centre on a fine one's.
    pub fn block_sums(&self, m: usize) -> Kernel {
        debug_assert!(m % 2 == 1, "odd blocks share the kernel's centre");
        let (fine_half, block_half) = (self.centre(), m / 2);
        // Coarse pixels out to the one holding the outermost fine pixel.
        let half = fine_half.saturating_sub(block_half).div_ceil(m);
        let size = 2 * half + 1;
        let mut weights = Array2::zeros((size, size));
        for ((r, c), &w) in self.weights.indexed_iter() {
            // Offsets from the centre, rounded to the nearest coarse pixel.
            let coarse = |i: usize| {
                let offset = i as isize - fine_half as isize;
                (offset + block_half as isize).div_euclid(m as isize) + half as isize
            };
            weights[[coarse(r) as usize, coarse(c) as usize]] += w;
        }
        Kernel { weights }
    }
}

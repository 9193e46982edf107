//! Images and filters as the solvers see them: row-major, axis 0 = rows (y).

use crate::optics::Kernel;

/// One channel of an image in linear light, nominally 0..1.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub h: usize,
    pub w: usize,
    pub data: Vec<f32>,
}

impl Plane {
    pub fn filled(h: usize, w: usize, value: f32) -> Plane {
        Plane {
            h,
            w,
            data: vec![value; h * w],
        }
    }

    pub fn from_fn(h: usize, w: usize, mut f: impl FnMut(usize, usize) -> f32) -> Plane {
        let mut data = Vec::with_capacity(h * w);
        for r in 0..h {
            for c in 0..w {
                data.push(f(r, c));
            }
        }
        Plane { h, w, data }
    }

    pub fn at(&self, r: usize, c: usize) -> f32 {
        self.data[r * self.w + c]
    }

    /// Value at a position clamped to the nearest edge pixel (replicate boundary).
    pub fn at_clamped(&self, r: isize, c: isize) -> f32 {
        let r = r.clamp(0, self.h as isize - 1) as usize;
        let c = c.clamp(0, self.w as isize - 1) as usize;
        self.at(r, c)
    }

    /// Value at a position wrapped around the edges (circular boundary).
    pub fn at_wrapped(&self, r: isize, c: isize) -> f32 {
        let r = r.rem_euclid(self.h as isize) as usize;
        let c = c.rem_euclid(self.w as isize) as usize;
        self.at(r, c)
    }

    pub fn clipped(&self) -> Plane {
        Plane {
            h: self.h,
            w: self.w,
            data: self.data.iter().map(|v| v.clamp(0.0, 1.0)).collect(),
        }
    }

    /// Root-mean-square difference from `other`.
    pub fn rms_diff(&self, other: &Plane) -> f64 {
        let sum: f64 = self
            .data
            .iter()
            .zip(&other.data)
            .map(|(a, b)| (f64::from(*a) - f64::from(*b)).powi(2))
            .sum();
        (sum / self.data.len() as f64).sqrt()
    }

    pub fn first_non_finite(&self) -> Option<usize> {
        self.data.iter().position(|v| !v.is_finite())
    }
}

/// A convolution kernel with odd sides, centred at `((h−1)/2, (w−1)/2)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    pub h: usize,
    pub w: usize,
    pub data: Vec<f64>,
}

impl Filter {
    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.w + c]
    }

    pub fn centre(&self) -> (usize, usize) {
        ((self.h - 1) / 2, (self.w - 1) / 2)
    }

    /// Half-sizes (how far the kernel reaches from its centre).
    pub fn reach(&self) -> (usize, usize) {
        self.centre()
    }

    pub fn delta() -> Filter {
        Filter {
            h: 1,
            w: 1,
            data: vec![1.0],
        }
    }
}

impl From<&Kernel> for Filter {
    fn from(k: &Kernel) -> Filter {
        Filter {
            h: k.size,
            w: k.size,
            data: k.data.clone(),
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
        self.planes[0].h
    }

    pub fn w(&self) -> usize {
        self.planes[0].w
    }
}

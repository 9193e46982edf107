//! Test patterns for checking a display by eye and with instruments (`accom display test`),
//! and the full-field levels a photometer reads (`accom display lut`). Patterns are made in
//! linear light, like stimuli, so they go through the same encoding as a session's frames.

use super::frame::LinearImage;

/// The patterns `accom display test` cycles through.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Four bands (R, G, B, white) of equal linear steps from black to full.
    GreySteps,
    /// Left half: one-pixel black/white lines (vertical above, horizontal below), the
    /// highest frequency the display can show; right half: a uniform 50 % linear grey.
    /// With the transfer function right, the halves look equally bright from afar.
    NyquistGrating,
}

impl Pattern {
    pub const ALL: [Pattern; 2] = [Pattern::GreySteps, Pattern::NyquistGrating];

    pub fn name(self) -> &'static str {
        match self {
            Pattern::GreySteps => "steps",
            Pattern::NyquistGrating => "grating",
        }
    }

    pub fn parse(name: &str) -> Option<Pattern> {
        Pattern::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The pattern at a screen size.
    pub fn image(self, width: usize, height: usize, steps: usize) -> LinearImage {
        match self {
            Pattern::GreySteps => grey_steps(width, height, steps),
            Pattern::NyquistGrating => nyquist_grating(width, height),
        }
    }
}

/// The linear level of step `k` of `steps` (0 and 1 included).
pub fn step_level(k: usize, steps: usize) -> f64 {
    k as f64 / (steps.max(2) - 1) as f64
}

/// Which band (0 R, 1 G, 2 B, 3 white) and step a pixel of the steps pattern is in.
pub fn steps_cell(x: usize, y: usize, width: usize, height: usize, steps: usize) -> (usize, usize) {
    let steps = steps.max(2);
    (
        (y * 4 / height.max(1)).min(3),
        (x * steps / width.max(1)).min(steps - 1),
    )
}

fn grey_steps(width: usize, height: usize, steps: usize) -> LinearImage {
    LinearImage::from_fn(width, height, |x, y| {
        let (band, k) = steps_cell(x, y, width, height, steps);
        let v = step_level(k, steps);
        match band {
            0 => [v, 0.0, 0.0],
            1 => [0.0, v, 0.0],
            2 => [0.0, 0.0, v],
            _ => [v; 3],
        }
    })
}

fn nyquist_grating(width: usize, height: usize) -> LinearImage {
    LinearImage::from_fn(width, height, |x, y| {
        let v = if x >= width / 2 {
            0.5
        } else if y < height / 2 {
            (x % 2) as f64
        } else {
            (y % 2) as f64
        };
        [v; 3]
    })
}

/// `n` codes from 0 to 255 inclusive, evenly spread (at least 2).
pub fn lut_codes(n: usize) -> Vec<u8> {
    let n = n.clamp(2, 256);
    (0..n)
        .map(|k| ((k * 255) as f64 / (n - 1) as f64).round() as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_run_from_black_to_full_in_each_band() {
        let img = Pattern::GreySteps.image(80, 40, 8);
        let at = |x: usize, y: usize| img.rgb[y * 80 + x];
        assert_eq!(at(0, 0), [0, 0, 0]);
        assert_eq!(at(79, 0), [65535, 0, 0]);
        assert_eq!(at(79, 15), [0, 65535, 0]);
        assert_eq!(at(79, 25), [0, 0, 65535]);
        assert_eq!(at(79, 39), [65535; 3]);
        // Step 3 of 8 is 3/7 of full.
        let (band, k) = steps_cell(35, 35, 80, 40, 8);
        assert_eq!((band, k), (3, 3));
        assert_eq!(at(35, 35), [(65535.0f64 * 3.0 / 7.0).round() as u16; 3]);
    }

    #[test]
    fn the_grating_alternates_every_pixel_and_averages_to_the_grey_beside_it() {
        let (w, h) = (31, 17); // odd and prime sizes
        let img = Pattern::NyquistGrating.image(w, h, 8);
        let at = |x: usize, y: usize| img.rgb[y * w + x][0];
        assert_eq!((at(0, 0), at(1, 0), at(2, 0)), (0, 65535, 0));
        assert_eq!((at(4, 15), at(4, 16)), (65535, 0));
        assert_eq!(at(w - 1, 0), 32768);
        let left_top: f64 = (0..14).map(|x| f64::from(at(x, 3))).sum::<f64>() / 14.0;
        assert!((left_top / 65535.0 - 0.5).abs() < 1e-9);
    }

    #[test]
    fn lut_codes_span_black_to_white() {
        assert_eq!(lut_codes(5), vec![0, 64, 128, 191, 255]);
        assert_eq!(lut_codes(1), vec![0, 255]);
        assert_eq!(lut_codes(1000).len(), 256);
        assert_eq!(Pattern::parse("grating"), Some(Pattern::NyquistGrating));
        assert_eq!(Pattern::parse("nope"), None);
    }
}

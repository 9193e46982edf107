//! The separable Gaussian blur the simulated instrument's optics and capture apply, with
//! its kernel's half-width (what the render cache pads its pupil box by).

/// Half-width of the blur kernel for `sigma` (see `gaussian_blur`).
pub(super) fn blur_radius(sigma: f64) -> usize {
    if sigma < 0.05 {
        0
    } else {
        (3.0 * sigma).ceil() as usize
    }
}

pub(super) fn gaussian_blur(image: &mut [f32], w: usize, h: usize, sigma_x: f64, sigma_y: f64) {
    let kernel = |sigma: f64| -> Vec<f32> {
        let r = blur_radius(sigma) as i64;
        if r == 0 {
            return vec![1.0];
        }
        let k: Vec<f64> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let s: f64 = k.iter().sum();
        k.iter().map(|v| (v / s) as f32).collect()
    };
    let (kx, ky) = (kernel(sigma_x), kernel(sigma_y));
    // Horizontally on an edge-replicated copy of each row; taps in the outer loop so the
    // inner one runs along the row.
    let rx = kx.len() / 2;
    let mut tmp = vec![0.0f32; w * h];
    let mut padded = vec![0.0f32; w + 2 * rx];
    for y in 0..h {
        let row = &image[y * w..(y + 1) * w];
        for (j, p) in padded.iter_mut().enumerate() {
            *p = row[j.saturating_sub(rx).min(w - 1)];
        }
        let out = &mut tmp[y * w..(y + 1) * w];
        for (i, k) in kx.iter().enumerate() {
            for (o, p) in out.iter_mut().zip(&padded[i..i + w]) {
                *o += k * p;
            }
        }
    }
    // Vertically within each field: the two fields are exposed at different moments, so
    // the optics blur each one on its own and never mixes them (that would hide combing).
    let ry = (ky.len() / 2) as i64;
    for y in 0..h {
        let parity = (y % 2) as i64;
        let out = &mut image[y * w..(y + 1) * w];
        out.fill(0.0);
        for (i, k) in ky.iter().enumerate() {
            let mut yi = y as i64 + 2 * (i as i64 - ry);
            if yi < 0 {
                yi = parity;
            } else if yi >= h as i64 {
                yi = h as i64 - 2 + (h as i64 - 1 - parity) % 2;
            }
            let src = &tmp[yi as usize * w..(yi as usize + 1) * w];
            for (o, v) in out.iter_mut().zip(src) {
                *o += k * v;
            }
        }
    }
}

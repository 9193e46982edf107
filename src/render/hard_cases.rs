//! Fifty hard instances of the inverse problem, by name, for the solver tests and the
//! `solver_hard_cases` bench: every boundary, ψ from 0 to 1000, pillbox, Gaussian,
//! asymmetric and display-primary (wave PSF) kernels, kernels larger than the image,
//! spectral zeros, pupils under 2 mm, 20 D at 8 mm, targets outside [0, 1], 1-D and prime
//! sizes. Small enough for the direct-convolution reference to certify their optima.

use super::conv::{Boundary, convolve_direct};
use super::objective::Problem;
use super::plane::{Filter, Plane, clipped};
use super::tv::TvKind;
use crate::optics::pillbox::{disk, pillbox};
use crate::optics::psf::{PrimaryBlur, PsfRequest, Spectrum, wave_psf};

/// One instance and what makes it hard.
#[derive(Debug, Clone)]
pub struct HardCase {
    pub name: String,
    pub problem: Problem,
}

/// The share of the way from showing the target (clipped) to the optimum at which a
/// solve with `objective` stopped; `None` where showing the target is itself optimal
/// (within 1e-9 per pixel), so there is no way to go.
pub fn way_to_optimum(problem: &Problem, objective: f64, optimum: f64) -> Option<f64> {
    let showing_target = problem.objective(&clipped(&problem.target), &problem.convolver());
    let floor = 1e-9 * problem.target.len() as f64;
    (showing_target - optimum > floor)
        .then(|| (objective - optimum).max(0.0) / (showing_target - optimum))
}

/// A deterministic texture in [0.05, 0.95]: noise over a checkerboard.
pub(super) fn texture(h: usize, w: usize, seed: u64) -> Plane {
    let mut s = seed;
    Plane::from_shape_fn((h, w), |(r, c)| {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let noise = ((s >> 40) as f32) / ((1u64 << 24) as f32);
        let check = if (r / 4 + c / 5) % 2 == 0 {
            0.15
        } else {
            -0.15
        };
        0.6 * noise + 0.2 + check
    })
}

/// The texture stretched to [−0.3, 1.3]: targets no display can show.
fn out_of_range(h: usize, w: usize, seed: u64) -> Plane {
    texture(h, w, seed).mapv(|v| (v - 0.05) / 0.9 * 1.6 - 0.3)
}

/// The texture seen through a wider blur than the screen's, as a defocused scene.
fn blurred(h: usize, w: usize, seed: u64) -> Plane {
    convolve_direct(
        &texture(h, w, seed),
        &Filter::from(&disk(2.2)),
        Boundary::Circular,
    )
}

fn gaussian(sigma_px: f64) -> Filter {
    let reach = (3.0 * sigma_px).ceil() as usize;
    let n = 2 * reach + 1;
    let weights = ndarray::Array2::from_shape_fn((n, n), |(r, c)| {
        let (y, x) = (r as f64 - reach as f64, c as f64 - reach as f64);
        (-(x * x + y * y) / (2.0 * sigma_px * sigma_px)).exp()
    });
    let sum = weights.sum();
    Filter::new(weights / sum).expect("odd, finite")
}

/// A kernel with no symmetry: solving with its mirror image gives a worse objective.
pub(super) fn asymmetric() -> Filter {
    let weights = ndarray::array![
        [0.02, 0.10, 0.03, 0.00, 0.01],
        [0.05, 0.20, 0.15, 0.08, 0.02],
        [0.00, 0.09, 0.12, 0.10, 0.03],
    ];
    let sum = weights.sum();
    Filter::new(weights / sum).expect("odd, finite")
}

/// A display primary's kernel for ChromaBlur at `delta_d`, the eye focused at 555 nm: the
/// kind of kernel stimulus sets solve with, on 4-arcmin pixels so the direct reference
/// stays fast (at the study's 1.1 arcmin a 6 mm kernel is about 50 pixels wide).
fn primary(peak_nm: f64, delta_d: f64, pupil_mm: f64) -> Filter {
    let spectrum = Spectrum::gaussian(peak_nm, 25.0, 10.0).expect("visible line");
    let blur = PrimaryBlur {
        pupil_mm,
        delta_d,
        reference_nm: 555.0,
        lca_scale: 1.0,
        pitch_arcmin: 4.0,
    };
    let request = PsfRequest::primary(&blur, &spectrum, None).expect("in range");
    Filter::from(&wave_psf(&request).expect("in range"))
}

/// The 25 scenes; each is posed with circular and with replicate boundaries.
fn scenes() -> Vec<(&'static str, Plane, Filter, f64, TvKind)> {
    use TvKind::{Anisotropic, Isotropic};
    let step = Plane::from_shape_fn((1, 61), |(_, c)| if c < 30 { 0.1 } else { 0.9 });
    let five_tap = Filter::new(ndarray::array![[0.1, 0.2, 0.4, 0.2, 0.1]]).expect("odd");
    let ramp_1d = Plane::from_shape_fn((1, 127), |(_, c)| (c as f32 / 40.0).sin() * 0.8 + 0.5);
    let line_gaussian = {
        let g = gaussian(2.0);
        Filter::new(
            g.weights()
                .row(g.h() / 2)
                .to_owned()
                .insert_axis(ndarray::Axis(0)),
        )
        .expect("odd")
    };
    // 8 mm at 20 D on 20-arcmin pixels: a 29-pixel disk on a 12×12 image.
    let huge = Filter::from(&pillbox(8.0, 20.0, 20.0).expect("in range"));
    vec![
        (
            "pillbox r1.5, ψ 0.001",
            blurred(16, 16, 1),
            Filter::from(&disk(1.5)),
            1e-3,
            Isotropic,
        ),
        (
            "pillbox r1.5, target outside [0,1], ψ 0.01",
            out_of_range(16, 16, 2),
            Filter::from(&disk(1.5)),
            1e-2,
            Isotropic,
        ),
        (
            "pillbox r3 (spectral zeros), ψ 0.001",
            blurred(16, 16, 3),
            Filter::from(&disk(3.0)),
            1e-3,
            Isotropic,
        ),
        (
            "pillbox r3 (spectral zeros), ψ 0",
            blurred(16, 16, 4),
            Filter::from(&disk(3.0)),
            0.0,
            Isotropic,
        ),
        (
            "Gaussian σ2, ψ 0.1",
            blurred(16, 16, 5),
            gaussian(2.0),
            0.1,
            Isotropic,
        ),
        (
            "Gaussian σ0.7, target outside [0,1], ψ 1",
            out_of_range(16, 16, 6),
            gaussian(0.7),
            1.0,
            Isotropic,
        ),
        (
            "asymmetric, 13×17, ψ 0.01, anisotropic",
            blurred(13, 17, 7),
            asymmetric(),
            1e-2,
            Anisotropic,
        ),
        (
            "asymmetric, 13×17, ψ 100",
            blurred(13, 17, 8),
            asymmetric(),
            100.0,
            Isotropic,
        ),
        (
            "ChromaBlur R at +1.4 D, ψ 0.001",
            blurred(16, 16, 9),
            primary(620.0, 1.4, 6.0),
            1e-3,
            Isotropic,
        ),
        (
            "ChromaBlur B at +1.4 D, ψ 1",
            blurred(16, 16, 10),
            primary(455.0, 1.4, 6.0),
            1.0,
            Isotropic,
        ),
        (
            "ChromaBlur G at −1.4 D, target outside [0,1], ψ 1",
            out_of_range(16, 16, 11),
            primary(530.0, -1.4, 6.0),
            1.0,
            Isotropic,
        ),
        (
            "ChromaBlur B at −1.0 D, ψ 0.01",
            blurred(16, 16, 12),
            primary(455.0, -1.0, 6.0),
            1e-2,
            Isotropic,
        ),
        (
            "1.5 mm pupil near focus, ψ 0.001",
            blurred(16, 16, 13),
            primary(530.0, 0.1, 1.5),
            1e-3,
            Isotropic,
        ),
        (
            "1.5 mm pupil at +1 D, ψ 0.1",
            blurred(16, 16, 14),
            primary(455.0, 1.0, 1.5),
            0.1,
            Isotropic,
        ),
        (
            "8 mm at 20 D, kernel larger than the image, ψ 0.001",
            blurred(12, 12, 15),
            huge.clone(),
            1e-3,
            Isotropic,
        ),
        (
            "8 mm at 20 D, kernel larger than the image, ψ 1",
            out_of_range(12, 12, 16),
            huge,
            1.0,
            Isotropic,
        ),
        (
            "pillbox r9 on 7×11, ψ 0.01",
            blurred(7, 11, 17),
            Filter::from(&disk(9.0)),
            1e-2,
            Isotropic,
        ),
        (
            "1-D step, 61 px, ψ 0.001, anisotropic",
            step,
            five_tap,
            1e-3,
            Anisotropic,
        ),
        (
            "1-D, 127 px (prime), ψ 100",
            ramp_1d,
            line_gaussian,
            100.0,
            Anisotropic,
        ),
        (
            "flat 1.3 (above white), ψ 0.01",
            Plane::from_elem((10, 12), 1.3),
            Filter::from(&disk(2.0)),
            1e-2,
            Isotropic,
        ),
        (
            "flat −0.2 (below black), ψ 1",
            Plane::from_elem((10, 12), -0.2),
            Filter::from(&disk(2.0)),
            1.0,
            Anisotropic,
        ),
        (
            "delta kernel, ψ 0",
            texture(11, 13, 18),
            Filter::delta(),
            0.0,
            Isotropic,
        ),
        (
            "delta kernel, ψ 100",
            texture(11, 13, 19),
            Filter::delta(),
            100.0,
            Isotropic,
        ),
        (
            "pillbox r1.5, ψ 1000",
            texture(16, 16, 20),
            Filter::from(&disk(1.5)),
            1000.0,
            Isotropic,
        ),
        (
            "Gaussian σ2, target outside [0,1], ψ 0.001, anisotropic",
            out_of_range(16, 16, 21),
            gaussian(2.0),
            1e-3,
            Anisotropic,
        ),
    ]
}

/// All fifty instances.
pub fn hard_cases() -> Vec<HardCase> {
    let mut cases = Vec::new();
    for (name, target, filter, psi, tv) in scenes() {
        for (boundary, label) in [
            (Boundary::Circular, "circular"),
            (Boundary::Replicate, "replicate"),
        ] {
            cases.push(HardCase {
                name: format!("{name}, {label}"),
                problem: Problem {
                    target: target.clone(),
                    filter: filter.clone(),
                    boundary,
                    tv,
                    psi,
                },
            });
        }
    }
    cases
}

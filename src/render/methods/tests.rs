use super::*;
use crate::render::scene::noise_texture;

fn viewing() -> Viewing {
    Viewing::line_primaries(1.1, 6.0, [620.0, 530.0, 455.0], 1).unwrap()
}

fn texture() -> Rgb {
    let t = noise_texture(48, 64, 3, 1.0, 0.5, 0.2);
    Rgb {
        planes: [t.clone(), t.clone(), t],
    }
}

fn request(method: Method, solver: Solver) -> RenderRequest {
    RenderRequest {
        method,
        delta_d: 1.0,
        solver,
        boundary: Boundary::Circular,
        pixel_block: 1,
        psi: 0.001,
        tv: TvKind::Isotropic,
        eye_focus_d: 0.0,
    }
}

fn admm_solver() -> Solver {
    Solver::Admm {
        psi: 0.001,
        tv: TvKind::Isotropic,
        options: AdmmOptions {
            max_iterations: 200,
            ..AdmmOptions::default()
        },
        warm_start: true,
    }
}

#[test]
fn a_reversed_or_lca_free_kernel_taken_from_its_mirror_is_the_one_computed_directly() {
    // Gaussian primaries (the wavelength budget at work), in focus and far out of it,
    // at the native pitch and a coarse one (block sums of a fine kernel).
    let spectra = [(620.0, 30.0), (530.0, 35.0), (455.0, 20.0)]
        .map(|(peak, fwhm)| Spectrum::gaussian(peak, fwhm, 5.0).unwrap());
    for pitch_arcmin in [1.1, 4.4] {
        let v = Viewing::new(pitch_arcmin, 6.0, spectra.clone(), 530.0);
        for (p, spectrum) in spectra.iter().enumerate() {
            for (delta_d, lca_scale) in [(1.4, -1.0), (-0.6, -1.0), (0.0, -1.0), (-2.0, 0.0)] {
                assert!(mirror(delta_d, lca_scale).is_some());
                let mirrored = v.kernel(p, delta_d, lca_scale, pitch_arcmin).unwrap();
                let blur = PrimaryBlur {
                    pupil_mm: 6.0,
                    delta_d,
                    reference_nm: 530.0,
                    lca_scale,
                    pitch_arcmin,
                };
                let (direct, _) = primary_kernel(blur, spectrum, v.kernel_budget).unwrap();
                let direct = Filter::from(&direct);
                assert_eq!(mirrored.weights().dim(), direct.weights().dim());
                let peak = direct.weights().fold(0.0f64, |m, w| m.max(*w));
                let worst =
                    (mirrored.weights() - direct.weights()).fold(0.0f64, |m, d| m.max(d.abs()));
                assert!(
                    worst <= 1e-9 * peak,
                    "{} at {delta_d} D, LCA ×{lca_scale}, {pitch_arcmin}′: {worst} of {peak}",
                    PRIMARY_NAMES[p]
                );
            }
        }
    }
}

#[test]
fn chromablur_matches_the_natural_retinal_image_better_than_conventional() {
    let (t, v) = (texture(), viewing());
    let chroma = render(&t, &v, &request(Method::Chromablur, admm_solver())).unwrap();
    let conventional = render(&t, &v, &request(Method::Conventional, admm_solver())).unwrap();
    for p in [0, 2] {
        assert!(
            chroma[p].rms_vs_natural < 0.5 * conventional[p].rms_vs_natural,
            "{}: chromablur {} conventional {}",
            PRIMARY_NAMES[p],
            chroma[p].rms_vs_natural,
            conventional[p].rms_vs_natural
        );
    }
}

#[test]
fn a_closed_loop_image_matches_the_eye_focused_off_the_screen_better_than_the_open_loop_one() {
    // The eye has accommodated 0.5 D towards a surface 1 D nearer than the screen.
    let (t, v) = (texture(), viewing());
    let eye_focus_d = 0.5;
    let open = render(&t, &v, &request(Method::Chromablur, admm_solver())).unwrap();
    let mut closed_request = request(Method::Chromablur, admm_solver());
    closed_request.eye_focus_d = eye_focus_d;
    let closed = render(&t, &v, &closed_request).unwrap();
    for p in 0..3 {
        // The open-loop image as this eye sees it, against this eye's natural image.
        let (screen, _) = v.screen_kernel_and_model(p, 1.1, eye_focus_d).unwrap();
        let (natural_k, _) = v.kernel_and_model(p, 1.0 - eye_focus_d, 1.0, 1.1).unwrap();
        let conv = |k: &Filter, x: &Plane| {
            Convolver::new(x.nrows(), x.ncols(), k, Boundary::Circular).apply(x)
        };
        let natural = conv(&natural_k, &t.planes[p]);
        let open_seen = rms_diff(&conv(&screen, &open[p].display), &natural);
        // Blue focuses in front: with the eye 0.5 D nearer, the screen is about 1.1 D
        // out of focus in blue (0.5 D plus blue's 0.625 D of LCA against 530 nm) while
        // the natural image is nearly sharp, and no display image can sharpen the
        // retina past the eye's own blur (docs/stimulus-solver.md).
        let factor = if p == 2 { 0.8 } else { 0.5 };
        assert!(
            closed[p].rms_vs_natural < factor * open_seen,
            "{}: closed loop {} open loop {}",
            PRIMARY_NAMES[p],
            closed[p].rms_vs_natural,
            open_seen
        );
    }
    // At the screen's focus the closed-loop image is the open-loop one.
    closed_request.eye_focus_d = 0.0;
    let same = render(&t, &v, &closed_request).unwrap();
    assert_eq!(same[0].display, open[0].display);
}

#[test]
fn real_change_shows_the_texture_and_pixelation_makes_blocks() {
    let (t, v) = (texture(), viewing());
    let real = render(&t, &v, &request(Method::RealChange, admm_solver())).unwrap();
    assert_eq!(real[1].display, clipped(&t.planes[1]));
    let p = pixelate(&t.planes[0], 4);
    assert_eq!(p[[0, 0]], p[[3, 3]]);
    let mut r = request(Method::Chromablur, admm_solver());
    r.pixel_block = 4;
    let blocky = render(&t, &v, &r).unwrap();
    assert_eq!(blocky[2].display[[4, 4]], blocky[2].display[[7, 7]]);
    // Real Change at simulated pixels: the texture in focus, block-averaged.
    let mut r = request(Method::RealChange, admm_solver());
    r.pixel_block = 8;
    let coarse = render(&t, &v, &r).unwrap();
    assert_eq!(coarse[0].display, clipped(&pixelate(&t.planes[0], 8)));
    assert_ne!(coarse[0].display, real[0].display);
}

#[test]
fn wave_search_finds_a_sensible_induced_defocus() {
    let (t, v) = (texture(), viewing());
    let out = render(&t, &v, &request(Method::Chromablur, Solver::WaveSearch)).unwrap();
    // Green (reference) sees no screen LCA: the induced defocus is the scene's ±1 D.
    let green = out[1].induced_defocus_d.unwrap();
    assert!((green.abs() - 1.0).abs() < 0.15, "green induced {green}");
}

#[test]
fn wave_search_with_simulated_pixels_shows_blocks_at_the_same_defocus() {
    // Blocks of 4 are 4.4 arcmin: their kernels are summed from fine ones.
    let (t, v) = (texture(), viewing());
    let coarse = RenderRequest {
        pixel_block: 4,
        ..request(Method::Chromablur, Solver::WaveSearch)
    };
    let out = render(&t, &v, &coarse).unwrap();
    let green = out[1].induced_defocus_d.unwrap();
    assert!((green.abs() - 1.0).abs() < 0.25, "green induced {green}");
    let display = &out[1].display;
    for ((r, c), &value) in display.indexed_iter() {
        assert_eq!(
            value,
            display[[r / 4 * 4, c / 4 * 4]],
            "({r}, {c}) in its block"
        );
    }
    let screen = &out[1].kernels.last().unwrap();
    assert_eq!(screen.pitch_arcmin, 4.4);
    assert!(screen.summed_from_pitch_arcmin.is_some());
}

#[test]
fn layers_on_a_grid_of_depths_share_one_kernel_per_defocus() {
    // Layers 11 and 41 of a 0.05-D grid seen focused at 0.5 and 2 D: the raw differences
    // differ in their last bits; the layer's defocus does not.
    let (near, far): ((f64, f64), (f64, f64)) = ((41.0 * 0.05, 2.0), (11.0 * 0.05, 0.5));
    assert_ne!((near.0 - near.1).to_bits(), (far.0 - far.1).to_bits());
    assert_eq!(
        layer_defocus_d(near.0, near.1).to_bits(),
        layer_defocus_d(far.0, far.1).to_bits()
    );
    // Decimal defocus is kept as written; −0 is 0; far outside the range, untouched.
    assert_eq!(layer_defocus_d(2.0, 1.4).to_bits(), 0.6f64.to_bits());
    assert_eq!(layer_defocus_d(0.5, 0.5).to_bits(), 0.0f64.to_bits());
    assert_eq!(layer_defocus_d(-0.0, 0.0).to_bits(), 0.0f64.to_bits());
    assert_eq!(layer_defocus_d(1e300, 0.0), 1e300);
}

//! The fast solvers against the slow reference, and the hard cases by name.

use super::RenderError;
use super::admm::{AdmmOptions, admm};
use super::conv::{Boundary, convolve_direct};
use super::hard_cases::{asymmetric, hard_cases, texture, way_to_optimum};
use super::objective::{CertificateWork, Problem};
use super::plane::clipped;
use super::plane::{Filter, Plane, rms_diff};
use super::reference::reference_optimum;
use super::tikhonov::{Prior, tikhonov};
use super::tv::TvKind;
use crate::optics::pillbox::disk;

fn problem(target: Plane, filter: Filter, boundary: Boundary, tv: TvKind, psi: f64) -> Problem {
    Problem {
        target,
        filter,
        boundary,
        tv,
        psi,
    }
}

/// Target: the texture blurred by a wider kernel than the screen's, as a defocused scene.
fn blurred_target(h: usize, w: usize, boundary: Boundary) -> Plane {
    convolve_direct(&texture(h, w, 3), &Filter::from(&disk(2.2)), boundary)
}

fn gap(fast: f64, reference: f64) -> f64 {
    (fast - reference) / reference.abs().max(1e-12)
}

#[test]
fn admm_reaches_the_reference_optimum_for_both_boundaries_and_tv_kinds() {
    for boundary in [Boundary::Circular, Boundary::Replicate] {
        for tv in [TvKind::Anisotropic, TvKind::Isotropic] {
            let p = problem(
                blurred_target(12, 13, boundary),
                asymmetric(),
                boundary,
                tv,
                0.01,
            );
            let conv = p.convolver();
            let reference = p.objective(&reference_optimum(&p, 1e-6, 200_000).display, &conv);
            let options = AdmmOptions {
                rho: Some(0.1),
                max_iterations: 5000,
                tolerance: 1e-5,
                ..AdmmOptions::default()
            };
            let report = admm(&p, &options, None).unwrap();
            let g = gap(report.objective, reference);
            assert!(
                g.abs() < 2e-3,
                "{boundary:?} {tv:?}: admm {} vs reference {reference} (gap {g})",
                report.objective
            );
        }
    }
}

#[test]
fn asymmetric_kernel_distinguishes_convolution_from_correlation() {
    // Solving with the mirrored kernel must give a clearly worse objective.
    let boundary = Boundary::Circular;
    let p = problem(
        blurred_target(12, 13, boundary),
        asymmetric(),
        boundary,
        TvKind::Anisotropic,
        0.01,
    );
    // Point reflection: both axes reversed.
    let mirrored = Filter::new(
        asymmetric()
            .weights()
            .slice(ndarray::s![..;-1, ..;-1])
            .to_owned(),
    )
    .unwrap();
    let wrong = problem(
        p.target.clone(),
        mirrored,
        boundary,
        TvKind::Anisotropic,
        0.01,
    );
    let options = AdmmOptions {
        max_iterations: 2000,
        ..AdmmOptions::default()
    };
    let conv = p.convolver();
    let right_obj = p.objective(&admm(&p, &options, None).unwrap().display, &conv);
    let wrong_obj = p.objective(&admm(&wrong, &options, None).unwrap().display, &conv);
    assert!(wrong_obj > 1.5 * right_obj, "{wrong_obj} vs {right_obj}");
}

#[test]
fn zero_defocus_delta_kernel_returns_the_target() {
    let target = super::plane::clipped(&texture(9, 11, 5));
    let p = problem(
        target.clone(),
        Filter::delta(),
        Boundary::Circular,
        TvKind::Isotropic,
        0.0,
    );
    let report = admm(
        &p,
        &AdmmOptions {
            max_iterations: 500,
            ..AdmmOptions::default()
        },
        None,
    )
    .unwrap();
    assert!(rms_diff(&report.display, &target) < 1e-4);
    let t = tikhonov(
        &target,
        &Filter::delta(),
        Boundary::Circular,
        Prior::Identity,
        0.0,
    );
    assert!(rms_diff(&t, &target) < 1e-5);
}

#[test]
fn pillbox_with_spectral_zeros_is_stable() {
    // A disk's transfer function has zeros; Tikhonov with λ = 0 must not divide by them,
    // and ADMM must stay finite and in the box.
    let filter = Filter::from(&disk(3.0));
    let target = blurred_target(31, 29, Boundary::Circular);
    for lambda in [0.0, 1e-3] {
        let t = tikhonov(
            &target,
            &filter,
            Boundary::Circular,
            Prior::Identity,
            lambda,
        );
        assert!(t.iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
    }
    let p = problem(target, filter, Boundary::Circular, TvKind::Isotropic, 0.01);
    let report = admm(&p, &AdmmOptions::default(), None).unwrap();
    assert!(
        report
            .display
            .iter()
            .all(|v| v.is_finite() && (0.0..=1.0).contains(v))
    );
    assert!(report.objective.is_finite());
}

#[test]
fn saturated_flat_and_out_of_range_targets() {
    let filter = Filter::from(&disk(2.0));
    for (name, value) in [
        ("white", 1.0f32),
        ("black", 0.0),
        ("above 1", 1.3),
        ("below 0", -0.2),
    ] {
        let target = Plane::from_elem((10, 12), value);
        let p = problem(
            target,
            filter.clone(),
            Boundary::Replicate,
            TvKind::Anisotropic,
            0.01,
        );
        let report = admm(&p, &AdmmOptions::default(), None).unwrap();
        let expected = value.clamp(0.0, 1.0);
        for v in &report.display {
            assert!((v - expected).abs() < 1e-3, "{name}: {v}");
        }
    }
}

#[test]
fn huge_defocus_kernel_larger_than_the_image() {
    // A kernel wider than the image (circular wraps it; replicate pads past it).
    let filter = Filter::from(&disk(9.0));
    let target = blurred_target(7, 11, Boundary::Replicate);
    for boundary in [Boundary::Circular, Boundary::Replicate] {
        let p = problem(
            target.clone(),
            filter.clone(),
            boundary,
            TvKind::Isotropic,
            0.01,
        );
        let report = admm(&p, &AdmmOptions::default(), None).unwrap();
        assert!(report.objective.is_finite(), "{boundary:?}");
    }
}

#[test]
fn non_finite_input_is_an_error() {
    let mut target = texture(5, 5, 1);
    target[[1, 2]] = f32::NAN;
    let p = problem(
        target,
        Filter::delta(),
        Boundary::Circular,
        TvKind::Isotropic,
        0.1,
    );
    assert!(matches!(
        p.validate(),
        Err(RenderError::NonFinite {
            what: "target",
            index: 7
        })
    ));
    // A kernel with an infinite weight or an even side cannot be made at all.
    assert!(matches!(
        Filter::new(ndarray::array![[f64::INFINITY]]),
        Err(RenderError::NonFinite { what: "kernel", .. })
    ));
    assert!(matches!(
        Filter::new(ndarray::array![[0.5], [0.5]]),
        Err(RenderError::KernelShape { h: 2, w: 1 })
    ));
}

#[test]
fn one_dimensional_prime_length_signal() {
    let target = Plane::from_shape_fn((1, 61), |(_, c)| if c < 30 { 0.1 } else { 0.9 });
    let filter = Filter::new(ndarray::array![[0.1, 0.2, 0.4, 0.2, 0.1]]).unwrap();
    let blurred = convolve_direct(&target, &filter, Boundary::Replicate);
    let p = problem(
        blurred,
        filter,
        Boundary::Replicate,
        TvKind::Anisotropic,
        0.001,
    );
    let conv = p.convolver();
    let reference = p.objective(&reference_optimum(&p, 1e-6, 200_000).display, &conv);
    let report = admm(
        &p,
        &AdmmOptions {
            max_iterations: 5000,
            tolerance: 1e-5,
            ..AdmmOptions::default()
        },
        None,
    )
    .unwrap();
    assert!(
        gap(report.objective, reference).abs() < 5e-3
            || (report.objective - reference).abs() < 1e-6,
        "{} vs {reference}",
        report.objective
    );
}

#[test]
fn fixed_and_adaptive_rho_reach_the_same_optimum() {
    let boundary = Boundary::Circular;
    let p = problem(
        blurred_target(16, 16, boundary),
        asymmetric(),
        boundary,
        TvKind::Isotropic,
        0.01,
    );
    let plain = admm(
        &p,
        &AdmmOptions {
            rho: Some(1.0),
            max_iterations: 4000,
            tolerance: 1e-5,
            adaptive_rho: false,
            relaxation: 1.0,
            ..AdmmOptions::default()
        },
        None,
    )
    .unwrap();
    let tuned = admm(
        &p,
        &AdmmOptions {
            max_iterations: 4000,
            tolerance: 1e-5,
            ..AdmmOptions::default()
        },
        None,
    )
    .unwrap();
    assert!(
        gap(tuned.objective, plain.objective).abs() < 2e-3,
        "{} vs {}",
        tuned.objective,
        plain.objective
    );
}

/// The hard cases by name (the bench `solver_hard_cases` runs all fifty): at the
/// defaults with a 5000-iteration cap each ends within 1 % of the way from showing the
/// target to the certified optimum, and where it says it converged, within 1e-3 of it.
#[test]
fn defaults_reach_the_certified_optimum_on_the_hard_cases() {
    let names = [
        "pillbox r3 (spectral zeros), ψ 0.001, replicate",
        "Gaussian σ0.7, target outside [0,1], ψ 1, replicate",
        "asymmetric, 13×17, ψ 100, circular",
        "ChromaBlur B at +1.4 D, ψ 1, replicate",
        "ChromaBlur G at −1.4 D, target outside [0,1], ψ 1, replicate",
        "1.5 mm pupil near focus, ψ 0.001, replicate",
        "pillbox r9 on 7×11, ψ 0.01, replicate",
        "1-D, 127 px (prime), ψ 100, circular",
        "flat 1.3 (above white), ψ 0.01, replicate",
        "delta kernel, ψ 0, circular",
        "pillbox r1.5, ψ 1000, replicate",
    ];
    let cases = hard_cases();
    for name in names {
        let case = cases
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("no hard case {name:?}"));
        let p = &case.problem;
        let reference = reference_optimum(p, 1e-6, 400_000);
        assert!(
            reference.gap()
                <= 1e-6 * reference.lower_bound.max(0.0) + 1e-12 * p.target.len() as f64,
            "{name}: the reference did not certify its optimum (gap {:e})",
            reference.gap()
        );
        let optimum = reference.lower_bound.max(0.0);
        let options = AdmmOptions {
            max_iterations: 5000,
            ..AdmmOptions::default()
        };
        let report = admm(p, &options, None).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (excess, way) = (
            report.objective - optimum,
            way_to_optimum(p, report.objective, optimum),
        );
        let floor = 1e-7 * p.target.len() as f64;
        assert!(
            way.is_none_or(|w| w <= 0.01) || excess <= floor,
            "{name}: stopped {way:?} of the way from the target to the optimum"
        );
        if report.converged {
            assert!(
                excess <= 1e-3 * optimum || excess <= floor,
                "{name}: claims convergence {:e} above the optimum {optimum:e}",
                excess
            );
        }
        // The certificate bounds the true distance.
        // (Up to rounding: the objectives are sums of f32 residuals, 1e-6 relative.)
        assert!(
            report.gap >= excess - 1e-6 * optimum - 1e-9,
            "{name}: certified gap {:e} below the true {excess:e}",
            report.gap
        );
    }
}

#[test]
fn the_certificate_bounds_the_distance_at_every_stage_and_closes_at_the_optimum() {
    let p = problem(
        blurred_target(14, 15, Boundary::Replicate),
        asymmetric(),
        Boundary::Replicate,
        TvKind::Isotropic,
        0.05,
    );
    let reference = reference_optimum(&p, 1e-8, 400_000);
    let optimum = reference.lower_bound;
    let conv = p.convolver();
    for iterations in [1, 5, 20, 100, 1000] {
        let options = AdmmOptions {
            max_iterations: iterations,
            tolerance: 1e-7,
            ..AdmmOptions::default()
        };
        let report = admm(&p, &options, None).unwrap();
        let excess = p.objective(&report.display, &conv) - optimum;
        assert!(
            report.gap >= excess - 1e-9,
            "after {iterations}: gap {:e} < distance {excess:e}",
            report.gap
        );
    }
    // A certificate with no dual information at all is still an upper bound.
    let zero = vec![0.0f32; p.target.len()];
    let start = clipped(&p.target);
    let cert = p.certificate(
        &start,
        &conv,
        (&zero, &zero),
        &mut CertificateWork::new(&conv),
    );
    assert!(cert.gap >= cert.objective - optimum - 1e-9);
    assert!(reference.gap() <= 1e-8 * optimum);
}

#[test]
fn an_unreachable_tolerance_ends_as_a_stall_not_as_converged() {
    // 1e-7 of the optimum (about 4e-6 here, above the certificate's f32 floor) is below
    // what the f32 iterates resolve: the solve must not say it converged. Its gap is far
    // below a grey level, so it is an output, marked stalled.
    let case = hard_cases()
        .into_iter()
        .find(|c| c.name == "Gaussian σ0.7, target outside [0,1], ψ 1, replicate")
        .unwrap();
    let options = AdmmOptions {
        max_iterations: 20_000,
        tolerance: 1e-7,
        ..AdmmOptions::default()
    };
    let report = admm(&case.problem, &options, None).unwrap();
    assert!(
        report.stalled && !report.converged && report.iterations < 20_000,
        "{} iterations, converged {}, stalled {}",
        report.iterations,
        report.converged,
        report.stalled
    );
    assert!(report.relative_gap > 1e-7 && report.gap < 256.0 / (255.0 * 255.0));
    // Above a grey level a stall is an error that says so.
    let pixels = case.problem.target.len();
    assert!(super::admm::stall_verdict(1e-6, pixels, 3000, 1e-7).is_ok());
    match super::admm::stall_verdict(0.01 * pixels as f64, pixels, 3000, 0.2) {
        Err(
            e @ RenderError::Stalled {
                iterations: 3000, ..
            },
        ) => {
            assert!(e.to_string().contains("more than a grey level"), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

/// The certificate, computed row by row in kept planes, against its formula evaluated
/// plainly on whole planes in f64: the dual projected pixel by pixel, the gradient and
/// its adjoint as whole planes, `Kᵀ` from the convolver's adjoint (checked against
/// `⟨Kx, y⟩ = ⟨x, Kᵀy⟩` in `conv`'s tests). A dual partly outside the ψ-ball makes the
/// projection matter; a second call in the same planes must give the same bits.
#[test]
fn the_certificate_is_its_formula_evaluated_plainly() {
    use super::objective::CertificateWork;
    use super::tv::{gradient, gradient_adjoint};
    let (h, w) = (13, 17);
    for boundary in [Boundary::Circular, Boundary::Replicate] {
        for tv in [TvKind::Anisotropic, TvKind::Isotropic] {
            let psi = 0.05;
            let p = problem(
                blurred_target(h, w, boundary),
                asymmetric(),
                boundary,
                tv,
                psi,
            );
            let conv = p.convolver();
            let d = clipped(&texture(h, w, 5).mapv(|v| 1.4 * v - 0.2));
            let dual = |seed| -> Vec<f32> {
                texture(h, w, seed)
                    .iter()
                    .map(|v| (v - 0.5) * 0.4)
                    .collect()
            };
            let (px, py) = (dual(6), dual(7));
            let mut work = CertificateWork::new(&conv);
            let fast = p.certificate(&d, &conv, (&px, &py), &mut work);
            assert_eq!(fast, p.certificate(&d, &conv, (&px, &py), &mut work));

            let (mut yx, mut yy) = (px.clone(), py.clone());
            for (x, y) in yx.iter_mut().zip(yy.iter_mut()) {
                let psi = psi as f32;
                match tv {
                    TvKind::Anisotropic => (*x, *y) = (x.clamp(-psi, psi), y.clamp(-psi, psi)),
                    TvKind::Isotropic => {
                        let m = (*x * *x + *y * *y).sqrt();
                        if m > psi {
                            (*x, *y) = (*x * psi / m, *y * psi / m);
                        }
                    }
                }
            }
            let residual = conv.apply(&d) - &p.target;
            let data: f64 = residual.iter().map(|r| f64::from(*r).powi(2)).sum();
            let grad_data = conv.adjoint(&residual);
            let gty = gradient_adjoint(&yx, &yy, h, w, boundary);
            let (dx, dy) = gradient(&d, boundary);
            let (mut tv_sum, mut inner, mut box_gap) = (0.0, 0.0, 0.0);
            for (i, x) in d.iter().enumerate() {
                let (gx, gy) = (f64::from(dx[i]), f64::from(dy[i]));
                tv_sum += match tv {
                    TvKind::Anisotropic => gx.abs() + gy.abs(),
                    TvKind::Isotropic => gx.hypot(gy),
                };
                inner += f64::from(yx[i]) * gx + f64::from(yy[i]) * gy;
                let (r, c) = (i / w, i % w);
                let v = 2.0 * f64::from(grad_data[[r, c]]) + f64::from(gty[[r, c]]);
                let x = f64::from(*x);
                box_gap += if v > 0.0 { v * x } else { -v * (1.0 - x) };
            }
            let objective = data + psi * tv_sum;
            let gap = (psi * tv_sum - inner).max(0.0) + box_gap;
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-5 * b.abs().max(1e-3);
            assert!(
                close(fast.objective, objective) && close(fast.gap, gap),
                "{boundary:?} {tv:?}: {fast:?} against objective {objective}, gap {gap}"
            );
        }
    }
}

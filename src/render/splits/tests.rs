//! Tests of `splits`.

use super::*;
use crate::render::tv::adjoint_row;

fn wave(h: usize, w: usize, a: f32) -> Plane {
    Plane::from_shape_fn((h, w), |(r, c)| ((r * w + c) as f32 * a).sin())
}

fn space<'a>(x: &'a Plane, v: &'a mut [f32]) -> Frame<'a> {
    Frame::Space {
        x: x.as_slice().expect("standard layout"),
        v,
    }
}

/// Passes 0 and 1 plain, 2 keeps z, 3 on checks.
fn kind_of(pass: usize) -> PassKind {
    match pass {
        0 | 1 => PassKind::Plain,
        2 => PassKind::KeepZ,
        _ => PassKind::Check,
    }
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max)
}

/// The pass on spectra (x from a column stage, v to its row stage) against the pass
/// in space: the same state, residuals, x where asked for, and v's row spectra; both
/// boundaries, heights that are not a multiple of the band, one band, one row.
#[test]
fn the_pass_on_spectra_matches_the_pass_in_space() {
    for (h, w) in [(35, 6), (16, 5), (17, 4), (1, 8), (48, 3), (33, 7)] {
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            let shape = Shape::new(h, w, boundary);
            let plan = RealFft2::<f32>::new(h, w);
            let start = wave(h, w, 0.7).mapv(|v| 0.5 + 0.6 * v);
            let (mut in_space, mut on_spectra) = (
                State::new(&start, boundary, 1.6),
                State::new(&start, boundary, 1.6),
            );
            let zero = Complex::new(0.0f32, 0.0);
            let mut v = vec![0.0f32; h * w];
            let mut rows = vec![zero; plan.spectrum_len()];
            let mut columns = vec![zero; plan.spectrum_len()];
            let mut x_out = vec![f32::NAN; h * w];
            for (pass, a) in [0.31f32, 0.17, 0.23, 0.41].into_iter().enumerate() {
                let x = wave(h, w, a).mapv(|v| 0.5 + 0.7 * v);
                // Columns that transform back to x.
                let mut x_rows = vec![zero; plan.spectrum_len()];
                plan.rows_forward(x.as_slice().expect("standard layout"), &mut x_rows);
                let scale = 1.0 / (h * w) as f32;
                plan.columns(&x_rows, &mut columns, |_, column| {
                    column.iter_mut().for_each(|s| *s *= scale)
                });
                let write_x = pass == 3;
                let spectrum = |rows, x_out| {
                    Frame::Spectrum(Spectrum {
                        plan: &plan,
                        columns: &columns,
                        rows,
                        x: x_out,
                        write_x,
                    })
                };
                // Pass 2 is anisotropic, so both kinds meet the spectrum frame.
                let tv = if pass == 2 {
                    TvKind::Anisotropic
                } else {
                    TvKind::Isotropic
                };
                let kind = kind_of(pass);
                let ours = on_spectra.pass(tv, kind, spectrum(&mut rows, &mut x_out), shape, 0.05);
                let theirs = in_space.pass(tv, kind, space(&x, &mut v), shape, 0.05);
                let case = format!("{h}x{w} {boundary:?} pass {pass}");
                let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * b.abs().max(1e-6);
                assert!(
                    close(ours.primal_sq, theirs.primal_sq),
                    "{case}: {ours:?} {theirs:?}"
                );
                assert!(
                    close(ours.dual_sq, theirs.dual_sq),
                    "{case}: {ours:?} {theirs:?}"
                );
                for (a, b) in [
                    (&on_spectra.w1x, &in_space.w1x),
                    (&on_spectra.w1y, &in_space.w1y),
                    (&on_spectra.w2, &in_space.w2),
                    (&on_spectra.z1x, &in_space.z1x),
                    (&on_spectra.z1y, &in_space.z1y),
                    (&on_spectra.z2, &in_space.z2),
                ] {
                    assert!(worst(a, b) < 1e-4, "{case}: state off by {}", worst(a, b));
                }
                if write_x {
                    let off = worst(&x_out, x.as_slice().expect("standard layout"));
                    assert!(off < 1e-5, "{case}: x off by {off}");
                }
                let mut v_rows = vec![zero; plan.spectrum_len()];
                plan.rows_forward(&v, &mut v_rows);
                let off = rows
                    .iter()
                    .zip(&v_rows)
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0f32, f32::max);
                assert!(
                    off < 1e-4 * w as f32,
                    "{case}: v's row spectra off by {off}"
                );
            }
        }
    }
}

/// The fused pass's `v` against the plain adjoint of `z − u` after it, on heights that
/// are not a multiple of the band, one row, and both boundaries; `right_hand_side`
/// from the kept state against the same.
#[test]
fn the_fused_right_hand_side_is_the_adjoint_of_z_minus_u() {
    for (h, w) in [(1, 5), (2, 3), (17, 4), (33, 7), (16, 1), (48, 3)] {
        for boundary in [Boundary::Circular, Boundary::Replicate] {
            let shape = Shape::new(h, w, boundary);
            let mut state = State::new(&wave(h, w, 0.7).mapv(|v| 0.5 + 0.4 * v), boundary, 1.6);
            let mut v = vec![f32::NAN; h * w];
            // Three passes, so the duals are not zero; the last keeps z.
            for (pass, a) in [0.31f32, 0.17, 0.23].into_iter().enumerate() {
                let x = wave(h, w, a);
                let kind = if pass < 2 {
                    PassKind::Plain
                } else {
                    PassKind::KeepZ
                };
                state.pass(TvKind::Isotropic, kind, space(&x, &mut v), shape, 0.05);
            }
            let (u1x, u1y) = state.tv_duals();
            let u2: Vec<f32> = state
                .w2
                .iter()
                .zip(&state.z2)
                .map(|(w, z)| w + 0.6 * z)
                .collect();
            let minus = |z: &[f32], u: &[f32]| -> Vec<f32> {
                z.iter().zip(u).map(|(z, u)| z - u).collect()
            };
            let (px, py, q) = (
                minus(&state.z1x, &u1x),
                minus(&state.z1y, &u1y),
                minus(&state.z2, &u2),
            );
            let mut fresh = vec![0.0f32; h * w];
            state.right_hand_side(&mut fresh, shape);
            for r in 0..h {
                let mut expected = vec![0.0f32; w];
                adjoint_row(&mut expected, shape, r, (&px, &py, &q));
                for c in 0..w {
                    let (fused, plain) = (v[r * w + c], expected[c]);
                    assert!(
                        (fused - plain).abs() < 1e-5,
                        "{h}x{w} {boundary:?} at {r},{c}: {fused} against {plain}"
                    );
                    assert!(
                        (fresh[r * w + c] - plain).abs() < 1e-5,
                        "{h}x{w} {boundary:?}"
                    );
                }
            }
        }
    }
}

/// One plane per split against the textbook over-relaxed updates with z and u kept
/// apart (Boyd et al. 2011, §3.4.3): z, u and the primal and dual residuals after
/// plain passes, a pass that keeps z, and a check; both boundaries, isotropic and
/// anisotropic, heights over one band with a partial last band.
#[test]
fn one_plane_per_split_follows_the_textbook_updates() {
    let (h, w, alpha, t) = (35, 6, 1.6f32, 0.04f32);
    for boundary in [Boundary::Circular, Boundary::Replicate] {
        for isotropic in [true, false] {
            let shape = Shape::new(h, w, boundary);
            let start = wave(h, w, 0.7).mapv(|v| 0.5 + 0.6 * v);
            let mut state = State::new(&start, boundary, alpha);
            let (gx0, gy0) = gradient(&start, boundary);
            let mut z = [gx0, gy0, row_major(&start).into_owned()];
            let mut u = [vec![0.0f32; h * w], vec![0.0; h * w], vec![0.0; h * w]];
            let (mut z_before, mut primal_sq) = (z.clone(), 0.0f64);
            let mut v = vec![0.0f32; h * w];
            let mut fused = Residuals::default();
            for (pass, a) in [0.31f32, 0.17, 0.23, 0.41].into_iter().enumerate() {
                let x = wave(h, w, a).mapv(|v| 0.5 + 0.7 * v);
                let (gx, gy) = gradient(&x, boundary);
                let g = [gx, gy, row_major(&x).into_owned()];
                z_before = z.clone();
                primal_sq = 0.0;
                for i in 0..h * w {
                    let relaxed: Vec<f32> = (0..3)
                        .map(|k| alpha * g[k][i] + (1.0 - alpha) * z[k][i])
                        .collect();
                    let s: Vec<f32> = (0..3).map(|k| relaxed[k] + u[k][i]).collect();
                    let (sx, sy) = if isotropic {
                        let m = (s[0] * s[0] + s[1] * s[1]).sqrt();
                        let k = if m > 0.0 { (1.0 - t / m).max(0.0) } else { 0.0 };
                        (k * s[0], k * s[1])
                    } else {
                        let soft = |v: f32| v.signum() * (v.abs() - t).max(0.0);
                        (soft(s[0]), soft(s[1]))
                    };
                    let new = [sx, sy, s[2].clamp(0.0, 1.0)];
                    for k in 0..3 {
                        u[k][i] += relaxed[k] - new[k];
                        z[k][i] = new[k];
                        primal_sq += f64::from((g[k][i] - new[k]).powi(2));
                    }
                }
                let x = row_major(&x);
                let tv = if isotropic {
                    TvKind::Isotropic
                } else {
                    TvKind::Anisotropic
                };
                let frame = Frame::Space { x: &x, v: &mut v };
                fused = state.pass(tv, kind_of(pass), frame, shape, t);
            }
            let (u1x, u1y) = state.tv_duals();
            let u2: Vec<f32> = state
                .w2
                .iter()
                .zip(&state.z2)
                .map(|(w, z)| w - (1.0 - alpha) * z)
                .collect();
            let ours = [[&state.z1x, &state.z1y, &state.z2], [&u1x, &u1y, &u2]];
            let textbook = [[&z[0], &z[1], &z[2]], [&u[0], &u[1], &u[2]]];
            for (field, (a, b)) in ["z", "u"].iter().zip(ours.iter().zip(&textbook)) {
                for k in 0..3 {
                    let worst = a[k]
                        .iter()
                        .zip(b[k].iter())
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    assert!(
                        worst < 1e-5,
                        "{boundary:?} isotropic {isotropic}: {field}[{k}] off by {worst}"
                    );
                }
            }
            let changes: Vec<Vec<f32>> = (0..3)
                .map(|k| z[k].iter().zip(&z_before[k]).map(|(a, b)| a - b).collect())
                .collect();
            let mut dual_sq = 0.0f64;
            for r in 0..h {
                let mut row = vec![0.0f32; w];
                adjoint_row(&mut row, shape, r, (&changes[0], &changes[1], &changes[2]));
                dual_sq += row.iter().map(|d| f64::from(*d).powi(2)).sum::<f64>();
            }
            assert!(
                (fused.primal_sq - primal_sq).abs() < 1e-4 * primal_sq,
                "primal residual {} against {primal_sq}",
                fused.primal_sq
            );
            assert!(
                dual_sq > 0.0 && (fused.dual_sq - dual_sq).abs() < 1e-4 * dual_sq,
                "{boundary:?} isotropic {isotropic}: dual residual {} against {dual_sq}",
                fused.dual_sq
            );
        }
    }
}

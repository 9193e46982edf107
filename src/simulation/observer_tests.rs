//! The simulated observer (`retina`, `observer`, `subject`) on forward-blurred textures
//! (the retinal images the ChromaBlur solvers aim at), and against published findings on
//! accommodation with the eye's LCA neutralised, doubled, reversed and in monochromatic
//! light (Kruger et al. 1993, 1997; Aggarwala et al. 1995).

use std::f64::consts::TAU;
use std::sync::Arc;

use super::observer::Observer;
use super::retina::{RetinalImage, null_of};
use super::subject::{Sight, SimSubject};
use crate::hardware::rig::subject::{CueWeights, DEFAULT_CUE_WEIGHTS, SubjectParams};
use crate::hardware::sim::autorefractor::Appearance;
use crate::optics::lca::lca_d;
use crate::optics::pillbox::pillbox;
use crate::render::conv::{Boundary, convolve_direct};
use crate::render::pixels::pixelate;
use crate::render::plane::{Filter, Plane};
use crate::render::scene::noise_texture;

/// The simulated rig's subject (`hardware/sim-rig.toml`) without blinks, saccades and
/// hippus, with microfluctuations of `microfluctuation_rms_d` (the blur cue's probe).
pub(crate) fn params(microfluctuation_rms_d: f64) -> SubjectParams {
    SubjectParams {
        refraction_d: -0.25,
        cylinder_d: 0.0,
        axis_deg: 0.0,
        tonic_d: 0.75,
        gain: 0.8,
        latency_s: (0.3, 0.4),
        tau_s: (0.2, 0.35),
        contrast_threshold: 0.005,
        microfluctuation_rms_d,
        microfluctuation_per_d: 0.0,
        pupil_mm: 5.5,
        pupil_mm_per_d: -0.4,
        hippus_mm: 0.0,
        blinks_per_min: 0.0,
        blink_s: (0.15, 0.4),
        saccades_per_min: 0.0,
        blank_tau_s: 5.0,
        break_rest_s: 10.0,
        depth_sensitivity: crate::hardware::rig::subject::DEFAULT_DEPTH_SENSITIVITY,
        choice_s: 0.8,
        cues: DEFAULT_CUE_WEIGHTS,
        central_field_e2_deg: None,
    }
}

const PITCH_ARCMIN: f64 = 1.1;
const PRIMARY_NM: [f64; 3] = [620.0, 530.0, 455.0];
const LUMINANCE: [f64; 3] = DEFAULT_CUE_WEIGHTS.luminance;
const SIZE: usize = 192;

fn texture(rms: f64) -> Plane {
    noise_texture(SIZE, SIZE, 2017, 1.0, 0.5, rms)
}

/// The texture as the retina would get a surface `delta_d` nearer than the screen with
/// the reference primary (G) focused on the screen: each primary blurred by its own
/// defocus (`chromatic`) or all by `delta_d` (defocus only); `sign = -1` reverses the
/// LCA. What the ChromaBlur solvers aim the displayed image at.
fn rendered(delta_d: f64, chromatic: bool, sign: f64, block: usize) -> RetinalImage {
    let sharp = texture(0.2);
    let planes: Vec<Plane> = PRIMARY_NM
        .iter()
        .map(|nm| {
            let lca = sign * (lca_d(*nm).unwrap() - lca_d(PRIMARY_NM[1]).unwrap());
            let defocus = if chromatic { delta_d + lca } else { delta_d };
            let kernel = pillbox(6.0, defocus, PITCH_ARCMIN).unwrap();
            let filter = Filter::new(kernel.into_weights()).unwrap();
            pixelate(&convolve_direct(&sharp, &filter, Boundary::Circular), block)
        })
        .collect();
    RetinalImage::new(
        [&planes[0], &planes[1], &planes[2]],
        PITCH_ARCMIN,
        PRIMARY_NM,
        None,
    )
    .unwrap()
}

fn sharp() -> RetinalImage {
    let t = texture(0.2);
    RetinalImage::new([&t, &t, &t], PITCH_ARCMIN, PRIMARY_NM, None).unwrap()
}

/// The texture in the green primary alone (red and blue black): monochromatic light.
fn monochromatic() -> RetinalImage {
    let (t, black) = (texture(0.2), Plane::zeros((SIZE, SIZE)));
    RetinalImage::new([&black, &t, &black], PITCH_ARCMIN, PRIMARY_NM, None).unwrap()
}

fn s_null_d(image: &RetinalImage) -> f64 {
    null_of(3.0, |e| image.signal(e, 5.5, LUMINANCE).s_vs_lm.signal).expect("a null within ±3 D")
}

fn observer(weights: CueWeights, probe_d: f64, threshold: f64) -> Observer {
    Observer::new(PRIMARY_NM, weights, probe_d, threshold)
}

/// The wavelength whose LCA (relative to 580 nm) is `-focus_error_d`: the one in focus when
/// the eye settles at that focus error.
fn wavelength_in_focus_nm(focus_error_d: f64) -> f64 {
    let lca_580 = lca_d(580.0).unwrap();
    (4000..7000)
        .map(|i| i as f64 / 10.0)
        .min_by(|a, b| {
            let off = |nm: f64| (lca_d(nm).unwrap() - lca_580 + focus_error_d).abs();
            off(*a).total_cmp(&off(*b))
        })
        .unwrap()
}

#[test]
fn a_uniform_field_has_no_contrast_no_signal_and_holds_nothing() {
    let flat = texture(0.0);
    let image = RetinalImage::new([&flat, &flat, &flat], PITCH_ARCMIN, PRIMARY_NM, None).unwrap();
    let mut eye = observer(DEFAULT_CUE_WEIGHTS, 0.1, 0.005);
    for e in [-1.0, 0.0, 0.5, 2.0] {
        let s = image.signal(e, 5.5, LUMINANCE);
        assert!(s.contrast < 1e-6, "{e}: {s:?}");
        assert_eq!((s.s_vs_lm.signal, s.l_vs_m.signal), (0.0, 0.0), "{e}");
        let reading = eye.read(&image, e, 5.5);
        assert!(reading.confidence < 1e-3, "{e}: {reading:?}");
    }
}

#[test]
fn white_light_is_focused_at_its_luminance_peak_near_the_green_primary() {
    // The stimuli are rendered for the green primary (530 nm) in focus. An eye that
    // weighs the primaries by luminance (G 72 %) focuses a sharp white scene within 10 nm
    // of it; the S-against-(L+M) null alone lies between blue and green focus (about
    // 495 nm), where an eye nulling that one signal would focus.
    let mut eye = observer(DEFAULT_CUE_WEIGHTS, 0.1, 0.005);
    for pupil_mm in [3.0, 5.5, 7.0] {
        let nm = wavelength_in_focus_nm(eye.white_light_focus_d(pupil_mm));
        assert!((520.0..=540.0).contains(&nm), "{pupil_mm} mm: {nm} nm");
    }
    let null = s_null_d(&sharp());
    assert!((0.3..0.7).contains(&null), "S null at {null:+.3} D");
    let nm = wavelength_in_focus_nm(null);
    assert!((485.0..=505.0).contains(&nm), "S null at {nm} nm");
}

#[test]
fn each_cue_alone_reads_the_error_of_a_sharp_texture() {
    let image = sharp();
    let alone = |blur, s_vs_lm, l_vs_m| CueWeights {
        blur,
        s_vs_lm,
        l_vs_m,
        ..DEFAULT_CUE_WEIGHTS
    };
    for (name, weights) in [
        ("blur", alone(1.0, 0.0, 0.0)),
        ("S vs L+M", alone(0.0, 1.0, 0.0)),
        ("L vs M", alone(0.0, 0.0, 1.0)),
    ] {
        // A threshold far below the texture's contrast: every cue fully reliable off
        // focus, so the reading is the cue's own estimate.
        let mut eye = observer(weights, 0.1, 1e-7);
        for pupil_mm in [4.0, 5.5, 7.0] {
            let focus = eye.white_light_focus_d(pupil_mm);
            for error in [-0.2, -0.1, 0.1, 0.2] {
                let read = eye.read(&image, focus + error, pupil_mm).error_d;
                assert!(
                    (read - error).abs() < 0.25 * error.abs() + 0.05,
                    "{name}, {pupil_mm} mm, {error:+}: {read:+.3}"
                );
            }
            // Farther off the signals flatten (L against M first: red and green focus
            // only 0.44 D apart): the sign and part of the way.
            for error in [-1.5f64, -0.8, -0.4, 0.4, 0.8, 1.5] {
                let read = eye.read(&image, focus + error, pupil_mm).error_d;
                assert!(read * error.signum() > 0.05, "{name}, {error}: {read}");
            }
        }
    }
}

#[test]
fn blur_the_same_in_every_primary_moves_no_cue() {
    // Defocus Only: the chromatic null stays where a sharp image has it, and the blur cue
    // peaks where the screen is focused (accommodating cannot sharpen a blurred image).
    let (sharp_null, mut eye) = (
        s_null_d(&sharp()),
        observer(DEFAULT_CUE_WEIGHTS, 0.1, 0.005),
    );
    let sharp_focus = eye.white_light_focus_d(5.5);
    for delta in [-1.0, 1.0] {
        let image = rendered(delta, false, 1.0, 1);
        let null = s_null_d(&image);
        assert!(
            (null - sharp_null).abs() < 0.1,
            "{delta}: {null} vs {sharp_null}"
        );
        let peak = null_of(2.0, |e| {
            image.signal(e - 0.05, 5.5, LUMINANCE).contrast
                - image.signal(e + 0.05, 5.5, LUMINANCE).contrast
        })
        .unwrap();
        assert!(
            (peak - sharp_focus).abs() < 0.15,
            "{delta}: peak {peak} vs {sharp_focus}"
        );
    }
}

#[test]
fn chromatic_blur_moves_the_null_with_its_sign_reversed_lca_against_it() {
    let sharp_null = s_null_d(&sharp());
    // An eye nulling the signal accommodates by the shift of the null (focus error
    // is demand − accommodation: a lower null means more accommodation).
    let response = |image: &RetinalImage| sharp_null - s_null_d(image);
    let near = response(&rendered(1.0, true, 1.0, 1));
    let far = response(&rendered(-1.0, true, 1.0, 1));
    assert!(near > 0.5, "+1 D: {near:+.3}");
    assert!(far < -0.5, "−1 D: {far:+.3}");
    let reversed = response(&rendered(1.0, true, -1.0, 1));
    assert!(reversed < -0.3, "reversed +1 D: {reversed:+.3}");
    // Coarse simulated pixels (16 × 1.1 arcmin) carry less of it.
    let coarse = response(&rendered(1.0, true, 1.0, 16));
    assert!(
        coarse < 0.6 * near && coarse > -0.1,
        "coarse {coarse:+.3} vs {near:+.3}"
    );
}

fn sight(screen_demand_d: f64, image: &Arc<RetinalImage>) -> Sight {
    Sight::Image {
        screen_demand_d,
        image: image.clone(),
    }
}

/// 3 s on the screen at 1.5 D showing `before`, then 3 s of `after` at `after_d`
/// (accommodation at 30 frames/s).
fn step(
    params: &SubjectParams,
    before: &Arc<RetinalImage>,
    after: &Arc<RetinalImage>,
    after_d: f64,
) -> Vec<f64> {
    let mut s = SimSubject::new(params.clone(), Appearance::nominal(1), 7);
    s.see(0.0, &sight(1.5, before));
    let mut a: Vec<f64> = (0..90)
        .map(|i| s.frame_at(i as f64 / 30.0, 30.0).accommodation_d)
        .collect();
    s.see(3.0, &sight(after_d, after));
    a.extend((90..180).map(|i| s.frame_at(i as f64 / 30.0, 30.0).accommodation_d));
    a
}

#[test]
fn a_real_change_steps_with_latency_and_time_constant() {
    let image = Arc::new(sharp());
    let p = params(0.1);
    let still = step(&p, &image, &image, 1.5);
    let moved = step(&p, &image, &image, 2.5);
    // The same subject and seed: the difference is the response alone.
    let change: Vec<f64> = moved.iter().zip(&still).map(|(m, s)| m - s).collect();
    assert!(
        change[..99].iter().all(|c| c.abs() < 0.01),
        "moved within the latency"
    );
    let end = change[179];
    assert!((0.5..0.95).contains(&end), "{end}");
    let half = change[90..].iter().position(|c| *c > end / 2.0).unwrap();
    assert!(half as f64 / 30.0 < 1.0, "half-way after {half} frames");
}

#[test]
fn only_the_retinal_image_drives_the_eye() {
    let p = params(0.1);
    let fixation = Arc::new(sharp());
    let baseline = step(&p, &fixation, &fixation, 1.5);
    let change = |a: &[f64]| a[179] - baseline[179];
    let conventional = change(&step(
        &p,
        &fixation,
        &Arc::new(rendered(1.0, false, 1.0, 1)),
        1.5,
    ));
    let chroma = change(&step(
        &p,
        &fixation,
        &Arc::new(rendered(1.0, true, 1.0, 1)),
        1.5,
    ));
    let reverse = change(&step(
        &p,
        &fixation,
        &Arc::new(rendered(1.0, true, -1.0, 1)),
        1.5,
    ));
    eprintln!("defocus only {conventional:+.3}, chromablur {chroma:+.3}, reverse {reverse:+.3}");
    // Defocus Only moves the cues too (the blurred image's colour ratios are not a sharp
    // one's), but much less than ChromaBlur.
    assert!(
        conventional.abs() < 0.4 * chroma,
        "defocus only {conventional:+.3}"
    );
    assert!(chroma > 0.3, "chromablur {chroma:+.3}");
    assert!(reverse < -0.1, "reverse {reverse:+.3}");
    // A uniform field: a real change of the lens does nothing, the eye drifts to tonic
    // (without microfluctuations, so the drift is the whole trace).
    let flat = Arc::new({
        let t = texture(0.0);
        RetinalImage::new([&t, &t, &t], PITCH_ARCMIN, PRIMARY_NM, None).unwrap()
    });
    let p = params(0.0);
    let still = step(&p, &flat, &flat, 1.5);
    let moved = step(&p, &flat, &flat, 2.5);
    assert!((still[179] - moved[179]).abs() < 1e-9);
    assert!((still[179] - 0.75).abs() < (still[0] - 0.75).abs() + 1e-9);
}

/// The gain at 0.2 Hz of accommodation to a stimulus of `amplitude_d` that `sight_at`
/// shows at each phase value sin(2π·0.2·t) (response amplitude over `amplitude_d`, from
/// the last 30 s of 40), mean over six runs (six trials, as Kruger et al.'s).
fn sinusoid_gain(p: &SubjectParams, amplitude_d: f64, sight_at: impl Fn(f64) -> Sight) -> f64 {
    let (fps, hz, seconds) = (30.0, 0.2, 40.0);
    let runs = 6;
    let mut total = 0.0;
    for seed in 0..runs {
        let mut s = SimSubject::new(p.clone(), Appearance::nominal(1), 100 + seed);
        let frames = (seconds * fps) as usize;
        let (mut re, mut im, mut n) = (0.0, 0.0, 0.0);
        for i in 0..frames {
            let t = i as f64 / fps;
            s.see(t, &sight_at((TAU * hz * t).sin()));
            let a = s.frame_at(t, fps).accommodation_d;
            if t >= seconds - 30.0 {
                re += a * (TAU * hz * t).sin();
                im += a * (TAU * hz * t).cos();
                n += 1.0;
            }
        }
        total += 2.0 * (re * re + im * im).sqrt() / n / amplitude_d;
    }
    total / runs as f64
}

/// Kruger et al.'s closed-loop stimulus (1993): a sharp target moving sinusoidally between
/// 1.5 and 2.5 D at 0.2 Hz.
fn kruger_gain(p: &SubjectParams, image: &Arc<RetinalImage>) -> f64 {
    sinusoid_gain(p, 0.5, |phase| sight(2.0 + 0.5 * phase, image))
}

/// The subject of `params(0.1)` with the middle of its latency and time-constant ranges
/// (a moving target asks for a change every frame).
fn tracking_params() -> SubjectParams {
    SubjectParams {
        latency_s: (0.35, 0.35),
        tau_s: (0.275, 0.275),
        ..params(0.1)
    }
}

#[test]
fn blur_swung_in_the_image_alone_barely_drives_the_eye() {
    // Del Águila-Carrasco et al. 2017 (IOVS 58:1758, 9 subjects): defocus blur swung ±1 D at
    // 0.2 Hz in the target, the retina's own focus unchanged, drove a gain of 0.07 ± 0.03,
    // the same swing in real defocus 0.50 ± 0.28. Here: the screen fixed at 2 D showing the
    // texture blurred alike in every primary by |swing| (nearest of 0, 0.25 … 1 D).
    let p = tracking_params();
    let levels: Vec<Arc<RetinalImage>> = (0..5)
        .map(|i| Arc::new(rendered(0.25 * i as f64, false, 1.0, 1)))
        .collect();
    let blur_only = sinusoid_gain(&p, 1.0, |phase| {
        sight(2.0, &levels[(phase.abs() * 4.0).round() as usize])
    });
    let real = sinusoid_gain(&p, 1.0, |phase| sight(2.0 + phase, &levels[0]));
    eprintln!("0.2 Hz gain: blur in the image {blur_only:.3}, real defocus {real:.3}");
    assert!(
        blur_only < 0.15 && blur_only < 0.25 * real,
        "{blur_only} vs {real}"
    );
}

#[test]
fn accommodation_without_its_lca_is_reduced_not_abolished_and_reversed_lca_disrupts_it() {
    // Kruger et al. 1993 (Vision Res. 33:1397, 25 subjects, closed loop): gain "decreases
    // substantially" with the LCA neutralised or in monochromatic light, and reversing it
    // "severely disrupts" accommodation; Kruger et al. 1997 (open loop, 12 subjects) give
    // mean gains 0.85 normal, 0.94 doubled, 0.54 neutralised, 0.43 monochromatic and
    // 0.30 reversed; Aggarwala et al. 1995: achromatised white ≈ monochromatic.
    let p = tracking_params();
    let white = sharp();
    let gain = |image: RetinalImage| kruger_gain(&p, &Arc::new(image));
    let normal = gain(white.clone());
    let doubled = gain(white.clone().with_lca_scale(2.0));
    let neutralised = gain(white.clone().with_lca_scale(0.0));
    let reversed = gain(white.with_lca_scale(-1.0));
    let mono = gain(monochromatic());
    eprintln!(
        "0.2 Hz gain: normal {normal:.3}, doubled {doubled:.3}, neutralised {neutralised:.3}, \
         monochromatic {mono:.3}, reversed {reversed:.3}"
    );
    // Doubled LCA is not asserted: Kruger et al. 1997 found it as good as normal (0.94);
    // this eye, reading the doubled signals as a normal eye's, settles about 0.25 D
    // farther and its chromatic readings saturate within half the error, so it follows
    // worse (docs/reproducing-the-paper.md lists it as a disagreement).
    for (name, g) in [("neutralised", neutralised), ("monochromatic", mono)] {
        assert!(
            g < 0.8 * normal && g > 0.2 * normal,
            "{name} {g} vs normal {normal}"
        );
    }
    assert!(
        (neutralised - mono).abs() < 0.25 * normal,
        "{neutralised} vs {mono}"
    );
    assert!(
        reversed < 0.5 * neutralised,
        "reversed {reversed} vs neutralised {neutralised}"
    );
    let _ = doubled;

    // Without the blur cue (its share given to the chromatic cues) an eye in monochromatic
    // light cannot follow at all: the blur cue is what moves it.
    let without_blur = SubjectParams {
        cues: CueWeights {
            blur: 0.0,
            s_vs_lm: 0.6,
            l_vs_m: 0.4,
            ..DEFAULT_CUE_WEIGHTS
        },
        ..p.clone()
    };
    let mono_without_blur = kruger_gain(&without_blur, &Arc::new(monochromatic()));
    eprintln!("monochromatic without the blur cue {mono_without_blur:.3}");
    assert!(
        mono_without_blur < 0.25 * mono,
        "{mono_without_blur} vs {mono}"
    );
}

#[test]
fn the_central_field_weighting_counts_the_fixated_centre_more_and_keeps_a_uniform_textures_contrast()
 {
    // 192 px at 1.1 arcmin: ±1.76° around the fixated centre; E2 0.75° (Horton & Hoyt).
    const E2_DEG: f64 = 0.75;
    let t = texture(0.2);
    let grey = Plane::from_elem((SIZE, SIZE), t.mean().unwrap());
    let c = (SIZE as f64 - 1.0) / 2.0;
    let deg_at = |r: usize, k: usize| (r as f64 - c).hypot(k as f64 - c) * PITCH_ARCMIN / 60.0;
    let only = |inside: &dyn Fn(f64) -> bool| {
        Plane::from_shape_fn((SIZE, SIZE), |(r, k)| {
            if inside(deg_at(r, k)) {
                t[[r, k]]
            } else {
                grey[[r, k]]
            }
        })
    };
    let contrast = |plane: &Plane, e2: Option<f64>| {
        RetinalImage::new([plane, plane, plane], PITCH_ARCMIN, PRIMARY_NM, e2)
            .unwrap()
            .signal(0.0, 5.5, LUMINANCE)
            .contrast
    };
    let ratio = |plane: &Plane| contrast(plane, Some(E2_DEG)) / contrast(plane, None);
    let uniform = ratio(&t);
    assert!(
        (0.8..1.25).contains(&uniform),
        "a texture everywhere: {uniform}"
    );
    let centre = ratio(&only(&|deg| deg < 0.5));
    let periphery = ratio(&only(&|deg| deg > 1.0));
    assert!(centre > 1.5, "texture within 0.5° of fixation: {centre}");
    assert!(periphery < 0.7, "texture beyond 1°: {periphery}");
}

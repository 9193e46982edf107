//! Stimulus sets of 3-D scenes end to end: an RGB-D scene (image and depth map) built by
//! the three methods, blur where it is out of focus, bad depth refused, and target retinal
//! images from another renderer solved as the plane's.

use std::path::Path;

use accom::base::npy::{NpyArray, write_npy};
use accom::stimuli::Manifest;

mod common;
use common::ok;
use common::small_lab::{accom, small_rig};

/// A small lab with [`rgbd_inputs`] of `depth` in its stimuli folder.
fn rgbd_lab(depth: impl Fn(usize) -> f64) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    small_rig(dir.path());
    std::fs::create_dir_all(dir.path().join("stimuli")).unwrap();
    rgbd_inputs(dir.path(), depth);
    dir
}

/// A 96×64 noise image as a 16-bit linear PNG and a depth map as .npy.
fn rgbd_inputs(dir: &Path, depth: impl Fn(usize) -> f64) {
    let texture = accom::render::scene::noise_texture(64, 96, 5, 1.0, 0.5, 0.2);
    let mut png = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::new(96, 64);
    for (i, px) in png.pixels_mut().enumerate() {
        let v = (texture[[i / 96, i % 96]].clamp(0.0, 1.0) * 65535.0).round() as u16;
        *px = image::Rgb([v, v, v]);
    }
    png.save(dir.join("stimuli/scene.png")).unwrap();
    write_npy(
        &dir.join("stimuli/depth.npy"),
        &NpyArray {
            values: ndarray::Array2::from_shape_fn((64, 96), |(_, c)| depth(c)),
            one_dimensional: false,
        },
    )
    .unwrap();
}

const RGBD_SPEC: &str = r#"name = "scene"
rig = "../hardware/rig.toml"
pupil_mm = 4.0

[scene]
kind = "rgbd"
image = "scene.png"
depth = "depth.npy"

[solver]
method = "tikhonov"

[[group]]
name = "depth"
methods = ["conventional", "chromablur", "reverse"]
focus_d = [1.0]
contrasts = [1.0, 0.25]
fixation = true
"#;

/// The same image as a plane scene 1 D in front of the screen (the flat RGB-D scene's
/// focus at 1 D): the spec the RGB-D images are compared with.
fn plane_spec() -> String {
    RGBD_SPEC
        .replace("name = \"scene\"", "name = \"plane\"")
        .replace("kind = \"rgbd\"", "kind = \"image\"")
        .replace("depth = \"depth.npy\"\n", "")
        .replace(
            "focus_d = [1.0]\ncontrasts = [1.0, 0.25]",
            "deltas_d = [1.0]",
        )
}

fn pixels(path: &Path) -> Vec<u16> {
    image::open(path).unwrap().to_rgb16().into_raw()
}

#[test]
fn an_rgbd_scene_builds_the_three_methods_and_a_flat_one_equals_the_plane() {
    // Flat at 2 D with the eye focused at 1 D: a plane 1 D nearer than the screen.
    let dir = rgbd_lab(|_| 2.0);
    let d = dir.path();
    std::fs::write(d.join("stimuli/scene.toml"), RGBD_SPEC).unwrap();
    let stdout = ok(&accom(&["stimuli", "build", "stimuli/scene.toml"], d));
    assert!(stdout.contains("built 8 images"), "{stdout}");
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(d.join("stimuli/scene/manifest.json")).unwrap(),
    )
    .unwrap();
    let ids: Vec<&str> = manifest.images.keys().map(String::as_str).collect();
    assert_eq!(
        ids,
        [
            "chromablur_at1.00D",
            "chromablur_at1.00D_c0.25",
            "conventional_at1.00D",
            "conventional_at1.00D_c0.25",
            "fixation_at1.00D",
            "fixation_at1.00D_c0.25",
            "reverse_at1.00D",
            "reverse_at1.00D_c0.25"
        ]
    );
    assert_eq!(manifest.images["chromablur_at1.00D"].focus_d, Some(1.0));
    assert_eq!(manifest.images["reverse_at1.00D_c0.25"].contrast, 0.25);
    // The same image as a plane 1 D in front of the screen gives the same stimuli.
    std::fs::write(d.join("stimuli/plane.toml"), plane_spec()).unwrap();
    ok(&accom(&["stimuli", "build", "stimuli/plane.toml"], d));
    for (depth_id, plane_id) in [
        ("conventional_at1.00D", "conventional_+1.0D"),
        ("chromablur_at1.00D", "chromablur_+1.0D"),
        ("reverse_at1.00D", "reverse_+1.0D"),
        ("fixation_at1.00D", "fixation"),
    ] {
        let a = pixels(&d.join(format!("stimuli/scene/{depth_id}.png")));
        let b = pixels(&d.join(format!("stimuli/plane/{plane_id}.png")));
        let worst = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
        // Identical up to float rounding in the layered sum (16-bit codes).
        assert!(worst <= 2, "{depth_id} vs {plane_id}: {worst} codes");
    }
    // The low-contrast version: a quarter of the contrast about the same mean.
    let sd = |v: &[u16]| {
        let m = v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64;
        (v.iter().map(|&x| (f64::from(x) - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    let full = pixels(&d.join("stimuli/scene/fixation_at1.00D.png"));
    let low = pixels(&d.join("stimuli/scene/fixation_at1.00D_c0.25.png"));
    let ratio = sd(&low) / sd(&full);
    assert!((0.23..0.27).contains(&ratio), "contrast ratio {ratio}");
}

#[test]
fn an_rgbd_scene_blurs_what_is_out_of_focus_and_refuses_bad_depth() {
    // Left half at 2 D (where the eye is focused), right half far at 0.5 D.
    let dir = rgbd_lab(|c| if c < 48 { 2.0 } else { 0.5 });
    let d = dir.path();
    let spec = RGBD_SPEC
        .replace("focus_d = [1.0]", "focus_d = [2.0]")
        .replace("contrasts = [1.0, 0.25]", "contrasts = [1.0]")
        .replace(
            "methods = [\"conventional\", \"chromablur\", \"reverse\"]",
            "methods = [\"conventional\"]",
        );
    std::fs::write(d.join("stimuli/scene.toml"), &spec).unwrap();
    ok(&accom(&["stimuli", "build", "stimuli/scene.toml"], d));
    let sharp = pixels(&d.join("stimuli/scene/fixation_at2.00D.png"));
    let shown = pixels(&d.join("stimuli/scene/conventional_at2.00D.png"));
    // Local contrast: mean absolute difference between horizontal neighbours.
    let detail = |v: &[u16], cols: std::ops::Range<usize>| {
        let (mut s, mut n) = (0.0, 0.0);
        for r in 0..64 {
            for c in cols.clone() {
                let i = (r * 96 + c) * 3;
                s += f64::from(v[i].abs_diff(v[i + 3]));
                n += 1.0;
            }
        }
        s / n
    };
    let (near_sharp, near_shown) = (detail(&sharp, 4..36), detail(&shown, 4..36));
    let (far_sharp, far_shown) = (detail(&sharp, 60..92), detail(&shown, 60..92));
    assert!(
        (near_shown / near_sharp - 1.0).abs() < 0.15,
        "{near_shown} vs {near_sharp}"
    );
    assert!(far_shown < 0.5 * far_sharp, "{far_shown} vs {far_sharp}");
    // A plane scene's deltas are refused for a scene with depth, and a NaN depth is named.
    std::fs::write(
        d.join("stimuli/scene.toml"),
        spec.replace("focus_d = [2.0]", "deltas_d = [1.0]"),
    )
    .unwrap();
    let out = accom(&["stimuli", "build", "stimuli/scene.toml"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("group.deltas_d") && stderr.contains("focus_d"),
        "{stderr}"
    );
    rgbd_inputs(d, |c| if c == 7 { f64::NAN } else { 1.0 });
    std::fs::write(d.join("stimuli/scene.toml"), &spec).unwrap();
    let out = accom(&["stimuli", "build", "stimuli/scene.toml"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("depth.npy") && stderr.contains("column 7"),
        "{stderr}"
    );
}

#[test]
fn target_retinal_images_from_another_renderer_give_the_same_stimulus_as_the_plane() {
    use accom::render::conv::Convolver;
    use accom::stimuli::StimulusSpec;
    let dir = rgbd_lab(|_| 2.0);
    let d = dir.path();
    std::fs::create_dir_all(d.join("stimuli/renders")).unwrap();
    let plane_spec = plane_spec();
    std::fs::write(d.join("stimuli/plane.toml"), &plane_spec).unwrap();
    ok(&accom(&["stimuli", "build", "stimuli/plane.toml"], d));
    // "Another renderer": the natural retinal image of the plane 1 D in front, per primary
    // at the rig's wavelengths, saved as float .npy.
    let spec = StimulusSpec::load(&d.join("stimuli/plane.toml")).unwrap();
    let viewing = spec.viewing();
    let scene = accom::render::scene::load_png(&d.join("stimuli/scene.png")).unwrap();
    let mut lines = vec![format!(
        "wavelengths_nm = [{:.3}, {:.3}, {:.3}]\n\n[[target]]\nmethod = \"chromablur\"\nfocus_d = 1.0",
        spec.display.primaries[0].mean_nm(),
        spec.display.primaries[1].mean_nm(),
        spec.display.primaries[2].mean_nm()
    )];
    for (p, name) in ["R", "G", "B"].iter().enumerate() {
        let kernel = viewing.kernel(p, 1.0, 1.0, viewing.pitch_arcmin).unwrap();
        let natural = Convolver::new(64, 96, &kernel, spec.boundary).apply(&scene.planes[p]);
        write_npy(
            &d.join(format!("stimuli/renders/{name}.npy")),
            &NpyArray {
                values: natural.mapv(f64::from),
                one_dimensional: false,
            },
        )
        .unwrap();
        lines.push(format!("{name} = \"{name}.npy\""));
    }
    std::fs::write(
        d.join("stimuli/renders/targets.toml"),
        lines.join("\n") + "\n",
    )
    .unwrap();
    std::fs::write(
        d.join("stimuli/retinal.toml"),
        "name = \"retinal\"\nrig = \"../hardware/rig.toml\"\npupil_mm = 4.0\n\n[scene]\nkind = \"retinal\"\n\
         targets = \"renders/targets.toml\"\n\n[solver]\nmethod = \"tikhonov\"\n",
    )
    .unwrap();
    let stdout = ok(&accom(&["stimuli", "build", "stimuli/retinal.toml"], d));
    assert!(stdout.contains("built 1 images"), "{stdout}");
    let a = pixels(&d.join("stimuli/retinal/chromablur_at1.00D.png"));
    let b = pixels(&d.join("stimuli/plane/chromablur_+1.0D.png"));
    let worst = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
    assert!(worst <= 2, "{worst} codes");
    // Renders at other wavelengths than the rig's primaries are refused.
    let targets = std::fs::read_to_string(d.join("stimuli/renders/targets.toml")).unwrap();
    let bad = format!(
        "wavelengths_nm = [700.0, {:.3}, {:.3}]",
        spec.display.primaries[1].mean_nm(),
        spec.display.primaries[2].mean_nm()
    );
    let first_line_end = targets.find('\n').unwrap();
    std::fs::write(
        d.join("stimuli/renders/targets.toml"),
        format!("{bad}{}", &targets[first_line_end..]),
    )
    .unwrap();
    let out = accom(&["stimuli", "build", "stimuli/retinal.toml"], d);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("wavelengths_nm") && stderr.contains("700 nm"),
        "{stderr}"
    );
}

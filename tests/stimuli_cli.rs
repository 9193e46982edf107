//! `accom psf`, `solve`, `render`, `stimuli build` and `stimuli report` end to end, on a
//! small display so the tests stay quick.

use std::path::Path;
use std::process::Output;

use accom::base::npy::{
    NpyArray, NpyPlanes, NpyShape, read_npy, read_npy_planes, write_npy, write_npy_planes,
};
use accom::stimuli::Manifest;

mod common;
use common::{csv_fields, ok};

fn accom(args: &[&str], dir: &Path) -> Output {
    common::accom_in(dir, args)
}

/// A rig like the study's with a 96×64 display.
fn small_rig(dir: &Path) {
    let study = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/study-rig.toml"),
    )
    .unwrap();
    let small = study
        .replace("width_px = 1920", "width_px = 96")
        .replace("height_px = 1080", "height_px = 64");
    std::fs::create_dir_all(dir.join("hardware")).unwrap();
    std::fs::write(dir.join("hardware/rig.toml"), small).unwrap();
}

/// A temporary lab with the small rig and `spec` as stimuli/small.toml.
fn small_lab(spec: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    small_rig(dir.path());
    std::fs::create_dir_all(dir.path().join("stimuli")).unwrap();
    std::fs::write(dir.path().join("stimuli/small.toml"), spec).unwrap();
    dir
}

const SPEC: &str = r#"
name = "small"
rig = "../hardware/rig.toml"
pupil_mm = 6.0

[scene]
kind = "texture"
seed = 3

[solver]
iterations = 30

[[group]]
name = "accommodation"
methods = ["conventional", "chromablur"]
deltas_d = [-1.0, 1.0]
fixation = true

[[group]]
name = "resolution"
methods = ["chromablur"]
deltas_d = [1.0]
pixel_blocks = [4]
"#;

/// The radius (in pixels) that holds `fraction` of a centred kernel's energy.
fn encircled_radius_px(k: &ndarray::Array2<f64>, fraction: f64) -> f64 {
    let c = (k.nrows() / 2) as f64;
    let mut by_radius: Vec<(f64, f64)> = k
        .indexed_iter()
        .map(|((r, col), v)| {
            (
                ((r as f64 - c).powi(2) + (col as f64 - c).powi(2)).sqrt(),
                *v,
            )
        })
        .collect();
    by_radius.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut energy = 0.0;
    by_radius
        .into_iter()
        .find(|(_, v)| {
            energy += v;
            energy >= fraction
        })
        .map_or(f64::INFINITY, |(r, _)| r)
}

#[test]
fn psf_at_8_mm_and_20_d_is_the_geometric_blur_disk() {
    // 8 mm at 20 D: a 6400² field at 550 nm. Far from focus the wave PSF's energy lies
    // as in the geometric disk of diameter A·d (550 arcmin, 500 pixels of 1.1 arcmin):
    // half within R·√0.5, 95 % within R·√0.95.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let args = [
        "psf",
        "--pupil-mm",
        "8",
        "--defocus-d",
        "20",
        "--wavelength-nm",
        "550",
        "--pitch-arcmin",
        "1.1",
        "--out",
        "k.npy",
    ];
    ok(&accom(&args, d));
    let k = read_npy(&d.join("k.npy")).unwrap().values;
    assert!((k.sum() - 1.0).abs() < 1e-9);
    let radius_px = 8e-3 * 20.0 / (std::f64::consts::PI / 180.0 / 60.0) / 2.0 / 1.1;
    for fraction in [0.5, 0.95] {
        let wave = encircled_radius_px(&k, fraction);
        let geometric = radius_px * fraction.sqrt();
        assert!(
            (wave - geometric).abs() < 0.01 * geometric,
            "{fraction}: wave {wave:.1} px, geometric {geometric:.1} px"
        );
    }
}

#[test]
fn psf_then_solve_prints_the_objective() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    ok(&accom(
        &[
            "psf",
            "--pupil-mm",
            "6",
            "--defocus-d",
            "0.5",
            "--wavelength-nm",
            "455",
            "--pitch-arcmin",
            "1.1",
            "--size",
            "15",
            "--out",
            "k.npy",
        ],
        d,
    ));
    let k = read_npy(&d.join("k.npy")).unwrap();
    assert_eq!(k.values.dim(), (15, 15));
    assert!((k.values.sum() - 1.0).abs() < 1e-9);
    let target = NpyArray {
        values: ndarray::Array2::from_shape_fn((1, 31), |(_, i)| if i < 15 { 0.2 } else { 0.8 }),
        one_dimensional: true,
    };
    write_npy(&d.join("t.npy"), &target).unwrap();
    let solved = accom(
        &[
            "solve",
            "--target",
            "t.npy",
            "--kernel",
            "k.npy",
            "--boundary",
            "replicate",
            "--iters",
            "500",
            "--out",
            "d.npy",
        ],
        d,
    );
    let stdout = ok(&solved);
    // At the defaults a 1-D edge is solved to the certified tolerance, and says so.
    let stderr = String::from_utf8_lossy(&solved.stderr);
    assert!(
        stderr.contains("(converged)") && stderr.contains("certified gap"),
        "{stderr}"
    );
    let objective: f64 = stdout.trim().parse().unwrap();
    assert!(objective.is_finite() && objective >= 0.0);
    let display = read_npy(&d.join("d.npy")).unwrap();
    assert!(display.one_dimensional);
    assert!(display.values.iter().all(|v| (0.0..=1.0).contains(v)));
    // A kernel with an even side is refused with exit code 2.
    write_npy(
        &d.join("even.npy"),
        &NpyArray {
            values: ndarray::Array2::from_elem((2, 2), 0.25),
            one_dimensional: false,
        },
    )
    .unwrap();
    let out = accom(
        &[
            "solve", "--target", "t.npy", "--kernel", "even.npy", "--out", "x.npy",
        ],
        d,
    );
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn stimuli_build_is_complete_and_incremental() {
    let dir = small_lab(SPEC);
    let d = dir.path();
    let stdout = ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    assert!(stdout.contains("built 6 images"), "{stdout}");
    let manifest_path = d.join("stimuli/small/manifest.json");
    let manifest: Manifest =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    let ids: Vec<&str> = manifest.images.keys().map(String::as_str).collect();
    assert_eq!(
        ids,
        [
            "chromablur_+1.0D",
            "chromablur_+1.0D_px4",
            "chromablur_-1.0D",
            "conventional_+1.0D",
            "conventional_-1.0D",
            "fixation"
        ]
    );
    for image in manifest.images.values() {
        let png = image::open(d.join("stimuli/small").join(&image.file)).unwrap();
        assert_eq!(png.color(), image::ColorType::Rgb16);
        assert_eq!((png.width(), png.height()), (96, 64));
        assert_eq!(image.primaries.len(), 3);
    }
    // Every primary of every image names the eye kernels behind it, each chosen within
    // the default budget (a quarter of a grey level) or the full model.
    for image in manifest.images.values() {
        for stats in &image.primaries {
            assert!(!stats.kernels.is_empty(), "{} {}", image.id, stats.primary);
            for k in &stats.kernels {
                assert!(k.error_grey <= 0.25 || k.exact, "{} {k:?}", image.id);
                assert!(k.wavelength_samples < 49 || k.exact, "{k:?}");
            }
        }
    }
    // ChromaBlur's retinal image is closer to the natural one than Conventional's.
    let chroma = &manifest.images["chromablur_+1.0D"].primaries;
    let conv = &manifest.images["conventional_+1.0D"].primaries;
    assert!(chroma[0].rms_vs_natural < conv[0].rms_vs_natural);
    // Nothing changed: nothing is rebuilt.
    let stdout = ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    assert!(stdout.contains("built 0 images, 6 up to date"), "{stdout}");
    // A changed parameter rebuilds what it affects; a deleted image is rebuilt.
    std::fs::write(
        d.join("stimuli/small.toml"),
        SPEC.replace("deltas_d = [1.0]", "deltas_d = [1.4]"),
    )
    .unwrap();
    std::fs::remove_file(d.join("stimuli/small/fixation.png")).unwrap();
    let stdout = ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    assert!(stdout.contains("built 2 images"), "{stdout}");
    // The full model is a different build: everything again, every kernel exact.
    let stdout = ok(&accom(
        &["stimuli", "build", "stimuli/small.toml", "--exact"],
        d,
    ));
    assert!(stdout.contains("built 6 images"), "{stdout}");
    let manifest: Manifest =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    let kernels = manifest
        .images
        .values()
        .flat_map(|i| &i.primaries)
        .flat_map(|p| &p.kernels);
    assert!(kernels.clone().count() > 0);
    for k in kernels {
        assert!(k.exact && k.wavelength_samples == 49, "{k:?}");
    }
}

#[test]
fn a_contact_sheet_shows_a_shrunk_image_at_full_size_too() {
    // 336 × 48: shrunk to a 320 × 46 thumbnail, with a 320 × 48 crop at full size under
    // it. (The sheet's natural order of ids is `stimuli::sheet`'s unit test.)
    let spec = r#"
name = "small"
rig = "../hardware/wide.toml"
pupil_mm = 6.0

[scene]
kind = "texture"
seed = 3

[solver]
iterations = 10

[[group]]
name = "resolution"
methods = ["chromablur"]
deltas_d = [1.0]
pixel_blocks = [2, 8]
"#;
    let dir = small_lab(spec);
    let d = dir.path();
    let study = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/study-rig.toml"),
    )
    .unwrap();
    let wide = study
        .replace("width_px = 1920", "width_px = 336")
        .replace("height_px = 1080", "height_px = 48");
    std::fs::write(d.join("hardware/wide.toml"), wide).unwrap();
    ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    // The sheet alone (`stimuli report --set` also tabulates every kernel's models).
    let summary =
        accom::stimuli::contact_sheet(&d.join("stimuli/small"), &d.join("sheet.png")).unwrap();
    assert_eq!(summary.images, 2);
    let sheet = image::open(d.join("sheet.png")).unwrap().to_rgb8();
    assert_eq!(sheet.width(), 8 + 2 * (320 + 8));
    assert_eq!(sheet.height(), 8 + (46 + 48 + 62 + 8));
    // The crop is the image's centre at full size: the 2-px blocks change value every 2
    // columns at most, the 8-px ones every 8 (shrunk, both would blur alike).
    let changes = |cell: u32| {
        let (x0, y0) = (8 + cell * 328, 8 + 46 + 24);
        (0..319)
            .filter(|&x| sheet.get_pixel(x0 + x, y0).0 != sheet.get_pixel(x0 + x + 1, y0).0)
            .count()
    };
    let (fine, coarse) = (changes(0), changes(1));
    assert!(
        fine > 2 * coarse && coarse <= 320 / 8,
        "px2 crop {fine} changes, px8 crop {coarse}"
    );
}

#[test]
fn report_set_writes_a_labelled_contact_sheet_of_every_image() {
    let dir = small_lab(SPEC);
    let d = dir.path();
    let report = [
        "stimuli",
        "report",
        "--set",
        "stimuli/small.toml",
        "--out",
        "sheets",
    ];
    // Not built yet: refused with what to do.
    let out = accom(&report, d);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("accom stimuli build"));
    ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    let stdout = ok(&accom(&report, d));
    assert!(stdout.contains("small: 6 images"), "{stdout}");
    // Beside the sheet, every kernel of the manifest with the chosen and the full model.
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(d.join("stimuli/small/manifest.json")).unwrap(),
    )
    .unwrap();
    let mut listed = std::collections::BTreeMap::new();
    for image in manifest.images.values() {
        for stats in &image.primaries {
            for k in &stats.kernels {
                let key = (
                    stats.primary.clone(),
                    k.delta_d.to_bits(),
                    k.lca_scale.to_bits(),
                    k.pitch_arcmin.to_bits(),
                );
                listed.insert(key, k.wavelength_samples);
            }
        }
    }
    let mut table = csv::Reader::from_path(d.join("sheets/small-kernel-models.csv")).unwrap();
    let mut rows = 0;
    for row in table.deserialize::<std::collections::HashMap<String, String>>() {
        let row = row.unwrap();
        let number = |name: &str| row[name].parse::<f64>().unwrap();
        let key = (
            row["primary"].clone(),
            number("delta_d").to_bits(),
            number("lca_scale").to_bits(),
            number("pitch_arcmin").to_bits(),
        );
        assert_eq!(
            listed.get(&key).map(|&n| n as f64),
            Some(number("selected_samples")),
            "{row:?}"
        );
        assert_eq!(number("full_samples"), 49.0);
        // The chosen model is within the budget of the full one, and cheaper.
        assert!(number("true_error_grey") <= 0.25, "{row:?}");
        assert!(number("selected_samples") < 49.0);
        rows += 1;
    }
    assert_eq!(rows, listed.len());
    assert!(d.join("sheets/small-kernel-models.md").exists());
    let sheet = image::open(d.join("sheets/small-contact-sheet.png"))
        .unwrap()
        .to_rgb8();
    // Four columns of 320-px cells, two rows (96×64 images are shown at their size).
    assert_eq!(sheet.width(), 8 + 4 * (320 + 8));
    assert_eq!(sheet.height(), 8 + 2 * (64 + 62 + 8));
    // Each cell shows its image (grey texture pixels) and black label text below it.
    for i in 0..6u32 {
        let (x0, y0) = (8 + (i % 4) * 328, 8 + (i / 4) * 134);
        let image_px: Vec<_> = (0..64)
            .map(|y| sheet.get_pixel(x0 + 40, y0 + y).0)
            .collect();
        assert!(
            image_px.iter().any(|p| p[0] < 250),
            "cell {i} shows no image"
        );
        let label_ink = (0..62)
            .flat_map(|y| (0..320).map(move |x| (x, y)))
            .filter(|(x, y)| sheet.get_pixel(x0 + x, y0 + 64 + y).0[0] < 128)
            .count();
        assert!(
            label_ink > 200,
            "cell {i}: label has {label_ink} dark pixels"
        );
    }
}

#[test]
fn the_papers_3d_admm_parameters_are_kept_by_name() {
    let spec = SPEC.replace(
        "iterations = 30",
        "parameters = \"paper-3d\"\niterations = 5",
    );
    let dir = small_lab(&spec);
    let d = dir.path();
    ok(&accom(&["stimuli", "build", "stimuli/small.toml"], d));
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(d.join("stimuli/small/manifest.json")).unwrap(),
    )
    .unwrap();
    let admm = &manifest.parameters["solver"]["admm"];
    assert_eq!(admm["psi"], 1.0, "{admm}");
    assert_eq!(admm["options"]["rho"], 0.001, "{admm}");
    // A name and numbers at once is ambiguous: refused with the field.
    std::fs::write(
        d.join("stimuli/small.toml"),
        spec.replace(
            "parameters = \"paper-3d\"",
            "parameters = \"paper-3d\"\npsi = 0.01",
        ),
    )
    .unwrap();
    let out = accom(&["stimuli", "build", "stimuli/small.toml"], d);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("solver.parameters"), "{err}");
}

#[test]
fn bad_spec_names_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    std::fs::create_dir_all(d.join("stimuli")).unwrap();
    std::fs::write(
        d.join("stimuli/bad.toml"),
        SPEC.replace("\"conventional\", ", "\"blurry\", "),
    )
    .unwrap();
    let out = accom(&["stimuli", "build", "stimuli/bad.toml"], d);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad.toml")
            && stderr.contains("line 15")
            && stderr.contains("group.methods"),
        "{stderr}"
    );
}

#[test]
fn render_writes_a_16_bit_stimulus() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    let img = image::RgbImage::from_fn(40, 30, |x, y| {
        image::Rgb([(x * 6) as u8, (y * 8) as u8, ((x + y) * 3) as u8])
    });
    img.save(d.join("in.png")).unwrap();
    let stdout = ok(&accom(
        &[
            "render",
            "--image",
            "in.png",
            "--method",
            "chromablur",
            "--delta-d",
            "-0.6",
            "--rig",
            "hardware/rig.toml",
            "--iters",
            "20",
            "--out",
            "out.png",
        ],
        d,
    ));
    assert!(stdout.contains("R: retinal RMS"), "{stdout}");
    let out = image::open(d.join("out.png")).unwrap();
    assert_eq!(
        (out.width(), out.height(), out.color()),
        (40, 30, image::ColorType::Rgb16)
    );
}

#[test]
fn report_writes_fig5_with_the_study_shape_and_a_speed_table() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    let stdout = ok(&accom(
        &[
            "stimuli",
            "report",
            "--out",
            "report",
            "--rig",
            "hardware/rig.toml",
            "--size",
            "64x48",
            "--converged-iterations",
            "60",
            "--defocus-step",
            "0.5",
        ],
        d,
    ));
    assert!(stdout.contains("edge_error.png"), "{stdout}");
    let csv = std::fs::read_to_string(d.join("report/edge_error.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("method,primary,defocus_d,rms_error"));
    let rows: Vec<(String, String, f64, f64)> = lines
        .map(|l| {
            let f = csv_fields(l);
            (
                f[0].to_string(),
                f[1].to_string(),
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
            )
        })
        .collect();
    assert_eq!(rows.len(), 2 * 3 * 9);
    assert!(rows.iter().all(|r| r.3.is_finite()), "NaN in {csv}");
    let get = |m: &str, p: &str, dd: f64| {
        rows.iter()
            .find(|r| r.0 == m && r.1 == p && (r.2 - dd).abs() < 1e-9)
            .unwrap()
            .3
    };
    // Conventional is bad beyond ~0.25 D for R and B; ChromaBlur much better beyond ~1 D.
    for p in ["R", "B"] {
        for dd in [-1.5, 1.5, -2.0, 2.0] {
            assert!(
                get("chromablur", p, dd) < 0.5 * get("conventional", p, dd),
                "{p} {dd}"
            );
        }
    }
    assert!(get("conventional", "B", 0.5) > 0.02);
    let plot = image::open(d.join("report/edge_error.png"))
        .unwrap()
        .to_rgb8();
    let distinct: std::collections::HashSet<[u8; 3]> = plot.pixels().map(|p| p.0).collect();
    assert!(distinct.len() > 10, "the plot is blank");
    let md = std::fs::read_to_string(d.join("report/speed_error.md")).unwrap();
    assert!(
        md.contains("admm 100 it") && md.contains("wave-optics search") && md.contains("tikhonov"),
        "{md}"
    );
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

fn pixels(path: &Path) -> Vec<u16> {
    image::open(path).unwrap().to_rgb16().into_raw()
}

#[test]
fn an_rgbd_scene_builds_the_three_methods_and_a_flat_one_equals_the_plane() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    std::fs::create_dir_all(d.join("stimuli")).unwrap();
    // Flat at 2 D with the eye focused at 1 D: a plane 1 D nearer than the screen.
    rgbd_inputs(d, |_| 2.0);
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
    std::fs::write(
        d.join("stimuli/plane.toml"),
        RGBD_SPEC
            .replace("name = \"scene\"", "name = \"plane\"")
            .replace("kind = \"rgbd\"", "kind = \"image\"")
            .replace("depth = \"depth.npy\"\n", "")
            .replace(
                "focus_d = [1.0]\ncontrasts = [1.0, 0.25]",
                "deltas_d = [1.0]",
            ),
    )
    .unwrap();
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
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    std::fs::create_dir_all(d.join("stimuli")).unwrap();
    // Left half at 2 D (where the eye is focused), right half far at 0.5 D.
    rgbd_inputs(d, |c| if c < 48 { 2.0 } else { 0.5 });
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
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    std::fs::create_dir_all(d.join("stimuli/renders")).unwrap();
    rgbd_inputs(d, |_| 2.0);
    let plane_spec = RGBD_SPEC
        .replace("name = \"scene\"", "name = \"plane\"")
        .replace("kind = \"rgbd\"", "kind = \"image\"")
        .replace("depth = \"depth.npy\"\n", "")
        .replace(
            "focus_d = [1.0]\ncontrasts = [1.0, 0.25]",
            "deltas_d = [1.0]",
        );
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

#[test]
fn an_rgb_target_is_solved_with_one_kernel_per_plane() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (h, w) = (10, 13);
    let planes: Vec<ndarray::Array2<f64>> = (0..3)
        .map(|k| {
            ndarray::Array2::from_shape_fn((h, w), |(r, c)| {
                0.5 + 0.4 * ((r as f64 * 0.7 + c as f64 * (0.3 + 0.2 * k as f64)).sin())
            })
        })
        .collect();
    write_npy_planes(&d.join("rgb.npy"), &planes, NpyShape::Stack).unwrap();
    let kernels = [
        ndarray::array![[0.0, 0.2, 0.0], [0.2, 0.2, 0.2], [0.0, 0.2, 0.0]],
        ndarray::array![[0.1, 0.1, 0.1], [0.1, 0.2, 0.1], [0.1, 0.1, 0.1]],
        ndarray::Array2::from_elem((5, 5), 0.04),
    ];
    for (k, name) in kernels.iter().zip(["r.npy", "g.npy", "b.npy"]) {
        write_npy(
            &d.join(name),
            &NpyArray {
                values: k.clone(),
                one_dimensional: false,
            },
        )
        .unwrap();
    }
    let solve = |target: &str, kernels: &[&str], out: &str| {
        let mut args = vec!["solve", "--target", target, "--out", out];
        for k in kernels {
            args.extend(["--kernel", k]);
        }
        accom(&args, d)
    };
    let all = ok(&solve("rgb.npy", &["r.npy", "g.npy", "b.npy"], "d.npy"));
    let NpyPlanes {
        planes: display,
        shape,
    } = read_npy_planes::<f64>(&d.join("d.npy")).unwrap();
    assert_eq!(
        shape,
        NpyShape::Stack,
        "the display of an H×W×3 target is H×W×3"
    );
    assert_eq!(display.len(), 3);
    // Each plane is what solving that plane alone with its kernel gives.
    let mut sum = 0.0;
    for (k, kernel) in ["r.npy", "g.npy", "b.npy"].iter().enumerate() {
        write_npy(
            &d.join("one.npy"),
            &NpyArray {
                values: planes[k].clone(),
                one_dimensional: false,
            },
        )
        .unwrap();
        let objective: f64 = ok(&solve("one.npy", &[kernel], "one_d.npy"))
            .trim()
            .parse()
            .unwrap();
        sum += objective;
        let alone = read_npy(&d.join("one_d.npy")).unwrap().values;
        let worst = (&alone - &display[k])
            .mapv(f64::abs)
            .fold(0.0f64, |m, v| m.max(*v));
        assert!(worst < 1e-4, "plane {k}: {worst}");
    }
    let total: f64 = all.trim().parse().unwrap();
    assert!((total - sum).abs() <= 1e-4 * sum, "{total} vs {sum}");
    // One kernel for three planes is refused before anything is solved.
    let out = solve("rgb.npy", &["r.npy"], "x.npy");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("one kernel per plane"));
    assert!(!d.join("x.npy").exists());
}

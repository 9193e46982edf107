//! `accom psf`, `solve`, `render`, `stimuli build` and `stimuli report` end to end, on a
//! small display so the tests stay quick.

use std::path::Path;

use accom::base::npy::{
    NpyArray, NpyPlanes, NpyShape, read_npy, read_npy_planes, write_npy, write_npy_planes,
};
use accom::stimuli::Manifest;

mod common;
use common::small_lab::{accom, small_lab, small_rig};
use common::{csv_fields, ok};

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

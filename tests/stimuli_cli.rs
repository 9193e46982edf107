//! `accom psf`, `solve`, `render`, `stimuli build` and `stimuli report` end to end, on a
//! small display so the tests stay quick.

use std::path::Path;
use std::process::{Command, Output};

use accom::render::npy::{Array2, read_npy, write_npy};
use accom::render::stimulus_set::Manifest;

const ACCOM: &str = env!("CARGO_BIN_EXE_accom");

fn accom(args: &[&str], dir: &Path) -> Output {
    Command::new(ACCOM)
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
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
    assert_eq!((k.rows, k.cols), (15, 15));
    assert!((k.data.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    let target = Array2 {
        rows: 1,
        cols: 31,
        data: (0..31).map(|i| if i < 15 { 0.2 } else { 0.8 }).collect(),
        one_dimensional: true,
    };
    write_npy(&d.join("t.npy"), &target).unwrap();
    let stdout = ok(&accom(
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
    ));
    let objective: f64 = stdout.trim().parse().unwrap();
    assert!(objective.is_finite() && objective >= 0.0);
    let display = read_npy(&d.join("d.npy")).unwrap();
    assert!(display.one_dimensional);
    assert!(display.data.iter().all(|v| (0.0..=1.0).contains(v)));
    // A kernel with an even side is refused with exit code 2.
    write_npy(
        &d.join("even.npy"),
        &Array2 {
            rows: 2,
            cols: 2,
            data: vec![0.25; 4],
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
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_rig(d);
    std::fs::create_dir_all(d.join("stimuli")).unwrap();
    std::fs::write(d.join("stimuli/small.toml"), SPEC).unwrap();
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
            let f: Vec<&str> = l.split(',').collect();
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

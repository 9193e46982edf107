//! Rig files: the shipped ones load, and bad ones are refused with file, line and field.

use std::path::Path;

use accom::hardware::rig::{LensDrive, LensPort, Rig, RigError};

fn shipped(name: &str) -> Rig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("hardware")
        .join(name);
    Rig::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn study_rig_reaches_the_published_range() {
    let rig = shipped("study-rig.toml");
    let (min, max) = rig.chain.reachable_range_d();
    assert!(
        (min + 3.8).abs() < 0.005 && (max - 10.2).abs() < 0.005,
        "{min} {max}"
    );
    assert_eq!(rig.lens.drive, LensDrive::FocalPower);
    // The study's fixation at 1.5 D and its largest change, +1.4 D, are reachable.
    rig.chain
        .check_reachable([("fixation", 1.5), ("+1.4 D", 2.9), ("-1.4 D", 0.1)])
        .unwrap();
    // 12 D is not, and the message names the request and the range.
    let err = rig
        .chain
        .check_reachable([("trial 17 (real-change)", 12.0)])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("trial 17 (real-change)") && err.contains("-3.80 to 10.20 D"),
        "{err}"
    );
}

#[test]
fn sim_rig_uses_the_emulator_with_the_same_optics() {
    let sim = shipped("sim-rig.toml");
    let study = shipped("study-rig.toml");
    assert_eq!(sim.lens.port, LensPort::Simulated);
    assert_eq!(sim.chain, study.chain);
}

#[test]
fn magnification_changes_with_lens_power() {
    let rig = shipped("study-rig.toml");
    let near = rig.chain.tunable_power_for("near", 2.9).unwrap();
    let far = rig.chain.tunable_power_for("far", 0.1).unwrap();
    let (m_near, m_far) = (rig.chain.magnification(near), rig.chain.magnification(far));
    // A weaker tunable lens (nearer stimulus) leaves the −10 D lens to minify more.
    assert!(m_near < m_far, "{m_near} {m_far}");
    assert!((m_far / m_near - 1.0).abs() < 0.1);
}

const GOOD: &str = r#"
name = "bench"

[lens]
port = "/dev/ttyACM0"
drive = "current-curve"

[lens.curve]
reference_c = 30.0
d_per_c = 0.04
points = [[0.0, 0.0], [100.0, 5.0], [200.0, 9.5]]

[optics]
screen_distance_m = 1.0
tunable_distance_m = 0.015
tunable_range_d = [0.0, 9.0]
"#;

fn parse(text: &str) -> Result<Rig, RigError> {
    Rig::parse(Path::new("hardware/bench.toml"), text)
}

fn error(text: &str) -> String {
    parse(text).unwrap_err().to_string()
}

#[test]
fn current_curve_rig_parses() {
    let rig = parse(GOOD).unwrap();
    assert!(matches!(rig.lens.drive, LensDrive::CurrentCurve(_)));
}

#[test]
fn unknown_field_names_file_line_and_field() {
    let text = GOOD.replace("screen_distance_m = 1.0", "screen_distanse_m = 1.0");
    let e = error(&text);
    assert!(
        e.contains("hardware/bench.toml")
            && e.contains("line 14")
            && e.contains("screen_distanse_m"),
        "{e}"
    );
}

#[test]
fn wrong_type_is_refused() {
    let e = error(&GOOD.replace("screen_distance_m = 1.0", "screen_distance_m = \"far\""));
    assert!(e.contains("line 14") && e.contains("invalid type"), "{e}");
}

#[test]
fn negative_distance_names_line_and_field() {
    let e = error(&GOOD.replace("tunable_distance_m = 0.015", "tunable_distance_m = -0.015"));
    assert!(
        e.contains("line 15") && e.contains("optics.tunable_distance_m"),
        "{e}"
    );
}

#[test]
fn lens_behind_the_screen_is_refused() {
    let e = error(&format!(
        "{GOOD}\n[[optics.fixed_lens]]\npower_d = -10.0\ndistance_m = 2.0\n"
    ));
    assert!(
        e.contains("optics.fixed_lens.distance_m") && e.contains("line 20"),
        "{e}"
    );
}

#[test]
fn non_monotonic_curve_is_refused() {
    let e = error(&GOOD.replace("[200.0, 9.5]", "[200.0, 4.0]"));
    assert!(
        e.contains("lens.curve.points") && e.contains("line 11") && e.contains("monotonically"),
        "{e}"
    );
}

#[test]
fn current_curve_without_points_is_refused() {
    let text: String = GOOD
        .lines()
        .filter(|l| {
            !l.contains("reference_c")
                && !l.contains("d_per_c")
                && !l.contains("points")
                && !l.contains("[lens.curve]")
        })
        .collect::<Vec<_>>()
        .join("\n");
    let e = error(&text);
    assert!(
        e.contains("lens.drive") && e.contains("[lens.curve]"),
        "{e}"
    );
}

#[test]
fn unknown_drive_and_bad_limits_and_timeouts_are_refused() {
    let e = error(&GOOD.replace("\"current-curve\"", "\"magic\""));
    assert!(e.contains("unknown drive") && e.contains("line 6"), "{e}");
    let e = error(&GOOD.replace("drive = ", "temperature_limits_c = [10.0, 40.0]\ndrive = "));
    assert!(
        e.contains("lens.temperature_limits_c") && e.contains("upper > lower"),
        "{e}"
    );
    let e = error(&GOOD.replace("drive = ", "timeout_ms = 0\ndrive = "));
    assert!(e.contains("lens.timeout_ms"), "{e}");
    let e = error(&GOOD.replace("drive = ", "timeout_ms = 0.0\ndrive = "));
    assert!(e.contains("lens.timeout_ms") && e.contains("line 6"), "{e}");
}

#[test]
fn range_through_an_image_at_the_eye_is_refused() {
    // A +70 D tunable lens 15 mm before the eye focuses the screen at the eye itself.
    let e = error(&GOOD.replace(
        "tunable_range_d = [0.0, 9.0]",
        "tunable_range_d = [0.0, 80.0]",
    ));
    assert!(
        e.contains("optics.tunable_range_d") && e.contains("infinity"),
        "{e}"
    );
}

#[test]
fn missing_file_is_a_read_error() {
    let e = Rig::load(Path::new("/nonexistent/rig.toml")).unwrap_err();
    assert!(matches!(e, RigError::Read { .. }));
}

const DISPLAY: &str = r#"
[display]
width_px = 640
height_px = 360
pitch_arcmin = 1.1
GAMMA_OR_LUT

[display.primaries.R]
wavelength_nm = 620.0

[display.primaries.G]
wavelength_nm = 530.0

[display.primaries.B]
wavelength_nm = 455.0
"#;

fn with_display(line: &str) -> String {
    format!("{GOOD}{}", DISPLAY.replace("GAMMA_OR_LUT", line))
}

#[test]
fn display_transfer_function_is_a_gamma_or_a_measured_table() {
    let rig = parse(&with_display("gamma = [2.2, 2.3, 2.1]")).unwrap();
    let encoding = rig.display.unwrap().encoding.unwrap();
    assert_eq!(encoding.code_for(1, 1.0), 255);
    assert!(
        parse(&with_display(""))
            .unwrap()
            .display
            .unwrap()
            .encoding
            .is_none()
    );
    let e = error(&with_display("gamma = [2.2, 2.2]"));
    assert!(
        e.contains("line 22") && e.contains("display.gamma") && e.contains("got 2 values"),
        "{e}"
    );
    let e = error(&with_display("gamma = [2.2, 9.0, 2.2]"));
    assert!(e.contains("gamma of G"), "{e}");
    // A table is read relative to the rig file.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("lut.csv"),
        "code,R,G,B\n0,0.1,0.2,0.1\n128,5,15,2\n255,22,70,8\n",
    )
    .unwrap();
    let path = dir.path().join("rig.toml");
    std::fs::write(&path, with_display("lut = \"lut.csv\"")).unwrap();
    let encoding = Rig::load(&path).unwrap().display.unwrap().encoding.unwrap();
    assert_eq!(encoding.code_for(0, 0.0), 0);
    assert_eq!(encoding.code_for(2, 1.0), 255);
    let e = error(&with_display("lut = \"missing.csv\""));
    assert!(
        e.contains("display.lut") && e.contains("missing.csv"),
        "{e}"
    );
    let e = error(&with_display("gamma = [2.2, 2.2, 2.2]\nlut = \"lut.csv\""));
    assert!(e.contains("not both"), "{e}");
}

#[test]
fn a_window_needs_a_transfer_function_and_only_a_window_takes_a_monitor() {
    use accom::hardware::rig::{MonitorChoice, PresenterKind};
    let presenter = |extra: &str| parse(&with_display(extra)).map(|r| r.display.unwrap().presenter);
    assert_eq!(presenter("").unwrap(), PresenterKind::Headless);
    assert_eq!(
        presenter("gamma = [2.2, 2.2, 2.2]\npresenter = \"window\"\nmonitor = \"HDMI-1\"\nphotodiode_px = 40")
            .unwrap(),
        PresenterKind::Window {
            monitor: MonitorChoice::Name("HDMI-1".into()),
            photodiode_px: Some(40)
        }
    );
    assert_eq!(
        presenter("gamma = [2.2, 2.2, 2.2]\npresenter = \"window\"\nmonitor = 1").unwrap(),
        PresenterKind::Window {
            monitor: MonitorChoice::Index(1),
            photodiode_px: None
        }
    );
    let e = error(&with_display("presenter = \"window\""));
    assert!(
        e.contains("line 22") && e.contains("display.presenter") && e.contains("accom display lut"),
        "{e}"
    );
    let e = error(&with_display("monitor = 0"));
    assert!(
        e.contains("display.monitor") && e.contains("only a window"),
        "{e}"
    );
    let e = error(&with_display(
        "gamma = [2.2, 2.2, 2.2]\npresenter = \"window\"\nphotodiode_px = 2000",
    ));
    assert!(
        e.contains("display.photodiode_px") && e.contains("0 to 512"),
        "{e}"
    );
    let e = error(&with_display("presenter = \"projector\""));
    assert!(e.contains("\"headless\" or \"window\""), "{e}");
}

#[test]
fn the_study_rig_asks_its_capture_card_for_ntsc_luma() {
    use accom::hardware::camera::live::{CaptureRequest, PixelLayout};
    use accom::hardware::rig::CameraSource;
    let camera = shipped("study-rig.toml").camera.unwrap();
    assert_eq!(
        camera.source,
        CameraSource::Device {
            path: "/dev/video0".into(),
            request: CaptureRequest {
                width_px: Some(720),
                height_px: Some(480),
                layout: Some(PixelLayout::Yuyv),
                fps: Some(30.0),
            },
        }
    );
}

#[test]
fn camera_fields_belong_to_their_source() {
    let camera = |body: &str| format!("{GOOD}\n[camera]\n{body}\n");
    let clip = parse(&camera(
        "source = \"clip\"\nclip = \"frames\"\nframe_compression = \"none\"",
    ))
    .unwrap();
    assert_eq!(
        clip.camera.as_ref().unwrap().compression,
        accom::hardware::camera::recorder::FrameCompression::Stored
    );
    assert_eq!(
        clip.camera.unwrap().source,
        accom::hardware::rig::CameraSource::Clip {
            dir: Path::new("hardware/frames").to_path_buf()
        }
    );
    for (body, field, says) in [
        ("source = \"clip\"", "camera.clip", "clip = \"DIR\""),
        (
            "source = \"/dev/video0\"\npixel_format = \"MJPG\"",
            "camera.pixel_format",
            "GREY",
        ),
        (
            "source = \"/dev/video0\"\npixel_format = \"YUYVX\"",
            "camera.pixel_format",
            "UYVY",
        ),
        (
            "source = \"/dev/video0\"\nwidth_px = 4",
            "camera.width_px",
            "16 to 8192",
        ),
        (
            "source = \"sim\"\nwidth_px = 720",
            "camera.width_px",
            "capture device",
        ),
        (
            "source = \"clip\"\nclip = \"f\"\npixel_format = \"GREY\"",
            "camera.pixel_format",
            "capture device",
        ),
        (
            "source = \"/dev/video0\"\nclip = \"f\"",
            "camera.clip",
            "needs source = \"clip\"",
        ),
        (
            "source = \"/dev/video0\"\nformat = \"vga\"",
            "camera.format",
            "only the simulated camera",
        ),
    ] {
        let e = error(&camera(body));
        assert!(
            e.contains(field) && e.contains(says) && e.contains("line"),
            "{body}: {e}"
        );
    }
}

#[test]
fn device_rates_outside_what_a_device_can_do_are_refused_with_their_range() {
    let rig = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/hardware/study-rig.toml"
    ))
    .unwrap();
    let refresh = rig.replace(
        "pitch_arcmin = 1.1",
        "pitch_arcmin = 1.1\nrefresh_hz = 1e12",
    );
    let e = error(&refresh);
    assert!(
        e.contains("display.refresh_hz") && e.contains("20 to 500 hertz"),
        "{e}"
    );
    let pitch = rig.replace("pitch_arcmin = 1.1", "pitch_arcmin = 1e-9");
    assert!(error(&pitch).contains("display.pitch_arcmin"));
}

/// The study rig with lines added to its `[display]` section.
fn study_rig_with_display(lines: &str) -> Result<Rig, RigError> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/study-rig.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text.replacen(
        "pitch_arcmin = 1.1\n",
        &format!("pitch_arcmin = 1.1\n{lines}"),
        1,
    );
    Rig::parse(&path, &text)
}

#[test]
fn a_pitch_measured_at_the_screen_is_seen_through_the_lenses_magnification() {
    use accom::hardware::rig::PitchGeometry;
    let through = study_rig_with_display("").unwrap().display.unwrap();
    assert_eq!(through.pitch_arcmin, 1.1);
    assert_eq!(through.pitch_geometry, PitchGeometry::ThroughLenses);
    let screen = study_rig_with_display("pitch_measured = \"at-screen\"\nviewed_at_d = 1.5\n")
        .unwrap()
        .display
        .unwrap();
    let PitchGeometry::AtScreen { magnification, .. } = screen.pitch_geometry else {
        panic!("{:?}", screen.pitch_geometry)
    };
    // An independent ABCD trace of the study chain (issue 38's audit) gives 0.899 at the
    // 1.5 D fixation.
    assert!((magnification - 0.899).abs() < 0.002, "{magnification}");
    assert!((screen.pitch_arcmin - 1.1 * magnification).abs() < 1e-12);
    for (lines, expected) in [
        ("pitch_measured = \"at-screen\"\n", "needs viewed_at_d"),
        (
            "viewed_at_d = 1.5\n",
            "applies only to a pitch measured at the screen",
        ),
        (
            "pitch_measured = \"screen\"\n",
            "\"through-lenses\" or \"at-screen\"",
        ),
        (
            "pitch_measured = \"at-screen\"\nviewed_at_d = 40.0\n",
            "this rig reaches",
        ),
    ] {
        let e = study_rig_with_display(lines).unwrap_err().to_string();
        assert!(
            e.contains("study-rig.toml, line 3") && e.contains(expected),
            "{lines}: {e}"
        );
    }
}

#[test]
fn the_simulated_eyes_cues_are_shares_that_sum_to_one() {
    let rig = shipped("sim-rig.toml");
    let subject = rig.subject.expect("the sim rig has a subject");
    let cues = subject.cues;
    assert_eq!(cues, accom::hardware::rig::subject::DEFAULT_CUE_WEIGHTS);
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/hardware/sim-rig.toml"
    ))
    .unwrap();
    let with = |from: &str, to: &str| {
        assert!(text.contains(from), "{from}");
        Rig::parse(Path::new("hardware/sim-rig.toml"), &text.replace(from, to))
            .unwrap_err()
            .to_string()
    };
    let e = with("blur = 0.15", "blur = 0.5");
    assert!(e.contains("subject.cues") && e.contains("sum to 1"), "{e}");
    let e = with("blur = 0.15", "blur = -0.15");
    assert!(
        e.contains("subject.cues.blur") && e.contains("0 to 1"),
        "{e}"
    );
    let e = with("[0.2126, 0.7152, 0.0722]", "[0.5, 0.7152, 0.0722]");
    assert!(e.contains("subject.cues.luminance"), "{e}");
    let e = with("blur = 0.15", "blurr = 0.15");
    assert!(
        e.contains("blurr") && e.contains("sim-rig.toml, line "),
        "{e}"
    );
    // Depth choices come from the images, with one sensitivity; the per-method strengths
    // of earlier rig files are refused by name.
    assert_eq!(
        subject.depth_sensitivity,
        accom::hardware::rig::subject::DEFAULT_DEPTH_SENSITIVITY
    );
    let e = with("depth_sensitivity = 4.0", "depth_sensitivity = -1.0");
    assert!(e.contains("subject.depth_sensitivity"), "{e}");
    let e = with(
        "depth_sensitivity = 4.0",
        "[subject.depth_preference]\nchromablur = 3.0",
    );
    assert!(e.contains("depth_preference"), "{e}");
    // The visual field is weighed alike unless the rig gives a central weighting's E2.
    assert_eq!(subject.central_field_e2_deg, None);
    let weighted = Rig::parse(
        Path::new("hardware/sim-rig.toml"),
        &text.replace(
            "depth_sensitivity = 4.0",
            "depth_sensitivity = 4.0\ncentral_field_e2_deg = 0.75",
        ),
    )
    .unwrap();
    assert_eq!(weighted.subject.unwrap().central_field_e2_deg, Some(0.75));
    let e = with(
        "depth_sensitivity = 4.0",
        "depth_sensitivity = 4.0\ncentral_field_e2_deg = 0.0",
    );
    assert!(
        e.contains("subject.central_field_e2_deg") && e.contains("0.1"),
        "{e}"
    );
}

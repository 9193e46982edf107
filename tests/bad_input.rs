//! Bad input of every kind gets a clear message naming what is wrong and the range it must
//! lie in, exit code 2, and nothing created: devices as input files, numbers outside their
//! ranges on the command line and in files, names that would break a table.

use std::path::Path;
use std::process::Command;

fn accom() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_accom"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// Runs `args`, expects exit code 2 and `expected` in the message; returns the message.
fn refused(args: &[&str], expected: &str) -> String {
    let out = accom().args(args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(2), "{args:?}: {text}");
    assert!(text.contains(expected), "{args:?}: {text}");
    assert!(!text.contains("panicked"), "{args:?}: {text}");
    text
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_device_is_no_protocol_rig_or_spec() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sessions");
    let device = "not a regular file";
    refused(
        &[
            "run",
            "/dev/zero",
            "--sim",
            "--subject",
            "s",
            "--out",
            path(&out),
        ],
        device,
    );
    refused(
        &[
            "run",
            "protocols/demo.toml",
            "--rig",
            "/dev/zero",
            "--subject",
            "s",
            "--out",
            path(&out),
        ],
        device,
    );
    refused(&["stimuli", "build", "/dev/zero"], device);
    assert!(!out.exists(), "nothing may be created");
}

#[test]
fn a_pipe_is_refused_at_once_wherever_a_file_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sessions");
    let fifo = dir.path().join("input.toml");
    let c_path = std::ffi::CString::new(path(&fifo)).unwrap();
    // SAFETY: a NUL-terminated path this test owns.
    assert_eq!(unsafe { libc::mkfifo(c_path.as_ptr(), 0o600) }, 0);
    // A command that blocked in open() would wait here forever; this writer lets it go
    // after 30 s, so the test fails on its message instead of hanging.
    let watchdog = fifo.clone();
    std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_secs(30));
        let _ = std::fs::OpenOptions::new().write(true).open(watchdog);
    });
    let fifo = path(&fifo);
    let frames = "tests/data/autorefractor-samples/cal611/frames";
    let calibration = dir.path().join("cal.toml");
    for args in [
        &["run", fifo, "--sim", "--subject", "s", "--out", path(&out)][..],
        &[
            "run",
            "protocols/demo.toml",
            "--rig",
            fifo,
            "--subject",
            "s",
            "--out",
            path(&out),
        ],
        &["stimuli", "build", fifo],
        &[
            "calibrate",
            "--frames",
            frames,
            "--truth",
            fifo,
            "--out",
            path(&calibration),
        ],
        &[
            "extract",
            frames,
            "--calibration",
            fifo,
            "--out",
            path(&out),
        ],
    ] {
        refused(args, "not a regular file");
    }
    assert!(
        !out.exists() && !calibration.exists(),
        "nothing may be created"
    );
}

/// docs/guide.md's exit-code table, subcommand by subcommand: 2 for bad invocation or
/// input (a file that is not there, a folder that is no session, a value out of range), 1
/// for work that failed (a device, the data), each with what to do.
#[test]
fn exit_codes_follow_the_design_for_every_subcommand() {
    let dir = tempfile::tempdir().unwrap();
    let nope = dir.path().join("nope");
    let nope = path(&nope);
    let not_a_session = "not a session folder";
    let unwritable = "/proc/accom-cannot-write-here";
    let report = dir.path().join("report");
    let report = path(&report);
    let cases: Vec<(Vec<&str>, i32, &str)> = vec![
        (
            vec!["run", nope, "--sim", "--subject", "s"],
            2,
            "No such file",
        ),
        (vec!["run", "--resume", nope], 2, not_a_session),
        (
            vec![
                "run",
                "protocols/demo.toml",
                "--sim",
                "--subject",
                "../x",
                "--out",
                nope,
            ],
            2,
            "a subject id is",
        ),
        (vec!["run", "--resume", "docs"], 2, not_a_session),
        (vec!["stimuli", "build", nope], 2, "No such file"),
        (
            vec!["stimuli", "report", "--set", nope, "--out", report],
            2,
            "No such file",
        ),
        (vec!["extract", nope], 2, not_a_session),
        (vec!["extract", "docs"], 2, not_a_session),
        (vec!["export", "docs"], 2, not_a_session),
        (vec!["replay", "docs", "--sim"], 2, not_a_session),
        (vec!["archive", "docs"], 2, not_a_session),
        (vec!["archive", nope], 2, not_a_session),
        (
            vec!["replay", "docs", "--monitor", "127.0.0.1:0"],
            2,
            not_a_session,
        ),
        (
            vec![
                "calibrate",
                "--frames",
                nope,
                "--truth",
                nope,
                "--out",
                unwritable,
            ],
            2,
            "No such file",
        ),
        (
            vec![
                "render",
                "--image",
                nope,
                "--method",
                "conventional",
                "--delta-d",
                "1",
                "--out",
                unwritable,
            ],
            2,
            "No such file",
        ),
        (
            vec![
                "solve", "--target", nope, "--kernel", nope, "--out", unwritable,
            ],
            2,
            "No such file",
        ),
        (vec!["display", "test", "--rig", nope], 2, "No such file"),
        (vec!["camera", "test", "--rig", nope], 2, "No such file"),
        (
            vec![
                "psf",
                "--wavelength-nm",
                "5",
                "--pupil-mm",
                "4",
                "--defocus-d",
                "1",
                "--pitch-arcmin",
                "1",
                "--out",
                unwritable,
            ],
            2,
            "wavelength",
        ),
        (vec!["no-such-command"], 2, "unrecognized subcommand"),
        (
            vec!["lens", "--port", "/dev/accom-no-such-port", "info"],
            1,
            "no such port",
        ),
        (vec!["sim-frames", "--out", unwritable], 1, "cannot write"),
    ];
    for (args, code, expected) in cases {
        let out = accom().args(&args).output().unwrap();
        let text = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{args:?}: {text}");
        assert!(text.contains(expected), "{args:?}: {text}");
        assert!(!text.contains("panicked"), "{args:?}: {text}");
        // Refused before anything is planned, read or created.
        assert!(!text.contains("trials, about"), "{args:?}: {text}");
        assert!(!text.contains("resuming"), "{args:?}: {text}");
    }
    assert!(!Path::new(nope).exists());
    assert!(
        !Path::new("docs/session.lock").exists(),
        "no lock left in a folder that is no session"
    );
}

#[test]
fn numbers_outside_their_ranges_are_refused_with_the_range() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.npy");
    let psf = |extra: &[&str]| {
        let mut args = vec!["psf", "--wavelength-nm", "550", "--out", path(&out)];
        for (flag, value) in [
            ("--pupil-mm", "4"),
            ("--defocus-d", "1"),
            ("--pitch-arcmin", "1"),
        ] {
            if !extra.contains(&flag) {
                args.extend([flag, value]);
            }
        }
        args.extend(extra);
        args.into_iter().map(str::to_string).collect::<Vec<_>>()
    };
    for (extra, range) in [
        (&["--size", "100001"][..], "1 to 4095"),
        (&["--defocus-d", "1e6"], "-50 to 50"),
        (&["--pitch-arcmin", "1e-6"], "0.05 to 60"),
        (&["--pupil-mm", "NaN"], "0.1 to 12"),
    ] {
        let args = psf(extra);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&args, range);
    }
    // The PSF's own refusal when the request is in range but too large to sample.
    refused(
        &[
            "psf",
            "--pupil-mm",
            "12",
            "--wavelength-nm",
            "380",
            "--defocus-d",
            "50",
            "--pitch-arcmin",
            "0.05",
            "--out",
            path(&out),
        ],
        "FFT",
    );
    let image = dir.path().join("in.png");
    image::GrayImage::new(8, 8).save(&image).unwrap();
    refused(
        &[
            "render",
            "--image",
            path(&image),
            "--method",
            "chromablur",
            "--delta-d",
            "1e6",
            "--out",
            path(&out),
        ],
        "from -10 to 10",
    );
    // `--psi=-1`: clap reads a lone `-1` as a flag.
    for (option, range) in [
        ("--rho=1e100", "from 0.000001 to 1000000"),
        ("--psi=-1", "from 0 to 10000"),
        ("--iters=0", "from 1 to 1000000"),
        ("--tolerance=0", "from 0.0000001 to 0.5"),
    ] {
        refused(
            &[
                "solve",
                "--target",
                "t.npy",
                "--kernel",
                "k.npy",
                option,
                "--out",
                path(&out),
            ],
            range,
        );
    }
    assert!(!out.exists(), "nothing may be written");
}

#[test]
fn a_spec_whose_mean_grey_is_not_a_grey_is_refused_at_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let rig = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware/sim-rig.toml");
    let spec = dir.path().join("dark.toml");
    std::fs::write(
        &spec,
        format!(
            "name = \"dark\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n[scene]\n\
             kind = \"texture\"\nmean = -3.0\n\n[[group]]\nname = \"g\"\nmethods = [\"chromablur\"]\n\
             deltas_d = [1.0]\n",
            rig.display()
        ),
    )
    .unwrap();
    let text = refused(&["stimuli", "build", path(&spec)], "`scene.mean`");
    assert!(
        text.contains("line 8") && text.contains("0.05 to 0.95"),
        "{text}"
    );
    assert!(!dir.path().join("dark").exists());
}

#[test]
fn a_condition_name_that_would_break_a_table_is_refused_where_it_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let original =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("protocols/demo.toml"))
            .unwrap();
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("stimuli/demo.toml");
    let protocol = dir.path().join("named.toml");
    std::fs::write(
        &protocol,
        original
            .replace("../stimuli/demo.toml", spec.to_str().unwrap())
            .replacen("name = \"real-change\"", "name = 'real change, \"RC\"'", 1),
    )
    .unwrap();
    let out = dir.path().join("sessions");
    let text = refused(
        &[
            "run",
            path(&protocol),
            "--sim",
            "--subject",
            "s",
            "--out",
            path(&out),
        ],
        "`condition.name`",
    );
    assert!(text.contains("named.toml, line"), "{text}");
    assert!(!out.exists());
}

#[test]
fn a_monitor_address_or_drill_out_of_range_is_refused_before_a_session_starts() {
    let dir = tempfile::tempdir().unwrap();
    let sessions = dir.path().join("sessions");
    let run = |extra: &[&str]| {
        let mut args = vec![
            "run",
            "protocols/demo.toml",
            "--sim",
            "--subject",
            "s1",
            "--out",
            path(&sessions),
        ];
        args.extend(extra);
        args.into_iter().map(str::to_string).collect::<Vec<_>>()
    };
    for (extra, expected) in [
        (&["--monitor", "nonsense"][..], "give an address and port"),
        (
            &["--monitor", "127.0.0.1:99999"],
            "give an address and port",
        ),
        (
            &["--monitor", "127.0.0.1:0", "--live-slowdown", "0.5"],
            "from 1 to 10000",
        ),
        (&["--live-slowdown", "10"], "--monitor"),
        (
            &["--monitor", "127.0.0.1:0", "--alert-eye-lost-s", "0"],
            "from 0.1 to 600",
        ),
        (&["--alert-out-of-range-s", "2"], "--monitor"),
    ] {
        let args = run(extra);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&args, expected);
    }
    refused(
        &["replay", path(dir.path()), "--monitor", "--speed", "0"],
        "from 0.01 to 1000",
    );
    assert!(!sessions.exists(), "no session may be created");
}

/// A rig whose pitch was measured at the screen renders for the lenses' magnification at
/// one demand: a protocol fixating elsewhere is refused before anything is created. The
/// test builds its own tiny set (a clean clone has none built).
#[test]
fn a_protocol_fixating_away_from_the_rigs_viewed_at_d_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let hardware = Path::new(env!("CARGO_MANIFEST_DIR")).join("hardware");
    std::fs::write(
        dir.path().join("tiny.toml"),
        format!(
            "name = \"tiny\"\nrig = \"{}\"\npupil_mm = 6.0\nsize_px = [64, 36]\n\n\
             [scene]\nkind = \"texture\"\nseed = 1\n\n[solver]\nmethod = \"admm\"\niterations = 5\n\n\
             [[group]]\nname = \"g\"\nmethods = [\"chromablur\"]\ndeltas_d = [1.0]\n",
            hardware.join("sim-rig.toml").display()
        ),
    )
    .unwrap();
    std::fs::write(
        dir.path().join("protocol.toml"),
        "name = \"p\"\nstimuli = \"tiny.toml\"\nseed = 5\nfixation_d = 1.5\ntrials = 1\n\n\
         [timing]\nfixation_s = 1.0\nstimulus_s = 1.0\nblank_s = 1.0\n\n\
         [[condition]]\nname = \"open\"\nkind = \"rendered\"\nmethod = \"chromablur\"\n\
         deltas_d = [1.0]\nrepeats = 1\n",
    )
    .unwrap();
    let built = accom()
        .current_dir(dir.path())
        .args(["stimuli", "build", "tiny.toml"])
        .output()
        .unwrap();
    assert!(built.status.success(), "{built:?}");
    let rig = std::fs::read_to_string(hardware.join("sim-rig.toml"))
        .unwrap()
        .replacen(
            "pitch_arcmin = 1.1\n",
            "pitch_arcmin = 1.1\npitch_measured = \"at-screen\"\nviewed_at_d = 2.0\n",
            1,
        );
    let rig_path = dir.path().join("sim-rig.toml");
    std::fs::write(&rig_path, rig).unwrap();
    std::fs::copy(
        hardware.join("sim-autorefractor-calibration.toml"),
        dir.path().join("sim-autorefractor-calibration.toml"),
    )
    .unwrap();
    let out = dir.path().join("sessions");
    let refused_run = || {
        let run = accom()
            .current_dir(dir.path())
            .args(["run", "protocol.toml", "--subject", "s", "--rig"])
            .arg(&rig_path)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&run.stderr).into_owned();
        assert_eq!(run.status.code(), Some(2), "{text}");
        assert!(!out.exists());
        text
    };
    let text = refused_run();
    assert!(
        text.contains("fixation_d") && text.contains("viewed_at_d = 2 D"),
        "{text}"
    );
    // At the fixation distance the pitch is right for the protocol, but the set was
    // rendered for 1.1 arcmin at the eye: refused until it is built with this rig.
    let rig = std::fs::read_to_string(&rig_path)
        .unwrap()
        .replace("viewed_at_d = 2.0", "viewed_at_d = 1.5");
    std::fs::write(&rig_path, rig).unwrap();
    let text = refused_run();
    assert!(text.contains("rendered for pixels of 1.1 arcmin"), "{text}");
}

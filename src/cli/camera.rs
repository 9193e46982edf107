//! `accom camera list` and `accom camera test --rig FILE`: find the capture device and
//! check, before a session, that it records at its rate without drops.

use std::path::PathBuf;

use clap::{Args, Subcommand};

use accom::hardware::camera::capture::rehearse;
use accom::hardware::rig::Rig;
use accom::session::live_rig::{CameraPlan, open_grabber};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct CameraArgs {
    #[command(subcommand)]
    action: CameraAction,
}

#[derive(Debug, Subcommand)]
enum CameraAction {
    /// List the V4L2 capture devices (needs the `v4l2` feature).
    List,
    /// Record the rig's camera for a while as a session would, then print the frame
    /// rate, the interval statistics, drops and the disk a session would take.
    Test {
        #[command(flatten)]
        check: super::DeviceCheck,
        /// Keep the frames here (default: a temporary directory, removed afterwards).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

pub(super) fn run(args: CameraArgs) -> Result<(), CliError> {
    match args.action {
        CameraAction::List => list(),
        CameraAction::Test { check, out } => test(&check.rig, check.seconds, out),
    }
}

#[cfg(feature = "v4l2")]
fn list() -> Result<(), CliError> {
    let devices = accom::hardware::camera::v4l2::list_devices();
    if devices.is_empty() {
        return Err(CliError::failed(
            "no V4L2 capture device found; check that the capture card is plugged in (`ls /dev/video*`)",
        ));
    }
    for (path, card) in devices {
        println!("{}\t{card}", path.display());
    }
    Ok(())
}

#[cfg(not(feature = "v4l2"))]
fn list() -> Result<(), CliError> {
    Err(CliError::failed(
        "this accom was built without the `v4l2` feature; rebuild with `cargo build --release \
         --features v4l2` (needs apt package libclang1-14)",
    ))
}

fn test(rig_path: &std::path::Path, seconds: f64, out: Option<PathBuf>) -> Result<(), CliError> {
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(CliError::bad_input("--seconds must be positive"));
    }
    let rig = Rig::load(rig_path)?;
    let camera = rig
        .camera
        .as_ref()
        .ok_or_else(|| CliError::bad_input(format!("{}: no [camera] table", rig_path.display())))?;
    let CameraPlan::Live(live) = CameraPlan::of(&camera.source) else {
        return Err(CliError::bad_input(format!(
            "{}: the camera is simulated (source = \"sim\"); `camera test` checks a device or a clip",
            rig_path.display()
        )));
    };
    let keep = out.is_some();
    let dir = match out {
        Some(dir) => {
            if dir.exists() && std::fs::read_dir(&dir).is_ok_and(|mut d| d.next().is_some()) {
                return Err(CliError::bad_input(format!(
                    "{} is not empty; give a new directory",
                    dir.display()
                )));
            }
            dir
        }
        None => std::env::temp_dir().join(format!("accom-camera-test-{}", std::process::id())),
    };
    let (grabber, device, facts) =
        open_grabber(&live, camera.fps).map_err(super::run::session_error)?;
    say!("recording {device} for {seconds} s into {}", dir.display());
    for (key, value) in &facts {
        say!("  {key}: {value}");
    }
    let bar = indicatif::ProgressBar::new((seconds * 10.0) as u64);
    let interrupt = super::interrupt_flag();
    let report = rehearse(
        grabber,
        &device,
        &dir,
        camera.compression,
        seconds,
        &interrupt,
        &mut |s| bar.set_position((s * 10.0) as u64),
    )
    .map_err(super::run::session_error);
    bar.finish_and_clear();
    if !keep {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let report = report?;
    let c = &report.counts;
    let rate = 1e3 / report.interval_mean_ms;
    println!(
        "frames recorded: {} in {:.2} s ({rate:.3} frames/s)",
        c.frames_on_disk, report.seconds
    );
    println!(
        "interval: mean {:.3} ms, SD {:.3} ms, max {:.3} ms",
        report.interval_mean_ms, report.interval_sd_ms, report.interval_max_ms
    );
    println!("dropped: {}", c.dropped);
    if c.dequeue_stamped > 0 {
        println!(
            "stamped when dequeued: {} (the driver's timestamps are not on the monotonic clock)",
            c.dequeue_stamped
        );
    }
    let per_20_min_gb = report.bytes_per_frame * camera.fps * 1200.0 / 1e9;
    println!(
        "disk: {:.1} KB per frame, {per_20_min_gb:.2} GB per 20 minutes at {} frames/s",
        report.bytes_per_frame / 1e3,
        camera.fps
    );
    if c.dropped > 0 {
        return Err(CliError::failed(format!(
            "{} frames were dropped; a session would journal them (check the disk, the CPU load and the cable)",
            c.dropped
        )));
    }
    Ok(())
}

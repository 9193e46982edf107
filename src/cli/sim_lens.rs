//! `accom sim-lens`: the Lens Driver 4 emulator as a process, so `accom lens` (or any
//! other client) can be tried exactly as against a real driver.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Args;

use accom::hardware::sim::{EmulatorConfig, LensEmulator};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct SimLensArgs {
    /// Where the emulated port appears (a symlink to the pseudo-terminal).
    #[arg(long, default_value = "/tmp/accom-lens")]
    link: PathBuf,
    /// Firmware type to report: A encodes focal power as (D + 5)·200, B/C/E/F as D·200.
    #[arg(long, default_value = "A")]
    firmware_type: char,
    /// Emulate a lens without temperature sensor and EEPROM (current mode only).
    #[arg(long)]
    no_sensor: bool,
}

pub(super) fn run(args: SimLensArgs) -> Result<(), CliError> {
    if !args.firmware_type.is_ascii_uppercase() {
        return Err(CliError::bad_input(format!(
            "--firmware-type must be one letter A–Z, got {:?}",
            args.firmware_type
        )));
    }
    let config = EmulatorConfig {
        firmware_type: args.firmware_type as u8,
        has_temperature_sensor: !args.no_sensor,
        ..EmulatorConfig::default()
    };
    let interrupted = super::interrupt_flag();
    let emulator = LensEmulator::spawn_at(config, &args.link).map_err(|e| {
        let message = format!("cannot start the emulator at {}: {e}", args.link.display());
        if e.kind() == std::io::ErrorKind::AlreadyExists {
            CliError::bad_input(message)
        } else {
            CliError::failed(message)
        }
    })?;
    println!(
        "Lens Driver 4 emulator on {}",
        emulator.port_path().display()
    );
    println!(
        "try: accom lens --port {} info   (Ctrl-C stops)",
        emulator.port_path().display()
    );
    while !interrupted.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}

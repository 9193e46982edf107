//! `accom lens --port PATH info|get|temperature|set-power D|set-current MA|safe`

use std::path::PathBuf;
use std::sync::atomic::Ordering;

use clap::{Args, Subcommand};

use accom::hardware::optotune::{DriverConfig, Optotune};
use accom::hardware::rig::{CalibratedLens, LensDrive, LensPort, Rig};

use super::CliError;

#[derive(Debug, Args)]
pub(super) struct LensArgs {
    /// Serial port of the Lens Driver 4 (default: the rig file's port). Before or after
    /// the action (`lens --port P info` or `lens info --port P`).
    #[arg(long, global = true)]
    port: Option<String>,
    /// Rig file: speak in stimulus distances through the rig's optical chain.
    #[arg(long, global = true)]
    rig: Option<PathBuf>,
    #[command(subcommand)]
    action: LensAction,
}

#[derive(Debug, Subcommand)]
enum LensAction {
    /// Firmware, serial number, max current, mode, temperature and status flags.
    Info,
    /// The power or current the lens is driven at now.
    Get,
    /// Lens temperature in °C.
    Temperature,
    /// Set focal power in D (with --rig: the stimulus distance in D). The lens stays there.
    SetPower {
        /// Focal power (D), or the stimulus distance (D) with --rig.
        #[arg(allow_negative_numbers = true)]
        power_d: f64,
    },
    /// Drive a DC current in mA. The lens stays there.
    SetCurrent {
        /// Current (mA), within the driver's limits.
        #[arg(allow_negative_numbers = true)]
        current_ma: f64,
    },
    /// Current mode at 0 mA.
    Safe,
}

pub(super) fn run(args: LensArgs) -> Result<(), CliError> {
    let rig = args.rig.as_deref().map(Rig::load).transpose()?;
    let port = match (&args.port, &rig) {
        (Some(port), _) => port.clone(),
        (None, Some(rig)) => match &rig.lens.port {
            LensPort::Serial(port) => port.clone(),
            LensPort::Simulated => {
                return Err(CliError::bad_input(
                    "this rig's lens is simulated (port = \"sim\"); start `accom sim-lens` and \
                     pass its port with --port",
                ));
            }
        },
        (None, None) => {
            return Err(CliError::bad_input(
                "say which port: --port PATH (e.g. /dev/ttyACM0), or --rig FILE",
            ));
        }
    };
    let config = rig
        .as_ref()
        .map(|r| r.lens.driver.clone())
        .unwrap_or_else(DriverConfig::default);
    let interrupted = super::interrupt_flag();
    let mut driver = Optotune::open(&port, config)?;
    // Reading commands leave the lens as it was; sets leave it where they put it.
    driver.leave_as_is_on_drop();
    let result = act(&mut driver, rig.as_ref(), &args.action);
    if interrupted.load(Ordering::SeqCst) {
        driver.go_to_safe_state()?;
        return Err(CliError::failed("interrupted: the lens is at 0 mA"));
    }
    if result.is_err()
        && matches!(
            args.action,
            LensAction::SetPower { .. } | LensAction::SetCurrent { .. }
        )
    {
        // A failed set leaves the lens in an unknown state: make it safe if it answers.
        let _ = driver.go_to_safe_state();
    }
    result
}

fn act(driver: &mut Optotune, rig: Option<&Rig>, action: &LensAction) -> Result<(), CliError> {
    match action {
        LensAction::Info => {
            let info = driver.info().clone();
            println!("firmware type     {}", info.firmware_type);
            println!(
                "firmware version  {} (branch {})",
                info.firmware_version, info.firmware_branch
            );
            println!("part number       {}", info.part_number);
            println!("device id         {}", info.device_id);
            println!("lens serial       {}", info.lens_serial);
            println!("max current       {:.2} mA", info.max_current_ma);
            println!(
                "current limits    {:.2} to {:.2} mA",
                info.lower_limit_ma, info.upper_limit_ma
            );
            println!("mode              {}", driver.mode_name()?);
            print_temperature(driver)?;
            let status = driver.status()?;
            let flags = status.flags();
            println!(
                "status            {}",
                if flags.is_empty() {
                    "ok".to_string()
                } else {
                    flags.join("; ")
                }
            );
        }
        LensAction::Get => {
            let mode = driver.mode_name()?;
            println!("mode              {mode}");
            println!("current           {:.2} mA", driver.current_ma()?);
            if mode == "focal power" {
                let power_d = driver.focal_power_d()?;
                println!("focal power       {power_d:.3} D");
                if let Some(rig) = rig {
                    println!("stimulus at       {:.3} D", rig.chain.demand_d(power_d));
                }
            }
        }
        LensAction::Temperature => print_temperature(driver)?,
        LensAction::SetPower { power_d } => match rig {
            Some(rig) => {
                let mut lens =
                    CalibratedLens::new(&mut *driver, rig.lens.drive.clone(), rig.chain.clone());
                let setting = lens.set_stimulus_d("accom lens set-power", *power_d)?;
                println!(
                    "stimulus at {:.3} D: tunable lens {:.3} D, magnification {:.4}",
                    setting.demand_d, setting.tunable_power_d, setting.magnification
                );
                if let LensDrive::CurrentCurve(_) = rig.lens.drive {
                    println!("drive current {:.2} mA", setting.reading.current_ma);
                }
            }
            None => {
                let reading = driver.set_focal_power_d(*power_d)?;
                println!(
                    "focal power {:.3} D (verified)",
                    reading.power_d.unwrap_or(*power_d)
                );
            }
        },
        LensAction::SetCurrent { current_ma } => {
            let reading = driver.set_current_ma(*current_ma)?;
            println!("current {:.2} mA (verified)", reading.current_ma);
        }
        LensAction::Safe => {
            driver.go_to_safe_state()?;
            println!("current mode, 0 mA");
        }
    }
    Ok(())
}

fn print_temperature(driver: &mut Optotune) -> Result<(), CliError> {
    match driver.lens_temperature_c()? {
        Some(t) => println!("temperature       {t:.2} °C"),
        None => println!("temperature       no sensor"),
    }
    Ok(())
}

//! The Optotune driver against the Lens Driver 4 emulator over a real pseudo-terminal.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use accom::hardware::optotune::protocol::Mode;
use accom::hardware::optotune::{DriverConfig, Optotune};
use accom::hardware::sim::{EmulatorConfig, Fault, LensEmulator};
use accom::hardware::{DeviceErrorKind, FocusLens};
use serialport::SerialPort;

fn emulator() -> LensEmulator {
    LensEmulator::spawn(EmulatorConfig::default()).expect("emulator starts")
}

fn open(emulator: &LensEmulator) -> Optotune {
    let path = emulator.port_path().to_str().unwrap();
    Optotune::open(path, DriverConfig::default()).expect("driver opens")
}

#[test]
fn info_reads_identity_and_calibration() {
    let emu = emulator();
    let driver = open(&emu);
    let info = driver.info();
    assert_eq!(info.firmware_type.0, b'A');
    assert_eq!(info.lens_serial, "AQAA1234");
    assert_eq!(info.device_id, "EMU00001");
    assert_eq!(info.firmware_version, "1.8.3055.2");
    assert!((info.max_current_ma - 292.84).abs() < 1e-9);
    assert!((info.upper_limit_ma - 292.84).abs() < 1e-9);
}

#[test]
fn every_command_works_against_the_emulator() {
    let emu = emulator();
    let mut driver = open(&emu);
    assert_eq!(driver.mode_name().unwrap(), "current (DC)");
    let reading = driver.set_current_ma(100.0).unwrap();
    assert!((reading.current_ma - 100.0).abs() < 0.1);
    assert!((driver.current_ma().unwrap() - 100.0).abs() < 0.1);
    let t = driver.lens_temperature_c().unwrap().unwrap();
    assert!((20.0..40.0).contains(&t), "temperature {t}");
    let status = driver.status().unwrap();
    assert!(status.no_temperature_limits());
    let (min, max) = driver.enter_focal_power_mode().unwrap();
    assert!(min < -5.0 && max > 5.0, "range {min}..{max}");
    assert_eq!(driver.mode_name().unwrap(), "focal power");
    driver.set_focal_power_d(3.25).unwrap();
    assert_eq!(driver.focal_power_d().unwrap(), 3.25);
    // The lens settles to the power within ~15 ms.
    std::thread::sleep(Duration::from_millis(20));
    let state = emu.state();
    assert!(
        (state.power_d - 3.25).abs() < 0.02,
        "lens at {}",
        state.power_d
    );
    driver.go_to_safe_state().unwrap();
    assert_eq!(driver.current_ma().unwrap(), 0.0);
    assert_eq!(emu.state().mode_number, 1);
}

#[test]
fn out_of_range_requests_are_refused_before_sending() {
    let emu = emulator();
    let mut driver = open(&emu);
    let err = driver.set_current_ma(400.0).unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::OutOfRange);
    assert!(err.to_string().contains("400"), "{err}");
    let err = driver.set_focal_power_d(40.0).unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::OutOfRange);
    let err = driver.set_focal_power_d(f64::NAN).unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::OutOfRange);
}

#[test]
fn type_b_firmware_uses_signed_focal_power_encoding() {
    let emu = LensEmulator::spawn(EmulatorConfig {
        firmware_type: b'B',
        ..EmulatorConfig::default()
    })
    .unwrap();
    let mut driver = open(&emu);
    driver.set_power_d(-2.5).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    assert!((emu.state().power_d + 2.5).abs() < 0.02);
}

#[test]
fn dropped_reply_is_a_timeout_within_the_deadline_and_retried_once() {
    let emu = emulator();
    let mut driver = open(&emu);
    // One dropped reply: the read is retried and succeeds.
    emu.inject(Fault::DropNextReply);
    assert!(driver.lens_temperature_c().unwrap().is_some());
    // Both attempts lose their reply: a timeout error, within two deadlines.
    emu.inject(Fault::DropNextReply);
    emu.inject(Fault::DropNextReply);
    let started = Instant::now();
    let err = driver.lens_temperature_c().unwrap_err();
    let elapsed = started.elapsed();
    assert_eq!(err.kind(), DeviceErrorKind::Timeout, "{err}");
    let timeout = DriverConfig::default().timeout;
    assert!(elapsed >= timeout, "gave up after {elapsed:?}");
    assert!(
        elapsed < 3 * timeout + Duration::from_millis(100),
        "took {elapsed:?}"
    );
    // And the driver is usable afterwards.
    assert_eq!(driver.current_ma().unwrap(), 0.0);
}

#[test]
fn corrupted_reply_is_a_crc_error_and_reads_are_retried() {
    let emu = emulator();
    let mut driver = open(&emu);
    emu.inject(Fault::CorruptNextReply { byte: 3 });
    assert!(driver.lens_temperature_c().unwrap().is_some());
    // A set is verified by read-back, so a corrupted read-back is retried too.
    emu.inject(Fault::CorruptNextReply { byte: 1 });
    driver.set_current_ma(50.0).unwrap();
}

#[test]
fn slow_reply_times_out_and_the_late_bytes_do_not_confuse_the_next_command() {
    let emu = emulator();
    let mut driver = open(&emu);
    emu.inject(Fault::SlowNextReply(Duration::from_millis(250)));
    // The first attempt times out at 200 ms, the retry gets a good answer.
    assert!(driver.current_ma().is_ok());
    assert!(driver.lens_temperature_c().unwrap().is_some());
    assert_eq!(driver.current_ma().unwrap(), 0.0);
}

#[test]
fn garbage_on_the_line_is_drained() {
    let emu = emulator();
    let mut driver = open(&emu);
    emu.inject(Fault::Garbage(b"\x00\xFFgarbage\r\n\x0A".to_vec()));
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(driver.current_ma().unwrap(), 0.0);
    assert_eq!(driver.mode_name().unwrap(), "current (DC)");
}

#[test]
fn replies_containing_line_end_bytes_parse() {
    let emu = emulator();
    let mut driver = open(&emu);
    // Code 0x0A0D = 2573 → 184.0 mA at 292.84 mA full scale: both data bytes are line ends.
    let current_ma = 2573.0 * 292.84 / 4095.0;
    let reading = driver.set_current_ma(current_ma).unwrap();
    assert!((reading.current_ma - current_ma).abs() < 1e-9);
    // Sweep many codes so replies whose CRC bytes are 0x0A or 0x0D are read too.
    for code in (0..4095).step_by(37) {
        let ma = f64::from(code) * 292.84 / 4095.0;
        let back = driver.set_current_ma(ma).unwrap();
        assert!((back.current_ma - ma).abs() < 1e-9);
    }
}

#[test]
fn disconnect_mid_command_is_no_device_and_the_next_command_after_reconnect_works() {
    let emu = emulator();
    let mut driver = open(&emu);
    driver.set_current_ma(20.0).unwrap();
    emu.inject(Fault::Disconnect);
    std::thread::sleep(Duration::from_millis(60));
    let err = driver.current_ma().unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::NoDevice, "{err}");
    // While unplugged, the next command fails fast with NoDevice as well.
    let err = driver.current_ma().unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::NoDevice, "{err}");
    emu.reconnect().unwrap();
    driver.set_current_ma(30.0).unwrap();
    assert!((driver.current_ma().unwrap() - 30.0).abs() < 0.1);
}

#[test]
fn command_damaged_on_the_way_is_answered_with_a_crc_error_and_recovered() {
    for legacy_nack in [false, true] {
        let emu = LensEmulator::spawn(EmulatorConfig {
            legacy_nack,
            ..EmulatorConfig::default()
        })
        .unwrap();
        let mut driver = open(&emu);
        // A read: the E1 (or N) reply is retried.
        emu.inject(Fault::CorruptNextCommand);
        assert_eq!(driver.current_ma().unwrap(), 0.0);
        // A set, which has no reply of its own: its unsolicited E1 comes before the
        // read-back's reply; the set is sent again and verified.
        emu.inject(Fault::CorruptNextCommand);
        driver.set_current_ma(42.0).unwrap();
        assert!((emu.state().current_ma - 42.0).abs() < 0.1);
        assert!((driver.current_ma().unwrap() - 42.0).abs() < 0.1);
    }
}

#[test]
fn disconnect_while_waiting_for_a_reply_is_no_device_before_the_deadline() {
    let emu = emulator();
    let mut driver = open(&emu);
    emu.inject(Fault::DropNextReply);
    let started = Instant::now();
    let err = std::thread::scope(|scope| {
        scope.spawn(|| {
            std::thread::sleep(Duration::from_millis(40));
            emu.inject(Fault::Disconnect);
        });
        driver.lens_temperature_c().unwrap_err()
    });
    assert_eq!(err.kind(), DeviceErrorKind::NoDevice, "{err}");
    assert!(
        started.elapsed() < DriverConfig::default().timeout,
        "{:?}",
        started.elapsed()
    );
    emu.reconnect().unwrap();
    assert!(driver.lens_temperature_c().unwrap().is_some());
}

/// Firmware without `TCA` answers it "not recognised" (the driver's typed E3): the driver
/// asks the older `TA` instead; any other failure is not taken for that answer.
#[test]
fn firmware_without_tca_is_read_through_ta() {
    let emu = LensEmulator::spawn(EmulatorConfig {
        legacy_temperature_only: true,
        ..EmulatorConfig::default()
    })
    .unwrap();
    let mut driver = open(&emu);
    let t = driver.lens_temperature_c().unwrap().unwrap();
    assert!((20.0..40.0).contains(&t), "temperature {t}");
    let emu = LensEmulator::spawn(EmulatorConfig {
        legacy_temperature_only: true,
        has_temperature_sensor: false,
        ..EmulatorConfig::default()
    })
    .unwrap();
    assert_eq!(open(&emu).lens_temperature_c().unwrap(), None);
}

#[test]
fn lens_without_eeprom_refuses_focal_power_mode_with_advice() {
    let emu = LensEmulator::spawn(EmulatorConfig {
        has_temperature_sensor: false,
        ..EmulatorConfig::default()
    })
    .unwrap();
    let mut driver = open(&emu);
    assert_eq!(driver.lens_temperature_c().unwrap(), None);
    let err = driver.set_focal_power_d(1.0).unwrap_err();
    assert_eq!(err.kind(), DeviceErrorKind::Protocol);
    assert!(err.to_string().contains("current"), "{err}");
}

#[test]
fn dropping_the_driver_leaves_the_lens_safe() {
    let emu = emulator();
    {
        let mut driver = open(&emu);
        driver.set_focal_power_d(4.0).unwrap();
        assert_eq!(emu.state().mode_number, Mode::FocalPower.number());
    }
    let state = emu.state();
    assert_eq!(state.mode_number, 1);
    assert_eq!(state.current_ma, 0.0);
}

#[test]
fn a_lens_made_safe_is_not_driven_again_on_drop_until_it_is_set() {
    let emu = emulator();
    let exchanges: Arc<Mutex<Vec<String>>> = Arc::default();
    let sink = Arc::clone(&exchanges);
    {
        let mut driver = open(&emu);
        driver.set_exchange_hook(Box::new(move |x| {
            sink.lock().unwrap().push(x.command.to_string())
        }));
        driver.set_focal_power_d(4.0).unwrap();
        driver.go_to_safe_state().unwrap();
        let after_safe = exchanges.lock().unwrap().len();
        driver.set_current_ma(30.0).unwrap();
        driver.go_to_safe_state().unwrap();
        assert!(exchanges.lock().unwrap().len() > after_safe);
        let before_drop = exchanges.lock().unwrap().len();
        drop(driver);
        assert_eq!(exchanges.lock().unwrap().len(), before_drop);
    }
    assert_eq!(emu.state().current_ma, 0.0);
    // Driven after being made safe: the drop makes it safe again.
    {
        let mut driver = open(&emu);
        driver.go_to_safe_state().unwrap();
        driver.set_current_ma(30.0).unwrap();
    }
    assert_eq!(emu.state().current_ma, 0.0);
}

#[test]
fn leave_as_is_keeps_the_power_after_drop() {
    let emu = emulator();
    {
        let mut driver = open(&emu);
        driver.set_focal_power_d(4.0).unwrap();
        driver.leave_as_is_on_drop();
    }
    assert_eq!(emu.state().mode_number, Mode::FocalPower.number());
}

#[test]
fn every_exchange_reaches_the_hook() {
    let emu = emulator();
    let mut driver = open(&emu);
    /// Command name, reply length, error.
    type Logged = (String, usize, Option<String>);
    let log: Arc<Mutex<Vec<Logged>>> = Arc::default();
    let sink = Arc::clone(&log);
    driver.set_exchange_hook(Box::new(move |x| {
        sink.lock()
            .unwrap()
            .push((x.command.to_string(), x.reply.len(), x.error.clone()))
    }));
    driver.set_current_ma(10.0).unwrap();
    let log = log.lock().unwrap();
    let names: Vec<&str> = log.iter().map(|(n, _, _)| n.as_str()).collect();
    assert_eq!(names, ["Aw", "Ar"]);
    assert_eq!(log[0].1, 0);
    assert_eq!(log[1].1, 7);
}

#[test]
fn not_an_optotune_driver_is_said_so() {
    // A port that answers nothing: the master end of a pty nobody serves.
    let (_master, slave) = serialport::TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    let err = match Optotune::open(
        &path,
        DriverConfig {
            timeout: Duration::from_millis(50),
            ..DriverConfig::default()
        },
    ) {
        Ok(_) => panic!("opened a port with no driver behind it"),
        Err(e) => e,
    };
    assert!(
        err.to_string().contains("does not answer like an Optotune"),
        "{err}"
    );
}

#[test]
fn missing_port_is_no_device_with_advice() {
    let err = match Optotune::open("/dev/does-not-exist-accom", DriverConfig::default()) {
        Ok(_) => panic!("opened a missing port"),
        Err(e) => e,
    };
    assert_eq!(err.kind(), DeviceErrorKind::NoDevice);
    assert!(err.to_string().contains("no such port"), "{err}");
}

/// A power the rig's measured current curve cannot reach is refused with that curve's
/// range (at the lens's temperature), not the optical chain's wider one.
#[test]
fn an_off_curve_power_is_refused_with_the_curves_range() {
    use accom::hardware::DeviceError;
    use accom::hardware::rig::{CalibratedLens, CurrentCurve, LensDrive};
    use accom::optics::chain::OpticalChain;
    let emu = emulator();
    let curve = CurrentCurve::new(vec![(0.0, 0.0), (100.0, 5.0)], 30.0, 0.0).unwrap();
    let chain = OpticalChain {
        screen_distance_m: 1.0,
        tunable_distance_m: 0.0,
        tunable_range_d: (-10.0, 10.0),
        fixed_lenses: vec![],
    };
    let mut lens = CalibratedLens::new(open(&emu), LensDrive::CurrentCurve(curve), chain);
    assert!((lens.set_power_d(2.5).unwrap() - 2.5).abs() < 0.01);
    match lens.set_power_d(8.0).unwrap_err() {
        DeviceError::OutOfRange {
            value, min, max, ..
        } => assert_eq!((value, min, max), (8.0, 0.0, 5.0)),
        other => panic!("{other}"),
    }
}

//! Optotune Lens Driver 4 over a serial port.
//!
//! Replies are read by their fixed length under a deadline, never by line; stale input
//! is drained before each command; reads that are safe to repeat are retried once after
//! the line has gone quiet; every set is verified by reading it back; every exchange is
//! reported to an optional hook (the session journal) and to `tracing`. When the driver
//! is dropped the lens goes to 0 mA if the port still answers, unless it was last put
//! there already or the caller asked to leave it as it is
//! ([`Optotune::leave_as_is_on_drop`]).
//!
//! One file past 600 lines: the serial exchange with the driver — deadlines, retries,
//! verification, the safe state on drop. The bytes of each command are `protocol.rs`.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use serialport::{ClearBuffer, SerialPort};

use super::protocol::{
    Command, CurrentScale, DriverErrorId, FirmwareType, Mode, ProtocolError, Reply, Status,
    celsius_to_raw, mode_number_name, raw_to_celsius, reply_len_given_first_byte,
};
use crate::hardware::{DeviceError, FocusLens};

const DEVICE: &str = "Optotune Lens Driver 4";
const BAUD: u32 = 115_200;

/// How the driver talks to the port.
#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// Deadline of one attempt of one command (write + complete reply).
    pub timeout: Duration,
    /// Temperature limits sent before entering focal-power mode (upper, lower), in °C.
    /// A narrower window gives a wider guaranteed focal-power range.
    pub temperature_limits_c: (f64, f64),
    /// How long the line must stay quiet before a retry, so a late reply is not taken
    /// for the answer to the retried command.
    pub quiet_before_retry: Duration,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            timeout: Duration::from_millis(200),
            temperature_limits_c: (45.0, 15.0),
            quiet_before_retry: Duration::from_millis(10),
        }
    }
}

/// What the driver reports about itself when it is opened.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceInfo {
    pub firmware_type: FirmwareType,
    pub firmware_version: String,
    pub firmware_branch: u8,
    pub part_number: String,
    pub device_id: String,
    pub lens_serial: String,
    /// Output current at code 4095, read from the driver (`CrMA`), not assumed.
    pub max_current_ma: f64,
    /// Software current limits (read only: they live in EEPROM).
    pub upper_limit_ma: f64,
    pub lower_limit_ma: f64,
}

/// One command and its reply, as the journal records it.
#[derive(Debug, Clone)]
pub struct LensExchange<'a> {
    pub command: &'static str,
    pub sent: &'a [u8],
    pub reply: &'a [u8],
    /// Stale bytes drained before the command was sent.
    pub drained: usize,
    pub attempt: u8,
    pub started: Instant,
    pub round_trip: Duration,
    /// `None` on success, otherwise what went wrong.
    pub error: Option<String>,
}

/// Called for every exchange; the session runner turns these into journal events.
pub type ExchangeHook = Box<dyn FnMut(&LensExchange<'_>) + Send>;

/// The state of the drive after a verified set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveReading {
    pub current_ma: f64,
    /// Focal power the driver holds, in focal-power mode.
    pub power_d: Option<f64>,
}

/// A Lens Driver 4 on a serial port.
pub struct Optotune {
    port: Option<Box<dyn SerialPort>>,
    path: Option<String>,
    config: DriverConfig,
    info: DeviceInfo,
    scale: CurrentScale,
    mode: Option<Mode>,
    /// Guaranteed focal-power range reported on entering focal-power mode (min, max).
    focal_range_d: Option<(f64, f64)>,
    hook: Option<ExchangeHook>,
    safe_on_drop: bool,
    /// The last drive was a verified safe state: dropping need not repeat it (and put
    /// exchanges in a session journal after its end).
    known_safe: bool,
}

/// What a single attempt failed with, before it becomes a [`DeviceError`].
enum Failure {
    Timeout { received: usize },
    Gone(String),
    Protocol(ProtocolError),
}

impl Failure {
    fn is_retryable(&self) -> bool {
        match self {
            Failure::Timeout { .. } => true,
            Failure::Gone(_) => false,
            Failure::Protocol(ProtocolError::Driver(id)) => *id == DriverErrorId::CrcFailed,
            Failure::Protocol(_) => true,
        }
    }
}

fn open_port(path: &str, timeout: Duration) -> Result<Box<dyn SerialPort>, DeviceError> {
    serialport::new(path, BAUD)
        .timeout(timeout)
        .open()
        .map_err(|e| {
            let text = e.to_string();
            let lower = text.to_lowercase();
            let reason = if lower.contains("no such file") || lower.contains("not found") {
                format!("no such port {path}; list ports with `ls /dev/ttyACM* /dev/serial/by-id/`")
            } else if lower.contains("permission denied") {
                format!(
                    "permission denied on {path}; add your user to the `dialout` group \
                     (`sudo usermod -aG dialout $USER`, then log in again)"
                )
            } else if lower.contains("busy") || lower.contains("exclusive lock") {
                format!("{path} is busy: another program has it open; close it and try again")
            } else {
                format!("cannot open {path}: {text}")
            };
            DeviceError::NoDevice {
                device: DEVICE.into(),
                attempted: format!("opening {path}"),
                reason,
            }
        })
}

fn ascii(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '.' })
        .collect()
}

impl Optotune {
    /// Opens the driver at `path` (e.g. `/dev/ttyACM0`) and reads what it is.
    ///
    /// Opening does not send the `Start` handshake, because it resets the current: a lens
    /// held at a power by an earlier command stays there until told otherwise.
    pub fn open(path: &str, config: DriverConfig) -> Result<Self, DeviceError> {
        let port = open_port(path, config.timeout)?;
        Self::with_port(port, Some(path.to_string()), config)
    }

    /// Uses an already open port (tests, or ports opened by other means).
    fn with_port(
        port: Box<dyn SerialPort>,
        path: Option<String>,
        config: DriverConfig,
    ) -> Result<Self, DeviceError> {
        let mut driver = Optotune {
            port: Some(port),
            path,
            config,
            info: DeviceInfo {
                firmware_type: FirmwareType(b'?'),
                firmware_version: String::new(),
                firmware_branch: 0,
                part_number: String::new(),
                device_id: String::new(),
                lens_serial: String::new(),
                max_current_ma: 0.0,
                upper_limit_ma: 0.0,
                lower_limit_ma: 0.0,
            },
            scale: CurrentScale { max_ma: 1.0 },
            mode: None,
            focal_range_d: None,
            hook: None,
            // Nothing has been driven yet; identification must not touch the lens.
            safe_on_drop: false,
            known_safe: false,
        };
        driver.identify()?;
        driver.safe_on_drop = true;
        Ok(driver)
    }

    fn identify(&mut self) -> Result<(), DeviceError> {
        let firmware_type = match self.exchange(Command::FirmwareType) {
            Ok(Reply::FirmwareType(t)) => t,
            Ok(other) => return Err(self.protocol_error("identifying", format!("{other:?}"))),
            Err(e @ DeviceError::NoDevice { .. }) => return Err(e),
            Err(e) => {
                return Err(DeviceError::Protocol {
                    device: DEVICE.into(),
                    attempted: format!("identifying {}", self.port_label()),
                    problem: format!(
                        "this does not answer like an Optotune Lens Driver 4 ({e}); \
                         check the port, and that the driver is powered"
                    ),
                });
            }
        };
        self.info.firmware_type = firmware_type;
        if let Reply::FirmwareVersion {
            major,
            minor,
            build,
            revision,
        } = self.exchange(Command::FirmwareVersion)?
        {
            self.info.firmware_version = format!("{major}.{minor}.{build}.{revision}");
        }
        if let Reply::FirmwareBranch(branch) = self.exchange(Command::FirmwareBranch)? {
            self.info.firmware_branch = branch;
        }
        if let Reply::PartNumber(p) = self.exchange(Command::PartNumber)? {
            self.info.part_number = format!("{:02X}{:02X}{:02X}", p[0], p[1], p[2]);
        }
        if let Reply::DeviceId(id) = self.exchange(Command::DeviceId)? {
            self.info.device_id = ascii(&id);
        }
        if let Reply::SerialNumber(sn) = self.exchange(Command::SerialNumber)? {
            self.info.lens_serial = ascii(&sn);
        }
        if let Reply::MaxCurrent(raw) = self.exchange(Command::GetMaxCurrent)? {
            if raw <= 0 {
                return Err(self.protocol_error(
                    "reading the calibrated maximum current",
                    format!("CrMA reported {raw}, which cannot be a current calibration"),
                ));
            }
            self.scale = CurrentScale::from_raw(raw);
            self.info.max_current_ma = self.scale.max_ma;
        }
        if let Reply::UpperCurrentLimit(code) = self.exchange(Command::GetUpperCurrentLimit)? {
            self.info.upper_limit_ma = self.scale.code_to_ma(code);
        }
        if let Reply::LowerCurrentLimit(code) = self.exchange(Command::GetLowerCurrentLimit)? {
            self.info.lower_limit_ma = self.scale.code_to_ma(code);
        }
        self.mode_number()?;
        Ok(())
    }

    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// Attaches the hook that receives every exchange (the session journal).
    pub fn set_exchange_hook(&mut self, hook: ExchangeHook) {
        self.hook = Some(hook);
    }

    /// Leaves the lens as it is when the driver is dropped (for `accom lens set-power`,
    /// whose purpose is to leave the lens at a power).
    pub fn leave_as_is_on_drop(&mut self) {
        self.safe_on_drop = false;
    }

    fn port_label(&self) -> String {
        self.path.clone().unwrap_or_else(|| "the port".into())
    }

    fn protocol_error(&self, attempted: &str, problem: String) -> DeviceError {
        DeviceError::Protocol {
            device: DEVICE.into(),
            attempted: attempted.into(),
            problem,
        }
    }

    /// Sends a command and returns its decoded reply; repeatable reads are retried once.
    pub fn exchange(&mut self, command: Command) -> Result<Reply, DeviceError> {
        self.try_exchange(command)
            .map_err(|(failure, started)| self.device_error(command, failure, started))
    }

    /// [`LensDriver::exchange`] with the failure still typed (and when its last attempt
    /// started), for a caller that handles one of the driver's error replies.
    fn try_exchange(&mut self, command: Command) -> Result<Reply, (Failure, Instant)> {
        let attempts = if command.is_repeatable_read() { 2 } else { 1 };
        let mut attempt = 1;
        loop {
            let started = Instant::now();
            match self.attempt(command, attempt, started) {
                Ok(reply) => return Ok(reply),
                Err(failure) if attempt < attempts && failure.is_retryable() => {
                    self.wait_for_quiet_line();
                    attempt += 1;
                }
                Err(failure) => return Err((failure, started)),
            }
        }
    }

    fn device_error(&self, command: Command, failure: Failure, started: Instant) -> DeviceError {
        let attempted = format!("command {} on {}", command.name(), self.port_label());
        match failure {
            Failure::Timeout { received } => DeviceError::Timeout {
                device: DEVICE.into(),
                attempted,
                waited: started.elapsed().max(self.config.timeout),
                received,
            },
            Failure::Gone(reason) => DeviceError::NoDevice {
                device: DEVICE.into(),
                attempted,
                reason: format!(
                    "{reason}; the driver was disconnected — reconnect it, and the next \
                     command reopens the port"
                ),
            },
            Failure::Protocol(e) => DeviceError::Protocol {
                device: DEVICE.into(),
                attempted,
                problem: e.to_string(),
            },
        }
    }

    /// One try: drain, write, read the fixed-length reply under the deadline, decode.
    fn attempt(
        &mut self,
        command: Command,
        attempt: u8,
        started: Instant,
    ) -> Result<Reply, Failure> {
        let deadline = started + self.config.timeout;
        let sent = command.encode();
        let mut reply = Vec::new();
        let mut drained = 0;
        let result = self
            .ensure_port()
            .and_then(|port| {
                drained = drain(port.as_mut());
                port.write_all(&sent)
                    .and_then(|()| port.flush())
                    .map_err(|e| Failure::Gone(format!("write failed: {e}")))?;
                let Some((_, expected_len)) = command.reply_shape() else {
                    return Ok(());
                };
                read_reply(port.as_mut(), expected_len, deadline, &mut reply)
            })
            .and_then(|()| command.decode(&reply).map_err(Failure::Protocol));
        if let Err(Failure::Gone(_)) = &result {
            // The port is dead; drop it so the next command reopens it.
            self.port = None;
        }
        let error = result.as_ref().err().map(|f| match f {
            Failure::Timeout { received } => format!("timeout after {received} bytes"),
            Failure::Gone(reason) => reason.clone(),
            Failure::Protocol(e) => e.to_string(),
        });
        let exchange = LensExchange {
            command: command.name(),
            sent: &sent,
            reply: &reply,
            drained,
            attempt,
            started,
            round_trip: started.elapsed(),
            error,
        };
        tracing::debug!(
            command = exchange.command,
            attempt,
            drained,
            round_trip_us = exchange.round_trip.as_micros() as u64,
            error = exchange.error.as_deref(),
            "lens exchange"
        );
        if let Some(hook) = self.hook.as_mut() {
            hook(&exchange);
        }
        result
    }

    fn ensure_port(&mut self) -> Result<&mut Box<dyn SerialPort>, Failure> {
        if self.port.is_none() {
            let path = self
                .path
                .clone()
                .ok_or_else(|| Failure::Gone("the port is closed".into()))?;
            let port =
                open_port(&path, self.config.timeout).map_err(|e| Failure::Gone(e.to_string()))?;
            tracing::warn!(path, "reopened the lens driver's port after a disconnect");
            // The lens state is unknown after a disconnect; the caller's next set fixes it.
            self.mode = None;
            self.port = Some(port);
        }
        Ok(self.port.as_mut().expect("port was just ensured"))
    }

    /// Discards input until the line has been quiet for `quiet_before_retry` (bounded by
    /// the command timeout), so a late reply cannot be mistaken for the next one.
    fn wait_for_quiet_line(&mut self) {
        let Some(port) = self.port.as_mut() else {
            return;
        };
        let quiet = self.config.quiet_before_retry;
        let give_up = Instant::now() + self.config.timeout;
        let _ = port.set_timeout(quiet);
        let mut sink = [0u8; 64];
        while Instant::now() < give_up {
            match port.read(&mut sink) {
                Ok(n) if n > 0 => continue,
                _ => break,
            }
        }
    }

    fn mode_number(&mut self) -> Result<u8, DeviceError> {
        match self.exchange(Command::GetMode)? {
            Reply::Mode(n) => {
                self.mode = Mode::from_number(n);
                Ok(n)
            }
            other => Err(self.protocol_error("reading the mode", format!("{other:?}"))),
        }
    }

    /// The driver's operating mode, by name.
    pub fn mode_name(&mut self) -> Result<String, DeviceError> {
        self.mode_number().map(mode_number_name)
    }

    fn set_mode(&mut self, mode: Mode) -> Result<Option<(Status, i16, i16)>, DeviceError> {
        match self.exchange(Command::SetMode(mode))? {
            Reply::ModeSet { range, .. } => {
                self.mode = Some(mode);
                Ok(range)
            }
            other => {
                Err(self.protocol_error(&format!("setting {mode} mode"), format!("{other:?}")))
            }
        }
    }

    fn out_of_range(
        &self,
        attempted: String,
        value: f64,
        min: f64,
        max: f64,
        unit: &'static str,
    ) -> DeviceError {
        DeviceError::OutOfRange {
            device: DEVICE.into(),
            attempted,
            value,
            min,
            max,
            unit,
        }
    }

    /// Drives a DC current (current mode), verified by reading it back.
    pub fn set_current_ma(&mut self, current_ma: f64) -> Result<DriveReading, DeviceError> {
        let attempted = format!("setting {current_ma} mA");
        self.known_safe = false;
        let (min, max) = (self.info.lower_limit_ma, self.info.upper_limit_ma);
        if !(min - 1e-9..=max + 1e-9).contains(&current_ma) {
            return Err(self.out_of_range(attempted, current_ma, min, max, "mA"));
        }
        let code = self
            .scale
            .ma_to_code(current_ma)
            .map_err(|e| self.protocol_error(&attempted, e.to_string()))?;
        if self.mode != Some(Mode::Current) {
            self.set_mode(Mode::Current)?;
        }
        self.verified_set(
            &attempted,
            Command::SetCurrent(code),
            Command::GetCurrent,
            |r| matches!(r, Reply::Current(c) if *c == code),
        )?;
        Ok(DriveReading {
            current_ma: self.scale.code_to_ma(code),
            power_d: None,
        })
    }

    /// The DC current the driver is putting out.
    pub fn current_ma(&mut self) -> Result<f64, DeviceError> {
        match self.exchange(Command::GetCurrent)? {
            Reply::Current(code) => Ok(self.scale.code_to_ma(code)),
            other => Err(self.protocol_error("reading the current", format!("{other:?}"))),
        }
    }

    /// Sends a set (which has no reply) and reads it back; the pair is tried twice,
    /// since resending an absolute value is harmless.
    fn verified_set(
        &mut self,
        attempted: &str,
        set: Command,
        read_back: Command,
        holds: impl Fn(&Reply) -> bool,
    ) -> Result<(), DeviceError> {
        let mut last = None;
        for _ in 0..2 {
            self.exchange(set)?;
            match self.exchange(read_back) {
                Ok(reply) if holds(&reply) => return Ok(()),
                Ok(reply) => last = Some(format!("read back {reply:?} after the set")),
                Err(e @ DeviceError::NoDevice { .. }) => return Err(e),
                Err(e) => last = Some(e.to_string()),
            }
            self.wait_for_quiet_line();
        }
        Err(self.protocol_error(
            attempted,
            format!(
                "the set could not be verified: {}",
                last.unwrap_or_default()
            ),
        ))
    }

    /// Enters focal-power mode (temperature limits first) and returns the guaranteed
    /// range (min, max) in dioptres.
    pub fn enter_focal_power_mode(&mut self) -> Result<(f64, f64), DeviceError> {
        let attempted = "entering focal-power mode";
        let (upper_c, lower_c) = self.config.temperature_limits_c;
        let limits = celsius_to_raw(upper_c)
            .and_then(|upper| celsius_to_raw(lower_c).map(|lower| (upper, lower)))
            .map_err(|e| self.protocol_error(attempted, e.to_string()))?;
        let command = Command::SetTemperatureLimits {
            upper: limits.0,
            lower: limits.1,
        };
        if let Reply::TemperatureLimits { status, .. } = self.exchange(command)? {
            self.check_status(attempted, status)?;
        }
        let Some((status, max_code, min_code)) = self.set_mode(Mode::FocalPower)? else {
            return Err(self.protocol_error(attempted, "MwCA acknowledged without a range".into()));
        };
        self.check_status(attempted, status)?;
        let fw = self.info.firmware_type;
        let range = (fw.code_to_power(min_code), fw.code_to_power(max_code));
        self.focal_range_d = Some(range);
        Ok(range)
    }

    fn check_status(&self, attempted: &str, status: Status) -> Result<(), DeviceError> {
        const FATAL: u8 = 0b0000_0011; // hardware missing, no or faulty EEPROM
        if status.0[0] & FATAL != 0 || status.lens_incompatible() {
            return Err(self.protocol_error(
                attempted,
                format!(
                    "the driver reports: {}; focal-power mode needs a lens with valid EEPROM \
                     data — use current mode with a measured current→power curve instead",
                    status.flags().join(", ")
                ),
            ));
        }
        Ok(())
    }

    /// Sets the focal power (focal-power mode, entered if needed), verified by read-back.
    pub fn set_focal_power_d(&mut self, power_d: f64) -> Result<DriveReading, DeviceError> {
        let attempted = format!("setting focal power {power_d} D");
        self.known_safe = false;
        let (min, max) = match (self.mode, self.focal_range_d) {
            (Some(Mode::FocalPower), Some(range)) => range,
            _ => self.enter_focal_power_mode()?,
        };
        if !power_d.is_finite() || power_d < min - 1e-9 || power_d > max + 1e-9 {
            return Err(self.out_of_range(attempted, power_d, min, max, "D"));
        }
        let fw = self.info.firmware_type;
        let code = fw
            .power_to_code(power_d)
            .map_err(|e| self.protocol_error(&attempted, e.to_string()))?;
        self.verified_set(
            &attempted,
            Command::SetFocalPower(code),
            Command::GetFocalPower,
            |r| matches!(r, Reply::FocalPower(c) if *c == code),
        )?;
        Ok(DriveReading {
            current_ma: f64::NAN,
            power_d: Some(fw.code_to_power(code)),
        })
    }

    /// The focal power the driver holds (meaningful in focal-power mode).
    pub fn focal_power_d(&mut self) -> Result<f64, DeviceError> {
        match self.exchange(Command::GetFocalPower)? {
            Reply::FocalPower(code) => Ok(self.info.firmware_type.code_to_power(code)),
            other => Err(self.protocol_error("reading the focal power", format!("{other:?}"))),
        }
    }

    /// Lens temperature in °C, `None` when no sensor is attached. Falls back to the older
    /// `TA` command on firmware without `TCA`.
    pub fn lens_temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        match self.try_exchange(Command::Temperature) {
            Ok(Reply::Temperature(super::protocol::NO_SENSOR_RAW)) => Ok(None),
            Ok(Reply::Temperature(raw)) => Ok(Some(raw_to_celsius(raw))),
            Ok(other) => Err(self.protocol_error("reading the temperature", format!("{other:?}"))),
            Err((
                Failure::Protocol(ProtocolError::Driver(
                    DriverErrorId::NotInThisFirmware | DriverErrorId::NotRecognised,
                )),
                _,
            )) => match self.exchange(Command::TemperatureLegacy)? {
                Reply::TemperatureLegacy { status: 0, raw } => Ok(Some(raw_to_celsius(raw))),
                Reply::TemperatureLegacy { .. } => Ok(None),
                other => Err(self.protocol_error("reading the temperature", format!("{other:?}"))),
            },
            Err((failure, started)) => {
                Err(self.device_error(Command::Temperature, failure, started))
            }
        }
    }

    pub fn status(&mut self) -> Result<Status, DeviceError> {
        match self.exchange(Command::Status)? {
            Reply::Status(status) => Ok(status),
            other => Err(self.protocol_error("reading the status", format!("{other:?}"))),
        }
    }

    /// Current mode, 0 mA, verified.
    pub fn go_to_safe_state(&mut self) -> Result<(), DeviceError> {
        if self.mode != Some(Mode::Current) {
            self.set_mode(Mode::Current)?;
        }
        self.verified_set(
            "going to the safe state (0 mA)",
            Command::SetCurrent(0),
            Command::GetCurrent,
            |r| matches!(r, Reply::Current(0)),
        )?;
        self.known_safe = true;
        Ok(())
    }
}

impl FocusLens for Optotune {
    fn set_power_d(&mut self, power_d: f64) -> Result<f64, DeviceError> {
        self.safe_on_drop = true;
        let reading = self.set_focal_power_d(power_d)?;
        Ok(reading.power_d.unwrap_or(power_d))
    }

    fn temperature_c(&mut self) -> Result<Option<f64>, DeviceError> {
        self.lens_temperature_c()
    }

    fn go_safe(&mut self) -> Result<(), DeviceError> {
        self.go_to_safe_state()
    }
}

impl Drop for Optotune {
    fn drop(&mut self) {
        if self.safe_on_drop
            && !self.known_safe
            && self.port.is_some()
            && let Err(e) = self.go_to_safe_state()
        {
            tracing::warn!(error = %e, "could not put the lens in its safe state");
        }
    }
}

/// Discards whatever is waiting in the input buffer, without waiting for more.
fn drain(port: &mut dyn SerialPort) -> usize {
    let waiting = port.bytes_to_read().unwrap_or(0) as usize;
    if waiting > 0 {
        let _ = port.clear(ClearBuffer::Input);
    }
    waiting
}

/// Reads one reply: the first byte decides whether it is an error reply, whose length
/// differs; then exactly that many bytes, under the deadline.
fn read_reply(
    port: &mut dyn SerialPort,
    expected_len: usize,
    deadline: Instant,
    reply: &mut Vec<u8>,
) -> Result<(), Failure> {
    reply.clear();
    reply.resize(1, 0);
    read_exact_by(port, reply, 0, deadline)?;
    let len = reply_len_given_first_byte(expected_len, reply[0]);
    reply.resize(len, 0);
    read_exact_by(port, reply, 1, deadline)
}

fn read_exact_by(
    port: &mut dyn SerialPort,
    buf: &mut [u8],
    mut filled: usize,
    deadline: Instant,
) -> Result<(), Failure> {
    while filled < buf.len() {
        let remaining = deadline.saturating_duration_since(Instant::now());
        if remaining.is_zero() {
            return Err(Failure::Timeout { received: filled });
        }
        port.set_timeout(remaining)
            .map_err(|e| Failure::Gone(e.to_string()))?;
        match port.read(&mut buf[filled..]) {
            Ok(0) => return Err(Failure::Gone("the port reported end of file".into())),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                return Err(Failure::Timeout { received: filled });
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Failure::Gone(format!("read failed: {e}"))),
        }
    }
    Ok(())
}

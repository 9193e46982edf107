//! A Lens Driver 4 emulator with an EL-10-30-like lens, speaking the real protocol over a
//! pseudo-terminal, so the driver's serial code path is what tests and the simulated rig
//! exercise.
//!
//! The emulated lens settles to a new power with a first-order response (time constant
//! ~3.3 ms: within 1 % after ~15 ms), heats with drive current (its power drifts with
//! temperature in current mode; the firmware compensates in focal-power mode), and faults
//! can be injected: a dropped reply, a corrupted byte, a slow reply, unsolicited garbage,
//! a disconnect (the port disappears until [`LensEmulator::reconnect`]).
//!
//! Firmware behaviour the documents leave open is modelled as follows: a bad CRC is
//! answered with `E`+1 (or `N\r\n` with `legacy_nack`), even for commands that otherwise
//! have no reply; an unknown prefix is answered with `E`+3 and the rest of the input is
//! discarded; an incomplete command is discarded after 50 ms of silence.
//!
//! Past 600 lines as one file: the emulated lens, the firmware's command handling and the
//! pseudo-terminal server are one device as a driver sees it; the bytes on the wire (the
//! input's parse, each reply's encoding) are `lens_emulator/wire.rs`.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

mod wire;
pub use wire::{Parsed, encode_reply_for, parse_command};

use crate::hardware::optotune::protocol::Command;
use crate::hardware::optotune::protocol::{
    CurrentScale, FirmwareType, Mode, Reply, Status, celsius_to_raw, encode_reply, raw_to_celsius,
};

/// The emulated lens's optics: power as a function of drive current and temperature.
#[derive(Debug, Clone, PartialEq)]
pub struct LensModel {
    /// Power at 0 mA and the reference temperature.
    pub power_at_zero_d: f64,
    /// Linear slope of power with current.
    pub d_per_ma: f64,
    /// Cubic term, so the curve is mildly non-linear as measured lenses are.
    pub d_per_ma3: f64,
    /// Power rises with temperature (about +0.04 D/°C for an EL-10-30).
    pub d_per_c: f64,
    pub reference_c: f64,
    /// First-order settling time constant after a change of drive.
    pub settle_tau: Duration,
}

impl LensModel {
    pub fn power_d(&self, current_ma: f64, temperature_c: f64) -> f64 {
        self.power_at_zero_d
            + self.d_per_ma * current_ma
            + self.d_per_ma3 * current_ma.powi(3)
            + self.d_per_c * (temperature_c - self.reference_c)
    }

    /// Current that gives `power_d` at `temperature_c` (Newton on the monotonic cubic).
    fn current_for_power_ma(&self, power_d: f64, temperature_c: f64) -> f64 {
        let mut current_ma = (power_d - self.power_d(0.0, temperature_c)) / self.d_per_ma;
        for _ in 0..20 {
            let slope = self.d_per_ma + 3.0 * self.d_per_ma3 * current_ma * current_ma;
            let step = (self.power_d(current_ma, temperature_c) - power_d) / slope;
            current_ma -= step;
            if step.abs() < 1e-9 {
                break;
            }
        }
        current_ma
    }
}

/// Everything that shapes the emulated driver and lens.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub firmware_type: u8,
    pub firmware_version: (u8, u8, u16, u16),
    pub firmware_branch: u8,
    pub part_number: [u8; 3],
    pub device_id: [u8; 8],
    pub serial_number: [u8; 8],
    /// `CrMA`: output current at code 4095, in mA × 100.
    pub max_current_raw: i16,
    /// Software current limits as 12-bit codes.
    pub upper_limit_code: i16,
    pub lower_limit_code: i16,
    pub has_temperature_sensor: bool,
    /// Answer a bad CRC with the older `N\r\n` instead of `E`+1.
    pub legacy_nack: bool,
    /// Firmware older than `TCA`: it answers that command `E`+3 (not recognised) and
    /// reports the temperature only through `TA`.
    pub legacy_temperature_only: bool,
    pub lens: LensModel,
    pub ambient_c: f64,
    /// Steady-state heating per mA² of drive.
    pub heating_c_per_ma2: f64,
    pub thermal_tau: Duration,
    /// Time between the end of a command and the start of its reply (USB turnaround).
    pub reply_latency: Duration,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            firmware_type: b'A',
            firmware_version: (1, 8, 3055, 2),
            firmware_branch: 0,
            part_number: [0x05, 0x83, 0x12],
            device_id: *b"EMU00001",
            serial_number: *b"AQAA1234",
            max_current_raw: 29284,
            upper_limit_code: 4095,
            lower_limit_code: -4095,
            has_temperature_sensor: true,
            legacy_nack: false,
            legacy_temperature_only: false,
            // A bipolar EL-10-30 measured from −210 to +240 mA spans about −11 to +12 D;
            // this one reaches about ±14 D over its guaranteed range.
            lens: LensModel {
                power_at_zero_d: 0.0,
                d_per_ma: 0.055,
                d_per_ma3: -5.0e-8,
                d_per_c: 0.04,
                reference_c: 30.0,
                settle_tau: Duration::from_micros(3300),
            },
            ambient_c: 28.0,
            heating_c_per_ma2: 1.0e-4,
            thermal_tau: Duration::from_secs(120),
            reply_latency: Duration::from_micros(500),
        }
    }
}

/// A one-shot fault, applied to the next reply (or at once for `Disconnect`/`Garbage`).
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// Drop the next reply; injected n times, the next n replies are dropped.
    DropNextReply,
    /// Flip bits in one byte of the next reply (the index is taken modulo its length).
    CorruptNextReply {
        byte: usize,
    },
    SlowNextReply(Duration),
    /// The next command arrives with a damaged byte (the driver answers with a CRC error,
    /// even to commands that otherwise have no reply).
    CorruptNextCommand,
    /// Bytes the emulator sends unasked, as a line glitch would.
    Garbage(Vec<u8>),
    /// The port disappears (as when the USB cable is pulled) until `reconnect`.
    Disconnect,
}

/// What the lens is doing at one instant, for tests and the simulated subject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LensState {
    /// Optical power the eye sees now, including settling.
    pub power_d: f64,
    pub current_ma: f64,
    pub temperature_c: f64,
    pub mode_number: u8,
    pub connected: bool,
}

enum Control {
    Inject(Fault),
    Reconnect(Sender<std::io::Result<PathBuf>>),
    Shutdown,
}

struct Lens {
    config: EmulatorConfig,
    scale: CurrentScale,
    mode: Mode,
    current_code: i16,
    focal_code: i16,
    temperature_limits: Option<(f64, f64)>,
    /// Settling: power at the last change and when it happened.
    settle_from_d: f64,
    changed_at: Instant,
    /// Thermal state: temperature at the last change of drive and when.
    thermal_from_c: f64,
    thermal_changed_at: Instant,
    connected: bool,
}

impl Lens {
    fn new(config: EmulatorConfig) -> Self {
        let now = Instant::now();
        let ambient = config.ambient_c;
        let power = config.lens.power_d(0.0, ambient);
        Lens {
            scale: CurrentScale::from_raw(config.max_current_raw),
            config,
            mode: Mode::Current,
            current_code: 0,
            focal_code: 0,
            temperature_limits: None,
            settle_from_d: power,
            changed_at: now,
            thermal_from_c: ambient,
            thermal_changed_at: now,
            connected: true,
        }
    }

    fn firmware(&self) -> FirmwareType {
        FirmwareType(self.config.firmware_type)
    }

    fn current_ma(&self, temperature_c: f64) -> f64 {
        match self.mode {
            Mode::FocalPower => {
                let target = self.clamp_focal(self.firmware().code_to_power(self.focal_code));
                self.config.lens.current_for_power_ma(target, temperature_c)
            }
            _ => self.scale.code_to_ma(self.current_code),
        }
    }

    fn temperature_c(&self, now: Instant) -> f64 {
        let steady = self.config.ambient_c
            + self.config.heating_c_per_ma2 * self.scale.code_to_ma(self.current_code).powi(2);
        let elapsed = now.duration_since(self.thermal_changed_at).as_secs_f64();
        let decay = (-elapsed / self.config.thermal_tau.as_secs_f64()).exp();
        steady + (self.thermal_from_c - steady) * decay
    }

    /// Power the lens settles to with the present drive.
    fn target_power_d(&self, now: Instant) -> f64 {
        let temperature = self.temperature_c(now);
        self.config
            .lens
            .power_d(self.current_ma(temperature), temperature)
    }

    fn power_d(&self, now: Instant) -> f64 {
        let target = self.target_power_d(now);
        let elapsed = now.duration_since(self.changed_at).as_secs_f64();
        let decay = (-elapsed / self.config.lens.settle_tau.as_secs_f64()).exp();
        target + (self.settle_from_d - target) * decay
    }

    /// Call before changing the drive, so settling and heating start from where they are.
    fn begin_change(&mut self, now: Instant) {
        self.settle_from_d = self.power_d(now);
        self.changed_at = now;
        self.thermal_from_c = self.temperature_c(now);
        self.thermal_changed_at = now;
    }

    /// Guaranteed focal-power range for the temperature limits (or the sensor's range).
    fn focal_range_d(&self) -> (f64, f64) {
        let (upper_c, lower_c) = self.temperature_limits.unwrap_or((60.0, 10.0));
        let max_ma = self.scale.code_to_ma(self.config.upper_limit_code);
        let min_ma = self.scale.code_to_ma(self.config.lower_limit_code);
        (
            self.config.lens.power_d(min_ma, upper_c),
            self.config.lens.power_d(max_ma, lower_c),
        )
    }

    fn clamp_focal(&self, power_d: f64) -> f64 {
        let (min, max) = self.focal_range_d();
        power_d.clamp(min, max)
    }

    fn status(&self, now: Instant) -> Status {
        let mut byte1 = 0u8;
        if !self.config.has_temperature_sensor {
            byte1 |= 0b10;
        }
        if self.temperature_limits.is_none() {
            byte1 |= 0b100;
        }
        if self.mode == Mode::FocalPower {
            let wanted = self.firmware().code_to_power(self.focal_code);
            if (wanted - self.clamp_focal(wanted)).abs() > 1e-9 {
                byte1 |= 0b1000;
            }
        }
        if let Some((upper, lower)) = self.temperature_limits {
            let t = self.temperature_c(now);
            if t > upper || t < lower {
                byte1 |= 0b1000_0000;
            }
        }
        Status::from_byte1(byte1)
    }

    fn range_codes(&self) -> (i16, i16) {
        let (min, max) = self.focal_range_d();
        let fw = self.firmware();
        let code = |p: f64| {
            fw.power_to_code(p)
                .unwrap_or(if p > 0.0 { i16::MAX } else { i16::MIN })
        };
        (code(max), code(min))
    }

    /// Executes one command; returns the reply to send (empty for none).
    fn execute(&mut self, command: Command, now: Instant) -> Vec<u8> {
        let c = &self.config;
        let reply = match command {
            Command::Handshake => {
                self.begin_change(now);
                self.current_code = 0;
                Reply::Ready
            }
            Command::FirmwareType => Reply::FirmwareType(FirmwareType(c.firmware_type)),
            Command::FirmwareBranch => Reply::FirmwareBranch(c.firmware_branch),
            Command::PartNumber => Reply::PartNumber(c.part_number),
            Command::FirmwareVersion => {
                let (major, minor, build, revision) = c.firmware_version;
                Reply::FirmwareVersion {
                    major,
                    minor,
                    build,
                    revision,
                }
            }
            Command::DeviceId => Reply::DeviceId(c.device_id),
            Command::SerialNumber => Reply::SerialNumber(c.serial_number),
            Command::SetCurrent(code) => {
                // The firmware clamps to ±4095 and then to the software limits.
                let code = code
                    .clamp(-4095, 4095)
                    .clamp(c.lower_limit_code, c.upper_limit_code);
                self.begin_change(now);
                self.current_code = code;
                Reply::None
            }
            Command::GetCurrent => Reply::Current(match self.mode {
                Mode::FocalPower => {
                    let t = self.temperature_c(now);
                    self.scale.ma_to_code(self.current_ma(t)).unwrap_or(0)
                }
                _ => self.current_code,
            }),
            Command::GetMaxCurrent => Reply::MaxCurrent(c.max_current_raw),
            Command::GetUpperCurrentLimit => Reply::UpperCurrentLimit(c.upper_limit_code),
            Command::GetLowerCurrentLimit => Reply::LowerCurrentLimit(c.lower_limit_code),
            Command::Temperature if c.legacy_temperature_only => {
                return self.error_reply(3);
            }
            Command::Temperature => Reply::Temperature(if c.has_temperature_sensor {
                celsius_to_raw(self.temperature_c(now)).unwrap_or(i16::MAX)
            } else {
                crate::hardware::optotune::protocol::NO_SENSOR_RAW
            }),
            Command::TemperatureLegacy => Reply::TemperatureLegacy {
                status: if c.has_temperature_sensor { 0 } else { 0xFF },
                raw: celsius_to_raw(self.temperature_c(now)).unwrap_or(i16::MAX),
            },
            Command::Status => Reply::Status(self.status(now)),
            Command::SetMode(mode) => {
                if mode == Mode::FocalPower && !c.has_temperature_sensor {
                    return encode_reply(&[b'E', 4]);
                }
                self.begin_change(now);
                if self.mode == Mode::FocalPower && mode != Mode::FocalPower {
                    // Leaving focal-power mode keeps the current the firmware was driving.
                    let t = self.temperature_c(now);
                    self.current_code = self.scale.ma_to_code(self.current_ma(t)).unwrap_or(0);
                }
                self.mode = mode;
                let range = (mode == Mode::FocalPower).then(|| {
                    let (max, min) = self.range_codes();
                    (self.status(now), max, min)
                });
                Reply::ModeSet { mode, range }
            }
            Command::GetMode => Reply::Mode(self.mode.number()),
            Command::SetTemperatureLimits { upper, lower } => {
                self.temperature_limits = Some((raw_to_celsius(upper), raw_to_celsius(lower)));
                let (max_code, min_code) = self.range_codes();
                Reply::TemperatureLimits {
                    status: self.status(now),
                    max_code,
                    min_code,
                }
            }
            Command::SetFocalPower(code) => {
                self.begin_change(now);
                // Stored in every mode, acted on only in focal-power mode.
                self.focal_code = code;
                Reply::None
            }
            Command::GetFocalPower => Reply::FocalPower(self.focal_code),
        };
        encode_reply_for(&reply)
    }

    fn error_reply(&self, id: u8) -> Vec<u8> {
        if id == 1 && self.config.legacy_nack {
            b"N\r\n".to_vec()
        } else {
            encode_reply(&[b'E', id])
        }
    }
}

/// A running emulator: a thread serving one end of a pseudo-terminal.
pub struct LensEmulator {
    lens: Arc<Mutex<Lens>>,
    control: Sender<Control>,
    thread: Option<JoinHandle<()>>,
    link: PathBuf,
    _link_dir: Option<TempLinkDir>,
}

/// A private directory for the port's symlink when the caller gave no path.
struct TempLinkDir(PathBuf);

impl Drop for TempLinkDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A new pseudo-terminal with its slave's path linked at `link`. Only the master is kept:
/// the client opens the slave by path (with its exclusive lock, as on a real port).
fn new_pty(link: &Path) -> std::io::Result<TTYPort> {
    let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::other)?;
    master
        .set_timeout(Duration::from_millis(2))
        .map_err(std::io::Error::other)?;
    let slave_path = slave
        .name()
        .ok_or_else(|| std::io::Error::other("pseudo-terminal has no name"))?;
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(slave_path, link)?;
    Ok(master)
}

/// Removes `accom-lens-PID-N` directories under `tmp` whose process no longer runs.
fn remove_stale_link_dirs(tmp: &Path) {
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix("accom-lens-"))
            .and_then(|rest| rest.split('-').next())
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        let running = Path::new("/proc").join(pid.to_string()).exists();
        if !running && entry.file_type().is_ok_and(|t| t.is_dir()) {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

impl LensEmulator {
    /// Starts an emulator whose port appears at a fresh temporary path (first removing
    /// the temporary directories of emulators whose process is gone: a killed run).
    pub fn spawn(config: EmulatorConfig) -> std::io::Result<Self> {
        static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if n == 0 {
            remove_stale_link_dirs(&std::env::temp_dir());
        }
        let dir = std::env::temp_dir().join(format!("accom-lens-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let link = dir.join("lens");
        let mut emulator = Self::spawn_at(config, &link)?;
        emulator._link_dir = Some(TempLinkDir(dir));
        Ok(emulator)
    }

    /// Starts an emulator whose port appears as a symlink at `link` (like a stable
    /// `/dev/serial/by-id/...` name that survives re-plugging).
    /// A path that holds anything but a symlink into `/dev/pts` (an earlier emulator's) is
    /// refused with `AlreadyExists`: it is someone's file, and would be replaced and then
    /// removed on exit.
    pub fn spawn_at(config: EmulatorConfig, link: &Path) -> std::io::Result<Self> {
        if let Ok(meta) = std::fs::symlink_metadata(link) {
            let emulator_link = meta.file_type().is_symlink()
                && std::fs::read_link(link).is_ok_and(|t| t.starts_with("/dev/pts"));
            if !emulator_link {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    format!(
                        "{} exists and is not an emulator's link to a pseudo-terminal; \
                         choose a path that does not exist",
                        link.display()
                    ),
                ));
            }
        }
        let ports = new_pty(link)?;
        let lens = Arc::new(Mutex::new(Lens::new(config)));
        let (control, receiver) = mpsc::channel();
        let thread_lens = Arc::clone(&lens);
        let thread_link = link.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("lens-emulator".into())
            .spawn(move || serve(thread_lens, receiver, Some(ports), thread_link))?;
        Ok(LensEmulator {
            lens,
            control,
            thread: Some(thread),
            link: link.to_path_buf(),
            _link_dir: None,
        })
    }

    /// The path a driver opens (a symlink to the current pseudo-terminal).
    pub fn port_path(&self) -> &Path {
        &self.link
    }

    pub fn inject(&self, fault: Fault) {
        let _ = self.control.send(Control::Inject(fault));
    }

    /// Brings the port back after a `Disconnect`, at the same path.
    pub fn reconnect(&self) -> std::io::Result<PathBuf> {
        let (reply, answer) = mpsc::channel();
        self.control
            .send(Control::Reconnect(reply))
            .map_err(|_| std::io::Error::other("emulator thread has stopped"))?;
        answer
            .recv_timeout(Duration::from_secs(5))
            .map_err(|_| std::io::Error::other("emulator did not answer"))?
    }

    pub fn state(&self) -> LensState {
        let lens = self.lens.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        let temperature_c = lens.temperature_c(now);
        LensState {
            power_d: lens.power_d(now),
            current_ma: lens.current_ma(temperature_c),
            temperature_c,
            mode_number: lens.mode.number(),
            connected: lens.connected,
        }
    }
}

impl Drop for LensEmulator {
    fn drop(&mut self) {
        let _ = self.control.send(Control::Shutdown);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        let _ = std::fs::remove_file(&self.link);
    }
}

/// Pending one-shot faults for the next reply.
#[derive(Default)]
struct ReplyFaults {
    /// How many of the next replies to drop.
    drop: u32,
    corrupt: Option<usize>,
    slow: Option<Duration>,
    corrupt_command: bool,
}

/// The emulator thread's state.
struct Server {
    lens: Arc<Mutex<Lens>>,
    control: Receiver<Control>,
    master: Option<TTYPort>,
    link: PathBuf,
    input: Vec<u8>,
    faults: ReplyFaults,
}

/// Whether the server keeps running after handling control messages.
enum Flow {
    Continue,
    Stop,
}

fn serve(
    lens: Arc<Mutex<Lens>>,
    control: Receiver<Control>,
    master: Option<TTYPort>,
    link: PathBuf,
) {
    let mut server = Server {
        lens,
        control,
        master,
        link,
        input: Vec::new(),
        faults: ReplyFaults::default(),
    };
    let mut last_input = Instant::now();
    let mut chunk = [0u8; 256];
    loop {
        if let Flow::Stop = server.handle_controls() {
            return;
        }
        let Some(master) = server.master.as_mut() else {
            continue;
        };
        match master.read(&mut chunk) {
            Ok(n) if n > 0 => {
                server.input.extend_from_slice(&chunk[..n]);
                last_input = Instant::now();
            }
            Err(e) if e.kind() != std::io::ErrorKind::TimedOut => {
                // No client has the port open (the master reads EIO): wait for one.
                server.input.clear();
                std::thread::sleep(Duration::from_millis(1));
            }
            _ => {
                if !server.input.is_empty() && last_input.elapsed() > Duration::from_millis(50) {
                    server.input.clear();
                }
            }
        }
        // A fault injected before a command was written must apply to that command.
        if let Flow::Stop = server.handle_controls() {
            return;
        }
        server.answer_input();
    }
}

impl Server {
    fn handle_controls(&mut self) -> Flow {
        loop {
            let message = if self.master.is_some() {
                match self.control.try_recv() {
                    Ok(m) => m,
                    Err(mpsc::TryRecvError::Empty) => return Flow::Continue,
                    Err(mpsc::TryRecvError::Disconnected) => return Flow::Stop,
                }
            } else {
                match self.control.recv_timeout(Duration::from_millis(50)) {
                    Ok(m) => m,
                    Err(RecvTimeoutError::Timeout) => return Flow::Continue,
                    Err(RecvTimeoutError::Disconnected) => return Flow::Stop,
                }
            };
            match message {
                Control::Shutdown => return Flow::Stop,
                Control::Inject(Fault::DropNextReply) => self.faults.drop += 1,
                Control::Inject(Fault::CorruptNextReply { byte }) => {
                    self.faults.corrupt = Some(byte)
                }
                Control::Inject(Fault::SlowNextReply(delay)) => self.faults.slow = Some(delay),
                Control::Inject(Fault::CorruptNextCommand) => self.faults.corrupt_command = true,
                Control::Inject(Fault::Garbage(bytes)) => {
                    if let Some(master) = self.master.as_mut() {
                        let _ = master.write_all(&bytes);
                    }
                }
                Control::Inject(Fault::Disconnect) => {
                    self.master = None;
                    self.input.clear();
                    let _ = std::fs::remove_file(&self.link);
                    lock(&self.lens).connected = false;
                }
                Control::Reconnect(answer) => {
                    let result = new_pty(&self.link).map(|master| {
                        self.master = Some(master);
                        lock(&self.lens).connected = true;
                        self.link.clone()
                    });
                    let _ = answer.send(result);
                }
            }
        }
    }

    /// Executes every complete command in the input and sends the replies.
    fn answer_input(&mut self) {
        while !self.input.is_empty() {
            let (reply, consumed) = {
                let mut lens = lock(&self.lens);
                match parse_command(&self.input) {
                    Parsed::Incomplete => break,
                    Parsed::Command(_, len) if self.faults.corrupt_command => {
                        self.faults.corrupt_command = false;
                        (lens.error_reply(1), len)
                    }
                    Parsed::Command(command, len) => (lens.execute(command, Instant::now()), len),
                    Parsed::BadCrc(len) => (lens.error_reply(1), len),
                    Parsed::Unknown => (lens.error_reply(3), self.input.len()),
                }
            };
            self.input.drain(..consumed);
            if let (false, Some(master)) = (reply.is_empty(), self.master.as_mut()) {
                send_reply(master, reply, &mut self.faults, &self.lens);
            }
        }
    }
}

fn send_reply(
    master: &mut TTYPort,
    mut reply: Vec<u8>,
    faults: &mut ReplyFaults,
    lens: &Mutex<Lens>,
) {
    if faults.drop > 0 {
        faults.drop -= 1;
        return;
    }
    let faults = std::mem::replace(
        faults,
        ReplyFaults {
            corrupt_command: faults.corrupt_command,
            ..ReplyFaults::default()
        },
    );
    if let Some(byte) = faults.corrupt {
        let i = byte % reply.len();
        reply[i] ^= 0x5A;
    }
    let latency = lock(lens).config.reply_latency;
    std::thread::sleep(faults.slow.unwrap_or(latency));
    let _ = master.write_all(&reply);
    let _ = master.flush();
}

fn lock(lens: &Mutex<Lens>) -> std::sync::MutexGuard<'_, Lens> {
    lens.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lens_model_inverts() {
        let model = EmulatorConfig::default().lens;
        for power in [-8.0, -1.0, 0.0, 2.5, 9.0] {
            let current = model.current_for_power_ma(power, 35.0);
            assert!((model.power_d(current, 35.0) - power).abs() < 1e-6);
        }
    }
}

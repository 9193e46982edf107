//! Optotune Lens Driver 4 serial protocol: pure encoding and decoding, no I/O.
//!
//! A command is ASCII prefix bytes, binary big-endian data, then a CRC-16/ARC of all
//! preceding bytes, low byte first. A reply is `<payload><CRC lo><CRC hi>\r\n` with the
//! CRC over the payload. Replies are framed by their fixed length, never by line ends:
//! payload and CRC bytes may be 0x0A or 0x0D. Facts and sources:
//! `shared/reference/optotune-lens-driver-4.md`.
//!
//! Past 600 lines as one file: every command's encoding and its reply's decoding are one
//! wire format; the tests that pin each to the reference are `protocol/tests.rs`.

use std::fmt;

/// Full scale of the 12-bit signed current code.
const CURRENT_CODE_FULL_SCALE: i16 = 4095;
/// Temperatures are sent and received in 1/16 °C.
const TEMPERATURE_LSB_C: f64 = 0.0625;
/// `TCA` returns this raw value when no temperature sensor is attached.
pub const NO_SENSOR_RAW: i16 = 4095;
/// Length of an error reply `E` + id + CRC + `\r\n`.
const ERROR_REPLY_LEN: usize = 6;
/// The older firmware's negative acknowledgement `N\r\n`.
pub const LEGACY_NACK: &[u8] = b"N\r\n";
/// Reply to the `Start` handshake.
pub const READY: &[u8] = b"Ready\r\n";

/// CRC-16/ARC (Optotune's "CRC-16-IBM"): reflected polynomial 0xA001, init 0, no final XOR.
pub fn crc16_arc(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &byte in bytes {
        crc ^= u16::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// Appends the CRC of `frame` to it, low byte first.
fn append_crc(frame: &mut Vec<u8>) {
    let crc = crc16_arc(frame);
    frame.extend_from_slice(&crc.to_le_bytes());
}

/// Firmware type reported by `H`; it decides the focal-power encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FirmwareType(pub u8);

impl FirmwareType {
    /// Type A encodes focal power as `(dpt + 5) · 200`; types B, C, E, F as `dpt · 200`.
    fn power_offset_d(self) -> f64 {
        if self.0 == b'A' { 5.0 } else { 0.0 }
    }

    /// Encodes a focal power for `PwDA`, or says why it cannot be encoded.
    pub fn power_to_code(self, power_d: f64) -> Result<i16, ProtocolError> {
        let code = ((power_d + self.power_offset_d()) * 200.0).round();
        if !power_d.is_finite() || code < f64::from(i16::MIN) || code > f64::from(i16::MAX) {
            return Err(ProtocolError::Unencodable {
                what: "focal power",
                value: power_d,
            });
        }
        Ok(code as i16)
    }

    pub fn code_to_power(self, code: i16) -> f64 {
        f64::from(code) / 200.0 - self.power_offset_d()
    }
}

impl fmt::Display for FirmwareType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_ascii_graphic() {
            write!(f, "{}", self.0 as char)
        } else {
            write!(f, "0x{:02X}", self.0)
        }
    }
}

/// Operating modes (`Mw?A` to set, `MMA` to read).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Current,
    Sinusoidal,
    Triangular,
    Rectangular,
    FocalPower,
    Analog,
}

impl Mode {
    const ALL: [Mode; 6] = [
        Mode::Current,
        Mode::Sinusoidal,
        Mode::Triangular,
        Mode::Rectangular,
        Mode::FocalPower,
        Mode::Analog,
    ];

    /// The letter in `Mw?A` and in the `M?A` acknowledgement.
    pub fn letter(self) -> u8 {
        match self {
            Mode::Current => b'D',
            Mode::Sinusoidal => b'S',
            Mode::Triangular => b'T',
            Mode::Rectangular => b'Q',
            Mode::FocalPower => b'C',
            Mode::Analog => b'A',
        }
    }

    pub fn from_letter(letter: u8) -> Option<Mode> {
        Self::ALL.into_iter().find(|mode| mode.letter() == letter)
    }

    /// The number `MMA` reports (7, position controlled, cannot be set and has no variant).
    pub fn from_number(number: u8) -> Option<Mode> {
        Self::ALL.into_iter().find(|mode| mode.number() == number)
    }

    pub fn number(self) -> u8 {
        match self {
            Mode::Current => 1,
            Mode::Sinusoidal => 2,
            Mode::Triangular => 3,
            Mode::Rectangular => 4,
            Mode::FocalPower => 5,
            Mode::Analog => 6,
        }
    }
}

/// Human name of a mode number read with `MMA`.
pub fn mode_number_name(number: u8) -> String {
    match Mode::from_number(number) {
        Some(mode) => mode.to_string(),
        None if number == 7 => "position controlled".to_string(),
        None => format!("unknown mode {number}"),
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Mode::Current => "current (DC)",
            Mode::Sinusoidal => "sinusoidal",
            Mode::Triangular => "triangular",
            Mode::Rectangular => "rectangular",
            Mode::FocalPower => "focal power",
            Mode::Analog => "analog input",
        })
    }
}

/// The four status bytes of `Sr`, as status #1..#4 (status #1 alone in `MwCA`, `PwTA`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Status(pub [u8; 4]);

impl Status {
    const BYTE1_FLAGS: [&'static str; 8] = [
        "not all hardware available",
        "no or faulty lens EEPROM",
        "no temperature limits received",
        "focal power cannot be reached",
        "focal-power inversion",
        "temperature outside product specification",
        "focal power outside the guaranteed range",
        "temperature outside the user limits",
    ];

    pub fn from_byte1(byte1: u8) -> Self {
        Status([byte1, 0, 0, 0])
    }

    pub fn no_temperature_limits(&self) -> bool {
        self.0[0] & 0b100 != 0
    }

    pub fn power_unreachable(&self) -> bool {
        self.0[0] & 0b1000 != 0
    }

    pub fn lens_incompatible(&self) -> bool {
        self.0[1] & 1 != 0
    }

    /// Names of the flags that are set; empty when all is well.
    pub fn flags(&self) -> Vec<&'static str> {
        let mut names: Vec<&'static str> = (0..8)
            .filter(|bit| self.0[0] & (1 << bit) != 0)
            .map(|bit| Self::BYTE1_FLAGS[bit])
            .collect();
        if self.lens_incompatible() {
            names.push("lens not compatible with the firmware");
        }
        names
    }
}

/// The error ids of an `E` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverErrorId {
    CrcFailed,
    NotInThisFirmware,
    NotRecognised,
    LensIncompatible,
    Other(u8),
}

impl DriverErrorId {
    fn from_byte(byte: u8) -> Self {
        match byte {
            1 => DriverErrorId::CrcFailed,
            2 => DriverErrorId::NotInThisFirmware,
            3 => DriverErrorId::NotRecognised,
            4 => DriverErrorId::LensIncompatible,
            other => DriverErrorId::Other(other),
        }
    }
}

impl fmt::Display for DriverErrorId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DriverErrorId::CrcFailed => f.write_str("E1, the driver saw a bad CRC in our command"),
            DriverErrorId::NotInThisFirmware => {
                f.write_str("E2, command not available in this firmware type")
            }
            DriverErrorId::NotRecognised => f.write_str("E3, command not recognised"),
            DriverErrorId::LensIncompatible => {
                f.write_str("E4, lens not compatible with the firmware")
            }
            DriverErrorId::Other(id) => write!(f, "E{id}, unknown error id"),
        }
    }
}

/// Why a reply could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    #[error("reply CRC mismatch: computed {computed:#06X}, received {received:#06X}")]
    Crc { computed: u16, received: u16 },
    #[error("the driver answered with error {0}")]
    Driver(DriverErrorId),
    #[error("the driver answered N (negative acknowledgement of older firmware)")]
    Nack,
    #[error("unexpected reply {got:02X?}: expected one starting with {expected:?}")]
    UnexpectedReply { expected: String, got: Vec<u8> },
    #[error("reply of {got} bytes where {expected} were expected")]
    Length { expected: usize, got: usize },
    #[error("reply does not end in \\r\\n")]
    MissingTerminator,
    #[error("{what} {value} cannot be encoded in the protocol's 16-bit field")]
    Unencodable { what: &'static str, value: f64 },
}

/// A command to the Lens Driver 4. Data fields are raw protocol codes; conversions to
/// physical units live in [`FirmwareType`] and the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// `Start`: resets the current to 0 and flushes the driver's input.
    Handshake,
    FirmwareType,
    FirmwareBranch,
    PartNumber,
    FirmwareVersion,
    DeviceId,
    SerialNumber,
    /// `Aw` + 12-bit current code; the driver sends no reply.
    SetCurrent(i16),
    GetCurrent,
    /// `CrMA`: the calibrated output current at code 4095, in mA × 100.
    GetMaxCurrent,
    GetUpperCurrentLimit,
    GetLowerCurrentLimit,
    Temperature,
    /// `TA`: temperature command of older firmware.
    TemperatureLegacy,
    Status,
    SetMode(Mode),
    GetMode,
    /// `PwTA`: temperature limits in 1/16 °C, upper then lower.
    SetTemperatureLimits {
        upper: i16,
        lower: i16,
    },
    /// `PwDA` + focal-power code; the driver sends no reply.
    SetFocalPower(i16),
    GetFocalPower,
}

/// A decoded reply.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    /// The command has no reply (`Aw`, `PwDA`).
    None,
    Ready,
    FirmwareType(FirmwareType),
    FirmwareBranch(u8),
    PartNumber([u8; 3]),
    FirmwareVersion {
        major: u8,
        minor: u8,
        build: u16,
        revision: u16,
    },
    DeviceId([u8; 8]),
    SerialNumber([u8; 8]),
    Current(i16),
    MaxCurrent(i16),
    UpperCurrentLimit(i16),
    LowerCurrentLimit(i16),
    /// Raw temperature in 1/16 °C ([`NO_SENSOR_RAW`] when no sensor is attached).
    Temperature(i16),
    /// Status byte (0 ok, 0xFF sensor failed) and raw temperature in 1/16 °C.
    TemperatureLegacy {
        status: u8,
        raw: i16,
    },
    Status(Status),
    /// Acknowledgement of a mode change; focal-power mode adds status and range codes.
    ModeSet {
        mode: Mode,
        range: Option<(Status, i16, i16)>,
    },
    Mode(u8),
    /// `PT`: status, max and min reachable focal-power codes for the new limits.
    TemperatureLimits {
        status: Status,
        max_code: i16,
        min_code: i16,
    },
    FocalPower(i16),
}

impl Command {
    /// Short name for logs and the journal.
    pub fn name(&self) -> &'static str {
        match self {
            Command::Handshake => "Start",
            Command::FirmwareType => "H",
            Command::FirmwareBranch => "F",
            Command::PartNumber => "J",
            Command::FirmwareVersion => "V",
            Command::DeviceId => "IR",
            Command::SerialNumber => "X",
            Command::SetCurrent(_) => "Aw",
            Command::GetCurrent => "Ar",
            Command::GetMaxCurrent => "CrMA",
            Command::GetUpperCurrentLimit => "CrUA",
            Command::GetLowerCurrentLimit => "CrLA",
            Command::Temperature => "TCA",
            Command::TemperatureLegacy => "TA",
            Command::Status => "Sr",
            Command::SetMode(_) => "Mw?A",
            Command::GetMode => "MMA",
            Command::SetTemperatureLimits { .. } => "PwTA",
            Command::SetFocalPower(_) => "PwDA",
            Command::GetFocalPower => "PrDA",
        }
    }

    /// Whether sending the command twice is harmless, so a failed read may be retried.
    pub fn is_repeatable_read(&self) -> bool {
        !matches!(
            self,
            Command::Handshake
                | Command::SetCurrent(_)
                | Command::SetMode(_)
                | Command::SetTemperatureLimits { .. }
                | Command::SetFocalPower(_)
        )
    }

    /// The bytes to send, CRC included (the handshake has none).
    pub fn encode(&self) -> Vec<u8> {
        let mut frame: Vec<u8> = match *self {
            Command::Handshake => return b"Start".to_vec(),
            Command::FirmwareType => b"H".to_vec(),
            Command::FirmwareBranch => b"F".to_vec(),
            Command::PartNumber => b"J".to_vec(),
            Command::FirmwareVersion => b"V".to_vec(),
            Command::DeviceId => [&b"IR"[..], &[0; 8]].concat(),
            Command::SerialNumber => b"X".to_vec(),
            Command::SetCurrent(code) => [&b"Aw"[..], &code.to_be_bytes()].concat(),
            Command::GetCurrent => b"Ar\0\0".to_vec(),
            Command::GetMaxCurrent => b"CrMA\0\0".to_vec(),
            Command::GetUpperCurrentLimit => b"CrUA\0\0".to_vec(),
            Command::GetLowerCurrentLimit => b"CrLA\0\0".to_vec(),
            Command::Temperature => b"TCA".to_vec(),
            Command::TemperatureLegacy => b"TA".to_vec(),
            Command::Status => b"Sr".to_vec(),
            Command::SetMode(mode) => vec![b'M', b'w', mode.letter(), b'A'],
            Command::GetMode => b"MMA".to_vec(),
            Command::SetTemperatureLimits { upper, lower } => {
                [&b"PwTA"[..], &upper.to_be_bytes(), &lower.to_be_bytes()].concat()
            }
            Command::SetFocalPower(code) => [&b"PwDA"[..], &code.to_be_bytes(), &[0, 0]].concat(),
            Command::GetFocalPower => b"PrDA\0\0\0\0".to_vec(),
        };
        append_crc(&mut frame);
        frame
    }

    /// The reply's payload prefix and total length (payload + CRC + `\r\n`), or `None`
    /// for commands the driver does not answer.
    pub fn reply_shape(&self) -> Option<(&'static [u8], usize)> {
        Some(match self {
            Command::Handshake => (b"Ready", READY.len()),
            Command::FirmwareType => (b"H", 6),
            Command::FirmwareBranch => (b"F", 6),
            Command::PartNumber => (b"J", 8),
            Command::FirmwareVersion => (b"V", 11),
            Command::DeviceId => (b"IR", 14),
            Command::SerialNumber => (b"X", 13),
            Command::SetCurrent(_) | Command::SetFocalPower(_) => return None,
            Command::GetCurrent => (b"A", 7),
            Command::GetMaxCurrent => (b"CMA", 9),
            Command::GetUpperCurrentLimit => (b"CUA", 9),
            Command::GetLowerCurrentLimit => (b"CLA", 9),
            Command::Temperature => (b"TCA", 9),
            Command::TemperatureLegacy => (b"TA", 9),
            Command::Status => (b"S", 9),
            Command::SetMode(Mode::FocalPower) => (b"MCA", 12),
            Command::SetMode(mode) => (mode_ack_prefix(*mode), 7),
            Command::GetMode => (b"MMA", 8),
            Command::SetTemperatureLimits { .. } => (b"PT", 11),
            Command::GetFocalPower => (b"PD", 8),
        })
    }

    /// Decodes a complete reply to this command. `bytes` is what was read: the expected
    /// length, or an error reply's length when it began with `E` or `N`.
    pub fn decode(&self, bytes: &[u8]) -> Result<Reply, ProtocolError> {
        let Some((prefix, len)) = self.reply_shape() else {
            return Ok(Reply::None);
        };
        if let Some(error) = decode_error_reply(bytes) {
            return Err(error);
        }
        if *self == Command::Handshake {
            return if bytes == READY {
                Ok(Reply::Ready)
            } else {
                Err(unexpected(prefix, bytes))
            };
        }
        if bytes.len() != len {
            return Err(ProtocolError::Length {
                expected: len,
                got: bytes.len(),
            });
        }
        if !bytes.starts_with(prefix) {
            return Err(unexpected(prefix, bytes));
        }
        let payload = checked_payload(bytes)?;
        let data = &payload[prefix.len()..];
        let i16_at = |i: usize| i16::from_be_bytes([data[i], data[i + 1]]);
        let u16_at = |i: usize| u16::from_be_bytes([data[i], data[i + 1]]);
        Ok(match self {
            Command::Handshake => Reply::Ready,
            Command::FirmwareType => Reply::FirmwareType(FirmwareType(data[0])),
            Command::FirmwareBranch => Reply::FirmwareBranch(data[0]),
            Command::PartNumber => Reply::PartNumber([data[0], data[1], data[2]]),
            Command::FirmwareVersion => Reply::FirmwareVersion {
                major: data[0],
                minor: data[1],
                build: u16_at(2),
                revision: u16_at(4),
            },
            Command::DeviceId => Reply::DeviceId(eight(data)),
            Command::SerialNumber => Reply::SerialNumber(eight(data)),
            Command::GetCurrent => Reply::Current(i16_at(0)),
            Command::GetMaxCurrent => Reply::MaxCurrent(i16_at(0)),
            Command::GetUpperCurrentLimit => Reply::UpperCurrentLimit(i16_at(0)),
            Command::GetLowerCurrentLimit => Reply::LowerCurrentLimit(i16_at(0)),
            Command::Temperature => Reply::Temperature(i16_at(0)),
            Command::TemperatureLegacy => Reply::TemperatureLegacy {
                status: data[0],
                raw: i16_at(1),
            },
            // Sent as status #4, #3, #2, #1.
            Command::Status => Reply::Status(Status([data[3], data[2], data[1], data[0]])),
            Command::SetMode(mode) => Reply::ModeSet {
                mode: *mode,
                range: (*mode == Mode::FocalPower)
                    .then(|| (Status::from_byte1(data[0]), i16_at(1), i16_at(3))),
            },
            Command::GetMode => Reply::Mode(data[0]),
            Command::SetTemperatureLimits { .. } => Reply::TemperatureLimits {
                status: Status::from_byte1(data[0]),
                max_code: i16_at(1),
                min_code: i16_at(3),
            },
            Command::GetFocalPower => Reply::FocalPower(i16_at(0)),
            Command::SetCurrent(_) | Command::SetFocalPower(_) => Reply::None,
        })
    }
}

fn mode_ack_prefix(mode: Mode) -> &'static [u8] {
    match mode {
        Mode::Current => b"MDA",
        Mode::Sinusoidal => b"MSA",
        Mode::Triangular => b"MTA",
        Mode::Rectangular => b"MQA",
        Mode::FocalPower => b"MCA",
        Mode::Analog => b"MAA",
    }
}

fn eight(data: &[u8]) -> [u8; 8] {
    let mut out = [0; 8];
    out.copy_from_slice(&data[..8]);
    out
}

fn unexpected(prefix: &[u8], bytes: &[u8]) -> ProtocolError {
    ProtocolError::UnexpectedReply {
        expected: String::from_utf8_lossy(prefix).into_owned(),
        got: bytes.to_vec(),
    }
}

/// Checks terminator and CRC of a reply; returns its payload.
fn checked_payload(bytes: &[u8]) -> Result<&[u8], ProtocolError> {
    let n = bytes.len();
    if n < 4 {
        return Err(ProtocolError::Length {
            expected: 4,
            got: n,
        });
    }
    if &bytes[n - 2..] != b"\r\n" {
        return Err(ProtocolError::MissingTerminator);
    }
    let payload = &bytes[..n - 4];
    let received = u16::from_le_bytes([bytes[n - 4], bytes[n - 3]]);
    let computed = crc16_arc(payload);
    if received != computed {
        return Err(ProtocolError::Crc { computed, received });
    }
    Ok(payload)
}

/// Recognises the error replies (`E` + id, or the older `N\r\n`).
fn decode_error_reply(bytes: &[u8]) -> Option<ProtocolError> {
    if bytes == LEGACY_NACK {
        return Some(ProtocolError::Nack);
    }
    if bytes.len() == ERROR_REPLY_LEN && bytes[0] == b'E' {
        return Some(match checked_payload(bytes) {
            Ok(payload) => ProtocolError::Driver(DriverErrorId::from_byte(payload[1])),
            Err(error) => error,
        });
    }
    None
}

/// How many bytes to read in total once the first byte of a reply is known: an error
/// reply is shorter than most replies, so its first byte decides.
pub fn reply_len_given_first_byte(expected_len: usize, first: u8) -> usize {
    match first {
        b'E' => ERROR_REPLY_LEN,
        b'N' => LEGACY_NACK.len(),
        _ => expected_len,
    }
}

/// Encodes a reply frame the way the driver does: payload, CRC, `\r\n`. Used by the
/// emulator and by tests.
pub fn encode_reply(payload: &[u8]) -> Vec<u8> {
    let mut frame = payload.to_vec();
    append_crc(&mut frame);
    frame.extend_from_slice(b"\r\n");
    frame
}

/// Converts between milliamps and the 12-bit current code given the calibrated full scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentScale {
    /// Output current at code 4095 (`CrMA` / 100).
    pub max_ma: f64,
}

impl CurrentScale {
    pub fn from_raw(max_current_raw: i16) -> Self {
        CurrentScale {
            max_ma: f64::from(max_current_raw) / 100.0,
        }
    }

    pub fn ma_to_code(&self, current_ma: f64) -> Result<i16, ProtocolError> {
        let code = (current_ma / self.max_ma * f64::from(CURRENT_CODE_FULL_SCALE)).round();
        if !code.is_finite() || code.abs() > f64::from(CURRENT_CODE_FULL_SCALE) {
            return Err(ProtocolError::Unencodable {
                what: "current (mA)",
                value: current_ma,
            });
        }
        Ok(code as i16)
    }

    pub fn code_to_ma(&self, code: i16) -> f64 {
        f64::from(code) * self.max_ma / f64::from(CURRENT_CODE_FULL_SCALE)
    }
}

/// Temperature in °C from a raw 1/16 °C value.
pub fn raw_to_celsius(raw: i16) -> f64 {
    f64::from(raw) * TEMPERATURE_LSB_C
}

/// Raw 1/16 °C value from °C, for temperature limits (±120 °C allowed).
pub fn celsius_to_raw(celsius: f64) -> Result<i16, ProtocolError> {
    if !celsius.is_finite() || celsius.abs() > 120.0 {
        return Err(ProtocolError::Unencodable {
            what: "temperature (°C)",
            value: celsius,
        });
    }
    Ok((celsius / TEMPERATURE_LSB_C).round() as i16)
}

#[cfg(test)]
mod tests;

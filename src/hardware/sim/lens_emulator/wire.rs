//! The emulated firmware's side of the wire: what the start of its input buffer holds (a
//! whole command, a partial one, an unknown prefix, a bad CRC) and each reply's bytes.

use crate::hardware::optotune::protocol::Command;
use crate::hardware::optotune::protocol::{Mode, READY, Reply, Status, crc16_arc, encode_reply};

/// Result of looking at the start of the emulator's input buffer.
#[derive(Debug, Clone, PartialEq)]
pub enum Parsed {
    /// A complete, CRC-valid command and the number of bytes it took.
    Command(Command, usize),
    /// A complete frame of a known command whose CRC is wrong.
    BadCrc(usize),
    /// The bytes so far could start a known command.
    Incomplete,
    /// No known command starts like this.
    Unknown,
}

type Builder = fn(&[u8]) -> Command;

/// Every prefix the emulator understands, with the full frame length (CRC included).
const COMMANDS: &[(&[u8], usize, Builder)] = &[
    (b"Start", 5, |_| Command::Handshake),
    (b"H", 3, |_| Command::FirmwareType),
    (b"F", 3, |_| Command::FirmwareBranch),
    (b"J", 3, |_| Command::PartNumber),
    (b"V", 3, |_| Command::FirmwareVersion),
    (b"X", 3, |_| Command::SerialNumber),
    (b"IR", 12, |_| Command::DeviceId),
    (b"Aw", 6, |f| Command::SetCurrent(be_i16(f, 2))),
    (b"Ar", 6, |_| Command::GetCurrent),
    (b"CrMA", 8, |_| Command::GetMaxCurrent),
    (b"CrUA", 8, |_| Command::GetUpperCurrentLimit),
    (b"CrLA", 8, |_| Command::GetLowerCurrentLimit),
    (b"TCA", 5, |_| Command::Temperature),
    (b"TA", 4, |_| Command::TemperatureLegacy),
    (b"Sr", 4, |_| Command::Status),
    (b"MwDA", 6, |_| Command::SetMode(Mode::Current)),
    (b"MwSA", 6, |_| Command::SetMode(Mode::Sinusoidal)),
    (b"MwTA", 6, |_| Command::SetMode(Mode::Triangular)),
    (b"MwQA", 6, |_| Command::SetMode(Mode::Rectangular)),
    (b"MwCA", 6, |_| Command::SetMode(Mode::FocalPower)),
    (b"MwAA", 6, |_| Command::SetMode(Mode::Analog)),
    (b"MMA", 5, |_| Command::GetMode),
    (b"PwTA", 10, |f| Command::SetTemperatureLimits {
        upper: be_i16(f, 4),
        lower: be_i16(f, 6),
    }),
    (b"PwDA", 10, |f| Command::SetFocalPower(be_i16(f, 4))),
    (b"PrDA", 10, |_| Command::GetFocalPower),
];

fn be_i16(frame: &[u8], at: usize) -> i16 {
    i16::from_be_bytes([frame[at], frame[at + 1]])
}

/// Recognises the command at the start of `input`.
pub fn parse_command(input: &[u8]) -> Parsed {
    let mut could_start = false;
    for &(prefix, len, build) in COMMANDS {
        if input.starts_with(prefix) {
            if input.len() < len {
                return Parsed::Incomplete;
            }
            let frame = &input[..len];
            // The handshake is the one command without a CRC.
            if prefix != b"Start" && crc16_arc(frame) != 0 {
                return Parsed::BadCrc(len);
            }
            return Parsed::Command(build(frame), len);
        }
        could_start |= prefix.starts_with(input);
    }
    if could_start || input.is_empty() {
        Parsed::Incomplete
    } else {
        Parsed::Unknown
    }
}

/// Encodes a reply exactly as the driver would send it.
pub fn encode_reply_for(reply: &Reply) -> Vec<u8> {
    let mut payload: Vec<u8> = Vec::with_capacity(12);
    let mut put = |prefix: &[u8], data: &[&[u8]]| {
        payload.extend_from_slice(prefix);
        for d in data {
            payload.extend_from_slice(d);
        }
    };
    match reply {
        Reply::None => return Vec::new(),
        Reply::Ready => return READY.to_vec(),
        Reply::FirmwareType(t) => put(b"H", &[&[t.0]]),
        Reply::FirmwareBranch(b) => put(b"F", &[&[*b]]),
        Reply::PartNumber(p) => put(b"J", &[p]),
        Reply::FirmwareVersion {
            major,
            minor,
            build,
            revision,
        } => put(
            b"V",
            &[
                &[*major, *minor],
                &build.to_be_bytes(),
                &revision.to_be_bytes(),
            ],
        ),
        Reply::DeviceId(id) => put(b"IR", &[id]),
        Reply::SerialNumber(sn) => put(b"X", &[sn]),
        Reply::Current(c) => put(b"A", &[&c.to_be_bytes()]),
        Reply::MaxCurrent(c) => put(b"CMA", &[&c.to_be_bytes()]),
        Reply::UpperCurrentLimit(c) => put(b"CUA", &[&c.to_be_bytes()]),
        Reply::LowerCurrentLimit(c) => put(b"CLA", &[&c.to_be_bytes()]),
        Reply::Temperature(t) => put(b"TCA", &[&t.to_be_bytes()]),
        Reply::TemperatureLegacy { status, raw } => put(b"TA", &[&[*status], &raw.to_be_bytes()]),
        Reply::Status(Status(s)) => put(b"S", &[&[s[3], s[2], s[1], s[0]]]),
        Reply::ModeSet { mode, range } => match range {
            Some((status, max, min)) => put(
                &[b'M', mode.letter(), b'A'],
                &[&[status.0[0]], &max.to_be_bytes(), &min.to_be_bytes()],
            ),
            None => put(&[b'M', mode.letter(), b'A'], &[]),
        },
        Reply::Mode(m) => put(b"MMA", &[&[*m]]),
        Reply::TemperatureLimits {
            status,
            max_code,
            min_code,
        } => put(
            b"PT",
            &[
                &[status.0[0]],
                &max_code.to_be_bytes(),
                &min_code.to_be_bytes(),
            ],
        ),
        Reply::FocalPower(p) => put(b"PD", &[&p.to_be_bytes()]),
    }
    encode_reply(&payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parser_recognises_partial_unknown_and_bad_crc() {
        assert_eq!(parse_command(b"T"), Parsed::Incomplete);
        assert_eq!(parse_command(b"Mw"), Parsed::Incomplete);
        assert_eq!(parse_command(b"\x0A"), Parsed::Unknown);
        let mut frame = Command::GetCurrent.encode();
        frame[4] ^= 1;
        assert_eq!(parse_command(&frame), Parsed::BadCrc(6));
    }
}

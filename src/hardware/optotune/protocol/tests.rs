//! Tests of `protocol`.

use super::*;
use proptest::prelude::*;

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

#[test]
fn crc_check_value() {
    assert_eq!(crc16_arc(b"123456789"), 0xBB3D);
}

#[test]
fn crc_of_frame_including_its_crc_is_zero() {
    let frame = Command::SetCurrent(1234).encode();
    assert_eq!(crc16_arc(&frame), 0);
}

#[test]
fn reference_sheet_examples() {
    // The MMA example in the spreadsheet has a typo; its correct CRC is 65 77.
    assert_eq!(Command::GetMode.encode(), hex("4D 4D 41 65 77"));
    // Every encoded command ends in the CRC of what precedes it, low byte first.
    for cmd in [
        Command::FirmwareType,
        Command::GetCurrent,
        Command::Temperature,
        Command::SetMode(Mode::FocalPower),
        Command::GetFocalPower,
    ] {
        let frame = cmd.encode();
        let n = frame.len();
        let crc = crc16_arc(&frame[..n - 2]).to_le_bytes();
        assert_eq!(&frame[n - 2..], &crc, "{}", cmd.name());
    }
    assert_eq!(Command::Handshake.encode(), b"Start");
    assert_eq!(
        Command::SetCurrent(-2).encode()[..4],
        [b'A', b'w', 0xFF, 0xFE]
    );
}

#[test]
fn focal_power_encodings_by_firmware_type() {
    let a = FirmwareType(b'A');
    let b = FirmwareType(b'B');
    assert_eq!(a.power_to_code(0.0).unwrap(), 1000);
    assert_eq!(a.power_to_code(15.48).unwrap(), 4096);
    assert_eq!(b.power_to_code(-2.5).unwrap(), -500);
    assert_eq!(b.code_to_power(2000), 10.0);
    assert!(b.power_to_code(f64::NAN).is_err());
    assert!(b.power_to_code(1000.0).is_err());
}

#[test]
fn current_scale_uses_4095() {
    let scale = CurrentScale::from_raw(29284);
    assert_eq!(scale.ma_to_code(292.84).unwrap(), 4095);
    assert_eq!(scale.ma_to_code(-292.84).unwrap(), -4095);
    assert!(scale.ma_to_code(300.0).is_err());
    assert!((scale.code_to_ma(4095) - 292.84).abs() < 1e-9);
}

#[test]
fn error_replies_are_typed() {
    let e1 = encode_reply(&[b'E', 1]);
    assert_eq!(
        Command::GetCurrent.decode(&e1),
        Err(ProtocolError::Driver(DriverErrorId::CrcFailed))
    );
    assert_eq!(
        Command::Temperature.decode(LEGACY_NACK),
        Err(ProtocolError::Nack)
    );
    assert_eq!(reply_len_given_first_byte(9, b'E'), 6);
    assert_eq!(reply_len_given_first_byte(9, b'N'), 3);
    assert_eq!(reply_len_given_first_byte(9, b'T'), 9);
}

#[test]
fn reply_with_line_end_bytes_in_data_and_crc_parses() {
    // Current code 0x0A0D: both data bytes are line-end characters.
    let reply = encode_reply(&[b'A', 0x0A, 0x0D]);
    assert_eq!(
        Command::GetCurrent.decode(&reply),
        Ok(Reply::Current(0x0A0D))
    );
    // Search for a current whose reply CRC itself contains 0x0A or 0x0D.
    let code = (0..i16::MAX)
        .find(|c| {
            let r = encode_reply(&[b'A', (c >> 8) as u8, *c as u8]);
            r[3] == 0x0A || r[4] == 0x0A || r[3] == 0x0D || r[4] == 0x0D
        })
        .unwrap();
    let reply = encode_reply(&[b'A', (code >> 8) as u8, code as u8]);
    assert_eq!(Command::GetCurrent.decode(&reply), Ok(Reply::Current(code)));
}

#[test]
fn corrupted_reply_is_a_crc_error() {
    let mut reply = encode_reply(&[b'T', b'C', b'A', 0x01, 0x90]);
    reply[4] ^= 0x10;
    assert!(matches!(
        Command::Temperature.decode(&reply),
        Err(ProtocolError::Crc { .. })
    ));
}

#[test]
fn status_flags_are_named() {
    let status = Status([0b1000_0100, 1, 0, 0]);
    assert_eq!(
        status.flags(),
        vec![
            "no temperature limits received",
            "temperature outside the user limits",
            "lens not compatible with the firmware"
        ]
    );
    assert!(status.no_temperature_limits());
    assert!(Status::default().flags().is_empty());
}

fn any_command() -> impl Strategy<Value = Command> {
    prop_oneof![
        Just(Command::Handshake),
        Just(Command::FirmwareType),
        Just(Command::FirmwareBranch),
        Just(Command::PartNumber),
        Just(Command::FirmwareVersion),
        Just(Command::DeviceId),
        Just(Command::SerialNumber),
        any::<i16>().prop_map(Command::SetCurrent),
        Just(Command::GetCurrent),
        Just(Command::GetMaxCurrent),
        Just(Command::GetUpperCurrentLimit),
        Just(Command::GetLowerCurrentLimit),
        Just(Command::Temperature),
        Just(Command::TemperatureLegacy),
        Just(Command::Status),
        (1u8..=6).prop_map(|n| Command::SetMode(Mode::from_number(n).unwrap())),
        Just(Command::GetMode),
        (any::<i16>(), any::<i16>())
            .prop_map(|(upper, lower)| Command::SetTemperatureLimits { upper, lower }),
        any::<i16>().prop_map(Command::SetFocalPower),
        Just(Command::GetFocalPower),
    ]
}

proptest! {
    #[test]
    fn every_command_round_trips_through_the_emulator_parser(cmd in any_command()) {
        let frame = cmd.encode();
        let parsed = crate::hardware::sim::lens_emulator::parse_command(&frame);
        prop_assert_eq!(parsed, crate::hardware::sim::lens_emulator::Parsed::Command(cmd, frame.len()));
    }

    #[test]
    fn every_reply_round_trips(cmd in any_command(), data in proptest::collection::vec(any::<u8>(), 8)) {
        if let Some((prefix, len)) = cmd.reply_shape() {
            if cmd == Command::Handshake {
                prop_assert_eq!(cmd.decode(READY), Ok(Reply::Ready));
            } else {
                let mut payload = prefix.to_vec();
                payload.extend_from_slice(&data[..len - 4 - prefix.len()]);
                let reply = encode_reply(&payload);
                let decoded = cmd.decode(&reply);
                prop_assert!(decoded.is_ok(), "{:?}", decoded);
                // Re-encoding the decoded values gives the same bytes.
                let re = crate::hardware::sim::lens_emulator::encode_reply_for(&decoded.unwrap());
                prop_assert_eq!(re, reply);
            }
        }
    }

    #[test]
    fn focal_power_codes_round_trip(code in -6000i16..6000, typ in prop_oneof![Just(b'A'), Just(b'B'), Just(b'C'), Just(b'E'), Just(b'F')]) {
        let fw = FirmwareType(typ);
        prop_assert_eq!(fw.power_to_code(fw.code_to_power(code)).unwrap(), code);
    }

    #[test]
    fn current_codes_round_trip(code in -4095i16..=4095, raw in 1000i16..30000) {
        let scale = CurrentScale::from_raw(raw);
        prop_assert_eq!(scale.ma_to_code(scale.code_to_ma(code)).unwrap(), code);
    }
}

#![allow(clippy::needless_range_loop)] // vectors compare several arrays by joint index
//! Table-driven codec vectors, written by hand from `docs/exo-h3.md`
//! (ids in decimal, DLC, little-endian int16, duty % × 36 with ±3600 = ±100 %,
//! telemetry value × 10), not from the codec's output. `src/tests.rs` holds the
//! example-based and property tests; this file walks the table: every frame the
//! codec encodes or decodes, its boundaries, its rounding, the frames it
//! refuses, and both round trips (value → bytes → value, bytes → value → bytes).
use tandem_contract::Leg;
use tandem_h3::codec::{
    duty_counts_from_pct, duty_pct_from_counts, int8_from_value, tenths_from_value, u8_from_scaled,
    value_from_tenths,
};
use tandem_h3::*;

fn frame(id: u16, bytes: &[u8]) -> CanFrame {
    CanFrame::new(id, bytes).unwrap()
}

/// A frame with `dlc` zero bytes; also DLCs a bus backend might hand over
/// beyond classic CAN's 8.
fn zeros(id: u16, dlc: u8) -> CanFrame {
    CanFrame {
        id,
        dlc,
        data: [0; 8],
    }
}

/// Command ids the codec decodes and the DLC the table gives each.
const DECODED_COMMANDS: [(u16, u8); 6] = [(71, 6), (72, 6), (73, 6), (83, 6), (84, 6), (85, 2)];
/// Command ids of the table whose layout the codec does not decode.
const UNDECODED_COMMANDS: [u16; 7] = [70, 74, 75, 76, 80, 81, 82];
/// High-resolution telemetry ids, all DLC 6.
const TELEMETRY: [u16; 10] = [50, 51, 52, 53, 54, 55, 56, 57, 58, 59];

// ---- Ids and DLCs ----------------------------------------------------------

#[test]
fn id_constants_are_the_tables_decimal_ids() {
    let commands = [
        (id::JOINT_CONTROL, 70),
        (id::CONTROL_TYPE, 71),
        (id::POSITION_SETPOINT, 72),
        (id::TORQUE_SETPOINT, 73),
        (id::STIFFNESS_SETPOINT, 74),
        (id::MIN_ANGLES, 75),
        (id::ASSISTANCE, 76),
        (id::MAX_ANGLES, 80),
        (id::EXO_COMMAND, 81),
        (id::CONFIGURATION, 82),
        (id::RIGHT_LEG_DUTY, 83),
        (id::LEFT_LEG_DUTY, 84),
        (id::COMMUNICATION_MODE, 85),
    ];
    let telemetry = [
        (id::ANGLE_RIGHT, 50),
        (id::ANGLE_LEFT, 51),
        (id::VELOCITY_RIGHT, 52),
        (id::VELOCITY_LEFT, 53),
        (id::JOINT_TORQUE_RIGHT, 54),
        (id::JOINT_TORQUE_LEFT, 55),
        (id::MOTOR_TORQUE_RIGHT, 56),
        (id::MOTOR_TORQUE_LEFT, 57),
        (id::FOOT_BATTERY, 58),
        (id::STATUS, 59),
        (id::CONFIGURATION_RESPONSE, 100),
    ];
    for (constant, table) in commands.iter().chain(telemetry.iter()) {
        assert_eq!(constant, table);
    }
    assert_eq!(id::LOW_RES, [110, 120, 130, 140, 150]);
}

#[test]
fn every_encoder_writes_the_tables_id_and_dlc_and_zeroes_the_rest() {
    let fb = FootBattery {
        heel_raw: [0xAA; 2],
        toe_raw: [0xAA; 2],
        battery_v: 25.5,
        trigger_in: 0xAA,
    };
    let st = ExoStatus {
        exo_state: 0xAA,
        app_cmd: 0xAA,
        trigger_counter: 0xAA,
        run_min: 0xAA,
        run_s: 0xAA,
        run_cs: 0xAA,
    };
    let mut frames = vec![
        (encode_duty(Leg::Right, [-1.0; 3]), 83, 6),
        (encode_duty(Leg::Left, [-1.0; 3]), 84, 6),
        (encode_control_type([ControlType::Task; 6]), 71, 6),
        (encode_position_setpoint([-1.0; 6]), 72, 6),
        (encode_torque_setpoint([-1.0; 6]), 73, 6),
        (
            encode_communication_mode(CommMode::HighResolution, TriggerOut::High),
            85,
            2,
        ),
        (encode_foot_battery(&fb), 58, 6),
        (encode_status(&st), 59, 6),
    ];
    // 50 + 2·quantity + leg: angle, velocity, joint torque, motor torque.
    for (q, quantity) in LegQuantity::ALL.iter().enumerate() {
        for (l, leg) in Leg::ALL.iter().enumerate() {
            let want = 50 + 2 * q as u16 + l as u16;
            frames.push((encode_leg_values(*quantity, *leg, [-0.1; 3]), want, 6));
        }
    }
    for (f, want_id, want_dlc) in frames {
        assert_eq!((f.id, f.dlc), (want_id, want_dlc), "{f:?}");
        // Every payload above is non-zero in every byte, so a short write shows.
        assert!(f.payload().iter().all(|&b| b != 0), "{f:?}");
        assert!(
            f.data[usize::from(want_dlc)..].iter().all(|&b| b == 0),
            "bytes past the DLC are zero: {f:?}"
        );
    }
}

// ---- Duty, frames 83 / 84 --------------------------------------------------

/// (duty %, int16 counts, little-endian bytes): 36 counts per %.
const DUTY_VECTORS: [(f64, i16, [u8; 2]); 12] = [
    (0.0, 0, [0x00, 0x00]),
    (100.0, 3600, [0x10, 0x0E]),
    (-50.0, -1800, [0xF8, 0xF8]),
    (25.0, 900, [0x84, 0x03]),
    (-25.0, -900, [0x7C, 0xFC]),
    (75.0, 2700, [0x8C, 0x0A]),
    (10.0, 360, [0x68, 0x01]),
    (-0.25, -9, [0xF7, 0xFF]),
    (2.0, 72, [0x48, 0x00]),
    (-99.0, -3564, [0x14, 0xF2]),
    // 0.125 % = 4.5 counts exactly: ties round away from zero.
    (0.125, 5, [0x05, 0x00]),
    (-0.125, -5, [0xFB, 0xFF]),
];

#[test]
fn duty_vectors_encode_in_every_joint_slot_of_both_legs() {
    for (pct, counts, bytes) in DUTY_VECTORS {
        assert_eq!(duty_counts_from_pct(pct), counts, "{pct} %");
        for (leg, want_id) in [(Leg::Right, 83), (Leg::Left, 84)] {
            for slot in 0..3 {
                let mut duty = [0.0; 3];
                duty[slot] = pct;
                let mut payload = [0u8; 6];
                payload[2 * slot..2 * slot + 2].copy_from_slice(&bytes);
                assert_eq!(
                    encode_duty(leg, duty),
                    frame(want_id, &payload),
                    "{pct} % in slot {slot} of {leg:?}"
                );
            }
        }
    }
}

#[test]
fn duty_vectors_decode_to_their_percentages() {
    for (_, counts, bytes) in DUTY_VECTORS {
        let want = f64::from(counts) / 36.0;
        let payload = [bytes, bytes, bytes].concat();
        for (fid, leg) in [(83, Leg::Right), (84, Leg::Left)] {
            assert_eq!(
                decode_command(&frame(fid, &payload)),
                Ok(Command::Duty {
                    leg,
                    duty_pct: [want; 3]
                }),
                "counts {counts}"
            );
        }
    }
    // RH, RK, RA are bytes 0–1, 2–3, 4–5: 1 %, 2 %, 3 % = 36, 72, 108.
    assert_eq!(
        decode_command(&frame(83, &[0x24, 0x00, 0x48, 0x00, 0x6C, 0x00])),
        Ok(Command::Duty {
            leg: Leg::Right,
            duty_pct: [1.0, 2.0, 3.0]
        })
    );
}

#[test]
fn duty_saturates_at_3600_counts() {
    // (input %, counts): just inside, the boundary by rounding, and far out.
    let cases = [
        (99.98, 3599),  // 3599.28
        (99.99, 3600),  // 3599.64 rounds up to the limit
        (100.0, 3600),  // exactly the limit
        (100.01, 3600), // 3600.36 would round to 3600 anyway
        (100.02, 3600), // 3600.72 saturates
        (1000.0, 3600), // 36000 fits in int16 but not the device
        (1e6, 3600),    // beyond int16 too
        (f64::MAX, 3600),
        (-99.98, -3599),
        (-100.02, -3600),
        (-1e6, -3600),
        (f64::MIN, -3600),
        (f64::MIN_POSITIVE, 0),
        (-0.0, 0),
    ];
    for (pct, counts) in cases {
        assert_eq!(duty_counts_from_pct(pct), counts, "{pct} %");
    }
    // Saturated values on the wire: +100 % = 0x0E10, −100 % = 0xF1F0.
    assert_eq!(
        encode_duty(Leg::Left, [1e6, -1e6, 100.02]),
        frame(84, &[0x10, 0x0E, 0xF0, 0xF1, 0x10, 0x0E])
    );
}

#[test]
fn duty_decoding_accepts_exactly_plus_minus_3600() {
    let at_limits = frame(84, &[0x10, 0x0E, 0xF0, 0xF1, 0x00, 0x00]);
    assert_eq!(
        decode_command(&at_limits),
        Ok(Command::Duty {
            leg: Leg::Left,
            duty_pct: [100.0, -100.0, 0.0]
        })
    );
    // Beyond ±3600 up to the int16 limits, in each slot: the error names
    // the field's first byte and its raw value.
    let beyond: [([u8; 2], i32); 4] = [
        ([0x11, 0x0E], 3601),
        ([0xEF, 0xF1], -3601),
        ([0xFF, 0x7F], 32767),
        ([0x00, 0x80], -32768),
    ];
    for (bytes, value) in beyond {
        for slot in 0..3u8 {
            let mut p = [0u8; 6];
            p[usize::from(2 * slot)..usize::from(2 * slot + 2)].copy_from_slice(&bytes);
            for fid in [83, 84] {
                assert_eq!(
                    decode_command(&frame(fid, &p)),
                    Err(FrameError::OutOfRange {
                        id: fid,
                        byte: 2 * slot,
                        value
                    }),
                    "{value} in slot {slot}"
                );
            }
        }
    }
    // The first bad field is the one reported.
    assert_eq!(
        decode_command(&frame(83, &[0, 0, 0x11, 0x0E, 0x00, 0x80])),
        Err(FrameError::OutOfRange {
            id: 83,
            byte: 2,
            value: 3601
        })
    );
}

#[test]
fn every_duty_count_survives_bytes_to_value_to_bytes() {
    for counts in -3600i16..=3600 {
        let b = counts.to_le_bytes();
        let f = frame(83, &[b[0], b[1], b[0], b[1], b[0], b[1]]);
        let Ok(Command::Duty { leg, duty_pct }) = decode_command(&f) else {
            panic!("{counts} counts refused");
        };
        assert_eq!(duty_pct_from_counts(counts), duty_pct[0]);
        assert_eq!(encode_duty(leg, duty_pct), f, "{counts} counts");
    }
}

// ---- Control type, frame 71 ------------------------------------------------

#[test]
fn control_type_codes_are_the_tables() {
    use ControlType::*;
    let table = [
        (Disabled, 0u8),
        (Position, 1),
        (Stiffness, 2),
        (Torque, 3),
        (Stopped, 5),
        (OpenLoop, 6),
        (Task, 7),
    ];
    assert_eq!(ControlType::ALL.len(), table.len());
    // One code per joint, RH..LA, each of the six non-task codes in each slot.
    let six = [Disabled, Position, Stiffness, Torque, Stopped, OpenLoop];
    for shift in 0..6 {
        let types: [ControlType; 6] = core::array::from_fn(|j| six[(j + shift) % 6]);
        let codes: [u8; 6] =
            core::array::from_fn(|j| table.iter().find(|(t, _)| *t == types[j]).unwrap().1);
        let f = encode_control_type(types);
        assert_eq!(f, frame(71, &codes));
        assert_eq!(decode_command(&f), Ok(Command::ControlType(types)));
    }
    assert_eq!(encode_control_type([Task; 6]), frame(71, &[7; 6]));
}

#[test]
fn every_control_type_byte_is_accepted_or_refused_by_the_table() {
    let defined = [0u8, 1, 2, 3, 5, 6];
    for slot in 0..6 {
        for code in 0..=255u8 {
            let mut p = [6u8; 6];
            p[slot] = code;
            let got = decode_command(&frame(71, &p));
            if defined.contains(&code) {
                assert!(got.is_ok(), "code {code} in slot {slot}: {got:?}");
            } else {
                // Undefined codes, and 7 (task) on one joint only.
                assert_eq!(
                    got,
                    Err(FrameError::OutOfRange {
                        id: 71,
                        byte: slot as u8,
                        value: i32::from(code)
                    }),
                    "code {code} in slot {slot}"
                );
            }
        }
    }
}

// ---- Setpoints, frames 72 / 73 ---------------------------------------------

#[test]
fn setpoint_vectors_are_int8_twos_complement() {
    // (value, int8 byte): whole degrees / Nm, ties away from zero, saturated.
    let cases: [(f64, u8); 12] = [
        (0.0, 0x00),
        (1.0, 0x01),
        (-1.0, 0xFF),
        (-100.0, 0x9C),
        (105.0, 0x69),
        (2.5, 0x03),
        (-2.5, 0xFD),
        (127.0, 0x7F),
        (127.5, 0x7F),
        (-128.0, 0x80),
        (-128.6, 0x80),
        (f64::NEG_INFINITY, 0x00),
    ];
    for (v, byte) in cases {
        assert_eq!(int8_from_value(v) as u8, byte, "{v}");
        for (fid, f) in [
            (72, encode_position_setpoint([v; 6])),
            (73, encode_torque_setpoint([v; 6])),
        ] {
            assert_eq!(f, frame(fid, &[byte; 6]), "{v} in frame {fid}");
        }
    }
    let p = [0x80, 0xFF, 0x00, 0x01, 0x7F, 0x9C];
    let want = [-128i8, -1, 0, 1, 127, -100];
    assert_eq!(
        decode_command(&frame(72, &p)),
        Ok(Command::PositionSetpoint { theta_deg: want })
    );
    assert_eq!(
        decode_command(&frame(73, &p)),
        Ok(Command::TorqueSetpoint { tau_nm: want })
    );
}

#[test]
fn every_setpoint_byte_survives_bytes_to_value_to_bytes() {
    for b in 0..=255u8 {
        let p = [b; 6];
        let Ok(Command::PositionSetpoint { theta_deg }) = decode_command(&frame(72, &p)) else {
            panic!("position byte {b} refused");
        };
        assert_eq!(
            encode_position_setpoint(theta_deg.map(f64::from)),
            frame(72, &p)
        );
        let Ok(Command::TorqueSetpoint { tau_nm }) = decode_command(&frame(73, &p)) else {
            panic!("torque byte {b} refused");
        };
        assert_eq!(encode_torque_setpoint(tau_nm.map(f64::from)), frame(73, &p));
    }
}

// ---- Communication mode, frame 85 ------------------------------------------

#[test]
fn every_communication_mode_byte_pair_is_accepted_or_refused_by_the_table() {
    let modes = [
        (0u8, CommMode::Stopped),
        (1, CommMode::LowResolution),
        (2, CommMode::Capture),
        (3, CommMode::HighResolution),
    ];
    let triggers = [
        (0u8, TriggerOut::Low),
        (1, TriggerOut::Pulse),
        (2, TriggerOut::High),
    ];
    for b0 in 0..=255u8 {
        for b1 in 0..=255u8 {
            let f = frame(85, &[b0, b1]);
            let mode = modes.iter().find(|(c, _)| *c == b0).map(|m| m.1);
            let trigger = triggers.iter().find(|(c, _)| *c == b1).map(|t| t.1);
            let want = match (mode, trigger) {
                (Some(mode), Some(trigger)) => {
                    assert_eq!(encode_communication_mode(mode, trigger), f);
                    Ok(Command::CommunicationMode { mode, trigger })
                }
                (None, _) => Err(FrameError::OutOfRange {
                    id: 85,
                    byte: 0,
                    value: i32::from(b0),
                }),
                (Some(_), None) => Err(FrameError::OutOfRange {
                    id: 85,
                    byte: 1,
                    value: i32::from(b1),
                }),
            };
            assert_eq!(decode_command(&f), want, "[{b0}, {b1}]");
        }
    }
}

// ---- Refused commands ------------------------------------------------------

#[test]
fn a_wrong_dlc_is_refused_for_every_decoded_command() {
    for (fid, dlc) in DECODED_COMMANDS {
        for got in (0..=8u8).chain([9, 15, 255]) {
            if got == dlc {
                continue;
            }
            assert_eq!(
                decode_command(&zeros(fid, got)),
                Err(FrameError::WrongDlc {
                    id: fid,
                    expected: dlc,
                    got
                }),
                "frame {fid} with DLC {got}"
            );
        }
    }
}

#[test]
fn undecoded_and_foreign_ids_are_refused_as_such() {
    for fid in UNDECODED_COMMANDS {
        for dlc in [0, 6, 8] {
            assert_eq!(
                decode_command(&zeros(fid, dlc)),
                Err(FrameError::Unsupported(fid))
            );
        }
    }
    let command_ids: Vec<u16> = DECODED_COMMANDS
        .iter()
        .map(|c| c.0)
        .chain(UNDECODED_COMMANDS)
        .collect();
    // Every other id, including telemetry and ids beyond 11 bits.
    for fid in (0..=0x7FFu16).chain([0x800, 0xFFFF]) {
        if command_ids.contains(&fid) {
            continue;
        }
        assert_eq!(
            decode_command(&zeros(fid, 6)),
            Err(FrameError::UnknownId(fid)),
            "id {fid}"
        );
    }
}

// ---- Leg values, frames 50..57 ---------------------------------------------

/// (value in deg, deg/s or Nm, int16 tenths, little-endian bytes).
const TENTHS_VECTORS: [(f64, i16, [u8; 2]); 14] = [
    (0.0, 0, [0x00, 0x00]),
    (12.3, 123, [0x7B, 0x00]),
    (-12.3, -123, [0x85, 0xFF]),
    (0.1, 1, [0x01, 0x00]),
    (-0.1, -1, [0xFF, 0xFF]),
    (90.0, 900, [0x84, 0x03]),
    (-30.0, -300, [0xD4, 0xFE]),
    (105.0, 1050, [0x1A, 0x04]),
    (25.6, 256, [0x00, 0x01]),
    (3276.7, 32767, [0xFF, 0x7F]),
    (-3276.8, -32768, [0x00, 0x80]),
    // 0.25 and 0.75 are 2.5 and 7.5 tenths exactly: ties away from zero.
    (0.25, 3, [0x03, 0x00]),
    (-0.25, -3, [0xFD, 0xFF]),
    (0.75, 8, [0x08, 0x00]),
];

#[test]
fn leg_value_vectors_encode_in_every_frame_and_slot() {
    for (v, tenths, bytes) in TENTHS_VECTORS {
        assert_eq!(tenths_from_value(v), tenths, "{v}");
        for quantity in LegQuantity::ALL {
            for leg in Leg::ALL {
                for slot in 0..3 {
                    let mut values = [0.0; 3];
                    values[slot] = v;
                    let mut payload = [0u8; 6];
                    payload[2 * slot..2 * slot + 2].copy_from_slice(&bytes);
                    let f = encode_leg_values(quantity, leg, values);
                    assert_eq!(f.payload(), payload, "{v} in slot {slot} of {f:?}");
                }
            }
        }
    }
}

#[test]
fn leg_values_saturate_at_the_int16_limits() {
    let cases = [
        (3276.7, i16::MAX),
        (3276.74, i16::MAX),
        (3276.75, i16::MAX), // 32767.5 would round to 32768
        (3300.0, i16::MAX),
        (1e300, i16::MAX),
        (f64::INFINITY, 0), // non-finite is 0, not a limit
        (-3276.8, i16::MIN),
        (-3276.84, i16::MIN),
        (-3276.9, i16::MIN),
        (-1e300, i16::MIN),
        (f64::NAN, 0),
        (3276.64, 32766),
        (-3276.66, -32767),
    ];
    for (v, tenths) in cases {
        assert_eq!(tenths_from_value(v), tenths, "{v}");
    }
    assert_eq!(
        encode_leg_values(LegQuantity::Velocity, Leg::Left, [5000.0, -5000.0, -0.0]),
        frame(53, &[0xFF, 0x7F, 0x00, 0x80, 0x00, 0x00])
    );
}

#[test]
fn leg_value_vectors_decode_from_every_frame() {
    for (q, quantity) in LegQuantity::ALL.iter().enumerate() {
        for (l, leg) in Leg::ALL.iter().enumerate() {
            let fid = 50 + 2 * q as u16 + l as u16;
            for (_, tenths, bytes) in TENTHS_VECTORS {
                let want = f64::from(tenths) / 10.0;
                let f = frame(fid, &[bytes, bytes, bytes].concat());
                assert_eq!(
                    decode_telemetry(&f),
                    Ok(Telemetry::LegValues {
                        quantity: *quantity,
                        leg: *leg,
                        values: [want; 3]
                    }),
                    "{tenths} tenths in frame {fid}"
                );
            }
        }
    }
    // Hip, knee, ankle are bytes 0–1, 2–3, 4–5.
    assert_eq!(
        decode_telemetry(&frame(54, &[0x0A, 0x00, 0xEC, 0xFF, 0x1E, 0x00])),
        Ok(Telemetry::LegValues {
            quantity: LegQuantity::JointTorque,
            leg: Leg::Right,
            values: [1.0, -2.0, 3.0]
        })
    );
}

#[test]
fn every_int16_survives_bytes_to_value_to_bytes() {
    for t in i16::MIN..=i16::MAX {
        let v = value_from_tenths(t);
        assert!((v * 10.0 - f64::from(t)).abs() < 1e-9, "{t}");
        assert_eq!(tenths_from_value(v), t, "{t} tenths");
    }
    // Through the frames, a sample per id.
    for fid in 50..=57u16 {
        for t in [i16::MIN, -1, 0, 1, 12345, i16::MAX] {
            let b = t.to_le_bytes();
            let f = frame(fid, &[b[0], b[1], b[1], b[0], 0x5A, 0xA5]);
            let Ok(Telemetry::LegValues {
                quantity,
                leg,
                values,
            }) = decode_telemetry(&f)
            else {
                panic!("frame {fid} refused");
            };
            assert_eq!(encode_leg_values(quantity, leg, values), f);
        }
    }
}

// ---- Foot sensors and battery (58), status (59) ----------------------------

#[test]
fn foot_battery_bytes_are_in_the_tables_order() {
    // right heel, right toe, left heel, left toe, battery × 10, trigger input.
    let f = frame(58, &[1, 2, 3, 4, 255, 7]);
    let want = FootBattery {
        heel_raw: [1, 3],
        toe_raw: [2, 4],
        battery_v: 25.5,
        trigger_in: 7,
    };
    assert_eq!(decode_telemetry(&f), Ok(Telemetry::FootBattery(want)));
    assert_eq!(encode_foot_battery(&want), f);
    // Battery: 12.25 V = 122.5 → 123 (ties away), 18 V = 180, 25.56 V
    // saturates at 255, NaN and ±inf → 0; a finite value whose × 10
    // overflows f64 still saturates (the fuzzer found it reading as 0).
    let battery = [
        (12.25, 123u8),
        (18.0, 180),
        (25.56, 255),
        (f64::NAN, 0),
        (f64::INFINITY, 0),
        (1e308, 255),
        (f64::MAX, 255),
        (-1e308, 0),
    ];
    for (v, byte) in battery {
        assert_eq!(u8_from_scaled(v, 10.0), byte, "{v} V");
        let f = encode_foot_battery(&FootBattery {
            battery_v: v,
            ..want
        });
        assert_eq!(f, frame(58, &[1, 2, 3, 4, byte, 7]), "{v} V");
    }
    assert_eq!(u8_from_scaled(1e300, 1e10), 255);
    assert_eq!(u8_from_scaled(1.0, f64::NAN), 0);
    assert_eq!(u8_from_scaled(1.0, f64::INFINITY), 0);
}

#[test]
fn every_battery_byte_survives_bytes_to_value_to_bytes() {
    for b in 0..=255u8 {
        let f = frame(58, &[b, !b, b, !b, b, !b]);
        let Ok(Telemetry::FootBattery(fb)) = decode_telemetry(&f) else {
            panic!("battery byte {b} refused");
        };
        assert!((fb.battery_v - f64::from(b) / 10.0).abs() < 1e-12);
        assert_eq!(encode_foot_battery(&fb), f);
    }
}

#[test]
fn status_bytes_are_in_the_tables_order() {
    // exo state, app command, trigger counter, run time min, s, cs.
    let f = frame(59, &[21, 52, 255, 120, 59, 99]);
    let want = ExoStatus {
        exo_state: 21,
        app_cmd: 52,
        trigger_counter: 255,
        run_min: 120,
        run_s: 59,
        run_cs: 99,
    };
    assert_eq!(decode_telemetry(&f), Ok(Telemetry::Status(want)));
    assert_eq!(encode_status(&want), f);
}

// ---- Refused telemetry -----------------------------------------------------

#[test]
fn a_wrong_dlc_is_refused_for_every_telemetry_frame() {
    for fid in TELEMETRY {
        for got in (0..=8u8).chain([9, 255]) {
            if got == 6 {
                continue;
            }
            assert_eq!(
                decode_telemetry(&zeros(fid, got)),
                Err(FrameError::WrongDlc {
                    id: fid,
                    expected: 6,
                    got
                }),
                "frame {fid} with DLC {got}"
            );
        }
    }
}

#[test]
fn low_resolution_and_foreign_ids_are_refused_as_such() {
    for fid in [100, 110, 120, 130, 140, 150] {
        assert_eq!(
            decode_telemetry(&zeros(fid, 6)),
            Err(FrameError::Unsupported(fid))
        );
    }
    for fid in (0..=0x7FFu16).chain([0x800, 0xFFFF]) {
        if TELEMETRY.contains(&fid) || [100, 110, 120, 130, 140, 150].contains(&fid) {
            continue;
        }
        assert_eq!(
            decode_telemetry(&zeros(fid, 6)),
            Err(FrameError::UnknownId(fid)),
            "id {fid}"
        );
    }
}

// ---- Assembler: bytes to SI ------------------------------------------------

#[test]
fn a_set_of_byte_vectors_assembles_to_si_in_joint_order() {
    let mut asm = TelemetryAssembler::new();
    let set = [
        // Angles, 0.1°: right 90°, −30°, 12.3°; left 45°, 105°, −0.1°.
        frame(50, &[0x84, 0x03, 0xD4, 0xFE, 0x7B, 0x00]),
        frame(51, &[0xC2, 0x01, 0x1A, 0x04, 0xFF, 0xFF]),
        // Velocities, 0.1°/s: right 180°/s, 0, 0; left 0, 0, −1000°/s.
        // (The field's own limits are decoded above; the assembler drops
        // values no joint can have, tested with its counters.)
        frame(52, &[0x08, 0x07, 0, 0, 0, 0]),
        frame(53, &[0, 0, 0, 0, 0xF0, 0xD8]),
        // Joint torques, 0.1 Nm: right 1, −2, 3 Nm; left 0.1, 0, 0.
        frame(54, &[0x0A, 0x00, 0xEC, 0xFF, 0x1E, 0x00]),
        frame(55, &[0x01, 0x00, 0, 0, 0, 0]),
        // Motor torques: right 0; left 0, 0, 152 Nm (the actuator's peak).
        frame(56, &[0; 6]),
        frame(57, &[0, 0, 0, 0, 0xF0, 0x05]),
        frame(58, &[9, 8, 7, 6, 244, 0]),
    ];
    for f in &set {
        assert_eq!(asm.push(f), None);
    }
    let s = asm
        .push(&frame(59, &[12, 0, 0, 0, 0, 0]))
        .expect("frame 59 closes the set");
    let deg = [90.0, -30.0, 12.3, 45.0, 105.0, -0.1];
    for j in 0..6 {
        assert!((s.theta_rad[j] - deg[j] * core::f64::consts::PI / 180.0).abs() < 1e-12);
    }
    assert!((s.omega_rad_s[0] - core::f64::consts::PI).abs() < 1e-12);
    assert!((s.omega_rad_s[5] + 1000f64.to_radians()).abs() < 1e-12);
    let tau_joint = [1.0, -2.0, 3.0, 0.1, 0.0, 0.0];
    let tau_motor = [0.0, 0.0, 0.0, 0.0, 0.0, 152.0];
    for j in 0..6 {
        assert!(
            (s.tau_joint_nm[j] - tau_joint[j]).abs() < 1e-12,
            "joint {j}"
        );
        assert!(
            (s.tau_motor_nm[j] - tau_motor[j]).abs() < 1e-12,
            "joint {j}"
        );
    }
    assert_eq!((s.heel_raw, s.toe_raw), ([9, 7], [8, 6]));
    assert!((s.battery_v - 24.4).abs() < 1e-12);
    assert_eq!(s.exo_state, 12);
    assert!(s.is_complete());
}

// ---- Round trips: value → bytes → value, for every frame type ---------------

#[test]
fn every_frame_type_round_trips_values_through_bytes() {
    // Inputs off the grid: the decoded value is the saturated input within
    // half a step (a duty count is 1/36 %, a tenth 0.1, a setpoint 1).
    let duty = [37.777, -100.5, 0.01];
    for leg in Leg::ALL {
        let Ok(Command::Duty { leg: l, duty_pct }) = decode_command(&encode_duty(leg, duty)) else {
            panic!("duty refused");
        };
        assert_eq!(l, leg);
        for k in 0..3 {
            let want = duty[k].clamp(-100.0, 100.0);
            assert!((duty_pct[k] - want).abs() <= 0.5 / 36.0, "{k}");
        }
    }
    let values = [-3300.0, 123.456, -0.04];
    for quantity in LegQuantity::ALL {
        for leg in Leg::ALL {
            let f = encode_leg_values(quantity, leg, values);
            let Ok(Telemetry::LegValues {
                quantity: q,
                leg: l,
                values: got,
            }) = decode_telemetry(&f)
            else {
                panic!("{f:?} refused");
            };
            assert_eq!((q, l), (quantity, leg));
            for k in 0..3 {
                let want = values[k].clamp(-3276.8, 3276.7);
                assert!((got[k] - want).abs() <= 0.05 + 1e-9, "{k}: {}", got[k]);
            }
        }
    }
    let sp = [-0.4, 0.6, 99.5, -300.0, 126.9, -127.49];
    let Ok(Command::PositionSetpoint { theta_deg }) = decode_command(&encode_position_setpoint(sp))
    else {
        panic!("position setpoint refused");
    };
    let Ok(Command::TorqueSetpoint { tau_nm }) = decode_command(&encode_torque_setpoint(sp)) else {
        panic!("torque setpoint refused");
    };
    for j in 0..6 {
        let want = sp[j].clamp(-128.0, 127.0);
        assert!((f64::from(theta_deg[j]) - want).abs() <= 0.5, "{j}");
        assert_eq!(theta_deg[j], tau_nm[j]);
    }
    let types = [ControlType::OpenLoop; 6];
    assert_eq!(
        decode_command(&encode_control_type(types)),
        Ok(Command::ControlType(types))
    );
    let fb = FootBattery {
        heel_raw: [0, 255],
        toe_raw: [128, 1],
        battery_v: 21.04,
        trigger_in: 2,
    };
    let Ok(Telemetry::FootBattery(got)) = decode_telemetry(&encode_foot_battery(&fb)) else {
        panic!("frame 58 refused");
    };
    assert_eq!(
        (got.heel_raw, got.toe_raw, got.trigger_in),
        ([0, 255], [128, 1], 2)
    );
    assert!((got.battery_v - 21.0).abs() < 1e-12);
    let st = ExoStatus {
        exo_state: 16,
        app_cmd: 1,
        trigger_counter: 3,
        run_min: 255,
        run_s: 0,
        run_cs: 50,
    };
    assert_eq!(
        decode_telemetry(&encode_status(&st)),
        Ok(Telemetry::Status(st))
    );
}

//! Arbitrary frames into every decoder, the PC's telemetry assembler and the
//! emulated main controller: none may panic, and whatever they accept must
//! be a value the protocol can carry, which re-encodes to the same bytes.
//!
//! Input: records of 11 bytes, `id` (u16 LE, all 16 bits, so ids beyond 11
//! bits are tried), `dlc` (u8, all 256 values), 8 data bytes. A short tail
//! is zero-padded. Records form one stream, so the assembler's and the MC's
//! state carry from frame to frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tandem_contract::{Leg, N_JOINTS};
use tandem_h3::codec::DUTY_MAX_PCT;
use tandem_h3::*;
use tandem_sim::mc::{DriveMode, MainController, McParams, PlantReadout, TELEMETRY_FRAMES};

/// Largest magnitude of an int16 tenths field, in its unit (deg, deg/s, Nm).
const TENTHS_LIMIT: f64 = 3276.8;
/// Frame 58's battery byte / 10.
const BATTERY_MAX_V: f64 = 25.5;
/// Record size: id (2) + dlc (1) + data (8).
const RECORD: usize = 11;

fuzz_target!(|input: &[u8]| {
    let mut asm = TelemetryAssembler::new();
    let mut mc = MainController::new(McParams::default()).expect("default MC parameters");
    let mut pushed = 0u64;
    let mut accepted = 0u64;
    let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
    for (k, rec) in input.chunks(RECORD).enumerate() {
        let mut r = [0u8; RECORD];
        r[..rec.len()].copy_from_slice(rec);
        let f = CanFrame {
            id: u16::from_le_bytes([r[0], r[1]]),
            dlc: r[2],
            data: r[3..].try_into().unwrap(),
        };
        check_command(&f);
        let telemetry_ok = check_telemetry(&f);

        pushed += 1;
        accepted += u64::from(telemetry_ok && f.id != id::STATUS);
        if let Some(set) = asm.push(&f) {
            check_set(&set);
        }

        // One millisecond per record: the MC's watchdog and telemetry clock
        // advance as a real stream's would.
        let now_s = k as f64 * 1e-3;
        mc.on_frame(&f, now_s);
        let drive = mc.drive(now_s);
        for m in drive.mode {
            if let DriveMode::Duty(d) = m {
                assert!(d.is_finite() && d.abs() <= DUTY_MAX_PCT, "drive duty {d}");
            }
        }
        let n = mc.telemetry(now_s, &PlantReadout::default(), &mut out);
        assert!(n == 0 || n == TELEMETRY_FRAMES);
        for t in &out[..n] {
            assert!(
                decode_telemetry(t).is_ok(),
                "the MC sent a frame it cannot decode: {t:?}"
            );
        }
    }
    let c = asm.counters;
    assert_eq!(
        c.sets + c.malformed + c.unknown_id + accepted,
        pushed,
        "every frame is a set, counted as refused, or stored: {c:?}"
    );
    assert!(c.incomplete_sets <= c.sets);
});

/// A command the codec accepts has the table's DLC and fields in range and
/// re-encodes to its own payload; a refusal names this frame.
fn check_command(f: &CanFrame) {
    match decode_command(f) {
        Ok(cmd) => {
            let again = match cmd {
                Command::Duty { leg, duty_pct } => {
                    let want_id = match leg {
                        Leg::Right => id::RIGHT_LEG_DUTY,
                        Leg::Left => id::LEFT_LEG_DUTY,
                    };
                    assert_eq!(f.id, want_id);
                    for d in duty_pct {
                        assert!(d.is_finite() && d.abs() <= DUTY_MAX_PCT, "duty {d}");
                    }
                    encode_duty(leg, duty_pct)
                }
                Command::ControlType(types) => {
                    let n_task = types.iter().filter(|&&t| t == ControlType::Task).count();
                    assert!(n_task == 0 || n_task == N_JOINTS, "{types:?}");
                    encode_control_type(types)
                }
                Command::CommunicationMode { mode, trigger } => {
                    encode_communication_mode(mode, trigger)
                }
                Command::PositionSetpoint { theta_deg } => {
                    encode_position_setpoint(theta_deg.map(f64::from))
                }
                Command::TorqueSetpoint { tau_nm } => encode_torque_setpoint(tau_nm.map(f64::from)),
            };
            assert_eq!((again.id, again.dlc), (f.id, f.dlc), "{cmd:?}");
            assert_eq!(again.payload(), f.payload(), "{cmd:?}");
        }
        Err(e) => check_error(f, e),
    }
}

/// Telemetry the codec accepts is finite, within its field's range and
/// re-encodes to its own payload. Returns whether it was accepted.
fn check_telemetry(f: &CanFrame) -> bool {
    match decode_telemetry(f) {
        Ok(t) => {
            let again = match t {
                Telemetry::LegValues {
                    quantity,
                    leg,
                    values,
                } => {
                    assert_eq!(f.id, quantity.frame_id(leg));
                    for v in values {
                        assert!(v.is_finite() && v.abs() <= TENTHS_LIMIT, "{v}");
                    }
                    encode_leg_values(quantity, leg, values)
                }
                Telemetry::FootBattery(fb) => {
                    let v = fb.battery_v;
                    assert!(v.is_finite() && (0.0..=BATTERY_MAX_V).contains(&v), "{v}");
                    encode_foot_battery(&fb)
                }
                Telemetry::Status(st) => encode_status(&st),
            };
            assert_eq!((again.id, again.dlc), (f.id, f.dlc), "{t:?}");
            assert_eq!(again.payload(), f.payload(), "{t:?}");
            true
        }
        Err(e) => {
            check_error(f, e);
            false
        }
    }
}

/// An error is about this frame, points inside its payload, and prints as
/// one line.
fn check_error(f: &CanFrame, e: FrameError) {
    match e {
        FrameError::WrongDlc { id, expected, got } => {
            assert_eq!((id, got), (f.id, f.dlc));
            assert_ne!(expected, got);
        }
        FrameError::UnknownId(id) | FrameError::Unsupported(id) => assert_eq!(id, f.id),
        FrameError::OutOfRange { id, byte, .. } => {
            assert_eq!(id, f.id);
            assert!(byte < f.dlc, "{e:?} points past the payload");
        }
        FrameError::InvalidId(_) | FrameError::PayloadTooLong { .. } => {
            panic!("decoders refuse with their own errors, got {e:?}")
        }
    }
    assert!(!e.to_string().contains('\n'), "{e}");
}

/// A set holds finite SI values within what the frames can carry.
fn check_set(s: &TelemetrySet) {
    let rad_limit = TENTHS_LIMIT.to_radians();
    for j in 0..N_JOINTS {
        for (v, limit) in [
            (s.theta_rad[j], rad_limit),
            (s.omega_rad_s[j], rad_limit),
            (s.tau_joint_nm[j], TENTHS_LIMIT),
            (s.tau_motor_nm[j], TENTHS_LIMIT),
        ] {
            assert!(v.is_finite() && v.abs() <= limit, "joint {j}: {v}");
        }
    }
    assert!(s.battery_v.is_finite() && (0.0..=BATTERY_MAX_V).contains(&s.battery_v));
    assert_eq!(s.fresh_mask & !0b11_1111, 0, "{:#b}", s.fresh_mask);
    for leg in [0b000_111u8, 0b111_000] {
        let m = s.fresh_mask & leg;
        assert!(
            m == 0 || m == leg,
            "a leg is fresh as a whole: {:#b}",
            s.fresh_mask
        );
    }
}

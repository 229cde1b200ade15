//! Arbitrary f64s (NaN, ±inf, subnormals, huge values included) into every
//! encoder: none may panic, each writes its table id and DLC, and decoding
//! what it wrote gives back the saturated input within half a step for a
//! finite input (the codec rounds to nearest), 0 for a non-finite one.
//!
//! Input: a stream of operations. Each starts with a selector byte (which
//! encoder, and a leg or quantity in its upper bits); the encoder's f64s
//! follow as 8 little-endian bytes each, so every bit pattern is reachable.
//! A short tail is zero-padded.
#![no_main]

use libfuzzer_sys::fuzz_target;
use tandem_contract::{Leg, N_JOINTS};
use tandem_h3::codec::{
    DUTY_COUNTS_PER_PCT, DUTY_MAX_PCT, TELEMETRY_STEPS_PER_UNIT, duty_counts_from_pct,
    int8_from_value, tenths_from_value, u8_from_scaled,
};
use tandem_h3::*;

/// Rounding to nearest is within half a step; this covers the product's
/// own floating-point error at the largest field values (~1e-12).
const SLACK: f64 = 1e-9;

struct Input<'a> {
    bytes: &'a [u8],
}

impl Input<'_> {
    fn byte(&mut self) -> u8 {
        let (b, rest) = self
            .bytes
            .split_first()
            .map_or((0, &[][..]), |(b, r)| (*b, r));
        self.bytes = rest;
        b
    }

    fn f64(&mut self) -> f64 {
        let mut b = [0u8; 8];
        for x in &mut b {
            *x = self.byte();
        }
        f64::from_le_bytes(b)
    }

    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        core::array::from_fn(|_| self.f64())
    }
}

/// What decoding `x`'s encoding must give: `x` saturated at `lo..=hi`, or 0
/// when `x` is not finite.
fn expected(x: f64, lo: f64, hi: f64) -> f64 {
    if x.is_finite() { x.clamp(lo, hi) } else { 0.0 }
}

fn assert_within(got: f64, x: f64, lo: f64, hi: f64, step: f64) {
    let want = expected(x, lo, hi);
    assert!(
        got.is_finite() && (got - want).abs() <= 0.5 * step + SLACK,
        "{x} decoded as {got}, want {want} ± {}",
        0.5 * step
    );
}

fuzz_target!(|data: &[u8]| {
    let mut input = Input { bytes: data };
    while !input.bytes.is_empty() {
        let sel = input.byte();
        let leg = if sel & 0x10 == 0 {
            Leg::Right
        } else {
            Leg::Left
        };
        match sel % 8 {
            0 => duty(leg, input.f64s()),
            1 => {
                let quantity = LegQuantity::ALL[usize::from(sel >> 5) % 4];
                leg_values(quantity, leg, input.f64s());
            }
            2 => setpoints(input.f64s()),
            3 => foot_battery(
                input.f64(),
                [input.byte(), input.byte(), input.byte(), input.byte()],
            ),
            4 => control_type(core::array::from_fn(|_| input.byte())),
            5 => communication_mode(input.byte(), input.byte()),
            6 => status(core::array::from_fn(|_| input.byte())),
            _ => scalings(input.f64(), input.f64()),
        }
    }
});

fn duty(leg: Leg, x: [f64; 3]) {
    let f = encode_duty(leg, x);
    let want_id = match leg {
        Leg::Right => id::RIGHT_LEG_DUTY,
        Leg::Left => id::LEFT_LEG_DUTY,
    };
    assert_eq!((f.id, f.dlc), (want_id, 6));
    match decode_command(&f) {
        Ok(Command::Duty { leg: l, duty_pct }) => {
            assert_eq!(l, leg);
            for k in 0..3 {
                let step = 1.0 / DUTY_COUNTS_PER_PCT;
                assert_within(duty_pct[k], x[k], -DUTY_MAX_PCT, DUTY_MAX_PCT, step);
            }
        }
        other => panic!("{x:?} encoded as {f:?}, decoded as {other:?}"),
    }
}

fn leg_values(quantity: LegQuantity, leg: Leg, x: [f64; 3]) {
    let f = encode_leg_values(quantity, leg, x);
    assert_eq!((f.id, f.dlc), (quantity.frame_id(leg), 6));
    assert!((id::ANGLE_RIGHT..=id::MOTOR_TORQUE_LEFT).contains(&f.id));
    match decode_telemetry(&f) {
        Ok(Telemetry::LegValues {
            quantity: q,
            leg: l,
            values,
        }) => {
            assert_eq!((q, l), (quantity, leg));
            for k in 0..3 {
                let step = 1.0 / TELEMETRY_STEPS_PER_UNIT;
                // int16 tenths: −3276.8..=3276.7.
                assert_within(values[k], x[k], -3276.8, 3276.7, step);
            }
        }
        other => panic!("{x:?} encoded as {f:?}, decoded as {other:?}"),
    }
}

fn setpoints(x: [f64; N_JOINTS]) {
    let p = encode_position_setpoint(x);
    let t = encode_torque_setpoint(x);
    assert_eq!(
        (p.id, p.dlc, t.id, t.dlc),
        (id::POSITION_SETPOINT, 6, id::TORQUE_SETPOINT, 6)
    );
    let (Ok(Command::PositionSetpoint { theta_deg }), Ok(Command::TorqueSetpoint { tau_nm })) =
        (decode_command(&p), decode_command(&t))
    else {
        panic!("{x:?} encoded as {p:?} / {t:?} and refused");
    };
    for j in 0..N_JOINTS {
        assert_within(f64::from(theta_deg[j]), x[j], -128.0, 127.0, 1.0);
        assert_eq!(theta_deg[j], tau_nm[j]);
    }
}

fn foot_battery(battery_v: f64, raw: [u8; 4]) {
    let fb = FootBattery {
        heel_raw: [raw[0], raw[1]],
        toe_raw: [raw[2], raw[3]],
        battery_v,
        trigger_in: raw[0] ^ raw[3],
    };
    let f = encode_foot_battery(&fb);
    assert_eq!((f.id, f.dlc), (id::FOOT_BATTERY, 6));
    match decode_telemetry(&f) {
        Ok(Telemetry::FootBattery(got)) => {
            assert_eq!((got.heel_raw, got.toe_raw), (fb.heel_raw, fb.toe_raw));
            assert_eq!(got.trigger_in, fb.trigger_in);
            assert_within(got.battery_v, battery_v, 0.0, 25.5, 0.1);
        }
        other => panic!("{fb:?} encoded as {f:?}, decoded as {other:?}"),
    }
}

fn control_type(codes: [u8; N_JOINTS]) {
    let all = ControlType::ALL;
    let types = codes.map(|c| all[usize::from(c) % all.len()]);
    let f = encode_control_type(types);
    assert_eq!((f.id, f.dlc), (id::CONTROL_TYPE, 6));
    let n_task = types.iter().filter(|&&t| t == ControlType::Task).count();
    match decode_command(&f) {
        Ok(Command::ControlType(got)) => {
            assert!(n_task == 0 || n_task == N_JOINTS);
            assert_eq!(got, types);
        }
        // The device requires task control on all six joints or none.
        Err(FrameError::OutOfRange {
            id: 71,
            byte,
            value: 7,
        }) => {
            assert!(n_task != 0 && n_task != N_JOINTS);
            assert_eq!(types[usize::from(byte)], ControlType::Task);
        }
        other => panic!("{types:?} encoded as {f:?}, decoded as {other:?}"),
    }
}

fn communication_mode(m: u8, t: u8) {
    let (Some(mode), Some(trigger)) = (CommMode::from_u8(m % 4), TriggerOut::from_u8(t % 3)) else {
        panic!("every mode 0..=3 and trigger 0..=2 is defined");
    };
    let f = encode_communication_mode(mode, trigger);
    assert_eq!((f.id, f.dlc), (id::COMMUNICATION_MODE, 2));
    assert_eq!(
        decode_command(&f),
        Ok(Command::CommunicationMode { mode, trigger })
    );
}

fn status(b: [u8; 6]) {
    let st = ExoStatus {
        exo_state: b[0],
        app_cmd: b[1],
        trigger_counter: b[2],
        run_min: b[3],
        run_s: b[4],
        run_cs: b[5],
    };
    let f = encode_status(&st);
    assert_eq!((f.id, f.dlc), (id::STATUS, 6));
    assert_eq!(decode_telemetry(&f), Ok(Telemetry::Status(st)));
}

/// The scalar conversions on their own, including `u8_from_scaled` with an
/// arbitrary scale (the MC's pressure full scale is configurable).
fn scalings(x: f64, scale: f64) {
    let c = duty_counts_from_pct(x);
    assert!(c.unsigned_abs() <= 3600, "{x} % → {c} counts");
    let t = tenths_from_value(x);
    if !x.is_finite() {
        assert_eq!((c, t, int8_from_value(x)), (0, 0, 0));
    }
    let i = int8_from_value(x);
    if x.is_finite() && x.abs() < 100.0 {
        // Inside every field's range nothing saturates: the step bound holds.
        assert!((f64::from(i) - x).abs() <= 0.5 + SLACK);
        assert!((f64::from(t) / 10.0 - x).abs() <= 0.05 + SLACK);
    }
    let u = u8_from_scaled(x, scale);
    if x.is_finite() && scale.is_finite() {
        // A product that overflows to ±inf saturates like any other.
        let want = (x * scale).clamp(0.0, 255.0);
        assert!(
            (f64::from(u) - want).abs() <= 0.5 + SLACK,
            "{x}·{scale} → {u}"
        );
    } else {
        assert_eq!(u, 0, "{x}·{scale}");
    }
}

#![allow(clippy::needless_range_loop)] // tests compare several arrays by joint index
//! Byte vectors below are written by hand from the docs/exo-h3.md table: ids in
//! decimal, little-endian int16, ×10 telemetry, ×36 duty.
use crate::codec::{
    DUTY_MAX_COUNTS, duty_counts_from_pct, exo_state, int8_from_value, tenths_from_value,
};
use crate::*;
use proptest::prelude::*;
use std::collections::VecDeque;
use tandem_contract::Leg;

fn frame(id: u16, bytes: &[u8]) -> CanFrame {
    CanFrame::new(id, bytes).unwrap()
}

// ---- PC → MC -------------------------------------------------------------

#[test]
fn duty_frames_match_the_table() {
    // 50 % = 1800 = 0x0708; −100 % = −3600 = 0xF1F0; 12.5 % = 450 = 0x01C2.
    let f = encode_duty(Leg::Right, [50.0, -100.0, 12.5]);
    assert_eq!(
        f,
        frame(83, &[0x08, 0x07, 0xF0, 0xF1, 0xC2, 0x01]),
        "right leg duty is id 83"
    );
    assert_eq!(
        decode_command(&f),
        Ok(Command::Duty {
            leg: Leg::Right,
            duty_pct: [50.0, -100.0, 12.5]
        })
    );
    let f = encode_duty(Leg::Left, [1.0, 0.0, -0.5]);
    // 1 % = 36 = 0x0024; −0.5 % = −18 = 0xFFEE.
    assert_eq!(f, frame(84, &[0x24, 0x00, 0x00, 0x00, 0xEE, 0xFF]));
}

#[test]
fn duty_saturates_at_100_pct_and_non_finite_is_zero() {
    let f = encode_duty(Leg::Left, [150.0, -1e9, f64::NAN]);
    assert_eq!(f, frame(84, &[0x10, 0x0E, 0xF0, 0xF1, 0x00, 0x00]));
    let f = encode_duty(Leg::Right, [f64::INFINITY, f64::NEG_INFINITY, 100.01]);
    assert_eq!(f, frame(83, &[0x00, 0x00, 0x00, 0x00, 0x10, 0x0E]));
    assert_eq!(duty_counts_from_pct(-100.0), -DUTY_MAX_COUNTS);
}

#[test]
fn duty_rounds_to_the_nearest_count() {
    // 0.01 % = 0.36 counts → 0; 0.02 % = 0.72 → 1; −0.02 % → −1.
    assert_eq!(duty_counts_from_pct(0.01), 0);
    assert_eq!(duty_counts_from_pct(0.02), 1);
    assert_eq!(duty_counts_from_pct(-0.02), -1);
}

#[test]
fn control_type_frame_matches_the_table() {
    use ControlType::*;
    let types = [OpenLoop, OpenLoop, OpenLoop, Stopped, Disabled, Position];
    let f = encode_control_type(types);
    assert_eq!(f, frame(71, &[6, 6, 6, 5, 0, 1]));
    assert_eq!(decode_command(&f), Ok(Command::ControlType(types)));
    let all_task = frame(71, &[7; 6]);
    assert_eq!(
        decode_command(&all_task),
        Ok(Command::ControlType([Task; 6]))
    );
}

#[test]
fn communication_mode_frame_matches_the_table() {
    let f = encode_communication_mode(CommMode::HighResolution, TriggerOut::Pulse);
    assert_eq!(f, frame(85, &[3, 1]));
    assert_eq!(
        decode_command(&f),
        Ok(Command::CommunicationMode {
            mode: CommMode::HighResolution,
            trigger: TriggerOut::Pulse
        })
    );
    let f = encode_communication_mode(CommMode::Stopped, TriggerOut::High);
    assert_eq!(f, frame(85, &[0, 2]));
}

#[test]
fn setpoints_are_int8_rounded_and_saturated() {
    let f = encode_position_setpoint([10.4, -10.6, 200.0, -200.0, f64::NAN, 0.5]);
    assert_eq!(f, frame(72, &[10, 0xF5, 0x7F, 0x80, 0x00, 0x01]));
    assert_eq!(
        decode_command(&f),
        Ok(Command::PositionSetpoint {
            theta_deg: [10, -11, 127, -128, 0, 1]
        })
    );
    let f = encode_torque_setpoint([-1.0, 49.6, 0.0, 0.0, 0.0, f64::INFINITY]);
    assert_eq!(f, frame(73, &[0xFF, 50, 0, 0, 0, 0]));
    assert_eq!(int8_from_value(-127.5), -128);
}

#[test]
fn command_errors_name_what_is_wrong() {
    // 3601 = 0x0E11, one count beyond 100 %.
    let over = frame(83, &[0x11, 0x0E, 0, 0, 0, 0]);
    assert_eq!(
        decode_command(&over),
        Err(FrameError::OutOfRange {
            id: 83,
            byte: 0,
            value: 3601
        })
    );
    // −3601 = 0xF1EF in the ankle field.
    let under = frame(84, &[0, 0, 0, 0, 0xEF, 0xF1]);
    assert_eq!(
        decode_command(&under),
        Err(FrameError::OutOfRange {
            id: 84,
            byte: 4,
            value: -3601
        })
    );
    assert_eq!(
        decode_command(&frame(83, &[0, 0, 0, 0, 0])),
        Err(FrameError::WrongDlc {
            id: 83,
            expected: 6,
            got: 5
        })
    );
    assert_eq!(
        decode_command(&frame(85, &[3])),
        Err(FrameError::WrongDlc {
            id: 85,
            expected: 2,
            got: 1
        })
    );
    for (code, byte) in [(4u8, 2u8), (8, 5), (255, 0)] {
        let mut p = [6u8; 6];
        p[usize::from(byte)] = code;
        assert_eq!(
            decode_command(&frame(71, &p)),
            Err(FrameError::OutOfRange {
                id: 71,
                byte,
                value: i32::from(code)
            }),
            "control type code {code} is not defined"
        );
    }
    assert_eq!(
        decode_command(&frame(71, &[6, 6, 7, 6, 6, 6])),
        Err(FrameError::OutOfRange {
            id: 71,
            byte: 2,
            value: 7
        }),
        "task control needs all six joints"
    );
    assert_eq!(
        decode_command(&frame(85, &[4, 0])),
        Err(FrameError::OutOfRange {
            id: 85,
            byte: 0,
            value: 4
        })
    );
    assert_eq!(
        decode_command(&frame(85, &[3, 3])),
        Err(FrameError::OutOfRange {
            id: 85,
            byte: 1,
            value: 3
        })
    );
    assert_eq!(
        decode_command(&frame(50, &[0; 6])),
        Err(FrameError::UnknownId(50)),
        "telemetry is not a command"
    );
    assert_eq!(
        decode_command(&frame(0x123, &[])),
        Err(FrameError::UnknownId(0x123))
    );
    assert_eq!(
        decode_command(&frame(82, &[0; 8])),
        Err(FrameError::Unsupported(82))
    );
}

// ---- MC → PC -------------------------------------------------------------

#[test]
fn leg_value_frames_match_the_table() {
    // 12.34 → 123 = 0x007B; −0.26 → −3 = 0xFFFD; 3276.8 saturates at 0x7FFF.
    let f = encode_leg_values(LegQuantity::Angle, Leg::Left, [12.34, -0.26, 3276.8]);
    assert_eq!(f, frame(51, &[0x7B, 0x00, 0xFD, 0xFF, 0xFF, 0x7F]));
    // −4000 saturates at −32768 = 0x8000; NaN → 0; 1.25 → 12.5 → 13 = 0x000D.
    let f = encode_leg_values(
        LegQuantity::MotorTorque,
        Leg::Right,
        [-4000.0, f64::NAN, 1.25],
    );
    assert_eq!(f, frame(56, &[0x00, 0x80, 0x00, 0x00, 0x0D, 0x00]));
    assert_eq!(
        decode_telemetry(&f),
        Ok(Telemetry::LegValues {
            quantity: LegQuantity::MotorTorque,
            leg: Leg::Right,
            values: [-3276.8, 0.0, 1.3]
        })
    );
    let ids: Vec<u16> = LegQuantity::ALL
        .iter()
        .flat_map(|q| Leg::ALL.map(|l| q.frame_id(l)))
        .collect();
    assert_eq!(ids, [50, 51, 52, 53, 54, 55, 56, 57]);
    assert_eq!(tenths_from_value(-3276.85), i16::MIN);
}

#[test]
fn foot_battery_and_status_frames_match_the_table() {
    let fb = FootBattery {
        heel_raw: [10, 30],
        toe_raw: [20, 40],
        battery_v: 24.36,
        trigger_in: 1,
    };
    let f = encode_foot_battery(&fb);
    assert_eq!(f, frame(58, &[10, 20, 30, 40, 244, 1]));
    assert_eq!(
        decode_telemetry(&f),
        Ok(Telemetry::FootBattery(FootBattery {
            battery_v: 24.4,
            ..fb
        }))
    );
    let high = encode_foot_battery(&FootBattery {
        battery_v: 30.0,
        ..fb
    });
    assert_eq!(high.data[4], 255, "battery saturates at 25.5 V");
    let low = encode_foot_battery(&FootBattery {
        battery_v: -1.0,
        ..fb
    });
    assert_eq!(low.data[4], 0);

    let st = ExoStatus {
        exo_state: exo_state::ALL_JOINTS_BLOCKED,
        app_cmd: 0,
        trigger_counter: 2,
        run_min: 5,
        run_s: 30,
        run_cs: 99,
    };
    let f = encode_status(&st);
    assert_eq!(f, frame(59, &[19, 0, 2, 5, 30, 99]));
    assert_eq!(decode_telemetry(&f), Ok(Telemetry::Status(st)));
}

#[test]
fn telemetry_errors_name_what_is_wrong() {
    assert_eq!(
        decode_telemetry(&frame(50, &[0; 8])),
        Err(FrameError::WrongDlc {
            id: 50,
            expected: 6,
            got: 8
        })
    );
    assert_eq!(
        decode_telemetry(&frame(83, &[0; 6])),
        Err(FrameError::UnknownId(83))
    );
    assert_eq!(
        decode_telemetry(&frame(110, &[0; 6])),
        Err(FrameError::Unsupported(110)),
        "low-resolution frames are not decoded"
    );
}

#[test]
fn frame_construction_refuses_what_classic_can_cannot_carry() {
    assert_eq!(CanFrame::new(0x800, &[]), Err(FrameError::InvalidId(0x800)));
    assert_eq!(
        CanFrame::new(1, &[0; 9]),
        Err(FrameError::PayloadTooLong { id: 1, len: 9 })
    );
    let f = CanFrame::new(0x7FF, &[1, 2]).unwrap();
    assert_eq!((f.dlc, f.payload()), (2, &[1u8, 2][..]));
    let odd = CanFrame {
        id: 1,
        dlc: 15,
        data: [0; 8],
    };
    assert_eq!(odd.payload().len(), 8);
}

#[test]
fn error_messages_are_one_line_with_a_fix() {
    let frame_errors = [
        FrameError::InvalidId(0x900),
        FrameError::PayloadTooLong { id: 1, len: 9 },
        FrameError::WrongDlc {
            id: 83,
            expected: 6,
            got: 2,
        },
        FrameError::UnknownId(7),
        FrameError::Unsupported(110),
        FrameError::OutOfRange {
            id: 71,
            byte: 0,
            value: 4,
        },
    ];
    let bus_errors = [
        BusError::TxQueueFull,
        BusError::Down,
        BusError::BusOff,
        BusError::Io(19),
    ];
    let texts = frame_errors
        .iter()
        .map(|e| e.to_string())
        .chain(bus_errors.iter().map(|e| e.to_string()));
    for t in texts {
        assert!(!t.contains('\n'), "{t}");
        assert!(t.contains(':'), "problem, then fix after a colon: {t}");
    }
}

// ---- Assembler -----------------------------------------------------------

fn full_set(theta_deg: [f64; 6]) -> Vec<CanFrame> {
    let mut v = Vec::new();
    for q in LegQuantity::ALL {
        for leg in Leg::ALL {
            let b = leg as usize * 3;
            let vals = [theta_deg[b], theta_deg[b + 1], theta_deg[b + 2]];
            v.push(encode_leg_values(
                q,
                leg,
                vals.map(|x| x * (q as u8 + 1) as f64),
            ));
        }
    }
    v.push(encode_foot_battery(&FootBattery {
        heel_raw: [1, 2],
        toe_raw: [3, 4],
        battery_v: 24.0,
        trigger_in: 0,
    }));
    v.push(encode_status(&ExoStatus {
        exo_state: 0,
        ..Default::default()
    }));
    v
}

#[test]
fn assembler_yields_a_set_in_si_on_frame_59() {
    let theta_deg = [10.0, 20.0, -5.0, 30.0, 60.0, 15.0];
    let mut asm = TelemetryAssembler::new();
    let frames = full_set(theta_deg);
    let (last, rest) = frames.split_last().unwrap();
    for f in rest {
        assert_eq!(asm.push(f), None, "no set before frame 59");
    }
    let s = asm.push(last).expect("frame 59 closes the set");
    assert!(s.is_complete());
    for j in 0..6 {
        assert!((s.theta_rad[j] - theta_deg[j].to_radians()).abs() < 1e-12);
        assert!((s.omega_rad_s[j] - (2.0 * theta_deg[j]).to_radians()).abs() < 1e-12);
        assert!((s.tau_joint_nm[j] - 3.0 * theta_deg[j]).abs() < 1e-9);
        assert!((s.tau_motor_nm[j] - 4.0 * theta_deg[j]).abs() < 1e-9);
    }
    assert_eq!((s.heel_raw, s.toe_raw, s.battery_v), ([1, 2], [3, 4], 24.0));
    assert_eq!(asm.counters.sets, 1);
    assert_eq!(asm.counters.incomplete_sets, 0);
}

#[test]
fn missing_frames_leave_their_joints_not_fresh() {
    let mut asm = TelemetryAssembler::new();
    let frames = full_set([1.0; 6]);
    // Drop frame 55 (left joint torque): the left leg is not fresh.
    for f in frames.iter().filter(|f| f.id != 55) {
        if let Some(s) = asm.push(f) {
            assert_eq!(s.fresh_mask, 0b000_111);
            assert!(s.foot_fresh);
            assert!(!s.is_complete());
        }
    }
    // A set of only frame 58 and 59: nothing fresh but the feet; values hold.
    assert_eq!(asm.push(&frames[8]), None);
    let s = asm.push(&frames[9]).unwrap();
    assert_eq!(s.fresh_mask, 0);
    assert!(s.foot_fresh);
    assert!((s.theta_rad[0] - 1f64.to_radians()).abs() < 1e-12, "held");
    assert_eq!(asm.counters.incomplete_sets, 2);
}

#[test]
fn assembler_counts_malformed_unknown_and_duplicate_frames() {
    let mut asm = TelemetryAssembler::new();
    asm.push(&frame(50, &[0; 4]));
    asm.push(&frame(83, &[0; 6]));
    asm.push(&frame(130, &[0; 4]));
    let a = encode_leg_values(LegQuantity::Angle, Leg::Right, [1.0, 2.0, 3.0]);
    asm.push(&a);
    asm.push(&a);
    assert_eq!(asm.counters.malformed, 1);
    assert_eq!(asm.counters.unknown_id, 2);
    assert_eq!(asm.counters.duplicates, 1);
    assert_eq!(asm.counters.sets, 0);
}

#[test]
fn implausible_values_are_dropped_and_their_leg_is_not_fresh() {
    let mut asm = TelemetryAssembler::new();
    for f in full_set([10.0; 6]) {
        asm.push(&f);
    }
    // Right angles beyond half a turn (a sensor or encoding fault); left
    // angles at the bound, which a joint could report.
    let b = PLAUSIBLE.angle_deg;
    let mut frames = full_set([20.0; 6]);
    frames[0] = encode_leg_values(LegQuantity::Angle, Leg::Right, [b + 0.1, 20.0, 20.0]);
    frames[1] = encode_leg_values(LegQuantity::Angle, Leg::Left, [b, -b, 20.0]);
    let s = frames
        .iter()
        .find_map(|f| asm.push(f))
        .expect("frame 59 closes the set");
    assert_eq!(asm.counters.implausible, 1, "{:?}", asm.counters);
    assert_eq!(asm.counters.malformed, 0);
    assert_eq!(s.fresh_mask, 0b111_000, "right leg not fresh");
    assert!((s.theta_rad[0] - 10f64.to_radians()).abs() < 1e-12, "held");
    assert!((s.theta_rad[3] - b.to_radians()).abs() < 1e-12);
    // Velocities and torques have their own bounds.
    let over = |q: LegQuantity, v: f64| encode_leg_values(q, Leg::Left, [0.0, v, 0.0]);
    asm.push(&over(LegQuantity::Velocity, PLAUSIBLE.velocity_deg_s + 1.0));
    asm.push(&over(LegQuantity::JointTorque, -PLAUSIBLE.torque_nm - 1.0));
    asm.push(&over(LegQuantity::MotorTorque, PLAUSIBLE.torque_nm - 1.0));
    assert_eq!(asm.counters.implausible, 3);
}

// ---- MemoryBus -----------------------------------------------------------

#[test]
fn memory_bus_is_fifo_both_ways_and_counts_a_full_queue() {
    let (mut pc, mut mc) = memory_bus_pair(3);
    for k in 0..3u8 {
        pc.send(&frame(83, &[k])).unwrap();
    }
    assert_eq!(pc.send(&frame(83, &[9])), Err(BusError::TxQueueFull));
    assert_eq!(pc.health().tx_dropped, 1);
    assert_eq!(mc.health().tx_dropped, 0, "each direction counts its own");
    assert_eq!(mc.rx_pending(), 3);
    assert_eq!(pc.recv(), None, "a sender does not hear itself");
    for k in 0..3u8 {
        assert_eq!(mc.recv().map(|f| f.data[0]), Some(k));
    }
    assert_eq!(mc.recv(), None);
    mc.send(&frame(59, &[7])).unwrap();
    assert_eq!(pc.recv().map(|f| (f.id, f.data[0])), Some((59, 7)));
}

#[test]
fn memory_bus_faults_refuse_sends_and_recover() {
    let (mut pc, mut mc) = memory_bus_pair(4);
    pc.send(&frame(85, &[3, 0])).unwrap();
    mc.set_state(BusState::Down);
    assert_eq!(pc.send(&frame(85, &[3, 0])), Err(BusError::Down));
    assert_eq!(mc.recv(), None);
    assert!(!pc.health().can_transmit());
    pc.set_state(BusState::BusOff);
    assert_eq!(pc.send(&frame(85, &[3, 0])), Err(BusError::BusOff));
    pc.set_state(BusState::ErrorPassive);
    assert!(!pc.health().is_ok() && pc.health().can_transmit());
    assert_eq!(mc.recv().map(|f| f.id), Some(85), "queued frame survives");
    let (mut a, _b) = memory_bus_pair(0);
    assert_eq!(a.send(&frame(1, &[])), Err(BusError::TxQueueFull));
}

#[test]
fn memory_bus_crosses_threads() {
    fn assert_send<T: Send>() {}
    assert_send::<MemoryBus>();
    let (mut tx, mut rx) = memory_bus_pair(8);
    let h = std::thread::spawn(move || {
        let mut sent = 0u16;
        while sent < 500 {
            if tx.send(&frame(sent % 0x7FF, &sent.to_le_bytes())).is_ok() {
                sent += 1;
            }
        }
    });
    let mut next = 0u16;
    while next < 500 {
        if let Some(f) = rx.recv() {
            assert_eq!(u16::from_le_bytes([f.data[0], f.data[1]]), next, "in order");
            next += 1;
        } else {
            std::thread::yield_now();
        }
    }
    h.join().unwrap();
}

// ---- Properties ----------------------------------------------------------

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (0u16..2048, 0u8..=8, any::<[u8; 8]>()).prop_map(|(id, dlc, data)| CanFrame { id, dlc, data })
}

fn any_control_type() -> impl Strategy<Value = ControlType> {
    prop::sample::select(
        ControlType::ALL
            .iter()
            .copied()
            .filter(|&t| t != ControlType::Task)
            .collect::<Vec<_>>(),
    )
}

proptest! {
    #[test]
    fn decoders_never_panic(f in any_frame(), wild_dlc in 0u8..=255, wild_id in any::<u16>()) {
        let _ = decode_command(&f);
        let _ = decode_telemetry(&f);
        let odd = CanFrame { id: wild_id, dlc: wild_dlc, ..f };
        let _ = decode_command(&odd);
        let _ = decode_telemetry(&odd);
        let mut asm = TelemetryAssembler::new();
        let _ = asm.push(&f);
        let _ = asm.push(&odd);
    }

    #[test]
    fn duty_round_trips_within_one_count(d in prop::array::uniform3(-150.0f64..150.0), right in any::<bool>()) {
        let leg = if right { Leg::Right } else { Leg::Left };
        match decode_command(&encode_duty(leg, d)) {
            Ok(Command::Duty { leg: l, duty_pct }) => {
                prop_assert_eq!(l, leg);
                for k in 0..3 {
                    let want = d[k].clamp(-100.0, 100.0);
                    prop_assert!((duty_pct[k] - want).abs() <= 0.5 / 36.0 + 1e-12);
                }
            }
            other => prop_assert!(false, "{other:?}"),
        }
    }

    #[test]
    fn leg_values_round_trip_within_a_twentieth(v in prop::array::uniform3(-3276.7f64..3276.7), q in 0usize..4, right in any::<bool>()) {
        let leg = if right { Leg::Right } else { Leg::Left };
        let quantity = LegQuantity::ALL[q];
        match decode_telemetry(&encode_leg_values(quantity, leg, v)) {
            Ok(Telemetry::LegValues { quantity: qq, leg: l, values }) => {
                prop_assert_eq!((qq, l), (quantity, leg));
                for k in 0..3 {
                    prop_assert!((values[k] - v[k]).abs() <= 0.05 + 1e-9);
                }
            }
            other => prop_assert!(false, "{other:?}"),
        }
    }

    #[test]
    fn control_types_round_trip(t in prop::array::uniform6(any_control_type())) {
        prop_assert_eq!(decode_command(&encode_control_type(t)), Ok(Command::ControlType(t)));
    }

    #[test]
    fn setpoints_round_trip_within_half_a_unit(v in prop::array::uniform6(-128.4f64..127.4)) {
        match decode_command(&encode_position_setpoint(v)) {
            Ok(Command::PositionSetpoint { theta_deg }) => {
                for j in 0..6 {
                    prop_assert!((f64::from(theta_deg[j]) - v[j]).abs() <= 0.5);
                }
            }
            other => prop_assert!(false, "{other:?}"),
        }
    }

    #[test]
    fn memory_bus_behaves_like_a_bounded_fifo(cap in 0usize..6, ops in prop::collection::vec(any::<Option<u8>>(), 0..64)) {
        let (mut a, mut b) = memory_bus_pair(cap);
        let mut model: VecDeque<u8> = VecDeque::new();
        let mut dropped = 0u64;
        for op in ops {
            match op {
                Some(x) => {
                    let r = a.send(&frame(1, &[x]));
                    if model.len() < cap {
                        prop_assert_eq!(r, Ok(()));
                        model.push_back(x);
                    } else {
                        prop_assert_eq!(r, Err(BusError::TxQueueFull));
                        dropped += 1;
                    }
                }
                None => prop_assert_eq!(b.recv().map(|f| f.data[0]), model.pop_front()),
            }
        }
        prop_assert_eq!(a.health().tx_dropped, dropped);
        prop_assert_eq!(b.rx_pending(), model.len());
    }
}

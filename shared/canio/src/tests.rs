use super::*;
use proptest::prelude::*;
use tandem_h3::{
    Command, ExoStatus, FootBattery, LegQuantity, decode_command, encode_foot_battery,
    encode_leg_values, encode_status,
};

const MS: u64 = 1_000_000;

fn params() -> CanIoParams {
    CanIoParams {
        friction: [FrictionParams {
            viscous_pct_per_rad_s: 4.0,
            coulomb_pct: 0.0,
            smoothing_rad_s: 0.05,
        }; N_JOINTS],
        envelope: wide_envelope(),
        rom: RomLimits::exo_h3(),
        rom_margin_rad: 5f64.to_radians(),
        command_watchdog_cycles: 3,
        telemetry_timeout_s: 0.020,
        pressure_full_scale: 200,
        ticks_per_cycle: tandem_contract::timing::TICKS_PER_CYCLE,
    }
}

/// An envelope that stays out of the way of these tests (no ramp, no rate
/// limit, the full torque): each of its rules is tested on its own below.
fn wide_envelope() -> EnvelopeParams {
    EnvelopeParams {
        max_duty_pct: 80.0,
        max_duty_rate_pct_per_s: [1e9; N_JOINTS],
        max_motor_torque_nm: [1e9; N_JOINTS],
        stall_nm_per_pct: 1.51,
        back_emf_pct_per_rad_s: 4.0,
        max_speed_rad_s: [100.0; N_JOINTS],
        torque_mismatch_nm: 1e9,
        torque_mismatch_s: 1.0,
        rom_taper_rad: 0.0,
        resume_ramp_s: 0.0,
    }
}

/// The frames of one telemetry set for angles (deg) and velocities (deg/s).
fn telemetry(theta_deg: [f64; 6], omega_deg_s: [f64; 6], exo_state: u8) -> Vec<CanFrame> {
    let r = |a: [f64; 6]| [a[0], a[1], a[2]];
    let l = |a: [f64; 6]| [a[3], a[4], a[5]];
    vec![
        encode_leg_values(LegQuantity::Angle, Leg::Right, r(theta_deg)),
        encode_leg_values(LegQuantity::Angle, Leg::Left, l(theta_deg)),
        encode_leg_values(LegQuantity::Velocity, Leg::Right, r(omega_deg_s)),
        encode_leg_values(LegQuantity::Velocity, Leg::Left, l(omega_deg_s)),
        encode_leg_values(LegQuantity::JointTorque, Leg::Right, [1.0, 2.0, 3.0]),
        encode_leg_values(LegQuantity::JointTorque, Leg::Left, [4.0, 5.0, 6.0]),
        encode_leg_values(LegQuantity::MotorTorque, Leg::Right, [0.0; 3]),
        encode_leg_values(LegQuantity::MotorTorque, Leg::Left, [0.0; 3]),
        encode_foot_battery(&FootBattery {
            heel_raw: [200, 0],
            toe_raw: [100, 50],
            battery_v: 24.0,
            trigger_in: 0,
        }),
        encode_status(&ExoStatus {
            exo_state,
            app_cmd: 0,
            trigger_counter: 0,
            run_min: 0,
            run_s: 0,
            run_cs: 0,
        }),
    ]
}

fn feed(c: &mut CanIo, frames: &[CanFrame], now: u64) {
    for f in frames {
        c.on_frame(f, now);
    }
}

/// The chain's command for `cycle` of a can-io whose first tick was at 0
/// (cycle `c` started at `c` × 10 ms).
fn command(cycle: u64, duty: f64) -> DriveCommand {
    DriveCommand::open_loop(Header::new(cycle, cycle * 10 * MS), [duty; 6])
}

/// A can-io the operator has armed (every can-io starts latched).
fn armed() -> CanIo {
    let mut c = CanIo::new(params());
    c.resume().expect("nothing blocks arming at start");
    c
}

fn commands(out: &TickOutput) -> Vec<Command> {
    out.frames()
        .iter()
        .map(|f| decode_command(f).unwrap())
        .collect()
}

fn duties(out: &TickOutput) -> Option<[f64; 6]> {
    let mut d = [f64::NAN; 6];
    let mut seen = 0;
    for c in commands(out) {
        if let Command::Duty { leg, duty_pct } = c {
            let o = leg as usize * 3;
            d[o..o + 3].copy_from_slice(&duty_pct);
            seen += 1;
        }
    }
    (seen == 2).then_some(d)
}

/// Runs the loop as the service does: telemetry every tick, the chain's
/// command of each cycle one tick after its state.
fn run(c: &mut CanIo, from_tick: u64, ticks: u64, omega_deg_s: f64, duty: f64) -> Vec<TickOutput> {
    let mut outs = Vec::new();
    for k in from_tick..from_tick + ticks {
        let now = k * MS;
        feed(c, &telemetry([10.0; 6], [omega_deg_s; 6], 0), now);
        let out = c.tick(now);
        if let Some(s) = out.state {
            c.on_command(&command(s.header.cycle, duty));
        }
        outs.push(out);
    }
    outs
}

#[test]
fn starts_by_asking_for_telemetry_and_holding_the_motors() {
    let mut c = armed();
    let out = c.tick(0);
    let cmds = commands(&out);
    assert!(matches!(
        cmds[0],
        Command::CommunicationMode {
            mode: CommMode::HighResolution,
            ..
        }
    ));
    assert!(matches!(cmds[1], Command::ControlType(t) if t == [ControlType::Stopped; 6]));
    assert_eq!(c.phase(), Phase::Starting);
    let s = out.state.expect("tick 0 starts cycle 0");
    assert_eq!((s.header.cycle, s.safe_state, s.valid), (0, 1, 0));
}

#[test]
fn publishes_a_state_every_tenth_tick_in_si_units() {
    let mut c = armed();
    let outs = run(&mut c, 0, 35, 0.0, 0.0);
    let cycles: Vec<(usize, u64)> = outs
        .iter()
        .enumerate()
        .filter_map(|(k, o)| o.state.map(|s| (k, s.header.cycle)))
        .collect();
    assert_eq!(cycles, vec![(0, 0), (10, 1), (20, 2), (30, 3)]);
    let s = outs[30].state.unwrap();
    assert!((s.theta_rad[4] - 10f64.to_radians()).abs() < 1e-12);
    assert_eq!(s.tau_joint_nm, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    assert_eq!(s.heel_pressure, [1.0, 0.0], "raw 200 of full scale 200");
    assert_eq!(s.toe_pressure, [0.5, 0.25]);
    assert_eq!(s.valid, 0x3f);
    assert_eq!(s.header.cycle_start_ns, 30 * MS);
}

#[test]
fn renders_the_command_plus_friction_every_tick_saturated() {
    let mut c = armed();
    // 57.3 °/s = 1 rad/s → 4 % friction compensation.
    let omega = 1f64.to_degrees();
    let outs = run(&mut c, 0, 30, omega, 10.0);
    assert_eq!(c.phase(), Phase::Active);
    let first_active = outs.iter().position(|o| duties(o).is_some()).unwrap();
    assert!(
        commands(&outs[first_active])
            .iter()
            .any(|c| matches!(c, Command::ControlType(t) if *t == [ControlType::OpenLoop; 6])),
        "open loop is commanded before the first duty"
    );
    for o in &outs[first_active..] {
        let d = duties(o).expect("duty frames on every active tick");
        for v in d {
            assert!((v - 14.0).abs() < 0.03, "10 % + 4 %: {v}");
        }
    }
    let outs = run(&mut c, 30, 20, omega, 500.0);
    for v in duties(outs.last().unwrap()).unwrap() {
        assert!((v - 80.0).abs() < 0.03, "saturated at max_duty_pct: {v}");
    }
}

#[test]
fn command_watchdog_reaches_the_safe_state_and_recovers() {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
    // The chain stops: telemetry continues, no command.
    let mut safe_tick = None;
    for k in 30..100 {
        feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), k * MS);
        let out = c.tick(k * MS);
        if c.phase() == Phase::Safe {
            assert!(duties(&out).is_none(), "no duty frames in the safe state");
            assert!(
                commands(&out).iter().any(
                    |c| matches!(c, Command::ControlType(t) if *t == [ControlType::Stopped; 6])
                )
            );
            safe_tick = Some(k);
            break;
        }
    }
    // Last command was for cycle 2; cycle 6 is the first with more than 3 missing.
    assert_eq!(safe_tick, Some(60));
    assert_eq!(c.last_safe_reason(), fault::COMMAND_TIMEOUT);
    // The chain returns.
    run(&mut c, 61, 30, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
    assert_eq!(c.faults(), 0);
}

#[test]
fn telemetry_silence_reaches_the_safe_state_and_the_link_is_reopened() {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    let mut mode_resends = 0;
    let mut safe_at = None;
    for k in 30..100 {
        let out = c.tick(k * MS);
        if let Some(s) = out.state {
            c.on_command(&command(s.header.cycle, 5.0));
        }
        if safe_at.is_none() && c.phase() == Phase::Safe {
            safe_at = Some(k);
        }
        mode_resends += commands(&out)
            .iter()
            .filter(|c| matches!(c, Command::CommunicationMode { .. }))
            .count();
    }
    // Last set at tick 29; silent for more than 20 ms at tick 50.
    assert_eq!(safe_at, Some(50));
    assert_eq!(c.last_safe_reason(), fault::TELEMETRY_TIMEOUT);
    assert!(
        mode_resends >= 2,
        "re-sends mode 3 every 20 ms: {mode_resends}"
    );
    run(&mut c, 100, 20, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn rom_excursion_latches_until_resume_and_resume_waits_for_the_rom() {
    let mut c = armed();
    run(&mut c, 0, 20, 0.0, 5.0);
    // Knee at 115° > 105° + 5° margin.
    feed(
        &mut c,
        &telemetry([0.0, 115.0, 0.0, 0.0, 0.0, 0.0], [0.0; 6], 0),
        20 * MS,
    );
    let out = c.tick(20 * MS);
    assert_eq!(c.phase(), Phase::Safe);
    assert!(duties(&out).is_none());
    assert_eq!(c.last_safe_reason(), fault::ROM_EXCEEDED);
    assert_eq!(c.resume(), Err(fault::ROM_EXCEEDED));
    run(&mut c, 21, 20, 0.0, 5.0);
    assert_eq!(
        c.phase(),
        Phase::Safe,
        "latched while the angle is back in range"
    );
    assert_eq!(c.resume(), Ok(()));
    run(&mut c, 41, 20, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn estop_acts_on_the_next_tick_and_needs_resume() {
    let mut c = armed();
    run(&mut c, 0, 25, 0.0, 5.0);
    c.estop();
    let outs = run(&mut c, 25, 1, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Safe);
    assert!(duties(&outs[0]).is_none());
    assert_eq!(c.last_safe_reason(), fault::ESTOP);
    run(&mut c, 26, 30, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Safe);
    c.resume().unwrap();
    run(&mut c, 56, 2, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn a_dead_service_latches_the_safe_state() {
    let mut c = armed();
    run(&mut c, 0, 25, 0.0, 5.0);
    c.safe_stop();
    run(&mut c, 25, 20, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Safe);
    assert_eq!(c.last_safe_reason(), fault::SERVICE_DIED);
    c.resume().unwrap();
    run(&mut c, 45, 2, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn device_joint_failure_is_a_fault() {
    let mut c = armed();
    run(&mut c, 0, 20, 0.0, 5.0);
    feed(&mut c, &telemetry([0.0; 6], [0.0; 6], 23), 20 * MS);
    c.tick(20 * MS);
    assert_eq!(c.phase(), Phase::Safe);
    assert_eq!(c.last_safe_reason(), fault::DEVICE_FAULT);
}

#[test]
fn bad_commands_are_refused_or_cleaned() {
    let mut c = armed();
    run(&mut c, 0, 20, 0.0, 5.0);
    let before = c.counters.rejected_commands;
    c.on_command(&command(0, 50.0)); // older than the held cycle 1
    let mut wrong = command(5, 1.0);
    wrong.control_type = ControlType::Torque.code();
    c.on_command(&wrong);
    assert_eq!(c.counters.rejected_commands, before + 2);
    feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), 20 * MS);
    c.tick(20 * MS);
    let mut nan = command(2, 1.0);
    nan.duty_pct[3] = f64::NAN;
    c.on_command(&nan);
    feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), 21 * MS);
    let d = duties(&c.tick(21 * MS)).unwrap();
    assert_eq!(d[3], 0.0);
    assert!((d[0] - 1.0).abs() < 0.03);
    assert!(c.counters.rejected_values >= 1);
}

#[test]
fn late_ticks_are_counted_not_replayed() {
    let mut c = armed();
    c.tick(0);
    c.tick(MS);
    let out = c.tick(7 * MS);
    assert_eq!(out.missed_ticks, 5);
    assert_eq!(c.counters.missed_ticks, 5);
    // Tick 10 still starts cycle 1: the cycle grid follows absolute time.
    assert!(c.tick(8 * MS).state.is_none());
    c.tick(9 * MS);
    assert_eq!(c.tick(10 * MS).state.unwrap().header.cycle, 1);
}

proptest! {
    #[test]
    fn any_frames_and_commands_never_panic_or_exceed_the_duty_limit(
        frames in proptest::collection::vec((0u16..2048, 0u8..=8, any::<[u8; 8]>()), 0..200),
        duty in proptest::num::f64::ANY,
    ) {
        let mut c = armed();
        for (k, (id, dlc, data)) in frames.into_iter().enumerate() {
            let now = k as u64 * MS;
            let f = CanFrame { id, dlc, data };
            c.on_frame(&f, now);
            let out = c.tick(now);
            if let Some(s) = out.state {
                c.on_command(&command(s.header.cycle, duty));
            }
            if let Some(d) = duties(&out) {
                for v in d {
                    prop_assert!(v.abs() <= 80.0 + 0.03);
                }
            }
        }
    }
}

// --- Wire faults -----------------------------------------------------------

use tandem_h3::{BusHealth, BusState, CanBus, MemoryBus, WireCounters, memory_bus_pair};

/// The service's tick over a real bus pair: the device end streams a
/// telemetry set every tick while `stream`; the host drains, reports the
/// bus, ticks and writes its frames, as can-io's loop does.
struct Wire {
    c: CanIo,
    host: MemoryBus,
    device: MemoryBus,
    tick: u64,
}

impl Wire {
    fn new(capacity: usize) -> Wire {
        let (host, device) = memory_bus_pair(capacity);
        Wire {
            c: armed(),
            host,
            device,
            tick: 0,
        }
    }

    /// One tick; returns the output and whether the device's frames were accepted.
    fn step(&mut self, stream: bool) -> TickOutput {
        let now = self.tick * MS;
        if stream {
            for f in telemetry([10.0; 6], [0.0; 6], 0) {
                let _ = self.device.send(&f);
            }
        }
        // The device end takes what the host sent (it would decode it).
        while self.device.recv().is_some() {}
        self.host.poll(now);
        while let Some((f, t)) = self.host.recv_timed() {
            self.c.on_frame(&f, t.unwrap_or(now));
        }
        self.c
            .on_bus(&self.host.health(), &self.host.wire_counters(), now);
        let out = self.c.tick(now);
        for f in out.frames() {
            let _ = self.host.send(f);
        }
        if let Some(s) = out.state {
            self.c.on_command(&command(s.header.cycle, 5.0));
        }
        self.tick += 1;
        out
    }

    fn run(&mut self, ticks: u64, stream: bool) {
        for _ in 0..ticks {
            self.step(stream);
        }
    }
}

fn health(state: BusState, tx_dropped: u64) -> BusHealth {
    BusHealth {
        state,
        tx_error_count: 0,
        rx_error_count: 0,
        tx_dropped,
        rx_overruns: 0,
    }
}

fn wire(error_frames: u64) -> WireCounters {
    WireCounters {
        error_frames,
        ..WireCounters::default()
    }
}

/// Ticks `c` with fresh telemetry and commands from `from` for `n` ticks,
/// reporting `h`/`w` each tick; returns the ticks at which it was safe.
fn run_with_bus(c: &mut CanIo, from: u64, n: u64, h: BusHealth, w: WireCounters) -> Vec<u64> {
    let mut safe = Vec::new();
    for k in from..from + n {
        let now = k * MS;
        feed(c, &telemetry([10.0; 6], [0.0; 6], 0), now);
        c.on_bus(&h, &w, now);
        let out = c.tick(now);
        if c.phase() == Phase::Safe {
            assert!(duties(&out).is_none(), "no duty in the safe state");
            safe.push(k);
        }
        if let Some(s) = out.state {
            c.on_command(&command(s.header.cycle, 5.0));
        }
    }
    safe
}

#[test]
fn a_bus_going_down_is_safe_in_the_same_tick_and_recovers_when_it_returns() {
    let mut w = Wire::new(64);
    w.run(30, true);
    assert_eq!(w.c.phase(), Phase::Active);
    w.host.set_state(BusState::Down);
    let out = w.step(true);
    assert_eq!(
        w.c.phase(),
        Phase::Safe,
        "safe within the tick the bus went down"
    );
    assert!(duties(&out).is_none());
    assert_eq!(w.c.last_safe_reason(), fault::BUS_ERROR);
    // Over a down bus no telemetry arrives: the telemetry watchdog fires too.
    w.run(30, true);
    assert_ne!(w.c.faults() & fault::TELEMETRY_TIMEOUT, 0);
    assert_ne!(w.c.faults() & fault::BUS_ERROR, 0);
    assert_eq!(w.c.bus.state, BusState::Down);
    // The bus returns: healthy for the hold time, telemetry fresh → active.
    w.host.set_state(BusState::Ok);
    w.run(100, true);
    assert_eq!(w.c.phase(), Phase::Active);
    assert_eq!(w.c.faults(), 0);
    assert_eq!(w.c.counters.bus_faults, 1);
}

#[test]
fn bus_off_and_error_passive_are_safe_error_warning_only_reported() {
    for bad in [BusState::BusOff, BusState::ErrorPassive] {
        let mut c = armed();
        run(&mut c, 0, 30, 0.0, 5.0);
        let safe = run_with_bus(&mut c, 30, 10, health(bad, 0), wire(0));
        assert_eq!(safe, (30..40).collect::<Vec<_>>(), "{bad:?}");
        assert_eq!(c.last_safe_reason(), fault::BUS_ERROR);
        // Healthy again from tick 40: held until 50 ms after the last bad
        // report (tick 39), then active.
        let safe = run_with_bus(&mut c, 40, 100, health(BusState::Ok, 0), wire(0));
        assert_eq!(safe, (40..89).collect::<Vec<_>>(), "{bad:?}");
        assert_eq!(c.phase(), Phase::Active);
    }
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    let safe = run_with_bus(&mut c, 30, 50, health(BusState::ErrorWarning, 0), wire(0));
    assert!(safe.is_empty(), "error-warning alone does not stop");
    assert_eq!(c.bus.state, BusState::ErrorWarning, "but it is reported");
}

#[test]
fn error_frames_hold_the_safe_state_for_the_hold_time_after_the_last_one() {
    let mut c = armed();
    c.set_bus_error_hold_s(0.030);
    run(&mut c, 0, 30, 0.0, 5.0);
    let ok = health(BusState::Ok, 0);
    assert!(run_with_bus(&mut c, 30, 5, ok, wire(0)).is_empty());
    // One error frame at tick 35, another at 40.
    assert_eq!(run_with_bus(&mut c, 35, 1, ok, wire(1)), vec![35]);
    assert_eq!(run_with_bus(&mut c, 36, 4, ok, wire(1)).len(), 4);
    assert_eq!(run_with_bus(&mut c, 40, 1, ok, wire(2)), vec![40]);
    let safe = run_with_bus(&mut c, 41, 60, ok, wire(2));
    // The fault holds until 30 ms after tick 40; the phase follows it.
    assert_eq!(safe, (41..70).collect::<Vec<_>>());
    assert_eq!(c.faults(), 0);
    assert_eq!(c.counters.bus_faults, 1, "one fault, held, not two");
    assert_eq!(c.last_safe_reason(), fault::BUS_ERROR);
}

#[test]
fn a_full_transmit_queue_is_safe_on_the_next_tick_and_counted() {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    assert!(run_with_bus(&mut c, 30, 1, health(BusState::Ok, 0), wire(0)).is_empty());
    // The frames of tick 30 were refused; the next on_bus sees it.
    assert_eq!(
        run_with_bus(&mut c, 31, 1, health(BusState::Ok, 3), wire(0)),
        vec![31]
    );
    assert_eq!(c.last_safe_reason(), fault::BUS_ERROR);
    // No more refusals: held until 50 ms after tick 31.
    let safe = run_with_bus(&mut c, 32, 100, health(BusState::Ok, 3), wire(0));
    assert_eq!(safe, (32..81).collect::<Vec<_>>());
    assert_eq!(c.phase(), Phase::Active);

    // A bus that refuses everything (capacity 0): faults, never panics.
    let mut w = Wire::new(0);
    w.run(60, false);
    assert_ne!(w.c.faults() & fault::BUS_ERROR, 0);
    assert!(w.host.health().tx_dropped > 0);
    assert!(w.c.bus.tx_dropped > 0);
}

#[test]
fn telemetry_silence_on_a_healthy_bus_is_the_telemetry_timeout() {
    let mut w = Wire::new(64);
    w.run(30, true);
    assert_eq!(w.c.phase(), Phase::Active);
    w.run(30, false);
    assert_eq!(w.c.phase(), Phase::Safe);
    assert_eq!(w.c.last_safe_reason(), fault::TELEMETRY_TIMEOUT);
    assert_eq!(w.c.faults() & fault::BUS_ERROR, 0);
    w.run(30, true);
    assert_eq!(w.c.phase(), Phase::Active);
}

#[test]
fn malformed_frames_are_counted_and_ignored() {
    let mut w = Wire::new(20_000);
    w.run(30, true);
    let before = w.c.telemetry_counters();
    // Wrong DLC on a telemetry ID, an unknown ID, an out-of-range DLC, a
    // bad identifier beyond 11 bits.
    for f in [
        CanFrame {
            id: 50,
            dlc: 3,
            data: [0; 8],
        },
        CanFrame {
            id: 59,
            dlc: 0,
            data: [0; 8],
        },
        CanFrame {
            id: 0x123,
            dlc: 8,
            data: [0xff; 8],
        },
        CanFrame {
            id: 52,
            dlc: 200,
            data: [0xff; 8],
        },
        CanFrame {
            id: 0xFFFF,
            dlc: 6,
            data: [0; 8],
        },
    ] {
        w.device.send(&f).unwrap();
    }
    w.step(true);
    let after = w.c.telemetry_counters();
    assert_eq!(after.malformed - before.malformed, 3, "{after:?}");
    assert_eq!(after.unknown_id - before.unknown_id, 2, "{after:?}");
    assert_eq!(w.c.phase(), Phase::Active, "ignored: the loop goes on");
}

#[test]
fn a_flood_of_ten_thousand_frames_is_survived() {
    let mut w = Wire::new(20_000);
    w.run(30, true);
    for k in 0..10_000u32 {
        let f = CanFrame {
            id: (k % 2048) as u16,
            dlc: (k % 12) as u8,
            data: k.to_le_bytes().repeat(2).try_into().unwrap(),
        };
        w.device.send(&f).unwrap();
    }
    w.run(30, true);
    let t = w.c.telemetry_counters();
    assert!(t.malformed + t.unknown_id > 9_000, "{t:?}");
    assert_eq!(w.host.rx_pending(), 0);
    // The flood's frames 50..59 may scramble a set; the sets after it are clean.
    w.run(30, true);
    assert_eq!(w.c.faults() & !fault::ROM_EXCEEDED, 0);
}

#[test]
fn impossible_values_are_counted_and_ignored_and_their_silence_is_safe() {
    let mut w = Wire::new(64);
    w.run(30, true);
    assert_eq!(w.c.phase(), Phase::Active);
    // Angles of ±3276.7° and velocities at the field's limit: no leg can
    // do that, so the frames are dropped, not taken for a ROM excursion.
    let impossible = |w: &mut Wire| {
        for f in telemetry([3276.7; 6], [-3276.8; 6], 255) {
            w.device.send(&f).unwrap();
        }
        w.step(false)
    };
    let out = impossible(&mut w);
    assert_eq!(w.c.phase(), Phase::Active, "one bad set is held over");
    assert!(duties(&out).is_some());
    let t = w.c.telemetry_counters();
    assert_eq!(t.implausible, 4, "{t:?}");
    // Only such sets for longer than the telemetry timeout: no fresh
    // joint data, so the telemetry watchdog stops the motors.
    for _ in 0..25 {
        impossible(&mut w);
    }
    assert_eq!(w.c.phase(), Phase::Safe);
    assert_eq!(w.c.last_safe_reason(), fault::TELEMETRY_TIMEOUT);
    assert_eq!(w.c.faults() & fault::ROM_EXCEEDED, 0, "nothing latched");
    // Good telemetry again: recovers by itself.
    w.run(20, true);
    assert_eq!(w.c.phase(), Phase::Active);
}

#[test]
fn motors_disabled_never_drives_and_sends_disabled_every_cycle() {
    let mut c = armed();
    c.set_motors_disabled(true);
    let outs = run(&mut c, 0, 60, 20.0, 30.0);
    assert_eq!(c.phase(), Phase::Active, "the chain runs as usual");
    let mut disabled = 0;
    for o in &outs {
        assert!(duties(o).is_none());
        for cmd in commands(o) {
            match cmd {
                Command::Duty { .. } => panic!("duty sent with motors disabled"),
                Command::ControlType(t) => {
                    assert_eq!(t, [ControlType::Disabled; 6]);
                    disabled += 1;
                }
                _ => {}
            }
        }
    }
    assert_eq!(disabled, 6, "once per cycle");
    assert_eq!(
        outs[50].state.unwrap().control_type,
        ControlType::Disabled.code()
    );
    c.estop();
    let out = c.tick(60 * MS);
    assert!(
        commands(&out)
            .iter()
            .all(|c| !matches!(c, Command::ControlType(t) if *t != [ControlType::Disabled; 6]))
    );
}

// --- The last layer: latches, own cycles, the envelope ----------------------

/// The test envelope with one rule changed.
fn with_envelope(f: impl FnOnce(&mut EnvelopeParams)) -> CanIo {
    let mut p = params();
    f(&mut p.envelope);
    let mut c = CanIo::new(p);
    c.resume().unwrap();
    c
}

#[test]
fn every_start_is_latched_until_resume() {
    let mut c = CanIo::new(params());
    assert_eq!(c.faults(), fault::NOT_ARMED);
    let outs = run(&mut c, 0, 50, 0.0, 20.0);
    assert_eq!(c.phase(), Phase::Safe, "commands do not arm it");
    assert!(
        outs.iter().all(|o| duties(o).is_none()),
        "no duty before resume"
    );
    assert_eq!(c.last_safe_reason(), fault::NOT_ARMED);
    c.resume().unwrap();
    run(&mut c, 50, 30, 0.0, 20.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn resume_is_refused_while_a_transient_fault_is_active_and_not_kept_for_later() {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    c.estop();
    // Telemetry stops: the timeout is active when the operator resumes.
    for k in 30..60 {
        c.tick(k * MS);
    }
    assert_ne!(c.faults() & fault::TELEMETRY_TIMEOUT, 0);
    assert_eq!(
        c.resume(),
        Err(fault::TELEMETRY_TIMEOUT),
        "the blocking fault is named"
    );
    // Telemetry returns: the e-stop is still latched, nothing starts by itself.
    let outs = run(&mut c, 60, 100, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Safe);
    assert!(outs.iter().all(|o| duties(o).is_none()));
    assert_eq!(c.faults(), fault::ESTOP);
    c.resume().unwrap();
}

#[test]
fn commands_are_honoured_only_for_can_ios_own_recent_cycles() {
    let mut c = armed();
    run(&mut c, 0, 20, 0.0, 5.0); // cycles 0 and 1 started, cycle 1's command held
    let before = c.counters;
    // The future, a forged start time of the current cycle, and too old.
    let future = DriveCommand::open_loop(Header::new(u64::MAX, 10 * MS), [50.0; 6]);
    let forged = DriveCommand::open_loop(Header::new(1, 10 * MS + 1), [50.0; 6]);
    c.on_command(&future);
    c.on_command(&forged);
    assert_eq!(c.counters.foreign_cycles, before.foreign_cycles + 2);
    assert_eq!(c.counters.rejected_commands, before.rejected_commands + 2);
    let d = duties(&c.tick(20 * MS)).unwrap();
    assert!(
        (d[0] - 5.0).abs() < 0.03,
        "the held command still renders: {d:?}"
    );
    for k in 21..60 {
        feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), k * MS);
        c.tick(k * MS);
    }
    // Cycle 1 is now further back than the watchdog's 3 cycles (cycle 5 is current).
    c.on_command(&command(1, 50.0));
    assert_eq!(c.counters.foreign_cycles, before.foreign_cycles + 3);
}

#[test]
fn the_held_command_is_dropped_on_entering_the_safe_state() {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 30.0);
    c.estop();
    feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), 30 * MS);
    c.tick(30 * MS);
    c.resume().unwrap();
    // No fresh command after the resume: nothing is rendered.
    for k in 31..40 {
        feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), k * MS);
        assert!(duties(&c.tick(k * MS)).is_none(), "tick {k}");
    }
    assert_eq!(c.phase(), Phase::Starting);
}

#[test]
fn a_device_joint_failure_latches_until_resume() {
    let mut c = armed();
    run(&mut c, 0, 20, 0.0, 5.0);
    feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 24), 20 * MS);
    c.tick(20 * MS);
    assert_eq!(c.phase(), Phase::Safe);
    assert_eq!(
        c.resume(),
        Err(fault::DEVICE_FAULT),
        "refused while the device reports it"
    );
    // The state byte clears: still latched.
    run(&mut c, 21, 50, 0.0, 5.0);
    assert_eq!(c.faults(), fault::DEVICE_FAULT);
    c.resume().unwrap();
    run(&mut c, 71, 30, 0.0, 5.0);
    assert_eq!(c.phase(), Phase::Active);
}

#[test]
fn overspeed_and_an_implausible_gauge_trip_and_latch() {
    let mut c = with_envelope(|e| e.max_speed_rad_s = [2.0; N_JOINTS]);
    run(&mut c, 0, 20, 0.0, 5.0);
    run(&mut c, 20, 2, 3f64.to_degrees(), 5.0);
    assert_ne!(c.faults() & fault::OVERSPEED, 0);
    run(&mut c, 22, 20, 0.0, 5.0);
    assert_eq!(
        c.phase(),
        Phase::Safe,
        "latched after the speed is normal again"
    );

    // The test telemetry's gauge reads 1..6 Nm against a motor torque of 0.
    let mut c = with_envelope(|e| {
        e.torque_mismatch_nm = 4.5;
        e.torque_mismatch_s = 0.010;
    });
    run(&mut c, 0, 5, 0.0, 5.0);
    assert_eq!(c.faults(), 0, "shorter than the persistence");
    run(&mut c, 5, 20, 0.0, 5.0);
    assert_eq!(
        c.faults(),
        fault::TORQUE_IMPLAUSIBLE,
        "joints 5 and 6 disagree for 10 ms"
    );
}

#[test]
fn output_ramps_in_after_resume() {
    let mut c = with_envelope(|e| e.resume_ramp_s = 0.1);
    let outs = run(&mut c, 0, 200, 0.0, 40.0);
    let d: Vec<f64> = outs.iter().filter_map(duties).map(|d| d[0]).collect();
    assert!(d[0] < 1.0, "starts near 0: {}", d[0]);
    assert!(
        d.windows(2).all(|w| w[1] >= w[0] - 1e-9),
        "rises monotonically"
    );
    assert!(
        (d.last().unwrap() - 40.0).abs() < 0.03,
        "reaches the command"
    );
    let ramp_ticks = d.iter().position(|&v| v > 39.9).unwrap();
    assert!(
        (95..=105).contains(&ramp_ticks),
        "over about 100 ticks: {ramp_ticks}"
    );
}

#[test]
fn the_motor_torque_bound_follows_the_back_emf() {
    let rom = RomLimits::exo_h3();
    let mut p = wide_envelope();
    p.max_motor_torque_nm = [15.1; N_JOINTS]; // 10 % at stall
    p.back_emf_pct_per_rad_s = 32.0;
    let mut e = Envelope::new(p);
    let th = [0.2; N_JOINTS];
    let (d, l) = e.limit(&[50.0; N_JOINTS], &[0.0; N_JOINTS], &th, &rom, 0.001);
    assert!(
        d.iter().all(|&v| (v - 10.0).abs() < 1e-9),
        "at stall: {d:?}"
    );
    assert_eq!(l.joints, 0x3f);
    // Moving at 1 rad/s the same torque needs 32 % more duty.
    let (d, _) = e.limit(&[50.0; N_JOINTS], &[1.0; N_JOINTS], &th, &rom, 0.001);
    assert!(d.iter().all(|&v| (v - 42.0).abs() < 1e-9), "moving: {d:?}");
    // Against the motion the bound holds the other way.
    let (d, _) = e.limit(&[-50.0; N_JOINTS], &[1.0; N_JOINTS], &th, &rom, 0.001);
    assert!(d.iter().all(|&v| (v - 22.0).abs() < 1e-9), "braking: {d:?}");
}

#[test]
fn torque_beyond_a_rom_edge_tapers_to_zero() {
    let rom = RomLimits::exo_h3();
    let mut p = wide_envelope();
    p.rom_taper_rad = 0.1;
    p.back_emf_pct_per_rad_s = 0.0;
    let mut e = Envelope::new(p);
    let zero = [0.0; N_JOINTS];
    let at = |past: f64| {
        let mut th = [0.0; N_JOINTS];
        th[1] = rom.max_rad[1] + past;
        th
    };
    let mut push = [0.0; N_JOINTS];
    push[1] = 20.0;
    let (d, _) = e.limit(&push, &zero, &at(-0.01), &rom, 0.001);
    assert!((d[1] - 20.0).abs() < 1e-9, "inside: full authority");
    let (d, _) = e.limit(&push, &zero, &at(0.05), &rom, 0.001);
    assert!(
        (d[1] - 10.0).abs() < 1e-9,
        "half way through the taper: {}",
        d[1]
    );
    let (d, _) = e.limit(&push, &zero, &at(0.2), &rom, 0.001);
    assert_eq!(d[1], 0.0, "beyond the taper: nothing pushes further out");
    push[1] = -20.0;
    let (d, _) = e.limit(&push, &zero, &at(0.2), &rom, 0.001);
    assert!(
        (d[1] + 20.0).abs() < 1e-9,
        "pulling back in is never tapered"
    );
}

proptest! {
    /// Whatever the chain (or anyone on the topic) sends — any duty, any
    /// cycle, non-finite values — and whatever the telemetry says, the duty
    /// that reaches the bus keeps the envelope: within the cap, the motor
    /// torque bound and the rate limit of its torque part, tick to tick.
    #[test]
    fn the_envelope_holds_for_any_command_sequence(
        steps in proptest::collection::vec(
            (proptest::num::f64::ANY, -200.0f64..200.0, 0u64..3, -3.0f64..3.0, -60.0f64..60.0),
            1..400,
        ),
    ) {
        let mut p = params();
        p.envelope = EnvelopeParams {
            max_duty_pct: 80.0,
            max_duty_rate_pct_per_s: [5000.0; N_JOINTS],
            max_motor_torque_nm: [60.0; N_JOINTS],
            stall_nm_per_pct: 1.51,
            back_emf_pct_per_rad_s: 4.0,
            max_speed_rad_s: [100.0; N_JOINTS],
            torque_mismatch_nm: 1e9,
            torque_mismatch_s: 1.0,
            rom_taper_rad: 0.05,
            resume_ramp_s: 0.02,
        };
        let e = p.envelope;
        let mut c = CanIo::new(p);
        c.resume().unwrap();
        let mut last: Option<([f64; 6], f64)> = None;
        for (k, (wild, duty, which, omega_rad_s, theta_deg)) in steps.into_iter().enumerate() {
            let now = k as u64 * MS;
            feed(&mut c, &telemetry([theta_deg; 6], [omega_rad_s.to_degrees(); 6], 0), now);
            let out = c.tick(now);
            if let Some(s) = out.state {
                let mut cmd = command(s.header.cycle, duty);
                match which {
                    0 => cmd.duty_pct[k % 6] = wild,
                    1 => cmd.header.cycle = cmd.header.cycle.wrapping_add(wild.to_bits() % 5),
                    _ => {}
                }
                c.on_command(&cmd);
            }
            let d = duties(&out);
            if let Some(d) = d {
                let omega = omega_rad_s;
                for i in 0..6 {
                    // The wire's resolution: duty 1/36 %, speed 0.1 °/s.
                    let eps = 0.05 + e.back_emf_pct_per_rad_s * 0.1f64.to_radians();
                    prop_assert!(d[i].abs() <= e.max_duty_pct + eps, "cap: {}", d[i]);
                    let torque_part = d[i] - e.back_emf_pct_per_rad_s * omega;
                    prop_assert!(
                        torque_part.abs() * e.stall_nm_per_pct <= e.max_motor_torque_nm[i] + eps * e.stall_nm_per_pct,
                        "torque bound: {torque_part}"
                    );
                    // The rate limit is on the torque part at each tick's own
                    // speed; a tick at the cap is not the limiter's output.
                    let capped = |v: f64| v.abs() >= e.max_duty_pct - eps;
                    if let Some((l, omega_prev)) = last
                        && !capped(d[i])
                        && !capped(l[i])
                    {
                        let prev_part = l[i] - e.back_emf_pct_per_rad_s * omega_prev;
                        let step = e.max_duty_rate_pct_per_s[i] * 1e-3;
                        prop_assert!(
                            (torque_part - prev_part).abs() <= step + 2.0 * eps,
                            "rate: {prev_part} → {torque_part}"
                        );
                    }
                }
            }
            last = d.map(|d| (d, omega_rad_s));
        }
        prop_assert!(c.counters.max_duty_step_pct.is_finite());
    }
}

// --- Between ticks: the command applied when it arrives --------------------

/// Active on 5 % up to tick 29, then tick 30 starts cycle 3, whose command
/// has not arrived yet.
fn at_cycle_3() -> CanIo {
    let mut c = armed();
    run(&mut c, 0, 30, 0.0, 5.0);
    feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), 30 * MS);
    assert_eq!(c.tick(30 * MS).state.map(|s| s.header.cycle), Some(3));
    c
}

#[test]
fn a_command_between_ticks_goes_out_at_once_and_only_once() {
    let mut c = at_cycle_3();
    // Cycle 3's command arrives 0.3 ms after its tick.
    let at = 30 * MS + 300_000;
    c.on_command(&command(3, 12.0));
    let out = c.apply(at);
    let d = duties(&out).expect("the duty goes out when the command arrives");
    assert!(d.iter().all(|v| (v - 12.0).abs() < 1e-9), "{d:?}");
    assert!(out.state.is_none(), "a cycle is the ticks' alone");
    let ticks = c.counters.ticks;
    // Nothing new: nothing to send.
    assert_eq!(c.apply(at + 100_000).frames().len(), 0);
    // The next tick re-sends it (the device's watchdog stays fed).
    let out = c.tick(31 * MS);
    assert!(duties(&out).is_some_and(|d| d.iter().all(|v| (v - 12.0).abs() < 1e-9)));
    assert_eq!(c.counters.ticks, ticks + 1);
}

#[test]
fn a_refused_command_between_ticks_sends_nothing() {
    let mut c = at_cycle_3();
    let held = c.counters.commands;
    // A cycle can-io has not started, and the one held again.
    c.on_command(&command(7, 40.0));
    c.on_command(&command(2, 40.0));
    assert_eq!(c.counters.commands, held);
    assert_eq!(c.apply(30 * MS + 500_000).frames().len(), 0);
    // Before the first tick there is no schedule to honour anything by.
    let mut fresh = armed();
    fresh.on_command(&command(0, 40.0));
    assert_eq!(fresh.apply(MS).frames().len(), 0);
}

#[test]
fn an_estop_between_ticks_stops_the_motors_at_once() {
    let mut c = armed();
    run(&mut c, 0, 25, 0.0, 5.0);
    c.estop();
    let out = c.apply(24 * MS + 200_000);
    assert_eq!(c.phase(), Phase::Safe);
    assert!(duties(&out).is_none());
    assert!(
        commands(&out)
            .iter()
            .any(|c| matches!(c, Command::ControlType(t) if *t == [ControlType::Stopped; 6])),
        "the stop frame goes out at once: {:?}",
        commands(&out)
    );
    // Already safe: nothing more until the tick's re-send.
    assert_eq!(c.apply(24 * MS + 300_000).frames().len(), 0);
    assert!(duties(&c.tick(25 * MS)).is_none());
}

#[test]
fn with_motors_disabled_a_command_between_ticks_drives_nothing() {
    let mut c = at_cycle_3();
    c.set_motors_disabled(true);
    c.on_command(&command(3, 30.0));
    assert!(duties(&c.apply(30 * MS + 300_000)).is_none());
}

proptest! {
    /// Commands taken at any time between the ticks never let the duty
    /// change faster than the envelope's rate over real time.
    #[test]
    fn the_rate_limit_holds_across_ticks_and_applies(
        arrivals in proptest::collection::vec((0u64..1_000_000, -80.0f64..80.0), 1..40),
    ) {
        let rate = 20_000.0; // %/s: 20 % per tick
        let mut c = with_envelope(|e| e.max_duty_rate_pct_per_s = [rate; N_JOINTS]);
        run(&mut c, 0, 20, 0.0, 0.0);
        let mut last: Option<(u64, f64)> = None;
        let mut check = |t: u64, out: &TickOutput| {
            if let Some(d) = duties(out) {
                if let Some((t0, d0)) = last {
                    // Plus the duty frame's resolution (one count, 1/36 %).
                    let allowed = rate * (t - t0) as f64 / 1e9 + 0.03;
                    prop_assert!((d[0] - d0).abs() <= allowed, "{d0} → {} in {} ns", d[0], t - t0);
                }
                last = Some((t, d[0]));
            }
            Ok(())
        };
        for (k, (offset, duty)) in arrivals.iter().enumerate() {
            let tick = 20 + k as u64;
            let now = tick * MS;
            feed(&mut c, &telemetry([10.0; 6], [0.0; 6], 0), now);
            let out = c.tick(now);
            check(now, &out)?;
            let cycle = c.counters.cycles - 1;
            c.on_command(&command(cycle, *duty));
            let at = now + offset;
            let out = c.apply(at);
            check(at, &out)?;
        }
    }
}

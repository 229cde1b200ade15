//! can-io's step function: the 1 kHz clock master's whole behaviour, pure.
//!
//! Each tick it takes the telemetry frames that arrived, and every 10th tick
//! starts a 100 Hz cycle by publishing the cycle's [`JointState`]. Every
//! tick it encodes the latest [`DriveCommand`] to the duty frames 83/84,
//! adding friction compensation from the freshest joint velocity (the
//! paper: controller-independent, a direct input to the motor driver). It
//! is the last line of safety (docs/architecture.md, "Safety layers", layer 3),
//! and trusts nothing it is sent: the device's envelope ([`envelope`]: rate,
//! motor torque, ROM taper, duty cap; overspeed and torque-plausibility
//! trips), a hard ROM stop, commands honoured only for the cycle they belong
//! to, a command watchdog and a telemetry watchdog, each putting the motors
//! into the safe state within one tick and saying why.
//!
//! Safe state: control type 5 ("stopped": the MC holds the current angle),
//! never a limp leg under a patient's weight, and no duty frames; the held
//! command is dropped on entering it. Transient faults (command or
//! telemetry timeout, a bus fault) clear by themselves when fresh data
//! returns or the bus is healthy again; latched faults (not armed, e-stop,
//! ROM exceeded, a dead or hung service, a device joint failure, overspeed,
//! implausible torque) need an operator `resume`, which is refused while any
//! fault is still active. can-io starts latched (`NOT_ARMED`) on every
//! start, so a restart never clears a latch. After `resume` the output
//! ramps in over `resume_ramp_s`.
//!
//! Bus faults ([`CanIo::on_bus`], each tick before [`CanIo::tick`]): a bus
//! down, bus-off or error-passive, error frames within the hold time, or
//! frames refused as transmit-queue-full since the last tick put the motors
//! into the safe state in that same tick (`fault::BUS_ERROR`); it clears once
//! the bus has been healthy for the hold time. Error-warning alone is
//! reported in the status, not a reason to stop.
//!
//! Motors disabled ([`CanIo::set_motors_disabled`], `tandem audit --real`
//! on a lab's buses with nobody in the exoskeleton): control type 0
//! (disabled) every cycle instead of open loop or stopped, never a duty
//! frame; everything else runs as usual.
use tandem_contract::codes::{ControlType, fault};
use tandem_contract::sample::{DriveCommand, Header, JointState};
use tandem_contract::{Leg, N_JOINTS};
use tandem_control::safety::RomLimits;
use tandem_control::wecc::{FrictionParams, friction_duty};
use tandem_h3::{
    BusHealth, BusState, CanFrame, CommMode, TelemetryAssembler, TelemetrySet, TriggerOut,
    WireCounters, encode_communication_mode, encode_control_type, encode_duty,
};

pub mod envelope;
pub use envelope::{Envelope, EnvelopeParams};

/// Cycles whose scheduled start can-io remembers, to check a command's
/// `(cycle, cycle_start_ns)` against its own schedule.
pub const CYCLE_MEMORY: usize = 64;

/// Frames can-io may send in one tick (mode, control type, two duty frames).
pub const MAX_TX_PER_TICK: usize = 4;

/// Configuration of the can-io step (from the config's [safety], [wecc.friction], [can]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanIoParams {
    /// Friction compensation per joint, duty % against joint speed.
    pub friction: [FrictionParams; N_JOINTS],
    /// The device's envelope, applied after friction is added.
    pub envelope: EnvelopeParams,
    /// The rendered ROM (device ∩ patient), rad.
    pub rom: RomLimits,
    /// Hard stop when a measured angle leaves `rom` by more than this, rad.
    pub rom_margin_rad: f64,
    /// Safe state after this many 100 Hz cycles without a fresh command;
    /// a command for a cycle further back than this is refused.
    pub command_watchdog_cycles: u32,
    /// Safe state when no complete telemetry set arrived for this long, s.
    pub telemetry_timeout_s: f64,
    /// Raw pressure byte that reads as full contact.
    pub pressure_full_scale: u8,
    /// 1 kHz ticks per 100 Hz cycle.
    pub ticks_per_cycle: u32,
}

/// can-io's lifecycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for telemetry and the first command; motors held.
    Starting,
    /// Rendering the chain's commands in open loop.
    Active,
    /// Motors held; `faults` says why.
    Safe,
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Frames to write to the bus(es), in order.
    pub frames: [CanFrame; MAX_TX_PER_TICK],
    pub n_frames: usize,
    /// The cycle's state, when this tick starts a 100 Hz cycle.
    pub state: Option<JointState>,
    /// A tick later than scheduled by a whole tick or more was skipped
    /// (never burst-replayed); this many ticks were missed before this one.
    pub missed_ticks: u64,
}

impl TickOutput {
    pub fn frames(&self) -> &[CanFrame] {
        &self.frames[..self.n_frames]
    }
}

/// Counters, for status and the audit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CanIoCounters {
    pub ticks: u64,
    pub cycles: u64,
    pub missed_ticks: u64,
    pub commands: u64,
    /// Commands refused: not newer than the one held, wrong control type,
    /// or not for one of can-io's own recent cycles (see `foreign_cycles`).
    pub rejected_commands: u64,
    /// Of those, commands whose `(cycle, cycle_start_ns)` is not one of the
    /// last `command_watchdog_cycles` cycles can-io started (future, too
    /// old, or another schedule's).
    pub foreign_cycles: u64,
    /// Ticks in which the envelope's torque bound, ROM taper or rate limit
    /// changed a joint's duty (the duty cap alone is not counted).
    pub envelope_limited_ticks: u64,
    /// Largest duty change between two ticks sent to the device, %.
    pub max_duty_step_pct: f64,
    /// Non-finite duty values replaced by 0.
    pub rejected_values: u64,
    pub safe_entries: u64,
    pub telemetry_sets: u64,
    /// Times the bus fault (`fault::BUS_ERROR`) was raised.
    pub bus_faults: u64,
}

/// How long a bus must stay healthy before its fault clears, unless the
/// config's `[can] bus_error_hold_ms` says otherwise, s.
pub const DEFAULT_BUS_ERROR_HOLD_S: f64 = 0.050;

/// The can-io state machine. Allocation-free after construction.
pub struct CanIo {
    p: CanIoParams,
    assembler: TelemetryAssembler,
    telemetry: Option<TelemetrySet>,
    /// Receive time of the last set fresh in every joint, ns; none yet.
    telemetry_ns: Option<u64>,
    command: Option<DriveCommand>,
    /// `(cycle, scheduled start ns)` of the last cycles started, by
    /// `cycle % CYCLE_MEMORY`.
    cycle_starts: [(u64, u64); CYCLE_MEMORY],
    envelope: Envelope,
    /// Receive time of the last set the trips were checked on, ns.
    trips_checked_ns: Option<u64>,
    phase: Phase,
    /// Faults that clear by themselves.
    transient: u32,
    /// Faults that need `resume`.
    latched: u32,
    last_safe_reason: u32,
    /// Control type last commanded to the MC.
    control_sent: Option<ControlType>,
    mode_sent_ns: Option<u64>,
    tick: u64,
    next_cycle: u64,
    start_ns: Option<u64>,
    /// Bus fault hold, ns.
    bus_hold_ns: u64,
    /// Last time the bus was seen faulty, CLOCK_MONOTONIC ns.
    bus_bad_ns: Option<u64>,
    /// Counters of the previous [`CanIo::on_bus`], to see what is new.
    seen_tx_dropped: u64,
    seen_error_frames: u64,
    /// The latest bus health and wire counters, for the status.
    pub bus: BusHealth,
    pub wire: WireCounters,
    motors_disabled: bool,
    /// A command was accepted since the duty last went out.
    fresh_command: bool,
    /// When the duty last went out (tick or [`CanIo::apply`]), ns.
    duty_sent_ns: Option<u64>,
    pub counters: CanIoCounters,
}

const NS_PER_S: f64 = 1e9;

impl CanIo {
    pub fn new(p: CanIoParams) -> CanIo {
        CanIo {
            p,
            assembler: TelemetryAssembler::new(),
            telemetry: None,
            telemetry_ns: None,
            command: None,
            cycle_starts: [(u64::MAX, 0); CYCLE_MEMORY],
            envelope: Envelope::new(p.envelope),
            trips_checked_ns: None,
            phase: Phase::Starting,
            transient: 0,
            // Every start is latched: only an operator's resume arms it.
            latched: fault::NOT_ARMED,
            last_safe_reason: 0,
            control_sent: None,
            mode_sent_ns: None,
            tick: 0,
            next_cycle: 0,
            start_ns: None,
            bus_hold_ns: (DEFAULT_BUS_ERROR_HOLD_S * NS_PER_S) as u64,
            bus_bad_ns: None,
            seen_tx_dropped: 0,
            seen_error_frames: 0,
            bus: BusHealth {
                state: BusState::Ok,
                tx_error_count: 0,
                rx_error_count: 0,
                tx_dropped: 0,
                rx_overruns: 0,
            },
            wire: WireCounters::default(),
            motors_disabled: false,
            fresh_command: false,
            duty_sent_ns: None,
            counters: CanIoCounters::default(),
        }
    }

    /// How long the bus must be healthy before its fault clears, s
    /// (negative or non-finite: 0, the fault clears with the bus).
    pub fn set_bus_error_hold_s(&mut self, hold_s: f64) {
        let s = if hold_s.is_finite() {
            hold_s.max(0.0)
        } else {
            0.0
        };
        self.bus_hold_ns = (s * NS_PER_S) as u64;
    }

    /// Never drive the motors: control type 0 (disabled) every cycle, no
    /// duty frames, in every phase.
    pub fn set_motors_disabled(&mut self, disabled: bool) {
        self.motors_disabled = disabled;
    }

    pub fn motors_disabled(&self) -> bool {
        self.motors_disabled
    }

    /// The bus's health and wire counters at CLOCK_MONOTONIC `now_ns`, once
    /// per tick before [`CanIo::tick`] (which then acts on it in the same
    /// tick). Counters are cumulative; what grew since the last call is new.
    pub fn on_bus(&mut self, h: &BusHealth, w: &WireCounters, now_ns: u64) {
        let state_bad = matches!(
            h.state,
            BusState::Down | BusState::BusOff | BusState::ErrorPassive
        );
        let tx_full = h.tx_dropped > self.seen_tx_dropped;
        let errors = w.error_frames > self.seen_error_frames;
        self.seen_tx_dropped = h.tx_dropped;
        self.seen_error_frames = w.error_frames;
        self.bus = *h;
        self.wire = *w;
        let bad = state_bad || tx_full || errors;
        if bad {
            self.bus_bad_ns = Some(now_ns);
        }
        let held = self
            .bus_bad_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < self.bus_hold_ns);
        let on = bad || held;
        if on && self.transient & fault::BUS_ERROR == 0 {
            self.counters.bus_faults += 1;
        }
        self.set_transient(fault::BUS_ERROR, on);
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Active fault bits ([`tandem_contract::codes::fault`]).
    pub fn faults(&self) -> u32 {
        self.transient | self.latched
    }

    /// The fault that caused the last entry into the safe state.
    pub fn last_safe_reason(&self) -> u32 {
        self.last_safe_reason
    }

    pub fn telemetry_counters(&self) -> tandem_h3::TelemetryCounters {
        self.assembler.counters
    }

    /// A frame from the bus (any ID; foreign and malformed frames are counted).
    pub fn on_frame(&mut self, frame: &CanFrame, now_ns: u64) {
        if let Some(set) = self.assembler.push(frame) {
            self.counters.telemetry_sets += 1;
            // A joint whose frames did not arrive (lost, or dropped as
            // implausible) holds its last value, which is not news: only a
            // set fresh in every joint feeds the telemetry watchdog.
            if set.fresh_mask == tandem_contract::ALL_JOINTS {
                self.telemetry_ns = Some(now_ns);
                let dt = self
                    .trips_checked_ns
                    .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 / NS_PER_S);
                self.trips_checked_ns = Some(now_ns);
                self.latched |=
                    self.envelope
                        .trips(&set.omega_rad_s, &set.tau_joint_nm, &set.tau_motor_nm, dt);
            }
            self.telemetry = Some(set);
        }
    }

    /// The chain's command of a cycle. Honoured only when it is for one of
    /// the last `command_watchdog_cycles` cycles can-io started — its
    /// `cycle` and `cycle_start_ns` both as can-io scheduled them — and
    /// newer than the one held, in open loop; anything else is refused and
    /// counted.
    pub fn on_command(&mut self, cmd: &DriveCommand) {
        let ours = self.is_own_cycle(cmd.header.cycle, cmd.header.cycle_start_ns);
        let newer = self
            .command
            .is_none_or(|held| cmd.header.cycle > held.header.cycle);
        if !ours {
            self.counters.foreign_cycles += 1;
        }
        if !ours || !newer || cmd.control_type != ControlType::OpenLoop.code() {
            self.counters.rejected_commands += 1;
            return;
        }
        self.counters.commands += 1;
        self.command = Some(*cmd);
        self.fresh_command = true;
    }

    /// Whether `cycle` started at `start_ns` by this can-io's schedule, no
    /// more than `command_watchdog_cycles` cycles ago.
    fn is_own_cycle(&self, cycle: u64, start_ns: u64) -> bool {
        let Some(current) = self.next_cycle.checked_sub(1) else {
            return false;
        };
        if cycle > current || current - cycle > u64::from(self.p.command_watchdog_cycles) {
            return false;
        }
        let (c, t) = self.cycle_starts[(cycle % CYCLE_MEMORY as u64) as usize];
        c == cycle && t == start_ns
    }

    /// Operator e-stop: safe state now, latched until [`CanIo::resume`].
    pub fn estop(&mut self) {
        self.latched |= fault::ESTOP;
    }

    /// The supervisor saw a service of the pipeline die: safe state now,
    /// latched until [`CanIo::resume`].
    pub fn safe_stop(&mut self) {
        self.latched |= fault::SERVICE_DIED;
    }

    /// The supervisor saw a service of the pipeline stop beating (hung):
    /// safe state now, latched until [`CanIo::resume`].
    pub fn safe_stop_hung(&mut self) {
        self.latched |= fault::SERVICE_HUNG;
    }

    /// Clears latched faults (not armed, e-stop, ROM exceeded, …). Refused,
    /// returning the faults in the way, while a transient fault is active
    /// or a measured angle is still outside the ROM: a resume is never
    /// kept for later, the operator sends it again once they are clear.
    pub fn resume(&mut self) -> Result<(), u32> {
        let mut blocking = self.transient;
        if self.rom_exceeded() {
            blocking |= fault::ROM_EXCEEDED;
        }
        if let Some(t) = &self.telemetry
            && (21..=26).contains(&t.exo_state)
        {
            blocking |= fault::DEVICE_FAULT;
        }
        if blocking != 0 {
            return Err(blocking);
        }
        self.latched = 0;
        Ok(())
    }

    fn rom_exceeded(&self) -> bool {
        let Some(t) = &self.telemetry else {
            return false;
        };
        let m = self.p.rom_margin_rad;
        (0..N_JOINTS).any(|i| {
            let th = t.theta_rad[i];
            !(th >= self.p.rom.min_rad[i] - m && th <= self.p.rom.max_rad[i] + m)
        })
    }

    /// One 1 kHz tick at CLOCK_MONOTONIC `now_ns` (scheduled tick time).
    pub fn tick(&mut self, now_ns: u64) -> TickOutput {
        let mut out = TickOutput {
            frames: [CanFrame::default(); MAX_TX_PER_TICK],
            n_frames: 0,
            state: None,
            missed_ticks: 0,
        };
        let start = *self.start_ns.get_or_insert(now_ns);
        let tick_ns = tandem_contract::timing::CYCLE_NS / self.p.ticks_per_cycle as u64;
        let due = (now_ns.saturating_sub(start)) / tick_ns;
        if due > self.tick {
            out.missed_ticks = due - self.tick;
            self.counters.missed_ticks += out.missed_ticks;
            self.tick = due;
        }
        self.counters.ticks += 1;

        // Telemetry watchdog; the first sets get the same grace from start.
        let since = now_ns.saturating_sub(self.telemetry_ns.unwrap_or(start));
        let telemetry_late = since as f64 / NS_PER_S > self.p.telemetry_timeout_s;
        self.set_transient(fault::TELEMETRY_TIMEOUT, telemetry_late);
        if self.rom_exceeded() {
            self.latched |= fault::ROM_EXCEEDED;
        }
        // A joint failure the device reports latches: it does not clear
        // by itself when the state byte changes.
        if let Some(t) = &self.telemetry
            && (21..=26).contains(&t.exo_state)
        {
            self.latched |= fault::DEVICE_FAULT;
        }

        let cycle_start = self.tick.is_multiple_of(self.p.ticks_per_cycle as u64);
        let cycle = self.next_cycle;
        if cycle_start {
            // Command watchdog: the command must be for one of the last cycles.
            let stale = match &self.command {
                Some(c) => {
                    cycle.saturating_sub(c.header.cycle) > self.p.command_watchdog_cycles as u64
                }
                None => false,
            };
            self.set_transient(
                fault::COMMAND_TIMEOUT,
                stale && self.phase != Phase::Starting,
            );
        }

        self.update_phase();

        // (Re)send the communication mode at start and while telemetry is
        // missing, every 20 ms, as the vendor driver does to recover the link.
        let resend = self
            .mode_sent_ns
            .is_none_or(|t| telemetry_late && now_ns.saturating_sub(t) >= 20_000_000);
        if resend {
            self.push(
                &mut out,
                encode_communication_mode(CommMode::HighResolution, TriggerOut::Low),
            );
            self.mode_sent_ns = Some(now_ns);
        }

        self.emit(&mut out, cycle_start, now_ns);

        if cycle_start {
            self.cycle_starts[(cycle % CYCLE_MEMORY as u64) as usize] = (cycle, now_ns);
            out.state = Some(self.joint_state(cycle, now_ns));
            self.next_cycle += 1;
            self.counters.cycles += 1;
        }
        self.tick += 1;
        out
    }

    /// Between two ticks, at CLOCK_MONOTONIC `now_ns`, right after a
    /// command or an operator's stop was taken: the frames that act on it
    /// now instead of at the next tick. With a command accepted since the
    /// duty last went out (and the phase active) the duty frames, through
    /// the envelope over the time since the last duty; on entering the safe
    /// state (an e-stop, a latched fault) the stop frames. Nothing
    /// otherwise, and nothing before the first tick. The tick schedule,
    /// the watchdogs and the cycles are the ticks' alone.
    pub fn apply(&mut self, now_ns: u64) -> TickOutput {
        let mut out = TickOutput {
            frames: [CanFrame::default(); MAX_TX_PER_TICK],
            n_frames: 0,
            state: None,
            missed_ticks: 0,
        };
        if self.start_ns.is_none() {
            return out;
        }
        let before = self.phase;
        self.update_phase();
        let act = if self.motors_disabled {
            false
        } else {
            match self.phase {
                Phase::Active => self.fresh_command,
                Phase::Safe => before != Phase::Safe,
                Phase::Starting => false,
            }
        };
        if act {
            self.emit(&mut out, false, now_ns);
        }
        out
    }

    /// The phase from the faults and the command held; entering the safe
    /// state drops the command held.
    fn update_phase(&mut self) {
        let faults = self.faults();
        let next_phase = if faults != 0 {
            Phase::Safe
        } else if self.command.is_some() {
            Phase::Active
        } else {
            Phase::Starting
        };
        if next_phase == Phase::Safe && self.phase != Phase::Safe {
            self.counters.safe_entries += 1;
            self.last_safe_reason = lowest_bit(faults);
            // A command held across the safe state would be rendered after
            // resume; the chain must send a fresh one.
            self.command = None;
        }
        if next_phase != Phase::Active {
            self.envelope.hold();
        }
        self.phase = next_phase;
    }

    /// The phase's frames at `now_ns` (`cycle_start`: re-send the control
    /// type even when unchanged).
    fn emit(&mut self, out: &mut TickOutput, cycle_start: bool, now_ns: u64) {
        match self.phase {
            _ if self.motors_disabled => {
                if self.control_sent != Some(ControlType::Disabled) || cycle_start {
                    self.push(out, encode_control_type([ControlType::Disabled; N_JOINTS]));
                    self.control_sent = Some(ControlType::Disabled);
                }
            }
            Phase::Active => {
                if self.control_sent != Some(ControlType::OpenLoop) {
                    self.push(out, encode_control_type([ControlType::OpenLoop; N_JOINTS]));
                    self.control_sent = Some(ControlType::OpenLoop);
                }
                let duty = self.duty(now_ns);
                self.push(out, encode_duty(Leg::Right, [duty[0], duty[1], duty[2]]));
                self.push(out, encode_duty(Leg::Left, [duty[3], duty[4], duty[5]]));
            }
            Phase::Starting | Phase::Safe => {
                // Re-sent every cycle so that a lost frame cannot leave the motors driven.
                if self.control_sent != Some(ControlType::Stopped) || cycle_start {
                    self.push(out, encode_control_type([ControlType::Stopped; N_JOINTS]));
                    self.control_sent = Some(ControlType::Stopped);
                }
            }
        }
    }

    fn set_transient(&mut self, bit: u32, on: bool) {
        if on {
            self.transient |= bit;
        } else {
            self.transient &= !bit;
        }
    }

    fn push(&self, out: &mut TickOutput, f: CanFrame) {
        if out.n_frames < MAX_TX_PER_TICK {
            out.frames[out.n_frames] = f;
            out.n_frames += 1;
        }
    }

    /// Command duty plus friction compensation from the freshest velocity,
    /// through the device's envelope, for the duty going out at `now_ns`:
    /// the envelope's rate and ramp act over the time since the last duty,
    /// at most one tick (a duty between ticks gets the part of the tick
    /// that has passed, the next tick the rest).
    fn duty(&mut self, now_ns: u64) -> [f64; N_JOINTS] {
        let mut wanted = [0.0; N_JOINTS];
        let tick_s = tandem_contract::timing::CYCLE_S / f64::from(self.p.ticks_per_cycle);
        let dt = self.duty_sent_ns.map_or(tick_s, |t| {
            (now_ns.saturating_sub(t) as f64 / NS_PER_S).min(tick_s)
        });
        self.duty_sent_ns = Some(now_ns);
        self.fresh_command = false;
        let (Some(cmd), Some(t)) = (&self.command, &self.telemetry) else {
            self.envelope.hold();
            return wanted;
        };
        let (omega, theta) = (t.omega_rad_s, t.theta_rad);
        let mut rejected = 0;
        for (i, d) in wanted.iter_mut().enumerate() {
            let c = if cmd.duty_pct[i].is_finite() {
                cmd.duty_pct[i]
            } else {
                rejected += 1;
                0.0
            };
            *d = c + friction_duty(&self.p.friction[i], omega[i]);
        }
        self.counters.rejected_values += rejected;
        let before = self.envelope.last_duty();
        let (duty, limited) = self
            .envelope
            .limit(&wanted, &omega, &theta, &self.p.rom, dt);
        if limited.joints != 0 {
            self.counters.envelope_limited_ticks += 1;
        }
        for i in 0..N_JOINTS {
            let step = (duty[i] - before[i]).abs();
            if step > self.counters.max_duty_step_pct {
                self.counters.max_duty_step_pct = step;
            }
        }
        duty
    }

    /// The envelope (its ramp gain, parameters).
    pub fn envelope(&self) -> &Envelope {
        &self.envelope
    }

    fn joint_state(&self, cycle: u64, now_ns: u64) -> JointState {
        let mut s = JointState {
            header: Header::new(cycle, now_ns),
            theta_rad: [0.0; N_JOINTS],
            omega_rad_s: [0.0; N_JOINTS],
            tau_joint_nm: [0.0; N_JOINTS],
            tau_motor_nm: [0.0; N_JOINTS],
            heel_pressure: [0.0; 2],
            toe_pressure: [0.0; 2],
            battery_v: 0.0,
            telemetry_ns: self.telemetry_ns.unwrap_or(0),
            valid: 0,
            exo_state: 0,
            control_type: self.control_sent.unwrap_or(ControlType::Stopped).code(),
            safe_state: (self.phase != Phase::Active) as u8,
            reserved: [0; 4],
        };
        if let Some(t) = &self.telemetry {
            let full = f64::from(self.p.pressure_full_scale);
            s.theta_rad = t.theta_rad;
            s.omega_rad_s = t.omega_rad_s;
            s.tau_joint_nm = t.tau_joint_nm;
            s.tau_motor_nm = t.tau_motor_nm;
            s.heel_pressure = t.heel_raw.map(|b| (f64::from(b) / full).min(1.0));
            s.toe_pressure = t.toe_raw.map(|b| (f64::from(b) / full).min(1.0));
            s.battery_v = t.battery_v;
            s.exo_state = t.exo_state;
            s.valid = if self.transient & fault::TELEMETRY_TIMEOUT == 0 {
                t.fresh_mask
            } else {
                0
            };
        }
        s
    }
}

fn lowest_bit(x: u32) -> u32 {
    x & x.wrapping_neg()
}

#[cfg(test)]
mod tests;

//! The emulated Exo-H3 main controller (MC): the device end of the CAN link.
//!
//! It decodes the PC's commands with `tandem-h3` exactly as tandem's own
//! driver encodes them, keeps the state the device keeps (communication
//! mode, control type per joint, latest duty), tells the plant how each
//! joint is driven, and streams high-resolution telemetry (frames 50..59)
//! quantized as the device quantizes it (0.1 deg, 0.1 deg/s, 0.1 Nm).
//!
//! Emulation choices where the device's behaviour is not public
//! (docs/exo-h3.md, "Not public"):
//! - Telemetry streams only in communication mode 3, as the vendor driver
//!   expects (it sends mode 3 before anything else); modes 1 and 2 emit
//!   nothing (low-resolution frames are not emulated). Default rate 1 kHz
//!   (the joint loops' rate); note that a set is 10 frames of about 100 bits,
//!   so 1 kHz fills most of a 1 Mbit/s bus.
//! - Control types: 0 → [`DriveMode::Free`], 5 → `Hold`, 6 → `Duty`.
//!   Position (1), stiffness (2), torque (3) and task (7) are not emulated and
//!   map to `Hold` (the motors stop safely instead of doing something made up);
//!   their setpoints are stored but unused.
//! - Command watchdog: in open loop, a leg whose duty frame (83 / 84) is
//!   older than `command_timeout_s` stops: its open-loop joints `Hold` (the
//!   H3's "stopped" holds the current angle rather than dropping the user),
//!   `JointDrive::command_timeout` is set and the exo state byte reads 19
//!   (all joints blocked). The device keeps its control type, so the first
//!   fresh duty frame of every open-loop leg resumes open loop: no new
//!   control-type frame is needed.
//! - Entering open loop zeroes that joint's duty and arms the watchdog, so a
//!   duty left over from an earlier session is never applied.
//! - Exo state otherwise reads 0 (standing); app command, trigger counter
//!   and trigger input read 0; run time counts from `now_s = 0` (power-on).
use core::fmt;
use tandem_contract::codes::ControlType;
use tandem_contract::{Joint, JointArray, Leg, N_JOINTS};
use tandem_h3::codec::{exo_state, u8_from_scaled};
use tandem_h3::{
    CanFrame, CommMode, Command, ExoStatus, FootBattery, FrameError, LegQuantity, TriggerOut,
    decode_command, encode_foot_battery, encode_leg_values, encode_status,
};

/// Frames in one high-resolution telemetry set (50..59).
pub const TELEMETRY_FRAMES: usize = 10;

/// Configuration of the emulated main controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McParams {
    /// Open-loop command watchdog, s: longer than this without a leg's duty
    /// frame stops that leg's motors. Default 0.1 s (ten 100 Hz cycles; the
    /// real MC's value is not public).
    pub command_timeout_s: f64,
    /// High-resolution telemetry rate, Hz. Default 1000 (not public).
    pub telemetry_rate_hz: f64,
    /// Raw pressure byte at full load: raw = round(p · full_scale) for a
    /// normalized pressure p in 0..1. Default 255 (not public).
    pub pressure_full_scale: u8,
    /// Control type of every joint at power-on. Default `Stopped` (holding:
    /// the exoskeleton does not drop a user who is standing in it).
    pub power_on_control: ControlType,
}

impl Default for McParams {
    fn default() -> Self {
        McParams {
            command_timeout_s: 0.1,
            telemetry_rate_hz: 1000.0,
            pressure_full_scale: 255,
            power_on_control: ControlType::Stopped,
        }
    }
}

/// A rejected [`McParams`] field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum McParamError {
    CommandTimeout(f64),
    TelemetryRate(f64),
    PressureFullScale(u8),
}

impl fmt::Display for McParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            McParamError::CommandTimeout(v) => write!(
                f,
                "MC command timeout {v} s is not a positive finite time: set command_timeout_s > 0 (default 0.1)"
            ),
            McParamError::TelemetryRate(v) => write!(
                f,
                "MC telemetry rate {v} Hz is not a positive finite rate: set telemetry_rate_hz > 0 (default 1000)"
            ),
            McParamError::PressureFullScale(v) => write!(
                f,
                "pressure full scale {v} would report no pressure at all: set pressure_full_scale to 1..=255 (default 255)"
            ),
        }
    }
}

impl std::error::Error for McParamError {}

/// How the plant must drive one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DriveMode {
    /// Motor disabled, no voltage: the joint moves freely (back-driven
    /// through the gear's friction).
    Free,
    /// Motor holds the angle the joint had when this mode began (the plant
    /// latches it on the transition).
    Hold,
    /// Open-loop PWM duty, % in −100..=100, positive towards flexion /
    /// dorsiflexion.
    Duty(f64),
}

/// The MC's output to the plant for one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointDrive {
    /// Per joint, RH..LA.
    pub mode: [DriveMode; N_JOINTS],
    /// The open-loop command watchdog has stopped motors.
    pub command_timeout: bool,
    /// The exo state byte frame 59 reports (19 while the watchdog holds).
    pub exo_state: u8,
}

/// What the plant measures, in SI; the MC quantizes it as the device does.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantReadout {
    /// Joint angles, rad, flexion / dorsiflexion positive.
    pub theta_rad: JointArray,
    /// Joint velocities, rad/s.
    pub omega_rad_s: JointArray,
    /// Strain-gauge joint torques, Nm.
    pub tau_joint_nm: JointArray,
    /// Motor torques (after the gear), Nm.
    pub tau_motor_nm: JointArray,
    /// Heel pressure, normalized 0..1, [right, left].
    pub heel: [f64; 2],
    /// Toe pressure, normalized 0..1, [right, left].
    pub toe: [f64; 2],
    /// Battery voltage, V.
    pub battery_v: f64,
}

/// Events the MC counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McCounters {
    /// Commands decoded and applied.
    pub frames_ok: u64,
    /// Command ids with a wrong DLC.
    pub wrong_dlc: u64,
    /// Ids that are not commands (or not standard 11-bit ids).
    pub unknown_id: u64,
    /// Command ids the emulator does not decode (70, 74..76, 80..82).
    pub unsupported: u64,
    /// Commands with a value the protocol does not define.
    pub out_of_range: u64,
    /// Calls with a non-finite `now_s` (the frame or set was dropped).
    pub bad_time: u64,
    /// Times the command watchdog tripped (seen by `on_frame` / `telemetry`).
    pub watchdog_trips: u64,
    /// Telemetry sets written.
    pub telemetry_sets: u64,
    /// Telemetry periods skipped because the caller came late (never
    /// replayed in a burst).
    pub missed_periods: u64,
    /// Sets in which a readout value was non-finite (sent as 0).
    pub bad_readout: u64,
}

/// The emulated main controller. Allocation-free after construction.
#[derive(Debug, Clone)]
pub struct MainController {
    params: McParams,
    period_s: f64,
    comm_mode: CommMode,
    trigger_out: TriggerOut,
    control: [ControlType; N_JOINTS],
    duty_pct: JointArray,
    /// Per leg: time of the last duty frame or of entering open loop.
    watchdog_s: [f64; 2],
    tripped: bool,
    position_setpoint_deg: [i8; N_JOINTS],
    torque_setpoint_nm: [i8; N_JOINTS],
    /// Start of the current high-resolution stream and next set's index:
    /// set n is due at `stream_start_s + n · period_s` (no accumulated drift).
    stream_start_s: f64,
    next_set: u64,
    pub counters: McCounters,
}

impl MainController {
    /// A controller at power-on (`now_s = 0`): communication stopped, every
    /// joint in `params.power_on_control`, duty 0.
    pub fn new(params: McParams) -> Result<MainController, McParamError> {
        if !(params.command_timeout_s.is_finite() && params.command_timeout_s > 0.0) {
            return Err(McParamError::CommandTimeout(params.command_timeout_s));
        }
        if !(params.telemetry_rate_hz.is_finite() && params.telemetry_rate_hz > 0.0) {
            return Err(McParamError::TelemetryRate(params.telemetry_rate_hz));
        }
        if params.pressure_full_scale == 0 {
            return Err(McParamError::PressureFullScale(0));
        }
        Ok(MainController {
            params,
            period_s: 1.0 / params.telemetry_rate_hz,
            comm_mode: CommMode::Stopped,
            trigger_out: TriggerOut::Low,
            control: [params.power_on_control; N_JOINTS],
            duty_pct: [0.0; N_JOINTS],
            watchdog_s: [0.0; 2],
            tripped: false,
            position_setpoint_deg: [0; N_JOINTS],
            torque_setpoint_nm: [0; N_JOINTS],
            stream_start_s: 0.0,
            next_set: 0,
            counters: McCounters::default(),
        })
    }

    pub fn params(&self) -> &McParams {
        &self.params
    }

    pub fn comm_mode(&self) -> CommMode {
        self.comm_mode
    }

    pub fn trigger_out(&self) -> TriggerOut {
        self.trigger_out
    }

    /// Control type per joint, RH..LA.
    pub fn control_types(&self) -> [ControlType; N_JOINTS] {
        self.control
    }

    /// Latest duty per joint, %, as received (applied only in open loop).
    pub fn duty_pct(&self) -> JointArray {
        self.duty_pct
    }

    /// Latest position setpoint, whole degrees (stored, not emulated).
    pub fn position_setpoint_deg(&self) -> [i8; N_JOINTS] {
        self.position_setpoint_deg
    }

    /// Latest torque setpoint, whole Nm (stored, not emulated).
    pub fn torque_setpoint_nm(&self) -> [i8; N_JOINTS] {
        self.torque_setpoint_nm
    }

    /// Handles one frame from the PC received at `now_s` (s since power-on).
    /// A malformed frame is counted by kind and ignored; so is any frame
    /// with a non-finite `now_s`.
    pub fn on_frame(&mut self, frame: &CanFrame, now_s: f64) {
        if !now_s.is_finite() {
            self.counters.bad_time += 1;
            return;
        }
        self.observe(now_s);
        match decode_command(frame) {
            Ok(cmd) => {
                self.counters.frames_ok += 1;
                self.apply(cmd, now_s);
            }
            Err(FrameError::WrongDlc { .. }) => self.counters.wrong_dlc += 1,
            Err(FrameError::Unsupported(_)) => self.counters.unsupported += 1,
            Err(FrameError::OutOfRange { .. }) => self.counters.out_of_range += 1,
            Err(
                FrameError::UnknownId(_)
                | FrameError::InvalidId(_)
                | FrameError::PayloadTooLong { .. },
            ) => self.counters.unknown_id += 1,
        }
        self.observe(now_s);
    }

    fn apply(&mut self, cmd: Command, now_s: f64) {
        match cmd {
            Command::Duty { leg, duty_pct } => {
                let base = leg as usize * 3;
                self.duty_pct[base..base + 3].copy_from_slice(&duty_pct);
                self.watchdog_s[leg as usize] = now_s;
            }
            Command::ControlType(types) => {
                for (j, &t) in types.iter().enumerate() {
                    if t == ControlType::OpenLoop && self.control[j] != ControlType::OpenLoop {
                        self.duty_pct[j] = 0.0;
                        self.watchdog_s[Joint::ALL[j].leg() as usize] = now_s;
                    }
                }
                self.control = types;
            }
            Command::CommunicationMode { mode, trigger } => {
                // The vendor driver re-sends mode 3 to recover a lost link:
                // that must not restart the stream's phase.
                if mode == CommMode::HighResolution && self.comm_mode != mode {
                    self.stream_start_s = now_s;
                    self.next_set = 0;
                }
                self.comm_mode = mode;
                self.trigger_out = trigger;
            }
            Command::PositionSetpoint { theta_deg } => self.position_setpoint_deg = theta_deg,
            Command::TorqueSetpoint { tau_nm } => self.torque_setpoint_nm = tau_nm,
        }
    }

    /// Whether the open-loop watchdog holds the motors at `now_s`; a
    /// non-finite time counts as timed out (the safe answer).
    pub fn command_timed_out(&self, now_s: f64) -> bool {
        if !now_s.is_finite() {
            return true;
        }
        Leg::ALL.iter().any(|&leg| {
            let open_loop =
                (0..3).any(|k| self.control[leg as usize * 3 + k] == ControlType::OpenLoop);
            open_loop && now_s - self.watchdog_s[leg as usize] > self.params.command_timeout_s
        })
    }

    fn observe(&mut self, now_s: f64) {
        let t = self.command_timed_out(now_s);
        if t && !self.tripped {
            self.counters.watchdog_trips += 1;
        }
        self.tripped = t;
    }

    /// How each joint is driven at `now_s` (see the module notes).
    pub fn drive(&self, now_s: f64) -> JointDrive {
        let timed_out = self.command_timed_out(now_s);
        let mode = core::array::from_fn(|j| match self.control[j] {
            ControlType::Disabled => DriveMode::Free,
            ControlType::OpenLoop if !timed_out => DriveMode::Duty(self.duty_pct[j]),
            _ => DriveMode::Hold,
        });
        JointDrive {
            mode,
            command_timeout: timed_out,
            exo_state: if timed_out {
                exo_state::ALL_JOINTS_BLOCKED
            } else {
                exo_state::STANDING
            },
        }
    }

    /// Writes the telemetry set 50..59 (frame 59 last) into `out` and
    /// returns 10 when a period has elapsed and the mode is 3; otherwise 0.
    /// A caller that comes late gets one set, not a burst; the skipped
    /// periods are counted.
    pub fn telemetry(
        &mut self,
        now_s: f64,
        readout: &PlantReadout,
        out: &mut [CanFrame; TELEMETRY_FRAMES],
    ) -> usize {
        if !now_s.is_finite() {
            self.counters.bad_time += 1;
            return 0;
        }
        self.observe(now_s);
        if self.comm_mode != CommMode::HighResolution {
            return 0;
        }
        // A millionth of a period absorbs the rounding of a caller's clock.
        let due = ((now_s - self.stream_start_s) / self.period_s + 1e-6).floor();
        if due < self.next_set as f64 {
            return 0;
        }
        let due = due as u64;
        self.counters.missed_periods += due - self.next_set;
        self.next_set = due + 1;
        self.counters.telemetry_sets += 1;

        let r = readout;
        let finite = [r.theta_rad, r.omega_rad_s, r.tau_joint_nm, r.tau_motor_nm]
            .iter()
            .flatten()
            .chain(r.heel.iter())
            .chain(r.toe.iter())
            .chain(core::iter::once(&r.battery_v))
            .all(|v| v.is_finite());
        if !finite {
            self.counters.bad_readout += 1;
        }

        let deg = |a: JointArray| a.map(f64::to_degrees);
        let values = [
            deg(r.theta_rad),
            deg(r.omega_rad_s),
            r.tau_joint_nm,
            r.tau_motor_nm,
        ];
        for (q, quantity) in LegQuantity::ALL.iter().enumerate() {
            for leg in Leg::ALL {
                let b = leg as usize * 3;
                let v = [values[q][b], values[q][b + 1], values[q][b + 2]];
                out[2 * q + leg as usize] = encode_leg_values(*quantity, leg, v);
            }
        }
        let fs = f64::from(self.params.pressure_full_scale);
        let raw = |p: f64| u8_from_scaled(p.clamp(0.0, 1.0), fs);
        out[8] = encode_foot_battery(&FootBattery {
            heel_raw: r.heel.map(raw),
            toe_raw: r.toe.map(raw),
            battery_v: r.battery_v,
            trigger_in: 0,
        });
        let total_cs = (now_s.max(0.0) * 100.0).floor() as u64;
        out[9] = encode_status(&ExoStatus {
            exo_state: self.drive(now_s).exo_state,
            app_cmd: 0,
            trigger_counter: 0,
            run_min: (total_cs / 6000).min(255) as u8,
            run_s: (total_cs / 100 % 60) as u8,
            run_cs: (total_cs % 100) as u8,
        });
        TELEMETRY_FRAMES
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use tandem_h3::{
        TelemetryAssembler, decode_telemetry, encode_communication_mode, encode_control_type,
        encode_duty, id,
    };

    const OPEN: [ControlType; N_JOINTS] = [ControlType::OpenLoop; N_JOINTS];

    fn mc(params: McParams) -> MainController {
        MainController::new(params).unwrap()
    }

    fn streaming(params: McParams, now_s: f64) -> MainController {
        let mut m = mc(params);
        m.on_frame(
            &encode_communication_mode(CommMode::HighResolution, TriggerOut::Low),
            now_s,
        );
        m
    }

    fn open_loop_with(m: &mut MainController, duty: [f64; 3], now_s: f64) {
        m.on_frame(&encode_control_type(OPEN), now_s);
        m.on_frame(&encode_duty(Leg::Right, duty), now_s);
        m.on_frame(&encode_duty(Leg::Left, duty), now_s);
    }

    fn readout_strategy() -> impl Strategy<Value = PlantReadout> {
        (
            prop::array::uniform6(-2.0f64..2.0),
            prop::array::uniform6(-20.0f64..20.0),
            prop::array::uniform6(-150.0f64..150.0),
            prop::array::uniform6(-150.0f64..150.0),
            prop::array::uniform4(0.0f64..1.0),
            0.0f64..25.5,
        )
            .prop_map(|(th, om, tj, tm, p, v)| PlantReadout {
                theta_rad: th,
                omega_rad_s: om,
                tau_joint_nm: tj,
                tau_motor_nm: tm,
                heel: [p[0], p[1]],
                toe: [p[2], p[3]],
                battery_v: v,
            })
    }

    fn any_frame() -> impl Strategy<Value = CanFrame> {
        (0u16..2048, 0u8..=8, any::<[u8; 8]>()).prop_map(|(id, dlc, data)| CanFrame {
            id,
            dlc,
            data,
        })
    }

    proptest! {
        #[test]
        fn telemetry_decodes_to_the_readout_within_quantization(r in readout_strategy(), fs in 1u8..=255) {
            let mut m = streaming(McParams { pressure_full_scale: fs, ..McParams::default() }, 0.0);
            let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
            prop_assert_eq!(m.telemetry(0.0, &r, &mut out), TELEMETRY_FRAMES);
            prop_assert_eq!(out[9].id, id::STATUS, "frame 59 closes the set");
            let mut asm = TelemetryAssembler::new();
            let mut sets = Vec::new();
            for f in &out {
                prop_assert!(decode_telemetry(f).is_ok(), "{f:?}");
                sets.extend(asm.push(f));
            }
            prop_assert_eq!(sets.len(), 1);
            let s = sets[0];
            prop_assert!(s.is_complete());
            let half_tenth_rad = 0.05f64.to_radians() + 1e-12;
            for j in 0..N_JOINTS {
                prop_assert!((s.theta_rad[j] - r.theta_rad[j]).abs() <= half_tenth_rad);
                prop_assert!((s.omega_rad_s[j] - r.omega_rad_s[j]).abs() <= half_tenth_rad);
                prop_assert!((s.tau_joint_nm[j] - r.tau_joint_nm[j]).abs() <= 0.05 + 1e-9);
                prop_assert!((s.tau_motor_nm[j] - r.tau_motor_nm[j]).abs() <= 0.05 + 1e-9);
            }
            for leg in 0..2 {
                let want = |p: f64| (p * f64::from(fs)).round() as u8;
                prop_assert_eq!(s.heel_raw[leg], want(r.heel[leg]));
                prop_assert_eq!(s.toe_raw[leg], want(r.toe[leg]));
            }
            prop_assert!((s.battery_v - r.battery_v).abs() <= 0.05 + 1e-9);
            prop_assert_eq!(s.exo_state, exo_state::STANDING);
        }

        #[test]
        fn random_frames_are_counted_and_never_break_the_controller(frames in prop::collection::vec(any_frame(), 0..200)) {
            let mut m = mc(McParams::default());
            for (k, f) in frames.iter().enumerate() {
                m.on_frame(f, k as f64 * 1e-3);
            }
            let c = m.counters;
            prop_assert_eq!(
                c.frames_ok + c.wrong_dlc + c.unknown_id + c.unsupported + c.out_of_range,
                frames.len() as u64
            );
            let now = frames.len() as f64 * 1e-3;
            for mode in m.drive(now).mode {
                if let DriveMode::Duty(d) = mode {
                    prop_assert!(d.is_finite() && d.abs() <= 100.0);
                }
            }
            let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
            let n = m.telemetry(now, &PlantReadout::default(), &mut out);
            prop_assert!(n == 0 || n == TELEMETRY_FRAMES);
        }
    }

    #[test]
    fn telemetry_streams_only_in_high_resolution_mode() {
        let mut m = mc(McParams::default());
        let r = PlantReadout::default();
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        assert_eq!(m.telemetry(0.0, &r, &mut out), 0, "stopped at power-on");
        let mut t = 0.0;
        for mode in [
            CommMode::Stopped,
            CommMode::LowResolution,
            CommMode::Capture,
        ] {
            m.on_frame(&encode_communication_mode(mode, TriggerOut::Low), t);
            for _ in 0..5 {
                t += 1e-3;
                assert_eq!(m.telemetry(t, &r, &mut out), 0, "{mode:?}");
            }
        }
        m.on_frame(
            &encode_communication_mode(CommMode::HighResolution, TriggerOut::Low),
            t,
        );
        assert_eq!(m.telemetry(t, &r, &mut out), TELEMETRY_FRAMES);
        let ids: Vec<u16> = out.iter().map(|f| f.id).collect();
        assert_eq!(ids, [50, 51, 52, 53, 54, 55, 56, 57, 58, 59]);
        m.on_frame(
            &encode_communication_mode(CommMode::Stopped, TriggerOut::Low),
            t,
        );
        assert_eq!(m.telemetry(t + 1e-3, &r, &mut out), 0);
    }

    fn count_sets(rate_hz: f64, ticks: usize, tick_s: f64) -> (u64, u64) {
        let mut m = streaming(
            McParams {
                telemetry_rate_hz: rate_hz,
                ..McParams::default()
            },
            0.0,
        );
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        let mut n = 0;
        for k in 0..ticks {
            if m.telemetry(k as f64 * tick_s, &PlantReadout::default(), &mut out) > 0 {
                n += 1;
            }
        }
        assert_eq!(n, m.counters.telemetry_sets);
        (n, m.counters.missed_periods)
    }

    #[test]
    fn telemetry_follows_the_configured_rate() {
        // One simulated second of 1 kHz ticks.
        assert_eq!(count_sets(1000.0, 1000, 1e-3), (1000, 0));
        assert_eq!(count_sets(250.0, 1000, 1e-3), (250, 0));
        assert_eq!(count_sets(100.0, 1000, 1e-3), (100, 0));
        // Ticks at 100 Hz cannot carry 1 kHz: one set per tick, 9 skipped.
        let (n, missed) = count_sets(1000.0, 100, 1e-2);
        assert_eq!(n, 100);
        assert_eq!(missed, 99 * 9);
    }

    #[test]
    fn resending_mode_3_keeps_the_stream_phase() {
        let mut m = streaming(
            McParams {
                telemetry_rate_hz: 100.0,
                ..McParams::default()
            },
            0.0,
        );
        let r = PlantReadout::default();
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        assert_eq!(m.telemetry(0.0, &r, &mut out), TELEMETRY_FRAMES);
        m.on_frame(
            &encode_communication_mode(CommMode::HighResolution, TriggerOut::Low),
            0.005,
        );
        assert_eq!(m.telemetry(0.005, &r, &mut out), 0, "next set due at 10 ms");
        assert_eq!(m.telemetry(0.010, &r, &mut out), TELEMETRY_FRAMES);
    }

    #[test]
    fn control_types_map_to_drive_modes() {
        use ControlType::*;
        let mut m = mc(McParams::default());
        assert_eq!(m.drive(0.0).mode, [DriveMode::Hold; 6], "power-on holds");
        m.on_frame(
            &encode_control_type([Disabled, Stopped, OpenLoop, Position, Torque, Stiffness]),
            0.0,
        );
        m.on_frame(&encode_duty(Leg::Right, [10.0, 20.0, 30.0]), 0.0);
        let d = m.drive(0.01);
        assert_eq!(
            d.mode,
            [
                DriveMode::Free,
                DriveMode::Hold,
                DriveMode::Duty(30.0),
                DriveMode::Hold,
                DriveMode::Hold,
                DriveMode::Hold
            ]
        );
        assert!(!d.command_timeout);
    }

    #[test]
    fn entering_open_loop_zeroes_old_duty_and_arms_the_watchdog() {
        let mut m = mc(McParams::default());
        m.on_frame(&encode_duty(Leg::Left, [40.0; 3]), 0.0);
        m.on_frame(&encode_control_type(OPEN), 1.0);
        assert_eq!(m.drive(1.05).mode, [DriveMode::Duty(0.0); 6]);
        let d = m.drive(1.11);
        assert!(
            d.command_timeout,
            "no duty within 0.1 s of entering open loop"
        );
        assert_eq!(d.mode, [DriveMode::Hold; 6]);
    }

    #[test]
    fn watchdog_holds_the_motors_and_recovers_on_fresh_duty() {
        let mut m = mc(McParams::default());
        open_loop_with(&mut m, [25.0, -10.0, 5.0], 0.0);
        let ok = m.drive(0.099);
        assert!(!ok.command_timeout);
        assert_eq!(ok.mode[3], DriveMode::Duty(25.0));

        let stale = m.drive(0.101);
        assert!(stale.command_timeout);
        assert_eq!(stale.mode, [DriveMode::Hold; 6]);
        assert_eq!(stale.exo_state, exo_state::ALL_JOINTS_BLOCKED);

        // Telemetry reports the blocked state in frame 59.
        m.on_frame(
            &encode_communication_mode(CommMode::HighResolution, TriggerOut::Low),
            0.15,
        );
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        m.telemetry(0.15, &PlantReadout::default(), &mut out);
        assert_eq!(out[9].data[0], exo_state::ALL_JOINTS_BLOCKED);
        assert_eq!(m.counters.watchdog_trips, 1);

        // Only the right leg returns: the left leg is still stale.
        m.on_frame(&encode_duty(Leg::Right, [1.0, 2.0, 3.0]), 0.2);
        assert!(m.drive(0.2).command_timeout);
        // Both legs return: open loop resumes without a new control-type frame.
        m.on_frame(&encode_duty(Leg::Left, [4.0, 5.0, 6.0]), 0.21);
        let back = m.drive(0.21);
        assert!(!back.command_timeout);
        assert_eq!(back.exo_state, exo_state::STANDING);
        assert_eq!(back.mode[0], DriveMode::Duty(1.0));
        assert_eq!(back.mode[5], DriveMode::Duty(6.0));
        assert_eq!(m.control_types(), OPEN, "the device keeps its control type");
        assert_eq!(m.counters.watchdog_trips, 1);
    }

    #[test]
    fn watchdog_time_is_configurable_and_ignores_non_open_loop_legs() {
        let mut m = mc(McParams {
            command_timeout_s: 0.02,
            ..McParams::default()
        });
        open_loop_with(&mut m, [10.0; 3], 0.0);
        assert!(!m.drive(0.019).command_timeout);
        assert!(m.drive(0.021).command_timeout);
        // With the left leg stopped, only the right leg's duty matters.
        use ControlType::*;
        m.on_frame(
            &encode_control_type([OpenLoop, OpenLoop, OpenLoop, Stopped, Stopped, Stopped]),
            0.03,
        );
        m.on_frame(&encode_duty(Leg::Right, [10.0; 3]), 0.03);
        assert!(!m.drive(0.045).command_timeout);
    }

    #[test]
    fn malformed_frames_are_counted_by_kind_and_change_nothing() {
        let mut m = mc(McParams::default());
        open_loop_with(&mut m, [20.0; 3], 0.0);
        let before = m.drive(0.01);
        let bad = [
            CanFrame::new(id::RIGHT_LEG_DUTY, &[0; 4]).unwrap(), // wrong DLC
            CanFrame::new(id::RIGHT_LEG_DUTY, &[0x11, 0x0E, 0, 0, 0, 0]).unwrap(), // 3601
            CanFrame::new(id::CONTROL_TYPE, &[4, 0, 0, 0, 0, 0]).unwrap(), // code 4
            CanFrame::new(id::COMMUNICATION_MODE, &[9, 0]).unwrap(), // mode 9
            CanFrame::new(0x123, &[1, 2, 3]).unwrap(),
            CanFrame::new(id::CONFIGURATION, &[0; 8]).unwrap(),
            CanFrame {
                id: 0xFFFF,
                dlc: 200,
                data: [0xFF; 8],
            },
        ];
        for f in &bad {
            m.on_frame(f, 0.01);
        }
        let c = m.counters;
        assert_eq!(
            (c.wrong_dlc, c.out_of_range, c.unknown_id, c.unsupported),
            (1, 3, 2, 1)
        );
        assert_eq!(m.drive(0.01), before);
        assert_eq!(m.comm_mode(), CommMode::Stopped);
    }

    #[test]
    fn non_finite_time_is_refused_safely() {
        let mut m = mc(McParams::default());
        open_loop_with(&mut m, [20.0; 3], 0.0);
        m.on_frame(&encode_duty(Leg::Right, [90.0; 3]), f64::NAN);
        assert_eq!(m.counters.bad_time, 1);
        assert_eq!(m.duty_pct()[0], 20.0, "frame at NaN time ignored");
        let d = m.drive(f64::INFINITY);
        assert!(d.command_timeout);
        assert!(!d.mode.iter().any(|x| matches!(x, DriveMode::Duty(_))));
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        assert_eq!(m.telemetry(f64::NAN, &PlantReadout::default(), &mut out), 0);
        assert_eq!(m.counters.bad_time, 2);
    }

    #[test]
    fn non_finite_readout_is_counted_and_never_reaches_the_wire() {
        let mut m = streaming(McParams::default(), 0.0);
        let r = PlantReadout {
            theta_rad: [f64::NAN, 0.1, 0.0, 0.0, 0.0, 0.0],
            heel: [f64::INFINITY, 0.5],
            ..PlantReadout::default()
        };
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        m.telemetry(0.0, &r, &mut out);
        assert_eq!(m.counters.bad_readout, 1);
        assert_eq!(&out[0].data[..2], &[0, 0], "NaN angle sent as 0");
        assert_eq!(out[0].data[2..4], 57i16.to_le_bytes(), "0.1 rad = 5.73 deg");
        assert_eq!(out[8].data[0], 255, "pressure clamps at full scale");
    }

    #[test]
    fn run_time_counts_from_power_on() {
        let mut m = streaming(McParams::default(), 0.0);
        let mut out = [CanFrame::default(); TELEMETRY_FRAMES];
        m.telemetry(125.678, &PlantReadout::default(), &mut out);
        assert_eq!(&out[9].data[3..6], &[2, 5, 67]);
    }

    #[test]
    fn bad_params_are_refused_with_a_fix() {
        let bad = [
            McParams {
                command_timeout_s: 0.0,
                ..McParams::default()
            },
            McParams {
                command_timeout_s: f64::NAN,
                ..McParams::default()
            },
            McParams {
                telemetry_rate_hz: -1.0,
                ..McParams::default()
            },
            McParams {
                telemetry_rate_hz: f64::INFINITY,
                ..McParams::default()
            },
            McParams {
                pressure_full_scale: 0,
                ..McParams::default()
            },
        ];
        for p in bad {
            let e = MainController::new(p).unwrap_err();
            let text = e.to_string();
            assert!(!text.contains('\n') && text.contains("set "), "{text}");
        }
        assert!(MainController::new(McParams::default()).is_ok());
    }
}

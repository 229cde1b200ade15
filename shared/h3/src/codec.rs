//! Frame layouts of docs/exo-h3.md and the conversions between values and device
//! units. Every scaling and saturation is its own function, tested.
//!
//! Units at this level are the device's (deg, deg/s, Nm, duty %); the
//! [`crate::TelemetryAssembler`] converts telemetry to SI.
use crate::frame::{CanFrame, FrameError, id};
use tandem_contract::codes::ControlType;
use tandem_contract::{JointArray, Leg, N_JOINTS};

/// Telemetry fields carry tenths: 0.1 deg, 0.1 deg/s, 0.1 Nm, 0.1 V.
pub const TELEMETRY_STEPS_PER_UNIT: f64 = 10.0;
/// Duty fields carry % × 36, so ±3600 is ±100 %.
pub const DUTY_COUNTS_PER_PCT: f64 = 36.0;
/// Largest duty magnitude the MC accepts, in counts (100 %).
pub const DUTY_MAX_COUNTS: i16 = 3600;
/// Largest duty magnitude, %.
pub const DUTY_MAX_PCT: f64 = 100.0;

/// Exo state byte values (frame 59) named in the manual.
pub mod exo_state {
    pub const STANDING: u8 = 0;
    /// 1..=9 are the task controller's walking speeds.
    pub const WALKING_SLOWEST: u8 = 1;
    pub const WALKING_FASTEST: u8 = 9;
    pub const PASSIVE: u8 = 11;
    pub const COMPLIANT: u8 = 12;
    pub const STOPPING: u8 = 13;
    pub const STANDING_UP: u8 = 14;
    pub const SITTING_DOWN: u8 = 15;
    pub const SEATED: u8 = 16;
    pub const LEFT_STEP: u8 = 17;
    pub const RIGHT_STEP: u8 = 18;
    pub const ALL_JOINTS_BLOCKED: u8 = 19;
    /// 21..=26: failure of joint RH, RK, RA, LH, LK, LA.
    pub const JOINT_FAILURE_FIRST: u8 = 21;
    pub const JOINT_FAILURE_LAST: u8 = 26;
}

/// `v` in tenths as the device's int16: rounded to nearest (ties away from
/// zero), saturated at ±32767/−32768; a non-finite value becomes 0.
pub fn tenths_from_value(v: f64) -> i16 {
    if !v.is_finite() {
        return 0;
    }
    let t = (v * TELEMETRY_STEPS_PER_UNIT).round();
    t.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// The value of an int16 tenths field.
pub fn value_from_tenths(t: i16) -> f64 {
    f64::from(t) / TELEMETRY_STEPS_PER_UNIT
}

/// Duty % as device counts: rounded to nearest (ties away from zero),
/// saturated at ±3600 (±100 %); a non-finite duty becomes 0 (no drive).
pub fn duty_counts_from_pct(duty_pct: f64) -> i16 {
    if !duty_pct.is_finite() {
        return 0;
    }
    let c = (duty_pct * DUTY_COUNTS_PER_PCT).round();
    c.clamp(-f64::from(DUTY_MAX_COUNTS), f64::from(DUTY_MAX_COUNTS)) as i16
}

/// Duty % of device counts (not range-checked; [`decode_command`] checks).
pub fn duty_pct_from_counts(counts: i16) -> f64 {
    f64::from(counts) / DUTY_COUNTS_PER_PCT
}

/// `v` as the device's int8 (setpoints): rounded to nearest, saturated at
/// −128..=127; a non-finite value becomes 0.
pub fn int8_from_value(v: f64) -> i8 {
    if !v.is_finite() {
        return 0;
    }
    v.round().clamp(f64::from(i8::MIN), f64::from(i8::MAX)) as i8
}

/// An unsigned byte of `v · scale`: rounded, saturated at 0..=255; a
/// non-finite `v` or `scale` → 0 (battery voltage × 10, raw pressure).
///
/// Finiteness is checked on the inputs, not the product: a finite value
/// too large for the product (1e308 × 10 = inf) still saturates at 255
/// instead of reading as 0, as the other encoders saturate.
pub fn u8_from_scaled(v: f64, scale: f64) -> u8 {
    if !(v.is_finite() && scale.is_finite()) {
        return 0;
    }
    // Two finite factors give a finite or infinite product, never NaN;
    // clamp maps ±inf to the limits.
    (v * scale).round().clamp(0.0, 255.0) as u8
}

/// Communication mode (frame 85, byte 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum CommMode {
    /// The MC sends no telemetry.
    Stopped = 0,
    /// 8-bit telemetry, frames 110..150.
    LowResolution = 1,
    Capture = 2,
    /// 16-bit telemetry, frames 50..59: the mode tandem uses.
    HighResolution = 3,
}

impl CommMode {
    pub const fn from_u8(code: u8) -> Option<CommMode> {
        match code {
            0 => Some(CommMode::Stopped),
            1 => Some(CommMode::LowResolution),
            2 => Some(CommMode::Capture),
            3 => Some(CommMode::HighResolution),
            _ => None,
        }
    }
}

/// Trigger output level (frame 85, byte 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum TriggerOut {
    Low = 0,
    Pulse = 1,
    High = 2,
}

impl TriggerOut {
    pub const fn from_u8(code: u8) -> Option<TriggerOut> {
        match code {
            0 => Some(TriggerOut::Low),
            1 => Some(TriggerOut::Pulse),
            2 => Some(TriggerOut::High),
            _ => None,
        }
    }
}

/// A decoded PC → MC frame (device units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Frames 83 / 84: duty of the leg's hip, knee, ankle, % in ±100.
    Duty { leg: Leg, duty_pct: [f64; 3] },
    /// Frame 71: control type per joint, RH..LA.
    ControlType([ControlType; N_JOINTS]),
    /// Frame 85.
    CommunicationMode { mode: CommMode, trigger: TriggerOut },
    /// Frame 72: position setpoint per joint, whole degrees.
    PositionSetpoint { theta_deg: [i8; N_JOINTS] },
    /// Frame 73: torque setpoint per joint, whole Nm.
    TorqueSetpoint { tau_nm: [i8; N_JOINTS] },
}

fn frame_fixed<const N: usize>(frame_id: u16, payload: [u8; N]) -> CanFrame {
    let mut data = [0u8; 8];
    data[..N].copy_from_slice(&payload);
    CanFrame {
        id: frame_id,
        dlc: N as u8,
        data,
    }
}

fn i16x3(values: [i16; 3]) -> [u8; 6] {
    let mut out = [0u8; 6];
    for (k, v) in values.iter().enumerate() {
        out[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
    }
    out
}

fn read_i16(p: &[u8], k: usize) -> i16 {
    i16::from_le_bytes([p[2 * k], p[2 * k + 1]])
}

fn duty_id(leg: Leg) -> u16 {
    match leg {
        Leg::Right => id::RIGHT_LEG_DUTY,
        Leg::Left => id::LEFT_LEG_DUTY,
    }
}

/// Frame 83 (right: RH, RK, RA) or 84 (left: LH, LK, LA): duty % per joint,
/// saturated at ±100 %, non-finite → 0.
pub fn encode_duty(leg: Leg, duty_pct: [f64; 3]) -> CanFrame {
    frame_fixed(duty_id(leg), i16x3(duty_pct.map(duty_counts_from_pct)))
}

/// Frame 71: control type per joint, RH..LA.
pub fn encode_control_type(types: [ControlType; N_JOINTS]) -> CanFrame {
    frame_fixed(id::CONTROL_TYPE, types.map(ControlType::code))
}

/// Frame 85: communication mode and trigger output.
pub fn encode_communication_mode(mode: CommMode, trigger: TriggerOut) -> CanFrame {
    frame_fixed(id::COMMUNICATION_MODE, [mode as u8, trigger as u8])
}

/// Frame 72: position setpoint per joint in degrees, rounded and saturated
/// to int8 (the device's field cannot hold more than ±127°).
pub fn encode_position_setpoint(theta_deg: JointArray) -> CanFrame {
    frame_fixed(
        id::POSITION_SETPOINT,
        theta_deg.map(|v| int8_from_value(v) as u8),
    )
}

/// Frame 73: torque setpoint per joint in Nm, rounded and saturated to int8.
pub fn encode_torque_setpoint(tau_nm: JointArray) -> CanFrame {
    frame_fixed(
        id::TORQUE_SETPOINT,
        tau_nm.map(|v| int8_from_value(v) as u8),
    )
}

fn expect_dlc(frame: &CanFrame, expected: u8) -> Result<&[u8], FrameError> {
    if frame.dlc != expected {
        return Err(FrameError::WrongDlc {
            id: frame.id,
            expected,
            got: frame.dlc,
        });
    }
    Ok(frame.payload())
}

/// Decodes a PC → MC frame as the main controller does. Refuses a wrong
/// DLC, an id outside the command set, a duty beyond ±3600 counts, a control
/// type code the device does not define (4, > 7) or a task control (7) on
/// only some joints (the device requires all six), a mode > 3 or trigger > 2.
pub fn decode_command(frame: &CanFrame) -> Result<Command, FrameError> {
    let fid = frame.id;
    match fid {
        id::RIGHT_LEG_DUTY | id::LEFT_LEG_DUTY => {
            let p = expect_dlc(frame, 6)?;
            let mut duty_pct = [0.0; 3];
            for (k, d) in duty_pct.iter_mut().enumerate() {
                let c = read_i16(p, k);
                if c.unsigned_abs() > DUTY_MAX_COUNTS as u16 {
                    return Err(FrameError::OutOfRange {
                        id: fid,
                        byte: 2 * k as u8,
                        value: i32::from(c),
                    });
                }
                *d = duty_pct_from_counts(c);
            }
            let leg = if fid == id::RIGHT_LEG_DUTY {
                Leg::Right
            } else {
                Leg::Left
            };
            Ok(Command::Duty { leg, duty_pct })
        }
        id::CONTROL_TYPE => {
            let p = expect_dlc(frame, 6)?;
            let mut types = [ControlType::Disabled; N_JOINTS];
            for (j, t) in types.iter_mut().enumerate() {
                *t = ControlType::from_u8(p[j]).ok_or(FrameError::OutOfRange {
                    id: fid,
                    byte: j as u8,
                    value: i32::from(p[j]),
                })?;
            }
            let n_task = types.iter().filter(|&&t| t == ControlType::Task).count();
            if n_task != 0 && n_task != N_JOINTS {
                let j = types
                    .iter()
                    .position(|&t| t == ControlType::Task)
                    .unwrap_or(0);
                return Err(FrameError::OutOfRange {
                    id: fid,
                    byte: j as u8,
                    value: i32::from(ControlType::Task.code()),
                });
            }
            Ok(Command::ControlType(types))
        }
        id::COMMUNICATION_MODE => {
            let p = expect_dlc(frame, 2)?;
            let mode = CommMode::from_u8(p[0]).ok_or(FrameError::OutOfRange {
                id: fid,
                byte: 0,
                value: i32::from(p[0]),
            })?;
            let trigger = TriggerOut::from_u8(p[1]).ok_or(FrameError::OutOfRange {
                id: fid,
                byte: 1,
                value: i32::from(p[1]),
            })?;
            Ok(Command::CommunicationMode { mode, trigger })
        }
        id::POSITION_SETPOINT => {
            let p = expect_dlc(frame, 6)?;
            Ok(Command::PositionSetpoint {
                theta_deg: core::array::from_fn(|j| p[j] as i8),
            })
        }
        id::TORQUE_SETPOINT => {
            let p = expect_dlc(frame, 6)?;
            Ok(Command::TorqueSetpoint {
                tau_nm: core::array::from_fn(|j| p[j] as i8),
            })
        }
        id::JOINT_CONTROL
        | id::STIFFNESS_SETPOINT
        | id::MIN_ANGLES
        | id::ASSISTANCE
        | id::MAX_ANGLES
        | id::EXO_COMMAND
        | id::CONFIGURATION => Err(FrameError::Unsupported(fid)),
        _ => Err(FrameError::UnknownId(fid)),
    }
}

/// What a per-leg telemetry frame (50..57) carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum LegQuantity {
    /// Joint angle, deg (frames 50 / 51).
    Angle = 0,
    /// Joint velocity, deg/s (52 / 53).
    Velocity = 1,
    /// Strain-gauge joint torque, Nm (54 / 55).
    JointTorque = 2,
    /// Motor torque, Nm (56 / 57).
    MotorTorque = 3,
}

impl LegQuantity {
    pub const ALL: [LegQuantity; 4] = [
        LegQuantity::Angle,
        LegQuantity::Velocity,
        LegQuantity::JointTorque,
        LegQuantity::MotorTorque,
    ];

    /// The frame id of this quantity for `leg`: 50 + 2·quantity + leg.
    pub const fn frame_id(self, leg: Leg) -> u16 {
        id::ANGLE_RIGHT + 2 * self as u16 + leg as u16
    }
}

/// Frame 58's content: raw pressure bytes (scaling not public), battery.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FootBattery {
    /// Raw heel pressure bytes, [right, left].
    pub heel_raw: [u8; 2],
    /// Raw toe pressure bytes, [right, left].
    pub toe_raw: [u8; 2],
    /// Battery voltage, V, in 0.1 V steps, 0..=25.5 V (one byte × 10).
    pub battery_v: f64,
    /// Trigger input level byte.
    pub trigger_in: u8,
}

/// Frame 59's content.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ExoStatus {
    /// See [`exo_state`].
    pub exo_state: u8,
    /// Last command of the Bluetooth app.
    pub app_cmd: u8,
    pub trigger_counter: u8,
    /// Run time since power-on: minutes, seconds, centiseconds.
    pub run_min: u8,
    pub run_s: u8,
    pub run_cs: u8,
}

/// A decoded MC → PC frame (device units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Telemetry {
    /// Frames 50..57: hip, knee, ankle of `leg` in deg, deg/s or Nm, 0.1 steps.
    LegValues {
        quantity: LegQuantity,
        leg: Leg,
        values: [f64; 3],
    },
    /// Frame 58.
    FootBattery(FootBattery),
    /// Frame 59, the last of a set.
    Status(ExoStatus),
}

/// Frames 50..57: hip, knee, ankle of `leg` in deg, deg/s or Nm; tenths,
/// rounded, saturated at the int16 limits (±3276.7), non-finite → 0.
pub fn encode_leg_values(quantity: LegQuantity, leg: Leg, values: [f64; 3]) -> CanFrame {
    frame_fixed(quantity.frame_id(leg), i16x3(values.map(tenths_from_value)))
}

/// Frame 58: right heel, right toe, left heel, left toe, battery × 10
/// (saturated at 0..=25.5 V), trigger input.
pub fn encode_foot_battery(fb: &FootBattery) -> CanFrame {
    frame_fixed(
        id::FOOT_BATTERY,
        [
            fb.heel_raw[0],
            fb.toe_raw[0],
            fb.heel_raw[1],
            fb.toe_raw[1],
            u8_from_scaled(fb.battery_v, TELEMETRY_STEPS_PER_UNIT),
            fb.trigger_in,
        ],
    )
}

/// Frame 59: exo state, app command, trigger counter, run time min, s, cs.
pub fn encode_status(st: &ExoStatus) -> CanFrame {
    frame_fixed(
        id::STATUS,
        [
            st.exo_state,
            st.app_cmd,
            st.trigger_counter,
            st.run_min,
            st.run_s,
            st.run_cs,
        ],
    )
}

/// Decodes an MC → PC high-resolution frame. Every byte pattern of the
/// right length is valid; a wrong DLC, an unknown id, or a low-resolution /
/// configuration frame (unsupported) is refused.
pub fn decode_telemetry(frame: &CanFrame) -> Result<Telemetry, FrameError> {
    let fid = frame.id;
    match fid {
        id::ANGLE_RIGHT..=id::MOTOR_TORQUE_LEFT => {
            let p = expect_dlc(frame, 6)?;
            let k = fid - id::ANGLE_RIGHT;
            let quantity = LegQuantity::ALL[usize::from(k / 2)];
            let leg = if k & 1 == 0 { Leg::Right } else { Leg::Left };
            Ok(Telemetry::LegValues {
                quantity,
                leg,
                values: core::array::from_fn(|j| value_from_tenths(read_i16(p, j))),
            })
        }
        id::FOOT_BATTERY => {
            let p = expect_dlc(frame, 6)?;
            Ok(Telemetry::FootBattery(FootBattery {
                heel_raw: [p[0], p[2]],
                toe_raw: [p[1], p[3]],
                battery_v: f64::from(p[4]) / TELEMETRY_STEPS_PER_UNIT,
                trigger_in: p[5],
            }))
        }
        id::STATUS => {
            let p = expect_dlc(frame, 6)?;
            Ok(Telemetry::Status(ExoStatus {
                exo_state: p[0],
                app_cmd: p[1],
                trigger_counter: p[2],
                run_min: p[3],
                run_s: p[4],
                run_cs: p[5],
            }))
        }
        id::CONFIGURATION_RESPONSE => Err(FrameError::Unsupported(fid)),
        _ if id::LOW_RES.contains(&fid) => Err(FrameError::Unsupported(fid)),
        _ => Err(FrameError::UnknownId(fid)),
    }
}

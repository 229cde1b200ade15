//! PC side: collects the high-resolution frames 50..58 and yields one
//! [`TelemetrySet`] in SI units when frame 59 (the last of a set) arrives.
use crate::codec::{LegQuantity, Telemetry, decode_telemetry};
use crate::frame::{CanFrame, FrameError, id};
use tandem_contract::{ALL_JOINTS, JointArray, Leg};

/// One telemetry set in SI units (device → SI: deg → rad, deg/s → rad/s).
///
/// A value whose frame did not arrive in this set holds the last received
/// value (0 before the first); `fresh_mask` and `foot_fresh` say what is new.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TelemetrySet {
    /// Joint angles, rad, flexion / dorsiflexion positive, 0.1° steps.
    pub theta_rad: JointArray,
    /// Joint velocities, rad/s, 0.1 °/s steps.
    pub omega_rad_s: JointArray,
    /// Strain-gauge joint torques, Nm, 0.1 Nm steps.
    pub tau_joint_nm: JointArray,
    /// Motor torques, Nm, 0.1 Nm steps.
    pub tau_motor_nm: JointArray,
    /// Raw heel pressure bytes, [right, left] (scaling not public).
    pub heel_raw: [u8; 2],
    /// Raw toe pressure bytes, [right, left].
    pub toe_raw: [u8; 2],
    /// Battery voltage, V, 0.1 V steps.
    pub battery_v: f64,
    /// Exo state byte of frame 59 (see [`crate::codec::exo_state`]).
    pub exo_state: u8,
    /// Bit i set: joint i's angle, velocity, joint and motor torque all
    /// arrived in this set (a leg's four frames carry its three joints, so
    /// bits come in leg triples: 0b000_111 right, 0b111_000 left).
    pub fresh_mask: u8,
    /// Frame 58 (foot sensors, battery) arrived in this set.
    pub foot_fresh: bool,
}

impl TelemetrySet {
    /// Every joint and the foot frame are fresh.
    pub fn is_complete(&self) -> bool {
        self.fresh_mask == ALL_JOINTS && self.foot_fresh
    }
}

/// What the assembler saw besides complete sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TelemetryCounters {
    /// Sets yielded (frames 59 received).
    pub sets: u64,
    /// Sets yielded with some joint or the foot frame missing.
    pub incomplete_sets: u64,
    /// Frames of a telemetry id with a wrong DLC.
    pub malformed: u64,
    /// Frames with an id that is not high-resolution telemetry.
    pub unknown_id: u64,
    /// A frame that arrived twice within one set (the later one wins).
    pub duplicates: u64,
    /// Well-formed frames carrying a value no joint can have (see
    /// [`PLAUSIBLE`]): ignored, so the leg is not fresh in that set.
    pub implausible: u64,
}

/// Physical bounds of the telemetry, in device units; a value beyond is a
/// sensor or encoding fault, not a state of the leg. They lie well outside
/// what the device can do (ROM within ±105°, actuator peak 152 Nm: docs/exo-h3.md),
/// so a real excursion past the ROM still reaches can-io's ROM stop.
pub struct Plausible {
    /// |angle|, degrees: half a turn.
    pub angle_deg: f64,
    /// |velocity|, degrees/s: twice a sprint's peak knee speed.
    pub velocity_deg_s: f64,
    /// |joint or motor torque|, Nm: above the actuator's 152 Nm peak.
    pub torque_nm: f64,
}

/// The bounds the assembler applies.
pub const PLAUSIBLE: Plausible = Plausible {
    angle_deg: 180.0,
    velocity_deg_s: 2000.0,
    torque_nm: 250.0,
};

/// Collects frames 50..58 into a set; frame 59 closes it. Allocation-free.
#[derive(Debug, Clone, Default)]
pub struct TelemetryAssembler {
    current: TelemetrySet,
    /// Bit k: frame 50 + k arrived since the last frame 59.
    arrived: u16,
    pub counters: TelemetryCounters,
}

/// Frames 50, 52, 54, 56 (right) / 51, 53, 55, 57 (left) relative to 50.
const RIGHT_FRAMES: u16 = 0b0101_0101;
const LEFT_FRAMES: u16 = 0b1010_1010;
const FOOT_FRAME: u16 = 1 << (id::FOOT_BATTERY - id::ANGLE_RIGHT);

impl TelemetryAssembler {
    pub fn new() -> TelemetryAssembler {
        TelemetryAssembler::default()
    }

    /// Feeds one received frame; returns the set when `frame` is frame 59.
    /// Malformed or foreign frames are counted and ignored.
    pub fn push(&mut self, frame: &CanFrame) -> Option<TelemetrySet> {
        let t = match decode_telemetry(frame) {
            Ok(t) => t,
            Err(FrameError::UnknownId(_) | FrameError::Unsupported(_)) => {
                self.counters.unknown_id += 1;
                return None;
            }
            Err(_) => {
                self.counters.malformed += 1;
                return None;
            }
        };
        if let Telemetry::Status(st) = t {
            return Some(self.close(st.exo_state));
        }
        if !plausible(&t) {
            self.counters.implausible += 1;
            return None;
        }
        let bit = 1u16 << (frame.id - id::ANGLE_RIGHT);
        if self.arrived & bit != 0 {
            self.counters.duplicates += 1;
        }
        self.arrived |= bit;
        match t {
            Telemetry::LegValues {
                quantity,
                leg,
                values,
            } => {
                let base = leg as usize * 3;
                let target = match quantity {
                    LegQuantity::Angle => &mut self.current.theta_rad,
                    LegQuantity::Velocity => &mut self.current.omega_rad_s,
                    LegQuantity::JointTorque => &mut self.current.tau_joint_nm,
                    LegQuantity::MotorTorque => &mut self.current.tau_motor_nm,
                };
                let to_si = match quantity {
                    LegQuantity::Angle | LegQuantity::Velocity => f64::to_radians,
                    LegQuantity::JointTorque | LegQuantity::MotorTorque => |v: f64| v,
                };
                for (k, v) in values.iter().enumerate() {
                    target[base + k] = to_si(*v);
                }
            }
            Telemetry::FootBattery(fb) => {
                self.current.heel_raw = fb.heel_raw;
                self.current.toe_raw = fb.toe_raw;
                self.current.battery_v = fb.battery_v;
            }
            Telemetry::Status(_) => {}
        }
        None
    }

    fn close(&mut self, exo_state: u8) -> TelemetrySet {
        let leg_fresh = |leg: Leg| {
            let frames = if leg == Leg::Right {
                RIGHT_FRAMES
            } else {
                LEFT_FRAMES
            };
            self.arrived & frames == frames
        };
        let mut mask = 0u8;
        if leg_fresh(Leg::Right) {
            mask |= 0b000_111;
        }
        if leg_fresh(Leg::Left) {
            mask |= 0b111_000;
        }
        self.current.fresh_mask = mask;
        self.current.foot_fresh = self.arrived & FOOT_FRAME != 0;
        self.current.exo_state = exo_state;
        self.arrived = 0;
        self.counters.sets += 1;
        if !self.current.is_complete() {
            self.counters.incomplete_sets += 1;
        }
        self.current
    }
}

/// Every value of a leg frame within [`PLAUSIBLE`]; other frames pass.
fn plausible(t: &Telemetry) -> bool {
    let Telemetry::LegValues {
        quantity, values, ..
    } = t
    else {
        return true;
    };
    let bound = match quantity {
        LegQuantity::Angle => PLAUSIBLE.angle_deg,
        LegQuantity::Velocity => PLAUSIBLE.velocity_deg_s,
        LegQuantity::JointTorque | LegQuantity::MotorTorque => PLAUSIBLE.torque_nm,
    };
    values.iter().all(|v| v.abs() <= bound)
}

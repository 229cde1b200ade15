//! The CAN frame and the errors of building or decoding one.
use core::fmt;

/// Largest standard (11-bit) identifier; the Exo-H3 uses standard IDs only.
pub const MAX_STANDARD_ID: u16 = 0x7FF;
/// Classic CAN carries at most 8 data bytes.
pub const MAX_DLC: u8 = 8;

/// Frame identifiers of the Exo-H3 protocol (docs/exo-h3.md), decimal as in the
/// vendor's driver.
pub mod id {
    /// PC → MC, per-joint control (layout not public; not decoded).
    pub const JOINT_CONTROL: u16 = 70;
    /// PC → MC, control type per joint, DLC 6.
    pub const CONTROL_TYPE: u16 = 71;
    /// PC → MC, position setpoint per joint, int8 degrees, DLC 6.
    pub const POSITION_SETPOINT: u16 = 72;
    /// PC → MC, torque setpoint per joint, int8 Nm, DLC 6.
    pub const TORQUE_SETPOINT: u16 = 73;
    /// PC → MC, stiffness setpoint per joint, % (not decoded).
    pub const STIFFNESS_SETPOINT: u16 = 74;
    /// PC → MC, minimum angles, int8 degrees (not decoded).
    pub const MIN_ANGLES: u16 = 75;
    /// PC → MC, assistance, % (not decoded).
    pub const ASSISTANCE: u16 = 76;
    /// PC → MC, maximum angles, int8 degrees (not decoded).
    pub const MAX_ANGLES: u16 = 80;
    /// PC → MC, task-controller command (not decoded).
    pub const EXO_COMMAND: u16 = 81;
    /// PC → MC, gain configuration, DLC 8 (not decoded).
    pub const CONFIGURATION: u16 = 82;
    /// PC → MC, duty of RH, RK, RA: 3 × int16 LE, % × 36.
    pub const RIGHT_LEG_DUTY: u16 = 83;
    /// PC → MC, duty of LH, LK, LA.
    pub const LEFT_LEG_DUTY: u16 = 84;
    /// PC → MC, communication mode and trigger out.
    pub const COMMUNICATION_MODE: u16 = 85;

    /// MC → PC, right / left joint angles, 3 × int16 LE, 0.1 deg.
    pub const ANGLE_RIGHT: u16 = 50;
    pub const ANGLE_LEFT: u16 = 51;
    /// MC → PC, right / left joint velocities, 0.1 deg/s.
    pub const VELOCITY_RIGHT: u16 = 52;
    pub const VELOCITY_LEFT: u16 = 53;
    /// MC → PC, right / left strain-gauge joint torques, 0.1 Nm.
    pub const JOINT_TORQUE_RIGHT: u16 = 54;
    pub const JOINT_TORQUE_LEFT: u16 = 55;
    /// MC → PC, right / left motor torques, 0.1 Nm.
    pub const MOTOR_TORQUE_RIGHT: u16 = 56;
    pub const MOTOR_TORQUE_LEFT: u16 = 57;
    /// MC → PC, foot pressure bytes, battery × 10, trigger input.
    pub const FOOT_BATTERY: u16 = 58;
    /// MC → PC, exo state, app command, trigger counter, run time; the last
    /// frame of a high-resolution set.
    pub const STATUS: u16 = 59;

    /// MC → PC, configuration response (not decoded).
    pub const CONFIGURATION_RESPONSE: u16 = 100;
    /// MC → PC, low-resolution (mode 1) frames, int8 per joint (not decoded).
    pub const LOW_RES: [u16; 5] = [110, 120, 130, 140, 150];
}

/// One classic CAN frame with a standard identifier.
///
/// Bytes past `dlc` are zero when built with [`CanFrame::new`]. The fields
/// are public so a bus backend can fill them; every reader in this crate
/// tolerates `id > 0x7FF` and `dlc > 8` (decoders refuse them, never panic).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct CanFrame {
    /// 11-bit identifier, 0..=0x7FF.
    pub id: u16,
    /// Data length code, 0..=8.
    pub dlc: u8,
    /// Payload; only the first `dlc` bytes are meaningful.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A frame with `payload` (at most 8 bytes) under standard identifier `id`.
    pub fn new(id: u16, payload: &[u8]) -> Result<CanFrame, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::InvalidId(id));
        }
        if payload.len() > usize::from(MAX_DLC) {
            return Err(FrameError::PayloadTooLong {
                id,
                len: payload.len(),
            });
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Ok(CanFrame {
            id,
            dlc: payload.len() as u8,
            data,
        })
    }

    /// The meaningful bytes (`dlc` clamped to 8).
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.dlc.min(MAX_DLC))]
    }
}

/// Why a frame could not be built or decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Identifier beyond 11 bits.
    InvalidId(u16),
    /// More than 8 payload bytes.
    PayloadTooLong { id: u16, len: usize },
    /// The identifier is known but the length is not the protocol's.
    WrongDlc { id: u16, expected: u8, got: u8 },
    /// Not an identifier of this direction of the protocol.
    UnknownId(u16),
    /// A protocol identifier whose layout this codec does not decode (not
    /// public, or a mode tandem does not use: low resolution, gains).
    Unsupported(u16),
    /// A field holds a value the protocol does not define; `byte` is the
    /// field's first byte offset, `value` the raw field value.
    OutOfRange { id: u16, byte: u8, value: i32 },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FrameError::InvalidId(id) => write!(
                f,
                "CAN id {id:#x} exceeds 11 bits: the Exo-H3 uses standard ids 0..=0x7FF"
            ),
            FrameError::PayloadTooLong { id, len } => write!(
                f,
                "CAN frame {id} with {len} bytes: classic CAN carries at most 8, split the payload"
            ),
            FrameError::WrongDlc { id, expected, got } => write!(
                f,
                "CAN frame {id} has DLC {got}, the Exo-H3 protocol expects {expected}: check the sender's frame layout (docs/exo-h3.md)"
            ),
            FrameError::UnknownId(id) => write!(
                f,
                "CAN id {id} is not part of the Exo-H3 protocol in this direction: check the bus wiring and which frames go on which bus"
            ),
            FrameError::Unsupported(id) => write!(
                f,
                "CAN frame {id} is an Exo-H3 frame tandem does not decode: use high-resolution mode (3) and open-loop control"
            ),
            FrameError::OutOfRange { id, byte, value } => write!(
                f,
                "CAN frame {id} byte {byte} holds {value}, outside the Exo-H3's defined values: fix the sender's encoding (docs/exo-h3.md)"
            ),
        }
    }
}

impl std::error::Error for FrameError {}

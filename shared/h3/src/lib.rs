//! The Exo-H3's external CAN protocol (`docs/exo-h3.md`): frames,
//! the codec between device units and values, the PC-side telemetry
//! assembler, and the bus abstraction with an in-process bus.
//!
//! Device units (degrees, tenths, ×36 duty counts, raw pressure bytes) exist
//! only in this crate's frame-level functions; [`TelemetrySet`] hands SI
//! values (rad, rad/s, Nm) to the rest of tandem. Joint order and sign
//! convention are the device's own and the contract's: RH, RK, RA, LH, LK,
//! LA; flexion and dorsiflexion positive.
//!
//! Quantization: every encoder rounds to the nearest step (ties away from
//! zero), saturates at the field's limits, and writes 0 for a non-finite
//! input, so NaN never reaches the wire.
pub mod assembler;
pub mod bus;
pub mod codec;
pub mod frame;

pub use assembler::{PLAUSIBLE, Plausible, TelemetryAssembler, TelemetryCounters, TelemetrySet};
pub use bus::{BusError, BusHealth, BusState, CanBus, MemoryBus, WireCounters, memory_bus_pair};
pub use codec::{
    CommMode, Command, ExoStatus, FootBattery, LegQuantity, Telemetry, TriggerOut, decode_command,
    decode_telemetry, encode_communication_mode, encode_control_type, encode_duty,
    encode_foot_battery, encode_leg_values, encode_position_setpoint, encode_status,
    encode_torque_setpoint,
};
pub use frame::{CanFrame, FrameError, id};
pub use tandem_contract::codes::ControlType;

#[cfg(test)]
mod tests;

//! Pure control code of tandem (paper, Methods). No IPC, no allocation per step:
//! every `step` here runs unchanged in the realtime services, in lockstep
//! simulation and in unit tests.
pub mod impedance;
pub mod imu;
pub mod safety;
pub mod selector;
pub mod stages;
pub mod virtual_teacher;
pub mod wecc;

pub use tandem_contract::{Joint, JointArray, JointKind, Leg, N_JOINTS};

/// Period of the 100 Hz control cycle, s.
pub const DT_CONTROL_S: f64 = tandem_contract::timing::CYCLE_S;

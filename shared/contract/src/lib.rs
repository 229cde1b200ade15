//! The wire contract of tandem. Nothing else defines wire types.
pub mod joint;

pub use joint::{Joint, JointArray, JointKind, Leg, N_JOINTS};

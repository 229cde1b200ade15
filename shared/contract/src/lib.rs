//! The wire contract of tandem: fixed-size samples, their topics, the codes
//! they carry, the layout version, and the joint order and sign convention.
//! Nothing else defines wire types.
pub mod codes;
pub mod joint;
pub mod layout;
pub mod sample;
pub mod timing;
pub mod topic;

pub use joint::{ALL_JOINTS, Joint, JointArray, JointKind, JointMask, Leg, N_JOINTS};

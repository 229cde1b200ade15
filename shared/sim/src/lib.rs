//! The simulator: an Exo-H3 main controller on a CAN bus, the plant (motors,
//! gears, links), the student's legs inside it, and a teacher in an IMU suit.
//! Fixed-step, deterministic for a seed; runs in lockstep or in realtime.
pub mod device;
pub mod gait;
pub mod mc;
pub mod plant;
pub mod rhythm;
pub mod rng;
pub mod student;
pub mod teacher;

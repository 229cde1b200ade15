//! The lab side of `tandem`: the paper's protocols in lockstep simulation
//! (`experiment`, `virtual-teacher`), the analysis of recordings
//! (`analyze`, `record recover`), the paper comparison and its figures, the
//! latency audit (which runs the pipeline through the supervisor's
//! `tandem run`, and can send it the simulated teacher over the lab's
//! transports), and the tools around Z(s) (`bode`, `filter`, `gravity`).
pub mod analyze;
pub mod audit;
pub mod bode;
pub mod experiment;
pub mod figures;
pub mod filter;
pub mod gravity;
pub mod paper;
pub mod record;
pub mod sweep;
pub mod teacher_transport;

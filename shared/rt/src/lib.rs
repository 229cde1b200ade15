//! Realtime helpers shared by the services and their tests: the monotonic
//! clock and absolute-time sleep, the realtime setup of a process
//! (SCHED_FIFO, CPU pinning, locked and prefaulted memory), latency
//! histograms that never allocate in the loop, allocation counting, and the
//! loop counters each service writes at exit.
pub mod alloc_count;
pub mod clock;
pub mod counters;
pub mod latency;
pub mod pool;
pub mod setup;

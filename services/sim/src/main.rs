//! `tandem-sim`: the simulated Exo-H3 with its wearer and the teacher's IMU
//! suit, in real time (docs/services.md).
//!
//! Inputs: the simulated bus (the PC's frames). Outputs: the simulated bus
//! (telemetry), `imu_raw`, `status`. `--bus socketcan` puts the emulated
//! main controller on the config's `[[can.bus]]` interfaces instead of
//! shared memory.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_sim_service::SimService>()
}

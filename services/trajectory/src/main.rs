//! tandem-trajectory: wait on `joint_state`, step the selector and the ROM
//! clamp, publish `reference` (docs/architecture.md, row "trajectory").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_trajectory::TrajectoryService>()
}

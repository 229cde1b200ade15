//! tandem-wecc: wait on `interaction_torque` with the cycle's deadline,
//! guard and WECC, publish `drive_command` (docs/architecture.md, row "wecc").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_wecc::Wecc>()
}

//! tandem-controller-pd: wait on `reference`, PD on θ_e, publish
//! `interaction_torque` as controller `pd`.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use tandem_controller_pd::Pd;
use tandem_service::controller::Controller;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<Controller<Pd>>()
}

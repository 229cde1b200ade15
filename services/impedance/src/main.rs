//! tandem-impedance: wait on `reference`, step Z(s), publish
//! `interaction_torque` as controller `impedance` (docs/architecture.md, row "impedance").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use tandem_impedance::ImpedanceService;
use tandem_service::controller::Controller;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<Controller<ImpedanceService>>()
}

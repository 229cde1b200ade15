//! tandem-impedance: wait on `reference`, step Z(s), publish
//! `interaction_torque` as controller `impedance` (architecture row "impedance").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;

use tandem_contract::codes::ServiceId;
use tandem_impedance::ImpedanceService;
use tandem_service::Shell;
use tandem_service::controller::serve;

fn main() -> ExitCode {
    serve(|| {
        let shell = Shell::start("impedance", ServiceId::Impedance)?;
        let service =
            ImpedanceService::new(shell.config.clone()).map_err(|e| format!("impedance: {e}"))?;
        Ok((shell, service))
    })
}

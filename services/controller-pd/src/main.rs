//! tandem-controller-pd: wait on `reference`, PD on θ_e, publish
//! `interaction_torque` as controller `pd`.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;

use tandem_contract::codes::ServiceId;
use tandem_controller_pd::{Pd, PdGains};
use tandem_service::Shell;
use tandem_service::controller::serve;

fn main() -> ExitCode {
    serve(|| {
        // The gains first: a typo in the environment is refused before the
        // shell takes the realtime plan and the node.
        let gains = PdGains::from_env().map_err(|e| format!("controller-pd: {e}"))?;
        let shell = Shell::start("controller-pd", ServiceId::Controller)?;
        Ok((shell, Pd::new(gains)))
    })
}

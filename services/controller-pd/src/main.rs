//! tandem-controller-pd: wait on `reference`, PD on θ_e, publish
//! `interaction_torque` as controller `pd`.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_controller_pd::{Pd, PdGains, Ports};
use tandem_rt::clock::monotonic_ns;
use tandem_service::Shell;

/// Wake at least this often without `reference`, so status and commands keep flowing.
const IDLE_WAIT: Duration = Duration::from_millis(50);

fn start() -> Result<(Shell, Ports, Pd), String> {
    let gains = PdGains::from_env().map_err(|e| format!("controller-pd: {e}"))?;
    let shell = Shell::start("controller-pd", ServiceId::Controller)?;
    let ports = Ports::open(&shell.ipc).map_err(|e| format!("controller-pd: {e}"))?;
    Ok((shell, ports, Pd::new(gains)))
}

fn main() -> ExitCode {
    let (mut shell, ports, mut pd) = match start() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        ports.reference.wait(IDLE_WAIT);
        let (n, latency) = pd.run_once(&ports, monotonic_ns);
        let now = monotonic_ns();
        if let Some(ns) = latency {
            shell.stage_latency.record_ns(ns);
        }
        shell.poll_commands(|_| {});
        pd.fill_status(shell.status_mut());
        if n > 0 {
            shell.set_state(ServiceState::Active, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}

//! tandem-impedance: wait on `reference`, step Z(s), publish
//! `interaction_torque` as controller `impedance` (architecture row "impedance").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_impedance::{ImpedanceService, Ports};
use tandem_rt::clock::monotonic_ns;
use tandem_service::Shell;

/// Wake at least this often without `reference`, so status and commands keep flowing.
const IDLE_WAIT: Duration = Duration::from_millis(50);

fn start() -> Result<(Shell, Ports, ImpedanceService), String> {
    let shell = Shell::start("impedance", ServiceId::Impedance)?;
    let service =
        ImpedanceService::new(shell.config.clone()).map_err(|e| format!("impedance: {e}"))?;
    let ports = Ports::open(&shell.ipc).map_err(|e| format!("impedance: {e}"))?;
    Ok((shell, ports, service))
}

fn main() -> ExitCode {
    let (mut shell, ports, mut z) = match start() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        ports.reference.wait(IDLE_WAIT);
        let (n, latency) = z.run_once(&ports, monotonic_ns);
        let now = monotonic_ns();
        if let Some(ns) = latency {
            shell.stage_latency.record_ns(ns);
        }
        shell.poll_commands(|c| z.on_command(c));
        z.fill_status(shell.status_mut());
        if n > 0 {
            shell.set_state(ServiceState::Active, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}

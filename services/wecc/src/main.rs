//! tandem-wecc: wait on `interaction_torque` with the cycle's deadline,
//! guard and WECC, publish `drive_command` (architecture row "wecc").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_rt::clock::monotonic_ns;
use tandem_service::Shell;
use tandem_wecc::{Ports, Rendered, WeccService};

/// Between cycles wecc also polls `joint_state` this often: a cycle whose
/// controller is gone must still be noticed and rendered.
const IDLE_WAIT: Duration = Duration::from_millis(1);

fn start() -> Result<(Shell, Ports, WeccService), String> {
    let shell = Shell::start("wecc", ServiceId::Wecc)?;
    let stage = shell
        .config
        .wecc_stage()
        .map_err(|e| format!("wecc: {e}"))?;
    let ports = Ports::open(&shell.ipc).map_err(|e| format!("wecc: {e}"))?;
    Ok((shell, ports, WeccService::new(stage)))
}

fn main() -> ExitCode {
    let (mut shell, ports, mut wecc) = match start() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        let wait = wecc
            .until_deadline_ns(monotonic_ns())
            .map(|ns| Duration::from_nanos(ns.max(50_000)))
            .unwrap_or(IDLE_WAIT)
            .min(IDLE_WAIT);
        ports.torque.wait(wait);
        let (n, latency) = wecc.run_once(&ports, monotonic_ns);
        let now = monotonic_ns();
        if let Some(ns) = latency {
            shell.stage_latency.record_ns(ns);
        }
        shell.poll_commands(|c| wecc.on_command(c));
        wecc.fill_status(shell.status_mut());
        if n > 0 {
            let state = match wecc.last_rendered() {
                Some(Rendered::Degraded) => ServiceState::Degraded,
                _ => ServiceState::Active,
            };
            shell.set_state(state, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}

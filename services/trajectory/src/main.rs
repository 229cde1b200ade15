//! tandem-trajectory: wait on `joint_state`, step the selector and the ROM
//! clamp, publish `reference` (architecture row "trajectory").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_rt::clock::monotonic_ns;
use tandem_service::Shell;
use tandem_trajectory::{Ports, Trajectory, VIRTUAL_TEACHER_ENV};

/// Wake at least this often without `joint_state`, so status and commands keep flowing.
const IDLE_WAIT: Duration = Duration::from_millis(50);

fn start() -> Result<(Shell, Ports, Trajectory), String> {
    let shell = Shell::start("trajectory", ServiceId::Trajectory)?;
    let mut stage = shell.config.trajectory_stage()?;
    if let Ok(path) = std::env::var(VIRTUAL_TEACHER_ENV) {
        let text = std::fs::read_to_string(&path).map_err(|e| {
            format!("trajectory: cannot read {VIRTUAL_TEACHER_ENV}={path}: {e}; give a file written by `tandem virtual-teacher`")
        })?;
        let vt = tandem_lockstep::virtual_teacher::read(&text)
            .map_err(|e| format!("trajectory: {VIRTUAL_TEACHER_ENV}={path}: {e}"))?;
        stage.selector_mut().set_virtual_teacher(vt);
    }
    let ports = Ports::open(&shell.ipc).map_err(|e| format!("trajectory: {e}"))?;
    Ok((shell, ports, Trajectory::new(stage)))
}

fn main() -> ExitCode {
    let (mut shell, ports, mut traj) = match start() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        ports.joint_state.wait(IDLE_WAIT);
        let (n, latency) = traj.run_once(&ports, monotonic_ns);
        let now = monotonic_ns();
        if let Some(ns) = latency {
            shell.stage_latency.record_ns(ns);
        }
        shell.poll_commands(|c| traj.on_command(c));
        traj.fill_status(shell.status_mut());
        if n > 0 {
            shell.set_state(ServiceState::Active, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}

//! `tandem-sim`: the simulated Exo-H3 with its wearer and the teacher's IMU
//! suit, in real time (docs/services.md).
//!
//! Inputs: the simulated bus (the PC's frames). Outputs: the simulated bus
//! (telemetry), `imu_raw`, `status`. `--bus socketcan` puts the emulated
//! main controller on the config's `[[can.bus]]` interfaces instead of
//! shared memory.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;

use tandem_contract::codes::ServiceId;
use tandem_rt::clock::{Schedule, monotonic_ns};
use tandem_service::Shell;
use tandem_sim_service::{EXTRA_ARGS, SimBus, SimOptions, Simulator, TICK_NS, open_bus};

fn main() -> ExitCode {
    tandem_service::exit(run())
}

fn run() -> Result<(), String> {
    let (mut shell, args) = Shell::start_with_args("sim", ServiceId::Sim, EXTRA_ARGS)?;
    let options = SimOptions::from_args(&args)?;
    let start = monotonic_ns();
    let bus = open_bus(
        SimBus::from_arg("sim", args.get("--bus"))?,
        &shell.ipc,
        &shell.config,
    )?;
    let mut sim = Simulator::with_bus(&shell.config, &options, &shell.ipc, start, bus)?;
    let mut schedule = Schedule::new(start, TICK_NS);

    while !shell.stopping() {
        let wake = schedule.wait();
        shell.poll_commands(|_| {});
        sim.tick(&wake);
        shell.stage_latency.record_ns(wake.lateness_ns());
        sim.fill_status(shell.status_mut());
        shell.set_state(sim.state(), wake.woke_ns);
        shell.maybe_publish_status(wake.woke_ns);
    }
    shell.finish();
    Ok(())
}

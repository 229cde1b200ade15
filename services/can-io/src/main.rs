//! `tandem-can-io`: the exoskeleton's CAN bus ↔ the control chain, 1 kHz,
//! the clock master of the pipeline (docs/services.md).
//!
//! Inputs: the bus (telemetry), `drive_command`, `operator_command`.
//! Outputs: the bus (mode, control type, duty), `joint_state`, `status`.
//!
//! Options: `--bus shm|socketcan` (default shm: the simulator's shared
//! memory; socketcan: the config's `[[can.bus]]` interfaces), and
//! `--motors-disabled true` (control type 0 only, never a duty frame).
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;

use tandem_can_io::{Backend, CanIoLoop, Ports, TICK_NS, motors_disabled_arg, open_bus};
use tandem_canio::CanIo;
use tandem_contract::codes::ServiceId;
use tandem_lockstep::canio_params;
use tandem_rt::clock::{Schedule, monotonic_ns};
use tandem_rt::latency::LatencyHistogram;
use tandem_rt::setup::page_faults;
use tandem_service::Shell;

/// Directory for the percentile files written at exit, when set.
const HGRM_DIR_ENV: &str = "TANDEM_HGRM_DIR";

fn main() -> ExitCode {
    tandem_service::exit(run())
}

fn run() -> Result<(), String> {
    let (mut shell, args) =
        Shell::start_with_args("can-io", ServiceId::CanIo, &["--bus", "--motors-disabled"])?;
    let e = |e: tandem_ipc::IpcError| format!("can-io: {e}");
    let backend = Backend::from_arg("can-io", args.get("--bus"))?;
    let motors_disabled = motors_disabled_arg(args.get("--motors-disabled"))?;
    let bus = open_bus(backend, &shell.ipc, &shell.config)?;
    let ports = Ports::open(&shell.ipc).map_err(e)?;
    let mut canio = CanIo::new(canio_params(&shell.config));
    canio.set_bus_error_hold_s(shell.config.can.bus_error_hold_ms * 1e-3);
    canio.set_motors_disabled(motors_disabled);
    if motors_disabled {
        eprintln!("can-io: motors disabled: control type 0 only, no duty frames");
    }
    let start = monotonic_ns();
    let mut lp = CanIoLoop::new(canio, bus, ports, start);
    let mut schedule = Schedule::new(start, TICK_NS);
    // Faults taken before the loop (mapping, prefaulting) are start-up cost;
    // the audit wants those of the loop alone.
    let faults_at_start = page_faults();

    while !shell.stopping() {
        let wake = schedule.wait();
        shell.poll_commands(|c| lp.on_operator(c));
        lp.tick(&wake, &mut shell.stage_latency);
        lp.fill_status(shell.status_mut());
        shell.set_state(lp.state(), wake.woke_ns);
        shell.maybe_publish_status(wake.woke_ns);
    }

    lp.stop_safely(monotonic_ns());
    lp.fill_status(shell.status_mut());
    shell.finish();
    let faults_at_end = page_faults();
    summary("chain latency", &shell.stage_latency);
    summary("tick lateness", &lp.tick_lateness);
    summary("command taken after cycle start", &lp.since_cycle_start);
    eprintln!("can-io: {}", lp.bus_summary());
    if let Ok(dir) = std::env::var(HGRM_DIR_ENV) {
        let dir = std::path::Path::new(&dir);
        let counts = counts_json(&lp, &shell.stage_latency, faults_at_start, faults_at_end);
        let cycle = lp.since_cycle_start.hgrm();
        for (file, text) in [
            ("chain_latency.hgrm", shell.stage_latency.hgrm()),
            ("tick_lateness.hgrm", lp.tick_lateness.hgrm()),
            ("cycle_latency.hgrm", cycle),
            ("can_io.json", counts),
        ] {
            let path = dir.join(file);
            if let Err(err) = std::fs::write(&path, text) {
                eprintln!(
                    "can-io: cannot write {} ({err}); check that {HGRM_DIR_ENV} names a writable directory",
                    path.display()
                );
            }
        }
    }
    Ok(())
}

/// Cycles whose command was taken more than one control period after the
/// cycle's scheduled start: the 100 Hz deadline (architecture, "Timing").
fn deadline_misses(since_cycle_start: &LatencyHistogram) -> u64 {
    since_cycle_start
        .histogram()
        .count_between(DEADLINE_NS + 1, u64::MAX)
}

/// One period of the 100 Hz chain, ns.
const DEADLINE_NS: u64 = 10 * TICK_NS;

/// The counters the audit reads next to the percentile files (one JSON
/// object; page faults of the loop alone, from getrusage).
fn counts_json(
    lp: &CanIoLoop,
    chain: &LatencyHistogram,
    (maj0, min0): (u64, u64),
    (maj1, min1): (u64, u64),
) -> String {
    format!(
        "{{\"ticks\": {}, \"cycles\": {}, \"commands\": {}, \"missed_ticks\": {}, \"deadline_misses\": {}, \"foreign_commands\": {}, \"major_page_faults\": {}, \"minor_page_faults\": {}}}\n",
        lp.tick_lateness.histogram().len(),
        lp.canio.counters.cycles,
        chain.histogram().len(),
        lp.counters.missed_ticks,
        deadline_misses(&lp.since_cycle_start),
        lp.counters.foreign_commands,
        maj1.saturating_sub(maj0),
        min1.saturating_sub(min0),
    )
}

fn summary(what: &str, h: &LatencyHistogram) {
    let p = h.percentiles();
    eprintln!(
        "can-io: {what}: n {} p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, p99.99 {:.1} µs, max {:.1} µs",
        p.count, p.p50_us, p.p99_us, p.p999_us, p.p9999_us, p.max_us
    );
}

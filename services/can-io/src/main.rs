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

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_can_io::CanIoService>()
}

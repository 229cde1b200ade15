//! The loop of a controller service, the same for every law: wait on
//! `tandem/reference`, answer each one in order with a
//! `tandem/interaction_torque` stamped [`Stage::Controller`], keep status
//! and operator commands flowing. The built-in impedance service and the
//! plug-in controllers differ only in their [`TorqueLaw`].
use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::ServiceState;
use tandem_contract::sample::{InteractionTorque, OperatorCommand, Reference, Stage, Status};
use tandem_ipc::{Ipc, IpcError, Pub, Sub};
use tandem_rt::clock::monotonic_ns;

use crate::Shell;

/// Wake at least this often without `reference`, so status and commands keep flowing.
pub const IDLE_WAIT: Duration = Duration::from_millis(50);

/// A control law: one reference in, its torque out.
pub trait TorqueLaw {
    /// The torque for `r` (header copied, not yet stamped). Called for
    /// every reference in order: a law with state (a filter, a derivative)
    /// needs each cycle. Runs in the loop: must not allocate, lock or log.
    fn torque(&mut self, r: &Reference) -> InteractionTorque;

    /// An operator command; the default ignores every kind.
    fn on_command(&mut self, _c: &OperatorCommand) {}

    /// Writes the law's counters (cycles, rejected inputs, faults) into the
    /// service's status.
    fn fill_status(&self, s: &mut Status);
}

/// The ports the loop body uses, opened once at start.
pub struct Ports {
    pub reference: Sub<Reference>,
    pub torque: Pub<InteractionTorque>,
}

impl Ports {
    pub fn open(ipc: &Ipc) -> Result<Ports, IpcError> {
        Ok(Ports {
            reference: ipc.subscriber(&tandem_contract::topic::REFERENCE)?,
            torque: ipc.publisher(&tandem_contract::topic::INTERACTION_TORQUE)?,
        })
    }
}

/// The loop body: answers every queued reference with `law`, stamping
/// [`Stage::Controller`] at `clock()` (ns). Returns how many were published
/// and the newest one's latency from its cycle start, ns.
pub fn run_once(
    law: &mut impl TorqueLaw,
    ports: &Ports,
    clock: impl Fn() -> u64,
) -> (u32, Option<u64>) {
    let mut n = 0;
    let mut latency = None;
    while let Some(r) = ports.reference.next() {
        let mut t = law.torque(&r);
        let now = clock();
        t.header.stamp(Stage::Controller, now);
        if ports.torque.publish(t).is_ok() {
            n += 1;
            latency = Some(now.saturating_sub(t.header.cycle_start_ns));
        }
    }
    (n, latency)
}

/// A controller service's `main`: `start` builds the shell and the law
/// (its error is printed as one line and the process exits with failure),
/// then the ports are opened and the loop runs until the shell stops.
pub fn serve<L: TorqueLaw>(start: impl FnOnce() -> Result<(Shell, L), String>) -> ExitCode {
    let started = start().and_then(|(shell, law)| {
        let ports = Ports::open(&shell.ipc).map_err(|e| format!("{}: {e}", shell.name))?;
        Ok((shell, ports, law))
    });
    let (mut shell, ports, mut law) = match started {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        ports.reference.wait(IDLE_WAIT);
        let (n, latency) = run_once(&mut law, &ports, monotonic_ns);
        let now = monotonic_ns();
        if let Some(ns) = latency {
            shell.stage_latency.record_ns(ns);
        }
        shell.poll_commands(|c| law.on_command(c));
        law.fill_status(shell.status_mut());
        if n > 0 {
            shell.set_state(ServiceState::Active, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}

/// The zero-allocation test of a controller's loop, for the controller's
/// own tests (the test binary must have
/// [`tandem_rt::pool::PoolAllocator`] as its global allocator): in an
/// installation of its own, a warm publish of `law`'s torque must not reach
/// the system allocator, and neither may [`run_once`] from the tenth of 200
/// cycles on, each answering `reference(k)` with exactly one torque, which
/// `check` sees. Panics naming what allocated.
pub fn assert_run_once_allocates_nothing<L: TorqueLaw>(
    name: &str,
    law: &mut L,
    reference: impl Fn(u64) -> Reference,
    mut check: impl FnMut(&InteractionTorque),
) {
    use tandem_rt::pool::{assert_warm_cycles_allocate_nothing, warm_system_allocations};
    let ipc = tandem_ipc::IsolatedIpc::new(name).expect("a test installation");
    let ports = Ports::open(&ipc).expect("the controller's ports");
    let ref_pub = ipc
        .publisher::<Reference>(&tandem_contract::topic::REFERENCE)
        .expect("a reference publisher");
    let out = ipc
        .subscriber::<InteractionTorque>(&tandem_contract::topic::INTERACTION_TORQUE)
        .expect("a torque subscriber");
    let warm_publish = warm_system_allocations(20, || {
        ports
            .torque
            .publish(law.torque(&reference(0)))
            .expect("publish")
    });
    assert_eq!(
        warm_publish, 0,
        "a warm publish reaches the system allocator"
    );
    while out.next().is_some() {}
    assert_warm_cycles_allocate_nothing(
        1..200,
        10,
        |k| ref_pub.publish(reference(k)).expect("publish"),
        |_| run_once(law, &ports, || 1).0,
        |k, n| {
            assert_eq!(n, 1, "cycle {k}: one torque per reference");
            check(&out.latest().expect("the torque"));
        },
    );
}

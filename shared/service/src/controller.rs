//! The loop of a controller service, the same for every law: wait on
//! `tandem/reference`, answer each one in order with a
//! `tandem/interaction_torque` stamped [`Stage::Controller`], keep status
//! and operator commands flowing. The built-in impedance service and the
//! plug-in controllers differ only in their [`TorqueLaw`].
use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::{InteractionTorque, OperatorCommand, Reference, Stage, Status};
use tandem_ipc::{Ipc, IpcError, Pub, Sub};
use tandem_rt::clock::monotonic_ns;

use tandem_rt::latency::LatencyHistogram;

use crate::{ExtraArgs, IDLE_WAIT, Service, Shell, active_if};

/// A control law: one reference in, its torque out. [`Controller`] of a
/// law is a [`Service`]: a controller's `main` is
/// `tandem_service::serve::<Controller<ItsLaw>>()`.
///
/// A plug-in that pulls every joint toward the reference with a spring of
/// its own (wecc renders it once `tandem set controller spring`):
///
/// ```
/// use tandem_contract::codes::{ServiceId, encode_name};
/// use tandem_contract::sample::{InteractionTorque, Reference, Status};
/// use tandem_service::Shell;
/// use tandem_service::controller::{Controller, TorqueLaw};
///
/// struct Spring {
///     k_nm_per_rad: f64,
///     cycles: u64,
/// }
///
/// impl TorqueLaw for Spring {
///     const NAME: &'static str = "spring";
///     const ID: ServiceId = ServiceId::Controller;
///
///     fn create(_shell: &Shell) -> Result<Self, String> {
///         Ok(Spring { k_nm_per_rad: 50.0, cycles: 0 })
///     }
///     fn torque(&mut self, r: &Reference) -> InteractionTorque {
///         self.cycles += 1;
///         let mut t = InteractionTorque {
///             header: r.header,
///             tau_des_nm: [0.0; 6],
///             theta_e_rad: [0.0; 6],
///             controller: encode_name("spring").unwrap(),
///         };
///         for j in 0..6 {
///             t.theta_e_rad[j] = r.theta_des_rad[j] - r.theta_act_rad[j];
///             t.tau_des_nm[j] = r.gain * self.k_nm_per_rad * t.theta_e_rad[j];
///         }
///         t
///     }
///     fn fill_status(&self, s: &mut Status) {
///         s.cycles = self.cycles;
///     }
/// }
///
/// let mut r = tandem_contract::sample::tests_support::zero_reference();
/// r.gain = 1.0;
/// r.theta_des_rad[3] = 0.2;
/// let mut law = Spring { k_nm_per_rad: 50.0, cycles: 0 };
/// assert!((law.torque(&r).tau_des_nm[3] - 10.0).abs() < 1e-12);
/// // fn main() -> std::process::ExitCode { tandem_service::serve::<Controller<Spring>>() }
/// # let _ = tandem_service::serve::<Controller<Spring>>;
/// ```
pub trait TorqueLaw: Sized {
    /// The service's name (see [`Service::NAME`]).
    const NAME: &'static str;
    /// Who it is in [`Status::service`] (a plug-in is
    /// [`ServiceId::Controller`]).
    const ID: ServiceId;

    /// Builds the law from the config (and, for a plug-in, its own
    /// environment); an error is one line naming the problem and the fix.
    fn create(shell: &Shell) -> Result<Self, String>;

    /// The torque for `r` (header copied, not yet stamped). Called for
    /// every reference in order: a law with state (a filter, a derivative)
    /// needs each cycle. Runs in the loop: must not allocate, lock or log.
    fn torque(&mut self, r: &Reference) -> InteractionTorque;

    /// An operator command; the default ignores every kind.
    fn on_command(&mut self, _c: &OperatorCommand) -> crate::Reply {
        crate::Reply::IGNORED
    }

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

/// A controller service: a law and its ports (`tandem/reference` in,
/// `tandem/interaction_torque` out).
pub struct Controller<L> {
    pub law: L,
    pub ports: Ports,
}

impl<L: TorqueLaw> Service for Controller<L> {
    const NAME: &'static str = L::NAME;
    const ID: ServiceId = L::ID;

    fn create(shell: &Shell, _options: &ExtraArgs) -> Result<Self, String> {
        let law = L::create(shell)?;
        let ports = Ports::open(&shell.ipc).map_err(|e| format!("{}: {e}", L::NAME))?;
        Ok(Controller { law, ports })
    }

    fn wait(&mut self) {
        self.ports.reference.wait(IDLE_WAIT);
    }

    fn on_command(&mut self, c: &OperatorCommand) -> crate::Reply {
        self.law.on_command(c)
    }

    fn step(&mut self, _now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let (n, newest) = run_once(&mut self.law, &self.ports, monotonic_ns);
        if let Some(ns) = newest {
            latency.record_ns(ns);
        }
        active_if(n)
    }

    fn fill_status(&self, s: &mut Status) {
        self.law.fill_status(s);
    }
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

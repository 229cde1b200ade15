//! The one lifecycle of a tandem service: **create** from the config (open
//! ports, build the step) → **start** → one **step** per **wake** → **stop**.
//!
//! A service is a type that implements [`Service`]; its `main` is
//! `tandem_service::serve::<ItsType>()`. [`serve`] owns everything the
//! services share: the shell (config, realtime plan, node, signals), the
//! loop, the operator-command polling, the status and its 10 Hz publish,
//! the stage histogram and the counters written at exit. The loop, for
//! every service alike:
//!
//! ```text
//! create ─▶ start ─▶ loop { wait ─▶ commands ─▶ step ─▶ status } ─▶ stop ─▶ finish
//!                    (until a signal, `Shutdown`, or the service is done)
//! ```
//!
//! Commands are delivered before the step of the same wake, so an
//! operator's e-stop is acted on in the wake it was seen (can-io wakes on it).
//!
//! Each pass also bumps the loop's heartbeat (one atomic add); under a
//! systemd unit of `Type=notify` a helper thread turns it into `READY=1`
//! and `WATCHDOG=1` ([`crate::notify`]).
//!
//! A minimal service (it counts its wakes; a real one opens its ports in
//! `create` and publishes in `step`):
//!
//! ```
//! use tandem_contract::codes::{ServiceId, ServiceState};
//! use tandem_contract::sample::Status;
//! use tandem_rt::latency::LatencyHistogram;
//! use tandem_service::{ExtraArgs, Service, Shell};
//!
//! struct Counter {
//!     wakes: u64,
//! }
//!
//! impl Service for Counter {
//!     const NAME: &'static str = "counter";
//!     const ID: ServiceId = ServiceId::Controller;
//!
//!     fn create(_shell: &Shell, _options: &ExtraArgs) -> Result<Counter, String> {
//!         Ok(Counter { wakes: 0 })
//!     }
//!     fn wait(&mut self) {
//!         std::thread::sleep(std::time::Duration::from_millis(10));
//!     }
//!     fn step(&mut self, _now_ns: u64, _latency: &mut LatencyHistogram) -> Option<ServiceState> {
//!         self.wakes += 1;
//!         Some(ServiceState::Active)
//!     }
//!     fn fill_status(&self, s: &mut Status) {
//!         s.cycles = self.wakes;
//!     }
//! }
//!
//! // fn main() -> std::process::ExitCode { tandem_service::serve::<Counter>() }
//! # let _ = tandem_service::serve::<Counter>;
//! ```
use std::process::ExitCode;

use tandem_contract::codes::{CommandResult, ServiceId, ServiceState};
use tandem_contract::sample::{OperatorCommand, Status};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;

use crate::{ExtraArgs, Shell};

/// A tandem service: a step type with its ports, run by [`serve`].
///
/// Everything called from the loop (`wait`, `on_command`, `step`,
/// `fill_status`) runs on the realtime thread: it must not allocate, lock
/// a contended mutex, log or do I/O other than its own bus and shared
/// memory. `create` and `stop` run outside the loop and may do all of it.
pub trait Service: Sized {
    /// The service's name: its `[realtime.services.<name>]` key in the
    /// config, the prefix of its lines on stderr, its files at exit.
    const NAME: &'static str;
    /// Who it is in [`Status::service`].
    const ID: ServiceId;
    /// Options of its own besides `--config`, each taking one value
    /// (e.g. `"--bus"`); their values reach [`Service::create`].
    const OPTIONS: &'static [&'static str] = &[];
    /// Whether the shell applies the realtime plan of
    /// `[realtime.services.<name>]` (SCHED_FIFO, pinning, locked memory).
    /// A service off the realtime cores (the recorder) sets it false and
    /// places itself in `create`.
    const REALTIME: bool = true;

    /// Builds the step from the config and opens the ports on the shell's
    /// node. An error is one line naming the problem and the fix; the
    /// process then exits with failure.
    fn create(shell: &Shell, options: &ExtraArgs) -> Result<Self, String>;

    /// Called once, after `create`, right before the first wait.
    fn start(&mut self, _now_ns: u64) {}

    /// Blocks until the next wake: an input arrived, the service's own
    /// clock ticked, or its idle period ([`IDLE_WAIT`]) passed so status
    /// and commands keep flowing.
    fn wait(&mut self);

    /// An operator command, each once, in order (`Shutdown` is the
    /// shell's); the reply goes back to the sender in the status. The
    /// default ignores every kind.
    fn on_command(&mut self, _c: &OperatorCommand) -> Reply {
        Reply::IGNORED
    }

    /// One step of the service at `now_ns` (CLOCK_MONOTONIC, read right
    /// after the wake): take the inputs, compute, publish. The latency of
    /// what it published goes into `latency` (the stage histogram, ns).
    /// Returns the state to report, or `None` to keep the reported one
    /// (e.g. no input this wake).
    fn step(&mut self, now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState>;

    /// Writes the service's counters, faults and detail into its status.
    fn fill_status(&self, s: &mut Status);

    /// True when the service cannot go on (e.g. its output is gone): the
    /// loop ends as on a stop request, and `stop` says why.
    fn done(&self) -> bool {
        false
    }

    /// After the loop ended (signal, `Shutdown` or [`Service::done`]),
    /// before the final status: put outputs in a safe state, write
    /// summaries. An error is one line naming the problem and the fix; the
    /// process then exits with failure.
    fn stop(&mut self, _shell: &mut Shell) -> Result<(), String> {
        Ok(())
    }
}

/// A service's answer to one operator command: what it did and, when it
/// refused for active faults, which.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reply {
    pub result: CommandResult,
    /// [`tandem_contract::codes::fault`] bits that made it refuse, else 0.
    pub faults: u32,
}

impl Reply {
    pub const DONE: Reply = Reply::of(CommandResult::Done);
    pub const IGNORED: Reply = Reply::of(CommandResult::Ignored);

    /// `result` with no faults named.
    pub const fn of(result: CommandResult) -> Reply {
        Reply { result, faults: 0 }
    }

    /// Refused while `faults` are active.
    pub const fn faults(faults: u32) -> Reply {
        Reply {
            result: CommandResult::FaultActive,
            faults,
        }
    }

    /// Done when `ok`, else refused as `refusal`.
    pub const fn done_or(ok: bool, refusal: CommandResult) -> Reply {
        if ok { Reply::DONE } else { Reply::of(refusal) }
    }
}

/// How long a service waits for input before it wakes anyway, so its
/// status and the operator's commands keep flowing when its input is
/// silent.
pub const IDLE_WAIT: std::time::Duration = std::time::Duration::from_millis(50);

/// A service's `main`: starts the shell for `S`, creates `S`, runs the
/// loop until a signal or `Shutdown`, stops `S` and finishes the shell.
/// A failure to start is printed as one line; the exit status says it.
pub fn serve<S: Service>() -> ExitCode {
    crate::exit(run::<S>())
}

fn run<S: Service>() -> Result<(), String> {
    // A stop asked for while starting (the supervisor stopping the run
    // right after a restart) interrupts iceoryx2's calls: that is the
    // requested stop, not a failure.
    let (mut shell, options) = match Shell::start_placed(S::NAME, S::ID, S::OPTIONS, S::REALTIME) {
        Ok(started) => started,
        Err(e) if crate::stop_requested() => return stopped_while_starting(S::NAME, &e),
        Err(e) => return Err(e),
    };
    let mut service = match S::create(&shell, &options) {
        Ok(service) => service,
        Err(e) if shell.stopping() => {
            shell.finish();
            return stopped_while_starting(S::NAME, &e);
        }
        Err(e) => return Err(e),
    };
    service.start(monotonic_ns());
    // systemd's READY=1 and WATCHDOG=1, from a helper thread (crate::notify).
    let beat = crate::notify::Heartbeat::new();
    let notifier = crate::notify::Notifier::from_env(S::NAME, &beat);
    while !shell.stopping() && !service.done() {
        service.wait();
        beat.bump();
        shell.poll_commands(|c| service.on_command(c));
        let now = monotonic_ns();
        let state = service.step(now, &mut shell.stage_latency);
        service.fill_status(shell.status_mut());
        if let Some(state) = state {
            shell.set_state(state, now);
        }
        shell.maybe_publish_status(now);
    }
    // The loop's counters end here: what `stop` and the exit do (summaries,
    // files) is not the loop's.
    shell.end_loop();
    drop(notifier);
    let stopped = service.stop(&mut shell);
    service.fill_status(shell.status_mut());
    shell.finish();
    stopped
}

/// A stop signal arrived before the service was up: one line, clean exit.
fn stopped_while_starting(name: &str, why: &str) -> Result<(), String> {
    eprintln!("{name}: stopped while starting (what was under way: {why})");
    Ok(())
}

/// [`ServiceState::Active`] when a step published something: the chain
/// services report active from their first output on.
pub fn active_if(published: u32) -> Option<ServiceState> {
    (published > 0).then_some(ServiceState::Active)
}

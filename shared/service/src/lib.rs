//! The shell every tandem service runs in, so that each service's `main`
//! reads like its row in the table of docs/architecture.md: open inputs, open outputs,
//! loop { wait, step, publish }.
//!
//! The shell: reads `--config FILE` (default: the embedded config), applies
//! the process's realtime plan from `[realtime.services.<name>]` (one line
//! on stderr says what held and what did not), opens the iceoryx2 node,
//! publishes the service's [`Status`] at 10 Hz, delivers each new
//! [`OperatorCommand`] once, and turns SIGINT/SIGTERM or a `Shutdown`
//! command into [`Shell::stopping`].
//!
//! At exit ([`Shell::finish`]), when `TANDEM_HGRM_DIR` names a directory,
//! the shell writes `<service>_stage.hgrm` (the stage latency, µs) and
//! `<service>_stage.json` (cycles, system allocations and page faults since
//! the loop started) there: what `tandem audit` reads, for every service
//! alike.
pub mod controller;
pub mod ledger;
pub mod notify;
mod serve;

pub use ledger::CommandLedger;
pub use serve::{IDLE_WAIT, Reply, Service, active_if, serve};

use std::sync::atomic::{AtomicBool, Ordering};

use tandem_config::Config;
use tandem_contract::codes::{CommandKind, ServiceId, ServiceState};
use tandem_contract::sample::{Header, OperatorCommand, Status};
use tandem_contract::topic;
use tandem_ipc::{Ipc, Pub, Sub};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_rt::pool::SystemAllocMark;
use tandem_rt::setup::{RtPlan, RtReport, page_faults};

/// The directory the per-service percentile file and counters are written
/// into at exit, when set (`tandem audit` sets it).
pub const HGRM_DIR_ENV: &str = "TANDEM_HGRM_DIR";

/// How long after the service first reported active the "warm" mark is
/// taken, ns: by then the pipeline's ports are connected (iceoryx2
/// allocates when a port connects) and the pool allocator's free list has
/// filled, so the allocations a loop makes once warm are counted from here.
pub const WARMUP_NS: u64 = 1_000_000_000;

/// A service that has not reported active this long after its loop started
/// gets its warm mark anyway, ns.
pub const WARM_AT_LATEST_NS: u64 = 10_000_000_000;

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// A service's `main`: the outcome of its `run`, an error printed on one
/// line to stderr and turned into a failure exit status.
pub fn exit(result: Result<(), String>) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Installs SIGINT/SIGTERM handlers that only set a flag (async-signal-safe).
pub fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// True once a stop was requested by signal.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// Status is published this often, ns (10 Hz).
pub const STATUS_PERIOD_NS: u64 = 100_000_000;

/// Parses the process's arguments: `[--config FILE]`. Anything else is an
/// error that names the usage.
pub fn config_from_args(name: &str) -> Result<Config, String> {
    config_and_extra_args(name, &[]).map(|(c, _)| c)
}

/// Values of the service-specific `--key VALUE` options a service accepts
/// besides `--config` (see [`Shell::start_with_args`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ExtraArgs(Vec<(String, String)>);

impl ExtraArgs {
    /// The value given for `key` (e.g. `"--speed"`), the last one when repeated.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.0
            .iter()
            .rev()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// Parses `args` (without the program name): `[--config FILE]` plus the
/// options in `extra`, each taking one value. Returns the config file, if
/// given, and the extra values; anything else is an error naming the usage.
pub fn parse_args(
    name: &str,
    args: impl IntoIterator<Item = String>,
    extra: &[&str],
) -> Result<(Option<String>, ExtraArgs), String> {
    let mut usage = format!("usage: {name} [--config FILE]");
    for e in extra {
        usage.push_str(&format!(" [{e} VALUE]"));
    }
    let mut args = args.into_iter();
    let mut config = None;
    let mut values = ExtraArgs::default();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--config" => {
                let p = args
                    .next()
                    .ok_or_else(|| format!("{name}: --config needs a file; {usage}"))?;
                config = Some(p);
            }
            "--help" | "-h" => {
                return Err(format!(
                    "{usage}  (a tandem service; `tandem run` starts it)"
                ));
            }
            key if extra.contains(&key) => {
                let v = args
                    .next()
                    .ok_or_else(|| format!("{name}: {key} needs a value; {usage}"))?;
                values.0.push((key.to_string(), v));
            }
            other => {
                return Err(format!("{name}: unknown argument `{other}`; {usage}"));
            }
        }
    }
    Ok((config, values))
}

fn config_and_extra_args(name: &str, extra: &[&str]) -> Result<(Config, ExtraArgs), String> {
    let (config, values) = parse_args(name, std::env::args().skip(1), extra)?;
    let config = match config {
        Some(p) => Config::load(std::path::Path::new(&p)).map_err(|e| e.to_string())?,
        None => Config::embedded(),
    };
    Ok((config, values))
}

/// The realtime plan of service `name` from the config (SCHED_OTHER and
/// unpinned when the config does not list it).
pub fn rt_plan(config: &Config, name: &str) -> RtPlan {
    let sched = config.realtime.services.get(name);
    RtPlan {
        priority: sched.map(|s| s.priority).unwrap_or(0),
        cpu: sched.map(|s| s.cpu),
        lock_memory: config.realtime.lock_memory,
        prefault_stack_kb: config.realtime.prefault_stack_kb,
    }
}

/// A running service's shell.
pub struct Shell {
    pub name: &'static str,
    pub config: Config,
    pub ipc: Ipc,
    /// What of the realtime plan held (None: a service off the realtime cores).
    pub rt: Option<RtReport>,
    status_pub: Pub<Status>,
    commands: Sub<OperatorCommand>,
    ledger: CommandLedger,
    status: Status,
    next_status_ns: u64,
    shutdown: bool,
    /// Latency of this stage's publish from the cycle start, ns.
    pub stage_latency: LatencyHistogram,
    /// Taken at the loop's first [`Shell::poll_commands`].
    loop_mark: Option<LoopMark>,
    /// Taken at the first [`Shell::poll_commands`] [`WARMUP_NS`] after
    /// the service first reported active (at the latest
    /// [`WARM_AT_LATEST_NS`] after the loop started).
    warm_mark: Option<LoopMark>,
    /// When the service first reported [`ServiceState::Active`].
    first_active_ns: Option<u64>,
    /// The loop's counters as of [`Shell::end_loop`].
    loop_end: Option<(Option<LoopCounts>, Option<LoopCounts>)>,
    /// CLOCK_MONOTONIC when the shell started: commands stamped earlier
    /// are the history of an earlier run.
    started_ns: u64,
}

/// Counters at a point of the loop thread's life.
#[derive(Debug, Clone, Copy)]
struct LoopMark {
    at_ns: u64,
    allocs: SystemAllocMark,
    /// (major, minor) page faults of the process (getrusage).
    faults: (u64, u64),
}

impl LoopMark {
    fn now(at_ns: u64) -> LoopMark {
        LoopMark {
            at_ns,
            allocs: SystemAllocMark::now(),
            faults: page_faults(),
        }
    }
}

/// What a service did in its loop, from a mark to exit: the counters of
/// `<service>_stage.json` (one type with the audit that reads them).
pub use tandem_rt::counters::{LoopCounts, StageCounters};

/// The counters from mark `m` to `end`.
fn counts_since(m: &LoopMark, end: &LoopMark) -> LoopCounts {
    LoopCounts {
        span_ms: end.at_ns.saturating_sub(m.at_ns) / 1_000_000,
        thread_allocations: m.allocs.thread_since(),
        process_allocations: m.allocs.process_since(),
        major_page_faults: end.faults.0.saturating_sub(m.faults.0),
        minor_page_faults: end.faults.1.saturating_sub(m.faults.1),
    }
}

/// The body of `<service>_stage.json`: `loop` counts from the loop's first
/// pass, `warm` from [`WARMUP_NS`] later (null when the loop ran shorter).
pub fn stage_json(
    service: &str,
    cycles: u64,
    samples: u64,
    loop_counts: Option<LoopCounts>,
    warm: Option<LoopCounts>,
) -> String {
    StageCounters {
        service: service.to_string(),
        cycles,
        stage_samples: samples,
        loop_counts,
        warm,
    }
    .to_json()
}

impl Shell {
    /// Starts the shell: config, realtime plan, node, status and commands.
    /// The realtime plan is applied to the calling thread: call it from the
    /// thread that runs the loop.
    pub fn start(name: &'static str, id: ServiceId) -> Result<Shell, String> {
        Shell::start_with_args(name, id, &[]).map(|(shell, _)| shell)
    }

    /// [`Shell::start`] for a service that accepts options of its own
    /// besides `--config`: each of `extra` (e.g. `"--speed"`) takes one
    /// value; their values come back with the shell.
    pub fn start_with_args(
        name: &'static str,
        id: ServiceId,
        extra: &[&str],
    ) -> Result<(Shell, ExtraArgs), String> {
        Shell::start_placed(name, id, extra, true)
    }

    /// [`Shell::start_with_args`]; with `realtime` false the realtime plan
    /// is not applied (a service off the realtime cores places itself).
    pub(crate) fn start_placed(
        name: &'static str,
        id: ServiceId,
        extra: &[&str],
        realtime: bool,
    ) -> Result<(Shell, ExtraArgs), String> {
        let started_ns = monotonic_ns();
        install_signal_handlers();
        let (config, extra_values) = config_and_extra_args(name, extra)?;
        let rt = if realtime {
            let rt = tandem_rt::setup::apply(&rt_plan(&config, name));
            eprintln!("{}", rt.summary(name));
            let spin = config
                .realtime
                .services
                .get(name)
                .is_some_and(|s| s.wait == tandem_config::WaitMode::Spin);
            // Spinning is only safe pinned at SCHED_FIFO on the core the plan
            // gave it alone (the config checks that no one else is planned there).
            if spin && rt.fifo && rt.pinned {
                tandem_ipc::set_spin_wait(true);
                eprintln!(
                    "{name}: waits by spinning on its input (wait = \"spin\"): its core stays busy"
                );
            } else if spin {
                eprintln!(
                    "{name}: wait = \"spin\" needs SCHED_FIFO and pinning, which did not hold: it blocks instead (fix the realtime setup above)"
                );
            }
            Some(rt)
        } else {
            None
        };
        let ipc = Ipc::new(name).map_err(|e| format!("{name}: {e}"))?;
        let status_pub = ipc
            .publisher::<Status>(&topic::STATUS)
            .map_err(|e| format!("{name}: {e}"))?;
        let commands = ipc
            .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
            .map_err(|e| format!("{name}: {e}"))?;
        // Commands already in the history were meant for an earlier run.
        let mut ledger = CommandLedger::new();
        while let Some(c) = commands.next() {
            ledger.skip(&c);
        }
        let status = Status::empty(id.code(), ServiceState::Starting.code());
        let shell = Shell {
            name,
            config,
            ipc,
            rt,
            status_pub,
            commands,
            ledger,
            status,
            next_status_ns: 0,
            shutdown: false,
            stage_latency: LatencyHistogram::new(),
            loop_mark: None,
            warm_mark: None,
            first_active_ns: None,
            loop_end: None,
            started_ns,
        };
        Ok((shell, extra_values))
    }

    /// A stop was requested (signal or `Shutdown` command).
    pub fn stopping(&self) -> bool {
        self.shutdown || stop_requested()
    }

    /// Hands each new operator command to `f` once, in order (new per
    /// sender, [`CommandLedger`]); `Shutdown` is handled here. `f`'s reply
    /// goes into the status's acks. Returns how many were delivered.
    ///
    /// Every service calls it once per pass of its loop: its first call
    /// marks the loop's start for the counters written at exit.
    pub fn poll_commands(&mut self, mut f: impl FnMut(&OperatorCommand) -> Reply) -> usize {
        self.mark_loop();
        let mut n = 0;
        while let Some(c) = self.commands.next() {
            // Sent before this process started: the topic's history, meant
            // for an earlier run (iceoryx2 may deliver it only once the
            // loop runs). Acting on it would let a restart replay a resume.
            if c.header.cycle_start_ns < self.started_ns {
                self.ledger.skip(&c);
                continue;
            }
            if !self.ledger.admit(&c) {
                continue;
            }
            self.status.last_command_seq = c.seq;
            let reply = if c.kind == CommandKind::Shutdown.code() {
                self.shutdown = true;
                Reply::DONE
            } else {
                f(&c)
            };
            self.ledger.answer(&c, reply);
            n += 1;
        }
        self.status.acks = self.ledger.acks();
        n
    }

    /// Takes the loop and warm marks when due (cheap once both are taken;
    /// neither allocates).
    fn mark_loop(&mut self) {
        if self.warm_mark.is_some() {
            return;
        }
        let now = monotonic_ns();
        match &self.loop_mark {
            None => self.loop_mark = Some(LoopMark::now(now)),
            Some(m) => {
                let due = self
                    .first_active_ns
                    .map_or(m.at_ns + WARM_AT_LATEST_NS, |t| t + WARMUP_NS);
                if now >= due {
                    self.warm_mark = Some(LoopMark::now(now));
                }
            }
        }
    }

    /// The loop is over: its counters are read now, and [`Shell::finish`]
    /// writes these rather than counting the service's own exit work.
    pub fn end_loop(&mut self) {
        self.loop_end = Some(self.loop_counts());
    }

    /// The counters since the loop started and since it was warm, as of now
    /// (None for a mark not taken yet). Call it on the loop's thread.
    pub fn loop_counts(&self) -> (Option<LoopCounts>, Option<LoopCounts>) {
        let end = LoopMark::now(monotonic_ns());
        (
            self.loop_mark.map(|m| counts_since(&m, &end)),
            self.warm_mark.map(|m| counts_since(&m, &end)),
        )
    }

    /// The status sample this service publishes; fill it as the loop runs.
    pub fn status_mut(&mut self) -> &mut Status {
        &mut self.status
    }

    /// Publishes the status when its 10 Hz period is due (cheap otherwise).
    pub fn maybe_publish_status(&mut self, now_ns: u64) {
        if now_ns < self.next_status_ns {
            return;
        }
        self.next_status_ns = now_ns + STATUS_PERIOD_NS;
        self.publish_status_now(now_ns);
    }

    /// Publishes the status now (state changes, shutdown).
    pub fn publish_status_now(&mut self, now_ns: u64) {
        let p = self.stage_latency.percentiles();
        self.status.latency_us = [p.p50_us, p.p99_us, p.p999_us, p.max_us];
        self.status.header = Header::new(self.status.cycles, now_ns);
        let _ = self.status_pub.publish(self.status);
    }

    pub fn set_state(&mut self, state: ServiceState, now_ns: u64) {
        if state == ServiceState::Active && self.first_active_ns.is_none() {
            self.first_active_ns = Some(now_ns);
        }
        if self.status.state != state.code() {
            self.status.state = state.code();
            self.publish_status_now(now_ns);
        }
    }

    /// Final status and the latency summary on stderr, at exit; with
    /// `TANDEM_HGRM_DIR` set, also the stage's percentile file and counters
    /// (see the crate's doc).
    pub fn finish(&mut self) {
        // Read before this function's own allocations (status, text), or
        // where the loop ended when the service said so.
        let (loop_counts, warm) = self.loop_end.unwrap_or_else(|| self.loop_counts());
        let now = monotonic_ns();
        self.status.state = ServiceState::Stopping.code();
        self.publish_status_now(now);
        let p = self.stage_latency.percentiles();
        // The counter this kind of service runs on (cycles, ticks or samples).
        let st = &self.status;
        let (n, what) = if st.cycles > 0 {
            (st.cycles, "cycles")
        } else if st.ticks > 0 {
            (st.ticks, "ticks")
        } else {
            (st.samples, "samples")
        };
        eprintln!(
            "{}: stopped after {n} {what}; stage latency p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
            self.name, p.p50_us, p.p99_us, p.p999_us, p.max_us
        );
        if let Ok(dir) = std::env::var(HGRM_DIR_ENV) {
            let dir = std::path::Path::new(&dir);
            let json = stage_json(self.name, self.status.cycles, p.count, loop_counts, warm);
            for (file, text) in [
                (
                    format!("{}_stage.hgrm", self.name),
                    self.stage_latency.hgrm(),
                ),
                (format!("{}_stage.json", self.name), json),
            ] {
                let path = dir.join(file);
                if let Err(err) = std::fs::write(&path, text) {
                    eprintln!(
                        "{}: cannot write {} ({err}); check that {HGRM_DIR_ENV} names a writable directory",
                        self.name,
                        path.display()
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn stage_counters_are_one_json_object_with_null_for_a_mark_not_taken() {
        let c = LoopCounts {
            span_ms: 2500,
            thread_allocations: 3,
            process_allocations: 4,
            major_page_faults: 0,
            minor_page_faults: 17,
        };
        let v: serde_json::Value =
            serde_json::from_str(&stage_json("wecc", 250, 249, Some(c), None)).unwrap();
        assert_eq!(v["service"], "wecc");
        assert_eq!(v["cycles"], 250);
        assert_eq!(v["stage_samples"], 249);
        assert_eq!(v["loop"]["thread_allocations"], 3);
        assert_eq!(v["loop"]["process_allocations"], 4);
        assert_eq!(v["loop"]["minor_page_faults"], 17);
        assert_eq!(v["loop"]["span_ms"], 2500);
        assert!(v["warm"].is_null());
    }

    #[test]
    fn extra_options_take_a_value_and_unknown_ones_are_refused_with_the_usage() {
        let (config, extra) = parse_args(
            "sim",
            args(&["--speed", "2.5", "--config", "x.toml", "--seed", "7"]),
            &["--speed", "--seed"],
        )
        .unwrap();
        assert_eq!(config.as_deref(), Some("x.toml"));
        assert_eq!(extra.get("--speed"), Some("2.5"));
        assert_eq!(extra.get("--seed"), Some("7"));
        assert_eq!(extra.get("--teacher"), None);

        let e = parse_args("sim", args(&["--teacher", "normal"]), &["--speed"]).unwrap_err();
        assert!(e.contains("unknown argument `--teacher`"), "{e}");
        assert!(e.contains("[--speed VALUE]"), "{e}");
        let e = parse_args("sim", args(&["--speed"]), &["--speed"]).unwrap_err();
        assert!(e.contains("--speed needs a value"), "{e}");
        // A service without extra options still refuses them.
        assert!(parse_args("wecc", args(&["--speed", "1"]), &[]).is_err());
    }
}

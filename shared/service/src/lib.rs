//! The shell every tandem service runs in, so that each service's `main`
//! reads like its row in the architecture table: open inputs, open outputs,
//! loop { wait, step, publish }.
//!
//! The shell: reads `--config FILE` (default: the embedded config), applies
//! the process's realtime plan from `[realtime.services.<name>]` (one line
//! on stderr says what held and what did not), opens the iceoryx2 node,
//! publishes the service's [`Status`] at 10 Hz, delivers each new
//! [`OperatorCommand`] once, and turns SIGINT/SIGTERM or a `Shutdown`
//! command into [`Shell::stopping`].
use std::sync::atomic::{AtomicBool, Ordering};

use tandem_config::Config;
use tandem_contract::codes::{CommandKind, ServiceId, ServiceState};
use tandem_contract::sample::{Header, OperatorCommand, Status};
use tandem_contract::topic;
use tandem_ipc::{Ipc, Pub, Sub};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_rt::setup::{RtPlan, RtReport};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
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
    pub rt: RtReport,
    status_pub: Pub<Status>,
    commands: Sub<OperatorCommand>,
    status: Status,
    next_status_ns: u64,
    shutdown: bool,
    /// Latency of this stage's publish from the cycle start, ns.
    pub stage_latency: LatencyHistogram,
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
        install_signal_handlers();
        let (config, extra_values) = config_and_extra_args(name, extra)?;
        let rt = tandem_rt::setup::apply(&rt_plan(&config, name));
        eprintln!("{}", rt.summary(name));
        let ipc = Ipc::new(name).map_err(|e| format!("{name}: {e}"))?;
        let status_pub = ipc
            .publisher::<Status>(&topic::STATUS)
            .map_err(|e| format!("{name}: {e}"))?;
        let commands = ipc
            .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
            .map_err(|e| format!("{name}: {e}"))?;
        // Commands already in the history were meant for an earlier run.
        let mut last_seq = 0;
        while let Some(c) = commands.next() {
            last_seq = last_seq.max(c.seq);
        }
        let status = Status {
            header: Header::default(),
            service: id.code(),
            state: ServiceState::Starting.code(),
            mode: 0,
            reserved: [0; 5],
            faults: 0,
            last_safe_reason: 0,
            cycles: 0,
            deadline_misses: 0,
            rejected_inputs: 0,
            last_command_seq: last_seq,
            latency_us: [0.0; 4],
        };
        let shell = Shell {
            name,
            config,
            ipc,
            rt,
            status_pub,
            commands,
            status,
            next_status_ns: 0,
            shutdown: false,
            stage_latency: LatencyHistogram::new(),
        };
        Ok((shell, extra_values))
    }

    /// A stop was requested (signal or `Shutdown` command).
    pub fn stopping(&self) -> bool {
        self.shutdown || stop_requested()
    }

    /// Hands each new operator command to `f` once, in order; `Shutdown`
    /// is handled here. Returns how many were delivered.
    pub fn poll_commands(&mut self, mut f: impl FnMut(&OperatorCommand)) -> usize {
        let mut n = 0;
        while let Some(c) = self.commands.next() {
            if c.seq <= self.status.last_command_seq {
                continue;
            }
            self.status.last_command_seq = c.seq;
            if c.kind == CommandKind::Shutdown.code() {
                self.shutdown = true;
            }
            f(&c);
            n += 1;
        }
        n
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
        if self.status.state != state.code() {
            self.status.state = state.code();
            self.publish_status_now(now_ns);
        }
    }

    /// Final status and the latency summary on stderr, at exit.
    pub fn finish(&mut self) {
        let now = monotonic_ns();
        self.status.state = ServiceState::Stopping.code();
        self.publish_status_now(now);
        let p = self.stage_latency.percentiles();
        eprintln!(
            "{}: stopped after {} cycles; stage latency p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
            self.name, self.status.cycles, p.p50_us, p.p99_us, p.p999_us, p.max_us
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(a: &[&str]) -> Vec<String> {
        a.iter().map(|s| s.to_string()).collect()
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

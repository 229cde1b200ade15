//! `tandem-fake-service`: stands in for any tandem service in the
//! supervisor's tests, so `tandem run`, `tandem status` and `tandem set` can
//! be tested without the realtime services.
//!
//! Which service it is: `--as NAME`, else its own file name without the
//! `tandem-` prefix (tests make symlinks `tandem-can-io` → this binary).
//! It follows docs/services.md where the supervisor can see it: Status at
//! 10 Hz with `last_command_seq` echoed and its answers in `acks` (per
//! sender, as the shell's `CommandLedger` keeps them), `Shutdown` and SIGINT/SIGTERM end
//! it with exit 0. As the acting service of a command it shows the effect
//! in its Status: can-io goes `safe` on `EStop`/`SafeStop` (faults `estop`
//! / `service_died`) and `active` on `Resume`; trajectory reports the
//! requested mode in `Status.detail.source_requested`.
//!
//! Test controls (environment):
//! - `TANDEM_FAKE_LOG=FILE`: appends `start NAME PID`, `stop NAME PID`
//!   (signal) and `shutdown NAME PID` (command) lines.
//! - `TANDEM_FAKE_EXIT=NAME:CODE:MS`: service NAME exits with CODE after MS
//!   ms (`abort` for CODE crashes it with SIGABRT).
//! - `TANDEM_FAKE_IGNORE_TERM=NAME`: service NAME ignores SIGINT/SIGTERM
//!   (a straggler the supervisor must kill).
//! - `TANDEM_FAKE_STUCK_TICKS=NAME:MS`: service NAME's `ticks` stop
//!   advancing after MS ms while its status keeps flowing (a loop whose
//!   clock stands still). Otherwise can-io and sim count `ticks` (one per
//!   loop pass) as the real ones count their 1 kHz ticks.
use std::io::Write;
use std::process::ExitCode;

use tandem_contract::codes::{CommandKind, ServiceId, ServiceState, fault};
use tandem_contract::sample::{Header, OperatorCommand, Status};
use tandem_contract::topic;
use tandem_ipc::Ipc;
use tandem_rt::clock::{monotonic_ns, sleep_until_ns};
use tandem_service::{CommandLedger, Reply};

/// Loop period, ns: commands are answered within this.
const TICK_NS: u64 = 5_000_000;

fn service_name() -> Result<String, String> {
    let mut args = std::env::args();
    let argv0 = args.next().unwrap_or_default();
    while let Some(a) = args.next() {
        match a.as_str() {
            "--as" => {
                return args
                    .next()
                    .ok_or_else(|| "--as needs a service name".into());
            }
            // The supervisor passes the config through; the fake has no use for it.
            "--config" => {
                args.next();
            }
            other => {
                return Err(format!(
                    "unknown argument `{other}`; usage: tandem-fake-service [--as NAME] [--config FILE]"
                ));
            }
        }
    }
    let file = std::path::Path::new(&argv0)
        .file_name()
        .map(|f| f.to_string_lossy().into_owned())
        .unwrap_or_default();
    match file.strip_prefix("tandem-") {
        Some(n) if n != "fake-service" => Ok(n.to_string()),
        _ => {
            Err("which service? pass `--as NAME` or call it through a symlink `tandem-NAME`".into())
        }
    }
}

fn log(event: &str, name: &str) {
    if let Ok(path) = std::env::var("TANDEM_FAKE_LOG")
        && let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
    {
        let _ = writeln!(f, "{event} {name} {}", std::process::id());
    }
}

/// `(code, after_ns)` when `TANDEM_FAKE_EXIT` names this service; code
/// `None` means abort.
fn planned_exit(name: &str) -> Option<(Option<u8>, u64)> {
    let v = std::env::var("TANDEM_FAKE_EXIT").ok()?;
    let mut parts = v.split(':');
    if parts.next()? != name {
        return None;
    }
    let code = match parts.next()? {
        "abort" => None,
        c => Some(c.parse().ok()?),
    };
    let ms: u64 = parts.next()?.parse().ok()?;
    Some((code, ms * 1_000_000))
}

/// After how many ns this service's ticks stand still, when
/// `TANDEM_FAKE_STUCK_TICKS` names it.
fn stuck_ticks_after(name: &str) -> Option<u64> {
    let v = std::env::var("TANDEM_FAKE_STUCK_TICKS").ok()?;
    let (who, ms) = v.split_once(':')?;
    (who == name).then_some(ms.parse::<u64>().ok()? * 1_000_000)
}

/// Applies a command to the fake's status the way the acting service
/// would; its answer (done by the acting service, else ignored).
fn act(id: ServiceId, c: &OperatorCommand, status: &mut Status) -> Reply {
    let Some(kind) = CommandKind::from_u8(c.kind) else {
        return Reply::IGNORED;
    };
    match (id, kind) {
        (ServiceId::CanIo, CommandKind::EStop) => {
            status.state = ServiceState::Safe.code();
            status.faults |= fault::ESTOP;
            status.last_safe_reason = fault::ESTOP;
        }
        (ServiceId::CanIo, CommandKind::SafeStop) => {
            status.state = ServiceState::Safe.code();
            status.faults |= fault::SERVICE_DIED;
            status.last_safe_reason = fault::SERVICE_DIED;
        }
        (ServiceId::CanIo, CommandKind::Resume) => {
            status.state = ServiceState::Active.code();
            status.faults = 0;
        }
        (ServiceId::Trajectory, CommandKind::SetMode) => status.detail.source_requested = c.mode,
        (ServiceId::Impedance, CommandKind::SetProfile | CommandKind::SetImpedance)
        | (ServiceId::Wecc, CommandKind::SetController)
        | (_, CommandKind::Shutdown) => {}
        _ => return Reply::IGNORED,
    }
    Reply::DONE
}

fn main() -> ExitCode {
    let name = match service_name() {
        Ok(n) => n,
        Err(e) => {
            eprintln!("tandem-fake-service: {e}");
            return ExitCode::from(2);
        }
    };
    let Some(id) = ServiceId::from_name(&name) else {
        eprintln!("tandem-fake-service: `{name}` is not a tandem service name");
        return ExitCode::from(2);
    };
    tandem_service::install_signal_handlers();
    let ignore_term = std::env::var("TANDEM_FAKE_IGNORE_TERM").is_ok_and(|v| v == name);
    let exit_plan = planned_exit(&name);
    let stuck_after = stuck_ticks_after(&name);
    let has_clock = matches!(id, ServiceId::CanIo | ServiceId::Sim);
    let ipc = match Ipc::new(&format!("tandem-{name}")) {
        Ok(i) => i,
        Err(e) => {
            eprintln!("tandem-{name} (fake): {e}");
            return ExitCode::FAILURE;
        }
    };
    let (status_pub, commands) = match (
        ipc.publisher::<Status>(&topic::STATUS),
        ipc.subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND),
    ) {
        (Ok(p), Ok(s)) => (p, s),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("tandem-{name} (fake): {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut status = Status {
        // Distinct per service so a table shows whose row is whose.
        latency_us: [1.0, 2.0, 3.0, 4.0].map(|k| k * 10.0 * id.code() as f64),
        ..Status::empty(id.code(), ServiceState::Active.code())
    };
    // Commands in the history were meant for an earlier run (as the shell does).
    let mut ledger = CommandLedger::new();
    while let Some(c) = commands.next() {
        ledger.skip(&c);
    }
    log("start", &name);
    let start = monotonic_ns();
    let mut next = start;
    let mut next_status = start;
    loop {
        let now = monotonic_ns();
        let mut changed = false;
        let mut shutdown = false;
        while let Some(c) = commands.next() {
            if !ledger.admit(&c) {
                continue;
            }
            status.last_command_seq = c.seq;
            let reply = act(id, &c, &mut status);
            ledger.answer(&c, reply);
            status.acks = ledger.acks();
            shutdown |= c.kind == CommandKind::Shutdown.code();
            changed = true;
        }
        status.cycles += 1;
        if has_clock && stuck_after.is_none_or(|after| now - start < after) {
            status.ticks += 1;
        }
        if changed || now >= next_status {
            next_status = now + tandem_service::STATUS_PERIOD_NS;
            status.header = Header::new(status.cycles, now);
            let _ = status_pub.publish(status);
        }
        let signalled = tandem_service::stop_requested() && !ignore_term;
        if shutdown || signalled {
            log(if shutdown { "shutdown" } else { "stop" }, &name);
            status.state = ServiceState::Stopping.code();
            status.header = Header::new(status.cycles, monotonic_ns());
            let _ = status_pub.publish(status);
            eprintln!(
                "tandem-{name} (fake): stopped after {} cycles",
                status.cycles
            );
            return ExitCode::SUCCESS;
        }
        if let Some((code, after)) = exit_plan
            && now - start >= after
        {
            match code {
                Some(c) => {
                    eprintln!("tandem-{name} (fake): exiting with {c} as told");
                    return ExitCode::from(c);
                }
                None => std::process::abort(),
            }
        }
        next += TICK_NS;
        sleep_until_ns(next);
    }
}

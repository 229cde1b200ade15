//! systemd's service notification (`sd_notify`), without libsystemd: a
//! unit of `Type=notify` learns the service is up from `READY=1`, and one
//! with `WatchdogSec=` kills it (SIGABRT) unless `WATCHDOG=1` arrives at
//! least that often (deploy/systemd/, docs/services.md "Under systemd").
//!
//! The notifications come from a helper thread, never from the realtime
//! loop: the loop only bumps a [`Heartbeat`] (one relaxed atomic add, no
//! allocation, no system call) each pass. The helper runs under
//! SCHED_OTHER, sends `READY=1` once the loop has made its first pass, and
//! then, every half watchdog period, `WATCHDOG=1` only if the heartbeat
//! moved since its last look: a loop that hangs stops the watchdog
//! notifications, and systemd kills the process.
//!
//! The protocol: one datagram per notification to the `AF_UNIX` socket
//! named by `$NOTIFY_SOCKET`, a path or, starting with `@`, a name in the
//! abstract namespace. `$WATCHDOG_USEC` is the watchdog period and
//! `$WATCHDOG_PID`, when set, the one process it is meant for. Without
//! `$NOTIFY_SOCKET` (not under systemd, or `Type=simple`) nothing is
//! started.
use std::os::unix::net::{SocketAddr, UnixDatagram};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// The socket systemd listens on for notifications.
pub const NOTIFY_SOCKET_ENV: &str = "NOTIFY_SOCKET";
/// The watchdog period, µs (set by systemd with `WatchdogSec=`).
pub const WATCHDOG_USEC_ENV: &str = "WATCHDOG_USEC";
/// The process the watchdog period is meant for.
pub const WATCHDOG_PID_ENV: &str = "WATCHDOG_PID";

/// The loop's heartbeat: bumped each pass on the realtime thread, read by
/// the notify helper.
#[derive(Clone, Default)]
pub struct Heartbeat(Arc<AtomicU64>);

impl Heartbeat {
    pub fn new() -> Heartbeat {
        Heartbeat::default()
    }

    /// One pass of the loop: a relaxed atomic add, nothing else.
    #[inline]
    pub fn bump(&self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }

    /// Passes so far.
    pub fn get(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// The address `$NOTIFY_SOCKET` names: a path, or `@name` in the abstract
/// namespace.
pub fn notify_addr(value: &str) -> std::io::Result<SocketAddr> {
    match value.strip_prefix('@') {
        Some(name) => {
            use std::os::linux::net::SocketAddrExt;
            SocketAddr::from_abstract_name(name.as_bytes())
        }
        None => SocketAddr::from_pathname(value),
    }
}

/// Sends one notification (e.g. `READY=1`) from `sock` to `addr`.
pub fn send(sock: &UnixDatagram, addr: &SocketAddr, state: &str) -> std::io::Result<()> {
    sock.send_to_addr(state.as_bytes(), addr).map(|_| ())
}

/// What the helper is to do, from the environment.
#[derive(Debug)]
pub struct Plan {
    pub addr: SocketAddr,
    /// How often to look at the heartbeat and send `WATCHDOG=1`: half the
    /// watchdog period; None without a watchdog (only `READY=1`).
    pub every: Option<Duration>,
}

impl Plan {
    /// The plan of this process, or None when not run under a notify unit.
    pub fn from_env() -> Result<Option<Plan>, String> {
        let Ok(socket) = std::env::var(NOTIFY_SOCKET_ENV) else {
            return Ok(None);
        };
        let addr = notify_addr(&socket).map_err(|e| {
            format!("{NOTIFY_SOCKET_ENV}={socket} is not a usable socket address ({e}); leave it to systemd or unset it")
        })?;
        let for_us = std::env::var(WATCHDOG_PID_ENV)
            .ok()
            .and_then(|p| p.parse::<u32>().ok())
            .is_none_or(|p| p == std::process::id());
        let every = match std::env::var(WATCHDOG_USEC_ENV) {
            Ok(v) if for_us => {
                let usec: u64 = v.parse().ok().filter(|&u| u > 0).ok_or_else(|| {
                    format!("{WATCHDOG_USEC_ENV}={v} is not a period in µs; set WatchdogSec= in the unit instead")
                })?;
                Some(Duration::from_micros(usec / 2))
            }
            _ => None,
        };
        Ok(Some(Plan { addr, every }))
    }
}

/// The running helper; dropping it (after the loop) makes it send
/// `STOPPING=1` and end.
pub struct Notifier {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Notifier {
    /// The helper for this process's environment (None when not under a
    /// notify unit); a bad environment is one line on stderr, and the
    /// service runs without notifications (systemd then says it never
    /// became ready).
    pub fn from_env(name: &str, beat: &Heartbeat) -> Option<Notifier> {
        match Plan::from_env().and_then(|p| match p {
            Some(p) => Notifier::start(p, beat.clone()).map(Some),
            None => Ok(None),
        }) {
            Ok(n) => n,
            Err(e) => {
                eprintln!("{name}: no systemd notifications: {e}");
                None
            }
        }
    }

    /// Starts the helper thread for `plan`, watching `beat`.
    pub fn start(plan: Plan, beat: Heartbeat) -> Result<Notifier, String> {
        let sock = UnixDatagram::unbound()
            .map_err(|e| format!("cannot open a notify socket ({e}); check the open-file limit"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("sd-notify".into())
            .spawn(move || {
                helper(&sock, &plan.addr, plan.every, &beat, &thread_stop);
                let _ = send(&sock, &plan.addr, "STOPPING=1");
            })
            .map_err(|e| format!("cannot start the notify thread ({e}); check the thread limit"))?;
        Ok(Notifier {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for Notifier {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

/// How often the helper looks for the loop's first pass.
const READY_POLL: Duration = Duration::from_millis(5);

fn helper(
    sock: &UnixDatagram,
    addr: &SocketAddr,
    every: Option<Duration>,
    beat: &Heartbeat,
    stop: &AtomicBool,
) {
    // Off the realtime class this thread inherited from the loop's thread.
    // SAFETY: sched_setscheduler on the calling thread with a valid param.
    unsafe {
        let p = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &p);
    }
    while beat.get() == 0 {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        std::thread::park_timeout(READY_POLL);
    }
    let _ = send(sock, addr, "READY=1");
    let Some(every) = every else {
        while !stop.load(Ordering::Relaxed) {
            std::thread::park();
        }
        return;
    };
    let mut seen = beat.get();
    loop {
        std::thread::park_timeout(every);
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let now = beat.get();
        if now != seen {
            seen = now;
            let _ = send(sock, addr, "WATCHDOG=1");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn recv(sock: &UnixDatagram, within: Duration) -> Option<String> {
        sock.set_read_timeout(Some(within)).unwrap();
        let mut buf = [0u8; 256];
        match sock.recv(&mut buf) {
            Ok(n) => Some(String::from_utf8_lossy(&buf[..n]).into_owned()),
            Err(_) => None,
        }
    }

    fn temp_socket(tag: &str) -> (std::path::PathBuf, UnixDatagram) {
        let path = std::env::temp_dir().join(format!("tandem-notify-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let sock = UnixDatagram::bind(&path).unwrap();
        (path, sock)
    }

    #[test]
    fn a_notification_is_one_datagram_to_a_path_or_an_abstract_name() {
        let (path, listener) = temp_socket("path");
        let tx = UnixDatagram::unbound().unwrap();
        let addr = notify_addr(path.to_str().unwrap()).unwrap();
        send(&tx, &addr, "READY=1").unwrap();
        assert_eq!(
            recv(&listener, Duration::from_secs(2)).as_deref(),
            Some("READY=1")
        );
        let _ = std::fs::remove_file(&path);

        use std::os::linux::net::SocketAddrExt;
        let name = format!("tandem-notify-test-{}", std::process::id());
        let listener =
            UnixDatagram::bind_addr(&SocketAddr::from_abstract_name(name.as_bytes()).unwrap())
                .unwrap();
        let addr = notify_addr(&format!("@{name}")).unwrap();
        assert_eq!(addr.as_abstract_name(), Some(name.as_bytes()));
        send(&tx, &addr, "WATCHDOG=1").unwrap();
        assert_eq!(
            recv(&listener, Duration::from_secs(2)).as_deref(),
            Some("WATCHDOG=1")
        );
    }

    #[test]
    fn ready_after_the_first_pass_then_watchdog_only_while_the_heartbeat_moves() {
        let (path, listener) = temp_socket("watchdog");
        let beat = Heartbeat::new();
        let plan = Plan {
            addr: notify_addr(path.to_str().unwrap()).unwrap(),
            every: Some(Duration::from_millis(20)),
        };
        let notifier = Notifier::start(plan, beat.clone()).unwrap();
        // The loop has not run: not ready, no watchdog.
        assert_eq!(recv(&listener, Duration::from_millis(100)), None);
        // The loop runs: READY=1, then WATCHDOG=1 while it beats.
        let beating = Arc::new(AtomicBool::new(true));
        let pump = {
            let (beat, beating) = (beat.clone(), Arc::clone(&beating));
            std::thread::spawn(move || {
                while beating.load(Ordering::Relaxed) {
                    beat.bump();
                    std::thread::sleep(Duration::from_millis(1));
                }
            })
        };
        assert_eq!(
            recv(&listener, Duration::from_secs(2)).as_deref(),
            Some("READY=1")
        );
        let mut watchdogs = 0;
        let until = Instant::now() + Duration::from_millis(300);
        while Instant::now() < until {
            if let Some(m) = recv(&listener, Duration::from_millis(100)) {
                assert_eq!(m, "WATCHDOG=1");
                watchdogs += 1;
            }
        }
        assert!(watchdogs >= 3, "only {watchdogs} WATCHDOG=1 in 300 ms");
        // The loop hangs: after at most one more, no WATCHDOG=1 at all.
        beating.store(false, Ordering::Relaxed);
        pump.join().unwrap();
        let _ = recv(&listener, Duration::from_millis(50));
        while recv(&listener, Duration::from_millis(1)).is_some() {}
        assert_eq!(
            recv(&listener, Duration::from_millis(200)),
            None,
            "WATCHDOG=1 sent though the heartbeat stood still"
        );
        // Beating again brings it back; the end says STOPPING=1.
        beat.bump();
        assert_eq!(
            recv(&listener, Duration::from_secs(2)).as_deref(),
            Some("WATCHDOG=1")
        );
        drop(notifier);
        assert_eq!(
            recv(&listener, Duration::from_secs(2)).as_deref(),
            Some("STOPPING=1")
        );
        let _ = std::fs::remove_file(&path);
    }
}

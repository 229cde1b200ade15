//! The operator-command relay of `tandem run` (docs/services.md,
//! "Operator commands").
//!
//! `tandem run` opens one publisher on `tandem/operator_command` before any
//! service starts and listens on a Unix stream socket
//! ([`socket_path`], mode 0600: only the run's user, and root, may
//! connect). `tandem estop`, `resume` and `set` send their command there as
//! one request line; the relay publishes it through its pre-opened port,
//! stamped with the CLI's sender id and sequence, and answers one line. So
//! an e-stop never needs a free publisher slot of the topic (there are
//! `max_publishers` of them, and any process may hold them), and no new
//! participant joins the running services' topic for it. The CLI then
//! waits for its acknowledgement in the acting service's `Status.acks`, as
//! when it publishes directly (its fallback when no relay listens).
//!
//! The relay runs on a thread of its own (SCHED_OTHER), never blocks the
//! supervisor's watch loop: one `poll(2)` loop over the listener and at
//! most [`MAX_CLIENTS`] connections, each with a deadline.
//!
//! Request: `cmd kind=<kind> sender=<u64> seq=<u64> [mode=<source>]
//! [joints=<mask>] [imp=<joint index>:<k_low>:<k_high>:<f_cut>]... [name=<ascii>]`,
//! one line. Answer: `ok <kind> seq=<seq>` or `error: <what is wrong and
//! the fix>`, one line.
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tandem_contract::codes::{CommandKind, ReferenceSource, decode_name, encode_name};
use tandem_contract::sample::{Header, ImpedanceWire, OperatorCommand};
use tandem_contract::{N_JOINTS, topic};
use tandem_ipc::{Ipc, Pub};
use tandem_rt::clock::monotonic_ns;

/// Connections served at once; one more is answered "busy" and closed.
pub const MAX_CLIENTS: usize = 16;
/// How long a connection may take to send its request line.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(1);
/// How long the CLI waits for the relay's answer line.
pub const ANSWER_TIMEOUT: Duration = Duration::from_millis(500);
/// The longest request line accepted, bytes.
pub const MAX_LINE: usize = 1024;
/// How often the relay's loop looks at its stop flag.
const POLL_MS: i32 = 100;

/// The relay's socket for the installation with iceoryx2 `prefix`:
/// `$TANDEM_IPC_ROOT/tandem-<prefix>relay.sock` when the root is set, else
/// `/tmp/tandem-<prefix>relay.sock` (next to the run's lock file).
pub fn socket_path(prefix: &str) -> PathBuf {
    let dir = std::env::var_os(tandem_ipc::ROOT_ENV)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/tmp"));
    dir.join(format!("tandem-{prefix}relay.sock"))
}

/// The request line of `c` (without the newline).
pub fn encode_request(c: &OperatorCommand) -> String {
    let kind = CommandKind::from_u8(c.kind)
        .map(|k| k.name().to_string())
        .unwrap_or_else(|| c.kind.to_string());
    let mut s = format!("cmd kind={kind} sender={} seq={}", c.sender, c.seq);
    if let Some(m) = ReferenceSource::from_u8(c.mode)
        && c.kind == CommandKind::SetMode.code()
    {
        s.push_str(&format!(" mode={}", m.name()));
    }
    if c.joints != 0 {
        s.push_str(&format!(" joints={}", c.joints));
        for (j, w) in c.impedance.iter().enumerate() {
            if c.joints & (1 << j) != 0 {
                s.push_str(&format!(
                    " imp={j}:{}:{}:{}",
                    w.k_low_nm_per_rad, w.k_high_nm_per_rad, w.f_cut_hz
                ));
            }
        }
    }
    if let Some(n) = decode_name(&c.name).filter(|n| !n.is_empty()) {
        s.push_str(&format!(" name={n}"));
    }
    s
}

/// Parses a request line into the command to publish (header not stamped
/// yet); Err is the answer to a malformed request.
pub fn parse_request(line: &str) -> Result<OperatorCommand, String> {
    let mut words = line.split(' ').filter(|w| !w.is_empty());
    if words.next() != Some("cmd") {
        return Err(
            "a request starts with `cmd` (send it with `tandem estop`, `resume` or `set`)".into(),
        );
    }
    let mut c = OperatorCommand::empty(0, 0, 0);
    let (mut have_sender, mut have_seq) = (false, false);
    for w in words {
        let (key, value) = w
            .split_once('=')
            .ok_or_else(|| format!("`{w}` is not key=value"))?;
        let int = |what: &str| {
            value
                .parse::<u64>()
                .map_err(|_| format!("{what}={value}: give an unsigned integer"))
        };
        match key {
            "kind" => {
                let k = CommandKind::from_name(value).ok_or_else(|| {
                    format!("unknown kind `{value}`; one of set_mode, set_profile, set_impedance, set_controller, estop, resume, safe_stop")
                })?;
                if k == CommandKind::Shutdown {
                    return Err(
                        "the relay does not send shutdown; stop the run with Ctrl-C or `kill -TERM` of `tandem run`".into(),
                    );
                }
                c.kind = k.code();
            }
            "sender" => {
                c.sender = int("sender")?;
                have_sender = true;
            }
            "seq" => {
                c.seq = int("seq")?;
                have_seq = true;
            }
            "mode" => {
                c.mode = ReferenceSource::from_name(value)
                    .ok_or_else(|| {
                        format!("mode `{value}`: choose one of transparent, imu, playback")
                    })?
                    .code()
            }
            "joints" => {
                c.joints = value
                    .parse::<u8>()
                    .ok()
                    .filter(|m| *m < 1 << N_JOINTS)
                    .ok_or_else(|| {
                        format!("joints={value}: give a joint mask below {}", 1 << N_JOINTS)
                    })?
            }
            "imp" => {
                let parts: Vec<&str> = value.split(':').collect();
                let bad = || format!("imp={value}: give <joint index>:<k_low>:<k_high>:<f_cut>");
                if parts.len() != 4 {
                    return Err(bad());
                }
                let j = parts[0]
                    .parse::<usize>()
                    .ok()
                    .filter(|j| *j < N_JOINTS)
                    .ok_or_else(bad)?;
                let f = |i: usize| parts[i].parse::<f64>().map_err(|_| bad());
                c.impedance[j] = ImpedanceWire {
                    k_low_nm_per_rad: f(1)?,
                    k_high_nm_per_rad: f(2)?,
                    f_cut_hz: f(3)?,
                };
            }
            "name" => {
                c.name = encode_name::<32>(value)
                    .ok_or_else(|| format!("name `{value}` must be ASCII and at most 32 bytes"))?
            }
            _ => return Err(format!("unknown key `{key}`")),
        }
    }
    if c.kind == 0 {
        return Err("the request has no kind=".into());
    }
    if !have_sender || c.sender == 0 {
        return Err("the request needs sender=<the sending process's sender id, not 0>".into());
    }
    if !have_seq || c.seq == 0 {
        return Err("the request needs seq=<a sequence number above 0>".into());
    }
    Ok(c)
}

/// Why the CLI could not use a relay.
#[derive(Debug)]
pub enum RelayError {
    /// No run's relay listens (no socket, connection refused, no access):
    /// publish directly.
    Absent(String),
    /// The relay answered, refusing the request.
    Refused(String),
}

/// Sends `c` through the relay of the installation with `prefix`.
pub fn request(prefix: &str, c: &OperatorCommand) -> Result<(), RelayError> {
    request_at(&socket_path(prefix), c)
}

/// Sends `c` through the relay listening at `path`.
pub fn request_at(path: &Path, c: &OperatorCommand) -> Result<(), RelayError> {
    let absent = |e: std::io::Error| RelayError::Absent(format!("{}: {e}", path.display()));
    let mut s = UnixStream::connect(path).map_err(absent)?;
    s.set_read_timeout(Some(ANSWER_TIMEOUT)).map_err(absent)?;
    s.set_write_timeout(Some(ANSWER_TIMEOUT)).map_err(absent)?;
    let line = encode_request(c) + "\n";
    s.write_all(line.as_bytes()).map_err(absent)?;
    let mut answer = Vec::new();
    let mut buf = [0u8; 256];
    while !answer.contains(&b'\n') && answer.len() < MAX_LINE {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => answer.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(absent(e)),
        }
    }
    let answer = String::from_utf8_lossy(&answer);
    let answer = answer.lines().next().unwrap_or("").trim();
    if answer.starts_with("ok") {
        Ok(())
    } else if let Some(e) = answer.strip_prefix("error: ") {
        Err(RelayError::Refused(e.to_string()))
    } else {
        Err(RelayError::Absent(format!(
            "{}: no answer from the relay",
            path.display()
        )))
    }
}

/// The running relay of `tandem run`; stopped (socket removed) by
/// [`Relay::stop`] or on drop.
pub struct Relay {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    path: PathBuf,
    prefix: String,
}

impl Relay {
    /// Opens the relay's publisher and socket for the installation with
    /// `prefix` (the caller holds the run's lock, so a socket left there is
    /// a dead run's and is replaced).
    pub fn start(prefix: &str) -> Result<Relay, String> {
        let path = socket_path(prefix);
        let _ = std::fs::remove_file(&path);
        let listener = UnixListener::bind(&path).map_err(|e| {
            format!(
                "cannot listen on the operator relay socket {}: {e}; make its directory writable, or set {} to a short writable directory",
                path.display(),
                tandem_ipc::ROOT_ENV
            )
        })?;
        // Bound 0755 or stricter (umask), so nobody else could connect
        // before this: no one but the run's user (and root) after it.
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
            .and_then(|()| listener.set_nonblocking(true))
            .map_err(|e| format!("operator relay socket {}: {e}", path.display()))?;
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let flag = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("operator-relay".into())
            .spawn(move || {
                non_realtime();
                // iceoryx2 ports stay on the thread that opened them.
                let port = Ipc::new(&format!("tandem-relay-{}", std::process::id()))
                    .map_err(|e| e.to_string())
                    .and_then(|ipc| {
                        let p = ipc
                            .publisher::<OperatorCommand>(&topic::OPERATOR_COMMAND)
                            .map_err(|e| e.to_string())?;
                        Ok((p, ipc))
                    });
                match port {
                    Ok((publ, ipc)) => {
                        let _ = ready_tx.send(Ok(()));
                        serve(&listener, &publ, &flag);
                        drop(publ);
                        drop(ipc);
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                    }
                }
            })
            .map_err(|e| format!("cannot start the operator relay thread: {e}"))?;
        let relay = Relay {
            stop,
            thread: Some(thread),
            path,
            prefix: prefix.to_string(),
        };
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(relay),
            Ok(Err(e)) => Err(format!("operator relay: {e}")),
            Err(_) => Err("the operator relay thread ended before it was ready".into()),
        }
    }

    /// Where it listens.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stops the thread, closes its port and removes the socket; tidies
    /// the prefix's shared memory when no process of it is left (the run's
    /// own tidy-up skipped it while the relay's node was alive).
    pub fn stop(mut self) {
        self.shut();
        let _ = tandem_ipc::cleanup_dead_nodes();
        if tandem_ipc::live_nodes().is_ok_and(|n| n.is_empty()) {
            tandem_ipc::remove_shm_files(&self.prefix);
        }
    }

    fn shut(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.shut();
    }
}

/// The relay's thread runs SCHED_OTHER whatever the supervisor runs at.
fn non_realtime() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sets the calling thread's (tid 0) policy; no memory is touched.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

struct Client {
    stream: UnixStream,
    buf: Vec<u8>,
    deadline: Instant,
}

/// The poll loop until `stop`.
fn serve(listener: &UnixListener, publ: &Pub<OperatorCommand>, stop: &AtomicBool) {
    let mut clients: Vec<Client> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let mut fds = vec![libc::pollfd {
            fd: listener.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        }];
        fds.extend(clients.iter().map(|c| libc::pollfd {
            fd: c.stream.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        }));
        // SAFETY: `fds` is a valid array of `fds.len()` pollfd structs.
        unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, POLL_MS) };
        loop {
            match listener.accept() {
                Ok((stream, _)) => {
                    if clients.len() >= MAX_CLIENTS {
                        answer(
                            stream,
                            "error: the relay is busy; try again, or publish directly",
                        );
                        continue;
                    }
                    if stream.set_nonblocking(true).is_ok() {
                        clients.push(Client {
                            stream,
                            buf: Vec::new(),
                            deadline: Instant::now() + REQUEST_TIMEOUT,
                        });
                    }
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(_) => break,
            }
        }
        let now = Instant::now();
        let mut i = 0;
        while i < clients.len() {
            match step_client(&mut clients[i], now) {
                None => i += 1,
                Some(reply) => {
                    let c = clients.swap_remove(i);
                    let reply = match reply {
                        Ok(cmd) => publish(publ, cmd),
                        Err(e) => format!("error: {e}"),
                    };
                    answer(c.stream, &reply);
                }
            }
        }
    }
}

/// Reads what `c` sent; `Some` once it is done: its request, or why not.
fn step_client(c: &mut Client, now: Instant) -> Option<Result<OperatorCommand, String>> {
    let mut buf = [0u8; 512];
    loop {
        match c.stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                c.buf.extend_from_slice(&buf[..n]);
                if c.buf.len() > MAX_LINE || c.buf.contains(&b'\n') {
                    break;
                }
            }
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                if now < c.deadline {
                    return None;
                }
                return Some(Err(format!(
                    "no request line within {} s; send one line ending in a newline",
                    REQUEST_TIMEOUT.as_secs_f64()
                )));
            }
            Err(e) => return Some(Err(format!("reading the request: {e}"))),
        }
    }
    let Some(end) = c.buf.iter().position(|&b| b == b'\n') else {
        return Some(Err(if c.buf.len() > MAX_LINE {
            format!("request longer than {MAX_LINE} bytes")
        } else {
            "the request ended without a newline; send one line ending in a newline".into()
        }));
    };
    match std::str::from_utf8(&c.buf[..end]) {
        Ok(line) => Some(parse_request(line.trim_end_matches('\r'))),
        Err(_) => Some(Err("the request is not UTF-8 text".into())),
    }
}

/// Publishes `c` stamped now; the answer line.
fn publish(publ: &Pub<OperatorCommand>, mut c: OperatorCommand) -> String {
    let now = monotonic_ns();
    c.header = Header::new(0, now);
    let kind = CommandKind::from_u8(c.kind).map_or("?", |k| k.name());
    match publ.publish(c) {
        Ok(()) => format!("ok {kind} seq={}", c.seq),
        Err(e) => format!("error: publishing the {kind}: {e}"),
    }
}

/// Writes the answer line and closes; a client that does not read it
/// costs at most a short write timeout.
fn answer(mut stream: UnixStream, line: &str) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_write_timeout(Some(Duration::from_millis(100)));
    let _ = stream.write_all(format!("{line}\n").as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::sample::ALL_JOINTS;

    fn cmd(kind: CommandKind) -> OperatorCommand {
        OperatorCommand {
            sender: 0x1234_0000_0001,
            ..OperatorCommand::empty(kind.code(), 77, 5)
        }
    }

    #[test]
    fn every_operator_command_round_trips_through_its_request_line() {
        let mut mode = cmd(CommandKind::SetMode);
        mode.mode = ReferenceSource::Playback.code();
        let mut prof = cmd(CommandKind::SetProfile);
        prof.name = encode_name("Z_soft").unwrap();
        let mut imp = cmd(CommandKind::SetImpedance);
        imp.joints = 0b100010;
        imp.impedance[1] = ImpedanceWire {
            k_low_nm_per_rad: 100.25,
            k_high_nm_per_rad: 0.1,
            f_cut_hz: 1.0 / 3.0,
        };
        imp.impedance[5] = imp.impedance[1];
        let mut ctl = cmd(CommandKind::SetController);
        ctl.name = encode_name("x".repeat(32).as_str()).unwrap();
        for c in [
            mode,
            prof,
            imp,
            ctl,
            cmd(CommandKind::EStop),
            cmd(CommandKind::Resume),
            cmd(CommandKind::SafeStop),
        ] {
            let line = encode_request(&c);
            let back = parse_request(&line).unwrap_or_else(|e| panic!("{line}: {e}"));
            let mut want = c;
            want.header = back.header;
            assert_eq!(back, want, "{line}");
        }
        let mut all = cmd(CommandKind::SetImpedance);
        all.joints = ALL_JOINTS;
        assert_eq!(encode_request(&all).matches(" imp=").count(), 6);
    }

    #[test]
    fn malformed_requests_are_refused_with_what_is_wrong() {
        for (line, says) in [
            ("", "starts with `cmd`"),
            ("estop", "starts with `cmd`"),
            ("cmd sender=5 seq=1", "no kind="),
            ("cmd kind=estop seq=1", "sender="),
            ("cmd kind=estop sender=0 seq=1", "not 0"),
            ("cmd kind=estop sender=5", "seq="),
            ("cmd kind=estop sender=5 seq=-1", "unsigned integer"),
            ("cmd kind=launch sender=5 seq=1", "unknown kind `launch`"),
            ("cmd kind=shutdown sender=5 seq=1", "Ctrl-C"),
            (
                "cmd kind=set_mode sender=5 seq=1 mode=fast",
                "transparent, imu",
            ),
            ("cmd kind=estop sender=5 seq=1 joints=64", "below 64"),
            (
                "cmd kind=set_impedance sender=5 seq=1 imp=6:1:1:1",
                "joint index",
            ),
            (
                "cmd kind=set_impedance sender=5 seq=1 imp=1:x:1:1",
                "joint index",
            ),
            ("cmd kind=estop sender=5 seq=1 colour=red", "unknown key"),
            ("cmd kind=estop sender=5 seq=1 oops", "key=value"),
        ] {
            let e = parse_request(line).unwrap_err();
            assert!(e.contains(says), "{line:?}: {e}");
        }
        let long = format!(
            "cmd kind=set_controller sender=5 seq=1 name={}",
            "x".repeat(33)
        );
        assert!(parse_request(&long).unwrap_err().contains("32 bytes"));
    }

    #[test]
    fn the_socket_lives_under_the_installations_root() {
        // Only reads the environment: set by the test harness or not.
        let p = socket_path("tdm_x_");
        assert!(p.ends_with("tandem-tdm_x_relay.sock"), "{}", p.display());
        match std::env::var(tandem_ipc::ROOT_ENV) {
            Ok(root) => assert!(p.starts_with(root)),
            Err(_) => assert!(p.starts_with("/tmp")),
        }
    }

    #[test]
    fn a_relay_publishes_a_request_and_refuses_a_malformed_one_with_a_line() {
        let prefix = format!("tdm_relay_{}_", std::process::id());
        // SAFETY: this test's own variable; no other test of this crate
        // reads the prefix concurrently with a different expectation.
        unsafe { std::env::set_var(tandem_ipc::PREFIX_ENV, &prefix) };
        let relay = Relay::start(&prefix).unwrap();
        let meta = std::fs::metadata(relay.path()).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        let ipc = Ipc::new("relay-test").unwrap();
        let sub = ipc
            .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
            .unwrap();
        let c = cmd(CommandKind::EStop);
        request(&prefix, &c).unwrap();
        let until = Instant::now() + Duration::from_secs(2);
        let got = loop {
            if let Some(g) = sub.next() {
                break g;
            }
            assert!(Instant::now() < until, "the relay published nothing");
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!((got.sender, got.seq, got.kind), (c.sender, c.seq, c.kind));
        assert!(got.header.cycle_start_ns > 0, "stamped by the relay");
        let mut bad = UnixStream::connect(relay.path()).unwrap();
        bad.write_all(b"cmd kind=estop sender=0 seq=1\n").unwrap();
        let mut text = String::new();
        bad.read_to_string(&mut text).unwrap();
        assert!(
            text.starts_with("error: ") && text.ends_with('\n'),
            "{text}"
        );
        assert_eq!(text.lines().count(), 1, "{text}");
        let path = relay.path().to_path_buf();
        drop(sub);
        drop(ipc);
        relay.stop();
        assert!(!path.exists(), "the socket is removed at stop");
        assert!(matches!(request(&prefix, &c), Err(RelayError::Absent(_))));
        tandem_ipc::remove_shm_files(&prefix);
    }
}

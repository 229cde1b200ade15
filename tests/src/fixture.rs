//! [`Fixture`]: one test's installation, directory and processes, torn
//! down on drop (see the crate's doc).
use std::ffi::OsString;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::{Duration, Instant};

use crate::observer::Observer;
use crate::procfs;
use crate::watchdog::Watchdog;

/// How long a fixture's test may run before its watchdog stops it.
pub const DEFAULT_DEADLINE: Duration = Duration::from_secs(120);

/// How long a process gets between SIGTERM and SIGKILL at teardown.
pub const GRACE: Duration = Duration::from_secs(5);

/// How long the captured output of an exited process may take to arrive:
/// a process it started may hold its pipes open after it exited.
const DRAIN: Duration = Duration::from_secs(2);

const POLL: Duration = Duration::from_millis(20);

/// Every fixture alive in this test process: a watchdog that aborts the
/// process tears them all down first, so no test leaves anything behind.
static LIVE: Mutex<Vec<Weak<Inner>>> = Mutex::new(Vec::new());

/// A mutex whose holder panicked still guards valid data here (the data
/// are records of processes and bytes they wrote).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

pub(crate) fn live() -> Vec<Arc<Inner>> {
    lock(&LIVE).iter().filter_map(Weak::upgrade).collect()
}

/// One end-to-end test's world: an iceoryx2 installation of its own, a
/// temporary directory, and every process started through it; all of it
/// is stopped and removed on drop. See the crate's doc.
pub struct Fixture {
    inner: Arc<Inner>,
    watchdog: Option<Watchdog>,
}

pub(crate) struct Inner {
    /// The test's name (libtest names a test's thread after it).
    pub test: String,
    pub tag: String,
    pub deadline: Duration,
    pub prefix: String,
    dir: PathBuf,
    root: PathBuf,
    env: Mutex<Vec<(OsString, OsString)>>,
    pub children: Mutex<Vec<Arc<Slot>>>,
    torn_down: Mutex<bool>,
}

/// A process started by a fixture.
pub(crate) struct Slot {
    pub pid: i32,
    pub cmdline: String,
    state: Mutex<SlotState>,
    out: Captured,
}

struct SlotState {
    child: Child,
    /// Set once the process is reaped: from then on its pid (and process
    /// group id) may belong to another process and is never signalled.
    status: Option<ExitStatus>,
}

/// What a process wrote, line by line as it arrived.
#[derive(Default)]
struct Captured {
    streams: Mutex<Streams>,
    /// Pipes still open (2 at the start).
    open: AtomicUsize,
}

#[derive(Default)]
struct Streams {
    stdout: Vec<u8>,
    stderr: Vec<u8>,
    /// Both, interleaved by line.
    all: Vec<u8>,
}

impl Fixture {
    /// A fixture for one test with the default deadline; `tag` (at most 16
    /// letters, digits, `_` and `-`) is part of its prefix.
    pub fn new(tag: &str) -> Fixture {
        Fixture::with_deadline(tag, DEFAULT_DEADLINE)
    }

    /// A fixture whose watchdog stops the test `deadline` after now.
    pub fn with_deadline(tag: &str, deadline: Duration) -> Fixture {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        assert!(
            !tag.is_empty()
                && tag.len() <= 16
                && tag
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
            "fixture tag {tag:?}: use at most 16 letters, digits, '_' and '-'"
        );
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let tag_ = tag.replace('-', "_");
        // pid and counter first, each closed by '_': no fixture's prefix
        // starts with another's, so the cleanup by prefix is its own.
        let prefix = format!("tdme_{pid}_{n}_{tag_}_");
        // iceoryx2's event sockets live under the root path, named by the
        // prefix: short, as a socket's path has at most 107 bytes.
        let dir = std::env::temp_dir().join(format!("tdme-{pid}-{n}"));
        let _ = std::fs::remove_dir_all(&dir);
        let root = dir.join("iox2");
        std::fs::create_dir_all(&root)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", root.display()));
        // Files of an earlier test process that had this pid.
        tandem_ipc::remove_shm_files(&prefix);
        let test = std::thread::current()
            .name()
            .unwrap_or("(unnamed thread)")
            .to_string();
        let inner = Arc::new(Inner {
            test,
            tag: tag.to_string(),
            deadline,
            prefix,
            dir,
            root,
            // Many pipelines run at once in the tests: no console (and its
            // port) unless a test asks for one (`set_env("TANDEM_CONSOLE", "on")`).
            env: Mutex::new(vec![("TANDEM_CONSOLE".into(), "off".into())]),
            children: Mutex::new(Vec::new()),
            torn_down: Mutex::new(false),
        });
        {
            let mut live = lock(&LIVE);
            live.retain(|w| w.strong_count() > 0);
            live.push(Arc::downgrade(&inner));
        }
        let watchdog = Some(Watchdog::start(Arc::clone(&inner)));
        Fixture { inner, watchdog }
    }

    /// The iceoryx2 prefix of the installation (`TANDEM_IPC_PREFIX`).
    pub fn prefix(&self) -> &str {
        &self.inner.prefix
    }

    /// The iceoryx2 root path of the installation (`TANDEM_IPC_ROOT`),
    /// inside [`Fixture::dir`].
    pub fn root(&self) -> &Path {
        &self.inner.root
    }

    /// The fixture's temporary directory, removed on drop.
    pub fn dir(&self) -> &Path {
        &self.inner.dir
    }

    /// Sets `key=value` in the environment of every process started from
    /// now on (a command's own `env` takes precedence).
    pub fn set_env(&self, key: &str, value: impl AsRef<std::ffi::OsStr>) {
        let mut env = lock(&self.inner.env);
        env.retain(|(k, _)| k != key);
        env.push((key.into(), value.as_ref().to_owned()));
    }

    /// A command running workspace binary `name` (see [`crate::bin_path`]);
    /// give it to [`Fixture::spawn`] or [`Fixture::output`].
    pub fn bin(&self, name: &str) -> Command {
        Command::new(crate::bin_path(name))
    }

    /// Starts `cmd` in its own process group with the installation's
    /// environment, stdin closed and stdout and stderr captured.
    pub fn spawn(&self, cmd: &mut Command) -> Proc {
        cmd.stdin(Stdio::null());
        self.launch(cmd, None)
    }

    /// Runs `cmd` as [`Fixture::spawn`] does to its end; its output.
    pub fn output(&self, cmd: &mut Command) -> Output {
        self.spawn(cmd).finish()
    }

    /// Runs `cmd` to its end with `input` on its stdin; its output.
    pub fn output_with_input(&self, cmd: &mut Command, input: &[u8]) -> Output {
        cmd.stdin(Stdio::piped());
        self.launch(cmd, Some(input.to_vec())).finish()
    }

    /// Starts workspace binary `name` with `args` (see [`Fixture::spawn`]).
    pub fn start(&self, name: &str, args: &[&str]) -> Proc {
        self.spawn(self.bin(name).args(args))
    }

    /// Runs workspace binary `name` with `args` to its end; its output.
    pub fn run(&self, name: &str, args: &[&str]) -> Output {
        self.output(self.bin(name).args(args))
    }

    /// The pid of a process of this installation running binary `name`
    /// (parallel tests run the same binaries in other installations).
    pub fn pid_of(&self, name: &str) -> Option<i32> {
        procfs::marked(&self.inner.prefix, true)
            .into_iter()
            .find(|&pid| procfs::exe_name(pid).as_deref() == Some(name))
    }

    /// The pid of binary `name` once it is another process than `old`
    /// (the supervisor restarted it), at most `within`; panics naming it.
    pub fn wait_new_pid(&self, name: &str, old: i32, within: Duration) -> i32 {
        let until = Instant::now() + within;
        loop {
            if let Some(p) = self.pid_of(name)
                && p != old
            {
                return p;
            }
            assert!(Instant::now() < until, "{name} was not restarted");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The iceoryx2 config of the installation, for a node on another thread.
    pub fn ipc_config(&self) -> iceoryx2::config::Config {
        tandem_ipc::config_for(&self.inner.prefix, Some(&self.inner.root_env()))
            .expect("the fixture's prefix and root are valid")
    }

    /// A node named `name` in the installation.
    pub fn ipc(&self, name: &str) -> tandem_ipc::Ipc {
        tandem_ipc::Ipc::with_config(name, &self.ipc_config())
            .unwrap_or_else(|e| panic!("node {name} in {}: {e}", self.inner.prefix))
    }

    /// An [`Observer`] of the installation's statuses.
    pub fn observer(&self) -> Observer {
        Observer::new(self.ipc("e2e-observer"))
    }

    fn launch(&self, cmd: &mut Command, input: Option<Vec<u8>>) -> Proc {
        let set: Vec<OsString> = cmd.get_envs().map(|(k, _)| k.to_owned()).collect();
        let mut env = vec![
            (OsString::from(tandem_ipc::PREFIX_ENV), self.prefix().into()),
            (
                OsString::from(tandem_ipc::ROOT_ENV),
                self.inner.root_env().into(),
            ),
        ];
        env.extend(lock(&self.inner.env).iter().cloned());
        for (k, v) in env {
            if !set.contains(&k) {
                cmd.env(k, v);
            }
        }
        cmd.stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        // SAFETY: prctl is async-signal-safe. Should the test process die
        // without tearing down (killed from outside), its children get
        // SIGTERM instead of running on.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let cmdline = std::iter::once(cmd.get_program())
            .chain(cmd.get_args())
            .map(|a| a.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(" ");
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start `{cmdline}`: {e}"));
        let slot = Arc::new(Slot {
            pid: child.id() as i32,
            cmdline,
            out: Captured {
                open: AtomicUsize::new(2),
                ..Default::default()
            },
            state: Mutex::new(SlotState {
                child,
                status: None,
            }),
        });
        {
            let mut st = lock(&slot.state);
            let stdout = st
                .child
                .stdout
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>);
            let stderr = st
                .child
                .stderr
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>);
            for (pipe, is_err) in [(stdout, false), (stderr, true)] {
                let slot = Arc::clone(&slot);
                match pipe {
                    Some(pipe) => {
                        std::thread::spawn(move || slot.out.read(pipe, is_err));
                    }
                    None => {
                        slot.out.open.fetch_sub(1, Ordering::Relaxed);
                    }
                }
            }
            if let (Some(input), Some(mut stdin)) = (input, st.child.stdin.take()) {
                // A thread, so a child that writes before it reads all its
                // input cannot block the test.
                std::thread::spawn(move || {
                    let _ = stdin.write_all(&input);
                });
            }
        }
        lock(&self.inner.children).push(Arc::clone(&slot));
        Proc { slot }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        if let Some(w) = self.watchdog.take() {
            w.stop();
        }
        self.inner.teardown();
    }
}

impl Inner {
    fn root_env(&self) -> String {
        format!("{}/", self.root.display())
    }

    /// Stops every process of the fixture and removes its files; once.
    pub fn teardown(&self) {
        let mut done = lock(&self.torn_down);
        if *done {
            return;
        }
        let slots: Vec<Arc<Slot>> = lock(&self.children).clone();
        // The groups of the processes not reaped yet: their pids are still
        // theirs, so signalling the group reaches no one else.
        let unreaped: Vec<&Arc<Slot>> = slots
            .iter()
            .filter(|s| s.signal_group(libc::SIGTERM))
            .collect();
        for s in &unreaped {
            s.signal_group(libc::SIGCONT);
        }
        let until = Instant::now() + GRACE;
        while Instant::now() < until && unreaped.iter().any(|s| !s.has_exited()) {
            std::thread::sleep(POLL);
        }
        for s in &unreaped {
            s.signal_group(libc::SIGKILL);
            s.reap();
        }
        // What the children started in groups of their own (a supervisor's
        // services) carries the prefix in its environment.
        for sig in [libc::SIGTERM, libc::SIGKILL] {
            let left = procfs::marked(&self.prefix, false);
            if left.is_empty() {
                break;
            }
            for &pid in &left {
                // SAFETY: kill(2) on a process of this installation.
                unsafe {
                    libc::kill(pid, sig);
                    libc::kill(pid, libc::SIGCONT);
                }
            }
            let until = Instant::now() + GRACE;
            while Instant::now() < until && !procfs::marked(&self.prefix, false).is_empty() {
                std::thread::sleep(POLL);
            }
        }
        tandem_ipc::remove_shm_files(&self.prefix);
        // `tandem run`'s lock files of the prefix (and of prefixes made
        // from it, such as the audit's).
        if let Ok(tmp) = std::fs::read_dir("/tmp") {
            let lock_prefix = format!("tandem-{}", self.prefix);
            for e in tmp.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with(&lock_prefix) && name.ends_with(".lock") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let _ = std::fs::remove_dir_all(&self.dir);
        *done = true;
    }

    /// Which test, and what it had running: for the watchdog.
    pub fn report(&self) -> String {
        let mut r = format!(
            "tandem-e2e: test `{}` (fixture `{}`) is still running {} s after it started, past its deadline: the watchdog stops it\n",
            self.test,
            self.tag,
            self.deadline.as_secs_f64()
        );
        let slots: Vec<Arc<Slot>> = lock(&self.children).clone();
        r.push_str(&format!("what it started under prefix {}:\n", self.prefix));
        for s in &slots {
            let state = match s.status() {
                Some(st) => format!("exited ({st})"),
                None if s.has_exited() => "exited".to_string(),
                None => "running".to_string(),
            };
            r.push_str(&format!("  pid {} {state}: {}\n", s.pid, s.cmdline));
            let err = s.out.stderr();
            let lines: Vec<&str> = err.lines().collect();
            let tail = &lines[lines.len().saturating_sub(20)..];
            if !tail.is_empty() {
                r.push_str("    last lines of its stderr:\n");
                for l in tail {
                    r.push_str(&format!("      {l}\n"));
                }
            }
        }
        let children: Vec<i32> = slots.iter().map(|s| s.pid).collect();
        for pid in procfs::marked(&self.prefix, false) {
            if !children.contains(&pid) {
                r.push_str(&format!(
                    "  pid {pid} running (started by the above): {}\n",
                    procfs::cmdline(pid)
                ));
            }
        }
        r
    }
}

impl Slot {
    /// The exit status once reaped.
    fn status(&self) -> Option<ExitStatus> {
        lock(&self.state).status
    }

    /// Reaps the process if it exited; its status then.
    fn poll(&self) -> Option<ExitStatus> {
        let mut st = lock(&self.state);
        if st.status.is_none()
            && let Ok(Some(s)) = st.child.try_wait()
        {
            st.status = Some(s);
        }
        st.status
    }

    /// Whether the process exited (reaped or not), without reaping it.
    fn has_exited(&self) -> bool {
        let st = lock(&self.state);
        if st.status.is_some() {
            return true;
        }
        // SAFETY: waitid with WNOWAIT on our own child only reads its state.
        unsafe {
            let mut info: libc::siginfo_t = std::mem::zeroed();
            let rc = libc::waitid(
                libc::P_PID,
                self.pid as libc::id_t,
                &mut info,
                libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
            );
            rc != 0 || info.si_pid() != 0
        }
    }

    /// Sends `sig` to the process alone; false once it is reaped.
    fn signal(&self, sig: i32) -> bool {
        let st = lock(&self.state);
        if st.status.is_some() {
            return false;
        }
        // SAFETY: kill(2) on our own child, not reaped (its pid is its own).
        unsafe { libc::kill(self.pid, sig) };
        true
    }

    /// Sends `sig` to the process's group; false once it is reaped.
    fn signal_group(&self, sig: i32) -> bool {
        let st = lock(&self.state);
        if st.status.is_some() {
            return false;
        }
        // SAFETY: as in `signal`; the group is the one it leads.
        unsafe { libc::kill(-self.pid, sig) };
        true
    }

    /// Waits for the process to end (after SIGKILL: at once) and reaps it.
    fn reap(&self) {
        let mut st = lock(&self.state);
        if st.status.is_none()
            && let Ok(s) = st.child.wait()
        {
            st.status = Some(s);
        }
    }

    /// Gives the reader threads [`DRAIN`] to take the last output.
    fn drain(&self) {
        let until = Instant::now() + DRAIN;
        while self.out.open.load(Ordering::Acquire) > 0 && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Captured {
    fn read(&self, pipe: Box<dyn Read + Send>, is_err: bool) {
        let mut r = BufReader::new(pipe);
        let mut line = Vec::new();
        loop {
            line.clear();
            match r.read_until(b'\n', &mut line) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    let mut s = lock(&self.streams);
                    if is_err {
                        s.stderr.extend_from_slice(&line);
                    } else {
                        s.stdout.extend_from_slice(&line);
                    }
                    s.all.extend_from_slice(&line);
                    if !line.ends_with(b"\n") {
                        s.all.push(b'\n');
                    }
                }
            }
        }
        self.open.fetch_sub(1, Ordering::Release);
    }

    fn stderr(&self) -> String {
        String::from_utf8_lossy(&lock(&self.streams).stderr).into_owned()
    }
}

/// A process started by a [`Fixture`]. The fixture owns it: dropping the
/// handle leaves it running until the fixture drops.
pub struct Proc {
    slot: Arc<Slot>,
}

impl Proc {
    /// Its pid (also its process group id).
    pub fn pid(&self) -> i32 {
        self.slot.pid
    }

    /// Its stdout and stderr so far, interleaved by line.
    pub fn output(&self) -> String {
        String::from_utf8_lossy(&lock(&self.slot.out.streams).all).into_owned()
    }

    /// Its stdout so far.
    pub fn stdout(&self) -> String {
        String::from_utf8_lossy(&lock(&self.slot.out.streams).stdout).into_owned()
    }

    /// Its stderr so far.
    pub fn stderr(&self) -> String {
        self.slot.out.stderr()
    }

    /// Sends `sig` to the process (not its group); false when it has
    /// already been reaped.
    pub fn signal(&self, sig: i32) -> bool {
        self.slot.signal(sig)
    }

    /// Its exit status if it has ended.
    pub fn try_wait(&self) -> Option<ExitStatus> {
        self.slot.poll()
    }

    /// Waits at most `timeout` for its end; None while it still runs.
    /// Once it ended, its output is complete.
    pub fn wait_for(&self, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(s) = self.slot.poll() {
                self.slot.drain();
                return Some(s);
            }
            if Instant::now() > until {
                return None;
            }
            std::thread::sleep(POLL);
        }
    }

    /// Waits for its end (the fixture's deadline bounds the wait).
    pub fn wait(&self) -> ExitStatus {
        loop {
            if let Some(s) = self.wait_for(Duration::from_secs(3600)) {
                return s;
            }
        }
    }

    /// SIGINT, as an operator's Ctrl-C, and asserts that it ends within
    /// `timeout` with success (its output in the failure message).
    pub fn stop_cleanly(&self, timeout: Duration) {
        self.signal(libc::SIGINT);
        let st = self.wait_for(timeout);
        assert!(
            matches!(st, Some(s) if s.success()),
            "pid {} did not stop cleanly after SIGINT:\n{}",
            self.pid(),
            self.output()
        );
    }

    /// SIGKILL, then its exit status.
    pub fn kill(&self) -> ExitStatus {
        self.signal(libc::SIGKILL);
        self.wait()
    }

    /// Waits for its end; its status and everything it wrote.
    pub fn finish(&self) -> Output {
        let status = self.wait();
        let s = lock(&self.slot.out.streams);
        Output {
            status,
            stdout: s.stdout.clone(),
            stderr: s.stderr.clone(),
        }
    }
}

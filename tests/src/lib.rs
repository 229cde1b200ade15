//! Helpers for the end-to-end tests: they start the real binaries of the
//! workspace and judge them from outside.
use std::path::PathBuf;

/// Path of a workspace binary built by `cargo build --workspace --bins`
/// (the test command does this first), in the same profile as the tests.
pub fn bin_path(name: &str) -> PathBuf {
    let mut dir = std::env::current_exe().expect("test binary path");
    // target/<profile>/deps/<test> → target/<profile>
    dir.pop();
    if dir.ends_with("deps") {
        dir.pop();
    }
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built; run `cargo build --workspace --bins` first (scripts/test-all.sh does)",
        path.display()
    );
    path
}

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> TempDir {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let p = std::env::temp_dir().join(format!("tandem-{tag}-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&p).expect("create temp dir");
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A private iceoryx2 prefix for one test; its files in /dev/shm are
/// removed on drop (after the processes it started have stopped).
pub struct Prefix(pub String);

impl Prefix {
    pub fn new(tag: &str) -> Prefix {
        Prefix(format!("tdme_{tag}_{}_", std::process::id()))
    }
}

impl Drop for Prefix {
    fn drop(&mut self) {
        tandem_ipc::remove_shm_files(&self.0);
    }
}

/// A child process group that is killed on drop (a failing test leaves
/// nothing running).
pub struct Running {
    pub child: std::process::Child,
    pub stdout: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Running {
    /// Starts `tandem` with `args` under `prefix`, collecting its stdout.
    pub fn tandem(prefix: &Prefix, args: &[&str]) -> Running {
        use std::io::{BufRead, BufReader};
        use std::os::unix::process::CommandExt;
        let mut child = std::process::Command::new(bin_path("tandem"))
            .args(args)
            .env(tandem_ipc::PREFIX_ENV, &prefix.0)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .process_group(0)
            .spawn()
            .expect("start tandem");
        let out = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
        for pipe in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let out = out.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                    let mut o = out.lock().unwrap();
                    o.push_str(&line);
                    o.push('\n');
                }
            });
        }
        Running { child, stdout: out }
    }

    pub fn output(&self) -> String {
        self.stdout.lock().unwrap().clone()
    }

    /// Sends `sig` to the supervisor.
    pub fn signal(&self, sig: i32) {
        // SAFETY: signalling our own child.
        unsafe { libc::kill(self.child.id() as i32, sig) };
    }

    /// Waits for the exit, at most `timeout`; None when still running.
    pub fn wait_for(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let until = std::time::Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if std::time::Instant::now() > until {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.signal(libc::SIGINT);
            if self.wait_for(std::time::Duration::from_secs(8)).is_none() {
                // SAFETY: the whole process group we started.
                unsafe { libc::kill(-(self.child.id() as i32), libc::SIGKILL) };
                let _ = self.child.wait();
            }
        }
    }
}

/// The pid of the process running binary `name` under `prefix` (read from
/// /proc: parallel tests run the same binaries under other prefixes).
pub fn service_pid(name: &str, prefix: &Prefix) -> Option<i32> {
    let want = format!("{}={}", tandem_ipc::PREFIX_ENV, prefix.0);
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(exe) = std::fs::read_link(entry.path().join("exe")) else {
            continue;
        };
        if exe.file_name().and_then(|f| f.to_str()) != Some(name) {
            continue;
        }
        let Ok(env) = std::fs::read(entry.path().join("environ")) else {
            continue;
        };
        if env.split(|&b| b == 0).any(|kv| kv == want.as_bytes()) {
            return Some(pid);
        }
    }
    None
}

/// Reads the samples of the processes a test started.
pub struct Observer {
    ipc: tandem_ipc::Ipc,
    status: tandem_ipc::Sub<tandem_contract::sample::Status>,
    latest: std::collections::BTreeMap<u8, tandem_contract::sample::Status>,
}

impl Observer {
    pub fn new(prefix: &Prefix) -> Observer {
        Observer::with_root(prefix, None)
    }

    /// An observer of an installation under another iceoryx2 root path.
    pub fn with_root(prefix: &Prefix, root: Option<&str>) -> Observer {
        let config = tandem_ipc::config_for(&prefix.0, root).unwrap();
        let ipc = tandem_ipc::Ipc::with_config("e2e-observer", &config).unwrap();
        let status = ipc.subscriber(&tandem_contract::topic::STATUS).unwrap();
        Observer {
            ipc,
            status,
            latest: Default::default(),
        }
    }

    pub fn ipc(&self) -> &tandem_ipc::Ipc {
        &self.ipc
    }

    /// Polls statuses until `pred` holds for service `id`'s latest one,
    /// at most `timeout`; returns it.
    pub fn wait_status(
        &mut self,
        id: tandem_contract::codes::ServiceId,
        timeout: std::time::Duration,
        pred: impl Fn(&tandem_contract::sample::Status) -> bool,
    ) -> Option<tandem_contract::sample::Status> {
        let until = std::time::Instant::now() + timeout;
        loop {
            while let Some(s) = self.status.next() {
                self.latest.insert(s.service, s);
            }
            if let Some(s) = self.latest.get(&id.code())
                && pred(s)
            {
                return Some(*s);
            }
            if std::time::Instant::now() > until {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    /// The latest status seen of `id`.
    pub fn status(
        &mut self,
        id: tandem_contract::codes::ServiceId,
    ) -> Option<tandem_contract::sample::Status> {
        self.wait_status(id, std::time::Duration::from_millis(0), |_| true)
    }
}

//! `tandem run`, `status`, `set`, `estop` against `tandem-fake-service`
//! standing in for every service (symlinks `tandem-<name>` in a temp dir,
//! found through `TANDEM_SERVICE_BIN_DIR`). Needs
//! `cargo build --workspace --bins` first. Each test has its own iceoryx2
//! prefix, removes its files in /dev/shm and kills what it started; it
//! judges from outside: exit codes, output lines, the fakes' log, and
//! samples read with its own subscriber.
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

use tandem_contract::codes::{CommandKind, ServiceId, ServiceState, fault};
use tandem_contract::sample::{OperatorCommand, Status};
use tandem_contract::topic;
use tandem_ipc::Ipc;

const SERVICES: [&str; 6] = [
    "sim",
    "can-io",
    "imu-ingest",
    "trajectory",
    "impedance",
    "wecc",
];

fn tandem_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_tandem"))
}

/// One test's world: prefix, bin dir of symlinks, the fakes' log.
struct World {
    prefix: String,
    dir: PathBuf,
    children: Vec<Child>,
}

impl World {
    fn new(tag: &str) -> World {
        let fake = tandem_bin().with_file_name("tandem-fake-service");
        assert!(
            fake.exists(),
            "{} is not built; run `cargo build --workspace --bins` first",
            fake.display()
        );
        let prefix = format!("tdm_{tag}_{}_", std::process::id());
        let dir = std::env::temp_dir().join(format!("tandem-sup-{prefix}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for s in SERVICES {
            std::os::unix::fs::symlink(&fake, dir.join(format!("tandem-{s}"))).unwrap();
        }
        World {
            prefix,
            dir,
            children: Vec::new(),
        }
    }

    fn log_path(&self) -> PathBuf {
        self.dir.join("log")
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(tandem_bin());
        c.args(args)
            .env("TANDEM_IPC_PREFIX", &self.prefix)
            .env("TANDEM_SERVICE_BIN_DIR", &self.dir)
            .env("TANDEM_FAKE_LOG", self.log_path());
        c
    }

    /// `tandem run --sim` in the background; returns its index.
    fn start_run(&mut self, extra_env: &[(&str, &str)]) -> usize {
        let mut c = self.cmd(&["run", "--sim", "--duration", "120"]);
        c.envs(extra_env.iter().copied())
            .stdout(std::fs::File::create(self.dir.join("run.out")).unwrap())
            .stderr(std::fs::File::create(self.dir.join("run.err")).unwrap());
        self.children.push(c.spawn().unwrap());
        self.wait_log(|l| l.iter().any(|e| e.starts_with("start wecc ")));
        self.children.len() - 1
    }

    fn log(&self) -> Vec<String> {
        std::fs::read_to_string(self.log_path())
            .unwrap_or_default()
            .lines()
            .map(String::from)
            .collect()
    }

    fn wait_log(&self, f: impl Fn(&[String]) -> bool) -> Vec<String> {
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            let l = self.log();
            if f(&l) {
                return l;
            }
            assert!(Instant::now() < until, "log never matched: {l:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn pid_of(&self, service: &str) -> i32 {
        let l = self.log();
        let line = l
            .iter()
            .rev()
            .find(|e| e.starts_with(&format!("start {service} ")))
            .expect("service started");
        line.rsplit(' ').next().unwrap().parse().unwrap()
    }

    /// What the background run printed so far.
    fn run_stdout(&self) -> String {
        std::fs::read_to_string(self.dir.join("run.out")).unwrap_or_default()
    }

    fn wait_stdout(&self, needle: &str) {
        let until = Instant::now() + Duration::from_secs(20);
        while !self.run_stdout().contains(needle) {
            assert!(
                Instant::now() < until,
                "never printed {needle:?}: {}",
                self.run_stdout()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGINT to the run; its output once it exited.
    fn interrupt(&mut self, i: usize) -> Output {
        let mut child = self.children.remove(i);
        unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
        let status = child.wait().unwrap();
        Output {
            status,
            stdout: self.run_stdout().into_bytes(),
            stderr: std::fs::read(self.dir.join("run.err")).unwrap_or_default(),
        }
    }

    fn ipc(&self) -> Ipc {
        use iceoryx2::prelude::SemanticString;
        let mut c = iceoryx2::config::Config::default();
        c.global.prefix = iceoryx2::prelude::FileName::new(self.prefix.as_bytes()).unwrap();
        Ipc::with_config("supervisor-test", &c).unwrap()
    }
}

impl Drop for World {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        // Fakes that outlived a failed test.
        for line in self.log() {
            if let Some(pid) = line.split(' ').nth(2).and_then(|p| p.parse::<i32>().ok()) {
                unsafe { libc::kill(pid, libc::SIGKILL) };
            }
        }
        tandem_ipc::remove_shm_files(&self.prefix);
        let _ = std::fs::remove_file(format!("/tmp/tandem-{}.lock", self.prefix));
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn text(o: &[u8]) -> String {
    String::from_utf8_lossy(o).into_owned()
}

#[test]
fn sigint_stops_can_io_first_then_the_chain_back_to_the_sim_and_exits_0() {
    let mut w = World::new("order");
    let run = w.start_run(&[]);
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    let stops: Vec<String> = w
        .log()
        .iter()
        .filter_map(|l| {
            l.strip_prefix("stop ")
                .map(|r| r.split(' ').next().unwrap().to_string())
        })
        .collect();
    assert_eq!(
        stops,
        [
            "can-io",
            "wecc",
            "impedance",
            "trajectory",
            "imu-ingest",
            "sim"
        ]
    );
    for s in SERVICES {
        assert!(
            stdout.contains(&format!("{s} stopped (exit status 0)")),
            "{stdout}"
        );
    }
    assert!(stdout.contains("stale iceoryx2 node"), "{stdout}");
}

#[test]
fn a_second_run_of_the_same_prefix_is_refused_with_the_holders_pid() {
    let mut w = World::new("lock");
    let run = w.start_run(&[]);
    let first_pid = w.children[run].id();
    let out = w.cmd(&["run", "--sim"]).output().unwrap();
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains(&format!("another `tandem run` (pid {first_pid})"))
            && err.contains(&format!("kill -TERM {first_pid}")),
        "{err}"
    );
    // The refused run started nothing.
    assert_eq!(
        w.log()
            .iter()
            .filter(|l| l.starts_with("start can-io"))
            .count(),
        1
    );
    assert!(w.interrupt(run).status.success());
}

#[test]
fn a_killed_service_makes_the_supervisor_send_safe_stop_and_restart_it() {
    let mut w = World::new("crash");
    let run = w.start_run(&[]);
    let ipc = w.ipc();
    let commands = ipc
        .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
        .unwrap();
    let status = ipc.subscriber::<Status>(&topic::STATUS).unwrap();
    while commands.next().is_some() {}
    let victim = w.pid_of("trajectory");
    unsafe { libc::kill(victim, libc::SIGKILL) };

    let until = Instant::now() + Duration::from_secs(20);
    let safe_stop = loop {
        commands.wait(Duration::from_millis(50));
        if let Some(c) =
            std::iter::from_fn(|| commands.next()).find(|c| c.kind == CommandKind::SafeStop.code())
        {
            break c;
        }
        assert!(Instant::now() < until, "no SafeStop was published");
    };
    // can-io (the fake) latched the safe state for that command.
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        status.wait(Duration::from_millis(50));
        if std::iter::from_fn(|| status.next()).any(|s| {
            s.service == ServiceId::CanIo.code()
                && s.last_command_seq >= safe_stop.seq
                && s.state == ServiceState::Safe.code()
                && s.faults & fault::SERVICE_DIED != 0
        }) {
            break;
        }
        assert!(Instant::now() < until, "can-io never reported safe");
    }
    let log = w.wait_log(|l| {
        l.iter()
            .filter(|e| e.starts_with("start trajectory "))
            .count()
            == 2
    });
    assert_ne!(w.pid_of("trajectory"), victim, "{log:?}");
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains(&format!(
            "trajectory (pid {victim}) died: killed by signal 9 (SIGKILL)"
        )),
        "{stdout}"
    );
    assert!(stdout.contains("restarted trajectory"), "{stdout}");
    assert!(out.status.success(), "{stdout}");
}

#[test]
fn when_can_io_dies_the_supervisor_says_the_device_timeout_stops_the_motors() {
    let mut w = World::new("canio");
    let run = w.start_run(&[("TANDEM_FAKE_EXIT", "can-io:abort:300")]);
    // Crashes on every start: three restarts, then it stays down.
    w.wait_stdout("can-io stays down");
    assert_eq!(
        w.log()
            .iter()
            .filter(|e| e.starts_with("start can-io "))
            .count(),
        4
    );
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    assert!(stdout.contains("command timeout stops them"), "{stdout}");
    assert!(stdout.contains("SIGABRT"), "{stdout}");
    assert!(
        stdout.contains("can-io stays down: it was restarted 3 times already (max_restarts 3)"),
        "{stdout}"
    );
}

#[test]
fn a_service_ignoring_sigterm_is_killed_and_the_run_fails() {
    let mut w = World::new("straggler");
    let run = w.start_run(&[("TANDEM_FAKE_IGNORE_TERM", "impedance")]);
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    assert!(!out.status.success(), "{stdout}");
    assert!(
        stdout.contains("impedance did not stop within 3 s of SIGTERM: killed"),
        "{stdout}"
    );
    // The others still stopped, in order, after it.
    let stops: Vec<String> = w
        .log()
        .into_iter()
        .filter(|l| l.starts_with("stop "))
        .collect();
    assert_eq!(stops.len(), 5, "{stops:?}");
    assert!(stops[2].starts_with("stop trajectory"), "{stops:?}");
}

#[test]
fn status_and_set_are_answered_by_the_running_services() {
    let mut w = World::new("ops");
    let run = w.start_run(&[]);
    let st = w.cmd(&["status"]).output().unwrap();
    assert!(st.status.success(), "{}", text(&st.stderr));
    let table = text(&st.stdout);
    for s in SERVICES {
        assert!(
            table
                .lines()
                .any(|l| l.starts_with(&format!("{s} ")) && l.contains("active")),
            "{s} missing:\n{table}"
        );
    }
    let set = w.cmd(&["set", "mode", "playback"]).output().unwrap();
    assert_eq!(
        text(&set.stdout).trim(),
        "trajectory: mode playback requested (was transparent)",
        "{}",
        text(&set.stderr)
    );
    let again = w.cmd(&["set", "mode", "imu"]).output().unwrap();
    assert_eq!(
        text(&again.stdout).trim(),
        "trajectory: mode imu requested (was playback)"
    );
    let imp = w
        .cmd(&[
            "set",
            "impedance",
            "--joint",
            "RK",
            "--k-low",
            "120",
            "--k-high",
            "40",
            "--f-cut",
            "2",
        ])
        .output()
        .unwrap();
    assert!(
        text(&imp.stdout).starts_with("impedance: right_knee to k_low 120"),
        "{}{}",
        text(&imp.stdout),
        text(&imp.stderr)
    );
    let ctl = w
        .cmd(&["set", "controller", "controller-pd"])
        .output()
        .unwrap();
    assert_eq!(
        text(&ctl.stdout).trim(),
        "wecc: controller controller-pd requested"
    );
    let e = w.cmd(&["estop"]).output().unwrap();
    assert!(e.status.success(), "{}", text(&e.stderr));
    assert!(
        text(&e.stdout).starts_with("can-io: safe (estop) "),
        "{}",
        text(&e.stdout)
    );
    let table = text(&w.cmd(&["status"]).output().unwrap().stdout);
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("can-io ") && l.contains("safe") && l.contains("estop")),
        "{table}"
    );
    let r = w.cmd(&["resume"]).output().unwrap();
    assert_eq!(text(&r.stdout).trim(), "can-io: resumed (state active)");
    assert!(w.interrupt(run).status.success());
}

#[test]
fn without_services_commands_say_what_is_missing() {
    let w = World::new("none");
    let st = w.cmd(&["status"]).output().unwrap();
    assert!(!st.status.success());
    assert!(
        text(&st.stderr).contains(&format!(
            "no tandem services are running under prefix {}; start them with `tandem run --sim`",
            w.prefix
        )),
        "{}",
        text(&st.stderr)
    );
    let set = w.cmd(&["set", "mode", "imu"]).output().unwrap();
    assert!(!set.status.success());
    assert!(
        text(&set.stderr)
            .contains("no trajectory service answered within 1 s: is `tandem run` running"),
        "{}",
        text(&set.stderr)
    );
    // Validation happens before anything is sent.
    let bad = w.cmd(&["set", "profile", "Z9"]).output().unwrap();
    assert!(text(&bad.stderr).contains("unknown impedance profile `Z9`"));
    // The real buses: this host has no can0, so the preflight refuses
    // before anything starts, naming the interface and the fix.
    if !Path::new("/sys/class/net/can0").exists() {
        for args in [&["run"][..], &["run", "--sim", "--bus", "socketcan"]] {
            let real = w.cmd(args).output().unwrap();
            assert!(!real.status.success());
            let err = text(&real.stderr);
            assert!(
                err.contains("CAN interface can0 does not exist")
                    && err.contains("ip link set can0 up type can bitrate 1000000"),
                "{err}"
            );
            assert_eq!(err.lines().count(), 1, "{err}");
        }
        assert!(w.log().is_empty(), "nothing was started");
    }
    let shm = w.cmd(&["run", "--bus", "shm"]).output().unwrap();
    assert!(!shm.status.success());
    let err = text(&shm.stderr);
    assert!(err.contains("--bus shm") && err.contains("--sim"), "{err}");
}

#[test]
fn missing_service_binaries_are_named() {
    let w = World::new("missing");
    std::fs::remove_file(w.dir.join("tandem-wecc")).unwrap();
    let out = w
        .cmd(&["run", "--sim", "--duration", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains(&Path::new(&w.dir).join("tandem-wecc").display().to_string())
            && err.contains("cargo build --workspace --bins"),
        "{err}"
    );
    assert!(w.log().is_empty(), "nothing was started");
}

//! `tandem run`, `status`, `set`, `estop` against `tandem-fake-service`
//! standing in for every service (symlinks `tandem-<name>` in a temp dir,
//! found through `TANDEM_SERVICE_BIN_DIR`). Needs
//! `cargo build --workspace --bins` first. Each test has its own
//! `tandem_e2e::Fixture` (iceoryx2 installation, temp dir, processes); it
//! judges from outside: exit codes, output lines, the fakes' log, and
//! samples read with its own subscriber.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use tandem_contract::codes::{CommandKind, ServiceId, ServiceState, fault};
use tandem_contract::sample::{OperatorCommand, Status};
use tandem_contract::topic;
use tandem_e2e::{Fixture, Proc};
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

/// One test's world: the fixture (prefix, processes, temp dir), the bin
/// dir of symlinks to the fake and the fakes' log in it.
struct World {
    bin_dir: PathBuf,
    fx: Fixture,
}

impl World {
    fn new(tag: &str) -> World {
        let fake = tandem_bin().with_file_name("tandem-fake-service");
        assert!(
            fake.exists(),
            "{} is not built; run `cargo build --workspace --bins` first",
            fake.display()
        );
        let fx = Fixture::new(tag);
        let bin_dir = fx.dir().join("bin");
        std::fs::create_dir_all(&bin_dir).unwrap();
        for s in SERVICES {
            std::os::unix::fs::symlink(&fake, bin_dir.join(format!("tandem-{s}"))).unwrap();
        }
        fx.set_env("TANDEM_SERVICE_BIN_DIR", &bin_dir);
        fx.set_env("TANDEM_FAKE_LOG", fx.dir().join("log"));
        World { bin_dir, fx }
    }

    fn log_path(&self) -> PathBuf {
        self.fx.dir().join("log")
    }

    fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(tandem_bin());
        c.args(args);
        c
    }

    /// Runs `tandem args` to its end.
    fn output(&self, args: &[&str]) -> Output {
        self.fx.output(&mut self.cmd(args))
    }

    /// `tandem run --sim` in the background, once it started wecc.
    fn start_run(&self, extra_env: &[(&str, &str)]) -> Proc {
        let mut c = self.cmd(&["run", "--sim", "--duration", "120"]);
        c.envs(extra_env.iter().copied());
        let run = self.fx.spawn(&mut c);
        self.wait_log(|l| l.iter().any(|e| e.starts_with("start wecc ")));
        run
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

    fn wait_stdout(&self, run: &Proc, needle: &str) {
        let until = Instant::now() + Duration::from_secs(20);
        while !run.stdout().contains(needle) {
            assert!(
                Instant::now() < until,
                "never printed {needle:?}: {}",
                run.stdout()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGINT to the run; its output once it exited.
    fn interrupt(&self, run: Proc) -> Output {
        run.signal(libc::SIGINT);
        run.finish()
    }

    fn ipc(&self) -> Ipc {
        self.fx.ipc("supervisor-test")
    }
}

fn text(o: &[u8]) -> String {
    String::from_utf8_lossy(o).into_owned()
}

#[test]
fn sigint_stops_can_io_first_then_the_chain_back_to_the_sim_and_exits_0() {
    let w = World::new("order");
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
    let w = World::new("lock");
    let run = w.start_run(&[]);
    let first_pid = run.pid();
    let out = w.output(&["run", "--sim"]);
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
    let w = World::new("crash");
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
fn when_can_io_dies_the_supervisor_says_no_frame_reaches_the_device() {
    let w = World::new("canio");
    let run = w.start_run(&[("TANDEM_FAKE_EXIT", "can-io:abort:300")]);
    // Crashes on every start: three restarts, then it stays down.
    w.wait_stdout(&run, "can-io stays down");
    assert_eq!(
        w.log()
            .iter()
            .filter(|e| e.starts_with("start can-io "))
            .count(),
        4
    );
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    assert!(
        stdout.contains("no frame reaches the Exo-H3 until a restarted can-io sends one"),
        "{stdout}"
    );
    assert!(stdout.contains("SIGABRT"), "{stdout}");
    assert!(
        stdout.contains("can-io stays down: it was restarted 3 times already (max_restarts 3)"),
        "{stdout}"
    );
}

#[test]
fn a_service_ignoring_sigterm_is_killed_and_the_run_fails() {
    let w = World::new("straggler");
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
    let w = World::new("ops");
    let run = w.start_run(&[]);
    let st = w.output(&["status"]);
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
    let set = w.output(&["set", "mode", "playback"]);
    assert_eq!(
        text(&set.stdout).trim(),
        "trajectory: mode playback requested (was transparent)",
        "{}",
        text(&set.stderr)
    );
    let again = w.output(&["set", "mode", "imu"]);
    assert_eq!(
        text(&again.stdout).trim(),
        "trajectory: mode imu requested (was playback)"
    );
    let imp = w.output(&[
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
    ]);
    assert!(
        text(&imp.stdout).starts_with("impedance: right_knee to k_low 120"),
        "{}{}",
        text(&imp.stdout),
        text(&imp.stderr)
    );
    let ctl = w.output(&["set", "controller", "controller-pd"]);
    assert_eq!(
        text(&ctl.stdout).trim(),
        "wecc: controller controller-pd requested"
    );
    let e = w.output(&["estop"]);
    assert!(e.status.success(), "{}", text(&e.stderr));
    assert!(
        text(&e.stdout).starts_with("can-io: safe (estop) "),
        "{}",
        text(&e.stdout)
    );
    let table = text(&w.output(&["status"]).stdout);
    assert!(
        table
            .lines()
            .any(|l| l.starts_with("can-io ") && l.contains("safe") && l.contains("estop")),
        "{table}"
    );
    let r = w.output(&["resume"]);
    assert_eq!(text(&r.stdout).trim(), "can-io: resumed (state active)");
    assert!(w.interrupt(run).status.success());
}

#[test]
fn without_services_commands_say_what_is_missing() {
    let w = World::new("none");
    let st = w.output(&["status"]);
    assert!(!st.status.success());
    assert!(
        text(&st.stderr).contains(&format!(
            "no tandem services are running under prefix {}; start them with `tandem run --sim`",
            w.fx.prefix()
        )),
        "{}",
        text(&st.stderr)
    );
    let set = w.output(&["set", "mode", "imu"]);
    assert!(!set.status.success());
    assert!(
        text(&set.stderr).contains(
            "no trajectory service acknowledged the set_mode within 1 s: is `tandem run` running"
        ),
        "{}",
        text(&set.stderr)
    );
    // Validation happens before anything is sent.
    let bad = w.output(&["set", "profile", "Z9"]);
    assert!(text(&bad.stderr).contains("unknown impedance profile `Z9`"));
    // The real buses: this host has no can0, so the preflight refuses
    // before anything starts, naming the interface and the fix.
    if !Path::new("/sys/class/net/can0").exists() {
        for args in [&["run"][..], &["run", "--sim", "--bus", "socketcan"]] {
            let real = w.output(args);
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
    let shm = w.output(&["run", "--bus", "shm"]);
    assert!(!shm.status.success());
    let err = text(&shm.stderr);
    assert!(err.contains("--bus shm") && err.contains("--sim"), "{err}");
}

#[test]
fn missing_service_binaries_are_named() {
    let w = World::new("missing");
    std::fs::remove_file(w.bin_dir.join("tandem-wecc")).unwrap();
    let out = w.output(&["run", "--sim", "--duration", "1"]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains(
            &Path::new(&w.bin_dir)
                .join("tandem-wecc")
                .display()
                .to_string()
        ) && err.contains("cargo build --workspace --bins"),
        "{err}"
    );
    assert!(w.log().is_empty(), "nothing was started");
}

/// The default `[supervisor] hang_timeout_ms` (deploy/config/tandem.toml).
const HANG_TIMEOUT: Duration = Duration::from_millis(300);
/// The status period of every service (docs/services.md).
const STATUS_PERIOD: Duration = Duration::from_millis(100);
/// What the detection may take beyond the timeout on a loaded test
/// machine: the supervisor's 50 ms wake, the status period, scheduling.
const HANG_MARGIN: Duration = Duration::from_millis(1_000);

#[test]
fn a_stopped_service_is_reported_hung_then_safe_stop_kill_and_restart() {
    let w = World::new("hung");
    let run = w.start_run(&[]);
    let ipc = w.ipc();
    let commands = ipc
        .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
        .unwrap();
    while commands.next().is_some() {}
    let victim = w.pid_of("wecc");
    let stopped = Instant::now();
    // SAFETY: stopping a process this test started (through the run).
    unsafe { libc::kill(victim, libc::SIGSTOP) };
    let line = format!("wecc (pid {victim}) hung: no status for ");
    w.wait_stdout(&run, &line);
    let detected = stopped.elapsed();
    eprintln!(
        "fake wecc stopped: reported hung {} ms later",
        detected.as_millis()
    );
    assert!(
        // Its last status may be up to one status period older than the stop.
        detected + STATUS_PERIOD >= HANG_TIMEOUT && detected <= HANG_TIMEOUT + HANG_MARGIN,
        "hung reported {} ms after SIGSTOP:\n{}",
        detected.as_millis(),
        run.stdout()
    );
    let safe_stop =
        std::iter::from_fn(|| commands.next()).find(|c| c.kind == CommandKind::SafeStop.code());
    assert!(safe_stop.is_some(), "no SafeStop for the hung wecc");
    // Killed (it was stopped, so only SIGKILL could end it) and restarted.
    let log = w.wait_log(|l| l.iter().filter(|e| e.starts_with("start wecc ")).count() == 2);
    assert_ne!(w.pid_of("wecc"), victim, "{log:?}");
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    let hung = stdout.lines().find(|l| l.contains(&line)).unwrap();
    assert!(
        hung.contains("(hang_timeout_ms 300)")
            && hung.contains("sent safe-stop")
            && hung.contains("killed it (killed by signal 9 (SIGKILL))")
            && hung.contains("ms after its last heartbeat"),
        "{hung}"
    );
    assert!(
        !stdout.contains(&format!("wecc (pid {victim}) died")),
        "{stdout}"
    );
    assert!(stdout.contains("restarted wecc (pid"), "{stdout}");
    assert!(out.status.success(), "{stdout}");
}

#[test]
fn can_io_whose_ticks_stand_still_is_hung_and_the_supervisor_says_so() {
    let w = World::new("stuckticks");
    let run = w.start_run(&[("TANDEM_FAKE_STUCK_TICKS", "can-io:500")]);
    let victim = w.pid_of("can-io");
    w.wait_stdout(
        &run,
        &format!("can-io (pid {victim}) hung: its status arrives but its ticks stood still"),
    );
    w.wait_log(|l| l.iter().filter(|e| e.starts_with("start can-io ")).count() >= 2);
    let out = w.interrupt(run);
    let stdout = text(&out.stdout);
    let hung = stdout
        .lines()
        .find(|l| l.contains(&format!("can-io (pid {victim}) hung")))
        .unwrap();
    assert!(
        hung.contains("can-io itself is hung: no frame reaches the Exo-H3"),
        "{hung}"
    );
    assert!(stdout.contains("restarted can-io (pid"), "{stdout}");
    // It skipped the commands sent before it started: latched once it is up.
    assert!(
        stdout.contains("sent safe-stop to the restarted can-io"),
        "{stdout}"
    );
}

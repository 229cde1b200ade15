//! The realtime pipeline end to end: `tandem run --sim` starts the
//! simulator and every service; the tests judge from outside, through their
//! own iceoryx2 subscribers under the run's private prefix, the
//! supervisor's output, and signals sent to the real processes. No timing
//! figure is asserted: these machines are not realtime.
use std::time::{Duration, Instant};

use tandem_contract::codes::{ReferenceSource, ServiceId, ServiceState, fault};
use tandem_contract::sample::{DriveCommand, JointState, Reference};
use tandem_contract::topic;
use tandem_e2e::{Fixture, Observer, Proc, bin_path};

const UP: Duration = Duration::from_secs(20);

/// One pipeline at a time: each is seven SCHED_FIFO processes on two cores,
/// and several at once starve each other into timeouts that test nothing.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn is_state(s: &tandem_contract::sample::Status, state: ServiceState) -> bool {
    s.state == state.code()
}

/// Starts `tandem run --sim` and waits until can-io renders commands.
fn start(tag: &str, extra: &[&str]) -> (Fixture, Proc, Observer) {
    start_in(Fixture::new(tag), extra)
}

/// [`start`] with a supervisor that waits 10 s before it calls a silent
/// service hung: for the tests that stall a service on purpose to watch
/// the layers below the supervisor degrade and recover (tests/tests/hangs.rs
/// tests the hang detection itself).
fn start_stalling(tag: &str) -> (Fixture, Proc, Observer) {
    let fx = Fixture::new(tag);
    let path = fx.dir().join("patient-supervisor.toml");
    let text = include_str!("../../deploy/config/tandem.toml").replacen(
        "hang_timeout_ms = 300",
        "hang_timeout_ms = 10000",
        1,
    );
    assert!(text.contains("hang_timeout_ms = 10000"));
    std::fs::write(&path, text).unwrap();
    let path = path.to_str().unwrap().to_string();
    start_in(fx, &["--config", &path])
}

fn start_in(fx: Fixture, extra: &[&str]) -> (Fixture, Proc, Observer) {
    let mut args = vec!["run", "--sim"];
    args.extend_from_slice(extra);
    let run = fx.start("tandem", &args);
    let mut obs = fx.observer();
    let active = obs.wait_status(ServiceId::CanIo, UP, |s| is_state(s, ServiceState::Active));
    assert!(
        active.is_some(),
        "can-io never became active:\n{}",
        run.output()
    );
    (fx, run, obs)
}

fn tandem_cli(fx: &Fixture, args: &[&str]) -> std::process::Output {
    fx.run("tandem", args)
}

fn stop(run: Proc) -> String {
    run.signal(libc::SIGINT);
    let status = run.wait_for(Duration::from_secs(20));
    let out = run.output();
    assert!(
        matches!(status, Some(s) if s.success()),
        "tandem run did not stop cleanly:\n{out}"
    );
    // No test here hangs a service past the supervisor's hang timeout.
    assert!(
        !out.contains(") hung: "),
        "a service was reported hung:\n{out}"
    );
    out
}

#[test]
fn the_chain_runs_at_100_hz_and_every_cycle_is_commanded() {
    let _serial = serial();
    let (_fx, run, obs) = start("chain", &[]);
    let states = obs
        .ipc()
        .subscriber::<JointState>(&topic::JOINT_STATE)
        .unwrap();
    let commands = obs
        .ipc()
        .subscriber::<DriveCommand>(&topic::DRIVE_COMMAND)
        .unwrap();
    let mut state_cycles = std::collections::BTreeSet::new();
    let mut command_cycles = std::collections::BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        while let Some(s) = states.next() {
            state_cycles.insert(s.header.cycle);
        }
        while let Some(c) = commands.next() {
            command_cycles.insert(c.header.cycle);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    // Cycles are consecutive: can-io publishes every 10th tick of its clock.
    let first = *state_cycles.first().unwrap();
    let last = *state_cycles.last().unwrap();
    assert!(last - first >= 300, "only {} cycles in 4 s", last - first);
    let matched = state_cycles
        .iter()
        .filter(|c| command_cycles.contains(c))
        .count();
    // The observer itself is not realtime and may miss a sample of either
    // topic; the chain answered every cycle it saw but a few.
    assert!(
        matched * 100 >= state_cycles.len() * 99,
        "{matched} of {} cycles had their command",
        state_cycles.len()
    );
    let out = stop(run);
    // Safe order: can-io stops first.
    let can_io = out.find("can-io stopped").expect(&out);
    for s in ["wecc stopped", "trajectory stopped", "sim stopped"] {
        assert!(
            out.find(s).expect(&out) > can_io,
            "{s} before can-io:\n{out}"
        );
    }
}

#[test]
fn a_second_run_refuses_to_start() {
    let _serial = serial();
    let (fx, run, _obs) = start("second", &[]);
    let o = tandem_cli(&fx, &["run", "--sim", "--duration", "1"]);
    assert!(!o.status.success());
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(
        text.contains("another `tandem run`") && text.contains("is running"),
        "{text}"
    );
    stop(run);
}

#[test]
fn kill_9_of_a_chain_service_holds_the_motors_and_it_is_restarted() {
    let _serial = serial();
    for name in [
        "tandem-trajectory",
        "tandem-impedance",
        "tandem-wecc",
        "tandem-imu-ingest",
        "tandem-sim",
    ] {
        let (fx, run, mut obs) = start(&format!("kill_{}", &name[7..]), &[]);
        let pid = fx.pid_of(name).expect(name);
        // SAFETY: killing a process this test started.
        unsafe { libc::kill(pid, libc::SIGKILL) };
        // Safe, and latched as a dead service (its own watchdogs may have
        // tripped first: telemetry for the sim, commands for wecc).
        let safe = obs.wait_status(ServiceId::CanIo, UP, |s| {
            is_state(s, ServiceState::Safe) && s.faults & fault::SERVICE_DIED != 0
        });
        assert!(safe.is_some(), "{name}: can-io not safe:\n{}", run.output());
        let until = Instant::now() + UP;
        while fx.pid_of(name).is_none_or(|p| p == pid) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(50));
        }
        let out = run.output();
        assert!(out.contains(&name[7..]), "{name} not reported:\n{out}");
        assert!(
            fx.pid_of(name).is_some_and(|p| p != pid),
            "{name} not restarted:\n{out}"
        );
        // Latched: motors stay held until the operator resumes. A resume is
        // refused while a transient fault is still active (the restarted
        // sim's telemetry, the restarted wecc's commands): the operator
        // sends it again once the fault clears.
        let until = Instant::now() + UP;
        loop {
            let r = tandem_cli(&fx, &["resume"]);
            if r.status.success() {
                break;
            }
            let err = String::from_utf8_lossy(&r.stderr);
            assert!(
                err.contains("faults active") && Instant::now() < until,
                "{name}: resume: {err}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
        assert!(
            obs.wait_status(ServiceId::CanIo, UP, |s| is_state(s, ServiceState::Active))
                .is_some()
        );
        stop(run);
    }
}

#[test]
fn estop_reaches_can_io_and_resume_restores_the_chain() {
    let _serial = serial();
    let (fx, run, mut obs) = start("estop", &[]);
    let o = tandem_cli(&fx, &["estop"]);
    let text = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        text.contains("ms") || text.contains("µs"),
        "the e-stop latency is reported: {text}"
    );
    let s = obs.status(ServiceId::CanIo).unwrap();
    assert_eq!(s.state, ServiceState::Safe.code());
    assert_eq!(s.last_safe_reason, fault::ESTOP);
    assert!(tandem_cli(&fx, &["resume"]).status.success());
    assert!(
        obs.wait_status(ServiceId::CanIo, UP, |s| is_state(s, ServiceState::Active))
            .is_some()
    );
    stop(run);
}

#[test]
fn a_stalled_controller_degrades_wecc_and_it_recovers() {
    let _serial = serial();
    let (fx, run, mut obs) = start_stalling("stall");
    let pid = fx.pid_of("tandem-impedance").unwrap();
    // SAFETY: our own child's child.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let degraded = obs.wait_status(ServiceId::Wecc, UP, |s| is_state(s, ServiceState::Degraded));
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGCONT) };
    assert!(
        degraded.is_some(),
        "wecc did not degrade:\n{}",
        run.output()
    );
    // Commands kept flowing (transparent), so can-io never went safe.
    assert_eq!(
        obs.status(ServiceId::CanIo).unwrap().state,
        ServiceState::Active.code()
    );
    assert!(
        obs.wait_status(ServiceId::Wecc, UP, |s| is_state(s, ServiceState::Active))
            .is_some()
    );
    stop(run);
}

#[test]
fn a_stale_teacher_fades_to_transparent_and_back() {
    let _serial = serial();
    let (fx, run, obs) = start_stalling("stale");
    let o = tandem_cli(&fx, &["set", "mode", "imu"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let refs = obs
        .ipc()
        .subscriber::<Reference>(&topic::REFERENCE)
        .unwrap();
    let wait_ref = |pred: &dyn Fn(&Reference) -> bool| {
        let until = Instant::now() + UP;
        while Instant::now() < until {
            if let Some(r) = refs.latest()
                && pred(&r)
            {
                return Some(r);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    };
    let live = wait_ref(&|r| {
        r.source == ReferenceSource::Imu.code() && r.gain == 1.0 && r.teacher_stale == 0
    });
    assert!(
        live.is_some(),
        "the live teacher was never rendered:\n{}",
        run.output()
    );
    let pid = fx.pid_of("tandem-imu-ingest").unwrap();
    // SAFETY: our own child's child.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let faded = wait_ref(&|r| r.teacher_stale == 1 && r.gain == 0.0);
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let faded = faded.expect("no fade to transparent");
    assert_eq!(faded.active, ReferenceSource::Transparent.code());
    assert!(
        wait_ref(&|r| r.teacher_stale == 0 && r.gain == 1.0).is_some(),
        "no recovery"
    );
    stop(run);
}

#[test]
fn without_realtime_privileges_it_still_runs_and_says_so() {
    let _serial = serial();
    let fx = Fixture::new("nort");
    // Without the capabilities and limits for realtime: no CAP_SYS_NICE or
    // CAP_IPC_LOCK, RLIMIT_RTPRIO 0, a small RLIMIT_MEMLOCK.
    let child = fx.spawn(
        std::process::Command::new("setpriv")
            .args([
                "--bounding-set=-sys_nice,-ipc_lock",
                "prlimit",
                "--rtprio=0:0",
                "--memlock=65536:65536",
            ])
            .arg(bin_path("tandem"))
            .args(["run", "--sim", "--duration", "4"]),
    );
    let mut obs = fx.observer();
    let active = obs.wait_status(ServiceId::CanIo, UP, |s| is_state(s, ServiceState::Active));
    drop(obs);
    let out = child.finish();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        active.is_some(),
        "the chain did not run unprivileged:\n{text}"
    );
    assert!(text.contains("SCHED_FIFO priority"), "no warning:\n{text}");
    assert!(text.contains("running SCHED_OTHER"), "{text}");
}

/// Starts a plug-in controller process under the run's prefix, selects it,
/// and checks that wecc renders it against the simulator, then switches back.
fn plug_in(tag: &str, controller: &str, mut cmd: std::process::Command) {
    let (fx, run, mut obs) = start(tag, &[]);
    let child = fx.spawn(&mut cmd);
    // A live reference makes the controller's torque non-zero.
    assert!(tandem_cli(&fx, &["set", "mode", "imu"]).status.success());
    let o = tandem_cli(&fx, &["set", "controller", controller]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let torques = obs
        .ipc()
        .subscriber::<tandem_contract::sample::InteractionTorque>(&topic::INTERACTION_TORQUE)
        .unwrap();
    let commands = obs
        .ipc()
        .subscriber::<DriveCommand>(&topic::DRIVE_COMMAND)
        .unwrap();
    let until = Instant::now() + UP;
    let mut rendered = false;
    while Instant::now() < until && !rendered {
        let mut latest_plugin = None;
        while let Some(t) = torques.next() {
            if tandem_contract::codes::decode_name(&t.controller) == Some(controller) {
                latest_plugin = Some(t);
            }
        }
        if let (Some(t), Some(c)) = (latest_plugin, commands.latest()) {
            // wecc renders the plug-in's torque (bounded by the guard).
            rendered = c.header.stamps_ns[tandem_contract::sample::Stage::Controller as usize]
                == t.header.stamps_ns[tandem_contract::sample::Stage::Controller as usize]
                && t.tau_des_nm.iter().any(|x| x.abs() > 0.01);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        rendered,
        "{controller} was never rendered:\n{}",
        run.output()
    );
    let wecc = obs.wait_status(ServiceId::Wecc, UP, |s| is_state(s, ServiceState::Active));
    assert!(wecc.is_some(), "wecc not active with {controller}");
    // Switching back is bumpless: across the switch the rendered interaction
    // torque moves at most the guard's rate (200 Nm/s = 2 Nm per cycle).
    while commands.next().is_some() {}
    let seen = std::thread::scope(|scope| {
        let switch = scope.spawn(|| tandem_cli(&fx, &["set", "controller", "impedance"]));
        let mut seen: Vec<DriveCommand> = Vec::new();
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            while let Some(c) = commands.next() {
                seen.push(c);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(switch.join().unwrap().status.success());
        seen
    });
    assert!(seen.len() > 100, "{} commands seen", seen.len());
    let mut largest = 0.0f64;
    for w in seen.windows(2) {
        let cycles = w[1].header.cycle.saturating_sub(w[0].header.cycle).max(1) as f64;
        for j in 0..6 {
            let step = (w[1].tau_interaction_nm[j] - w[0].tau_interaction_nm[j]).abs();
            largest = largest.max(step / cycles);
            assert!(
                step <= 2.0 * cycles + 1e-9,
                "joint {j} jumped {step} Nm in {cycles} cycles"
            );
        }
    }
    assert!(
        largest > 0.0,
        "the torque never moved: nothing was rendered"
    );
    assert_eq!(
        obs.status(ServiceId::CanIo).unwrap().state,
        ServiceState::Active.code()
    );
    child.signal(libc::SIGTERM);
    child.wait();
    stop(run);
}

#[test]
fn the_rust_plug_in_controller_runs_against_the_simulator() {
    let _serial = serial();
    plug_in(
        "plugrs",
        "pd",
        std::process::Command::new(bin_path("tandem-controller-pd")),
    );
}

#[test]
fn the_python_plug_in_controller_runs_against_the_simulator() {
    let _serial = serial();
    if std::env::var("TANDEM_SKIP_PYTHON").is_ok() {
        return;
    }
    let python = std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../services/controller-py/controller.py"
    );
    let mut cmd = std::process::Command::new(python);
    cmd.arg(script);
    plug_in("plugpy", "py-pd", cmd);
}

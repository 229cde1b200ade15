//! The chain across processes: trajectory, impedance, wecc (and the
//! plug-in controllers) started as binaries under a private
//! TANDEM_IPC_PREFIX; the test plays can-io (joint_state at 100 Hz in,
//! drive_command out) and the operator, and judges from outside.
//! Needs `cargo build --workspace --bins` first.
use std::path::PathBuf;

use std::process::Command;
use std::time::{Duration, Instant};

use tandem_contract::codes::{CommandKind, ReferenceSource, ServiceId, ServiceState, encode_name};
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::sample::*;
use tandem_contract::topic;
use tandem_e2e::{Fixture, Proc};
use tandem_ipc::{Ipc, Pub, Sub};
use tandem_rt::clock::monotonic_ns;

/// The test's world: its ports on the fixture's installation, the
/// processes it started by name, and the fixture last, so the ports drop
/// before it tears the installation down.
struct Rig {
    children: Vec<(String, Proc)>,
    ipc: Ipc,
    state: Pub<JointState>,
    teacher: Pub<TeacherAngles>,
    command: Pub<OperatorCommand>,
    drive: Sub<DriveCommand>,
    torque: Sub<InteractionTorque>,
    reference: Sub<Reference>,
    status: Sub<Status>,
    cycle: u64,
    seq: u64,
    last: std::collections::HashMap<u8, Status>,
    fx: Fixture,
}

impl Rig {
    fn new(tag: &str) -> Rig {
        let fx = Fixture::new(tag);
        let ipc = fx.ipc("chain-test");
        Rig {
            state: ipc.publisher(&topic::JOINT_STATE).unwrap(),
            teacher: ipc.publisher(&topic::TEACHER_ANGLES).unwrap(),
            command: ipc.publisher(&topic::OPERATOR_COMMAND).unwrap(),
            drive: ipc.subscriber(&topic::DRIVE_COMMAND).unwrap(),
            torque: ipc.subscriber(&topic::INTERACTION_TORQUE).unwrap(),
            reference: ipc.subscriber(&topic::REFERENCE).unwrap(),
            status: ipc.subscriber(&topic::STATUS).unwrap(),
            ipc,
            children: Vec::new(),
            cycle: 0,
            seq: 0,
            last: Default::default(),
            fx,
        }
    }

    fn start(&mut self, name: &str, env: &[(&str, &str)]) {
        let mut cmd = self.fx.bin(&format!("tandem-{name}"));
        cmd.envs(env.iter().copied());
        self.start_cmd(name, cmd);
    }

    fn start_cmd(&mut self, name: &str, mut cmd: Command) {
        let child = self.fx.spawn(&mut cmd);
        self.children.push((name.to_string(), child));
    }

    fn kill(&mut self, name: &str) {
        let i = self.children.iter().position(|(n, _)| n == name).unwrap();
        let (_, c) = self.children.remove(i);
        c.kill();
    }

    fn poll_status(&mut self) {
        while let Some(s) = self.status.next() {
            self.last.insert(s.service, s);
        }
    }

    /// Runs cycles (joint_state at 100 Hz, teacher at 0.2 rad) until `done` or a generous limit.
    fn run_until(&mut self, mut done: impl FnMut(&mut Rig, Option<&DriveCommand>) -> bool) -> bool {
        let until = Instant::now() + Duration::from_secs(20);
        while Instant::now() < until {
            let now = monotonic_ns();
            self.teacher
                .publish(TeacherAngles {
                    header: Header::new(0, now),
                    theta_rad: [0.2; 6],
                    sample_ns: now,
                    seq: self.cycle,
                    valid: 0x3f,
                    imu_present: 0x3f,
                    reserved: [0; 6],
                })
                .unwrap();
            let mut s = zero_joint_state();
            s.header = Header::new(self.cycle, now);
            s.header.stamp(Stage::CanIoState, monotonic_ns());
            s.valid = 0x3f;
            self.state.publish(s).unwrap();
            self.cycle += 1;
            std::thread::sleep(Duration::from_millis(10));
            self.poll_status();
            let mut any = false;
            while let Some(d) = self.drive.next() {
                any = true;
                if done(self, Some(&d)) {
                    return true;
                }
            }
            if !any && done(self, None) {
                return true;
            }
        }
        false
    }

    fn wait_for(&mut self, ids: &[ServiceId]) {
        let ok = self.run_until(|r, _| ids.iter().all(|id| r.last.contains_key(&id.code())));
        assert!(ok, "services never reported status: {ids:?}");
    }

    fn send(&mut self, kind: CommandKind, f: impl FnOnce(&mut OperatorCommand)) -> u64 {
        self.seq += 1;
        let mut c = OperatorCommand::empty(kind.code(), self.seq, tandem_rt::clock::monotonic_ns());
        for z in &mut c.impedance {
            z.f_cut_hz = 1.0;
        }
        f(&mut c);
        self.command.publish(c).unwrap();
        self.seq
    }

    fn acked(&mut self, id: ServiceId, seq: u64) {
        let ok = self.run_until(|r, _| {
            r.last
                .get(&id.code())
                .is_some_and(|s| s.last_command_seq >= seq)
        });
        assert!(ok, "{id:?} never acknowledged command {seq}");
    }
}

fn chain(tag: &str) -> Rig {
    let mut r = Rig::new(tag);
    for s in ["trajectory", "impedance", "wecc"] {
        r.start(s, &[]);
    }
    r.wait_for(&[ServiceId::Trajectory, ServiceId::Impedance, ServiceId::Wecc]);
    r
}

#[test]
fn every_cycle_gets_one_command_with_its_number_and_ordered_stamps() {
    let mut r = chain("order");
    let first = r.cycle;
    let mut seen = std::collections::BTreeMap::new();
    r.run_until(|r, d| {
        if let Some(d) = d {
            *seen.entry(d.header.cycle).or_insert(0) += 1;
            let h = &d.header;
            let (t, c, w) = (
                h.stamps_ns[Stage::Trajectory as usize],
                h.stamps_ns[Stage::Controller as usize],
                h.stamps_ns[Stage::Wecc as usize],
            );
            // A cycle rendered without its controller carries the joint
            // state's header: only the can-io and wecc slots are set.
            assert!(w > h.cycle_start_ns, "wecc stamp before the cycle: {h:?}");
            if c != 0 {
                assert!(
                    h.cycle_start_ns <= t && t < c && c < w,
                    "stamps out of order: {h:?}"
                );
            }
        }
        r.cycle > first + 100
    });
    let started = *seen.keys().next().expect("no command arrived");
    for k in started..first + 95 {
        assert_eq!(seen.get(&k), Some(&1), "cycle {k}: {:?}", seen.get(&k));
    }
}

#[test]
fn set_mode_and_set_profile_take_effect() {
    let mut r = chain("mode");
    let seq = r.send(CommandKind::SetMode, |c| {
        c.mode = ReferenceSource::Playback.code()
    });
    r.acked(ServiceId::Trajectory, seq);
    let before = r.last[&ServiceId::Trajectory.code()].rejected_inputs;
    assert!(
        before >= 1,
        "playback without a virtual teacher is refused and counted"
    );
    let seq = r.send(CommandKind::SetMode, |c| {
        c.mode = ReferenceSource::Imu.code()
    });
    r.acked(ServiceId::Trajectory, seq);
    let ok = r.run_until(|r, _| {
        r.reference
            .latest()
            .is_some_and(|x| x.source == ReferenceSource::Imu.code() && x.gain == 1.0)
    });
    assert!(ok, "reference never switched to imu");
    // Z_zero renders nothing; Z_stiff pulls toward the teacher.
    assert!(
        r.torque
            .latest()
            .unwrap()
            .tau_des_nm
            .iter()
            .all(|&t| t == 0.0)
    );
    let seq = r.send(CommandKind::SetProfile, |c| {
        c.name = encode_name("Z_stiff").unwrap()
    });
    r.acked(ServiceId::Impedance, seq);
    let ok = r.run_until(|_, d| d.is_some_and(|d| d.tau_interaction_nm.iter().all(|&t| t > 1.0)));
    assert!(ok, "Z_stiff never rendered a torque");
}

fn imu_mode(r: &mut Rig) {
    let seq = r.send(CommandKind::SetMode, |c| {
        c.mode = ReferenceSource::Imu.code()
    });
    r.acked(ServiceId::Trajectory, seq);
}

fn select(r: &mut Rig, name: &str) {
    let seq = r.send(CommandKind::SetController, |c| {
        c.name = encode_name(name).unwrap()
    });
    r.acked(ServiceId::Wecc, seq);
}

#[test]
fn wecc_renders_pd_when_selected_and_degrades_when_it_dies() {
    let mut r = chain("pd");
    r.start(
        "controller-pd",
        &[("TANDEM_PD_KP", "50"), ("TANDEM_PD_KD", "0")],
    );
    r.wait_for(&[ServiceId::Controller]);
    imu_mode(&mut r);
    // Impedance is at Z_zero: a torque in the command can only come from pd.
    select(&mut r, "pd");
    let ok =
        r.run_until(|_, d| d.is_some_and(|d| (d.tau_interaction_nm[0] - 50.0 * 0.2).abs() < 1e-6));
    assert!(ok, "pd's torque (Kp·θ_e = 10 Nm) never rendered");
    assert_eq!(
        r.last[&ServiceId::Wecc.code()].state,
        ServiceState::Active.code()
    );

    r.kill("controller-pd");
    let mut prev = f64::INFINITY;
    let ok = r.run_until(|r, d| {
        if let Some(d) = d {
            assert!(
                d.tau_interaction_nm[0] <= prev + 1e-9,
                "ramps down, never up"
            );
            prev = d.tau_interaction_nm[0];
        }
        prev == 0.0 && r.last[&ServiceId::Wecc.code()].state == ServiceState::Degraded.code()
    });
    assert!(ok, "wecc never degraded to zero interaction torque");

    r.start(
        "controller-pd",
        &[("TANDEM_PD_KP", "50"), ("TANDEM_PD_KD", "0")],
    );
    let ok = r.run_until(|r, d| {
        d.is_some_and(|d| (d.tau_interaction_nm[0] - 10.0).abs() < 1e-6)
            && r.last[&ServiceId::Wecc.code()].state == ServiceState::Active.code()
    });
    assert!(ok, "wecc never recovered when pd came back");
}

#[test]
fn the_python_controller_is_rendered_when_selected() {
    if std::env::var("TANDEM_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("TANDEM_SKIP_PYTHON=1: the Python controller test is skipped");
        return;
    }
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../controller-py/controller.py");
    let probe = Command::new(python())
        .args(["-c", "import iceoryx2"])
        .status();
    assert!(
        probe.is_ok_and(|s| s.success()),
        "python3 with iceoryx2 is needed: pip install -r services/controller-py/requirements.txt (or set TANDEM_SKIP_PYTHON=1)"
    );
    // The Python mirror must speak this build's layout.
    let layout = Fixture::new("py_layout");
    let out = layout.output(Command::new(python()).arg(&script).arg("--print-layout"));
    let tag = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        tag.trim(),
        tandem_contract::layout::layout_tag(),
        "ctypes mirror differs from the contract"
    );

    let mut r = chain("py");
    let mut cmd = Command::new(python());
    cmd.arg(&script).env("TANDEM_PY_KP", "40");
    r.start_cmd("controller-py", cmd);
    imu_mode(&mut r);
    select(&mut r, "py-pd");
    let ok =
        r.run_until(|_, d| d.is_some_and(|d| (d.tau_interaction_nm[0] - 40.0 * 0.2).abs() < 1e-6));
    assert!(ok, "the Python controller's torque (8 Nm) never rendered");
    let _ = &r.ipc;
}

/// The interpreter with the iceoryx2 bindings: `TANDEM_PYTHON` (set by
/// scripts/setup.sh when it had to make a virtualenv), else `python3`.
fn python() -> String {
    std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

//! The per-cycle body allocates nothing once warm.
use iceoryx2::prelude::*;
use tandem_contract::codes::ReferenceSource;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::sample::{Header, JointState, Reference, TeacherAngles};
use tandem_contract::topic;
use tandem_ipc::{Ipc, remove_shm_files};
use tandem_rt::pool::{PoolAllocator, count_system_allocations as count_allocations};
use tandem_trajectory::{Ports, Trajectory};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn the_cycle_body_allocates_nothing_after_warm_up() {
    let prefix = format!("tdm_traj_alloc_{}_", std::process::id());
    let mut c = Config::default();
    c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
    let ipc = Ipc::with_config("traj-alloc", &c).unwrap();
    let ports = Ports::open(&ipc).unwrap();
    let state_pub = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
    let teacher_pub = ipc
        .publisher::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .unwrap();
    let out = ipc.subscriber::<Reference>(&topic::REFERENCE).unwrap();
    let config = tandem_config::Config::embedded();
    let mut t = Trajectory::new(config.trajectory_stage().unwrap());
    t.on_command(&command_set_imu());
    // iceoryx2 0.10 allocates inside `loan_uninit` (one per sample sent):
    // measured here, so the assertion below is on what this crate adds.
    let warm_publish = (0..20)
        .map(|_| count_allocations(|| ports.reference.publish(blank_reference()).unwrap()).1)
        .last()
        .unwrap();
    assert_eq!(
        warm_publish, 0,
        "a warm publish reaches the system allocator"
    );
    while out.next().is_some() {}
    let mut published = 0;
    for k in 0..300u64 {
        let now = 1_000_000_000 + k * 10_000_000;
        let mut s = zero_joint_state();
        s.header = Header::new(k, now);
        teacher_pub
            .publish(TeacherAngles {
                header: Header::new(k, now),
                theta_rad: [0.2; 6],
                sample_ns: now,
                seq: k,
                valid: 0x3f,
                imu_present: 0x3f,
                reserved: [0; 6],
            })
            .unwrap();
        state_pub.publish(s).unwrap();
        let clock = move || now;
        let ((n, _), allocs) = count_allocations(|| t.run_once(&ports, clock));
        if k >= 10 {
            assert_eq!(allocs, 0, "cycle {k}: system allocations in a warm cycle");
        }
        published += n;
        while out.next().is_some() {}
    }
    assert_eq!(published, 300, "one reference per joint state");
    drop((ports, state_pub, teacher_pub, out, ipc));
    remove_shm_files(&prefix);
}

fn command_set_imu() -> tandem_contract::sample::OperatorCommand {
    let mut c = blank_command();
    c.kind = tandem_contract::codes::CommandKind::SetMode.code();
    c.mode = ReferenceSource::Imu.code();
    c
}

fn blank_command() -> tandem_contract::sample::OperatorCommand {
    tandem_contract::sample::OperatorCommand {
        header: Header::default(),
        seq: 1,
        kind: 0,
        mode: 0,
        joints: 0,
        reserved: [0; 5],
        impedance: [tandem_contract::sample::ImpedanceWire {
            k_low_nm_per_rad: 0.0,
            k_high_nm_per_rad: 0.0,
            f_cut_hz: 1.0,
        }; 6],
        name: [0; 32],
    }
}

#[test]
fn playback_without_a_virtual_teacher_is_refused_and_counted() {
    let config = tandem_config::Config::embedded();
    let mut t = Trajectory::new(config.trajectory_stage().unwrap());
    let mut c = blank_command();
    c.kind = tandem_contract::codes::CommandKind::SetMode.code();
    c.mode = ReferenceSource::Playback.code();
    t.on_command(&c);
    c.mode = 200;
    t.on_command(&c);
    assert_eq!(t.refused_commands(), 2);
    let mut s = tandem_contract::sample::Status {
        header: Header::default(),
        service: 0,
        state: 0,
        mode: 0,
        reserved: [0; 5],
        faults: 0,
        last_safe_reason: 0,
        cycles: 0,
        deadline_misses: 0,
        rejected_inputs: 0,
        last_command_seq: 0,
        latency_us: [0.0; 4],
    };
    t.fill_status(&mut s);
    assert_eq!(
        s.faults & tandem_contract::codes::fault::BAD_INPUT,
        tandem_contract::codes::fault::BAD_INPUT
    );
    assert_eq!(
        s.mode,
        ReferenceSource::Transparent.code(),
        "the request changed nothing"
    );
    assert!(s.rejected_inputs >= 2);
}

fn blank_reference() -> Reference {
    Reference {
        header: Header::default(),
        theta_des_rad: [0.0; 6],
        theta_act_rad: [0.0; 6],
        gain: 0.0,
        blend: 0.0,
        teacher_age_s: 0.0,
        source: 0,
        active: 0,
        clamped: 0,
        teacher_stale: 0,
        reserved: [0; 4],
    }
}

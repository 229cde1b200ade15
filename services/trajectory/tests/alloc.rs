//! The per-cycle body allocates nothing once warm.
use tandem_contract::codes::ReferenceSource;
use tandem_contract::sample::tests_support::{
    zero_command, zero_joint_state, zero_reference, zero_status,
};
use tandem_contract::sample::{Header, JointState, Reference, TeacherAngles};
use tandem_contract::topic;
use tandem_ipc::IsolatedIpc;
use tandem_rt::pool::{
    PoolAllocator, assert_warm_cycles_allocate_nothing, warm_system_allocations,
};
use tandem_trajectory::{Ports, Trajectory};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn the_cycle_body_allocates_nothing_after_warm_up() {
    let ipc = IsolatedIpc::new("traj-alloc").unwrap();
    let ports = Ports::open(&ipc).unwrap();
    let state_pub = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
    let teacher_pub = ipc
        .publisher::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .unwrap();
    let out = ipc.subscriber::<Reference>(&topic::REFERENCE).unwrap();
    let config = tandem_config::Config::embedded();
    let mut t = Trajectory::new(tandem_trajectory::stage_from_config(&config).unwrap());
    t.on_command(&command_set_imu());
    // iceoryx2 0.10 allocates inside `loan_uninit` (one per sample sent):
    // measured here, so the assertion below is on what this crate adds.
    let warm_publish =
        warm_system_allocations(20, || ports.reference.publish(zero_reference()).unwrap());
    assert_eq!(
        warm_publish, 0,
        "a warm publish reaches the system allocator"
    );
    while out.next().is_some() {}
    let mut published = 0;
    let now = |k: u64| 1_000_000_000 + k * 10_000_000;
    assert_warm_cycles_allocate_nothing(
        0..300,
        10,
        |k| {
            let mut s = zero_joint_state();
            s.header = Header::new(k, now(k));
            teacher_pub
                .publish(TeacherAngles {
                    header: Header::new(k, now(k)),
                    theta_rad: [0.2; 6],
                    sample_ns: now(k),
                    seq: k,
                    valid: 0x3f,
                    imu_present: 0x3f,
                    reserved: [0; 6],
                })
                .unwrap();
            state_pub.publish(s).unwrap();
        },
        |k| t.run_once(&ports, || now(k)).0,
        |_, n| {
            published += n;
            while out.next().is_some() {}
        },
    );
    assert_eq!(published, 300, "one reference per joint state");
}

fn command_set_imu() -> tandem_contract::sample::OperatorCommand {
    let mut c = zero_command();
    c.kind = tandem_contract::codes::CommandKind::SetMode.code();
    c.mode = ReferenceSource::Imu.code();
    c
}

#[test]
fn playback_without_a_virtual_teacher_is_refused_and_counted() {
    let config = tandem_config::Config::embedded();
    let mut t = Trajectory::new(tandem_trajectory::stage_from_config(&config).unwrap());
    let mut c = zero_command();
    c.kind = tandem_contract::codes::CommandKind::SetMode.code();
    c.mode = ReferenceSource::Playback.code();
    t.on_command(&c);
    c.mode = 200;
    t.on_command(&c);
    assert_eq!(t.refused_commands(), 2);
    let mut s = zero_status();
    t.fill_status(&mut s);
    assert_eq!(
        s.faults & tandem_contract::codes::fault::BAD_INPUT,
        tandem_contract::codes::fault::BAD_INPUT
    );
    assert_eq!(
        s.detail.source_requested,
        ReferenceSource::Transparent.code(),
        "the request changed nothing"
    );
    assert!(s.rejected_inputs >= 2);
}

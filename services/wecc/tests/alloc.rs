//! The per-cycle body allocates nothing once warm (no call reaches the system allocator: tandem_rt::pool recycles iceoryx2's per-sample block),
//! renders only the selected controller, and degrades without it.
use tandem_contract::codes::encode_name;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::sample::{DriveCommand, Header, InteractionTorque, JointState};
use tandem_contract::topic;
use tandem_ipc::IsolatedIpc;
use tandem_rt::pool::{
    PoolAllocator, assert_warm_cycles_allocate_nothing, warm_system_allocations,
};
use tandem_wecc::{CONTROLLER_DEADLINE_NS, Ports, Rendered, WeccService};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

fn state(cycle: u64) -> JointState {
    let mut s = zero_joint_state();
    s.header = Header::new(cycle, cycle * 10_000_000);
    s
}

fn torque(cycle: u64, name: &str, tau: f64) -> InteractionTorque {
    InteractionTorque {
        header: Header::new(cycle, cycle * 10_000_000),
        tau_des_nm: [tau; 6],
        theta_e_rad: [0.0; 6],
        controller: encode_name(name).unwrap(),
    }
}

fn service() -> WeccService {
    WeccService::new(tandem_wecc::stage_from_config(&tandem_config::Config::embedded()).unwrap())
}

#[test]
fn the_cycle_body_allocates_nothing_after_warm_up() {
    let ipc = IsolatedIpc::new("wecc-alloc").unwrap();
    let ports = Ports::open(&ipc).unwrap();
    let s_pub = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
    let t_pub = ipc
        .publisher::<InteractionTorque>(&topic::INTERACTION_TORQUE)
        .unwrap();
    let out = ipc
        .subscriber::<DriveCommand>(&topic::DRIVE_COMMAND)
        .unwrap();
    let mut w = service();
    // The commands are made first, so only the publish is counted.
    let mut commands = (0..20u64)
        .map(|k| {
            w.on_state(state(k), 0);
            w.on_time(u64::MAX / 2).unwrap()
        })
        .collect::<Vec<_>>()
        .into_iter();
    let warm_publish = warm_system_allocations(20, || {
        ports.drive.publish(commands.next().unwrap()).unwrap()
    });
    assert_eq!(
        warm_publish, 0,
        "a warm publish reaches the system allocator"
    );
    while out.next().is_some() {}
    assert_warm_cycles_allocate_nothing(
        20..200,
        30,
        |k| {
            s_pub.publish(state(k)).unwrap();
            t_pub.publish(torque(k, "impedance", 5.0)).unwrap();
        },
        |k| w.run_once(&ports, || k * 10_000_000).0,
        |k, n| {
            assert_eq!(n, 1, "cycle {k}");
            assert_eq!(out.latest().unwrap().header.cycle, k);
        },
    );
}

#[test]
fn only_the_selected_controller_is_rendered_and_silence_degrades() {
    let mut w = service();
    assert!(w.on_state(state(1), 0).is_none());
    assert!(
        w.on_torque(torque(1, "pd", 5.0)).is_none(),
        "pd is not selected"
    );
    let c = w.on_torque(torque(1, "impedance", 5.0)).unwrap();
    assert_eq!(
        (c.header.cycle, w.last_rendered()),
        (1, Some(Rendered::Controller))
    );
    // Cycle 2: the controller is late by one; its cycle-1 torque is held.
    w.on_state(state(2), 10);
    assert!(w.on_time(10 + CONTROLLER_DEADLINE_NS - 1).is_none());
    let held = w.on_time(10 + CONTROLLER_DEADLINE_NS).unwrap();
    assert_eq!(
        (held.header.cycle, w.last_rendered()),
        (2, Some(Rendered::Held))
    );
    // Cycle 3 and on: nothing → degraded, torque ramps to zero, never jumps.
    let mut prev = held.tau_interaction_nm[0];
    for k in 3..20 {
        w.on_state(state(k), k * 10);
        let c = w.on_time(u64::MAX / 2).unwrap();
        assert_eq!(
            (c.header.cycle, w.last_rendered()),
            (k, Some(Rendered::Degraded))
        );
        assert!(c.tau_interaction_nm[0] <= prev && c.tau_interaction_nm[0] >= 0.0);
        prev = c.tau_interaction_nm[0];
    }
    assert_eq!(prev, 0.0);
}

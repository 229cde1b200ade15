//! The per-cycle body allocates nothing once warm (no call reaches the system allocator: tandem_rt::pool recycles iceoryx2's per-sample block).
use tandem_contract::codes::{CommandKind, ReferenceSource, encode_name};
use tandem_contract::sample::tests_support::{zero_command, zero_reference};
use tandem_contract::sample::{Header, ImpedanceWire, OperatorCommand, Reference};
use tandem_impedance::ImpedanceService;
use tandem_rt::pool::PoolAllocator;
use tandem_service::controller::assert_run_once_allocates_nothing;

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

fn reference(cycle: u64) -> Reference {
    Reference {
        header: Header::new(cycle, cycle * 10_000_000),
        theta_des_rad: [0.2; 6],
        gain: 1.0,
        blend: 1.0,
        source: ReferenceSource::Imu.code(),
        active: ReferenceSource::Imu.code(),
        ..zero_reference()
    }
}

fn command(kind: CommandKind) -> OperatorCommand {
    OperatorCommand {
        kind: kind.code(),
        impedance: [ImpedanceWire {
            k_low_nm_per_rad: 100.0,
            k_high_nm_per_rad: 50.0,
            f_cut_hz: 1.0,
        }; 6],
        ..zero_command()
    }
}

#[test]
fn the_cycle_body_allocates_nothing_after_warm_up() {
    let mut z = ImpedanceService::new(tandem_config::Config::embedded()).unwrap();
    let mut set = command(CommandKind::SetProfile);
    set.name = encode_name("Z_stiff").unwrap();
    z.on_command(&set);
    let mut last = None;
    assert_run_once_allocates_nothing("imp-alloc", &mut z, reference, |t| last = Some(*t));
    let t = last.unwrap();
    assert!(
        t.tau_des_nm.iter().all(|&x| x > 1.0),
        "Z_stiff renders a torque: {:?}",
        t.tau_des_nm
    );
}

#[test]
fn invalid_commands_change_nothing_and_are_counted() {
    let mut z = ImpedanceService::new(tandem_config::Config::embedded()).unwrap();
    let before = z.stage().impedance().target_params();
    let mut unknown = command(CommandKind::SetProfile);
    unknown.name = encode_name("Z_nonexistent").unwrap();
    z.on_command(&unknown);
    let mut bad = command(CommandKind::SetImpedance);
    bad.joints = 0b11;
    bad.impedance[1].k_low_nm_per_rad = f64::NAN;
    z.on_command(&bad);
    let mut empty = command(CommandKind::SetImpedance);
    empty.joints = 0;
    z.on_command(&empty);
    assert_eq!(z.refused_commands(), 3);
    assert_eq!(
        z.stage().impedance().target_params(),
        before,
        "joint 0 untouched by the refused mask"
    );
    let mut good = command(CommandKind::SetImpedance);
    good.joints = 0b100;
    z.on_command(&good);
    let after = z.stage().impedance().target_params();
    assert_eq!(after[2].k_low_nm_per_rad, 100.0);
    assert_eq!(after[0], before[0]);
}

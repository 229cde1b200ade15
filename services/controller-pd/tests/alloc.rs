//! The per-cycle body allocates nothing once warm (no call reaches the system allocator: tandem_rt::pool recycles iceoryx2's per-sample block),
//! and the PD does what its doc says.
use tandem_contract::codes::{ReferenceSource, decode_name};
use tandem_contract::sample::tests_support::zero_reference;
use tandem_contract::sample::{Header, Reference};
use tandem_controller_pd::{PD_CONTROLLER, Pd, PdGains};
use tandem_rt::pool::PoolAllocator;
use tandem_service::controller::assert_run_once_allocates_nothing;

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

fn reference(cycle: u64, e: f64, gain: f64) -> Reference {
    Reference {
        header: Header::new(cycle, cycle * 10_000_000),
        theta_des_rad: [e; 6],
        gain,
        blend: 1.0,
        source: ReferenceSource::Imu.code(),
        active: ReferenceSource::Imu.code(),
        ..zero_reference()
    }
}

#[test]
fn the_cycle_body_allocates_nothing_after_warm_up() {
    let mut pd = Pd::new(PdGains::new(100.0, 2.0).unwrap());
    assert_run_once_allocates_nothing(
        "pd-alloc",
        &mut pd,
        |k| reference(k, 0.1, 1.0),
        |t| assert_eq!(decode_name(&t.controller), Some(PD_CONTROLLER)),
    );
}

#[test]
fn pd_is_proportional_plus_derivative_times_gain() {
    let (kp, kd) = (80.0, 3.0);
    let mut pd = Pd::new(PdGains::new(kp, kd).unwrap());
    let first = pd.step(&reference(1, 0.1, 0.5));
    for t in first.tau_des_nm {
        assert!(
            (t - 0.5 * kp * 0.1).abs() < 1e-9,
            "no derivative on the first sample: {t}"
        );
    }
    let second = pd.step(&reference(2, 0.12, 0.5));
    let expect = 0.5 * (kp * 0.12 + kd * 0.02 / 0.01);
    assert!(
        (second.tau_des_nm[0] - expect).abs() < 1e-9,
        "{}",
        second.tau_des_nm[0]
    );
    let after_gap = pd.step(&reference(100, 0.12, 0.5));
    assert!(
        (after_gap.tau_des_nm[0] - 0.5 * kp * 0.12).abs() < 1e-9,
        "a gap resets the derivative"
    );
}

#[test]
fn bad_input_holds_the_previous_torque_and_is_counted() {
    let mut pd = Pd::new(PdGains::new(100.0, 0.0).unwrap());
    let good = pd.step(&reference(1, 0.1, 1.0));
    let nan = pd.step(&reference(2, f64::NAN, 1.0));
    assert_eq!(nan.tau_des_nm, good.tau_des_nm);
    assert!(nan.theta_e_rad.iter().all(|e| e.is_finite()));
    let bad_gain = pd.step(&reference(3, 0.3, 7.0));
    assert_eq!(bad_gain.tau_des_nm, good.tau_des_nm);
    assert_eq!(pd.rejected_inputs(), 12);
    assert!(
        PdGains::new(-1.0, 0.0)
            .unwrap_err()
            .to_string()
            .contains("TANDEM_PD_KP")
    );
    assert!(PdGains::new(1.0, f64::NAN).is_err());
}

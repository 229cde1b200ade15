//! Every step function of the control library allocates nothing, proved
//! with a counting global allocator over thousands of steps with changing
//! (and partly invalid) inputs. Construction may allocate; steps may not.
use tandem_contract::codes::ReferenceSource;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::sample::{Header, InteractionTorque, TeacherAngles};
use tandem_control::impedance::{Impedance6, ImpedanceParams, JointSelection};
use tandem_control::imu::ImuToJoints;
use tandem_control::safety::{RomClamp, RomLimits, TorqueGuard};
use tandem_control::selector::{
    CYCLE_POINTS, Selector, SelectorInput, SelectorParams, TeacherSample, VirtualTeacher,
};
use tandem_control::stages::{ImpedanceStage, TrajectoryParams, TrajectoryStage, WeccStage};
use tandem_control::wecc::{
    FrictionParams, GravityModel, StanceDetector, StanceParams, Wecc, WeccInput, WeccParams,
    friction_duty, gravity_torques,
};
use tandem_control::{DT_CONTROL_S, N_JOINTS};
use tandem_rt::alloc_count::{CountingAllocator, count_allocations};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const STEPS: u64 = 5_000;

/// Gait-like input that changes every step; every 97th step carries a NaN.
fn input(k: u64, shift: f64) -> [f64; N_JOINTS] {
    let t = k as f64 * DT_CONTROL_S;
    let mut a = [0.0; N_JOINTS];
    for (i, v) in a.iter_mut().enumerate() {
        *v = 0.5 * (6.0 * t + shift + i as f64).sin();
    }
    if k.is_multiple_of(97) {
        a[(k as usize) % N_JOINTS] = f64::NAN;
    }
    a
}

fn params(k: f64, kh: f64) -> ImpedanceParams {
    ImpedanceParams {
        k_low_nm_per_rad: k,
        k_high_nm_per_rad: kh,
        f_cut_hz: 1.0,
    }
}

#[test]
fn the_counter_sees_an_allocation() {
    // Guards the guard: a test that counts nothing would pass everything.
    let (_, n) = count_allocations(|| std::hint::black_box(vec![1u8; 16]));
    assert!(n >= 1);
}

#[test]
fn impedance_safety_and_selector_steps_do_not_allocate() {
    let mut z = Impedance6::new([params(100.0, 50.0); N_JOINTS], DT_CONTROL_S).unwrap();
    let mut guard = TorqueGuard::new([40.0; N_JOINTS], 200.0, DT_CONTROL_S).unwrap();
    let mut rom = RomClamp::new(RomLimits::exo_h3(), &[0.0; N_JOINTS]);
    let cycle = [[0.1; CYCLE_POINTS]; N_JOINTS];
    let vt = VirtualTeacher::new(cycle, 2.6).unwrap();
    let mut sel = Selector::new(SelectorParams::default(), Some(vt)).unwrap();
    sel.request(ReferenceSource::Imu).unwrap();
    let mut imu = ImuToJoints::default();

    let (_, n) = count_allocations(|| {
        let mut acc = 0.0;
        for k in 0..STEPS {
            if k == 1000 {
                z.set_params(JointSelection::All, params(200.0, 100.0))
                    .unwrap();
                sel.request(ReferenceSource::Playback).unwrap();
            }
            if k == 3000 {
                sel.request(ReferenceSource::Transparent).unwrap();
            }
            let tau = z.step(&input(k, 0.0), &input(k, 0.4));
            let bounded = guard.step(&tau);
            let (clamped, _) = rom.step(&input(k, 1.0));
            let teacher = (!k.is_multiple_of(50)).then(|| TeacherSample {
                theta_rad: input(k, 0.2),
                stamp_s: k as f64 * DT_CONTROL_S,
                valid_mask: 0x3f,
            });
            let out = sel.step(&SelectorInput {
                now_s: k as f64 * DT_CONTROL_S,
                theta_act_rad: input(k, 0.5),
                teacher,
            });
            let q = [[1.0, 0.0, 0.01 * (k % 10) as f64, 0.0]; 6];
            let (angles, _) = imu.step(&q, if k.is_multiple_of(33) { 0x1f } else { 0x3f });
            acc += bounded[0] + clamped[1] + out.theta_des_rad[2] + angles[3];
        }
        std::hint::black_box(acc)
    });
    assert_eq!(n, 0, "{n} allocations in {STEPS} steps");
}

#[test]
fn wecc_steps_do_not_allocate() {
    let mut wecc = Wecc::new(WeccParams::default()).unwrap();
    let mut stance = StanceDetector::new(StanceParams::default()).unwrap();
    let model = GravityModel::default();
    let friction = FrictionParams {
        viscous_pct_per_rad_s: 4.0,
        coulomb_pct: 2.0,
        smoothing_rad_s: 0.05,
    };
    let (_, n) = count_allocations(|| {
        let mut acc = 0.0;
        for k in 0..STEPS {
            let p = (k % 100) as f64 / 100.0;
            let heel = [
                if p < 0.5 { 0.9 } else { 0.0 },
                if p >= 0.5 { 0.9 } else { 0.0 },
            ];
            let toe = [
                if p < 0.6 { 0.4 } else { 0.0 },
                if p > 0.4 { 0.4 } else { 0.0 },
            ];
            let s = stance.step(heel, toe);
            let g = gravity_torques(&model, &input(k, 0.0), s, 0.5);
            let out = wecc.step(&WeccInput {
                tau_interaction_nm: input(k, 0.1),
                theta_rad: input(k, 0.0),
                omega_rad_s: input(k, 0.3),
                tau_measured_nm: input(k, 0.2),
                heel,
                toe,
            });
            acc += g[0] + out.duty_pct[1] + friction_duty(&friction, input(k, 0.7)[2]);
        }
        std::hint::black_box(acc)
    });
    assert_eq!(n, 0, "{n} allocations in {STEPS} steps");
}

#[test]
fn the_chain_stages_do_not_allocate() {
    let mut trajectory = TrajectoryStage::new(
        TrajectoryParams {
            selector: SelectorParams::default(),
            rom: RomLimits::exo_h3(),
            source: ReferenceSource::Imu,
        },
        None,
    )
    .unwrap();
    let mut impedance = ImpedanceStage::new([params(200.0, 100.0); N_JOINTS], 0.5).unwrap();
    let mut wecc = WeccStage::new(WeccParams::default(), [40.0; N_JOINTS], 200.0).unwrap();
    let mut state = zero_joint_state();
    let mut teacher = TeacherAngles {
        header: Header::new(0, 0),
        theta_rad: [0.0; N_JOINTS],
        sample_ns: 0,
        seq: 0,
        valid: 0x3f,
        imu_present: 0x3f,
        reserved: [0; 6],
    };
    let (_, n) = count_allocations(|| {
        let mut acc = 0.0;
        for k in 0..STEPS {
            let now = k * 10_000_000;
            state.header = Header::new(k, now);
            state.theta_rad = input(k, 0.4);
            teacher.theta_rad = input(k, 0.0);
            teacher.sample_ns = now;
            let r = trajectory.step(now, &state, (!k.is_multiple_of(40)).then_some(&teacher));
            let t: InteractionTorque = impedance.step(&r);
            let d = if k.is_multiple_of(25) {
                wecc.step_without_controller(&state)
            } else {
                wecc.step(&state, &t)
            };
            acc += d.duty_pct[0];
        }
        std::hint::black_box(acc)
    });
    assert_eq!(n, 0, "{n} allocations in {STEPS} steps");
}

// Per-joint physics reads best indexed by joint: θ[i], ω[i], τ[i] side by side.
#![allow(clippy::needless_range_loop)]

use super::*;
use tandem_contract::Joint;

const DT: f64 = 0.001;

fn passive_student() -> StudentParams {
    StudentParams {
        stance_stiffness_nm_per_rad_kg: [0.0; 3],
        swing_stiffness_nm_per_rad_kg: [0.0; 3],
        stance_damping_nm_s_per_rad_kg: [0.0; 3],
        swing_damping_nm_s_per_rad_kg: [0.0; 3],
        muscle_feedforward: 0.0,
        amplitude_sd: 0.0,
        offset_sd_rad: 0.0,
        cadence_sd: 0.0,
        stride_sd: 0.0,
        stride_amplitude_sd: 0.0,
        phase_pull_per_s: 0.0,
        adaptation_fraction: 0.0,
        ground_contact: false,
        ..StudentParams::default()
    }
}

fn frictionless(mut p: PlantParams) -> PlantParams {
    for a in &mut p.actuator {
        a.coulomb_nm = 0.0;
        a.viscous_nm_s_per_rad = 0.0;
    }
    p.cuff_damping_nm_s_per_rad = [0.0; 3];
    p.stop_damping_nm_s_per_rad = 0.0;
    p.gauge_noise_sd_nm = 0.0;
    p
}

const FREE: [JointDriveInput; N_JOINTS] = [JointDriveInput::Free; N_JOINTS];

/// Positions (x, z) of one leg's masses, written out here from the
/// geometry rather than taken from the plant: (mass, x, z) of every point.
fn leg_points(
    q: [f64; 3],
    lt: f64,
    ls: f64,
    pts: &[(usize, f64, f64, f64)],
) -> Vec<(f64, f64, f64)> {
    let knee = [lt * q[0].sin(), -lt * q[0].cos()];
    let ps = q[0] - q[1];
    let ankle = [knee[0] + ls * ps.sin(), knee[1] - ls * ps.cos()];
    let psi = ps + q[2];
    pts.iter()
        .map(|&(seg, m, u, w)| {
            let (x, z) = match seg {
                0 => (u * q[0].sin(), -u * q[0].cos()),
                1 => (knee[0] + u * ps.sin(), knee[1] - u * ps.cos()),
                _ => (
                    ankle[0] + u * psi.cos() + w * psi.sin(),
                    ankle[1] + u * psi.sin() - w * psi.cos(),
                ),
            };
            (m, x, z)
        })
        .collect()
}

#[test]
fn a_passive_leg_settles_where_statics_says() {
    let mut pp = PlantParams::default();
    for a in &mut pp.actuator {
        a.coulomb_nm = 0.0; // no dead band: the rest pose is unique
        a.viscous_nm_s_per_rad = 3.0;
    }
    let mut plant = Plant::new(pp, passive_student(), 3).unwrap();
    let start = [0.5, 0.3, 0.1, -0.2, 0.6, -0.1];
    plant.set_exo_state(&start, &[0.0; N_JOINTS]);
    plant.student_mut().set_state(&start, &[0.0; N_JOINTS]);
    for _ in 0..60_000 {
        plant.step(DT, &FREE);
    }
    let qe = plant.readout().theta_rad;
    let qs = plant.student().theta_rad();
    let e = pp.exo;
    let s = *plant.student().segments();
    for leg in 0..2 {
        let b = leg * 3;
        let qe_l = [qe[b], qe[b + 1], qe[b + 2]];
        let qs_l = [qs[b], qs[b + 1], qs[b + 2]];
        let exo_pts = [
            (0, e.thigh_mass_kg, e.thigh_com_m, 0.0),
            (1, e.shank_mass_kg, e.shank_com_m, 0.0),
            (2, e.foot_mass_kg, e.foot_com_forward_m, e.foot_com_down_m),
        ];
        let st_pts = [
            (0, s.mass_kg[0], s.com_m[0], 0.0),
            (1, s.mass_kg[1], s.com_m[1], 0.0),
            (2, s.mass_kg[2], s.com_m[2], s.foot_com_down_m),
        ];
        let pe = leg_points(qe_l, e.thigh_length_m, e.shank_length_m, &exo_pts);
        let ps = leg_points(qs_l, s.length_m[0], s.length_m[1], &st_pts);
        // Moment of gravity about the hip of everything below it: zero when
        // the combined centre of mass hangs straight under the hip.
        let hip_moment: f64 = pe.iter().chain(&ps).map(|(m, x, _)| m * x).sum();
        assert!(
            hip_moment.abs() < 0.02 * 9.0,
            "leg {leg}: hip moment {hip_moment} kg·m"
        );
        // The knee likewise for the shank and foot of both.
        let knee_e = [e.thigh_length_m * qe_l[0].sin()];
        let knee_s = [s.length_m[0] * qs_l[0].sin()];
        let knee_moment: f64 = pe[1..]
            .iter()
            .map(|(m, x, _)| m * (x - knee_e[0]))
            .sum::<f64>()
            + ps[1..]
                .iter()
                .map(|(m, x, _)| m * (x - knee_s[0]))
                .sum::<f64>();
        assert!(
            knee_moment.abs() < 0.01 * 4.0,
            "leg {leg}: knee moment {knee_moment}"
        );
        // The feet carry their centre forward of the ankle: they hang
        // plantarflexed, beyond the exo's 30° range, so they rest on the stop.
        assert!(
            (qe_l[2] - pp.rom_min_rad[2]).abs() < 0.02,
            "ankle {}",
            qe_l[2]
        );
        assert!(qe_l[0].abs() < 0.1 && qe_l[1].abs() < 0.1, "{qe_l:?}");
    }
}

/// Runs a passive suspended leg for 5 s; returns (start, min, max, final) energy.
fn swing_energy(pp: PlantParams, dt: f64) -> (f64, f64, f64, f64, bool) {
    let start = [0.6, 0.4, 0.1, -0.3, 0.2, 0.0];
    let mut plant = Plant::new(pp, passive_student(), 4).unwrap();
    plant.set_exo_state(&start, &[0.0; N_JOINTS]);
    plant.student_mut().set_state(&start, &[0.0; N_JOINTS]);
    let e0 = plant.mechanical_energy_j();
    let (mut prev, mut min_e, mut max_e) = (e0, e0, e0);
    let mut monotone = true;
    for _ in 0..(5.0 / dt) as usize {
        plant.step(dt, &FREE);
        let e = plant.mechanical_energy_j();
        // Semi-implicit Euler: allow a per-step wiggle of 0.01 J.
        monotone &= e <= prev + 0.01;
        prev = e;
        min_e = min_e.min(e);
        max_e = max_e.max(e);
    }
    (e0, min_e, max_e, prev, monotone)
}

#[test]
fn energy_never_grows_with_friction_and_is_conserved_without() {
    let (e0, _, max_e, last, monotone) = swing_energy(PlantParams::default(), DT);
    assert!(monotone && max_e <= e0 + 0.01, "energy grew");
    let dissipated = e0 - last;
    assert!(dissipated > 1.0, "friction took no energy: {e0} -> {last}");
    // Without friction the energy stays within a band that is small against
    // what friction removed, and shrinks with the step (integration error,
    // not physics).
    let (_, lo1, hi1, _, _) = swing_energy(frictionless(PlantParams::default()), DT);
    let (_, lo2, hi2, _, _) = swing_energy(frictionless(PlantParams::default()), DT / 2.0);
    assert!(
        hi1 - lo1 < 0.1 * dissipated,
        "band {} vs {dissipated}",
        hi1 - lo1
    );
    assert!(
        hi2 - lo2 < 0.7 * (hi1 - lo1),
        "{} vs {}",
        hi2 - lo2,
        hi1 - lo1
    );
}

#[test]
fn friction_matches_its_parameters() {
    let a = ActuatorParams::default_for(0);
    assert_eq!(a.friction_nm(0.0), 0.0);
    for w in [0.5, 1.0, 2.0] {
        let expect = a.coulomb_nm + a.viscous_nm_s_per_rad * w; // tanh saturated
        assert!((a.friction_nm(w) - expect).abs() < 1e-6, "{w}");
        assert!((a.friction_nm(-w) + expect).abs() < 1e-6);
    }
    // Below the smoothing speed the Coulomb part is partial.
    let slow = a.friction_nm(0.5 * a.friction_smoothing_rad_s);
    assert!(slow > 0.0 && slow < 0.5 * a.coulomb_nm);
}

#[test]
fn motor_stall_no_load_and_back_emf() {
    let a = ActuatorParams::default_for(1);
    let v = 18.5;
    let stall = a.motor_torque_nm(100.0, v, 0.0);
    let formula = a.gear_efficiency * a.gear_ratio * a.torque_constant_nm_per_a * v
        / a.winding_resistance_ohm;
    assert!((stall - formula).abs() < 1e-9);
    // Plausible against the manual: above the 35 Nm net, near the 152 Nm peak.
    assert!(stall > 35.0 && stall < 200.0, "{stall}");
    let no_load = v / (a.gear_ratio * a.torque_constant_nm_per_a);
    assert!(a.motor_torque_nm(100.0, v, no_load).abs() < 1e-9);
    let mut last = stall;
    for i in 1..10 {
        let t = a.motor_torque_nm(100.0, v, no_load * i as f64 / 10.0);
        assert!(t < last);
        last = t;
    }
    // Duty saturates at 100 %.
    assert_eq!(a.motor_torque_nm(150.0, v, 0.0), stall);
    // Back-EMF dominates the duty a slow movement needs.
    let (visc, coul) = a.equivalent_compensation(v);
    assert!(visc > 20.0 && coul > 0.5 && coul < 5.0, "{visc} {coul}");
}

#[test]
fn cuff_torque_sign_and_value() {
    let pp = frictionless(PlantParams::default());
    let mut plant = Plant::new(pp, passive_student(), 5).unwrap();
    let zero = [0.0; N_JOINTS];
    let mut exo = zero;
    exo[Joint::RightKnee.index()] = 0.3;
    exo[Joint::LeftHip.index()] = -0.1;
    plant.set_exo_state(&exo, &zero);
    plant
        .student_mut()
        .set_state(&[0.2; N_JOINTS].map(|_| 0.0), &zero);
    let s0 = plant.student().theta_rad();
    plant.step(DT, &FREE);
    let t = plant.tau_interaction_nm();
    let rk = Joint::RightKnee.index();
    let lh = Joint::LeftHip.index();
    assert!((t[rk] - pp.cuff_stiffness_nm_per_rad[1] * 0.3).abs() < 1e-9);
    assert!((t[lh] + pp.cuff_stiffness_nm_per_rad[0] * 0.1).abs() < 1e-9);
    // The student is pulled towards the more flexed exo knee.
    let s1 = plant.student().omega_rad_s();
    assert!(s1[rk] > 0.0 && s1[lh] < 0.0, "{s0:?} {s1:?}");
}

#[test]
fn a_held_joint_stays_and_the_gauge_carries_link_gravity_plus_cuff() {
    let pp = PlantParams {
        gauge_noise_sd_nm: 0.0,
        ..PlantParams::default()
    };
    let mut plant = Plant::new(pp, passive_student(), 6).unwrap();
    let pose = [0.4, 0.2, 0.0, 0.4, 0.2, 0.0];
    plant.set_exo_state(&pose, &[0.0; N_JOINTS]);
    plant.student_mut().set_state(&pose, &[0.0; N_JOINTS]);
    let hold = [JointDriveInput::Hold; N_JOINTS];
    for _ in 0..5_000 {
        plant.step(DT, &hold);
    }
    let r = plant.readout();
    let g = plant.exo_gravity_hold_nm();
    let t = plant.tau_interaction_nm();
    for i in 0..N_JOINTS {
        // The hold is stiff: a few degrees under the leg's weight at most.
        assert!(
            (r.theta_rad[i] - pose[i]).abs() < 0.1,
            "{i}: {}",
            r.theta_rad[i]
        );
        // At rest the gauge reads the exo link's holding torque plus the
        // torque on the wearer.
        assert!((r.tau_joint_nm[i] - (g[i] + t[i])).abs() < 0.05, "{i}");
    }
    // The student's passive thigh hangs on the cuff: the exo pushes it up.
    assert!(t[0] > 1.0, "{t:?}");
}

#[test]
fn same_seed_same_state_bit_for_bit() {
    let run = |seed| {
        let mut p = Plant::new(PlantParams::default(), StudentParams::default(), seed).unwrap();
        for k in 0..3_000 {
            let mut d = p.ideal_compensation_duty_pct().map(JointDriveInput::Duty);
            if k % 500 < 50 {
                d[2] = JointDriveInput::Hold;
            }
            p.step(DT, &d);
        }
        (p.readout(), p.student().theta_rad())
    };
    let (a, sa) = run(11);
    let (b, sb) = run(11);
    let (c, _) = run(12);
    assert_eq!(format!("{a:?}{sa:?}"), format!("{b:?}{sb:?}"));
    assert_ne!(format!("{a:?}"), format!("{c:?}"));
}

#[test]
fn bad_inputs_are_refused_and_counted() {
    let mut p = Plant::new(PlantParams::default(), StudentParams::default(), 1).unwrap();
    let before = p.readout();
    p.step(f64::NAN, &FREE);
    p.step(0.0, &FREE);
    p.step(0.5, &FREE);
    assert_eq!(p.rejected_inputs(), 3);
    assert_eq!(p.readout().theta_rad, before.theta_rad);
    let mut d = FREE;
    d[0] = JointDriveInput::Duty(f64::INFINITY);
    p.step(DT, &d);
    assert_eq!(p.rejected_inputs(), 4);
    assert!(p.readout().tau_motor_nm[0] == 0.0);
    let mut bad = PlantParams::default();
    bad.cuff_stiffness_nm_per_rad[1] = -5.0;
    let e = Plant::new(bad, StudentParams::default(), 1).unwrap_err();
    assert!(e.to_string().contains("cuff_stiffness") && e.to_string().contains("set it to"));
}

#[test]
fn foot_pressure_follows_contact() {
    let mut p = Plant::new(PlantParams::default(), StudentParams::default(), 2).unwrap();
    let (mut stance_heel, mut swing_max) = (0.0f64, 0.0f64);
    for _ in 0..5_000 {
        let d = p.ideal_compensation_duty_pct().map(JointDriveInput::Duty);
        p.step(DT, &d);
        let r = p.readout();
        assert!(r.heel.iter().chain(&r.toe).all(|v| (0.0..=1.0).contains(v)));
        if p.student().in_stance(Leg::Right) {
            stance_heel = stance_heel.max(r.heel[0]);
        } else {
            swing_max = swing_max.max(r.heel[0]).max(r.toe[0]);
        }
    }
    assert!(
        stance_heel > 0.8 && swing_max < 0.15,
        "{stance_heel} {swing_max}"
    );
}

/// Mean |cuff torque| per body mass, averaged over the joints, with a
/// best-case transparent drive (true friction, back-EMF and exo gravity
/// cancelled, link and motor inertia not).
fn transparent_nm_per_kg(speed_kmh: f64, seed: u64) -> f64 {
    let sp = StudentParams {
        speed_kmh,
        ..StudentParams::follower()
    };
    let mut p = Plant::new(PlantParams::default(), sp, seed).unwrap();
    let mut sum = 0.0;
    let mut n = 0usize;
    for step in 0..40_000 {
        let d = p.ideal_compensation_duty_pct();
        p.step(DT, &d.map(JointDriveInput::Duty));
        if step > 10_000 {
            sum += p.tau_interaction_nm().iter().map(|t| t.abs()).sum::<f64>();
            n += N_JOINTS;
        }
    }
    assert_eq!(p.rejected_inputs(), 0);
    sum / n as f64 / sp.body_mass_kg
}

/// The plant's transparency with the earlier, deterministic student (the
/// person's own rhythm and corrections add their own torque, which this
/// test of the drive and the cuff does not ask about).
#[test]
fn transparent_interaction_rises_with_speed_and_is_small() {
    let t: Vec<f64> = [0.5, 1.1, 1.5]
        .iter()
        .map(|&v| (1..=3).map(|s| transparent_nm_per_kg(v, s)).sum::<f64>() / 3.0)
        .collect();
    eprintln!("transparent mean |tau_int| Nm/kg at 0.5/1.1/1.5 km/h: {t:?}");
    assert!(t[0] < t[1] && t[1] < t[2], "{t:?}");
    assert!(t.iter().all(|&x| x > 0.001 && x < 0.3), "{t:?}");
}

#[test]
fn cuff_slack_carries_almost_nothing_at_rest_then_the_cuff_stiffness() {
    let s = 0.026;
    for x in [-0.2, -0.05, 0.003, 0.01, 0.08, 0.3] {
        let (d, slope) = cuff_deflection(x, s);
        // Within the slack far less than a linear cuff; beyond it the
        // linear cuff shifted by the slack, with its full slope.
        if x.abs() < 0.5 * s {
            assert!(d.abs() < 0.1 * x.abs(), "{x}: {d}");
            assert!(slope < 0.25, "{x}: {slope}");
        }
        if x.abs() > 3.0 * s {
            assert!((d - (x - s * x.signum())).abs() < 0.01 * s, "{x}: {d}");
            assert!(slope > 0.98, "{x}: {slope}");
        }
        assert_eq!(d.signum(), x.signum());
        // The potential's gradient is the deflection (energy bookkeeping).
        let h = 1e-6;
        let fd = (cuff_potential(x + h, s) - cuff_potential(x - h, s)) / (2.0 * h);
        assert!((fd - d).abs() < 1e-6, "{x}: {fd} vs {d}");
    }
    assert_eq!(cuff_deflection(0.1, 0.0), (0.1, 1.0));
    assert_eq!(cuff_potential(0.1, 0.0), 0.5 * 0.1 * 0.1);
}

#[test]
fn gauge_offset_and_drift_have_their_configured_spread_and_time_scale() {
    // The gauge is a readout: the same seed with and without its errors
    // moves identically, so the readings differ by offset + drift alone.
    let errs = PlantParams {
        gauge_offset_sd_nm: 0.3,
        gauge_drift_sd_nm: 0.3,
        gauge_drift_time_s: 2.0,
        ..PlantParams::default()
    };
    let (mut at_start, mut late, mut step) = (Vec::new(), Vec::new(), 0.0f64);
    for seed in 1..=4 {
        let mut a = Plant::new(errs, passive_student(), seed).unwrap();
        let mut b = Plant::new(PlantParams::default(), passive_student(), seed).unwrap();
        let mut first = [0.0; N_JOINTS];
        let mut last = [0.0; N_JOINTS];
        for n in 0..8_000 {
            a.step(DT, &FREE);
            b.step(DT, &FREE);
            let (ga, gb) = (a.readout().tau_joint_nm, b.readout().tau_joint_nm);
            let d: JointArray = std::array::from_fn(|i| ga[i] - gb[i]);
            if n == 0 {
                first = d;
            }
            if n > 0 {
                step = step.max(
                    d.iter()
                        .zip(&last)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f64::max),
                );
            }
            last = d;
        }
        at_start.extend(first);
        // Four time constants on: the drift has renewed itself.
        late.extend(last.iter().zip(&first).map(|(l, f)| l - f));
    }
    let sd = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    // Offset and drift together: √(0.3² + 0.3²) ≈ 0.42 Nm.
    assert!((0.25..0.65).contains(&sd(&at_start)), "{at_start:?}");
    // The drift's change over 4 time constants: ≈ 0.3·√2 Nm.
    assert!((0.2..0.7).contains(&sd(&late)), "{late:?}");
    // Slow: a 1 ms step moves it by a few thousandths at most.
    assert!(step < 0.05, "{step}");
}

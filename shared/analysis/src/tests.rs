use super::*;

const STRIDE: usize = 100;
const N: usize = 1050;
/// Left heel strikes half a stride after the right.
const OFFSET: [usize; 2] = [0, 50];

/// Heel loaded for the first 60 % of each stride, strikes at k·STRIDE + offset.
fn heel(i: usize, leg: usize) -> f64 {
    let p = (i + STRIDE - OFFSET[leg]) % STRIDE;
    if p < 60 { 1.0 } else { 0.0 }
}

fn phase(i: usize, leg: usize) -> f64 {
    ((i + STRIDE - OFFSET[leg]) % STRIDE) as f64 / STRIDE as f64
}

/// Hip, knee, ankle of a gait: sines with per-kind amplitude, left scaled.
fn angles(i: usize, left_scale: f64) -> JointArray {
    std::array::from_fn(|j| {
        let (leg, kind) = (j / 3, j % 3);
        let amp = [0.4, 0.6, 0.2][kind] * if leg == 1 { left_scale } else { 1.0 };
        amp * (2.0 * std::f64::consts::PI * phase(i, leg)).sin()
    })
}

fn synthetic() -> Recording {
    let t_s: Vec<f64> = (0..N).map(|i| i as f64 * 0.01).collect();
    let theta: Vec<JointArray> = (0..N).map(|i| angles(i, 1.0)).collect();
    let teacher: Vec<JointArray> = (0..N).map(|i| angles(i, 1.5)).collect();
    let theta_e: Vec<JointArray> = teacher
        .iter()
        .zip(&theta)
        .map(|(t, s)| std::array::from_fn(|j| t[j] - s[j]))
        .collect();
    Recording {
        heel: Some((0..N).map(|i| [heel(i, 0), heel(i, 1)]).collect()),
        teacher_heel_strike: Some(
            (0..N)
                .map(|i| {
                    ((i % STRIDE == OFFSET[0]) as u8) | (((i % STRIDE == OFFSET[1]) as u8) << 1)
                })
                .collect(),
        ),
        tau_des_nm: Some(theta_e.iter().map(|e| e.map(|x| 80.0 * x)).collect()),
        tau_interaction_nm: None,
        theta_e_rad: Some(theta_e),
        tau_joint_nm: Some(
            (0..N)
                .map(|i| [if i % 2 == 0 { 7.0 } else { -7.0 }; 6])
                .collect(),
        ),
        tau_gravity_nm: Some(vec![[0.0; 6]; N]),
        theta_act_rad: Some(theta),
        teacher_rad: Some(teacher),
        student_foot_m: Some(
            (0..N)
                .map(|i| [0.1 * phase(i, 0), 0.2 * phase(i, 1)])
                .collect(),
        ),
        teacher_foot_m: Some(
            (0..N)
                .map(|i| [0.3 * phase(i, 0), 0.3 * phase(i, 1)])
                .collect(),
        ),
        teacher_obstacle: Some((0..N).map(|i| (500..600).contains(&i) as u8).collect()),
        t_s,
    }
}

/// Round numbers, so the foot heights below are computed by hand.
const LEG: LegGeometry = LegGeometry {
    thigh_m: 0.4,
    shank_m: 0.4,
    foot_m: 0.2,
    ankle_height_m: 0.05,
    heel_back_m: 0.05,
};

const P: Params = Params {
    body_mass_kg: 70.0,
    skip_s: 0.0,
    student_leg: LEG,
    teacher_leg: LEG,
};

#[test]
fn student_steps_start_at_the_known_heel_strikes() {
    let r = synthetic();
    let s = student_steps(r.heel.as_ref().unwrap(), 0);
    // Right strikes at 100, 200, ... (sample 0 has no unloaded heel before it).
    assert_eq!(s[0][0], (100, 200));
    assert_eq!(s[0].len(), 9);
    assert_eq!(s[1][0], (50, 150));
    assert!(
        s[1].iter()
            .all(|&(a, b)| b - a == STRIDE && a % STRIDE == 50)
    );
}

#[test]
fn teacher_steps_follow_the_flags_and_skip() {
    let r = synthetic();
    let s = teacher_steps(r.teacher_heel_strike.as_ref().unwrap(), 250);
    assert_eq!(s[0].first(), Some(&(300, 400)));
    assert_eq!(s[1].first(), Some(&(250, 350)));
}

#[test]
fn cycle_of_a_periodic_signal_has_its_shape_and_no_spread() {
    let r = synthetic();
    let s = student_steps(r.heel.as_ref().unwrap(), 0);
    let hip = joint(r.theta_act_rad.as_ref().unwrap(), 0);
    let c = cycle(&hip, &s[0]).unwrap();
    for k in 0..CYCLE_POINTS {
        let want = 0.4 * (2.0 * std::f64::consts::PI * k as f64 / 100.0).sin();
        assert!(
            (c.mean[k] - want).abs() < 1e-9,
            "point {k}: {} vs {want}",
            c.mean[k]
        );
        assert!(c.sd[k] < 1e-9);
    }
    assert!(cycle(&hip, &[]).is_none());
}

#[test]
fn slope_and_correlation_match_hand_computation() {
    // x = 0..3, y = 1,3,2,5: Sxy = 5.5, Sxx = 5, Syy = 8.75.
    let x = [0.0, 1.0, 2.0, 3.0];
    let y = [1.0, 3.0, 2.0, 5.0];
    assert!((ls_slope(&x, &y).unwrap() - 1.1).abs() < 1e-12);
    assert!((pearson(&x, &y).unwrap() - 5.5 / (5.0f64 * 8.75).sqrt()).abs() < 1e-12);
    assert!(ls_slope(&[1.0, 1.0], &[0.0, 2.0]).is_none());
    assert!(pearson(&x, &[2.0; 4]).is_none());
    let neg: Vec<f64> = y.iter().map(|v| -2.0 * v + 3.0).collect();
    assert!((pearson(&x, &neg).unwrap() + 5.5 / (5.0f64 * 8.75).sqrt()).abs() < 1e-12);
}

#[test]
fn analysis_of_a_synthetic_session_recovers_what_was_built_in() {
    let r = synthetic();
    let m = analyze(&r, &P);
    assert!(m.missing.is_empty(), "{:?}", m.missing);
    assert_eq!(m.student_steps, [9, 9]);
    let k = m.effective_stiffness_nm_per_rad.unwrap();
    assert!(k.iter().all(|k| (k - 80.0).abs() < 1e-9), "{k:?}");
    // |±7 Nm| / 70 kg everywhere.
    let t = m.transparency.unwrap();
    assert!(
        t.iter()
            .all(|x| (x.mean - 0.1).abs() < 1e-12 && x.sd < 1e-12 && x.n == 18)
    );
    // Teacher = 1.5 × student on the left and equal on the right: r = 1.
    let c = m.correlation.unwrap();
    assert!(c.iter().all(|x| (x.mean - 1.0).abs() < 1e-9));
    // Teacher's left leg swings 1.5× farther: peak hip 0.6 vs 0.4 rad.
    let a = m.asymmetry_teacher_deg.unwrap();
    assert!((a[0] - 0.2f64.to_degrees()).abs() < 1e-6, "{a:?}");
    assert!(
        m.asymmetry_student_deg
            .unwrap()
            .iter()
            .all(|x| x.abs() < 1e-9)
    );
    let cl = m.clearance_student.as_ref().unwrap();
    assert!(cl.iter().all(|c| c.per_step.n == 9 && c.max_m >= 0.0));
    // The right step over samples 500..600 is the obstacle step; the one
    // before, which only shares its heel strike at 500, is not.
    assert_eq!(cl[0].obstacle.n, 1);
    assert_eq!(cl[0].normal.n, 8);
    // Rate of the mean τ_des cycle: 80·(0.6−0.4)·2π/1 s at most for the left hip.
    let rate = m.max_torque_rate_nm_per_kg_s.unwrap();
    let bound = 80.0 * 0.3 * std::f64::consts::TAU / 70.0;
    assert!(
        rate[1] <= bound * 1.001 && rate[1] > 0.9 * bound,
        "{rate:?} vs {bound}"
    );
    let j = m.to_json();
    for key in [
        "transparency",
        "effective_stiffness_nm_per_rad",
        "max_torque_rate_nm_per_kg_s",
        "correlation",
        "asymmetry_deg",
        "foot_clearance_m",
    ] {
        assert!(!j[key].is_null(), "{key}");
    }
    assert!(j["foot_clearance_m"]["student"]["left"]["mean"].is_number());
    assert!(j["correlation"]["hip"]["mean"].is_number());
}

#[test]
fn missing_signals_are_named_and_the_rest_still_computed() {
    let mut r = synthetic();
    r.tau_des_nm = None;
    r.teacher_heel_strike = None;
    let m = analyze(&r, &P);
    assert!(m.transparency.is_some() && m.correlation.is_some());
    assert!(m.effective_stiffness_nm_per_rad.is_none());
    assert!(
        m.missing.iter().any(|x| x.contains("τ_des")),
        "{:?}",
        m.missing
    );
    assert!(m.missing.iter().any(|x| x.contains("no heel-strike flags")));
    assert!(m.any());
    assert!(m.to_json()["effective_stiffness_nm_per_rad"].is_null());
}

#[test]
fn no_complete_step_is_said() {
    let mut r = synthetic();
    r.heel = Some(vec![[1.0, 1.0]; N]);
    r.teacher_heel_strike = Some(vec![0; N]);
    let m = analyze(&r, &P);
    assert!(!m.any());
    assert!(
        m.missing.iter().any(|x| x.contains("no complete step")),
        "{:?}",
        m.missing
    );
    let md = report_md("t", &m, &P);
    assert!(md.contains("no complete step"));
}

const HALF_PI: f64 = std::f64::consts::FRAC_PI_2;

#[test]
fn forward_kinematics_matches_hand_computed_poses() {
    let standing = LEG.sole_low_z([0.0; 3]);
    assert!((standing + 0.85).abs() < 1e-12, "{standing}");
    // Knee at 90°: shank horizontal behind, foot pointing down; the toe is
    // lowest, at −thigh − (foot − heel_back) = −0.55.
    assert!((LEG.sole_low_z([0.0, HALF_PI, 0.0]) + 0.55).abs() < 1e-12);
    // Hip and knee at 90°: thigh forward, shank vertical, foot flat at
    // −shank − ankle height = −0.45.
    assert!((LEG.sole_low_z([HALF_PI, HALF_PI, 0.0]) + 0.45).abs() < 1e-12);
    // Ankle dorsiflexed 90° standing: the sole turns vertical, toe up; the
    // heel is lowest, heel_back below the ankle axis: −0.8 − 0.05.
    assert!((LEG.sole_low_z([0.0, 0.0, HALF_PI]) + 0.85).abs() < 1e-12);
    // The lower foot is the ground: the other foot's height above it.
    let mut theta = [0.0; 6];
    theta[1] = HALF_PI;
    let h = LEG.foot_heights(&theta);
    assert!((h[0] - 0.30).abs() < 1e-12 && h[1] == 0.0, "{h:?}");
}

#[test]
fn foot_clearance_is_the_per_step_maximum_of_the_kinematic_foot_height() {
    let mut r = synthetic();
    // Student: right knee at 90° in the middle of every right step (lifts
    // the right toe 0.30 m above the left sole), straight otherwise.
    r.theta_act_rad = Some(
        (0..N)
            .map(|i| {
                let mut a = [0.0; 6];
                if i % STRIDE == 50 {
                    a[1] = HALF_PI;
                }
                a
            })
            .collect(),
    );
    // Teacher: left hip and knee at 90° once per stride (left sole 0.40 m up).
    r.teacher_rad = Some(
        (0..N)
            .map(|i| {
                let mut a = [0.0; 6];
                if i % STRIDE == 20 {
                    a[3] = HALF_PI;
                    a[4] = HALF_PI;
                }
                a
            })
            .collect(),
    );
    // The simulator's own foot height is not what the analysis reads.
    r.student_foot_m = None;
    r.teacher_foot_m = None;
    let m = analyze(&r, &P);
    let s = m.clearance_student.as_ref().expect("student clearance");
    assert!((s[0].per_step.mean - 0.30).abs() < 1e-12 && s[0].per_step.sd < 1e-12);
    assert_eq!(s[0].per_step.n, 9);
    // The left foot, always the lower one, never leaves the ground.
    assert!(s[1].max_m.abs() < 1e-12);
    let t = m.clearance_teacher.as_ref().expect("teacher clearance");
    assert!((t[1].per_step.mean - 0.40).abs() < 1e-12, "{:?}", t[1]);
    assert!(t[0].max_m.abs() < 1e-12);
}

#[test]
fn guard_share_and_strides_are_counted_over_the_steps() {
    let mut r = synthetic();
    // Rendered = τ_des except every 4th sample, held 2 Nm back.
    let td = r.tau_des_nm.clone().unwrap();
    r.tau_interaction_nm = Some(
        td.iter()
            .enumerate()
            .map(|(i, t)| if i % 4 == 0 { t.map(|x| x - 2.0) } else { *t })
            .collect(),
    );
    let m = analyze(&r, &P);
    // Right steps 100k..=100(k+1) hold 26 multiples of 4 in 101 samples,
    // left steps 100k+50..=100k+150 hold 25; nine of each.
    let want = (9.0 * 26.0 + 9.0 * 25.0) / (18.0 * 101.0);
    let g = m.guard_limited_fraction.unwrap();
    assert!(
        g.iter().all(|x| (x - want).abs() < 1e-12),
        "{g:?} vs {want}"
    );
    // Every stride is 100 samples of 10 ms.
    let s = m.student_stride_s.unwrap();
    assert!((s.mean - 1.0).abs() < 1e-9 && s.sd < 1e-9 && s.n == 18);
}

#[test]
fn teacher_heel_strikes_without_flags_are_where_the_ankle_is_farthest_forward() {
    // Hip 0.4·cos(2π phase), knee straight: the ankle is farthest forward
    // at phase 0, i.e. at the built-in heel strikes.
    let theta: Vec<JointArray> = (0..N)
        .map(|i| {
            let mut a = [0.0; 6];
            for leg in 0..2 {
                a[3 * leg] = 0.4 * (std::f64::consts::TAU * phase(i, leg)).cos();
            }
            a
        })
        .collect();
    let s = kinematic_teacher_steps(&theta, &LEG, 30, 0);
    // The strike at sample 0 has no full window before it.
    assert_eq!(s[0].first(), Some(&(100, 200)));
    assert_eq!(s[0].len(), 9);
    assert_eq!(s[1].first(), Some(&(50, 150)));
    assert_eq!(s[1].len(), 9);
    // In a recording without flags, the analysis uses them and says so.
    let mut r = synthetic();
    r.teacher_heel_strike = None;
    r.teacher_rad = Some(theta);
    let m = analyze(&r, &P);
    assert_eq!(m.teacher_steps, [9, 9]);
    assert!(m.asymmetry_teacher_deg.is_some());
    assert!(
        m.missing.iter().any(|x| x.contains("farthest forward")),
        "{:?}",
        m.missing
    );
}

#[test]
fn heel_strikes_need_the_heel_to_lift_between_them() {
    let heel = [0.0, 0.5, 0.6, 0.2, 0.35, 0.05, 0.4, 0.0];
    // 0.35 at index 4 follows 0.2 (not below 0.1): no new strike.
    assert_eq!(heel_strikes(&heel, 0.3, 0.1), vec![1, 6]);
}

#[test]
fn strides_drop_outliers() {
    assert_eq!(
        strides(&[0, 100, 200, 230, 330, 430]),
        vec![(0, 100), (100, 200), (230, 330), (330, 430)]
    );
}

#[test]
fn normalize_keeps_ends_and_interpolates() {
    let s: Vec<f64> = (0..=50).map(|i| i as f64).collect();
    let n = normalize(&s, 10, 30);
    assert_eq!(n[0], 10.0);
    assert_eq!(n[100], 30.0);
    assert!((n[50] - 20.0).abs() < 1e-12);
}

// Index loops over IMUs and axes read closer to the formulas here.
#![allow(clippy::needless_range_loop)]
use super::*;
use proptest::prelude::*;
use tandem_control::imu::{ALL_SEGMENTS, CalibrationBuilder, ImuToJoints};

const DT: f64 = 1e-3;

fn quiet(mode: GaitMode) -> TeacherParams {
    TeacherParams {
        mode,
        orientation_noise_rad: 0.0,
        gyro_noise_rad_s: 0.0,
        accel_noise_m_s2: 0.0,
        dropout_probability: 0.0,
        dropout_burst_probability: 0.0,
        mounting_error_rad: 0.0,
        ..TeacherParams::default()
    }
}

/// Runs a 1 kHz caller for `seconds`, calling `f` after every step.
fn run(t: &mut Teacher, seconds: f64, mut f: impl FnMut(&Teacher, Option<ImuFrame>)) {
    let n = (seconds / DT).round() as u64;
    let start = (t.time_s() / DT).round() as u64;
    for i in 0..n {
        let frame = t.step((start + i + 1) as f64 * DT);
        f(t, frame);
    }
}

fn max_abs_diff(a: &JointArray, b: &JointArray) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn noise_free_quaternions_round_trip_to_the_true_angles() {
    for mode in [GaitMode::Normal, GaitMode::Asymmetric, GaitMode::Obstacles] {
        let mut t = Teacher::new(quiet(mode)).unwrap();
        let mut conv = ImuToJoints::default();
        let (mut frames, mut worst, mut moved) = (0, 0.0f64, 0.0f64);
        run(&mut t, 30.0, |t, f| {
            if let Some(f) = f {
                let (theta, valid) = conv.step(&f.quat, f.present_mask);
                assert_eq!(valid, ALL_SEGMENTS);
                worst = worst.max(max_abs_diff(&theta, &t.true_joint_angles()));
                moved = moved.max(t.true_joint_angles()[1].abs());
                frames += 1;
            }
        });
        assert!(frames > 5000);
        assert!(worst < 1e-9, "{mode:?}: {worst}");
        assert!(moved > 0.5, "the knee flexes in swing");
    }
}

#[test]
fn standing_calibration_removes_mounting_error_and_leaves_noise() {
    let sigma = 0.005;
    let p = TeacherParams {
        orientation_noise_rad: sigma,
        mounting_error_rad: 0.15,
        dropout_probability: 0.0,
        dropout_burst_probability: 0.0,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let mut conv = ImuToJoints::default();
    let mut builder = CalibrationBuilder::default();
    let mut uncalibrated = 0.0f64;
    run(&mut t, p.standing_s - 0.01, |t, f| {
        if let Some(f) = f {
            let (raw, _) = conv.step(&f.quat, f.present_mask);
            builder.add(&raw).unwrap();
            uncalibrated = uncalibrated.max(max_abs_diff(&raw, &t.true_joint_angles()));
        }
    });
    assert!(uncalibrated > 0.05, "the mounts are off: {uncalibrated}");
    conv.set_calibration(builder.finish([0.0; 6], 0.1).unwrap());
    let (mut sum_sq, mut n) = (0.0, 0);
    run(&mut t, 30.0, |t, f| {
        if let Some(f) = f {
            let (theta, _) = conv.step(&f.quat, f.present_mask);
            for (a, b) in theta.iter().zip(t.true_joint_angles()) {
                sum_sq += (a - b).powi(2);
                n += 1;
            }
        }
    });
    let rms = (sum_sq / n as f64).sqrt();
    // Joint = difference of two segments, each with ~σ of pitch noise.
    assert!(rms > 0.3 * sigma && rms < 2.5 * sigma, "rms {rms}");
}

#[test]
fn dropouts_happen_at_the_configured_rate() {
    let p = TeacherParams {
        dropout_probability: 0.002,
        dropout_burst_probability: 0.0,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let (mut missing, mut samples) = (0u64, 0u64);
    run(&mut t, 300.0, |_, f| {
        if let Some(f) = f {
            missing += (ALL_SEGMENTS & !f.present_mask).count_ones() as u64;
            samples += N_IMUS as u64;
        }
    });
    let expected = p.dropout_probability * samples as f64;
    assert!(
        (missing as f64 - expected).abs() < 0.15 * expected,
        "{missing} vs {expected}"
    );
}

#[test]
fn bursts_drop_the_whole_suit_for_the_configured_length() {
    let p = TeacherParams {
        dropout_probability: 0.0,
        dropout_burst_probability: 0.002,
        dropout_burst_samples: 15,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let (mut run_len, mut runs, mut missing, mut samples) = (0u32, Vec::new(), 0u64, 0u64);
    let mut held_ok = true;
    let mut last_present: Option<ImuFrame> = None;
    run(&mut t, 300.0, |_, f| {
        if let Some(f) = f {
            samples += 1;
            assert!(f.present_mask == 0 || f.present_mask == ALL_SEGMENTS);
            if f.present_mask == 0 {
                missing += 1;
                run_len += 1;
                if let Some(l) = last_present {
                    held_ok &= l.quat == f.quat;
                }
            } else {
                if run_len > 0 {
                    runs.push(run_len);
                }
                run_len = 0;
                last_present = Some(f);
            }
        }
    });
    assert!(runs.len() > 20, "{}", runs.len());
    // Back-to-back bursts merge into multiples of the length.
    assert!(runs.iter().all(|r| r % 15 == 0), "{runs:?}");
    assert!(held_ok, "a dropped IMU holds its last delivered value");
    let frac = missing as f64 / samples as f64;
    let expected = p.expected_dropout_fraction();
    assert!(
        (frac - expected).abs() < 0.2 * expected,
        "{frac} vs {expected}"
    );
}

#[test]
fn frames_come_at_the_imu_rate_from_a_1khz_caller() {
    for rate in [200.0, 150.0, 1000.0] {
        let mut t = Teacher::new(TeacherParams {
            imu_rate_hz: rate,
            ..TeacherParams::default()
        })
        .unwrap();
        let mut stamps = Vec::new();
        let mut seqs = Vec::new();
        run(&mut t, 10.0, |_, f| {
            if let Some(f) = f {
                stamps.push(f.stamp_s);
                seqs.push(f.seq);
            }
        });
        let n = stamps.len() as f64;
        assert!(
            (n - 10.0 * rate).abs() <= 1.0,
            "{rate} Hz: {n} frames in 10 s"
        );
        for w in seqs.windows(2) {
            assert_eq!(w[1], w[0] + 1, "{rate} Hz");
        }
        // Each frame at the first 1 ms step at or after its slot.
        for (s, k) in stamps.iter().zip(&seqs) {
            let slot = *k as f64 / rate;
            assert!(
                *s >= slot - 1e-9 && *s < slot + DT + 1e-9,
                "{s} slot {slot}"
            );
        }
    }
}

#[test]
fn a_slow_caller_skips_slots_instead_of_bursting() {
    let mut t = Teacher::new(TeacherParams::default()).unwrap();
    let mut seqs = Vec::new();
    for i in 1..=1000 {
        if let Some(f) = t.step(i as f64 * 0.012) {
            seqs.push(f.seq);
        }
    }
    assert_eq!(
        seqs.len(),
        1000,
        "one frame per call when every call is late"
    );
    assert!(seqs.windows(2).all(|w| w[1] > w[0] + 1));
}

#[test]
fn cadence_follows_the_stride_time_of_the_speed() {
    for (kmh, cadence) in [(0.7, 1.0), (1.1, 1.03), (1.5, 0.95)] {
        let p = TeacherParams {
            speed_kmh: kmh,
            cadence_scale: cadence,
            ..TeacherParams::default()
        };
        let expected = stride_time_s(kmh_to_m_s(kmh)) / cadence;
        let mut t = Teacher::new(p).unwrap();
        let (mut right, mut left) = (Vec::new(), Vec::new());
        run(&mut t, 2.0 + 60.0 * expected, |t, _| {
            if t.heel_strike(Leg::Right) {
                right.push(t.time_s());
            }
            if t.heel_strike(Leg::Left) {
                left.push(t.time_s());
            }
        });
        let intervals: Vec<f64> = right.windows(2).map(|w| w[1] - w[0]).collect();
        let mean = intervals.iter().sum::<f64>() / intervals.len() as f64;
        assert!(
            (mean - expected).abs() < 0.015 * expected,
            "{kmh} km/h: {mean} vs {expected}"
        );
        let sd = (intervals.iter().map(|x| (x - mean).powi(2)).sum::<f64>()
            / intervals.len() as f64)
            .sqrt();
        assert!(
            sd > 0.005 * expected && sd < 0.04 * expected,
            "variability {sd}"
        );
        // The left strikes half a cycle after each right one.
        for w in right.windows(2) {
            let l = left
                .iter()
                .find(|&&l| l > w[0] && l < w[1])
                .expect("one left strike per stride");
            let frac = (l - w[0]) / (w[1] - w[0]);
            assert!((frac - 0.5).abs() < 0.05, "{frac}");
        }
        assert!(t.phase(Leg::Right) >= 0.0 && t.phase(Leg::Right) < 1.0);
    }
}

/// Mean per-stride peak of each joint, deg, over strides of its own leg.
fn mean_peaks_deg(mode: GaitMode, seed: u64) -> JointArray {
    let p = TeacherParams {
        mode,
        seed,
        speed_kmh: 0.7,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let mut peak = [f64::MIN; 6];
    let mut sums = [0.0; 6];
    let mut counts = [0usize; 6];
    let mut strides = [0usize; 2];
    run(&mut t, 2.0 + 40.0 * p.stride_time_s(), |t, _| {
        for (leg, lg) in [Leg::Right, Leg::Left].into_iter().enumerate() {
            if t.heel_strike(lg) {
                strides[leg] += 1;
                // Skip the fade-in stride.
                if strides[leg] > 2 {
                    for j in leg * 3..leg * 3 + 3 {
                        sums[j] += peak[j];
                        counts[j] += 1;
                    }
                }
                for j in leg * 3..leg * 3 + 3 {
                    peak[j] = f64::MIN;
                }
            }
        }
        for (j, v) in t.true_joint_angles().iter().enumerate() {
            peak[j] = peak[j].max(*v);
        }
    });
    let mut out = [0.0; 6];
    for j in 0..6 {
        assert!(counts[j] > 30);
        out[j] = (sums[j] / counts[j] as f64).to_degrees();
    }
    out
}

#[test]
fn asymmetric_left_leg_peaks_exceed_the_right_by_the_paper_numbers() {
    let p = mean_peaks_deg(GaitMode::Asymmetric, 3);
    for (k, target) in [40.0, 16.0, 23.0].into_iter().enumerate() {
        let diff = p[3 + k] - p[k];
        assert!(
            (diff - target).abs() < 3.0,
            "joint {k}: left − right {diff:.1}° (target {target})"
        );
    }
    let n = mean_peaks_deg(GaitMode::Normal, 3);
    for k in 0..3 {
        assert!(
            (n[3 + k] - n[k]).abs() < 2.0,
            "normal gait is symmetric: {n:?}"
        );
        assert!((n[k] - p[k]).abs() < 1.5, "the right leg is unchanged");
    }
}

#[test]
fn normal_gait_follows_the_normative_cycle() {
    let p = TeacherParams {
        stride_time_cv: 0.0,
        amplitude_cv: 0.0,
        ..quiet(GaitMode::Normal)
    };
    let g = GaitCycle::normative();
    let mut t = Teacher::new(p).unwrap();
    let mut worst = 0.0f64;
    run(&mut t, 30.0, |t, _| {
        if t.time_s() > p.standing_s + WALK_RAMP_S {
            for (leg, lg) in [Leg::Right, Leg::Left].into_iter().enumerate() {
                let s = g.sample(t.phase(lg));
                for k in 0..3 {
                    worst = worst.max((t.true_joint_angles()[leg * 3 + k] - s[k]).abs());
                }
            }
        }
    });
    assert!(worst.to_degrees() < 0.6, "{}", worst.to_degrees());
}

#[test]
fn standing_phase_is_still_then_walking_begins() {
    let mut t = Teacher::new(quiet(GaitMode::Normal)).unwrap();
    run(&mut t, 1.99, |t, _| {
        assert!(!t.walking());
        assert_eq!(t.true_joint_angles(), [0.0; 6]);
        assert_eq!(t.foot_height_m(Leg::Right), 0.0);
        assert_eq!(t.phase(Leg::Left), 0.0);
    });
    let mut moved = 0.0f64;
    let mut prev = t.true_joint_angles();
    run(&mut t, 5.0, |t, _| {
        let j = t.true_joint_angles();
        assert!(
            max_abs_diff(&j, &prev) < 0.01,
            "the gait fades in without a jump"
        );
        prev = j;
        moved = moved.max(j[0].abs());
        assert_eq!(t.walking(), t.time_s() >= 2.0);
    });
    assert!(moved > 0.2);
}

/// Per-stride maximum height of the stepping leg's foot, split by obstacle.
fn clearance(seed: u64, leg: Leg) -> (Vec<f64>, Vec<f64>, Teacher) {
    let p = TeacherParams {
        mode: GaitMode::Obstacles,
        obstacle_leg: leg,
        speed_kmh: 0.7,
        seed,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let (mut normal, mut obstacle) = (Vec::new(), Vec::new());
    let (mut best, mut was_obstacle, mut strides) = (0.0f64, false, 0);
    run(&mut t, 2.0 + 60.0 * p.stride_time_s(), |t, _| {
        assert!(
            t.foot_height_m(Leg::Right)
                .min(t.foot_height_m(Leg::Left))
                .abs()
                < 1e-12
        );
        if t.heel_strike(leg) {
            strides += 1;
            if strides > 2 {
                if was_obstacle {
                    obstacle.push(best)
                } else {
                    normal.push(best)
                }
            }
            best = 0.0;
        }
        was_obstacle = t.in_obstacle_stride();
        best = best.max(t.foot_height_m(leg));
    });
    (normal, obstacle, t)
}

#[test]
fn obstacle_strides_raise_the_foot_by_the_clearance() {
    let (normal, obstacle, t) = clearance(11, Leg::Right);
    assert!(
        obstacle.len() >= 8 && normal.len() > 20,
        "{} {}",
        obstacle.len(),
        normal.len()
    );
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let rise = mean(&obstacle) - mean(&normal);
    assert!((rise - 0.20).abs() < 0.05, "rise {rise}");
    assert!(
        mean(&normal) > 0.02 && mean(&normal) < 0.2,
        "normal swing clearance {}",
        mean(&normal)
    );
    // Intervals: one per obstacle stride, spaced by the configured strides.
    let iv = t.obstacle_intervals();
    let stride = t.params().stride_time_s();
    let closed: Vec<_> = iv.iter().filter(|i| i.end_s.is_finite()).collect();
    assert!(closed.len() >= obstacle.len());
    for i in &closed {
        let len = i.end_s - i.start_s;
        assert!((len - stride).abs() < 0.15 * stride, "{len}");
    }
    for w in iv.windows(2) {
        let gap = (w[1].start_s - w[0].start_s) / stride;
        assert!(
            gap > 2.7 && gap < 6.4,
            "{gap} strides apart, configured (3, 6)"
        );
    }
}

#[test]
fn the_left_leg_can_step_over_instead() {
    let (normal, obstacle, _) = clearance(5, Leg::Left);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let rise = mean(&obstacle) - mean(&normal);
    assert!((rise - 0.20).abs() < 0.05, "rise {rise}");
}

#[test]
fn in_obstacle_stride_matches_the_intervals() {
    let mut t = Teacher::new(TeacherParams {
        mode: GaitMode::Obstacles,
        ..TeacherParams::default()
    })
    .unwrap();
    let mut flags = Vec::new();
    run(&mut t, 60.0, |t, _| {
        flags.push((t.time_s(), t.in_obstacle_stride()))
    });
    let iv = t.obstacle_intervals().to_vec();
    assert!(!iv.is_empty());
    for (time, flag) in flags {
        let inside = iv
            .iter()
            .any(|i| time >= i.start_s && (time < i.end_s || i.end_s.is_nan()));
        assert_eq!(flag, inside, "at {time}");
    }
    assert_eq!(
        Teacher::new(TeacherParams::default())
            .unwrap()
            .obstacle_intervals()
            .len(),
        0
    );
}

#[test]
fn gyro_is_the_rotation_rate_of_the_sensor() {
    let p = TeacherParams {
        mounting_error_rad: 0.3,
        mode: GaitMode::Obstacles,
        ..quiet(GaitMode::Obstacles)
    };
    let mut t = Teacher::new(p).unwrap();
    let mut prev: Option<ImuFrame> = None;
    let (mut worst, mut peak) = (0.0f64, 0.0f64);
    run(&mut t, 40.0, |_, f| {
        if let Some(f) = f {
            if let Some(a) = prev {
                let dt = f.stamp_s - a.stamp_s;
                for s in 0..N_IMUS {
                    // q2 = q1 ⊗ exp(ω dt / 2), ω in the sensor frame.
                    let d = qmul(conj(a.quat[s]), f.quat[s]);
                    let sign = d[0].signum();
                    for i in 0..3 {
                        let fd = 2.0 * sign * d[i + 1] / dt;
                        let mid = 0.5 * (a.gyro_rad_s[s][i] + f.gyro_rad_s[s][i]);
                        worst = worst.max((fd - mid).abs());
                        peak = peak.max(mid.abs());
                    }
                }
            }
            prev = Some(f);
        }
    });
    assert!(peak > 2.0, "segments swing at rad/s: {peak}");
    assert!(worst < 0.05, "{worst}");
}

#[test]
fn accelerometer_reads_gravity_while_standing() {
    let sigma = 0.05;
    let p = TeacherParams {
        accel_noise_m_s2: sigma,
        mounting_error_rad: 0.2,
        dropout_probability: 0.0,
        dropout_burst_probability: 0.0,
        ..TeacherParams::default()
    };
    let mut t = Teacher::new(p).unwrap();
    let mut sum = [[0.0; 3]; N_IMUS];
    let (mut n, mut tilted) = (0, false);
    run(&mut t, 1.9, |_, f| {
        if let Some(f) = f {
            for s in 0..N_IMUS {
                for i in 0..3 {
                    sum[s][i] += f.accel_m_s2[s][i];
                }
            }
            n += 1;
        }
    });
    for s in 0..N_IMUS {
        // Gravity's reaction (up) seen in the tilted sensor frame.
        let expected = rotate(conj(t.mounting_quats()[s]), [0.0, 0.0, GRAVITY_M_S2]);
        tilted |= expected[2] < GRAVITY_M_S2 - 0.02;
        for i in 0..3 {
            let mean = sum[s][i] / n as f64;
            assert!(
                (mean - expected[i]).abs() < 5.0 * sigma / (n as f64).sqrt(),
                "imu {s} axis {i}: {mean}"
            );
        }
    }
    assert!(tilted, "the mounts tilt the sensors");
    // Walking adds motion: the shank's specific force departs from 1 g.
    let mut t = Teacher::new(quiet(GaitMode::Normal)).unwrap();
    let mut dev = 0.0f64;
    run(&mut t, 20.0, |_, f| {
        if let Some(f) = f {
            let a = f.accel_m_s2[1];
            dev = dev.max(((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() - GRAVITY_M_S2).abs());
        }
    });
    // ... but stays within what slow walking produces (no contact spikes).
    assert!(dev > 0.5 && dev < 2.0 * GRAVITY_M_S2, "{dev}");
}

fn frames(p: TeacherParams, seconds: f64) -> Vec<ImuFrame> {
    let mut t = Teacher::new(p).unwrap();
    let mut out = Vec::new();
    run(&mut t, seconds, |_, f| out.extend(f));
    out
}

#[test]
fn same_seed_same_stream_other_seed_other_stream() {
    let p = TeacherParams {
        mode: GaitMode::Obstacles,
        ..TeacherParams::default()
    };
    let a = frames(p, 20.0);
    let b = frames(p, 20.0);
    let c = frames(TeacherParams { seed: 2, ..p }, 20.0);
    assert_eq!(a, b);
    assert_eq!(a.len(), c.len());
    assert_ne!(a, c);
    // The gait itself differs across seeds, not only the noise.
    let q = quiet(GaitMode::Normal);
    let x = frames(q, 20.0);
    let y = frames(TeacherParams { seed: 9, ..q }, 20.0);
    assert_ne!(x.last().unwrap().quat, y.last().unwrap().quat);
}

#[test]
fn bad_parameters_are_refused_with_the_field_and_a_fix() {
    let d = TeacherParams::default();
    let cases: Vec<(TeacherParams, &str)> = vec![
        (
            TeacherParams {
                height_m: f64::NAN,
                ..d
            },
            "height_m",
        ),
        (
            TeacherParams {
                body_mass_kg: -3.0,
                ..d
            },
            "body_mass_kg",
        ),
        (
            TeacherParams {
                speed_kmh: 0.0,
                ..d
            },
            "speed_kmh",
        ),
        (
            TeacherParams {
                cadence_scale: 0.0,
                ..d
            },
            "cadence_scale",
        ),
        (
            TeacherParams {
                imu_rate_hz: 2000.0,
                ..d
            },
            "imu_rate_hz",
        ),
        (
            TeacherParams {
                standing_s: -1.0,
                ..d
            },
            "standing_s",
        ),
        (
            TeacherParams {
                orientation_noise_rad: -0.1,
                ..d
            },
            "orientation_noise_rad",
        ),
        (
            TeacherParams {
                gyro_noise_rad_s: f64::INFINITY,
                ..d
            },
            "gyro_noise_rad_s",
        ),
        (
            TeacherParams {
                accel_noise_m_s2: -1.0,
                ..d
            },
            "accel_noise_m_s2",
        ),
        (
            TeacherParams {
                dropout_probability: 1.5,
                ..d
            },
            "dropout_probability",
        ),
        (
            TeacherParams {
                dropout_burst_probability: 0.5,
                ..d
            },
            "dropout_burst_probability",
        ),
        (
            TeacherParams {
                dropout_burst_samples: 0,
                ..d
            },
            "dropout_burst_samples",
        ),
        (
            TeacherParams {
                mounting_error_rad: 1.0,
                ..d
            },
            "mounting_error_rad",
        ),
        (
            TeacherParams {
                obstacle_interval_strides: (0, 4),
                ..d
            },
            "obstacle_interval_strides.0",
        ),
        (
            TeacherParams {
                obstacle_interval_strides: (5, 4),
                ..d
            },
            "obstacle_interval_strides.1",
        ),
        (
            TeacherParams {
                obstacle_clearance_m: 2.0,
                ..d
            },
            "obstacle_clearance_m",
        ),
        (
            TeacherParams {
                asymmetry_peak_diff_rad: [0.7, -0.1, 0.4],
                ..d
            },
            "asymmetry_peak_diff_rad.knee",
        ),
        (
            TeacherParams {
                stride_time_cv: 0.5,
                ..d
            },
            "stride_time_cv",
        ),
        (
            TeacherParams {
                amplitude_cv: -0.5,
                ..d
            },
            "amplitude_cv",
        ),
    ];
    for (p, field) in cases {
        let err = Teacher::new(p).unwrap_err();
        assert_eq!(err.field, field);
        let msg = err.to_string();
        assert!(
            msg.contains(field) && msg.contains("e.g.") && !msg.contains('\n'),
            "{msg}"
        );
    }
    assert!(d.validate().is_ok());
}

#[test]
fn bad_times_are_rejected_and_the_state_held() {
    let mut t = Teacher::new(TeacherParams::default()).unwrap();
    run(&mut t, 3.0, |_, _| {});
    let before = t.true_joint_angles();
    assert!(t.step(f64::NAN).is_none());
    assert!(t.step(1.0).is_none());
    assert!(t.step(f64::INFINITY).is_none());
    assert_eq!(t.rejected_steps(), 3);
    assert_eq!(t.true_joint_angles(), before);
    assert!((t.time_s() - 3.0).abs() < 1e-9);
    // Same time again is accepted (no motion, no new frame).
    assert!(t.step(t.time_s()).is_none());
    assert_eq!(t.rejected_steps(), 3);
}

#[test]
fn imu_frame_is_plain_fixed_size_data() {
    fn is_copy<T: Copy>() {}
    is_copy::<ImuFrame>();
    assert_eq!(
        core::mem::size_of::<ImuFrame>(),
        8 + 8 + 8 + 6 * (4 + 3 + 3) * 8
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]
    #[test]
    fn outputs_are_finite_unit_and_in_range(
        seed in any::<u64>(),
        mode in prop_oneof![Just(GaitMode::Normal), Just(GaitMode::Asymmetric), Just(GaitMode::Obstacles)],
        speed in 0.3..3.0f64,
        noise in 0.0..0.02f64,
        height in 1.4..2.1f64,
    ) {
        let p = TeacherParams {
            seed, mode, speed_kmh: speed, orientation_noise_rad: noise, height_m: height,
            standing_s: 0.5,
            ..TeacherParams::default()
        };
        let mut t = Teacher::new(p).unwrap();
        let mut ok = true;
        run(&mut t, 12.0, |t, f| {
            ok &= t.true_joint_angles().iter().all(|v| v.is_finite() && v.abs() < 2.0);
            ok &= [Leg::Right, Leg::Left].into_iter().all(|l| (0.0..0.7).contains(&t.foot_height_m(l)));
            if let Some(f) = f {
                ok &= f.present_mask & !ALL_SEGMENTS == 0;
                for s in 0..N_IMUS {
                    let q = f.quat[s];
                    ok &= ((q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt() - 1.0).abs() < 1e-9;
                    ok &= f.gyro_rad_s[s].iter().chain(&f.accel_m_s2[s]).all(|v| v.is_finite());
                }
            }
        });
        prop_assert!(ok);
    }
}

/// Pitch-error angle between two unit quaternions, rad.
fn angle_between(a: [f64; 4], b: [f64; 4]) -> f64 {
    let d: f64 = (0..4).map(|i| a[i] * b[i]).sum();
    2.0 * d.abs().min(1.0).acos()
}

#[test]
fn the_suits_artefact_follows_the_gait_and_its_drift_wanders_slowly() {
    let base = quiet(GaitMode::Normal);
    let with = |artefact: [f64; 3], drift: f64| TeacherParams {
        soft_tissue_artefact_rad: artefact,
        orientation_drift_rad: drift,
        orientation_drift_time_s: 5.0,
        ..base
    };
    // Against the same seed without errors: the difference is the error.
    let errors = |p: TeacherParams| {
        let mut a = Teacher::new(p).unwrap();
        let mut b = Teacher::new(base).unwrap();
        let mut out = Vec::new();
        for n in 1..=40_000 {
            let t = n as f64 * DT;
            if let (Some(fa), Some(fb)) = (a.step(t), b.step(t)) {
                out.push((t, [0, 3].map(|s| angle_between(fa.quat[s], fb.quat[s]))));
            }
        }
        out
    };
    let a = 0.035;
    let e = errors(with([a, 0.0, 0.0], 0.0));
    let standing = e.iter().filter(|(t, _)| *t < base.standing_s);
    assert!(standing.clone().count() > 100);
    for (_, x) in standing {
        assert!(x[0] < 1e-9, "no artefact while standing");
    }
    let walking: Vec<f64> = e
        .iter()
        .filter(|(t, _)| *t > 5.0)
        .map(|(_, x)| x[0])
        .collect();
    let peak = walking.iter().cloned().fold(0.0, f64::max);
    assert!(
        peak > 0.5 * a && peak < 1.05 * a,
        "thigh artefact peak {peak}"
    );
    // Drift only: its spread is the configured SD, its change per sample small.
    let sd = 0.017;
    let e = errors(with([0.0; 3], sd));
    let v: Vec<f64> = e.iter().map(|(_, x)| x[1]).collect();
    let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    assert!(rms > 0.4 * sd && rms < 2.0 * sd, "drift rms {rms}");
    // Per 5 ms sample an Ornstein-Uhlenbeck step of SD·√(2·dt/τ) ≈ 0.045·SD.
    let steps: Vec<f64> = v.windows(2).map(|w| w[1] - w[0]).collect();
    let step_rms = (steps.iter().map(|x| x * x).sum::<f64>() / steps.len() as f64).sqrt();
    assert!(step_rms < 0.1 * sd, "drift per sample {step_rms}");
}

//! Nanoseconds per 100 Hz step of the pure control code (criterion).
//!
//! Target: each under 2 µs per cycle on the 2-vCPU build machines. Inputs
//! vary every iteration (a gait-like sweep) so that no branch or cache is
//! warmer than in the loop it stands for.
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_bench::{gait_angles, impedance_stage, trajectory_stage, wecc_stage};
use tandem_config::Config;
use tandem_contract::sample::tests_support::zero_joint_state;
use tandem_contract::sample::{InteractionTorque, Reference};

fn bench(c: &mut Criterion) {
    let config = Config::embedded();
    let mut group = c.benchmark_group("step_per_100hz_cycle");

    let mut z = impedance_stage(&config, "Z_stiff");
    let mut reference: Reference = tandem_bench::reference_template();
    let mut k = 0u64;
    group.bench_function("impedance_6_joints", |b| {
        b.iter(|| {
            k += 1;
            reference.theta_des_rad = gait_angles(k, 0.0);
            reference.theta_act_rad = gait_angles(k, 0.3);
            black_box(z.step(black_box(&reference)))
        })
    });

    let mut sel = trajectory_stage(&config, "imu");
    let mut state = zero_joint_state();
    let mut teacher = tandem_bench::teacher_template();
    let mut k = 0u64;
    group.bench_function("selector_and_rom_clamp", |b| {
        b.iter(|| {
            k += 1;
            let now_ns = k * 10_000_000;
            state.header.cycle_start_ns = now_ns;
            state.theta_rad = gait_angles(k, 0.3);
            teacher.theta_rad = gait_angles(k, 0.0);
            teacher.sample_ns = now_ns;
            black_box(sel.step(now_ns, black_box(&state), Some(&teacher)))
        })
    });

    let mut w = wecc_stage(&config);
    let mut state = zero_joint_state();
    let mut torque: InteractionTorque = tandem_bench::torque_template();
    let mut k = 0u64;
    group.bench_function("wecc_guard_gravity_pd", |b| {
        b.iter(|| {
            k += 1;
            state.theta_rad = gait_angles(k, 0.0);
            let phase = (k % 100) as f64 / 100.0;
            state.heel_pressure = if phase < 0.5 { [0.8, 0.0] } else { [0.0, 0.8] };
            state.toe_pressure = if phase < 0.6 { [0.5, 0.2] } else { [0.1, 0.6] };
            torque.tau_des_nm = gait_angles(k, 0.5).map(|a| a * 20.0);
            black_box(w.step(black_box(&state), black_box(&torque)))
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

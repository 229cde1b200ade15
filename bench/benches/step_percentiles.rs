//! Per-step latency percentiles of the 100 Hz stages (criterion reports a
//! mean; a control loop is judged by its tail). Each step is timed alone
//! with the monotonic clock into an HdrHistogram; the cost of reading the
//! clock twice is measured in the same run and reported beside it, so the
//! figures can be read on a noisy machine.
//!
//! `cargo bench -p tandem-bench --bench step_percentiles [-- STEPS]`
use std::hint::black_box;
use std::time::Instant;

use hdrhistogram::Histogram;
use tandem_bench::{gait_angles, impedance_stage, trajectory_stage, wecc_stage};
use tandem_config::Config;
use tandem_contract::sample::tests_support::zero_joint_state;

fn report(name: &str, h: &Histogram<u64>) {
    println!(
        "{name:<28} p50 {:>6} ns  p99 {:>6} ns  p99.9 {:>7} ns  max {:>8} ns  n {}",
        h.value_at_quantile(0.5),
        h.value_at_quantile(0.99),
        h.value_at_quantile(0.999),
        h.max(),
        h.len()
    );
}

fn timed<F: FnMut(u64)>(steps: u64, mut f: F) -> Histogram<u64> {
    let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).expect("bounds");
    for k in 0..steps {
        let t0 = Instant::now();
        f(k);
        let ns = t0.elapsed().as_nanos() as u64;
        h.saturating_record(ns.max(1));
    }
    h
}

fn main() {
    let steps: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(1_000_000);
    let config = Config::embedded();

    let clock = timed(steps, |k| {
        black_box(k);
    });

    let mut z = impedance_stage(&config, "Z_stiff");
    let mut r = tandem_bench::reference_template();
    let imp = timed(steps, |k| {
        r.theta_des_rad = gait_angles(k, 0.0);
        r.theta_act_rad = gait_angles(k, 0.3);
        black_box(z.step(black_box(&r)));
    });

    let mut sel = trajectory_stage(&config, "imu");
    let mut state = zero_joint_state();
    let mut teacher = tandem_bench::teacher_template();
    let traj = timed(steps, |k| {
        let now = k * 10_000_000;
        state.theta_rad = gait_angles(k, 0.3);
        teacher.theta_rad = gait_angles(k, 0.0);
        teacher.sample_ns = now;
        black_box(sel.step(now, black_box(&state), Some(&teacher)));
    });

    let mut w = wecc_stage(&config);
    let mut state = zero_joint_state();
    let mut torque = tandem_bench::torque_template();
    let wecc = timed(steps, |k| {
        state.theta_rad = gait_angles(k, 0.0);
        let phase = (k % 100) as f64 / 100.0;
        state.heel_pressure = if phase < 0.5 { [0.8, 0.0] } else { [0.0, 0.8] };
        torque.tau_des_nm = gait_angles(k, 0.5).map(|a| a * 20.0);
        black_box(w.step(black_box(&state), black_box(&torque)));
    });

    println!("per-step latency, {steps} steps each (includes the clock reads):");
    report("clock_read_pair (baseline)", &clock);
    report("impedance_6_joints", &imp);
    report("selector_and_rom_clamp", &traj);
    report("wecc_guard_gravity_pd", &wecc);
}

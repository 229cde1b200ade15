//! Lockstep speed: simulated seconds per wall second of the full chain
//! (selector, impedance, WECC, can-io codec and friction compensation)
//! against the simulator (MC emulation, plant, student, IMU suit).
//! Target: at least 100× realtime on one core, i.e. a 3-minute trial in
//! under 2 s. Reports every trial and the percentiles of the 1 ms step.
//!
//! `cargo bench -p tandem-bench --bench lockstep_speed [-- TRIALS]`
use std::time::Instant;

use hdrhistogram::Histogram;
use tandem_config::Config;
use tandem_lockstep::{Experiment, Scenario, World};

const TRIAL_S: f64 = 180.0;

fn main() {
    let trials: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5);
    let config = Config::embedded();
    let mut step_ns = Histogram::<u64>::new_with_bounds(1, 100_000_000, 3).expect("bounds");
    let mut speeds = Vec::new();
    for (i, experiment) in [
        Experiment::Coupling,
        Experiment::Obstacles,
        Experiment::Transparency,
    ]
    .into_iter()
    .cycle()
    .take(trials)
    .enumerate()
    {
        let s = Scenario {
            experiment,
            speed_kmh: 1.1,
            profile: "Z_stiff".into(),
            duration_s: TRIAL_S,
            seed: i as u64 + 1,
            virtual_teacher: None,
        };
        let mut world = World::new(&config, &s).expect("scenario");
        let steps = (TRIAL_S * 1000.0) as u64;
        let t0 = Instant::now();
        let mut rows = 0u64;
        for _ in 0..steps {
            let t = Instant::now();
            if world.step().is_some() {
                rows += 1;
            }
            step_ns.saturating_record((t.elapsed().as_nanos() as u64).max(1));
        }
        let wall = t0.elapsed().as_secs_f64();
        let speed = TRIAL_S / wall;
        speeds.push(speed);
        println!(
            "trial {i} {:<12} {TRIAL_S} s simulated in {wall:.3} s wall: {speed:.0}x realtime ({rows} cycles)",
            experiment.name()
        );
    }
    speeds.sort_by(|a, b| a.total_cmp(b));
    println!(
        "speed over {trials} trials: min {:.0}x, median {:.0}x, max {:.0}x realtime",
        speeds[0],
        speeds[speeds.len() / 2],
        speeds[speeds.len() - 1]
    );
    println!(
        "1 ms step: p50 {} ns, p99 {} ns, p99.9 {} ns, max {} ns, n {}",
        step_ns.value_at_quantile(0.5),
        step_ns.value_at_quantile(0.99),
        step_ns.value_at_quantile(0.999),
        step_ns.max(),
        step_ns.len()
    );
}

//! The lockstep runner: deterministic for a seed, every cycle's command
//! reaching can-io, every scenario runnable.
use tandem_config::Config;
use tandem_lockstep::{Experiment, Row, Scenario, csv, run};

fn scenario(experiment: Experiment, seed: u64, duration_s: f64) -> Scenario {
    Scenario {
        experiment,
        speed_kmh: 1.1,
        profile: "Z_stiff".into(),
        duration_s,
        seed,
        virtual_teacher: None,
    }
}

fn rows(s: &Scenario) -> Vec<Row> {
    let mut out = Vec::new();
    run(&Config::embedded(), s, |r| out.push(*r)).unwrap();
    out
}

fn csv_text(rows: &[Row]) -> Vec<u8> {
    let mut buf = Vec::new();
    for r in rows {
        csv::write_row(&mut buf, r).unwrap();
    }
    buf
}

#[test]
fn same_seed_gives_bit_identical_runs() {
    let s = scenario(Experiment::Coupling, 7, 12.0);
    let a = rows(&s);
    let b = rows(&s);
    assert_eq!(a.len(), 1200);
    // Compare the exact bits of every float, not a tolerance.
    assert_eq!(csv_text(&a), csv_text(&b));
    assert!(a.iter().zip(&b).all(|(x, y)| x == y));
}

#[test]
fn different_seeds_give_different_noise_and_gait() {
    let a = rows(&scenario(Experiment::Coupling, 1, 8.0));
    let b = rows(&scenario(Experiment::Coupling, 2, 8.0));
    let differing = a
        .iter()
        .zip(&b)
        .filter(|(x, y)| x.tau_joint_nm != y.tau_joint_nm || x.teacher_imu_rad != y.teacher_imu_rad)
        .count();
    assert!(
        differing > a.len() / 2,
        "{differing} of {} rows differ",
        a.len()
    );
}

#[test]
fn every_cycle_is_commanded_and_reaches_can_io() {
    let config = Config::embedded();
    let mut n = 0u64;
    let world = run(
        &config,
        &scenario(Experiment::Transparency, 3, 10.0),
        |_| n += 1,
    )
    .unwrap();
    assert_eq!(n, 1000, "100 Hz for 10 s");
    assert_eq!(world.counters.cycles, 1000);
    // can-io took one command per cycle, none refused.
    assert_eq!(world.canio().counters.commands, 1000);
    assert_eq!(world.canio().counters.rejected_commands, 0);
    assert_eq!(world.canio().counters.missed_ticks, 0);
    // 200 Hz IMU suit, one sample per 5 ms.
    assert!(
        (1990..=2000).contains(&world.counters.imu_frames),
        "{}",
        world.counters.imu_frames
    );
    assert_eq!(world.counters.bus_full, 0);
}

#[test]
fn the_selector_engages_the_experiments_source_after_calibration() {
    for (e, code) in [
        (Experiment::Transparency, 0u8),
        (Experiment::Coupling, 1),
        (Experiment::Asymmetric, 1),
        (Experiment::Obstacles, 1),
    ] {
        let r = rows(&scenario(e, 1, 6.0));
        assert_eq!(
            r[100].source,
            0,
            "{}: transparent while the teacher stands",
            e.name()
        );
        assert_eq!(r.last().unwrap().source, code, "{}", e.name());
        assert!(
            r.iter()
                .all(|x| x.gain.is_finite() && (0.0..=1.0).contains(&x.gain))
        );
    }
}

#[test]
fn playback_without_a_virtual_teacher_is_refused_with_the_fix() {
    let e = run(
        &Config::embedded(),
        &scenario(Experiment::Playback, 1, 1.0),
        |_| {},
    )
    .err()
    .unwrap();
    assert!(e.contains("--virtual-teacher"), "{e}");
}

#[test]
fn a_run_the_simulator_cannot_do_is_refused() {
    let mut s = scenario(Experiment::Transparency, 1, 1.0);
    s.duration_s = -1.0;
    assert!(
        run(&Config::embedded(), &s, |_| {})
            .err()
            .unwrap()
            .contains("--duration")
    );
    let mut s = scenario(Experiment::Transparency, 1, 1.0);
    s.speed_kmh = 50.0;
    let e = run(&Config::embedded(), &s, |_| {}).err().unwrap();
    assert!(e.contains("speed"), "{e}");
    let mut s = scenario(Experiment::Transparency, 1, 1.0);
    s.profile = "Z_none".into();
    assert!(
        run(&Config::embedded(), &s, |_| {})
            .err()
            .unwrap()
            .contains("Z_none")
    );
}

#[test]
fn the_csv_header_names_every_value_of_a_row() {
    let r = rows(&scenario(Experiment::Transparency, 1, 0.1));
    let line = String::from_utf8(csv_text(&r[..1])).unwrap();
    assert_eq!(
        line.trim_end().split(',').count(),
        csv::header().split(',').count()
    );
    assert_eq!(csv::column("theta_act_rad_LA"), Some(7));
}

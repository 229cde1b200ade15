//! This crate's publisher against its own reader: for both reliabilities
//! the writer made from a config matches the reader made from the same
//! config, and every sensor arrives exactly as written. Everything stays on
//! 127.0.0.1, each test in a DDS domain of its own.

use std::collections::BTreeMap;
use std::net::{IpAddr, Ipv4Addr};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tandem_ros2_imu::publish::advertise;
use tandem_ros2_imu::{ImuMessage, Reliability, Ros2Config, subscribe};

/// A domain of this test's own (the Cyclone tests take `pid·7 + slot·37`).
fn domain(slot: u32) -> u16 {
    ((std::process::id() * 13 + 101 + slot * 41) % 233) as u16
}

fn quat(s: usize, k: u64) -> [f64; 4] {
    let a = 0.01 * (s as f64 + 1.0) + 1e-4 * k as f64;
    [a.cos(), 0.0, a.sin(), 0.0]
}

fn sample_arrives_exactly(slot: u32, reliability: Reliability) {
    let cfg = Ros2Config {
        domain_id: domain(slot),
        reliability,
        networks: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        ..Ros2Config::default()
    };
    let got: Arc<Mutex<Vec<ImuMessage>>> = Arc::default();
    let sink = Arc::clone(&got);
    let _sub = subscribe(&cfg, move |m| sink.lock().unwrap().push(m)).expect("subscribes");
    let mut publisher = advertise(&cfg).expect("advertises");
    assert_eq!(publisher.dds_topic(), "rt/mcs_imu");
    let ids: [String; 6] = core::array::from_fn(|s| format!("imu_{s}"));
    let until = Instant::now() + Duration::from_secs(30);
    let mut k = 0u64;
    // Until every sensor of some sample arrived (discovery takes a while).
    let complete = loop {
        assert!(
            Instant::now() < until,
            "no complete sample within 30 s ({} messages, {} readers matched)",
            got.lock().unwrap().len(),
            publisher.matched()
        );
        let q: [[f64; 4]; 6] = core::array::from_fn(|s| quat(s, k));
        let stamp = 1_700_000_000_000_000_000 + k * 5_000_000;
        publisher.publish_sample(&ids, stamp, &q, 0x3f).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        let mut per: BTreeMap<u64, Vec<ImuMessage>> = BTreeMap::new();
        for m in got.lock().unwrap().iter() {
            per.entry(m.stamp_ns).or_default().push(m.clone());
        }
        if let Some((_, ms)) = per.into_iter().find(|(_, ms)| ms.len() == 6) {
            break ms;
        }
        k += 1;
    };
    assert!(publisher.matched() >= 1, "a reader matched");
    let k = (complete[0].stamp_ns - 1_700_000_000_000_000_000) / 5_000_000;
    let mut frames: Vec<&str> = complete.iter().map(|m| m.frame_id.as_str()).collect();
    frames.sort();
    assert_eq!(
        frames,
        ["imu_0", "imu_1", "imu_2", "imu_3", "imu_4", "imu_5"]
    );
    for m in &complete {
        let s: usize = m.frame_id[4..].parse().unwrap();
        assert_eq!(m.orientation_wxyz, quat(s, k), "{}", m.frame_id);
        assert_eq!(m.angular_velocity_rad_s, [0.0; 3]);
    }
}

#[test]
fn best_effort_writer_matches_the_best_effort_reader() {
    sample_arrives_exactly(0, Reliability::BestEffort);
}

#[test]
fn reliable_writer_matches_the_reliable_reader() {
    sample_arrives_exactly(1, Reliability::Reliable);
}

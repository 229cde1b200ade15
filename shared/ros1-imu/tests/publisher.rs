//! This crate's publisher against its own subscriber on a real ROS 1
//! master (Debian's roscore, a port of this test's own): it registers
//! under a name of its own, the subscriber connects to it, and every
//! sensor of a sample arrives exactly as published.
//!
//! Needs `roscore` (`apt-get install -y ros-core python3-rospy
//! python3-sensor-msgs`); without it the test says so and passes, unless
//! TANDEM_REQUIRE_ROS1 is set.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tandem_e2e::ros1::{Roscore, ros1_here};
use tandem_ros1_imu::publish::{PUBLISHER_NODE_NAME, advertise};
use tandem_ros1_imu::{ImuMessage, Ros1Config, subscribe};

fn quat(s: usize, k: u64) -> [f64; 4] {
    let a = 0.02 * (s as f64 + 1.0) + 1e-4 * k as f64;
    [a.cos(), 0.0, a.sin(), 0.0]
}

#[test]
fn a_published_sample_arrives_exactly_at_the_subscriber() {
    if !ros1_here("a_published_sample_arrives_exactly_at_the_subscriber") {
        return;
    }
    let core = Roscore::start();
    let cfg = Ros1Config {
        master_uri: core.uri.clone(),
        topic: "suit/mcs_imu".into(),
        node_name: "tandem_imu_test".into(),
    };
    let got: Arc<Mutex<Vec<ImuMessage>>> = Arc::default();
    let sink = Arc::clone(&got);
    let sub = subscribe(&cfg, move |m| sink.lock().unwrap().push(m)).expect("subscribes");
    // The publisher's own node name: the subscriber's would be shut down.
    let mut publisher = advertise(&Ros1Config {
        node_name: String::new(),
        ..cfg.clone()
    })
    .expect("advertises");
    assert_eq!(publisher.topic(), "/suit/mcs_imu");
    assert_ne!(PUBLISHER_NODE_NAME, "tandem_imu");
    let ids: [String; 6] = core::array::from_fn(|s| format!("imu_{s}"));
    let until = Instant::now() + Duration::from_secs(30);
    let mut k = 0u64;
    let complete = loop {
        assert!(
            Instant::now() < until,
            "no complete sample within 30 s ({} messages; subscriber: {:?})",
            got.lock().unwrap().len(),
            sub.last_error()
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
    assert!(publisher.connected());
    let k = (complete[0].stamp_ns - 1_700_000_000_000_000_000) / 5_000_000;
    for (s, m) in complete.iter().enumerate() {
        // One connection: the order published.
        assert_eq!(m.frame_id, format!("imu_{s}"));
        assert_eq!(m.orientation_wxyz, quat(s, k));
    }
    assert_eq!(sub.errors(), 0, "{:?}", sub.last_error());
}

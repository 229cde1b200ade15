//! The subscriber against a real ROS 1: Debian's roscore and a rospy
//! publisher (tests/publish_imu.py), each test with a master of its own.
//!
//! Needs `roscore` and Debian's python3 with rospy and sensor_msgs
//! (`apt-get install -y ros-core python3-rospy python3-sensor-msgs`).
//! Without them the tests say so and pass, unless TANDEM_REQUIRE_ROS1 is
//! set: then they fail.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tandem_e2e::ros1::{Group, Roscore, ros1_here};
use tandem_ros1_imu::{ImuMessage, Ros1Config, Ros1Subscription, subscribe};

const TOPIC: &str = "mcs_imu";

/// This crate's publisher and subscription config on a test master.
trait TestMaster {
    fn publisher(&self, kind: &str) -> Group;
    fn config(&self) -> Ros1Config;
}

impl TestMaster for Roscore {
    /// Starts tests/publish_imu.py (`imu` or `string`) on [`TOPIC`].
    fn publisher(&self, kind: &str) -> Group {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/publish_imu.py");
        self.python(std::path::Path::new(script), &[kind, TOPIC, "200"])
    }

    fn config(&self) -> Ros1Config {
        Ros1Config {
            master_uri: self.uri.clone(),
            topic: TOPIC.into(),
            node_name: "tandem_imu_test".into(),
        }
    }
}

type Inbox = Arc<Mutex<Vec<ImuMessage>>>;

fn subscribe_into(core: &Roscore) -> (Ros1Subscription, Inbox) {
    let inbox: Inbox = Arc::default();
    let sink = inbox.clone();
    let sub = subscribe(&core.config(), move |m| sink.lock().unwrap().push(m))
        .unwrap_or_else(|e| panic!("subscribe: {e}"));
    (sub, inbox)
}

fn count(inbox: &Inbox) -> usize {
    inbox.lock().unwrap().len()
}

/// Waits until `cond` holds, at most `secs`.
fn wait_for(secs: u64, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

/// What publish_imu.py sends for sensor i: (w, x, y, z), ω, a.
fn expected(i: usize) -> ([f64; 4], [f64; 3], [f64; 3]) {
    let k = (i + 1) as f64;
    let j = i as f64;
    (
        [0.5, 0.125 * k, -0.25, 0.0625 * k],
        [j / 8.0, 2.0 * j / 8.0, 3.0 * j / 8.0],
        [0.0, 0.0, 9.8125],
    )
}

#[test]
fn six_sensors_arrive_exact_at_200_hz_and_come_back_after_a_publisher_crash() {
    if !ros1_here("six_sensors_arrive_exact_at_200_hz…") {
        return;
    }
    let core = Roscore::start();
    // Subscribed before the publisher exists: the master tells us of it.
    let (sub, inbox) = subscribe_into(&core);
    let mut publisher = core.publisher("imu");
    assert!(
        wait_for(30, || count(&inbox) > 0),
        "no message within 30 s of starting the publisher; errors {}: {:?}",
        sub.errors(),
        sub.last_error()
    );

    // Settle, then measure over a window of 4 s.
    std::thread::sleep(Duration::from_millis(500));
    let start = count(&inbox);
    let window = Duration::from_secs(4);
    let t0 = Instant::now();
    std::thread::sleep(window);
    let elapsed = t0.elapsed().as_secs_f64();
    let msgs: Vec<ImuMessage> = inbox.lock().unwrap()[start..].to_vec();

    let mut per: BTreeMap<String, Vec<&ImuMessage>> = BTreeMap::new();
    for m in &msgs {
        per.entry(m.frame_id.clone()).or_default().push(m);
    }
    let ids: Vec<&str> = per.keys().map(String::as_str).collect();
    assert_eq!(
        ids,
        ["imu_0", "imu_1", "imu_2", "imu_3", "imu_4", "imu_5"],
        "frame_ids"
    );
    for (i, (id, ms)) in per.iter().enumerate() {
        let (q, w, a) = expected(i);
        for m in ms {
            assert_eq!(m.orientation_wxyz, q, "{id} orientation (w, x, y, z)");
            assert_eq!(m.angular_velocity_rad_s, w, "{id} angular velocity");
            assert_eq!(m.linear_acceleration_m_s2, a, "{id} linear acceleration");
        }
        for pair in ms.windows(2) {
            assert!(
                pair[1].stamp_ns > pair[0].stamp_ns,
                "{id}: stamps must increase"
            );
            assert!(
                pair[1].recv_ns >= pair[0].recv_ns,
                "{id}: receipt times must not go back"
            );
        }
        // A stamp of the publisher's wall clock, 2001 or later.
        assert!(ms[0].stamp_ns > 1_000_000_000 * 1_000_000_000, "{id} stamp");
        let hz = ms.len() as f64 / elapsed;
        eprintln!("{id}: {} messages in {elapsed:.2} s = {hz:.1} Hz", ms.len());
        assert!(
            (120.0..=240.0).contains(&hz),
            "{id}: {hz:.1} Hz, expected near 200"
        );
    }
    eprintln!(
        "received {} messages in the window ({:.1} /s), {} in all",
        msgs.len(),
        msgs.len() as f64 / elapsed,
        count(&inbox)
    );

    // The publisher crashes: messages stop, nothing else happens.
    publisher.crash();
    std::thread::sleep(Duration::from_millis(500));
    let after_crash = count(&inbox);
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(count(&inbox), after_crash, "messages after the crash");

    // It comes back (same node name, new port): so do the messages.
    let _publisher = core.publisher("imu");
    let t_restart = Instant::now();
    assert!(
        wait_for(30, || count(&inbox) > after_crash + 600),
        "messages did not come back within 30 s of restarting the publisher; errors {}: {:?}",
        sub.errors(),
        sub.last_error()
    );
    eprintln!(
        "messages back {:.2} s after the restart",
        t_restart.elapsed().as_secs_f64()
    );
    assert_eq!(sub.errors(), 0, "errors: {:?}", sub.last_error());
    assert_eq!(sub.received() as usize, count(&inbox));
    drop(sub);
}

#[test]
fn another_type_on_the_topic_is_one_clear_error_and_no_crash() {
    if !ros1_here("another_type_on_the_topic_is_one_clear_error…") {
        return;
    }
    let core = Roscore::start();
    let (sub, inbox) = subscribe_into(&core);
    let _wrong = core.publisher("string");
    assert!(
        wait_for(30, || sub.errors() > 0),
        "no error within 30 s of a std_msgs/String publisher on the topic"
    );
    let e = sub.last_error().unwrap();
    eprintln!("error: {e}");
    assert!(e.contains("std_msgs/String"), "{e}");
    assert!(e.contains("sensor_msgs/Imu"), "{e}");
    assert!(e.contains("/mcs_imu"), "{e}");
    assert!(e.contains("[imu.ros1] topic"), "{e}");
    assert!(!e.contains('\n'), "{e}");
    // A lasting state counts once, not on every check.
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(sub.errors(), 1, "{:?}", sub.last_error());
    assert_eq!(count(&inbox), 0, "nothing decoded from the wrong type");

    // The right publisher joins: its messages flow regardless.
    let _imu = core.publisher("imu");
    assert!(
        wait_for(30, || count(&inbox) > 600),
        "no sensor_msgs/Imu beside the wrong publisher; errors {}: {:?}",
        sub.errors(),
        sub.last_error()
    );
}

#[test]
fn the_master_going_away_is_counted_and_drop_does_not_hang() {
    if !ros1_here("the_master_going_away_is_counted…") {
        return;
    }
    let mut core = Roscore::start();
    let (sub, inbox) = subscribe_into(&core);
    let _imu = core.publisher("imu");
    assert!(wait_for(30, || count(&inbox) > 0), "no message");
    core.stop();
    assert!(
        wait_for(10, || sub.errors() > 0),
        "no error within 10 s of the master stopping"
    );
    let e = sub.last_error().unwrap();
    eprintln!("error: {e}");
    assert!(
        e.starts_with(&format!("ROS master at {} not reachable", core.uri)),
        "{e}"
    );
    assert!(e.contains("start roscore"), "{e}");
    // The connected publisher goes on sending without a master.
    let n = count(&inbox);
    assert!(
        wait_for(10, || count(&inbox) > n + 100),
        "publisher stopped"
    );
    let t = Instant::now();
    drop(sub);
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "drop took {:?}",
        t.elapsed()
    );
}

#[test]
fn the_probe_tells_the_topics_type_and_counts_every_sensor() {
    if !ros1_here("the_probe_tells_the_topics_type_and_counts_every_sensor") {
        return;
    }
    use tandem_ros1_imu::probe::{count_frames, published_type};
    let core = Roscore::start();
    let cfg = core.config();
    let within = Duration::from_secs(2);
    assert_eq!(
        published_type(&cfg, within),
        Ok(None),
        "nothing publishes yet"
    );

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/publish_imu.py");
    let _wrong = core.python(std::path::Path::new(script), &["string", "chatter", "50"]);
    let chatter = Ros1Config {
        topic: "chatter".into(),
        ..core.config()
    };
    assert!(
        wait_for(30, || published_type(&chatter, within)
            == Ok(Some("std_msgs/String".into()))),
        "the master never had /chatter as std_msgs/String"
    );

    let _imu = core.publisher("imu");
    assert!(
        wait_for(30, || published_type(&cfg, within)
            == Ok(Some(tandem_ros1_imu::IMU_TYPE.into()))),
        "the master never had /{TOPIC} as sensor_msgs/Imu"
    );
    let t = Instant::now();
    let c = count_frames(&cfg, within, Duration::from_millis(1500)).expect("subscribes");
    eprintln!("probe: {:?} in {:.2} s", c, t.elapsed().as_secs_f64());
    assert_eq!(c.window_s, 1.5);
    let ids: Vec<&str> = c.counts.keys().map(String::as_str).collect();
    assert_eq!(ids, ["imu_0", "imu_1", "imu_2", "imu_3", "imu_4", "imu_5"]);
    for (id, n) in &c.counts {
        // 120–240 Hz, as above: rospy on a loaded machine lags.
        assert!((180..=360).contains(n), "{id}: {n} messages in 1.5 s");
    }
    assert_eq!(c.last_error, None);
}

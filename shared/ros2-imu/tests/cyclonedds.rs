//! Against an independent DDS implementation: Cyclone DDS's Python binding
//! publishing `sensor_msgs/msg/Imu` as a ROS 2 driver of the suit does
//! (tests/publish_imu.py). Everything stays on 127.0.0.1, each test in a
//! domain of its own so that they run side by side.
//!
//! Without the Python module `cyclonedds` the tests say so and pass, unless
//! TANDEM_REQUIRE_ROS2 is set (then they fail). TANDEM_PYTHON names the
//! interpreter (default python3).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::{IpAddr, Ipv4Addr};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tandem_ros2_imu::{ImuMessage, Reliability, Ros2Config, Ros2Subscription, subscribe};

const SENSORS: usize = 6;

fn python() -> String {
    std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

/// False (and why, on stderr) when the tests cannot run here.
fn have_cyclonedds() -> bool {
    let ok = Command::new(python())
        .args(["-c", "import cyclonedds.domain"])
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        let msg = format!(
            "the Python module cyclonedds is missing for {}: install it (python3 -m pip install cyclonedds, scripts/setup.sh does) or set TANDEM_PYTHON",
            python()
        );
        if std::env::var_os("TANDEM_REQUIRE_ROS2").is_some() {
            panic!("{msg} (TANDEM_REQUIRE_ROS2 is set)");
        }
        // Past the test harness's capture, so that a skip is seen.
        let _ = writeln!(std::io::stderr(), "skipped: {msg}");
    }
    ok
}

/// A domain of this test's own: from the process id, `slot` apart.
fn domain(slot: u32) -> u16 {
    ((std::process::id() * 7 + slot * 37) % 233) as u16
}

struct Publisher(Child);

impl Publisher {
    fn start(domain: u16, reliability: &str) -> Publisher {
        Self::start_with(domain, &["--reliability", reliability])
    }

    fn start_with(domain: u16, args: &[&str]) -> Publisher {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/publish_imu.py");
        let mut child = Command::new(python())
            .arg(script)
            .arg(domain.to_string())
            .args(args)
            .args(["--loopback", "--seconds", "60"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("python starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert_eq!(line.trim(), "ready", "publish_imu.py did not start");
        Publisher(child)
    }

    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        self.kill();
    }
}

type Received = Arc<Mutex<Vec<ImuMessage>>>;

fn subscribe_loopback(domain: u16, reliability: Reliability) -> (Ros2Subscription, Received) {
    let received: Received = Arc::default();
    let sink = Arc::clone(&received);
    let cfg = Ros2Config {
        domain_id: domain,
        reliability,
        networks: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        ..Ros2Config::default()
    };
    let sub = subscribe(&cfg, move |m| sink.lock().unwrap().push(m)).expect("subscribes");
    (sub, received)
}

fn count(received: &Received) -> usize {
    received.lock().unwrap().len()
}

/// Waits until `received` holds more than `n` messages; the time it took.
fn wait_beyond(received: &Received, n: usize, within: Duration) -> Duration {
    let t0 = Instant::now();
    while count(received) <= n {
        assert!(
            t0.elapsed() < within,
            "no message within {within:?} (have {})",
            count(received)
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    t0.elapsed()
}

/// Asserts what every message of publish_imu.py carries; returns the
/// messages per sensor.
fn check(messages: &[ImuMessage]) -> BTreeMap<String, Vec<&ImuMessage>> {
    let mut per: BTreeMap<String, Vec<&ImuMessage>> = BTreeMap::new();
    for m in messages {
        per.entry(m.frame_id.clone()).or_default().push(m);
    }
    let names: Vec<_> = per.keys().cloned().collect();
    let want: Vec<_> = (0..SENSORS).map(|k| format!("imu_{k}")).collect();
    assert_eq!(names, want, "the six frame_ids");
    for (k, name) in want.iter().enumerate() {
        let kf = k as f64;
        let mut last_stamp = 0;
        for m in &per[name] {
            let n = m.angular_velocity_rad_s[0];
            assert_eq!(
                m.orientation_wxyz,
                [1.0 / (kf + 3.0), kf + 0.25, n / 2.0, -(kf + 0.75)],
                "{name}: the quaternion as published, reordered to wxyz"
            );
            assert_eq!(m.angular_velocity_rad_s, [n, kf, 0.5]);
            assert_eq!(m.linear_acceleration_m_s2, [0.0, 0.0, 9.81]);
            assert!(m.stamp_ns > last_stamp, "{name}: stamps increase");
            last_stamp = m.stamp_ns;
            assert!(m.recv_ns > 0);
        }
    }
    per
}

/// Collects for `window` once messages flow; the per-sensor rates, Hz.
fn rates(received: &Received, window: Duration) -> (Vec<ImuMessage>, Vec<f64>) {
    wait_beyond(received, 0, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let skip = count(received);
    std::thread::sleep(window);
    let messages = received.lock().unwrap()[skip..].to_vec();
    let per = check(&messages);
    let rates = per
        .values()
        .map(|v| {
            let span = (v[v.len() - 1].recv_ns - v[0].recv_ns) as f64 * 1e-9;
            (v.len() - 1) as f64 / span
        })
        .collect();
    (messages, rates)
}

#[test]
fn best_effort_six_sensors_as_published_at_200_hz() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(0);
    let _publisher = Publisher::start(d, "best_effort");
    let (sub, received) = subscribe_loopback(d, Reliability::BestEffort);
    let first = wait_beyond(&received, 0, Duration::from_secs(20));
    let (messages, rates) = rates(&received, Duration::from_secs(3));
    eprintln!(
        "best effort, domain {d}: first message {first:?} after subscribing, {} messages in 3 s, per-sensor Hz {rates:.1?}, participants seen {}, errors {}",
        messages.len(),
        sub.participants_seen(),
        sub.errors()
    );
    for r in &rates {
        assert!((150.0..250.0).contains(r), "per-sensor rate {r:.1} Hz");
    }
    assert_eq!(sub.participants_seen(), 1);
    assert_eq!(sub.errors(), 0, "{:?}", sub.last_error());
}

#[test]
fn reliable_reader_with_a_reliable_publisher_misses_nothing() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(1);
    let _publisher = Publisher::start(d, "reliable");
    let (sub, received) = subscribe_loopback(d, Reliability::Reliable);
    let (messages, rates) = rates(&received, Duration::from_secs(3));
    let per = check(&messages);
    let mut gaps = 0;
    for v in per.values() {
        for w in v.windows(2) {
            if w[1].angular_velocity_rad_s[0] != w[0].angular_velocity_rad_s[0] + 1.0 {
                gaps += 1;
            }
        }
    }
    eprintln!(
        "reliable, domain {d}: {} messages in 3 s, per-sensor Hz {rates:.1?}, sequence gaps {gaps}, errors {}",
        messages.len(),
        sub.errors()
    );
    for r in &rates {
        assert!((150.0..250.0).contains(r), "per-sensor rate {r:.1} Hz");
    }
    assert_eq!(gaps, 0, "a reliable reader gets every sample");
    assert_eq!(sub.errors(), 0, "{:?}", sub.last_error());
}

#[test]
fn publisher_killed_then_restarted() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(2);
    let mut publisher = Publisher::start(d, "best_effort");
    let (sub, received) = subscribe_loopback(d, Reliability::BestEffort);
    wait_beyond(&received, 100, Duration::from_secs(20));
    publisher.kill();
    std::thread::sleep(Duration::from_millis(300));
    let after_kill = count(&received);
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(
        count(&received),
        after_kill,
        "messages stop with the publisher"
    );
    let last_stamp = received.lock().unwrap().last().unwrap().stamp_ns;

    let _publisher = Publisher::start(d, "best_effort");
    let back = wait_beyond(&received, after_kill + 100, Duration::from_secs(20));
    let messages = received.lock().unwrap()[after_kill..].to_vec();
    check(&messages);
    assert!(messages[0].stamp_ns > last_stamp);
    eprintln!(
        "kill/restart, domain {d}: {after_kill} messages before the kill, none in the 1 s after; 100 more {back:?} after the restart; errors {}",
        sub.errors()
    );
    assert_eq!(sub.errors(), 0, "{:?}", sub.last_error());
}

#[test]
fn unsubscribing_stops_the_handler() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(3);
    let _publisher = Publisher::start(d, "reliable");
    let (sub, received) = subscribe_loopback(d, Reliability::BestEffort);
    wait_beyond(&received, 0, Duration::from_secs(20));
    let t0 = Instant::now();
    drop(sub);
    let dropped = t0.elapsed();
    let n = count(&received);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(count(&received), n, "no message after the drop");
    eprintln!("unsubscribe, domain {d}: the drop took {dropped:?}");
    assert!(dropped < Duration::from_secs(2), "drop took {dropped:?}");
}

#[test]
fn a_reliable_reader_says_a_best_effort_publisher_does_not_match() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(4);
    let _publisher = Publisher::start(d, "best_effort");
    let (sub, received) = subscribe_loopback(d, Reliability::Reliable);
    let t0 = Instant::now();
    while sub.errors() == 0 && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let e = sub.last_error().expect("the mismatch is reported");
    eprintln!(
        "QoS mismatch, domain {d}: reported after {:?}: {e}",
        t0.elapsed()
    );
    assert!(e.contains("reliability = BestEffort"), "{e}");
    assert!(!e.contains('\n'), "one line: {e}");
    assert_eq!(
        count(&received),
        0,
        "no message from a mismatched publisher"
    );
    assert_eq!(sub.participants_seen(), 1, "discovery still sees it");
}

#[test]
fn samples_that_are_not_an_imu_are_counted_and_skipped() {
    if !have_cyclonedds() {
        return;
    }
    let d = domain(5);
    let _publisher = Publisher::start_with(d, &["--truncated"]);
    let (sub, received) = subscribe_loopback(d, Reliability::BestEffort);
    let t0 = Instant::now();
    while sub.errors() < 100 && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let e = sub.last_error().expect("the broken samples are reported");
    eprintln!(
        "truncated samples, domain {d}: {} errors in {:?}: {e}",
        sub.errors(),
        t0.elapsed()
    );
    assert!(sub.errors() >= 100);
    assert!(e.contains("not a sensor_msgs/msg/Imu"), "{e}");
    assert!(!e.contains('\n'), "one line: {e}");
    assert_eq!(count(&received), 0);
}

#[test]
fn configuration_errors_name_the_problem_and_the_fix() {
    let bad = |cfg: Ros2Config| subscribe(&cfg, |_| {}).err().expect("refused");
    let errors = [
        (
            bad(Ros2Config {
                domain_id: 300,
                ..Ros2Config::default()
            }),
            ["300", "ROS_DOMAIN_ID"],
        ),
        (
            bad(Ros2Config {
                topic: "mcs imu".into(),
                ..Ros2Config::default()
            }),
            ["\"mcs imu\"", "valid ROS name"],
        ),
        (
            bad(Ros2Config {
                depth: 0,
                ..Ros2Config::default()
            }),
            ["depth 0", "at least 1"],
        ),
    ];
    for (e, says) in errors {
        assert!(says.iter().all(|s| e.contains(s)), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
    }
    let cfg = Ros2Config {
        topic: "/suit/mcs_imu".into(),
        ..Ros2Config::default()
    };
    assert_eq!(cfg.dds_topic().unwrap(), "rt/suit/mcs_imu");
}

#[test]
fn the_probe_names_the_writer_its_type_and_counts_every_sensor() {
    if !have_cyclonedds() {
        return;
    }
    use tandem_ros2_imu::probe::probe;
    let d = domain(6);
    let cfg = Ros2Config {
        domain_id: d,
        networks: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        ..Ros2Config::default()
    };
    let window = Duration::from_millis(1500);
    let empty = probe(&cfg, Duration::from_millis(500), window).expect("joins");
    assert_eq!(empty.dds_topic, "rt/mcs_imu");
    assert!(
        empty.writers.is_empty() && empty.counts.is_empty(),
        "{empty:?}"
    );
    assert!(empty.window_s >= 0.5, "{empty:?}");

    let _publisher = Publisher::start(d, "best_effort");
    let t = Instant::now();
    let p = probe(&cfg, Duration::from_secs(2), window).expect("joins");
    eprintln!("probe, domain {d}: {p:?} in {:?}", t.elapsed());
    assert_eq!(p.writers.len(), 1, "{p:?}");
    assert_eq!(p.writers[0].type_name, tandem_ros2_imu::IMU_TYPE_NAME);
    assert!(p.participants >= 1, "{p:?}");
    assert_eq!(p.window_s, 1.5);
    let ids: Vec<&str> = p.counts.keys().map(String::as_str).collect();
    assert_eq!(ids, ["imu_0", "imu_1", "imu_2", "imu_3", "imu_4", "imu_5"]);
    for (id, n) in &p.counts {
        // 150–250 Hz, as above.
        assert!((225..=375).contains(n), "{id}: {n} messages in 1.5 s");
    }
    assert_eq!(p.last_error, None);
}

//! The subscriber against a real ROS 1: Debian's roscore and a rospy
//! publisher (tests/publish_imu.py), each test with a master of its own.
//!
//! Needs `roscore` and Debian's python3 with rospy and sensor_msgs
//! (`apt-get install -y ros-core python3-rospy python3-sensor-msgs`).
//! Without them the tests say so and pass, unless TANDEM_REQUIRE_ROS1 is
//! set: then they fail.

use std::collections::BTreeMap;
use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tandem_ros1_imu::{ImuMessage, Ros1Config, Ros1Subscription, subscribe};

/// Debian's interpreter, where its rospy lives (not a virtualenv's).
const SYSTEM_PYTHON: &str = "/usr/bin/python3";
const TOPIC: &str = "mcs_imu";

/// Whether ROS 1 is here; panics when it is required and missing.
fn ros1_here(test: &str) -> bool {
    let roscore = Command::new("sh")
        .args(["-c", "command -v roscore"])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    let rospy = Command::new(SYSTEM_PYTHON)
        .args(["-c", "import rospy, sensor_msgs.msg, std_msgs.msg"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if roscore && rospy {
        return true;
    }
    let missing = "ROS 1 is not installed (roscore, or rospy/sensor_msgs for /usr/bin/python3): apt-get install -y ros-core python3-rospy python3-sensor-msgs";
    if std::env::var_os("TANDEM_REQUIRE_ROS1").is_some() {
        panic!("{missing} (TANDEM_REQUIRE_ROS1 is set)");
    }
    // Straight to stderr, past the test harness's capture: a skip is seen.
    let _ = writeln!(
        std::io::stderr(),
        "skipping {test}: {missing} (set TANDEM_REQUIRE_ROS1 to make this a failure)"
    );
    false
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A process group (the child and all it starts), killed on drop.
struct Group {
    child: Child,
}

impl Group {
    fn spawn(cmd: &mut Command) -> Group {
        let child = cmd
            .process_group(0)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        Group { child }
    }

    fn kill(&mut self) {
        let pgid = self.child.id() as libc::pid_t;
        // SAFETY: signalling our own child's process group.
        unsafe { libc::kill(-pgid, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(3);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        // SAFETY: as above; whatever is left of the group goes now.
        unsafe { libc::kill(-pgid, libc::SIGKILL) };
        let _ = self.child.wait();
    }

    /// SIGKILL to the group: a crash, nothing unregisters.
    fn crash(&mut self) {
        // SAFETY: signalling our own child's process group.
        unsafe { libc::kill(-(self.child.id() as libc::pid_t), libc::SIGKILL) };
        let _ = self.child.wait();
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A roscore on a port of its own, with its logs in a directory of its own;
/// killed with its children (rosmaster, rosout) on drop.
struct Roscore {
    group: Option<Group>,
    uri: String,
    home: PathBuf,
}

impl Roscore {
    fn start() -> Roscore {
        let port = free_port();
        let uri = format!("http://127.0.0.1:{port}");
        let home =
            std::env::temp_dir().join(format!("tandem-ros1-imu-{}-{port}", std::process::id()));
        std::fs::create_dir_all(&home).unwrap();
        let mut cmd = Command::new("roscore");
        cmd.args(["-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        let core = Roscore {
            group: None,
            uri,
            home,
        };
        core.ros_env(&mut cmd);
        let mut core = core;
        core.group = Some(Group::spawn(&mut cmd));
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "roscore -p {port} did not listen within 30 s (logs in {})",
                core.home.display()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        core
    }

    fn ros_env(&self, cmd: &mut Command) {
        cmd.env("ROS_MASTER_URI", &self.uri)
            .env("ROS_HOME", &self.home)
            .env("ROS_LOG_DIR", self.home.join("log"))
            .env("ROS_IP", "127.0.0.1")
            .env_remove("ROS_HOSTNAME");
    }

    /// Starts tests/publish_imu.py (`imu` or `string`) on [`TOPIC`].
    fn publisher(&self, kind: &str) -> Group {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/publish_imu.py");
        let mut cmd = Command::new(SYSTEM_PYTHON);
        cmd.args([script, kind, TOPIC, "200"])
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        self.ros_env(&mut cmd);
        Group::spawn(&mut cmd)
    }

    fn config(&self) -> Ros1Config {
        Ros1Config {
            master_uri: self.uri.clone(),
            topic: TOPIC.into(),
            node_name: "tandem_imu_test".into(),
        }
    }

    fn stop(&mut self) {
        if let Some(mut group) = self.group.take() {
            group.kill();
        }
    }
}

impl Drop for Roscore {
    fn drop(&mut self) {
        self.stop();
        let _ = std::fs::remove_dir_all(&self.home);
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

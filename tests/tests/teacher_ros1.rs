//! The teacher from ROS 1, end to end: Debian's roscore and a rospy driver
//! (tests/ros1_suit_publisher.py: six `sensor_msgs/Imu` per 5 ms tick,
//! frame_id imu_0 … imu_5) into `tandem run --sim` with
//! `imu.source = "ros1"`. Judged from outside: every sample on
//! `tandem/imu_raw` is assembled from one tick's six messages, bit for bit
//! (never a mix of two ticks); the driver killed → the bridge reports the
//! teacher stale and the reference leaves the IMU; restarted → back.
//! Needs ROS 1 (`apt-get install -y ros-core python3-rospy
//! python3-sensor-msgs`); without it the test says so and passes, unless
//! TANDEM_REQUIRE_ROS1 is set.
use std::path::Path;
use std::time::{Duration, Instant};

use tandem_contract::codes::{ReferenceSource, ServiceId, ServiceState, fault};
use tandem_contract::sample::ImuSample;
use tandem_contract::topic;
use tandem_e2e::Fixture;
use tandem_e2e::ros1::{Roscore, ros1_here};

const UP: Duration = Duration::from_secs(30);
const IDENTITY: [f64; 4] = [1.0, 0.0, 0.0, 0.0];
/// The driver's pose after standing (ros1_suit_publisher.py's POSE).
const POSE: [[f64; 4]; 6] = [
    [0.9996875162757026, 0.0, 0.024997395914712332, 0.0],
    [0.9987502603949663, 0.0, 0.04997916927067833, 0.0],
    [0.9971888181122075, 0.0, 0.07492970727274235, 0.0],
    [0.9950041652780258, 0.0, 0.09983341664682815, 0.0],
    [0.992197667229329, 0.0, 0.12467473338522769, 0.0],
    [0.9887710779360422, 0.0, 0.14943813247359924, 0.0],
];

fn driver(core: &Roscore) -> tandem_e2e::ros1::Group {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/ros1_suit_publisher.py");
    core.python(Path::new(script), &["mcs_imu", "400"])
}

#[test]
fn the_teacher_over_ros1_is_assembled_exactly_and_its_loss_is_handled() {
    if !ros1_here("the_teacher_over_ros1_is_assembled_exactly_and_its_loss_is_handled") {
        return;
    }
    let core = Roscore::start();
    let fx = Fixture::with_deadline("teacher-ros1", Duration::from_secs(150));
    let path = fx.dir().join("ros1.toml");
    let text = include_str!("../../deploy/config/tandem.toml")
        .replacen("source = \"sim\"\n", "source = \"ros1\"\n", 1)
        .replacen(
            "master_uri = \"\"",
            &format!("master_uri = \"{}\"", core.uri),
            1,
        );
    assert!(text.contains("source = \"ros1\"") && text.contains(&core.uri));
    std::fs::write(&path, text).unwrap();
    // The bridge's node must be reachable by the driver: this host, by address.
    fx.set_env("ROS_IP", "127.0.0.1");
    let run = fx.start(
        "tandem",
        &["run", "--sim", "--config", path.to_str().unwrap()],
    );
    let mut obs = fx.observer();
    assert!(
        obs.wait_status(ServiceId::ImuBridge, UP, |_| true)
            .is_some(),
        "the bridge never reported:\n{}",
        run.output()
    );
    let raw = fx
        .ipc("teacher-ros1-watch")
        .subscriber::<ImuSample>(&topic::IMU_RAW)
        .expect("a subscriber on the suit topic");
    let mut publisher = driver(&core);

    let (mut standing, mut posed) = (0, 0);
    let until = Instant::now() + UP;
    while posed < 200 {
        assert!(
            Instant::now() < until,
            "{standing} standing and {posed} posed samples arrived:\n{}",
            run.output()
        );
        while let Some(s) = raw.next() {
            if s.present != 0x3f {
                continue; // a tick whose messages did not all arrive in time
            }
            if s.quat == [IDENTITY; 6] {
                standing += 1;
            } else {
                assert_eq!(
                    s.quat, POSE,
                    "sample {}: one tick's six messages, exactly",
                    s.seq
                );
                posed += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let b = obs
        .wait_status(ServiceId::ImuBridge, UP, |s| {
            s.state == ServiceState::Active.code()
        })
        .expect("the bridge active");
    assert!(
        (150.0..250.0).contains(&b.detail.rate_hz),
        "rate {} Hz",
        b.detail.rate_hz
    );

    let set = fx.run("tandem", &["set", "mode", "imu"]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let imu = ReferenceSource::Imu.code();
    assert!(
        obs.wait_status(ServiceId::Trajectory, UP, |s| s.detail.source_active == imu)
            .is_some(),
        "the reference never came from the IMU:\n{}",
        run.output()
    );
    publisher.crash();
    assert!(
        obs.wait_status(ServiceId::ImuBridge, UP, |s| s.faults
            & fault::TEACHER_STALE
            != 0)
            .is_some(),
        "the bridge never reported the teacher stale:\n{}",
        run.output()
    );
    assert!(
        obs.wait_status(ServiceId::Trajectory, UP, |s| s.detail.source_active != imu)
            .is_some(),
        "the reference stayed on a silent teacher:\n{}",
        run.output()
    );
    let _publisher = driver(&core);
    assert!(
        obs.wait_status(ServiceId::Trajectory, UP, |s| s.detail.source_active == imu)
            .is_some(),
        "the teacher never came back:\n{}",
        run.output()
    );
    run.signal(libc::SIGINT);
    let st = run.wait_for(UP);
    assert!(
        matches!(st, Some(s) if s.success()),
        "tandem run did not stop cleanly:\n{}",
        run.output()
    );
    eprintln!("ros1 teacher: {standing} standing and {posed} posed samples checked");
}

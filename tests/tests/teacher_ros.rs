//! The teacher from ROS 1, end to end: Debian's roscore and a rospy driver
//! (tests/ros1_suit_publisher.py: six `sensor_msgs/Imu` per 5 ms tick,
//! frame_id imu_0 … imu_5) into `tandem run --sim` with
//! `imu.source = "ros1"`. Judged from outside: every sample on
//! `tandem/imu_raw` is assembled from one tick's six messages, bit for bit
//! (never a mix of two ticks), and every teacher angle imu-ingest
//! publishes equals the angles computed from the published quaternions
//! (1e-6 rad); the driver killed → the bridge reports the teacher stale and
//! the reference leaves the IMU; restarted → back.
//! Needs ROS 1 (`apt-get install -y ros-core python3-rospy
//! python3-sensor-msgs`); without it the test says so and passes, unless
//! TANDEM_REQUIRE_ROS1 is set.
use std::path::Path;
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::TeacherAngles;
use tandem_control::imu::ImuToJoints;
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

fn ros1_driver(core: &Roscore) -> tandem_e2e::ros1::Group {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/ros1_suit_publisher.py");
    core.python(Path::new(script), &["mcs_imu", "400"])
}

/// The driver's process, killed (SIGKILL) on [`Driver::crash`] and on drop.
trait Driver {
    fn crash(&mut self);
}

impl Driver for tandem_e2e::ros1::Group {
    fn crash(&mut self) {
        tandem_e2e::ros1::Group::crash(self);
    }
}

struct Child(std::process::Child);

impl Driver for Child {
    fn crash(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.crash();
    }
}

#[test]
fn the_teacher_over_ros1_is_assembled_exactly_and_its_loss_is_handled() {
    if !ros1_here("the_teacher_over_ros1_is_assembled_exactly_and_its_loss_is_handled") {
        return;
    }
    let core = Roscore::start();
    let config = include_str!("../../deploy/config/tandem.toml")
        .replacen("source = \"sim\"\n", "source = \"ros1\"\n", 1)
        .replacen(
            "master_uri = \"\"",
            &format!("master_uri = \"{}\"", core.uri),
            1,
        );
    assert!(config.contains(&core.uri));
    // The bridge's node must be reachable by the driver: this host, by address.
    let env = [("ROS_IP", "127.0.0.1")];
    teacher_from("ros1", &config, &env, || {
        Box::new(ros1_driver(&core)) as Box<dyn Driver>
    });
}

fn python() -> String {
    std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

#[test]
fn the_teacher_over_ros2_is_assembled_exactly_and_its_loss_is_handled() {
    let have = std::process::Command::new(python())
        .args(["-c", "import cyclonedds.domain"])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        let msg = format!(
            "the Python module cyclonedds is missing for {}: pip install cyclonedds (scripts/setup.sh does) or set TANDEM_PYTHON",
            python()
        );
        assert!(
            std::env::var_os("TANDEM_REQUIRE_ROS2").is_none(),
            "{msg} (TANDEM_REQUIRE_ROS2 is set)"
        );
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "skipped: {msg}");
        return;
    }
    // A DDS domain of this test's own; DDS kept on this host.
    let domain = (std::process::id() * 11 % 233).to_string();
    let config = include_str!("../../deploy/config/tandem.toml")
        .replacen("source = \"sim\"\n", "source = \"ros2\"\n", 1)
        .replacen("domain_id = 0", &format!("domain_id = {domain}"), 1)
        .replacen("networks = []", "networks = [\"127.0.0.1\"]", 1);
    assert!(config.contains(&format!("domain_id = {domain}")));
    teacher_from("ros2", &config, &[], || {
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/ros2-imu/tests/publish_imu.py"
        );
        let child = std::process::Command::new(python())
            .args([script, &domain, "--loopback", "--suit", "400"])
            .stdout(std::process::Stdio::null())
            .spawn()
            .expect("python runs the Cyclone DDS driver");
        Box::new(Child(child)) as Box<dyn Driver>
    });
}

/// `tandem run --sim` with `config`; `driver()` starts the suit's driver.
fn teacher_from(
    tag: &str,
    config: &str,
    env: &[(&str, &str)],
    driver: impl Fn() -> Box<dyn Driver>,
) {
    let fx = Fixture::with_deadline(&format!("teacher-{tag}"), Duration::from_secs(150));
    for (k, v) in env {
        fx.set_env(k, v);
    }
    let (run, mut obs, raw) = tandem_e2e::teacher::start_run(&fx, config, UP);
    let angles = fx
        .ipc("teacher-angles")
        .subscriber::<TeacherAngles>(&tandem_contract::topic::TEACHER_ANGLES)
        .expect("a subscriber on the teacher's angles");
    let mut publisher = driver();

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
    // The teacher's angles: the standing calibration (on the identity
    // orientations, offsets 0) applied to the posed quaternions, exactly.
    let (posed_angles, _) = ImuToJoints::default().step(&POSE, 0x3f);
    let mut angles_checked = 0;
    let until = Instant::now() + UP;
    while angles_checked < 100 {
        assert!(
            Instant::now() < until,
            "{angles_checked} posed teacher angles arrived:\n{}",
            run.output()
        );
        while let Some(t) = angles.next() {
            if t.valid != 0x3f || t.theta_rad.iter().all(|&v| v.abs() < 1e-6) {
                continue; // calibrating, a sensor late, or standing
            }
            for (j, (got, want)) in t.theta_rad.iter().zip(&posed_angles).enumerate() {
                assert!(
                    (got - want).abs() < 1e-6,
                    "sample {} joint {j}: {got} rad published, {want} rad from the quaternions",
                    t.seq
                );
            }
            angles_checked += 1;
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

    let _publisher = tandem_e2e::teacher::loss_and_return(
        &fx,
        &mut obs,
        &run,
        UP,
        || publisher.crash(),
        &driver,
    );
    run.stop_cleanly(UP);
    eprintln!(
        "{tag} teacher: {standing} standing and {posed} posed samples, {angles_checked} teacher angles checked"
    );
}

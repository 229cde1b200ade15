//! `tandem doctor` on a ROS source of the teacher, run as a user runs it:
//! the real binary with a config of `imu.source = "ros1"` (Debian's roscore
//! on a port of its own, the rospy driver tests/ros1_suit_publisher.py) or
//! `"ros2"` (Cyclone DDS from Python, shared/ros2-imu/tests/publish_imu.py,
//! on a DDS domain of its own, kept on 127.0.0.1). Judged from its table:
//! without a driver the topic line fails and names the fix; with one the
//! topic line passes (ROS 2: at least one participant writes the topic)
//! and so does the rate of every sensor. The other lines of the table
//! (kernel, CPUs, CAN) are this host's and are not judged, nor is the exit
//! status they decide.
//!
//! Without ROS 1 (`apt-get install -y ros-core python3-rospy
//! python3-sensor-msgs`) or the Python module cyclonedds the test of that
//! transport says so and passes, unless TANDEM_REQUIRE_ROS1 /
//! TANDEM_REQUIRE_ROS2 is set.
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use tandem_e2e::Fixture;
use tandem_e2e::ros1::{Roscore, ros1_here};

/// One check of the table: `LEVEL  name  detail`, then `fix: …` if any.
#[derive(Debug, Clone, PartialEq)]
struct Line {
    level: String,
    name: String,
    detail: String,
    fix: String,
}

/// The checks of doctor's table.
fn table(stdout: &str) -> Vec<Line> {
    let mut out: Vec<Line> = Vec::new();
    for l in stdout.lines() {
        if let Some(fix) = l.trim_start().strip_prefix("fix: ") {
            if let Some(last) = out.last_mut() {
                last.fix = fix.to_string();
            }
            continue;
        }
        let Some((level, rest)) = l.split_once("  ") else {
            continue;
        };
        if !["PASS", "WARN", "FAIL"].contains(&level) {
            continue;
        }
        // Names are padded to the longest and then two spaces apart.
        let (name, detail) = rest.split_once("  ").unwrap_or((rest, ""));
        out.push(Line {
            level: level.to_string(),
            name: name.trim_end().to_string(),
            detail: detail.trim_start().to_string(),
            fix: String::new(),
        });
    }
    out
}

/// `tandem doctor --config <config>` (written into the fixture's
/// directory) with `env`; its table and its whole stdout.
fn doctor(fx: &Fixture, config: &str, env: &[(&str, &str)]) -> (Vec<Line>, String) {
    let path = fx.dir().join("doctor.toml");
    std::fs::write(&path, config).expect("the config file in the fixture's directory");
    let mut cmd = fx.bin("tandem");
    cmd.args(["doctor", "--config", path.to_str().unwrap()]);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let o = fx.output(&mut cmd);
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        stdout.contains("PREEMPT_RT kernel"),
        "doctor printed no table:\n{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    (table(&stdout), stdout)
}

fn line<'a>(table: &'a [Line], name: &str) -> Option<&'a Line> {
    table.iter().find(|l| l.name == name)
}

/// Asserts the `imu rate` line passes for all six sensors near 200 Hz.
fn assert_rates_pass(table: &[Line], stdout: &str) {
    let rate = line(table, "imu rate").unwrap_or_else(|| panic!("no rate line:\n{stdout}"));
    assert_eq!(rate.level, "PASS", "{stdout}");
    assert!(
        rate.detail.starts_with("6 sensors at ") && rate.detail.ends_with("(nominal 200 Hz ±10 %)"),
        "{stdout}"
    );
    assert!(line(table, "imu reader").is_none(), "{stdout}");
}

/// The rates are judged to 10 %: one Python driver at a time on a small
/// machine, so that the two tests' drivers do not slow each other.
static ONE_DRIVER: Mutex<()> = Mutex::new(());

fn config_with(replace: &[(&str, &str)]) -> String {
    let mut config = include_str!("../../deploy/config/tandem.toml").to_string();
    for (from, to) in replace {
        assert!(
            config.contains(from),
            "deploy/config/tandem.toml has no {from:?}"
        );
        config = config.replacen(from, to, 1);
    }
    config
}

#[test]
fn doctor_checks_the_ros1_topic_and_the_rate_of_every_sensor() {
    if !ros1_here("doctor_checks_the_ros1_topic_and_the_rate_of_every_sensor") {
        return;
    }
    let fx = Fixture::new("doctor-ros1");
    let core = Roscore::start();
    let config = config_with(&[
        ("source = \"sim\"\n", "source = \"ros1\"\n"),
        (
            "master_uri = \"\"",
            &format!("master_uri = \"{}\"", core.uri),
        ),
    ]);
    // The doctor's node must be reachable by the driver: this host, by address.
    let env = [("ROS_IP", "127.0.0.1")];

    let (t, stdout) = doctor(&fx, &config, &env);
    let master = line(&t, "imu ros1").unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(master.level, "PASS", "{stdout}");
    let topic = line(&t, "imu ros1 topic").unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(
        (
            topic.level.as_str(),
            topic.detail.as_str(),
            topic.fix.as_str()
        ),
        (
            "FAIL",
            "no publisher on /mcs_imu",
            "start the suit's driver or set [imu.ros1] topic"
        ),
        "{stdout}"
    );
    assert!(
        line(&t, "imu rate").is_none(),
        "no rate without a topic:\n{stdout}"
    );
    eprintln!("without a driver:\n{stdout}");

    let _one = ONE_DRIVER.lock().unwrap_or_else(|e| e.into_inner());
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/ros1_suit_publisher.py");
    let _driver = core.python(Path::new(script), &["mcs_imu", "0"]);
    // rospy takes a moment to register: ask until the master has it.
    let until = Instant::now() + Duration::from_secs(30);
    let (t, stdout) = loop {
        let (t, stdout) = doctor(&fx, &config, &env);
        let topic = line(&t, "imu ros1 topic").unwrap_or_else(|| panic!("{stdout}"));
        if topic.detail != "no publisher on /mcs_imu" {
            break (t, stdout);
        }
        assert!(
            Instant::now() < until,
            "the driver never registered:\n{stdout}"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    let topic = line(&t, "imu ros1 topic").unwrap();
    assert_eq!(topic.level, "PASS", "{stdout}");
    assert_eq!(
        topic.detail, "/mcs_imu published as sensor_msgs/Imu",
        "{stdout}"
    );
    assert_rates_pass(&t, &stdout);
    eprintln!("with the driver:\n{stdout}");
}

fn python() -> String {
    std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".to_string())
}

#[test]
fn doctor_checks_the_ros2_writers_and_the_rate_of_every_sensor() {
    let have = Command::new(python())
        .args(["-c", "import cyclonedds.domain"])
        .stderr(Stdio::null())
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
    let fx = Fixture::new("doctor-ros2");
    // A DDS domain of this test's own; DDS kept on this host.
    let domain = ((std::process::id() * 13 + 5) % 233).to_string();
    let config = config_with(&[
        ("source = \"sim\"\n", "source = \"ros2\"\n"),
        ("domain_id = 0", &format!("domain_id = {domain}")),
        ("networks = []", "networks = [\"127.0.0.1\"]"),
    ]);

    let (t, stdout) = doctor(&fx, &config, &[]);
    let topic = line(&t, "imu ros2 topic").unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(topic.level, "FAIL", "{stdout}");
    assert!(
        topic.detail.starts_with(&format!(
            "no DDS participant writes rt/mcs_imu on domain {domain} ("
        )),
        "{stdout}"
    );
    assert_eq!(
        topic.fix, "start the suit's driver, check ROS_DOMAIN_ID and [imu.ros2] domain_id/networks",
        "{stdout}"
    );
    assert!(
        line(&t, "imu rate").is_none(),
        "no rate without a writer:\n{stdout}"
    );
    eprintln!("without a driver:\n{stdout}");

    let _one = ONE_DRIVER.lock().unwrap_or_else(|e| e.into_inner());
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/ros2-imu/tests/publish_imu.py"
    );
    let driver =
        fx.spawn(Command::new(python()).args([script, &domain, "--loopback", "--seconds", "60"]));
    let until = Instant::now() + Duration::from_secs(20);
    while !driver.stdout().contains("ready") {
        assert!(
            Instant::now() < until && driver.try_wait().is_none(),
            "publish_imu.py did not start:\n{}",
            driver.output()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let (t, stdout) = doctor(&fx, &config, &[]);
    let topic = line(&t, "imu ros2 topic").unwrap_or_else(|| panic!("{stdout}"));
    assert_eq!(topic.level, "PASS", "{stdout}");
    let (writers, rest) = topic
        .detail
        .split_once(" participant(s) write ")
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(writers.parse::<usize>().is_ok_and(|n| n >= 1), "{stdout}");
    assert_eq!(
        rest,
        format!("rt/mcs_imu on domain {domain} as sensor_msgs::msg::dds_::Imu_"),
        "{stdout}"
    );
    assert_rates_pass(&t, &stdout);
    eprintln!("with the driver:\n{stdout}");
}

//! A real ROS 1 for tests: Debian's roscore on a port of its own, with its
//! logs in a directory of its own, and process groups killed on drop (the
//! ROS 1 tests of tandem-ros1-imu and the end-to-end teacher test).
use std::io::Write;
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Debian's interpreter, where its rospy lives (not a virtualenv's).
pub const SYSTEM_PYTHON: &str = "/usr/bin/python3";

/// Whether ROS 1 is here; panics when it is required and missing.
pub fn ros1_here(test: &str) -> bool {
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

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A process group (the child and all it starts), killed on drop.
pub struct Group {
    child: Child,
}

impl Group {
    pub fn spawn(cmd: &mut Command) -> Group {
        let child = cmd
            .process_group(0)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        Group { child }
    }

    pub fn kill(&mut self) {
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
    pub fn crash(&mut self) {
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
pub struct Roscore {
    group: Option<Group>,
    pub uri: String,
    pub home: PathBuf,
}

impl Roscore {
    pub fn start() -> Roscore {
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

    pub fn ros_env(&self, cmd: &mut Command) {
        cmd.env("ROS_MASTER_URI", &self.uri)
            .env("ROS_HOME", &self.home)
            .env("ROS_LOG_DIR", self.home.join("log"))
            .env("ROS_IP", "127.0.0.1")
            .env_remove("ROS_HOSTNAME");
    }

    /// `python3 script args…` (Debian's, with rospy) against this master.
    pub fn python(&self, script: &Path, args: &[&str]) -> Group {
        let mut cmd = Command::new(SYSTEM_PYTHON);
        cmd.arg(script)
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        self.ros_env(&mut cmd);
        Group::spawn(&mut cmd)
    }

    pub fn stop(&mut self) {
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

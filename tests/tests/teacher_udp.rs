//! The teacher from the lab's network over UDP, end to end: a Python
//! sender (tests/udp_imu_sender.py) streams the suit's datagrams at 200 Hz
//! into `tandem run --sim` with `imu.source = "udp"`. Judged from outside:
//! the samples on `tandem/imu_raw` carry exactly the quaternions sent (bit
//! for bit), malformed datagrams are counted and dropped, the sender
//! killed → the bridge reports the teacher stale and the reference falls
//! back from the IMU; restarted → the teacher is back.
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_e2e::Fixture;

const UP: Duration = Duration::from_secs(30);

/// The sender's quaternion of sensor `s` in sample `seq` (udp_imu_sender.py:
/// standing still for the first 400 samples, then moving).
fn sent(seq: u64, s: usize) -> [f64; 4] {
    let a = if seq < 400 {
        0.0
    } else {
        0.02 * s as f64 * (seq as f64 / 50.0).sin()
    };
    [(a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0]
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Sender(std::process::Child);

impl Sender {
    fn start(port: u16, start_seq: u64) -> Sender {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/udp_imu_sender.py");
        let child = Command::new("python3")
            .args([
                script,
                "127.0.0.1",
                &port.to_string(),
                "--start-seq",
                &start_seq.to_string(),
            ])
            .stdout(Stdio::null())
            .spawn()
            .expect("python3 runs the sender");
        Sender(child)
    }
}

impl Drop for Sender {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn the_teacher_over_udp_reaches_the_chain_exactly_and_its_loss_is_handled() {
    let fx = Fixture::with_deadline("teacher-udp", Duration::from_secs(150));
    let port = free_udp_port();
    let text = include_str!("../../deploy/config/tandem.toml")
        .replacen("source = \"sim\"\n", "source = \"udp\"\n", 1)
        .replacen(
            "address = \"0.0.0.0:9870\"",
            &format!("address = \"127.0.0.1:{port}\""),
            1,
        );
    assert!(text.contains("source = \"udp\"") && text.contains(&format!(":{port}\"")));
    let (run, mut obs, raw) = tandem_e2e::teacher::start_run(&fx, &text, UP);
    let sender = Sender::start(port, 0);

    // Bit-exact: every sample's quaternions are what was sent for its seq.
    let mut checked = 0;
    let until = Instant::now() + UP;
    while checked < 600 {
        assert!(
            Instant::now() < until,
            "only {checked} samples arrived:\n{}",
            run.output()
        );
        while let Some(s) = raw.next() {
            assert_eq!(s.present, 0x3f);
            for k in 0..6 {
                assert_eq!(s.quat[k], sent(s.seq, k), "sample {} sensor {k}", s.seq);
            }
            checked += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Malformed datagrams are counted and dropped.
    let junk = UdpSocket::bind("127.0.0.1:0").unwrap();
    for len in [0usize, 7, 215, 217, 1000] {
        junk.send_to(&vec![0x55; len], ("127.0.0.1", port)).unwrap();
    }
    let b = obs.wait_status(ServiceId::ImuBridge, UP, |s| s.rejected_inputs >= 5);
    assert!(
        b.is_some(),
        "the bridge did not count the junk:\n{}",
        run.output()
    );
    let b = b.unwrap();
    assert_eq!(b.state, ServiceState::Active.code());
    assert!(
        (150.0..250.0).contains(&b.detail.rate_hz),
        "rate {} Hz",
        b.detail.rate_hz
    );
    // The sender dies, then comes back (a hub restart: its sequence
    // starts again).
    let _sender = tandem_e2e::teacher::loss_and_return(
        &fx,
        &mut obs,
        &run,
        UP,
        || drop(sender),
        || Sender::start(port, 0),
    );
    run.stop_cleanly(UP);
    let out = run.output();
    assert!(
        out.contains("imu-bridge: ") && out.contains("refused 5"),
        "{out}"
    );
}

//! The teacher's angles from a suit mounted as the config says, and the
//! standing calibration on demand, end to end: this test streams the suit's
//! UDP datagrams at 200 Hz into `tandem run --sim` with `imu.source =
//! "udp"`, a hub world turned 30° from the walking direction and a thigh
//! sensor strapped askew (`[imu.mounting]`). Judged from outside:
//! - every TeacherAngles published equals the angles computed from the
//!   quaternions sent, with that mounting and the standing calibration of
//!   the pose sent while standing, to 1e-6 rad;
//! - `tandem calibrate` with the teacher standing in a new pose (a strap
//!   slipped) succeeds and prints the offsets; the teacher is invalid while
//!   it collects, and the angles afterwards follow the new pose's offsets;
//! - `tandem calibrate` while the teacher walks is refused (teacher moved),
//!   exits with failure, and the earlier calibration stays in use.
use std::collections::HashMap;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tandem_contract::codes::{CalibrationPhase, ServiceId};
use tandem_contract::sample::TeacherAngles;
use tandem_contract::topic;
use tandem_control::imu::{Calibration, ImuToJoints, Mounting};
use tandem_e2e::Fixture;
use tandem_imu_net::udp::{Datagram, encode};

const UP: Duration = Duration::from_secs(30);
const HEADING_DEG: f64 = 30.0;
/// The right thigh's sensor: its −z axis leans 11° towards its +x.
const RIGHT_THIGH_AXIS: [f64; 3] = [0.2, 0.0, -1.0];
const TOL: f64 = 1e-6;

const STAND_A: u8 = 0;
const STAND_B: u8 = 1;
const WALK: u8 = 2;

/// Rotation by `a` about the unit `axis`, (w, x, y, z).
fn axis_angle(axis: [f64; 3], a: f64) -> [f64; 4] {
    let (s, c) = (a / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

fn mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Each sensor pitched forward by `pitch[s]` about the walking frame's
/// lateral axis, in a hub world turned by the heading.
fn suit(pitch: [f64; 6]) -> [[f64; 4]; 6] {
    let turn = axis_angle([0.0, 0.0, 1.0], HEADING_DEG.to_radians());
    pitch.map(|p| mul(turn, axis_angle([0.0, -1.0, 0.0], p)))
}

fn pose(mode: u8, seq: u64) -> [[f64; 4]; 6] {
    match mode {
        STAND_A => suit([0.05, 0.10, 0.00, -0.05, 0.08, 0.02]),
        // The right thigh's strap slipped.
        STAND_B => suit([0.15, 0.10, 0.00, -0.05, 0.08, 0.02]),
        _ => {
            let t = seq as f64 / 200.0;
            suit([0, 1, 2, 3, 4, 5].map(|s| 0.3 * (std::f64::consts::TAU * t + s as f64).sin()))
        }
    }
}

/// The converter the chain must match: the configured mounting, calibrated
/// on `standing` (the raw angles of a still pose are the offsets).
fn expected(mounting: Mounting, standing: &[[f64; 4]; 6]) -> ImuToJoints {
    let mut raw = ImuToJoints::new(mounting, Calibration::default());
    let (offsets, valid) = raw.step(standing, 0x3f);
    assert_eq!(valid, 0x3f, "the test's standing pose is usable");
    ImuToJoints::new(mounting, Calibration::new(offsets).unwrap())
}

struct Suit {
    mode: Arc<AtomicU8>,
    stop: Arc<AtomicBool>,
    sent: Arc<Mutex<HashMap<u64, [[f64; 4]; 6]>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Suit {
    /// Streams datagrams to `port` every 5 ms from seq 0.
    fn start(port: u16) -> Suit {
        let mode = Arc::new(AtomicU8::new(STAND_A));
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(Mutex::new(HashMap::new()));
        let (m, st, log) = (mode.clone(), stop.clone(), sent.clone());
        let thread = std::thread::spawn(move || {
            let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
            let t0 = Instant::now();
            let mut seq = 0u64;
            while !st.load(Ordering::Relaxed) {
                let quat = pose(m.load(Ordering::Relaxed), seq);
                log.lock().unwrap().insert(seq, quat);
                let d = Datagram {
                    present: 0x3f,
                    seq,
                    hub_time_ns: t0.elapsed().as_nanos() as u64,
                    quat,
                };
                let _ = socket.send_to(&encode(&d), ("127.0.0.1", port));
                seq += 1;
                let next = t0 + Duration::from_micros(5000 * seq);
                if let Some(d) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(d);
                }
            }
        });
        Suit {
            mode,
            stop,
            sent,
            thread: Some(thread),
        }
    }

    fn set(&self, mode: u8) {
        self.mode.store(mode, Ordering::Relaxed);
    }

    fn sent(&self, seq: u64) -> Option<[[f64; 4]; 6]> {
        self.sent.lock().unwrap().get(&seq).copied()
    }
}

impl Drop for Suit {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Reads TeacherAngles for `span`: every valid one must equal `conv`'s
/// angles of the quaternions sent for its seq. Returns (valid checked,
/// invalid seen).
fn check_angles(
    sub: &tandem_ipc::Sub<TeacherAngles>,
    suit: &Suit,
    conv: &ImuToJoints,
    span: Duration,
) -> (usize, usize) {
    let (mut checked, mut invalid) = (0, 0);
    let until = Instant::now() + span;
    while Instant::now() < until {
        while let Some(t) = sub.next() {
            if t.valid != 0x3f {
                invalid += 1;
                continue;
            }
            let q = suit.sent(t.seq).expect("a seq this test sent");
            let (want, valid) = conv.clone().step(&q, 0x3f);
            assert_eq!(valid, 0x3f);
            for (j, (got, want)) in t.theta_rad.iter().zip(&want).enumerate() {
                assert!(
                    (got - want).abs() < TOL,
                    "sample {} joint {j}: {got} rad published, {want} rad from the quaternions sent",
                    t.seq
                );
            }
            checked += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    (checked, invalid)
}

fn drain(sub: &tandem_ipc::Sub<TeacherAngles>) {
    while sub.next().is_some() {}
}

#[test]
fn the_configured_mounting_and_the_calibration_on_demand_shape_the_teachers_angles() {
    let fx = Fixture::with_deadline("teacher-calib", Duration::from_secs(150));
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let text = include_str!("../../deploy/config/tandem.toml")
        .replacen("source = \"sim\"\n", "source = \"udp\"\n", 1)
        .replacen(
            "address = \"0.0.0.0:9870\"",
            &format!("address = \"127.0.0.1:{port}\""),
            1,
        )
        .replacen(
            "heading_deg = 0.0",
            &format!("heading_deg = {HEADING_DEG:.1}"),
            1,
        )
        .replacen(
            "right_thigh = [0.0, 0.0, -1.0]",
            "right_thigh = [0.2, 0.0, -1.0]",
            1,
        );
    assert!(text.contains("heading_deg = 30.0") && text.contains("right_thigh = [0.2"));
    let mut axes = Mounting::DEFAULT.mounts.map(|m| m.axis_in_sensor);
    axes[0] = RIGHT_THIGH_AXIS;
    let mounting = Mounting::new(axes, HEADING_DEG.to_radians()).unwrap();

    let (run, mut obs, _raw) = tandem_e2e::teacher::start_run(&fx, &text, UP);
    let angles = fx
        .ipc("teacher-angles")
        .subscriber::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .expect("a subscriber on the teacher's angles");
    let suit = Suit::start(port);
    let calibrated = |obs: &mut tandem_e2e::Observer, accepted: u32| {
        obs.wait_status(ServiceId::ImuIngest, UP, |s| {
            s.detail.calibrations_accepted >= accepted
                && s.detail.calibration_phase == CalibrationPhase::Done.code()
        })
    };
    assert!(
        calibrated(&mut obs, 1).is_some(),
        "imu-ingest never calibrated on the standing suit:\n{}",
        run.output()
    );

    // Walking, with the first calibration.
    suit.set(WALK);
    drain(&angles);
    let after_a = expected(mounting, &pose(STAND_A, 0));
    let (n, _) = check_angles(&angles, &suit, &after_a, Duration::from_secs(2));
    assert!(
        n >= 200,
        "only {n} teacher samples checked:\n{}",
        run.output()
    );
    // The mounting matters: without it the same quaternions read otherwise.
    let plain = expected(Mounting::DEFAULT, &pose(STAND_A, 0));
    let q = pose(WALK, 50);
    let (a, _) = after_a.clone().step(&q, 0x3f);
    let (b, _) = plain.clone().step(&q, 0x3f);
    assert!((a[0] - b[0]).abs() > 0.01, "{a:?} vs {b:?}");

    // A strap slipped: the teacher stands still in the new pose, calibrate.
    suit.set(STAND_B);
    std::thread::sleep(Duration::from_millis(300));
    drain(&angles);
    // Read the angles while the command runs (the subscriber keeps only a few).
    let calibrate = fx.start("tandem", &["calibrate"]);
    let mut invalid_during = 0;
    let status = loop {
        while let Some(t) = angles.next() {
            invalid_during += (t.valid == 0) as usize;
        }
        if let Some(st) = calibrate.try_wait() {
            break st;
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let stdout = calibrate.stdout();
    assert!(
        status.success(),
        "calibrate failed: {}\n{}",
        calibrate.stderr(),
        run.output()
    );
    assert!(
        stdout.contains("calibrated from 200 standing samples") && stdout.contains("RH +"),
        "{stdout}"
    );
    assert!(
        invalid_during >= 150,
        "the teacher must be invalid while the calibration collects: {invalid_during} invalid samples"
    );
    let after_b = expected(mounting, &pose(STAND_B, 0));
    suit.set(WALK);
    drain(&angles);
    let (n, invalid) = check_angles(&angles, &suit, &after_b, Duration::from_secs(1));
    assert!(n >= 100 && invalid == 0, "{n} checked, {invalid} invalid");

    // Calibrate while walking: refused, the calibration B stays.
    let out = fx.run("tandem", &["calibrate"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a walking teacher was calibrated");
    assert!(
        stderr.contains("refused")
            && stderr.contains("teacher moved")
            && stderr.contains("stays in use"),
        "{stderr}"
    );
    drain(&angles);
    let (n, invalid) = check_angles(&angles, &suit, &after_b, Duration::from_secs(1));
    assert!(n >= 100 && invalid == 0, "{n} checked, {invalid} invalid");
    let s = obs.status(ServiceId::ImuIngest).unwrap();
    assert_eq!(
        (
            s.detail.calibrations_accepted,
            s.detail.calibrations_refused
        ),
        (2, 1)
    );
    drop(suit);
    run.stop_cleanly(UP);
}

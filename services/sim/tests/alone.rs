//! `tandem-sim` alone on a private prefix: it streams the teacher's suit
//! on `imu_raw`, waits for a host, stops cleanly, and refuses bad options.
use std::process::Command;
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::{ImuSample, Status};
use tandem_contract::topic;
use tandem_e2e::Fixture;

fn sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem-sim"))
}

#[test]
fn the_suit_streams_on_the_200_hz_slots_and_the_sim_waits_for_a_host() {
    let fx = Fixture::new("sim_alone");
    let ipc = fx.ipc("sim-test");
    let imu = ipc.subscriber::<ImuSample>(&topic::IMU_RAW).unwrap();
    let status = ipc.subscriber::<Status>(&topic::STATUS).unwrap();
    let child = fx.spawn(sim().args(["--speed", "1.5", "--teacher", "asymmetric", "--seed", "3"]));
    let mut got = Vec::new();
    let mut last_status = None;
    let end = Instant::now() + Duration::from_secs(1);
    while Instant::now() < end || got.len() < 2 || last_status.is_none() {
        imu.wait(Duration::from_millis(20));
        while let Some(s) = imu.next() {
            got.push(s);
        }
        while let Some(s) = status.next() {
            if s.service == ServiceId::Sim.code() {
                last_status = Some(s);
            }
        }
        assert!(
            Instant::now() < end + Duration::from_secs(10),
            "the sim publishes"
        );
    }
    // Samples are taken on ticks of the 1 kHz schedule (the stamp is the
    // scheduled tick time), in slot order.
    for w in got.windows(2) {
        assert!(w[1].seq > w[0].seq);
        assert!(w[1].stamp_ns > w[0].stamp_ns);
        assert_eq!((w[1].stamp_ns - got[0].stamp_ns) % 1_000_000, 0);
    }
    for s in &got {
        for (i, q) in s.quat.iter().enumerate() {
            if s.present & (1 << i) != 0 {
                let n: f64 = q.iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-6, "unit quaternion: {q:?}");
            }
        }
    }
    let st = last_status.unwrap();
    assert_eq!(
        st.state,
        ServiceState::Starting.code(),
        "no host asked for telemetry: {st:?}"
    );
    assert_eq!(
        (st.detail.duty_joints, st.faults, st.rejected_inputs),
        (0, 0, 0)
    );
    assert!(st.ticks > 0);

    child.signal(libc::SIGTERM);
    let code = child.wait().code();
    let err = child.stderr();
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("sim: stopped after"), "{err}");
}

#[test]
fn bad_options_are_refused_with_the_fix() {
    let fx = Fixture::new("sim_badargs");
    for (args, says) in [
        (
            &["--teacher", "sideways"][..],
            "normal, asymmetric or obstacles",
        ),
        (&["--speed", "fast"][..], "--speed"),
        (&["--speed", "-1"][..], "speed"),
        (&["--seed", "x"][..], "--seed"),
        (&["--duration", "3"][..], "usage"),
    ] {
        let out = fx.output(sim().args(args));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_ne!(out.status.code(), Some(0), "{args:?}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

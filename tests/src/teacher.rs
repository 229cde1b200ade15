//! The teacher's suit from the network, as the end-to-end tests of every
//! transport judge it (tests/tests/teacher_udp.rs, teacher_ros.rs).
use std::time::Duration;

use tandem_contract::codes::{ReferenceSource, ServiceId, fault};
use tandem_contract::sample::ImuSample;
use tandem_contract::topic;
use tandem_ipc::Sub;

use crate::{Fixture, Observer, Proc};

/// `tandem run --sim` with the config text `config` (a network
/// `imu.source`), once the bridge reports; an observer and a subscriber on
/// the suit topic the bridge publishes.
pub fn start_run(fx: &Fixture, config: &str, within: Duration) -> (Proc, Observer, Sub<ImuSample>) {
    let path = fx.dir().join("teacher.toml");
    std::fs::write(&path, config).expect("the config file in the fixture's directory");
    let run = fx.start(
        "tandem",
        &["run", "--sim", "--config", path.to_str().unwrap()],
    );
    let mut obs = fx.observer();
    assert!(
        obs.wait_status(ServiceId::ImuBridge, within, |_| true)
            .is_some(),
        "the bridge never reported:\n{}",
        run.output()
    );
    let raw = fx
        .ipc("teacher-watch")
        .subscriber::<ImuSample>(&topic::IMU_RAW)
        .expect("a subscriber on the suit topic");
    (run, obs, raw)
}

/// With the suit streaming: the operator takes the teacher (`tandem set
/// mode imu`) and the reference comes from the IMU; `lose()` silences the
/// suit → the bridge reports the teacher stale and the reference leaves
/// the IMU; `restore()` brings it back → the reference follows the IMU
/// again. Returns what `restore` returned (the new driver, kept running).
pub fn loss_and_return<R>(
    fx: &Fixture,
    obs: &mut Observer,
    run: &Proc,
    within: Duration,
    lose: impl FnOnce(),
    restore: impl FnOnce() -> R,
) -> R {
    let set = fx.run("tandem", &["set", "mode", "imu"]);
    assert!(
        set.status.success(),
        "{}",
        String::from_utf8_lossy(&set.stderr)
    );
    let imu = ReferenceSource::Imu.code();
    let from_imu = |obs: &mut Observer, yes: bool| {
        obs.wait_status(ServiceId::Trajectory, within, |s| {
            (s.detail.source_active == imu) == yes
        })
        .is_some()
    };
    assert!(
        from_imu(obs, true),
        "the reference never came from the IMU:\n{}",
        run.output()
    );
    lose();
    assert!(
        obs.wait_status(ServiceId::ImuBridge, within, |s| s.faults
            & fault::TEACHER_STALE
            != 0)
            .is_some(),
        "the bridge never reported the teacher stale:\n{}",
        run.output()
    );
    assert!(
        from_imu(obs, false),
        "the reference stayed on a silent teacher:\n{}",
        run.output()
    );
    let kept = restore();
    assert!(
        from_imu(obs, true),
        "the teacher never came back:\n{}",
        run.output()
    );
    kept
}

//! Every service of the pipeline killed (SIGKILL) and hung (SIGSTOP), one
//! after the other, under one `tandem run --sim`, judged from outside: each
//! time can-io reaches the safe state, the simulated device gets no duty
//! until the operator resumes, the service is restarted, and `tandem
//! resume` brings the motors back. The time from the fault to can-io's
//! safe status is printed per service (status is 10 Hz, so it is an upper
//! bound; `bench/src/bin/fault_timing.rs` times the frames on the bus).
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::Status;
use tandem_e2e::{Fixture, Observer, Proc};

const UP: Duration = Duration::from_secs(20);
/// How long "no motion without resume" is watched after each fault.
const HOLD: Duration = Duration::from_millis(1_000);

fn active(s: &Status) -> bool {
    s.state == ServiceState::Active.code()
}

fn safe_for(s: &Status, bits: u32) -> bool {
    s.state == ServiceState::Safe.code() && s.faults & bits != 0
}

/// `tandem resume` until can-io is active and the device driven again
/// (a resume is refused while a transient fault, e.g. the command
/// watchdog during the restart, is still active).
fn resume(fx: &Fixture, obs: &mut Observer, run: &Proc, what: &str) {
    let until = Instant::now() + UP;
    loop {
        let _ = fx.run("tandem", &["resume"]);
        if obs
            .wait_status(ServiceId::CanIo, Duration::from_secs(1), active)
            .is_some()
            && obs
                .wait_status(ServiceId::Sim, Duration::from_secs(2), |s| {
                    s.detail.duty_joints != 0
                })
                .is_some()
        {
            return;
        }
        assert!(
            Instant::now() < until,
            "{what}: resume never brought the motors back:\n{}",
            run.output()
        );
    }
}

#[test]
fn every_service_killed_or_hung_holds_the_motors_until_resume() {
    let fx = Fixture::with_deadline("every-service", Duration::from_secs(300));
    let path = fx.dir().join("many-restarts.toml");
    let text = include_str!("../../deploy/config/tandem.toml").replacen(
        "max_restarts = 3",
        "max_restarts = 20",
        1,
    );
    assert!(text.contains("max_restarts = 20"));
    std::fs::write(&path, text).unwrap();
    let run = fx.start(
        "tandem",
        &["run", "--sim", "--config", path.to_str().unwrap()],
    );
    let mut obs = fx.observer();
    assert!(
        obs.wait_status(ServiceId::CanIo, UP, active).is_some(),
        "can-io never became active:\n{}",
        run.output()
    );
    let mut report = Vec::new();
    for (name, sig, bits) in [
        ("tandem-imu-ingest", libc::SIGKILL, fault::SERVICE_DIED),
        ("tandem-trajectory", libc::SIGKILL, fault::SERVICE_DIED),
        ("tandem-impedance", libc::SIGKILL, fault::SERVICE_DIED),
        ("tandem-wecc", libc::SIGKILL, fault::SERVICE_DIED),
        ("tandem-imu-ingest", libc::SIGSTOP, fault::SERVICE_HUNG),
        ("tandem-trajectory", libc::SIGSTOP, fault::SERVICE_HUNG),
        ("tandem-impedance", libc::SIGSTOP, fault::SERVICE_HUNG),
        // can-io itself: its restart starts latched (not armed).
        ("tandem-can-io", libc::SIGKILL, fault::NOT_ARMED),
    ] {
        let what = format!(
            "{name} {}",
            if sig == libc::SIGKILL {
                "killed"
            } else {
                "stopped"
            }
        );
        let pid = fx.pid_of(name).unwrap_or_else(|| panic!("{name} runs"));
        let t0 = Instant::now();
        // SAFETY: signalling a child of this test's run.
        unsafe { libc::kill(pid, sig) };
        let safe = obs.wait_status(ServiceId::CanIo, UP, |s| safe_for(s, bits));
        assert!(
            safe.is_some(),
            "{what}: can-io never safe with {bits:#x}:\n{}",
            run.output()
        );
        let to_safe = t0.elapsed();
        fx.wait_new_pid(name, pid, UP);
        obs.assert_held(&run, HOLD, &what);
        resume(&fx, &mut obs, &run, &what);
        report.push(format!(
            "{what}: can-io safe after {} ms",
            to_safe.as_millis()
        ));
    }
    eprintln!("{}", report.join("\n"));
    run.stop_cleanly(UP);
}

//! Hung services under `tandem run --sim`, judged from outside: a service
//! stopped with SIGSTOP publishes no status, the supervisor reports it hung
//! within `[supervisor] hang_timeout_ms` (300 ms) and a margin, can-io is
//! safe and the simulated device's motors get no duty again until the
//! operator resumes. The detection times are printed; the bound asserted
//! is loose, as these machines are not realtime.
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::Status;
use tandem_e2e::{Fixture, Observer, Proc, monotonic_ns};

const UP: Duration = Duration::from_secs(20);
/// The default `[supervisor] hang_timeout_ms` (deploy/config/tandem.toml).
const HANG_TIMEOUT: Duration = Duration::from_millis(300);
/// Beyond the timeout: the supervisor's 50 ms wake, a loaded machine.
const MARGIN: Duration = Duration::from_millis(1_500);
/// How long "never again without resume" is watched.
const HOLD: Duration = Duration::from_secs(2);

/// One pipeline at a time (seven SCHED_FIFO processes on two cores).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn active(s: &Status) -> bool {
    s.state == ServiceState::Active.code()
}

/// `tandem run --sim`, once can-io is active and the device is driven.
fn start(tag: &str) -> (Fixture, Proc, Observer) {
    let fx = Fixture::new(tag);
    let run = fx.start("tandem", &["run", "--sim"]);
    let mut obs = fx.observer();
    assert!(
        obs.wait_status(ServiceId::CanIo, UP, active).is_some(),
        "can-io never became active:\n{}",
        run.output()
    );
    assert!(
        obs.wait_status(ServiceId::Sim, UP, |s| s.detail.duty_joints != 0)
            .is_some(),
        "the simulated device was never driven:\n{}",
        run.output()
    );
    (fx, run, obs)
}

/// Waits for `needle` in the run's stdout; the time it took from `since`.
fn wait_line(run: &Proc, needle: &str, since: Instant) -> Duration {
    let until = Instant::now() + UP;
    while !run.stdout().contains(needle) {
        assert!(
            Instant::now() < until,
            "never printed {needle:?}:\n{}",
            run.output()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    since.elapsed()
}

/// The detection bound: its last status may precede the stop by up to one
/// status period (100 ms).
fn assert_detected_in_time(what: &str, detected: Duration, run: &Proc) {
    eprintln!(
        "{what}: reported hung {} ms after SIGSTOP (hang_timeout_ms 300)",
        detected.as_millis()
    );
    assert!(
        detected + Duration::from_millis(100) >= HANG_TIMEOUT && detected <= HANG_TIMEOUT + MARGIN,
        "{what} reported hung {} ms after SIGSTOP:\n{}",
        detected.as_millis(),
        run.output()
    );
}

fn resume_and_stop(fx: &Fixture, run: Proc, obs: &mut Observer) {
    let r = fx.run("tandem", &["resume"]);
    assert!(
        r.status.success(),
        "{}{}",
        String::from_utf8_lossy(&r.stdout),
        String::from_utf8_lossy(&r.stderr)
    );
    assert!(
        obs.wait_status(ServiceId::CanIo, UP, active).is_some(),
        "can-io not active after resume:\n{}",
        run.output()
    );
    assert!(
        obs.wait_status(ServiceId::Sim, UP, |s| s.detail.duty_joints != 0)
            .is_some(),
        "the device not driven after resume:\n{}",
        run.output()
    );
    run.stop_cleanly(UP);
}

#[test]
fn a_stopped_wecc_is_reported_hung_and_the_motors_stay_held_until_resume() {
    let _serial = serial();
    let (fx, run, mut obs) = start("hung_wecc");
    let pid = fx.pid_of("tandem-wecc").expect("wecc runs");
    let stopped = Instant::now();
    // SAFETY: stopping a process this test started (through the run).
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let line = format!("wecc (pid {pid}) hung: no status for ");
    let detected = wait_line(&run, &line, stopped);
    assert_detected_in_time("wecc", detected, &run);
    let out = run.stdout();
    let hung = out.lines().find(|l| l.contains(&line)).unwrap();
    assert!(
        hung.contains("sent safe-stop") && hung.contains("SIGKILL"),
        "{hung}"
    );
    assert!(!out.contains(&format!("wecc (pid {pid}) died")), "{out}");
    // can-io safe, latched as hung by the supervisor's safe-stop; the device undriven.
    let safe = obs.wait_status(ServiceId::CanIo, UP, |s| {
        s.state == ServiceState::Safe.code() && s.faults & fault::SERVICE_HUNG != 0
    });
    assert!(safe.is_some(), "can-io not safe:\n{}", run.output());
    assert!(
        obs.wait_status(ServiceId::Sim, UP, |s| s.detail.duty_joints == 0)
            .is_some(),
        "the device still driven:\n{}",
        run.output()
    );
    // Restarted, and the chain runs again, but nothing moves until resume.
    fx.wait_new_pid("tandem-wecc", pid, UP);
    assert!(
        obs.wait_status(ServiceId::Wecc, UP, active).is_some(),
        "the restarted wecc never became active:\n{}",
        run.output()
    );
    obs.assert_held(&run, HOLD, "held");
    resume_and_stop(&fx, run, &mut obs);
}

#[test]
fn a_stopped_can_io_is_killed_restarted_and_holds_the_motors_until_resume() {
    let _serial = serial();
    let (fx, run, mut obs) = start("hung_canio");
    let pid = fx.pid_of("tandem-can-io").expect("can-io runs");
    let stopped = Instant::now();
    // SAFETY: as above.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    let line = format!("can-io (pid {pid}) hung: no status for ");
    let detected = wait_line(&run, &line, stopped);
    assert_detected_in_time("can-io", detected, &run);
    let out = run.stdout();
    let hung = out.lines().find(|l| l.contains(&line)).unwrap();
    assert!(
        hung.contains("can-io itself is hung: no frame reaches the Exo-H3")
            && hung.contains("SIGKILL"),
        "{hung}"
    );
    let new = fx.wait_new_pid("tandem-can-io", pid, UP);
    let restarted = Instant::now();
    let restarted_ns = monotonic_ns();
    // The restarted can-io starts latched (not armed) by itself, and the
    // supervisor's safe-stop latches it again once it is up: it is never
    // active before the operator resumes.
    let until = Instant::now() + UP;
    let mut active_before_latch = 0;
    loop {
        if let Some(s) = obs.wait_status(ServiceId::CanIo, Duration::from_millis(5), |_| true)
            && s.header.cycle_start_ns >= restarted_ns
        {
            if s.state == ServiceState::Safe.code()
                && s.faults & fault::NOT_ARMED != 0
                && s.faults & fault::SERVICE_DIED != 0
            {
                break;
            }
            active_before_latch += usize::from(active(&s));
        }
        assert!(
            Instant::now() < until,
            "the restarted can-io (pid {new}) never reported safe and latched:\n{}",
            run.output()
        );
    }
    assert!(
        run.stdout()
            .contains("sent safe-stop to the restarted can-io"),
        "{}",
        run.output()
    );
    eprintln!(
        "can-io restarted (pid {new}): latched safe {} ms after it was seen running; {} active status(es) before the latch",
        restarted.elapsed().as_millis(),
        active_before_latch
    );
    assert_eq!(
        active_before_latch, 0,
        "the restarted can-io was active before any resume"
    );
    assert_eq!(
        active_before_latch, 0,
        "the restarted can-io was active before any resume"
    );
    obs.assert_held(&run, HOLD, "held");
    resume_and_stop(&fx, run, &mut obs);
}

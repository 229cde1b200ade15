//! Operator commands end to end: `tandem run --sim`, then the `tandem` CLI
//! as an operator runs it, judged by its exit status and its output and by
//! the services' own statuses (docs/services.md, "Operator commands"):
//! each command waits for its own acknowledgement, a refusal is one line
//! naming the reason and the fix with a non-zero exit, and neither a
//! hostile sequence number nor a hostile hoarding every publisher slot of
//! `tandem/operator_command` keeps an e-stop from reaching the safe state.
use std::io::{Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::process::Output;
use std::time::Duration;

use tandem_contract::codes::{CommandKind, CommandResult, ServiceId, ServiceState, fault};
use tandem_contract::sample::{OperatorCommand, Status, sender_id};
use tandem_contract::topic;
use tandem_e2e::{Fixture, Observer, Proc};

const UP: Duration = Duration::from_secs(20);

/// One pipeline at a time (seven processes on two cores each).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn is_state(s: &Status, state: ServiceState) -> bool {
    s.state == state.code()
}

/// `tandem run --sim` (without a virtual teacher) until can-io is active.
fn start(tag: &str) -> (Fixture, Proc, Observer) {
    let fx = Fixture::new(tag);
    let run = fx.spawn(
        fx.bin("tandem")
            .args(["run", "--sim"])
            .env_remove("TANDEM_VIRTUAL_TEACHER"),
    );
    let mut obs = fx.observer();
    let active = obs.wait_status(ServiceId::CanIo, UP, |s| is_state(s, ServiceState::Active));
    assert!(
        active.is_some(),
        "can-io never became active:\n{}",
        run.output()
    );
    (fx, run, obs)
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The CLI's refusal: a failure exit and one line on stderr; that line.
fn refused(o: &Output, what: &str) -> String {
    let err = text(&o.stderr);
    assert!(
        !o.status.success(),
        "{what} succeeded: {}{err}",
        text(&o.stdout)
    );
    assert_eq!(err.lines().count(), 1, "{what}: one line:\n{err}");
    err
}

/// can-io's ack of an e-stop sent by someone other than `not_from`.
fn estop_ack_from_another(s: &Status, not_from: u64) -> bool {
    s.acks.iter().any(|a| {
        a.kind == CommandKind::EStop.code()
            && a.result == CommandResult::Done.code()
            && a.sender != 0
            && a.sender != not_from
    })
}

#[test]
fn resume_while_a_fault_cannot_clear_exits_non_zero_naming_the_fault() {
    let _serial = serial();
    let (fx, run, mut obs) = start("op-resume");
    // The simulated device stops talking: can-io's telemetry watchdog
    // trips, and stays tripped while the simulator is stopped.
    let sim = fx.pid_of("tandem-sim").expect("tandem-sim runs");
    // SAFETY: stopping a process this test started (the fixture sends
    // SIGCONT before it tears down).
    unsafe { libc::kill(sim, libc::SIGSTOP) };
    let safe = obs.wait_status(ServiceId::CanIo, UP, |s| {
        is_state(s, ServiceState::Safe) && s.faults & fault::TELEMETRY_TIMEOUT != 0
    });
    assert!(safe.is_some(), "can-io not safe:\n{}", run.output());
    let o = fx.run("tandem", &["resume"]);
    // SAFETY: as above.
    unsafe { libc::kill(sim, libc::SIGCONT) };
    let err = refused(&o, "resume with telemetry gone");
    assert!(
        err.contains("resume: can-io") && err.contains("telemetry_timeout"),
        "{err}"
    );
    assert!(
        err.contains("restore telemetry") && err.contains("then resume"),
        "the fix: {err}"
    );
}

#[test]
fn a_controller_name_over_sixteen_bytes_is_refused_naming_the_limit() {
    let _serial = serial();
    let (fx, _run, mut obs) = start("op-ctl");
    let before = obs.status(ServiceId::Wecc).expect("wecc runs");
    let name = "seventeen-bytes-x";
    assert_eq!(name.len(), 17);
    let o = fx.run("tandem", &["set", "controller", name]);
    let err = refused(&o, "a 17-byte controller name");
    assert!(err.contains("wecc refused"), "{err}");
    assert!(
        err.contains(name) && err.contains("at most 16 bytes"),
        "{err}"
    );
    // wecc still renders the controller it had.
    let after = obs
        .wait_status(ServiceId::Wecc, UP, |s| {
            s.header.cycle_start_ns > before.header.cycle_start_ns
        })
        .unwrap();
    assert_eq!(after.detail.controller, before.detail.controller);
    // A name that fits is done.
    let ok = fx.run("tandem", &["set", "controller", "impedance"]);
    assert!(ok.status.success(), "{}", text(&ok.stderr));
    assert_eq!(
        text(&ok.stdout).trim(),
        "wecc: controller impedance requested"
    );
}

#[test]
fn playback_without_a_virtual_teacher_is_refused_naming_its_setting() {
    let _serial = serial();
    let (fx, _run, mut obs) = start("op-playback");
    let o = fx.run("tandem", &["set", "mode", "playback"]);
    let err = refused(&o, "playback without a virtual teacher");
    assert!(err.contains("trajectory refused"), "{err}");
    assert!(
        err.contains("virtual teacher") && err.contains("TANDEM_VIRTUAL_TEACHER="),
        "{err}"
    );
    let s = obs.status(ServiceId::Trajectory).expect("trajectory runs");
    assert_eq!(
        s.detail.source_requested,
        tandem_contract::codes::ReferenceSource::Transparent.code(),
        "the refused mode was not requested"
    );
}

#[test]
fn a_hostile_max_sequence_does_not_stop_a_later_estop_or_resume() {
    let _serial = serial();
    let (fx, run, mut obs) = start("op-hostile-seq");
    let hostile = fx.ipc("hostile");
    let publ = hostile
        .publisher::<OperatorCommand>(&topic::OPERATOR_COMMAND)
        .unwrap();
    // Its own sender id, the highest sequence there is.
    let me = sender_id();
    let c = OperatorCommand {
        sender: me,
        ..OperatorCommand::empty(
            CommandKind::Resume.code(),
            u64::MAX,
            tandem_e2e::monotonic_ns(),
        )
    };
    publ.publish(c).unwrap();
    let seen = obs.wait_status(ServiceId::CanIo, UP, |s| {
        s.last_command_seq == u64::MAX && s.acks.iter().any(|a| a.sender == me)
    });
    assert!(
        seen.is_some(),
        "can-io never answered the hostile command:\n{}",
        run.output()
    );
    let o = fx.run("tandem", &["estop"]);
    assert!(o.status.success(), "{}{}", text(&o.stdout), text(&o.stderr));
    assert!(
        text(&o.stdout).starts_with("can-io: safe (estop) "),
        "{}",
        text(&o.stdout)
    );
    let safe = obs.wait_status(ServiceId::CanIo, UP, |s| {
        is_state(s, ServiceState::Safe)
            && s.last_safe_reason == fault::ESTOP
            && estop_ack_from_another(s, me)
    });
    assert!(safe.is_some(), "can-io not safe by the CLI's e-stop");
    let r = fx.run("tandem", &["resume"]);
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert_eq!(text(&r.stdout).trim(), "can-io: resumed (state active)");
}

#[test]
fn with_every_publisher_slot_taken_estop_reaches_safe_through_the_relay() {
    let _serial = serial();
    let (fx, run, mut obs) = start("op-slots");
    let hostile = fx.ipc("hostile");
    let mut held = Vec::new();
    while let Ok(p) = hostile.publisher::<OperatorCommand>(&topic::OPERATOR_COMMAND) {
        held.push(p);
        assert!(held.len() <= topic::OPERATOR_COMMAND.max_publishers);
    }
    // The supervisor's own port and its relay's hold the rest.
    assert!(
        !held.is_empty() && held.len() < topic::OPERATOR_COMMAND.max_publishers,
        "{} slots taken",
        held.len()
    );
    let o = fx.run("tandem", &["estop"]);
    assert!(o.status.success(), "{}{}", text(&o.stdout), text(&o.stderr));
    assert!(
        text(&o.stdout).starts_with("can-io: safe (estop) "),
        "{}",
        text(&o.stdout)
    );
    let safe = obs.wait_status(ServiceId::CanIo, UP, |s| {
        is_state(s, ServiceState::Safe)
            && s.last_safe_reason == fault::ESTOP
            && estop_ack_from_another(s, sender_id())
    });
    assert!(safe.is_some(), "can-io not safe:\n{}", run.output());

    // The relay: only the run's user may connect, and a malformed request
    // is answered with one line saying what is wrong.
    let sock = fx.root().join(format!("tandem-{}relay.sock", fx.prefix()));
    let mode = std::fs::metadata(&sock).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600, "{}", sock.display());
    let mut s = UnixStream::connect(&sock).unwrap();
    s.write_all(b"cmd kind=estop seq=1\n").unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).unwrap();
    assert!(
        answer.starts_with("error: ") && answer.contains("sender="),
        "{answer}"
    );
    assert_eq!(answer.lines().count(), 1, "{answer}");

    // The run stops cleanly and takes its socket with it.
    drop(held);
    run.stop_cleanly(UP);
    assert!(!sock.exists(), "the relay's socket is removed at exit");
}

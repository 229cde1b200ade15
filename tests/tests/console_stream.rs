//! The console's streams against `tandem run --sim`, judged from outside:
//! - a Foxglove client (tests/foxglove_client.py, the protocol
//!   `foxglove.sdk.v1` from the standard library) sees every topic
//!   advertised, decodes a channel's messages against its advertised JSON
//!   Schema, and sets a joint's impedance as a parameter: `tandem status`
//!   shows it; an invalid value comes back as an error status with the
//!   CLI's refusal;
//! - the page's e-stop and resume (POST /api/command) put can-io in the
//!   safe state and back, and the console logs the client's address;
//! - a page stream and a Foxglove viewer that never read for 60 s leave the
//!   chain running and its deadline misses as in the 30 s before them,
//!   while the console's drop counter rises.
use std::io::Write;
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_e2e::Fixture;
use tandem_e2e::console::{Ports, free_port, http, wait_mode, write_config};

const UP: Duration = Duration::from_secs(40);

fn client(args: &[&str]) -> (bool, Value, String) {
    let script = tandem_e2e::workspace().join("tests/foxglove_client.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(args)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let v = stdout
        .lines()
        .last()
        .and_then(|l| serde_json::from_str(l).ok())
        .unwrap_or(Value::Null);
    let all = format!("{stdout}{}", String::from_utf8_lossy(&out.stderr));
    (out.status.success(), v, all)
}

fn tandem_status(fx: &Fixture) -> String {
    let out = fx.output(fx.bin("tandem").arg("status"));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn foxglove_decodes_every_channel_by_its_schema_and_the_page_stops_and_resumes() {
    let fx = Fixture::new("con-fox");
    let ports = Ports {
        page: free_port(),
        foxglove: free_port(),
    };
    let config = write_config(fx.dir(), ports, &[]);
    fx.set_env("TANDEM_CONSOLE", "on");
    let run = fx.start("tandem", &["--config", &config, "run", "--sim"]);
    wait_mode(ports.page, "imu", UP).unwrap_or_else(|last| {
        panic!(
            "the console never showed the run in imu mode ({last}):\n{}",
            run.output()
        )
    });
    let fox = format!("127.0.0.1:{}", ports.foxglove);

    let (ok, v, all) = client(&[&fox, "state", "impedance/RH/k_low", "123"]);
    assert!(ok, "the Foxglove client failed:\n{all}\n{}", run.output());
    let channels: Vec<&str> = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for c in [
        "state",
        "teacher",
        "reference",
        "torque",
        "command",
        "status",
        "imu_raw",
    ] {
        assert!(
            channels.contains(&c),
            "channel {c} not advertised: {channels:?}"
        );
    }
    assert!(v["decoded"].as_u64().unwrap() >= 50, "{v}");
    assert_eq!(v["schema_errors"].as_array().unwrap().len(), 0, "{v}");
    assert_eq!(v["parameters_before"]["mode"], "imu", "{v}");
    assert_eq!(v["parameters_after"]["impedance/RH/k_low"], 123.0, "{v}");
    assert_eq!(v["statuses"][0]["level"], 0, "{v}");
    let status = tandem_status(&fx);
    assert!(
        status.contains("RH 123/50 Nm/rad"),
        "tandem status does not show RH's new k_low:\n{status}"
    );

    let (ok, v, all) = client(&[&fox, "teacher", "impedance/RH/k_low", "-5"]);
    assert!(ok, "{all}");
    let refusal = v["statuses"][0]["message"].as_str().unwrap_or("");
    assert_eq!(v["statuses"][0]["level"], 2, "an error status: {v}");
    assert!(
        refusal.contains("k_low") && refusal.contains("0..=2000"),
        "{refusal}"
    );
    assert_eq!(
        v["parameters_after"]["impedance/RH/k_low"], 123.0,
        "unchanged: {v}"
    );

    // The page's e-stop: answered once can-io reports safe; logged with the address.
    let (code, body) = http(
        ports.page,
        "POST",
        "/api/command",
        r#"{"kind":"estop"}"#,
        "",
    )
    .expect("the console answers");
    assert_eq!(code, 200, "{body}");
    assert!(body.contains("can-io: safe (estop)"), "{body}");
    let mut obs = fx.observer();
    assert!(
        obs.wait_status(ServiceId::CanIo, Duration::from_secs(2), |s| s.state
            == ServiceState::Safe.code())
            .is_some(),
        "can-io is not safe after the page's e-stop"
    );
    let (code, body) = http(
        ports.page,
        "POST",
        "/api/command",
        r#"{"kind":"resume"}"#,
        "",
    )
    .expect("the console answers");
    assert_eq!(code, 200, "{body}");
    assert!(
        obs.wait_status(ServiceId::CanIo, Duration::from_secs(3), |s| s.state
            != ServiceState::Safe.code())
            .is_some(),
        "can-io stayed safe after the page's resume: {body}"
    );
    run.stop_cleanly(Duration::from_secs(10));
    let out = run.output();
    assert!(
        out.contains("console: e-stop from 127.0.0.1:")
            && out.contains("console: resume from 127.0.0.1:"),
        "e-stop and resume are logged with the client's address:\n{out}"
    );
}

/// can-io's deadline misses and ticks now.
fn chain(fx: &Fixture) -> (u64, u64, f64) {
    let mut obs = fx.observer();
    let s = obs
        .wait_status(ServiceId::CanIo, Duration::from_secs(2), |_| true)
        .expect("can-io reports");
    (s.deadline_misses, s.cycles, s.latency_us[1])
}

fn console_drops(fx: &Fixture) -> u64 {
    let mut obs = fx.observer();
    obs.wait_status(ServiceId::Console, Duration::from_secs(2), |_| true)
        .expect("the console reports")
        .rejected_inputs
}

#[test]
fn a_page_and_a_viewer_that_never_read_leave_the_chain_alone() {
    let fx = Fixture::with_deadline("con-stall", Duration::from_secs(240));
    let ports = Ports {
        page: free_port(),
        foxglove: free_port(),
    };
    let config = write_config(fx.dir(), ports, &[]);
    fx.set_env("TANDEM_CONSOLE", "on");
    let run = fx.start("tandem", &["--config", &config, "run", "--sim"]);
    wait_mode(ports.page, "imu", UP)
        .unwrap_or_else(|last| panic!("the console never came up ({last}):\n{}", run.output()));

    // 30 s without a stalled client, then 60 s with two.
    let base = Duration::from_secs(30);
    let stalled = Duration::from_secs(60);
    let (m0, c0, p99_0) = chain(&fx);
    std::thread::sleep(base);
    let (m1, c1, p99_1) = chain(&fx);
    let drops1 = console_drops(&fx);

    // A page that asks for the stream and never reads it (a small receive
    // buffer: its queue fills in seconds).
    let page = TcpStream::connect(("127.0.0.1", ports.page)).unwrap();
    let sock = socket_fd(&page);
    set_rcvbuf(sock, 4096);
    (&page)
        .write_all(b"GET /api/stream HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        .unwrap();
    // A Foxglove viewer subscribed to every channel, reading nothing.
    let fox = format!("127.0.0.1:{}", ports.foxglove);
    let script = tandem_e2e::workspace().join("tests/foxglove_client.py");
    let mut viewer = Command::new("python3")
        .arg(&script)
        .args([&fox, "--stall", &stalled.as_secs().to_string()])
        .spawn()
        .unwrap();
    let mid = Instant::now() + stalled / 2;
    std::thread::sleep(mid - Instant::now());
    let drops_mid = console_drops(&fx);
    std::thread::sleep(stalled / 2);
    let (m2, c2, p99_2) = chain(&fx);
    let drops2 = console_drops(&fx);
    let _ = viewer.wait();
    drop(page);

    let base_misses = m1 - m0;
    let stalled_misses = m2 - m1;
    let rate = |cycles: u64, d: Duration| cycles as f64 / d.as_secs_f64();
    eprintln!(
        "chain without / with the stalled clients: deadline misses {base_misses} in {} s / {stalled_misses} in {} s, {:.1} / {:.1} cycles/s, can-io p99 {p99_0:.0}→{p99_1:.0} / {p99_2:.0} µs (cumulative); console drops {drops1} → {drops_mid} → {drops2}",
        base.as_secs(),
        stalled.as_secs(),
        rate(c1 - c0, base),
        rate(c2 - c1, stalled)
    );
    assert!(
        rate(c2 - c1, stalled) > 95.0,
        "the chain slowed down while the clients stalled:\n{}",
        run.output()
    );
    // A stalled chain misses every cycle (100/s); the same host misses a
    // few per minute at most. Twice the base rate, plus a host's hiccups.
    let allowed = 2 * base_misses * stalled.as_secs() / base.as_secs() + 10;
    assert!(
        stalled_misses <= allowed,
        "{stalled_misses} deadline misses with the stalled clients, {base_misses} in the {} s before",
        base.as_secs()
    );
    assert!(
        drops_mid > drops1 && drops2 > drops_mid,
        "the console's drop counter did not rise while the page did not read: {drops1} → {drops_mid} → {drops2}"
    );
    let (code, body) = http(ports.page, "GET", "/api/status", "", "").expect("the console answers");
    assert_eq!(code, 200);
    let v: Value = serde_json::from_str(&body).unwrap();
    assert!(v["drops"]["stream"].as_u64().unwrap() > 0, "{body}");
    run.stop_cleanly(Duration::from_secs(10));
}

fn socket_fd(s: &TcpStream) -> i32 {
    use std::os::fd::AsRawFd;
    s.as_raw_fd()
}

fn set_rcvbuf(fd: i32, bytes: i32) {
    // SAFETY: setsockopt on an open socket with a pointer to a live int.
    unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            libc::SO_RCVBUF,
            (&bytes as *const i32).cast(),
            std::mem::size_of::<i32>() as u32,
        );
    }
}

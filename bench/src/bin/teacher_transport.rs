//! The teacher's transports compared: published → TeacherAngles published
//! for the simulated suit's path (an `ImuSample` straight onto
//! `tandem/imu_raw`) and for the suit over UDP, ROS 1 and ROS 2 through
//! `tandem-imu-bridge`, each into the real `tandem-imu-ingest`, in one run.
//! See bench/README.md.
//!
//! ```text
//! cargo build --release -p tandem-imu-bridge -p tandem-imu-ingest
//! cargo run --release -p tandem-bench --bin teacher_transport -- --duration 20 --out /tmp/teacher-transport
//! ```
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::sample::TeacherAngles;
use tandem_contract::topic;
use tandem_e2e::{Fixture, Proc};
use tandem_lab::teacher_transport::{
    Endpoints, Measured, Plan, Roscore, Sender, Transport, config_for, free_udp_port, gentle_pose,
    have_roscore, measure,
};

const USAGE: &str = "usage: teacher_transport [--duration S] [--out DIR] [--only sim,udp,ros1,ros2] [--config FILE]";

/// The suit stands this long at the start of the measurement (imu-ingest's
/// standing calibration takes its first `imu.calibration_samples`).
const STANDING_S: f64 = 2.0;
/// How long the pings may go unanswered (the services' start included).
const HANDSHAKE: Duration = Duration::from_secs(30);

struct Args {
    duration_s: f64,
    out: Option<PathBuf>,
    only: Vec<Transport>,
    config: PathBuf,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        duration_s: 20.0,
        out: None,
        only: Transport::ALL.to_vec(),
        config: Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/tandem.toml"),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            println!("{USAGE}");
            std::process::exit(0);
        }
        let value = it
            .next()
            .ok_or_else(|| format!("{flag} needs a value; {USAGE}"))?;
        match flag.as_str() {
            "--duration" => {
                a.duration_s = value
                    .parse()
                    .ok()
                    .filter(|d: &f64| d.is_finite() && *d >= 1.0)
                    .ok_or_else(|| format!("--duration {value}: give seconds, at least 1"))?
            }
            "--out" => a.out = Some(PathBuf::from(value)),
            "--only" => {
                a.only = value
                    .split(',')
                    .map(|k| {
                        Transport::from_name(k.trim()).ok_or_else(|| {
                            format!("--only: unknown transport {k:?}; use any of sim,udp,ros1,ros2")
                        })
                    })
                    .collect::<Result<_, _>>()?;
                a.only.sort();
                a.only.dedup();
            }
            "--config" => a.config = PathBuf::from(value),
            _ => return Err(format!("unknown argument {flag}; {USAGE}")),
        }
    }
    Ok(a)
}

/// One row of the comparison.
struct Row {
    transport: Transport,
    outcome: Result<Measured, String>,
    /// The services' own closing lines (the bridge's counters).
    closing: Vec<String>,
}

fn check_binaries() -> Result<(), String> {
    let exe = std::env::current_exe()
        .map_err(|e| format!("cannot find this executable: {e}; run it through cargo run"))?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let missing: Vec<&str> = ["tandem-imu-bridge", "tandem-imu-ingest"]
        .into_iter()
        .filter(|b| !dir.join(b).exists())
        .collect();
    if missing.is_empty() {
        return Ok(());
    }
    let release = if dir.ends_with("release") {
        " --release"
    } else {
        ""
    };
    Err(format!(
        "{} not built next to {}; build them with `cargo build{release} -p tandem-imu-bridge -p tandem-imu-ingest`",
        missing.join(", "),
        exe.display()
    ))
}

/// The lines a service wrote on stderr that say what it counted.
fn closing_lines(p: &Proc, prefix: &str) -> Vec<String> {
    p.stderr()
        .lines()
        .filter(|l| l.starts_with(prefix))
        .map(str::to_string)
        .collect()
}

/// One transport, in a fixture of its own: the config's copy, the services,
/// the measurement.
fn run_one(args: &Args, base: &str, transport: Transport) -> Row {
    let mut closing = Vec::new();
    let outcome = (|| {
        let deadline = Duration::from_secs_f64(args.duration_s + 180.0);
        let fx = Fixture::with_deadline(&format!("tt-{}", transport.name()), deadline);
        let roscore = if transport == Transport::Ros1 {
            if !have_roscore() {
                return Err("skipped: install ros-core (apt-get install -y ros-core)".to_string());
            }
            Some(Roscore::start(&fx.dir().join("ros1"))?)
        } else {
            None
        };
        let e = Endpoints {
            udp: format!("127.0.0.1:{}", free_udp_port()?)
                .parse()
                .map_err(|e| format!("{e}"))?,
            ros1_master: roscore.as_ref().map(|r| r.uri.clone()).unwrap_or_default(),
            ros1_topic: "mcs_imu".into(),
            ros2_domain: ((std::process::id() * 3 + 11) % 233) as u16,
        };
        let path = fx.dir().join("teacher.toml");
        let (text, config) = config_for(base, &path.display().to_string(), transport, &e)?;
        std::fs::write(&path, text).map_err(|err| {
            format!(
                "cannot write {}: {err}; check the temporary directory",
                path.display()
            )
        })?;
        let path = path.display().to_string();

        let ipc = fx.ipc("teacher-bench");
        let answers = ipc
            .subscriber::<TeacherAngles>(&topic::TEACHER_ANGLES)
            .map_err(|e| e.to_string())?;
        let bridge = transport
            .bridged()
            .then(|| fx.start("tandem-imu-bridge", &["--config", &path]));
        let ingest = fx.start("tandem-imu-ingest", &["--config", &path]);
        let mut sender = Sender::open(transport, &config, &ipc)?;
        let mut pose = |t: f64| Some(gentle_pose(t, STANDING_S));
        let measured = measure(
            transport,
            &mut sender,
            &answers,
            Plan {
                rate_hz: config.imu.rate_hz,
                duration_s: args.duration_s,
                stop: None,
                handshake_timeout: HANDSHAKE,
                ping: gentle_pose(0.0, STANDING_S),
                pose: &mut pose,
            },
        );
        drop(sender);
        for (p, prefix) in [
            (bridge.as_ref(), "imu-bridge:"),
            (Some(&ingest), "imu-ingest:"),
        ] {
            if let Some(p) = p {
                p.signal(libc::SIGINT);
                p.wait_for(Duration::from_secs(10));
                closing.extend(closing_lines(p, prefix));
            }
        }
        measured.map_err(|err| match closing.last() {
            Some(l) => format!("{err} (last service line: {l})"),
            None => err,
        })
    })();
    Row {
        transport,
        outcome,
        closing,
    }
}

fn f1(v: f64) -> String {
    format!("{v:.1}")
}

fn table(rows: &[Row], duration_s: f64) -> String {
    let mut s = format!(
        "## Teacher published → TeacherAngles published ({duration_s} s per path, 200 Hz)\n\n| path | sent | received | lost | p50 (µs) | p99 (µs) | p99.9 (µs) | max (µs) |\n|---|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        let name = match r.transport {
            Transport::Sim => "sim path (ImuSample on tandem/imu_raw)",
            Transport::Udp => "udp (datagram → imu-bridge)",
            Transport::Ros1 => "ros1 (TCPROS → imu-bridge)",
            Transport::Ros2 => "ros2 (DDS → imu-bridge)",
        };
        match &r.outcome {
            Ok(m) => {
                let l = &m.ledger;
                let p = l.hist.percentiles();
                s.push_str(&format!(
                    "| {name} | {} | {} | {} | {} | {} | {} | {} |\n",
                    l.sent,
                    l.received,
                    l.lost(),
                    f1(p.p50_us),
                    f1(p.p99_us),
                    f1(p.p999_us),
                    f1(p.max_us)
                ));
            }
            Err(e) => s.push_str(&format!("| {name} | {e} | | | | | | |\n")),
        }
    }
    s
}

fn host() -> serde_json::Value {
    let read = |p: &str| {
        std::fs::read_to_string(p)
            .unwrap_or_default()
            .trim()
            .to_string()
    };
    serde_json::json!({
        "kernel": read("/proc/sys/kernel/osrelease"),
        "kernel_version": read("/proc/sys/kernel/version"),
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "loadavg": read("/proc/loadavg"),
    })
}

fn json(rows: &[Row], args: &Args, host: serde_json::Value) -> serde_json::Value {
    let rows: Vec<serde_json::Value> = rows
        .iter()
        .map(|r| match &r.outcome {
            Ok(m) => {
                let l = &m.ledger;
                let p = l.hist.percentiles();
                serde_json::json!({
                    "transport": r.transport.name(),
                    "ran": true,
                    "sent": l.sent,
                    "received": l.received,
                    "lost": l.lost(),
                    "collisions": l.collisions,
                    "unmatched": l.unmatched,
                    "valid": l.valid,
                    "skipped_periods": m.skipped,
                    "sender_fifo": m.fifo,
                    "handshake_s": m.handshake_s,
                    "latency_us": {
                        "count": p.count,
                        "p50": p.p50_us,
                        "p99": p.p99_us,
                        "p999": p.p999_us,
                        "max": p.max_us,
                    },
                    "service_lines": r.closing,
                })
            }
            Err(e) => serde_json::json!({
                "transport": r.transport.name(),
                "ran": false,
                "not_run": e,
                "service_lines": r.closing,
            }),
        })
        .collect();
    serde_json::json!({
        "measured": "CLOCK_MONOTONIC: imu-ingest's publish stamp of TeacherAngles (header stage imu_ingest) minus the time this process handed the sample to the transport",
        "duration_s": args.duration_s,
        "rate_hz": 200.0,
        "host": host,
        "rows": rows,
    })
}

fn write_out(
    dir: &Path,
    rows: &[Row],
    table: &str,
    json: &serde_json::Value,
) -> Result<(), String> {
    let fail = |p: &Path, e: std::io::Error| {
        format!(
            "cannot write {}: {e}; give a writable --out DIR",
            p.display()
        )
    };
    std::fs::create_dir_all(dir).map_err(|e| fail(dir, e))?;
    let md = dir.join("teacher_transport.md");
    std::fs::write(&md, table).map_err(|e| fail(&md, e))?;
    let js = dir.join("teacher_transport.json");
    let text = serde_json::to_string_pretty(json).expect("plain JSON");
    std::fs::write(&js, text + "\n").map_err(|e| fail(&js, e))?;
    for r in rows {
        if let Ok(m) = &r.outcome {
            let h = dir.join(format!("teacher_{}.hgrm", r.transport.name()));
            std::fs::write(&h, m.ledger.hist.hgrm()).map_err(|e| fail(&h, e))?;
        }
    }
    Ok(())
}

fn bench(args: &Args) -> Result<(), String> {
    check_binaries()?;
    let base = std::fs::read_to_string(&args.config).map_err(|e| {
        format!(
            "cannot read the config {}: {e}; give an existing one with --config",
            args.config.display()
        )
    })?;
    let host = host();
    let mut rows = Vec::new();
    for &t in &args.only {
        eprintln!("teacher_transport: {} for {} s", t.name(), args.duration_s);
        let row = run_one(args, &base, t);
        if let Err(e) = &row.outcome {
            eprintln!("teacher_transport: {}: {e}", t.name());
        }
        rows.push(row);
    }
    let table = table(&rows, args.duration_s);
    println!("{table}");
    if let Some(dir) = &args.out {
        write_out(dir, &rows, &table, &json(&rows, args, host))?;
        eprintln!(
            "teacher_transport: wrote {}/teacher_transport.md, teacher_transport.json and the .hgrm files",
            dir.display()
        );
    }
    // A transport that could not be measured (not a skipped one) fails the run.
    match rows.iter().find_map(|r| {
        r.outcome
            .as_ref()
            .err()
            .filter(|e| !e.starts_with("skipped"))
    }) {
        Some(e) => Err(e.clone()),
        None => Ok(()),
    }
}

fn main() -> ExitCode {
    // The ROS 1 master of the bench is on 127.0.0.1: so are its nodes (this
    // process's publisher, the bridge it starts).
    if std::env::var_os("ROS_IP").is_none() && std::env::var_os("ROS_HOSTNAME").is_none() {
        // SAFETY: no other thread runs yet.
        unsafe { std::env::set_var("ROS_IP", "127.0.0.1") };
    }
    match parse_args().and_then(|a| bench(&a)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("teacher_transport: {e}");
            ExitCode::FAILURE
        }
    }
}

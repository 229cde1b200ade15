//! Operator commands from a second terminal: `tandem status`, `set`,
//! `estop`, `resume`, `safe-stop` (docs/services.md, "Operator commands").
//!
//! Each command is one `OperatorCommand` with a fresh `seq` (CLOCK_MONOTONIC
//! ns, so separate invocations increase) and is confirmed by the acting
//! service's `Status.last_command_seq ≥ seq` within [`ANSWER_TIMEOUT`].
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use clap::{Args, Subcommand};
use tandem_config::Config;
use tandem_contract::codes::{
    CommandKind, ReferenceSource, ServiceId, ServiceState, decode_name, encode_name, fault,
};
use tandem_contract::sample::{Header, ImpedanceWire, OperatorCommand, Status};
use tandem_contract::{Joint, topic};
use tandem_control::impedance::ImpedanceParams;
use tandem_ipc::{Ipc, Sub};
use tandem_rt::clock::monotonic_ns;

/// How long a command waits for the acting service's answer.
pub const ANSWER_TIMEOUT: Duration = Duration::from_secs(1);
/// How long `tandem status` listens.
pub const STATUS_LISTEN: Duration = Duration::from_millis(300);
/// A Status older than this is a leftover of a stopped service, ns.
pub const STATUS_FRESH_NS: u64 = 1_000_000_000;

/// The iceoryx2 prefix of this installation, as the services read it.
pub fn ipc_prefix() -> String {
    std::env::var(tandem_ipc::PREFIX_ENV).unwrap_or_else(|_| "tandem_".to_string())
}

/// `tandem set ...`
#[derive(Subcommand, Debug, Clone)]
pub enum SetCommand {
    /// Reference source: transparent, imu or playback (acted on by trajectory).
    Mode { mode: String },
    /// All joints to a profile of the config (acted on by impedance).
    Profile { name: String },
    /// Impedance of some joints (acted on by impedance).
    Impedance(ImpedanceSet),
    /// Which controller's interaction torque wecc renders.
    Controller { name: String },
}

#[derive(Args, Debug, Clone)]
pub struct ImpedanceSet {
    /// Joint (right_hip, RH, left_knee, LK, ...); repeat or comma-separate; default all six.
    #[arg(long, value_delimiter = ',')]
    pub joint: Vec<String>,
    /// Stiffness at low frequency, Nm/rad.
    #[arg(long)]
    pub k_low: f64,
    /// Stiffness at high frequency, Nm/rad.
    #[arg(long)]
    pub k_high: f64,
    /// Transition frequency, Hz.
    #[arg(long)]
    pub f_cut: f64,
}

/// An empty command of `kind` with sequence number `seq`.
pub fn command(kind: CommandKind, seq: u64) -> OperatorCommand {
    OperatorCommand {
        sender: tandem_contract::sample::sender_id(),
        ..OperatorCommand::empty(kind.code(), seq, monotonic_ns())
    }
}

/// A validated `set` request: the command (seq still 0), who acts on it,
/// and what is requested, in words.
#[derive(Debug, Clone)]
pub struct Request {
    pub command: OperatorCommand,
    pub target: ServiceId,
    pub what: String,
}

fn name_field(kind: &str, name: &str) -> Result<[u8; 32], String> {
    if name.is_empty() {
        return Err(format!("{kind} name is empty; give one, e.g. `impedance`"));
    }
    encode_name::<32>(name)
        .ok_or_else(|| format!("{kind} name `{name}` must be ASCII and at most 32 bytes"))
}

/// Checks a `set` request against the config and builds its command.
pub fn build_set(config: &Config, set: &SetCommand) -> Result<Request, String> {
    match set {
        SetCommand::Mode { mode } => {
            let source = ReferenceSource::from_name(mode).ok_or_else(|| {
                format!("unknown mode `{mode}`; choose one of transparent, imu, playback")
            })?;
            let mut c = command(CommandKind::SetMode, 0);
            c.mode = source.code();
            Ok(Request {
                command: c,
                target: ServiceId::Trajectory,
                what: format!("mode {}", source.name()),
            })
        }
        SetCommand::Profile { name } => {
            let p = config.profile(name)?;
            let mut c = command(CommandKind::SetProfile, 0);
            c.name = name_field("profile", name)?;
            Ok(Request {
                command: c,
                target: ServiceId::Impedance,
                what: format!(
                    "profile {name} (k_low {} Nm/rad, k_high {} Nm/rad, f_cut {} Hz, ramped over {} s)",
                    p.k_low, p.k_high, p.f_cut_hz, config.impedance.ramp_s
                ),
            })
        }
        SetCommand::Impedance(a) => {
            let params = ImpedanceParams {
                k_low_nm_per_rad: a.k_low,
                k_high_nm_per_rad: a.k_high,
                f_cut_hz: a.f_cut,
            };
            params.validate().map_err(|e| e.to_string())?;
            let mut mask = 0u8;
            let mut names = Vec::new();
            for j in &a.joint {
                let joint = Joint::from_name(j).ok_or_else(|| {
                    format!(
                        "unknown joint `{j}`; use right_hip, right_knee, right_ankle, left_hip, left_knee, left_ankle (or RH, RK, RA, LH, LK, LA)"
                    )
                })?;
                mask |= 1 << joint.index();
                names.push(joint.name());
            }
            if a.joint.is_empty() {
                mask = tandem_contract::sample::ALL_JOINTS;
                names.push("all joints");
            }
            let mut c = command(CommandKind::SetImpedance, 0);
            c.joints = mask;
            for (i, w) in c.impedance.iter_mut().enumerate() {
                if mask & (1 << i) != 0 {
                    *w = ImpedanceWire {
                        k_low_nm_per_rad: a.k_low,
                        k_high_nm_per_rad: a.k_high,
                        f_cut_hz: a.f_cut,
                    };
                }
            }
            Ok(Request {
                command: c,
                target: ServiceId::Impedance,
                what: format!(
                    "{} to k_low {} Nm/rad, k_high {} Nm/rad, f_cut {} Hz (ramped over {} s)",
                    names.join(", "),
                    a.k_low,
                    a.k_high,
                    a.f_cut,
                    config.impedance.ramp_s
                ),
            })
        }
        SetCommand::Controller { name } => {
            let mut c = command(CommandKind::SetController, 0);
            c.name = name_field("controller", name)?;
            Ok(Request {
                command: c,
                target: ServiceId::Wecc,
                what: format!("controller {name}"),
            })
        }
    }
}

/// Names of the fault bits set in `faults`, comma-separated; `-` for none.
pub fn fault_names(faults: u32) -> String {
    let names: Vec<&str> = fault::NAMES
        .iter()
        .filter(|(bit, _)| faults & bit != 0)
        .map(|&(_, n)| n)
        .collect();
    let unknown = faults & !fault::NAMES.iter().fold(0, |a, (b, _)| a | b);
    let mut s = names.join(",");
    if unknown != 0 {
        if !s.is_empty() {
            s.push(',');
        }
        s.push_str(&format!("0x{unknown:x}"));
    }
    if s.is_empty() { "-".to_string() } else { s }
}

fn service_name(code: u8) -> String {
    ServiceId::from_u8(code)
        .map(|s| s.name().to_string())
        .unwrap_or_else(|| format!("#{code}"))
}

fn state_name(code: u8) -> String {
    ServiceState::from_u8(code)
        .map(|s| s.name().to_string())
        .unwrap_or_else(|| format!("#{code}"))
}

/// A column of the `tandem status` table: its header and its cell of a status.
type Column = (&'static str, fn(&Status) -> String);

/// The columns of the `tandem status` table.
const STATUS_COLUMNS: [Column; 16] = [
    ("service", |s| service_name(s.service)),
    ("state", |s| state_name(s.state)),
    ("faults", |s| fault_names(s.faults)),
    ("cycles", |s| s.cycles.to_string()),
    ("ticks", |s| s.ticks.to_string()),
    ("samples", |s| s.samples.to_string()),
    ("missed ticks", |s| s.missed_ticks.to_string()),
    ("deadline misses", |s| s.deadline_misses.to_string()),
    ("controller misses", |s| s.controller_misses.to_string()),
    ("degraded", |s| s.degraded_cycles.to_string()),
    ("rejected", |s| s.rejected_inputs.to_string()),
    ("p50 µs", |s| format!("{:.1}", s.latency_us[0])),
    ("p99 µs", |s| format!("{:.1}", s.latency_us[1])),
    ("p99.9 µs", |s| format!("{:.1}", s.latency_us[2])),
    ("max µs", |s| format!("{:.1}", s.latency_us[3])),
    ("last safe reason", |s| fault_names(s.last_safe_reason)),
];

/// The `tandem status` table, one row per service, in service order, then
/// one line per service that reports a detail of its own (reference
/// source, rendered controller, profile and per-joint impedance, duty).
pub fn status_table(statuses: &BTreeMap<u8, Status>) -> String {
    let mut rows = vec![STATUS_COLUMNS.map(|(h, _)| h.to_string())];
    for s in statuses.values() {
        rows.push(STATUS_COLUMNS.map(|(_, v)| v(s)));
    }
    let mut widths = [0usize; STATUS_COLUMNS.len()];
    for r in &rows {
        for (w, c) in widths.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut out = String::new();
    for r in &rows {
        let mut line = String::new();
        for (i, (c, w)) in r.iter().zip(widths).enumerate() {
            let pad = w - c.chars().count();
            // Text left, numbers right.
            if i < 3 || i == STATUS_COLUMNS.len() - 1 {
                line.push_str(c);
                line.push_str(&" ".repeat(pad));
            } else {
                line.push_str(&" ".repeat(pad));
                line.push_str(c);
            }
            line.push_str("  ");
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    for s in statuses.values() {
        if let Some(d) = status_detail(s) {
            out.push_str(&format!("{}: {d}\n", service_name(s.service)));
        }
    }
    out
}

fn source_name(code: u8) -> String {
    ReferenceSource::from_u8(code)
        .map(|s| s.name().to_string())
        .unwrap_or_else(|| format!("#{code}"))
}

fn joint_names(mask: u8) -> String {
    let names: Vec<&str> = Joint::ALL
        .into_iter()
        .filter(|j| mask & (1 << j.index()) != 0)
        .map(|j| j.abbreviation())
        .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(",")
    }
}

/// What a service reports of its own ([`Status::detail`]), in one line;
/// `None` for a service without a detail.
pub fn status_detail(s: &Status) -> Option<String> {
    let d = &s.detail;
    let name = |b: &[u8; 16]| decode_name(b).filter(|n| !n.is_empty()).map(str::to_string);
    match ServiceId::from_u8(s.service)? {
        ServiceId::Trajectory => Some(format!(
            "source {} (requested {})",
            source_name(d.source_active),
            source_name(d.source_requested)
        )),
        ServiceId::Wecc => Some(format!(
            "renders controller {}",
            name(&d.controller).unwrap_or_else(|| "-".into())
        )),
        ServiceId::Impedance => {
            let joints: Vec<String> = Joint::ALL
                .into_iter()
                .map(|j| {
                    let w = d.impedance[j.index()];
                    format!(
                        "{} {:.0}/{:.0} Nm/rad {:.2} Hz",
                        j.abbreviation(),
                        w.k_low_nm_per_rad,
                        w.k_high_nm_per_rad,
                        w.f_cut_hz
                    )
                })
                .collect();
            Some(format!(
                "profile {}; k_low/k_high, f_cut: {}",
                name(&d.profile).unwrap_or_else(|| "(per joint)".into()),
                joints.join(", ")
            ))
        }
        ServiceId::Controller => name(&d.controller).map(|n| format!("publishes as {n}")),
        ServiceId::Sim => Some(format!("duty drives {}", joint_names(d.duty_joints))),
        _ => None,
    }
}

/// Keeps the newest fresh status per service.
pub fn absorb(statuses: &mut BTreeMap<u8, Status>, s: Status, now_ns: u64) {
    if now_ns.saturating_sub(s.header.cycle_start_ns) > STATUS_FRESH_NS {
        return;
    }
    match statuses.get(&s.service) {
        Some(old) if old.header.cycle_start_ns > s.header.cycle_start_ns => {}
        _ => {
            statuses.insert(s.service, s);
        }
    }
}

fn open(name: &str) -> Result<Ipc, String> {
    Ipc::new(&format!("tandem-{name}-{}", std::process::id())).map_err(|e| e.to_string())
}

fn not_running() -> String {
    format!(
        "no tandem services are running under prefix {}; start them with `tandem run --sim`",
        ipc_prefix()
    )
}

/// `tandem status`.
pub fn status() -> Result<(), String> {
    let ipc = open("status")?;
    let sub = ipc
        .subscriber::<Status>(&topic::STATUS)
        .map_err(|e| e.to_string())?;
    let mut statuses = BTreeMap::new();
    let end = Instant::now() + STATUS_LISTEN;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        sub.wait(left.min(Duration::from_millis(50)));
        while let Some(s) = sub.next() {
            absorb(&mut statuses, s, monotonic_ns());
        }
    }
    if statuses.is_empty() {
        return Err(not_running());
    }
    print!("{}", status_table(&statuses));
    Ok(())
}

/// What the acting service answered.
pub struct Answer {
    /// Its status before the command, if one was seen.
    pub before: Option<Status>,
    /// Its first status with `last_command_seq ≥ seq` (and, when a state was
    /// awaited, in that state).
    pub after: Status,
    /// Time from the send to `after`'s publish stamp, ns.
    pub latency_ns: u64,
}

fn next_of(sub: &Sub<Status>, target: ServiceId, until: Instant) -> Option<Status> {
    loop {
        while let Some(s) = sub.next() {
            if s.service == target.code() {
                return Some(s);
            }
        }
        let left = until.checked_duration_since(Instant::now())?;
        sub.wait(left.min(Duration::from_millis(20)));
    }
}

/// Sends `c` with a fresh seq and waits for `target`'s acknowledgement
/// (and, with `want_state`, for it to report that state).
pub fn send(
    mut c: OperatorCommand,
    target: ServiceId,
    want_state: Option<ServiceState>,
) -> Result<Answer, String> {
    let ipc = open("cli")?;
    let sub = ipc
        .subscriber::<Status>(&topic::STATUS)
        .map_err(|e| e.to_string())?;
    let publ = ipc
        .publisher::<OperatorCommand>(&topic::OPERATOR_COMMAND)
        .map_err(|e| e.to_string())?;
    // The target's current status, for "(was ...)"; it publishes at 10 Hz.
    // The history holds up to a second of them: keep the newest.
    let mut before: Option<Status> = None;
    let peek_until = Instant::now() + Duration::from_millis(250);
    while let Some(s) = next_of(&sub, target, peek_until) {
        if monotonic_ns().saturating_sub(s.header.cycle_start_ns) >= STATUS_FRESH_NS {
            continue;
        }
        if before.is_none_or(|b| s.header.cycle_start_ns >= b.header.cycle_start_ns) {
            before = Some(s);
        }
        // Done once the queue (history included) is drained.
        if let Some(rest) = std::iter::from_fn(|| sub.next())
            .filter(|r| r.service == target.code())
            .max_by_key(|r| r.header.cycle_start_ns)
            && before.is_none_or(|b| rest.header.cycle_start_ns >= b.header.cycle_start_ns)
        {
            before = Some(rest);
        }
        break;
    }
    let sent_ns = monotonic_ns();
    c.seq = sent_ns;
    c.header = Header::new(0, sent_ns);
    publ.publish(c).map_err(|e| e.to_string())?;
    let until = Instant::now() + ANSWER_TIMEOUT;
    let mut acked = false;
    while let Some(s) = next_of(&sub, target, until) {
        if s.last_command_seq < c.seq {
            continue;
        }
        acked = true;
        if want_state.is_some_and(|w| s.state != w.code()) {
            continue;
        }
        let stamp = s.header.cycle_start_ns;
        let latency_ns = if stamp >= sent_ns {
            stamp - sent_ns
        } else {
            monotonic_ns() - sent_ns
        };
        return Ok(Answer {
            before,
            after: s,
            latency_ns,
        });
    }
    let t = target.name();
    Err(match (acked, want_state) {
        (true, Some(w)) => format!(
            "{t} acknowledged the command but did not report `{}` within {} s; check `tandem status`",
            w.name(),
            ANSWER_TIMEOUT.as_secs_f64()
        ),
        _ => format!(
            "no {t} service answered within {} s: is `tandem run` running (prefix {})?",
            ANSWER_TIMEOUT.as_secs_f64(),
            ipc_prefix()
        ),
    })
}

/// The answer line of a `set` request.
pub fn set_answer(req: &Request, a: &Answer) -> String {
    let was = match (req.target, &a.before) {
        (ServiceId::Trajectory, Some(b)) => ReferenceSource::from_u8(b.detail.source_requested)
            .map(|m| format!(" (was {})", m.name()))
            .unwrap_or_default(),
        _ => String::new(),
    };
    format!("{}: {} requested{was}", req.target.name(), req.what)
}

/// `tandem set ...`.
pub fn set(config: &Config, s: &SetCommand) -> Result<(), String> {
    let req = build_set(config, s)?;
    let a = send(req.command, req.target, None)?;
    println!("{}", set_answer(&req, &a));
    Ok(())
}

/// `tandem estop` (and `safe-stop`): can-io to its safe state, latched;
/// prints the measured time from the send to can-io's status showing safe.
pub fn estop(kind: CommandKind) -> Result<(), String> {
    let a = send(command(kind, 0), ServiceId::CanIo, Some(ServiceState::Safe))?;
    println!(
        "can-io: safe ({}) {:.2} ms after the {} was sent (send → can-io status showing safe); `tandem resume` clears it",
        fault_names(a.after.last_safe_reason),
        a.latency_ns as f64 / 1e6,
        kind.name()
    );
    Ok(())
}

/// `tandem resume`.
pub fn resume() -> Result<(), String> {
    let a = send(command(CommandKind::Resume, 0), ServiceId::CanIo, None)?;
    println!("{}", resume_answer(&a.after));
    Ok(())
}

/// What a resume achieved, from can-io's acknowledging status.
pub fn resume_answer(s: &Status) -> String {
    if s.state == ServiceState::Safe.code() {
        format!(
            "can-io: resume acknowledged but still safe (faults {}); clear the cause and resume again",
            fault_names(s.faults)
        )
    } else {
        format!("can-io: resumed (state {})", state_name(s.state))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(id: ServiceId, t_ns: u64) -> Status {
        Status {
            header: Header::new(1, t_ns),
            cycles: 42,
            ticks: 420,
            missed_ticks: 3,
            deadline_misses: 1,
            rejected_inputs: 7,
            latency_us: [12.5, 80.0, 150.25, 900.0],
            ..Status::empty(id.code(), ServiceState::Active.code())
        }
    }

    #[test]
    fn fault_names_list_every_set_bit_and_unknown_bits_in_hex() {
        assert_eq!(fault_names(0), "-");
        assert_eq!(
            fault_names(fault::ESTOP | fault::SERVICE_DIED),
            "estop,service_died"
        );
        assert_eq!(fault_names(1 << 30), "0x40000000");
    }

    #[test]
    fn status_table_has_a_row_per_service_with_its_counters() {
        let mut m = BTreeMap::new();
        let mut c = status(ServiceId::CanIo, 100);
        c.state = ServiceState::Safe.code();
        c.faults = fault::COMMAND_TIMEOUT;
        c.last_safe_reason = fault::COMMAND_TIMEOUT;
        m.insert(c.service, c);
        m.insert(ServiceId::Wecc.code(), status(ServiceId::Wecc, 100));
        let t = status_table(&m);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4, "two rows and wecc's detail: {t}");
        assert_eq!(lines[3], "wecc: renders controller -");
        assert!(lines[0].starts_with("service"));
        let can: Vec<&str> = lines[1].split_whitespace().collect();
        assert_eq!(
            can,
            [
                "can-io",
                "safe",
                "command_timeout",
                "42",
                "420",
                "0",
                "3",
                "1",
                "0",
                "0",
                "7",
                "12.5",
                "80.0",
                "150.2",
                "900.0",
                "command_timeout"
            ]
        );
        assert!(lines[2].starts_with("wecc"));
        // Columns line up: every row is as wide as the header up to the last column.
        let col = lines[0].find("p99 µs").unwrap();
        assert!(lines[..3].iter().all(|l| l.len() >= col));
    }

    #[test]
    fn the_details_name_the_source_the_controller_the_profile_and_each_joints_impedance() {
        let mut traj = status(ServiceId::Trajectory, 1);
        traj.detail.source_requested = ReferenceSource::Imu.code();
        traj.detail.source_active = ReferenceSource::Transparent.code();
        assert_eq!(
            status_detail(&traj).unwrap(),
            "source transparent (requested imu)"
        );
        let mut wecc = status(ServiceId::Wecc, 1);
        wecc.detail.controller = tandem_contract::codes::encode_name("pd").unwrap();
        assert_eq!(status_detail(&wecc).unwrap(), "renders controller pd");
        let mut imp = status(ServiceId::Impedance, 1);
        imp.detail.profile = tandem_contract::codes::encode_name("Z_soft").unwrap();
        imp.detail.impedance = [ImpedanceWire {
            k_low_nm_per_rad: 100.0,
            k_high_nm_per_rad: 50.0,
            f_cut_hz: 1.0,
        }; 6];
        imp.detail.impedance[5].k_high_nm_per_rad = 20.0;
        let d = status_detail(&imp).unwrap();
        assert!(
            d.starts_with("profile Z_soft; k_low/k_high, f_cut: RH 100/50 Nm/rad 1.00 Hz"),
            "{d}"
        );
        assert!(d.ends_with("LA 100/20 Nm/rad 1.00 Hz"), "{d}");
        imp.detail.profile = [0; 16];
        assert!(
            status_detail(&imp)
                .unwrap()
                .starts_with("profile (per joint);")
        );
        let mut sim = status(ServiceId::Sim, 1);
        sim.detail.duty_joints = 0b100001;
        assert_eq!(status_detail(&sim).unwrap(), "duty drives RH,LA");
        assert_eq!(status_detail(&status(ServiceId::CanIo, 1)), None);
    }

    #[test]
    fn absorb_keeps_the_newest_fresh_status_and_drops_leftovers() {
        let now = 10 * STATUS_FRESH_NS;
        let mut m = BTreeMap::new();
        absorb(
            &mut m,
            status(ServiceId::Sim, now - 2 * STATUS_FRESH_NS),
            now,
        );
        assert!(m.is_empty(), "a status older than 1 s is a dead service's");
        let mut newer = status(ServiceId::Sim, now - 10);
        newer.cycles = 99;
        absorb(&mut m, newer, now);
        absorb(&mut m, status(ServiceId::Sim, now - 20), now);
        assert_eq!(m[&ServiceId::Sim.code()].cycles, 99);
    }

    #[test]
    fn set_mode_is_validated_and_goes_to_trajectory() {
        let c = Config::embedded();
        let r = build_set(&c, &SetCommand::Mode { mode: "imu".into() }).unwrap();
        assert_eq!(r.target, ServiceId::Trajectory);
        assert_eq!(r.command.kind, CommandKind::SetMode.code());
        assert_eq!(r.command.mode, ReferenceSource::Imu.code());
        let e = build_set(&c, &SetCommand::Mode { mode: "IMU".into() }).unwrap_err();
        assert!(e.contains("transparent, imu, playback"), "{e}");
    }

    #[test]
    fn set_profile_must_exist_in_the_config() {
        let c = Config::embedded();
        let r = build_set(
            &c,
            &SetCommand::Profile {
                name: "Z_soft".into(),
            },
        )
        .unwrap();
        assert_eq!(r.target, ServiceId::Impedance);
        assert_eq!(
            tandem_contract::codes::decode_name(&r.command.name),
            Some("Z_soft")
        );
        let e = build_set(&c, &SetCommand::Profile { name: "Z9".into() }).unwrap_err();
        assert!(e.contains("Z9") && e.contains("Z_soft"), "{e}");
    }

    #[test]
    fn set_impedance_takes_joint_names_and_validates_the_parameters() {
        let c = Config::embedded();
        let args = |joint: Vec<&str>, k_low: f64| {
            SetCommand::Impedance(ImpedanceSet {
                joint: joint.into_iter().map(String::from).collect(),
                k_low,
                k_high: 50.0,
                f_cut: 1.0,
            })
        };
        let r = build_set(&c, &args(vec!["right_hip", "LK"], 100.0)).unwrap();
        let mask = (1 << Joint::RightHip.index()) | (1 << Joint::LeftKnee.index());
        assert_eq!(r.command.joints, mask);
        for (i, w) in r.command.impedance.iter().enumerate() {
            let expect = if mask & (1 << i) != 0 { 100.0 } else { 0.0 };
            assert_eq!(w.k_low_nm_per_rad, expect, "joint {i}");
        }
        let all = build_set(&c, &args(vec![], 100.0)).unwrap();
        assert_eq!(all.command.joints, tandem_contract::sample::ALL_JOINTS);
        let e = build_set(&c, &args(vec!["elbow"], 100.0)).unwrap_err();
        assert!(e.contains("elbow") && e.contains("RH"), "{e}");
        let e = build_set(&c, &args(vec![], f64::NAN)).unwrap_err();
        assert!(e.contains("k_low"), "{e}");
        assert!(build_set(&c, &args(vec![], -1.0)).is_err());
    }

    #[test]
    fn controller_names_must_fit_the_wire_field() {
        let c = Config::embedded();
        let long = "x".repeat(33);
        let e = build_set(&c, &SetCommand::Controller { name: long }).unwrap_err();
        assert!(e.contains("32"), "{e}");
        let r = build_set(
            &c,
            &SetCommand::Controller {
                name: "controller-pd".into(),
            },
        )
        .unwrap();
        assert_eq!(r.target, ServiceId::Wecc);
    }

    #[test]
    fn answers_say_what_changed() {
        let c = Config::embedded();
        let req = build_set(&c, &SetCommand::Mode { mode: "imu".into() }).unwrap();
        let mut before = status(ServiceId::Trajectory, 1);
        before.detail.source_requested = ReferenceSource::Transparent.code();
        let a = Answer {
            before: Some(before),
            after: status(ServiceId::Trajectory, 2),
            latency_ns: 0,
        };
        assert_eq!(
            set_answer(&req, &a),
            "trajectory: mode imu requested (was transparent)"
        );
        let mut s = status(ServiceId::CanIo, 1);
        s.state = ServiceState::Safe.code();
        s.faults = fault::ROM_EXCEEDED;
        assert!(resume_answer(&s).contains("still safe (faults rom_exceeded)"));
        s.state = ServiceState::Active.code();
        assert_eq!(resume_answer(&s), "can-io: resumed (state active)");
    }
}

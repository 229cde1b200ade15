//! The fault-to-safe timing bench: `tandem run --sim` under six fault
//! classes, each timed from the fault to the first safe frame on the bus at
//! the device side (`tandem/sim/can_to_device`: control type frame ID 71,
//! DLC 6, every byte 5 = "stopped"), with CLOCK_MONOTONIC taken as each
//! batch is read. See bench/README.md.
//!
//! ```text
//! cargo run --release -p tandem-bench --bin fault_timing -- --trials 20 --out /tmp/fault-timing
//! ```
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::{CanBatch, Status};
use tandem_contract::topic;
use tandem_e2e::{Fixture, Observer, Proc};
use tandem_rt::clock::monotonic_ns;

const USAGE: &str = "usage: fault_timing [--trials N] [--out DIR] [--bound-ms MS] [--only CLASS,...] [--config FILE]";

/// How long the pipeline may take to come up or to be driven again.
const UP: Duration = Duration::from_secs(30);
/// A restarted can-io's frames: the first after the bus was silent this long.
const NEW_CAN_IO_GAP_NS: u64 = 50_000_000;
/// "Driven": a duty frame arrived at most this long ago.
const DRIVEN_NS: u64 = 50_000_000;
/// How long a stopped chain service or simulator is held after the safe
/// frame before SIGCONT (well inside `hang_timeout_ms`, so the supervisor
/// does not kill it and the timing is can-io's watchdog alone).
const HOLD_AFTER_SAFE: Duration = Duration::from_millis(50);
/// Settling time between trials.
const SETTLE: Duration = Duration::from_secs(1);
/// The `[supervisor] max_restarts` of the bench's config (allowed 0..=100).
const MAX_RESTARTS: u32 = 100;

#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Debug)]
enum Class {
    Estop,
    KillWecc,
    StopWecc,
    StopTrajectory,
    StopSim,
    KillCanIo,
}

const CLASSES: [Class; 6] = [
    Class::Estop,
    Class::KillWecc,
    Class::StopWecc,
    Class::StopTrajectory,
    Class::StopSim,
    Class::KillCanIo,
];

impl Class {
    fn key(self) -> &'static str {
        match self {
            Class::Estop => "estop",
            Class::KillWecc => "kill-wecc",
            Class::StopWecc => "sigstop-wecc",
            Class::StopTrajectory => "sigstop-trajectory",
            Class::StopSim => "sigstop-sim",
            Class::KillCanIo => "kill-can-io",
        }
    }

    fn what(self) -> &'static str {
        match self {
            Class::Estop => "operator e-stop (`tandem estop`, from just before its spawn)",
            Class::KillWecc => "kill -9 of wecc (supervisor's safe-stop path)",
            Class::StopWecc => "SIGSTOP of wecc (hang detection)",
            Class::StopTrajectory => "SIGSTOP of trajectory (the chain silent)",
            Class::StopSim => "SIGSTOP of the simulator (can-io's telemetry watchdog)",
            Class::KillCanIo => "kill -9 of can-io (the restarted can-io's first stopped frame)",
        }
    }

    /// The binary the fault is applied to.
    fn target(self) -> Option<&'static str> {
        match self {
            Class::Estop => None,
            Class::KillWecc | Class::StopWecc => Some("tandem-wecc"),
            Class::StopTrajectory => Some("tandem-trajectory"),
            Class::StopSim => Some("tandem-sim"),
            Class::KillCanIo => Some("tandem-can-io"),
        }
    }

    /// The service the fault is applied to.
    fn service(self) -> Option<ServiceId> {
        match self {
            Class::Estop => None,
            Class::KillWecc | Class::StopWecc => Some(ServiceId::Wecc),
            Class::StopTrajectory => Some(ServiceId::Trajectory),
            Class::StopSim => Some(ServiceId::Sim),
            Class::KillCanIo => Some(ServiceId::CanIo),
        }
    }

    /// The supervisor's line about the target, if it reports this fault.
    fn supervisor_line(self, pid: i32) -> Option<String> {
        match self {
            Class::KillWecc => Some(format!("wecc (pid {pid}) died")),
            Class::StopWecc => Some(format!("wecc (pid {pid}) hung")),
            Class::KillCanIo => Some(format!("can-io (pid {pid}) died")),
            _ => None,
        }
    }

    fn from_key(k: &str) -> Option<Class> {
        CLASSES.into_iter().find(|c| c.key() == k)
    }
}

struct Args {
    trials: usize,
    out: Option<PathBuf>,
    bound: Duration,
    only: Vec<Class>,
    config: PathBuf,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        trials: 20,
        out: None,
        bound: Duration::from_millis(3000),
        only: CLASSES.to_vec(),
        config: Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/config/tandem.toml"),
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        if flag == "--help" || flag == "-h" {
            println!("{USAGE}");
            println!("classes: {}", CLASSES.map(Class::key).join(", "));
            std::process::exit(0);
        }
        let value = it
            .next()
            .ok_or_else(|| format!("{flag} needs a value; {USAGE}"))?;
        match flag.as_str() {
            "--trials" => {
                a.trials =
                    value.parse().ok().filter(|&n| n > 0).ok_or_else(|| {
                        format!("--trials {value}: give a whole number of at least 1")
                    })?
            }
            "--out" => a.out = Some(PathBuf::from(value)),
            "--bound-ms" => {
                a.bound = Duration::from_millis(value.parse().ok().filter(|&n| n > 0).ok_or_else(
                    || format!("--bound-ms {value}: give a whole number of milliseconds above 0"),
                )?)
            }
            "--only" => {
                a.only = value
                    .split(',')
                    .map(|k| {
                        Class::from_key(k.trim()).ok_or_else(|| {
                            format!(
                                "--only: unknown fault class {k:?}; use any of {}",
                                CLASSES.map(Class::key).join(",")
                            )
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

// ---------------------------------------------------------------- the bus

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// Control type frame, every joint 5 ("stopped").
    Stopped,
    /// Control type frame with another content (first byte).
    ControlType(u8),
    Duty,
    Other(u16),
}

impl Kind {
    fn name(self) -> String {
        match self {
            Kind::Stopped => "stopped (ID 71, all 5)".into(),
            Kind::ControlType(t) => format!("control type {t} (ID 71)"),
            Kind::Duty => "duty (ID 83/84)".into(),
            Kind::Other(id) => format!("ID {id}"),
        }
    }
}

fn kind(id: u16, dlc: u8, data: &[u8; 8]) -> Kind {
    match id {
        71 if dlc == 6 && data[..6].iter().all(|&b| b == 5) => Kind::Stopped,
        71 => Kind::ControlType(data[0]),
        83 | 84 => Kind::Duty,
        _ => Kind::Other(id),
    }
}

/// What one trial saw on the bus after its fault.
#[derive(Default)]
struct Window {
    open: bool,
    t0: u64,
    /// Class 6: frames count as the restarted can-io's only after the bus
    /// was silent for [`NEW_CAN_IO_GAP_NS`].
    split_on_gap: bool,
    seen_gap: bool,
    last_arrival: u64,
    old_frames: u64,
    first_frame: Option<(u64, Kind)>,
    first_safe: Option<u64>,
    last_duty: Option<u64>,
    /// Duty frames after the safe frame (class 6: any of the new can-io's).
    duty_after_safe: u64,
}

/// The watcher's record, shared with the main thread.
#[derive(Default)]
struct Bus {
    win: Window,
    batches: u64,
    frames: u64,
    duty_frames: u64,
    last_duty_arrival: u64,
    last: [Option<f64>; 6],
    /// The joint's next duty frame follows a stopped frame.
    interrupted: [bool; 6],
    max_step: f64,
    max_step_joint: usize,
    max_step_across_safe: f64,
    max_abs: f64,
    non_finite: u64,
    /// The largest steps since the main thread last reset them (per trial).
    trial_step: f64,
    trial_step_across_safe: f64,
}

fn lock(b: &Mutex<Bus>) -> MutexGuard<'_, Bus> {
    b.lock().unwrap_or_else(|e| e.into_inner())
}

impl Bus {
    fn frame(&mut self, now: u64, stamp: u64, k: Kind, id: u16, data: &[u8; 8]) {
        self.frames += 1;
        if k == Kind::Stopped {
            for j in 0..6 {
                self.interrupted[j] = self.last[j].is_some();
            }
        }
        if k == Kind::Duty {
            self.duty_frames += 1;
            self.last_duty_arrival = now;
            let leg = if id == 83 { 0 } else { 3 };
            for i in 0..3 {
                let v = f64::from(i16::from_le_bytes([data[2 * i], data[2 * i + 1]])) / 36.0;
                let j = leg + i;
                if !v.is_finite() {
                    self.non_finite += 1;
                    continue;
                }
                self.max_abs = self.max_abs.max(v.abs());
                if let Some(p) = self.last[j] {
                    let step = (v - p).abs();
                    if self.interrupted[j] {
                        self.max_step_across_safe = self.max_step_across_safe.max(step);
                        self.trial_step_across_safe = self.trial_step_across_safe.max(step);
                    } else {
                        if step > self.max_step {
                            self.max_step = step;
                            self.max_step_joint = j;
                        }
                        self.trial_step = self.trial_step.max(step);
                    }
                }
                self.interrupted[j] = false;
                self.last[j] = Some(v);
            }
        }
        let w = &mut self.win;
        if !w.open || stamp < w.t0 {
            return;
        }
        if w.split_on_gap && !w.seen_gap {
            if now.saturating_sub(w.last_arrival) < NEW_CAN_IO_GAP_NS {
                w.old_frames += 1;
                w.last_arrival = now;
                return;
            }
            w.seen_gap = true;
        }
        w.first_frame.get_or_insert((now, k));
        match k {
            Kind::Stopped => {
                w.first_safe.get_or_insert(now);
            }
            Kind::Duty => {
                w.last_duty = Some(now);
                if w.first_safe.is_some() || w.split_on_gap {
                    w.duty_after_safe += 1;
                }
            }
            _ => {}
        }
    }
}

fn watch_bus(
    config: iceoryx2::config::Config,
    bus: Arc<Mutex<Bus>>,
    stop: Arc<AtomicBool>,
    ready: std::sync::mpsc::Sender<Result<(), String>>,
) {
    let ipc = match tandem_ipc::Ipc::with_config("fault-timing-bus", &config) {
        Ok(i) => i,
        Err(e) => {
            let _ = ready.send(Err(format!("cannot open a node for the bus watch: {e}")));
            return;
        }
    };
    let sub = match ipc.subscriber::<CanBatch>(&topic::SIM_CAN_TO_DEVICE) {
        Ok(s) => s,
        Err(e) => {
            let _ = ready.send(Err(format!(
                "cannot subscribe to {}: {e}",
                topic::SIM_CAN_TO_DEVICE.name
            )));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    while !stop.load(Ordering::Relaxed) {
        while let Some(b) = sub.next() {
            let now = monotonic_ns();
            let mut s = lock(&bus);
            s.batches += 1;
            for f in &b.frames[..(b.n as usize).min(b.frames.len())] {
                let k = kind(f.id, f.dlc, &f.data);
                s.frame(now, b.stamp_ns, k, f.id, &f.data);
            }
        }
        std::thread::sleep(Duration::from_micros(100));
    }
}

// ---------------------------------------------------------------- trials

#[derive(Default, Clone)]
struct Trial {
    /// Fault → first safe frame at the device, ms.
    safe_ms: Option<f64>,
    /// Class 6: fault → the restarted can-io's first frame, ms, and its kind.
    first_frame: Option<(f64, String)>,
    /// Fault → the last duty frame written after the fault, ms.
    last_duty_ms: Option<f64>,
    duty_after_safe: u64,
    /// Frames of the killed can-io read after the kill.
    old_frames: u64,
    /// can-io's `last_safe_reason` after the fault.
    reason: Option<String>,
    /// The supervisor's report line (seen in its stdout), ms after the fault.
    supervisor_ms: Option<f64>,
    /// The latency `tandem estop` printed, ms.
    cli_ms: Option<f64>,
    /// `tandem resume` runs it took to drive again.
    resumes: u32,
    /// The largest duty steps at the device from this trial's start to the
    /// next one's (while driven; across the safe interruption), %.
    step: f64,
    step_across_safe: f64,
    note: Option<String>,
}

fn fault_names(bits: u32) -> String {
    if bits == 0 {
        return "-".into();
    }
    let mut v: Vec<String> = fault::NAMES
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| n.to_string())
        .collect();
    let known = fault::NAMES.iter().fold(0, |a, (b, _)| a | b);
    if bits & !known != 0 {
        v.push(format!("{:#x}", bits & !known));
    }
    v.join(",")
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

struct Bench<'a> {
    fx: &'a Fixture,
    run: &'a Proc,
    obs: Observer,
    bus: Arc<Mutex<Bus>>,
    bound: Duration,
    /// Every status in order (the observer keeps only the latest).
    statuses: tandem_ipc::Sub<Status>,
    /// This trial's fault time and can-io's first safe status after it.
    t0: u64,
    first_safe_status: Option<Status>,
}

fn kill(pid: i32, sig: i32) {
    // SAFETY: kill(2) on a service of the bench's own run.
    unsafe { libc::kill(pid, sig) };
}

impl Bench<'_> {
    /// Reads every queued status: can-io's first safe one after the fault.
    fn drain_status(&mut self) {
        while let Some(s) = self.statuses.next() {
            if self.first_safe_status.is_none()
                && s.service == ServiceId::CanIo.code()
                && s.state == ServiceState::Safe.code()
                && s.header.cycle_start_ns >= self.t0
            {
                self.first_safe_status = Some(s);
            }
        }
    }

    fn canio_fresh(&mut self, since_ns: u64) -> Option<Status> {
        self.obs
            .wait_status(ServiceId::CanIo, Duration::ZERO, |_| true)
            .filter(|s| s.header.cycle_start_ns >= since_ns)
    }

    /// can-io active (a status newer than `since_ns`) and duty frames arriving.
    fn driven(&mut self, since_ns: u64) -> bool {
        let active = self
            .canio_fresh(since_ns)
            .is_some_and(|s| s.state == ServiceState::Active.code());
        let last = lock(&self.bus).last_duty_arrival;
        active && last >= since_ns && monotonic_ns().saturating_sub(last) <= DRIVEN_NS
    }

    /// Waits for the new pid of `name` (other than `old`).
    fn wait_new_pid(&mut self, name: &str, old: i32, within: Duration) -> Option<i32> {
        let until = Instant::now() + within;
        while Instant::now() < until {
            self.drain_status();
            if let Some(p) = self.fx.pid_of(name)
                && p != old
            {
                return Some(p);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }

    /// Back to driven: waits, and runs `tandem resume` while can-io is safe.
    fn recover(&mut self, trial: &mut Trial) -> Result<(), String> {
        let start = monotonic_ns();
        let until = Instant::now() + UP;
        let mut last_resume: Option<Instant> = None;
        let mut last_err = String::new();
        loop {
            if self.driven(start) {
                return Ok(());
            }
            let safe = self
                .canio_fresh(start)
                .is_some_and(|s| s.state == ServiceState::Safe.code());
            if safe && last_resume.is_none_or(|t| t.elapsed() > Duration::from_millis(500)) {
                let o = self.fx.run("tandem", &["resume"]);
                trial.resumes += 1;
                if !o.status.success() {
                    last_err = String::from_utf8_lossy(&o.stderr).trim().replace('\n', " ");
                }
                last_resume = Some(Instant::now());
            }
            if Instant::now() > until {
                return Err(format!(
                    "can-io was not driving the device again {} s after the fault was undone (last `tandem resume` said: {}); check the run's output with `tandem status` under the same prefix, or raise max_restarts",
                    UP.as_secs(),
                    if last_err.is_empty() { "-" } else { &last_err }
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn trial(&mut self, class: Class) -> Result<Trial, String> {
        let mut t = Trial::default();
        let since = monotonic_ns();
        let until = Instant::now() + UP;
        while !self.driven(since.saturating_sub(200_000_000)) {
            if Instant::now() > until {
                return Err(format!(
                    "before a {} trial can-io was not active with duty frames at the device for {} s; see the run's output (last line: {})",
                    class.key(),
                    UP.as_secs(),
                    self.run.output().lines().last().unwrap_or("-")
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        // A service the supervisor restarts may still be in its back-off.
        let pid = match class.target() {
            Some(name) => Some(self.wait_new_pid(name, 0, UP).ok_or_else(|| {
                format!("{name} is not running under the bench's run {} s after the last trial; check that `tandem run --sim` starts it and that max_restarts is not used up", UP.as_secs())
            })?),
            None => None,
        };
        // A restarted target is faulted only once it reports: one stopped
        // before its first status is caught by the supervisor's longer
        // first-status timeout instead of hang_timeout_ms.
        if let Some(id) = class.service() {
            let found = monotonic_ns();
            if self
                .obs
                .wait_status(id, UP, |s| s.header.cycle_start_ns >= found)
                .is_none()
            {
                return Err(format!(
                    "{} published no status for {} s before a {} trial; check the run's output",
                    class.target().unwrap_or("-"),
                    UP.as_secs(),
                    class.key()
                ));
            }
        }
        let sup_line = pid.and_then(|p| class.supervisor_line(p));
        {
            let mut b = lock(&self.bus);
            b.trial_step = 0.0;
            b.trial_step_across_safe = 0.0;
        }
        self.drain_status();
        self.first_safe_status = None;
        let out_from = self.run.stdout().len();
        let bound = if class == Class::KillCanIo {
            // The supervisor's back-off alone grows by 100 ms per restart.
            self.bound + Duration::from_secs(10)
        } else {
            self.bound
        };

        // The fault.
        let t0 = {
            let mut b = lock(&self.bus);
            let t0 = monotonic_ns();
            b.win = Window {
                open: true,
                t0,
                split_on_gap: class == Class::KillCanIo,
                last_arrival: t0,
                ..Window::default()
            };
            t0
        };
        self.t0 = t0;
        let started = Instant::now();
        let estop = match class {
            Class::Estop => Some(self.fx.spawn(self.fx.bin("tandem").arg("estop"))),
            Class::KillWecc | Class::KillCanIo => {
                kill(pid.unwrap(), libc::SIGKILL);
                None
            }
            Class::StopWecc | Class::StopTrajectory | Class::StopSim => {
                kill(pid.unwrap(), libc::SIGSTOP);
                None
            }
        };
        let hold = matches!(class, Class::StopTrajectory | Class::StopSim);
        let mut continued = false;
        let mut sup_seen = sup_line.is_none();
        let mut last_out_check = Instant::now();
        loop {
            self.drain_status();
            let safe_at = lock(&self.bus).win.first_safe;
            if !sup_seen && last_out_check.elapsed() >= Duration::from_millis(5) {
                last_out_check = Instant::now();
                let out = self.run.stdout();
                if out
                    .get(out_from..)
                    .is_some_and(|s| s.contains(sup_line.as_deref().unwrap()))
                {
                    t.supervisor_ms = Some(ms(monotonic_ns() - t0));
                    sup_seen = true;
                }
            }
            if hold
                && !continued
                && (safe_at
                    .is_some_and(|s| monotonic_ns() - s >= HOLD_AFTER_SAFE.as_nanos() as u64)
                    || started.elapsed() > bound)
            {
                // Close the window first: after SIGCONT the transient fault
                // clears and can-io drives again by itself.
                lock(&self.bus).win.open = false;
                if self.fx.pid_of(class.target().unwrap()) == pid {
                    kill(pid.unwrap(), libc::SIGCONT);
                } else {
                    t.note = Some("the supervisor killed the stopped process as hung".into());
                }
                continued = true;
            }
            let done = safe_at.is_some() && sup_seen && (!hold || continued);
            if done || started.elapsed() > bound {
                break;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        if hold && !continued {
            lock(&self.bus).win.open = false;
            if self.fx.pid_of(class.target().unwrap()) == pid {
                kill(pid.unwrap(), libc::SIGCONT);
            }
        }

        // Undo the fault.
        match class {
            Class::Estop => {
                let p = estop.unwrap();
                let until = Instant::now() + Duration::from_secs(10);
                while p.try_wait().is_none() && Instant::now() < until {
                    self.drain_status();
                    std::thread::sleep(Duration::from_millis(5));
                }
                if p.wait_for(Duration::from_millis(100)).is_none() {
                    t.note = Some("`tandem estop` did not exit within 10 s".into());
                }
                t.cli_ms = parse_cli_latency(&p.stdout());
                if t.cli_ms.is_none() {
                    t.note = Some(format!(
                        "`tandem estop` printed no latency: {}",
                        p.output().trim().replace('\n', " ")
                    ));
                }
            }
            Class::KillWecc | Class::StopWecc | Class::KillCanIo => {
                let name = class.target().unwrap();
                // Keeps the window open a while for duty frames after the safe one.
                if self
                    .wait_new_pid(name, pid.unwrap(), Duration::from_secs(20))
                    .is_none()
                {
                    return Err(format!(
                        "{name} was not restarted within 20 s of the {} trial; raise [supervisor] max_restarts or check the run's output",
                        class.key()
                    ));
                }
            }
            Class::StopTrajectory | Class::StopSim => {}
        }
        // can-io's frames (class 6: the restarted one's) up to the resume,
        // and its first safe status.
        let until = Instant::now() + Duration::from_millis(300);
        while Instant::now() < until {
            self.drain_status();
            std::thread::sleep(Duration::from_millis(5));
        }
        let w = {
            let mut b = lock(&self.bus);
            b.win.open = false;
            std::mem::take(&mut b.win)
        };
        t.safe_ms = w.first_safe.map(|s| ms(s.saturating_sub(t0)));
        t.last_duty_ms = w.last_duty.map(|s| ms(s.saturating_sub(t0)));
        t.duty_after_safe = w.duty_after_safe;
        t.old_frames = w.old_frames;
        if class == Class::KillCanIo {
            t.first_frame = w
                .first_frame
                .map(|(a, k)| (ms(a.saturating_sub(t0)), k.name()));
        }
        // Why can-io entered the safe state: its first safe status.
        t.reason = self
            .first_safe_status
            .map(|st| fault_names(st.last_safe_reason));
        self.recover(&mut t)?;
        std::thread::sleep(SETTLE);
        let b = lock(&self.bus);
        t.step = b.trial_step;
        t.step_across_safe = b.trial_step_across_safe;
        Ok(t)
    }
}

/// "can-io: safe (estop) 1.23 ms after the estop was sent …" → 1.23.
fn parse_cli_latency(out: &str) -> Option<f64> {
    let line = out.lines().find(|l| l.starts_with("can-io: safe ("))?;
    let rest = line.split(") ").nth(1)?;
    rest.split_whitespace().next()?.parse().ok()
}

// ---------------------------------------------------------------- report

fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

struct Stats {
    n: usize,
    p50: Option<f64>,
    p90: Option<f64>,
    max: Option<f64>,
}

fn stats(v: impl IntoIterator<Item = f64>) -> Stats {
    let mut v: Vec<f64> = v.into_iter().collect();
    v.sort_by(f64::total_cmp);
    Stats {
        n: v.len(),
        p50: percentile(&v, 0.5),
        p90: percentile(&v, 0.9),
        max: v.last().copied(),
    }
}

fn f(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.1}"))
}

fn counts(v: impl IntoIterator<Item = String>) -> String {
    let mut m: BTreeMap<String, usize> = BTreeMap::new();
    for k in v {
        *m.entry(k).or_default() += 1;
    }
    if m.is_empty() {
        return "-".into();
    }
    m.into_iter()
        .map(|(k, n)| format!("{k} ×{n}"))
        .collect::<Vec<_>>()
        .join(", ")
}

struct Report {
    bound: Duration,
    hang_timeout_ms: u64,
    results: Vec<(Class, Vec<Trial>)>,
    bus: BusSummary,
}

#[derive(Default)]
struct BusSummary {
    batches: u64,
    frames: u64,
    duty_frames: u64,
    max_step: f64,
    max_step_joint: usize,
    max_step_across_safe: f64,
    max_abs: f64,
    non_finite: u64,
}

const JOINTS: [&str; 6] = ["RH", "RK", "RA", "LH", "LK", "LA"];

impl Report {
    fn bound_of(&self, c: Class) -> Duration {
        if c == Class::KillCanIo {
            self.bound + Duration::from_secs(10)
        } else {
            self.bound
        }
    }

    fn markdown(&self) -> String {
        let mut s = String::new();
        s.push_str("## Fault to first safe frame at the device\n\n");
        s.push_str(
            "Time from the fault to the first control-type frame (ID 71, every joint 5 = stopped) read from `tandem/sim/can_to_device`, CLOCK_MONOTONIC on arrival; `tandem run --sim`, release build");
        s.push_str(&format!(
            ", `[supervisor] hang_timeout_ms` {}, max_restarts {MAX_RESTARTS}.\n\n",
            self.hang_timeout_ms
        ));
        s.push_str("| fault class | trials | p50 (ms) | p90 (ms) | max (ms) | failures |\n");
        s.push_str("|---|---:|---:|---:|---:|---|\n");
        for (c, ts) in &self.results {
            let st = stats(ts.iter().filter_map(|t| t.safe_ms));
            let failures = ts.len() - st.n;
            s.push_str(&format!(
                "| {} `{}` | {} | {} | {} | {} | {failures} (no safe frame within {:.0} s) |\n",
                c.what(),
                c.key(),
                ts.len(),
                f(st.p50),
                f(st.p90),
                f(st.max),
                self.bound_of(*c).as_secs_f64(),
            ));
        }
        s.push_str("\n## Details\n\n");
        s.push_str("| fault class | last duty frame after the fault p50 / max (ms) | duty frames after the safe frame | can-io's safe reason (first safe status) | largest duty step while driven / across the safe interruption (%) | other |\n");
        s.push_str("|---|---|---:|---|---|---|\n");
        for (c, ts) in &self.results {
            let d = stats(ts.iter().filter_map(|t| t.last_duty_ms));
            let no_duty = ts.iter().filter(|t| t.last_duty_ms.is_none()).count();
            let after: u64 = ts.iter().map(|t| t.duty_after_safe).sum();
            let reasons = counts(ts.iter().filter_map(|t| t.reason.clone()));
            let mut other = Vec::new();
            let cli = stats(ts.iter().filter_map(|t| t.cli_ms));
            if cli.n > 0 {
                other.push(format!(
                    "latency the CLI printed (send → can-io status showing safe) p50 {} / p90 {} / max {} ms ({} trials)",
                    f(cli.p50),
                    f(cli.p90),
                    f(cli.max),
                    cli.n
                ));
            }
            let sup = stats(ts.iter().filter_map(|t| t.supervisor_ms));
            if sup.n > 0 {
                other.push(format!(
                    "supervisor's died/hung line seen on its stdout p50 {} / p90 {} / max {} ms",
                    f(sup.p50),
                    f(sup.p90),
                    f(sup.max)
                ));
            }
            if *c == Class::KillCanIo {
                let ff = stats(
                    ts.iter()
                        .filter_map(|t| t.first_frame.as_ref().map(|x| x.0)),
                );
                other.push(format!(
                    "restarted can-io's first frame p50 {} / max {} ms, of kind: {}; frames of the killed can-io read after the kill: {}",
                    f(ff.p50),
                    f(ff.max),
                    counts(ts.iter().filter_map(|t| t.first_frame.as_ref().map(|x| x.1.clone()))),
                    ts.iter().map(|t| t.old_frames).sum::<u64>()
                ));
            }
            let resumes: u32 = ts.iter().map(|t| t.resumes).sum();
            other.push(format!("`tandem resume` runs: {resumes}"));
            let notes = counts(ts.iter().filter_map(|t| t.note.clone()));
            if notes != "-" {
                other.push(format!("notes: {notes}"));
            }
            let step = ts.iter().map(|t| t.step).fold(0.0, f64::max);
            let across = ts.iter().map(|t| t.step_across_safe).fold(0.0, f64::max);
            s.push_str(&format!(
                "| `{}` | {} / {}{} | {after} | {reasons} | {step:.2} / {across:.2} | {} |\n",
                c.key(),
                f(d.p50),
                f(d.max),
                if no_duty > 0 {
                    format!(" (none after the fault in {no_duty})")
                } else {
                    String::new()
                },
                other.join("; ")
            ));
        }
        let b = &self.bus;
        s.push_str(&format!(
            "\n## Duty at the device over the whole run\n\n{} batches, {} frames, {} duty frames; largest |duty| {:.2} %; largest step between consecutive duty frames of a joint while driven {:.2} % ({}); largest step across a safe interruption (last duty before → first after resume) {:.2} %; non-finite values {}.\n",
            b.batches,
            b.frames,
            b.duty_frames,
            b.max_abs,
            b.max_step,
            JOINTS[b.max_step_joint],
            b.max_step_across_safe,
            b.non_finite
        ));
        s
    }

    fn json(&self) -> serde_json::Value {
        let classes: Vec<serde_json::Value> = self
            .results
            .iter()
            .map(|(c, ts)| {
                let st = stats(ts.iter().filter_map(|t| t.safe_ms));
                serde_json::json!({
                    "class": c.key(),
                    "what": c.what(),
                    "trials": ts.len(),
                    "bound_ms": self.bound_of(*c).as_millis() as u64,
                    "failures": ts.len() - st.n,
                    "safe_ms": { "p50": st.p50, "p90": st.p90, "max": st.max },
                    "samples": ts.iter().map(|t| serde_json::json!({
                        "safe_ms": t.safe_ms,
                        "last_duty_ms": t.last_duty_ms,
                        "duty_after_safe": t.duty_after_safe,
                        "reason": t.reason,
                        "supervisor_ms": t.supervisor_ms,
                        "cli_ms": t.cli_ms,
                        "first_frame_ms": t.first_frame.as_ref().map(|x| x.0),
                        "first_frame_kind": t.first_frame.as_ref().map(|x| x.1.clone()),
                        "old_frames": t.old_frames,
                        "resumes": t.resumes,
                        "max_step_pct": t.step,
                        "max_step_across_safe_pct": t.step_across_safe,
                        "note": t.note,
                    })).collect::<Vec<_>>(),
                })
            })
            .collect();
        let b = &self.bus;
        serde_json::json!({
            "hang_timeout_ms": self.hang_timeout_ms,
            "max_restarts": MAX_RESTARTS,
            "classes": classes,
            "device": {
                "batches": b.batches,
                "frames": b.frames,
                "duty_frames": b.duty_frames,
                "max_abs_duty_pct": b.max_abs,
                "max_step_pct": b.max_step,
                "max_step_joint": JOINTS[b.max_step_joint],
                "max_step_across_safe_pct": b.max_step_across_safe,
                "non_finite": b.non_finite,
            }
        })
    }
}

// ---------------------------------------------------------------- main

/// The base config with max_restarts raised, checked by the config's own
/// validation; its hang_timeout_ms.
fn bench_config(base: &Path, dir: &Path) -> Result<(PathBuf, u64), String> {
    let text = std::fs::read_to_string(base).map_err(|e| {
        format!(
            "cannot read the config {}: {e}; give an existing one with --config",
            base.display()
        )
    })?;
    let mut found = false;
    let edited: String = text
        .lines()
        .map(|l| {
            if l.trim_start().starts_with("max_restarts") && l.contains('=') {
                found = true;
                format!("max_restarts = {MAX_RESTARTS}")
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    if !found {
        return Err(format!(
            "{} has no `max_restarts = …` line under [supervisor]; add one (the bench raises it to {MAX_RESTARTS})",
            base.display()
        ));
    }
    let c = tandem_config::Config::parse(&edited, "fault_timing.toml").map_err(|e| {
        format!(
            "the bench's copy of {} is not valid: {}; fix the base config",
            base.display(),
            e.to_string().replace('\n', " ")
        )
    })?;
    if c.supervisor.max_restarts != MAX_RESTARTS {
        return Err(format!(
            "the edited max_restarts line of {} is not the [supervisor] one; put max_restarts only under [supervisor]",
            base.display()
        ));
    }
    let path = dir.join("fault_timing.toml");
    std::fs::write(&path, edited + "\n").map_err(|e| {
        format!(
            "cannot write {}: {e}; check the temporary directory",
            path.display()
        )
    })?;
    Ok((path, c.supervisor.hang_timeout_ms))
}

fn check_binaries() -> Result<(), String> {
    let exe = std::env::current_exe()
        .map_err(|e| format!("cannot find this executable: {e}; run it through cargo run"))?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let missing: Vec<String> = [
        "tandem",
        "tandem-can-io",
        "tandem-sim",
        "tandem-imu-ingest",
        "tandem-trajectory",
        "tandem-impedance",
        "tandem-wecc",
    ]
    .iter()
    .filter(|b| !dir.join(b).exists())
    .map(|b| b.to_string())
    .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        let release = if dir.ends_with("release") {
            " --release"
        } else {
            ""
        };
        Err(format!(
            "{} not built next to {}; build them with `cargo build{release} --workspace --bins`",
            missing.join(", "),
            exe.display()
        ))
    }
}

fn write_out(dir: &Path, r: &Report) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| {
        format!(
            "cannot create {}: {e}; give a writable --out DIR",
            dir.display()
        )
    })?;
    let md = dir.join("fault_timing.md");
    std::fs::write(&md, r.markdown()).map_err(|e| {
        format!(
            "cannot write {}: {e}; give a writable --out DIR",
            md.display()
        )
    })?;
    let js = dir.join("fault_timing.json");
    let text = serde_json::to_string_pretty(&r.json()).expect("the report is plain JSON");
    std::fs::write(&js, text + "\n").map_err(|e| {
        format!(
            "cannot write {}: {e}; give a writable --out DIR",
            js.display()
        )
    })?;
    Ok(())
}

fn bench(args: &Args) -> Result<(), String> {
    check_binaries()?;
    let deadline = Duration::from_secs(600 + 60 * (args.trials * args.only.len()) as u64);
    let fx = Fixture::with_deadline("fault-timing", deadline);
    let (config, hang_timeout_ms) = bench_config(&args.config, fx.dir())?;
    let config_s = config.display().to_string();
    let run = fx.start("tandem", &["--config", &config_s, "run", "--sim"]);

    let bus = Arc::new(Mutex::new(Bus::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let watcher = {
        let (config, bus, stop) = (fx.ipc_config(), bus.clone(), stop.clone());
        std::thread::spawn(move || watch_bus(config, bus, stop, ready_tx))
    };
    ready_rx
        .recv()
        .map_err(|_| "the bus watch thread ended before it subscribed; rerun".to_string())??;

    let obs = fx.observer();
    let obs_statuses = obs
        .ipc()
        .subscriber::<Status>(&topic::STATUS)
        .map_err(|e| format!("cannot subscribe to {}: {e}; rerun", topic::STATUS.name))?;
    let mut b = Bench {
        fx: &fx,
        run: &run,
        obs,
        bus: bus.clone(),
        bound: args.bound,
        statuses: obs_statuses,
        t0: 0,
        first_safe_status: None,
    };
    let up = Instant::now();
    while !b.driven(0) {
        if let Some(st) = run.try_wait() {
            return Err(format!(
                "`tandem run --sim` exited ({st}) before can-io drove the device: {}; fix what it names",
                run.output().lines().last().unwrap_or("-")
            ));
        }
        if up.elapsed() > UP {
            return Err(format!(
                "can-io did not drive the simulated device within {} s of `tandem run --sim` (last line: {}); check `tandem doctor` and the run's output",
                UP.as_secs(),
                run.output().lines().last().unwrap_or("-")
            ));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(SETTLE);
    eprintln!(
        "fault_timing: pipeline up after {:.1} s; {} trial(s) for each of {} class(es)",
        up.elapsed().as_secs_f64(),
        args.trials,
        args.only.len()
    );

    let mut report = Report {
        bound: args.bound,
        hang_timeout_ms,
        results: Vec::new(),
        bus: BusSummary::default(),
    };
    let mut error = None;
    'classes: for &c in &args.only {
        let mut ts = Vec::new();
        for k in 0..args.trials {
            match b.trial(c) {
                Ok(t) => {
                    eprintln!(
                        "fault_timing: {} trial {}/{}: safe frame {} ms, last duty {} ms, reason {}{}",
                        c.key(),
                        k + 1,
                        args.trials,
                        f(t.safe_ms),
                        f(t.last_duty_ms),
                        t.reason.as_deref().unwrap_or("-"),
                        t.note
                            .as_deref()
                            .map(|n| format!(" ({n})"))
                            .unwrap_or_default()
                    );
                    ts.push(t);
                }
                Err(e) => {
                    report.results.push((c, ts));
                    error = Some(e);
                    break 'classes;
                }
            }
        }
        report.results.push((c, ts));
    }
    stop.store(true, Ordering::Relaxed);
    let _ = watcher.join();
    {
        let s = lock(&bus);
        report.bus = BusSummary {
            batches: s.batches,
            frames: s.frames,
            duty_frames: s.duty_frames,
            max_step: s.max_step,
            max_step_joint: s.max_step_joint,
            max_step_across_safe: s.max_step_across_safe,
            max_abs: s.max_abs,
            non_finite: s.non_finite,
        };
    }
    drop(b);
    run.signal(libc::SIGINT);
    run.wait_for(Duration::from_secs(20));

    println!("{}", report.markdown());
    if let Some(dir) = &args.out {
        write_out(dir, &report)?;
        eprintln!(
            "fault_timing: wrote {}/fault_timing.md and fault_timing.json",
            dir.display()
        );
    }
    match error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn main() -> ExitCode {
    let result = parse_args().and_then(|a| bench(&a));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fault_timing: {e}");
            ExitCode::FAILURE
        }
    }
}

//! The teacher's suit sent over a transport and timed to the chain:
//! published → `TeacherAngles` published, what `tandem audit --teacher`
//! and bench/src/bin/teacher_transport.rs measure (docs/imu-network.md,
//! "Transport latency").
//!
//! A [`Sender`] sends six-sensor samples the way a suit does over each
//! transport (`sim`: an `ImuSample` straight onto `tandem/imu_raw`, the
//! simulated suit's path; `udp`: one datagram; `ros1`, `ros2`: six
//! `sensor_msgs/Imu`, one per sensor), and [`measure`] paces it at the
//! suit's rate on CLOCK_MONOTONIC, each sample stamped (hub time, ROS
//! header stamp) with its send time as scheduled, on CLOCK_REALTIME, as a
//! hub stamps its sampling instant: a sender woken late still sends a
//! sample of its own period (the ROS assembler numbers samples by their
//! stamps). It reads
//! `tandem/teacher_angles` back and records, per sample, imu-ingest's
//! publish stamp ([`Stage::ImuIngest`], CLOCK_MONOTONIC) minus the
//! CLOCK_MONOTONIC time the sample was handed to the transport. The
//! measuring thread (sender and reader) runs SCHED_FIFO
//! [`MEASURE_PRIORITY`] when the process may, the transports' own threads
//! (ROS 1's runtime, DDS's) under the caller's policy.
//!
//! Matching: the chain numbers samples its own way (the bridge counts from
//! 0 at the first sample it takes, keeping gaps; the ROS assembler numbers
//! a sample by its stamp in sample periods), so `TeacherAngles.seq` is the
//! sender's sequence minus a constant. A [`Handshake`] finds it: pings,
//! 100 ms apart, each answered before the next, until three agree. Then
//! every sample is found by its sequence ([`Ledger`]); a sample whose
//! answer never comes is lost.
use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs, UdpSocket};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use clap::ValueEnum;
use tandem_config::Config;
use tandem_contract::sample::{Header, ImuSample, Stage, TeacherAngles};
use tandem_imu_net::assemble::{period_ns, seq_of_stamp};
use tandem_imu_net::udp::{Datagram, encode};
use tandem_ipc::{Pub, Sub};
use tandem_rt::clock::{Schedule, monotonic_ns, sleep_until_ns};
use tandem_rt::latency::LatencyHistogram;

/// How the teacher's samples reach `tandem/imu_raw`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, ValueEnum)]
pub enum Transport {
    /// An `ImuSample` published on `tandem/imu_raw` (the simulated suit).
    Sim,
    /// The suit's datagram through `tandem-imu-bridge`.
    Udp,
    /// ROS 1 `sensor_msgs/Imu` per sensor through `tandem-imu-bridge`.
    Ros1,
    /// ROS 2 `sensor_msgs/msg/Imu` per sensor (DDS) through `tandem-imu-bridge`.
    Ros2,
}

impl Transport {
    pub const ALL: [Transport; 4] = [
        Transport::Sim,
        Transport::Udp,
        Transport::Ros1,
        Transport::Ros2,
    ];

    /// The `imu.source` of the transport (and its name on the command line).
    pub const fn name(self) -> &'static str {
        match self {
            Transport::Sim => "sim",
            Transport::Udp => "udp",
            Transport::Ros1 => "ros1",
            Transport::Ros2 => "ros2",
        }
    }

    pub fn from_name(s: &str) -> Option<Transport> {
        Transport::ALL.into_iter().find(|t| t.name() == s)
    }

    /// Whether `tandem-imu-bridge` carries it.
    pub const fn bridged(self) -> bool {
        !matches!(self, Transport::Sim)
    }
}

/// Where a transport's samples go, all on this host.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoints {
    /// `[imu.udp] address`.
    pub udp: SocketAddr,
    /// `[imu.ros1] master_uri` (`http://host:port`) and `topic`.
    pub ros1_master: String,
    pub ros1_topic: String,
    /// `[imu.ros2] domain_id`; DDS is kept on 127.0.0.1 (`networks`).
    pub ros2_domain: u16,
}

/// `base` (a tandem config file's text) with `[imu] source` set to
/// `transport` and that transport's section pointed at `e`; checked by the
/// config's own validation. Returns the text and the config.
pub fn config_for(
    base: &str,
    origin: &str,
    transport: Transport,
    e: &Endpoints,
) -> Result<(String, Config), String> {
    let bad = |what: &str| format!("{origin}: {what}; start from deploy/config/tandem.toml");
    let mut doc: toml::Table = base.parse().map_err(|err: toml::de::Error| {
        bad(&format!("not TOML ({})", one_line(&err.to_string())))
    })?;
    let imu = doc
        .entry("imu")
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .ok_or_else(|| bad("`imu` is not a table"))?;
    imu.insert("source".into(), transport.name().into());
    fn section<'t>(
        imu: &'t mut toml::Table,
        name: &str,
        bad: impl Fn(&str) -> String,
    ) -> Result<&'t mut toml::Table, String> {
        imu.entry(name)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| bad(&format!("`imu.{name}` is not a table")))
    }
    match transport {
        Transport::Sim => {}
        Transport::Udp => {
            section(imu, "udp", bad)?.insert("address".into(), e.udp.to_string().into());
        }
        Transport::Ros1 => {
            let s = section(imu, "ros1", bad)?;
            s.insert("master_uri".into(), e.ros1_master.clone().into());
            s.insert("topic".into(), e.ros1_topic.clone().into());
        }
        Transport::Ros2 => {
            let s = section(imu, "ros2", bad)?;
            s.insert("domain_id".into(), i64::from(e.ros2_domain).into());
            s.insert(
                "networks".into(),
                toml::Value::Array(vec!["127.0.0.1".into()]),
            );
        }
    }
    let text = doc.to_string();
    let config = Config::parse(&text, origin).map_err(|err| {
        bad(&format!(
            "the copy for the {} teacher is not a valid config ({})",
            transport.name(),
            one_line(&err.to_string())
        ))
    })?;
    Ok((text, config))
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// One six-sensor sample to send: orientations (w, x, y, z) sensor →
/// world in segment order, bit `s` of `present` = sensor `s` delivered.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub quat: [[f64; 4]; 6],
    pub present: u8,
}

/// The bench's suit: standing still (identity, the standing posture of
/// imu-ingest's mounts) for `standing_s`, then a gentle walk-like swing of
/// both legs in antiphase (0.5 Hz, at most 20° at the hip), faded in over 1 s.
pub fn gentle_pose(t_s: f64, standing_s: f64) -> Pose {
    let mut quat = [[1.0, 0.0, 0.0, 0.0]; 6];
    if t_s > standing_s {
        let u = t_s - standing_s;
        let fade = u.min(1.0);
        for leg in 0..2 {
            let ph = 2.0 * core::f64::consts::PI * 0.5 * u + leg as f64 * core::f64::consts::PI;
            let thigh = fade * 0.35 * ph.sin();
            let shank = thigh - fade * 0.25 * (1.0 - ph.cos());
            let foot = fade * 0.1 * ph.sin();
            for (s, phi) in [thigh, shank, foot].into_iter().enumerate() {
                quat[leg * 3 + s] = [(phi / 2.0).cos(), 0.0, (phi / 2.0).sin(), 0.0];
            }
        }
    }
    Pose {
        quat,
        present: 0x3f,
    }
}

/// Sends the suit's samples over one transport.
pub enum Sender {
    Sim(Box<Pub<ImuSample>>),
    Udp {
        socket: UdpSocket,
        to: SocketAddr,
    },
    Ros1 {
        publisher: Box<tandem_ros1_imu::publish::Ros1Publisher>,
        frame_ids: [String; 6],
    },
    Ros2 {
        publisher: Box<tandem_ros2_imu::publish::Ros2Publisher>,
        frame_ids: [String; 6],
    },
}

/// CLOCK_REALTIME, ns since the Unix epoch (the stamp of a ROS message).
pub fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Sender {
    /// The sender of `transport` to where `config`'s `[imu]` sections point;
    /// `sim` publishes on `ipc`'s installation.
    pub fn open(
        transport: Transport,
        config: &Config,
        ipc: &tandem_ipc::Ipc,
    ) -> Result<Sender, String> {
        let imu = &config.imu;
        let frame_ids = imu.segments.frame_ids.clone();
        Ok(match transport {
            Transport::Sim => Sender::Sim(Box::new(
                ipc.publisher::<ImuSample>(&tandem_contract::topic::IMU_RAW)
                    .map_err(|e| e.to_string())?,
            )),
            Transport::Udp => {
                let to: SocketAddr = imu.udp.address.parse().map_err(|_| {
                    format!(
                        "[imu.udp] address {:?} is not host:port; set it to the bridge's address",
                        imu.udp.address
                    )
                })?;
                let from = if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" };
                let socket = UdpSocket::bind(from).map_err(|e| {
                    format!("cannot open a UDP socket ({e}): raise the file descriptor limit")
                })?;
                Sender::Udp { socket, to }
            }
            Transport::Ros1 => {
                let cfg = tandem_ros1_imu::Ros1Config {
                    master_uri: imu.ros1.master_uri.clone(),
                    topic: imu.ros1.topic.clone(),
                    node_name: String::new(),
                };
                Sender::Ros1 {
                    publisher: Box::new(tandem_ros1_imu::publish::advertise(&cfg)?),
                    frame_ids,
                }
            }
            Transport::Ros2 => {
                let cfg = tandem_ros2_imu::Ros2Config::from_config(&imu.ros2);
                Sender::Ros2 {
                    publisher: Box::new(tandem_ros2_imu::publish::advertise(&cfg)?),
                    frame_ids,
                }
            }
        })
    }

    /// Sends sample `k` (`k` + 1 per sample period) with pose `p`, stamped
    /// `stamp_ns` (CLOCK_REALTIME: the hub time of a datagram, the stamp of
    /// a ROS message); the sequence the chain's input will carry for it
    /// (the sender's own for `sim` and `udp`, the stamp in periods of
    /// `period_ns` for ROS) and the CLOCK_MONOTONIC time it was handed to
    /// the transport. None when nothing went out (a ROS sample without a
    /// sensor present).
    pub fn send(
        &mut self,
        k: u64,
        p: &Pose,
        stamp_ns: u64,
        period_ns: u64,
    ) -> Result<Option<(u64, u64)>, String> {
        let sent_ns = monotonic_ns();
        match self {
            Sender::Sim(publisher) => {
                let s = ImuSample {
                    header: Header::new(0, sent_ns),
                    stamp_ns: sent_ns,
                    seq: k,
                    present: p.present,
                    reserved: [0; 7],
                    quat: p.quat,
                    gyro_rad_s: [[0.0; 3]; 6],
                    accel_m_s2: [[0.0; 3]; 6],
                };
                publisher.publish(s).map_err(|e| e.to_string())?;
                Ok(Some((k, sent_ns)))
            }
            Sender::Udp { socket, to } => {
                let d = Datagram {
                    present: p.present,
                    seq: k,
                    hub_time_ns: stamp_ns,
                    quat: p.quat,
                };
                socket.send_to(&encode(&d), *to).map_err(|e| {
                    format!(
                        "cannot send the suit's datagram to {to} ({e}): check [imu.udp] address"
                    )
                })?;
                Ok(Some((k, sent_ns)))
            }
            Sender::Ros1 {
                publisher,
                frame_ids,
            } => {
                if p.present == 0 {
                    return Ok(None);
                }
                publisher.publish_sample(frame_ids, stamp_ns, &p.quat, p.present)?;
                Ok(Some((seq_of_stamp(stamp_ns, period_ns), sent_ns)))
            }
            Sender::Ros2 {
                publisher,
                frame_ids,
            } => {
                if p.present == 0 {
                    return Ok(None);
                }
                publisher.publish_sample(frame_ids, stamp_ns, &p.quat, p.present)?;
                Ok(Some((seq_of_stamp(stamp_ns, period_ns), sent_ns)))
            }
        }
    }

    /// What the transport says about its peer, for a line when nothing
    /// comes back.
    pub fn peer(&mut self) -> String {
        match self {
            Sender::Sim(_) => "published on tandem/imu_raw".into(),
            Sender::Udp { to, .. } => format!("datagrams sent to {to}"),
            Sender::Ros1 { publisher, .. } => format!(
                "ROS 1 topic {}: {}",
                publisher.topic(),
                if publisher.connected() {
                    "a subscriber connected"
                } else {
                    "no subscriber connected"
                }
            ),
            Sender::Ros2 { publisher, .. } => {
                let n = publisher.matched();
                format!("DDS topic {}: {n} reader(s) matched", publisher.dds_topic())
            }
        }
    }
}

/// How many pings in a row must agree on the sequence offset.
pub const PINGS_AGREEING: u32 = 3;
/// How long a ping waits for its answer before the next one goes.
pub const PING_PERIOD: Duration = Duration::from_millis(100);

/// Finds the constant between the sender's sequence and
/// `TeacherAngles.seq` (see the module's doc).
#[derive(Debug, Clone, Default)]
pub struct Handshake {
    /// The last ping (sender's sequence, send time) and whether it was answered.
    last: Option<(u64, u64, bool)>,
    candidate: Option<u64>,
    agreeing: u32,
}

impl Handshake {
    pub fn ping(&mut self, in_seq: u64, sent_ns: u64) {
        if let Some((_, _, false)) = self.last {
            // The previous ping went unanswered: start over.
            self.agreeing = 0;
            self.candidate = None;
        }
        self.last = Some((in_seq, sent_ns, false));
    }

    /// An answer: `TeacherAngles.seq` published at `ingest_ns`. The offset
    /// (sender's sequence − chain's) once [`PINGS_AGREEING`] pings agree.
    pub fn answer(&mut self, out_seq: u64, ingest_ns: u64) -> Option<u64> {
        let (in_seq, sent_ns, answered) = self.last.as_mut()?;
        if *answered || ingest_ns < *sent_ns {
            return None;
        }
        *answered = true;
        let c = in_seq.wrapping_sub(out_seq);
        if self.candidate == Some(c) {
            self.agreeing += 1;
        } else {
            self.candidate = Some(c);
            self.agreeing = 1;
        }
        (self.agreeing >= PINGS_AGREEING).then_some(c)
    }
}

/// What became of one answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    /// Matched; the latency, ns.
    Matched(u64),
    /// No sample sent in the measurement has its sequence (a ping's late
    /// answer, or a sample counted already).
    Unmatched,
    /// Published before the sample it matches was sent: the offset is wrong.
    Early,
}

/// The samples of a measurement and their answers.
pub struct Ledger {
    offset: u64,
    /// Sent and not answered yet: sender's sequence → send time.
    pending: BTreeMap<u64, u64>,
    pub hist: LatencyHistogram,
    pub sent: u64,
    pub received: u64,
    /// Samples whose sequence another one had already (the chain drops the
    /// second as a duplicate): sent, never answered.
    pub collisions: u64,
    pub unmatched: u64,
    pub early: u64,
    /// Answers whose teacher angles were valid (the calibration accepted).
    pub valid: u64,
}

impl Ledger {
    /// A ledger for the chain's sequence = sender's − `offset`.
    pub fn new(offset: u64) -> Ledger {
        Ledger {
            offset,
            pending: BTreeMap::new(),
            hist: LatencyHistogram::new(),
            sent: 0,
            received: 0,
            collisions: 0,
            unmatched: 0,
            early: 0,
            valid: 0,
        }
    }

    pub fn sent(&mut self, in_seq: u64, sent_ns: u64) {
        self.sent += 1;
        match self.pending.entry(in_seq) {
            std::collections::btree_map::Entry::Vacant(e) => {
                e.insert(sent_ns);
            }
            std::collections::btree_map::Entry::Occupied(_) => self.collisions += 1,
        }
    }

    pub fn received(&mut self, t: &TeacherAngles) -> Answer {
        let in_seq = t.seq.wrapping_add(self.offset);
        let Some(&sent_ns) = self.pending.get(&in_seq) else {
            self.unmatched += 1;
            return Answer::Unmatched;
        };
        let published = t.header.stamps_ns[Stage::ImuIngest as usize];
        if published < sent_ns {
            self.early += 1;
            return Answer::Early;
        }
        self.pending.remove(&in_seq);
        self.received += 1;
        self.valid += u64::from(t.valid != 0);
        let ns = published - sent_ns;
        self.hist.record_ns(ns);
        Answer::Matched(ns)
    }

    /// Samples sent and not answered.
    pub fn lost(&self) -> u64 {
        self.sent - self.received
    }

    /// Samples sent and not answered yet (collisions aside).
    pub fn outstanding(&self) -> usize {
        self.pending.len()
    }
}

/// What one measurement found.
pub struct Measured {
    pub transport: Transport,
    pub ledger: Ledger,
    /// From the first ping to the agreed offset, s.
    pub handshake_s: f64,
    /// Sample periods passed without a sample: the sender woke a whole
    /// period late or more (the sent and the skipped make the duration).
    pub skipped: u64,
    /// Whether the measuring thread ran SCHED_FIFO [`MEASURE_PRIORITY`]
    /// (else SCHED_OTHER: the process may not).
    pub fifo: bool,
}

/// How to measure.
pub struct Plan<'a> {
    pub rate_hz: f64,
    /// The measurement ends after this many seconds, or at `stop`.
    pub duration_s: f64,
    /// Set by another thread to end the measurement early (after the
    /// handshake: it also ends the handshake).
    pub stop: Option<&'a AtomicBool>,
    /// How long the pings may go unanswered.
    pub handshake_timeout: Duration,
    /// The pose of the pings (the suit standing).
    pub ping: Pose,
    /// The pose at `t` s into the measurement; None: no sample due.
    pub pose: &'a mut dyn FnMut(f64) -> Option<Pose>,
}

/// How long after the last sample its answers may come.
const DRAIN: Duration = Duration::from_millis(500);
/// How often the answers are read between samples, ns (`tandem/teacher_angles`
/// queues 4 per subscriber).
const DRAIN_EVERY_NS: u64 = 1_000_000;

/// The SCHED_FIFO priority of the measuring thread, when the process may
/// have it: below every service of the pipeline (imu-ingest 80), above
/// the host's other work, so that the host's load delays the sender no more
/// than it would a hub on its own machine, and the answers are read in time.
pub const MEASURE_PRIORITY: i32 = 50;

/// The calling thread under SCHED_FIFO [`MEASURE_PRIORITY`] until dropped
/// (then SCHED_OTHER again: threads it starts later inherit its policy).
struct Fifo {
    raised: bool,
}

impl Fifo {
    fn raise() -> Fifo {
        let param = libc::sched_param {
            sched_priority: MEASURE_PRIORITY,
        };
        // SAFETY: pid 0 is the calling thread; param is a valid sched_param.
        let raised = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
        Fifo { raised }
    }
}

impl Drop for Fifo {
    fn drop(&mut self) {
        if self.raised {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `raise`; back to the default policy.
            unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
        }
    }
}

fn stopped(stop: Option<&AtomicBool>) -> bool {
    stop.is_some_and(|s| s.load(Ordering::Relaxed))
}

/// The first CLOCK_MONOTONIC time after `after_ns` at which CLOCK_REALTIME
/// is `margin_ns` past a multiple of `period_ns`, given CLOCK_REALTIME −
/// CLOCK_MONOTONIC = `offset_ns`: a schedule started there stamps its
/// samples (their scheduled times on CLOCK_REALTIME) well inside their own
/// periods, so that ROS's sequence (the stamp in periods, rounded) is the
/// schedule's tick.
pub fn aligned_start(after_ns: u64, offset_ns: u64, period_ns: u64, margin_ns: u64) -> u64 {
    let p = period_ns.max(1);
    let wall = after_ns + offset_ns;
    let next = (wall / p + 1) * p + margin_ns % p;
    next - offset_ns
}

/// Pings until the offset is agreed, then `plan.duration_s` of samples at
/// `plan.rate_hz`, each matched with its answer on `answers`.
pub fn measure(
    transport: Transport,
    sender: &mut Sender,
    answers: &Sub<TeacherAngles>,
    plan: Plan<'_>,
) -> Result<Measured, String> {
    let period = period_ns(plan.rate_hz);
    // The transport's own threads were started by `sender`'s opening, under
    // the caller's policy: only this thread is raised.
    let fifo = Fifo::raise();
    let started = Instant::now();
    let mut shake = Handshake::default();
    let mut k = 0u64;
    let offset = 'found: loop {
        if stopped(plan.stop) {
            return Err(format!(
                "the {} teacher was stopped before any TeacherAngles came back ({})",
                transport.name(),
                sender.peer()
            ));
        }
        if started.elapsed() > plan.handshake_timeout {
            return Err(format!(
                "no TeacherAngles came back within {} s of the first {} sample ({}): check the output of tandem-imu-bridge and tandem-imu-ingest",
                plan.handshake_timeout.as_secs(),
                transport.name(),
                sender.peer()
            ));
        }
        if let Some((in_seq, sent_ns)) = sender.send(k, &plan.ping, realtime_ns(), period)? {
            shake.ping(in_seq, sent_ns);
        }
        k += 1;
        let until = Instant::now() + PING_PERIOD;
        while Instant::now() < until {
            while let Some(t) = answers.next() {
                if let Some(off) =
                    shake.answer(t.seq, t.header.stamps_ns[Stage::ImuIngest as usize])
                {
                    break 'found off;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // Whole periods pass between pings: the next sequence follows the clock.
        k += PING_PERIOD.as_nanos() as u64 / period;
    };
    let handshake_s = started.elapsed().as_secs_f64();

    let mut ledger = Ledger::new(offset);
    let offset_rt = realtime_ns().saturating_sub(monotonic_ns());
    // Two periods after the last ping at least: a sample stamped within
    // half a period of the ping's would be taken for a late message of it.
    let start = aligned_start(monotonic_ns() + 2 * period, offset_rt, period, period / 20);
    let mut schedule = Schedule::new(start, period);
    let ticks = (plan.duration_s * plan.rate_hz).round() as u64;
    let mut skipped = 0;
    let base = k + 1;
    let drain = |ledger: &mut Ledger| {
        while let Some(t) = answers.next() {
            ledger.received(&t);
        }
    };
    // The next period due: those a late wake-up passed are skipped.
    let mut due = 0;
    loop {
        // Until it is due the answers are read every DRAIN_EVERY: a burst
        // (the bridge catching up) must not overflow the subscriber's queue.
        let tick_ns = start + due * period;
        loop {
            let now = monotonic_ns();
            if now >= tick_ns {
                break;
            }
            sleep_until_ns(tick_ns.min(now + DRAIN_EVERY_NS));
            drain(&mut ledger);
        }
        let wake = schedule.woke(monotonic_ns());
        if stopped(plan.stop) {
            break;
        }
        skipped += wake.tick.min(ticks) - due;
        if wake.tick >= ticks {
            break;
        }
        due = wake.tick + 1;
        let t_s = (wake.tick + 1) as f64 / plan.rate_hz;
        if let Some(pose) = (plan.pose)(t_s)
            && let Some((in_seq, sent_ns)) = sender.send(
                base + wake.tick,
                &pose,
                wake.scheduled_ns + offset_rt,
                period,
            )?
        {
            ledger.sent(in_seq, sent_ns);
        }
        drain(&mut ledger);
    }
    let until = Instant::now() + DRAIN;
    while ledger.outstanding() > 0 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(2));
        drain(&mut ledger);
    }
    if ledger.early > ledger.sent / 100 + 1 {
        return Err(format!(
            "{} of {} {} samples were answered before they were sent: the sequence offset is wrong; rerun",
            ledger.early,
            ledger.sent,
            transport.name()
        ));
    }
    Ok(Measured {
        transport,
        ledger,
        handshake_s,
        skipped,
        fifo: fifo.raised,
    })
}

/// A measurement on a thread of its own (the audit's teacher): its ports
/// are open when [`TeacherThread::start`] returns, it pings until the
/// pipeline answers and measures until [`TeacherThread::stop`] (or
/// `duration_s`).
pub struct TeacherThread {
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<Measured, String>>>,
}

/// What the thread sends: the pose at a time (s), and the pings' pose.
pub struct Suit {
    pub ping: Pose,
    pub pose: Box<dyn FnMut(f64) -> Option<Pose> + Send>,
}

impl TeacherThread {
    /// Opens, on the iceoryx2 installation with `prefix`, a subscriber of
    /// `tandem/teacher_angles` and the sender of `transport` to where
    /// `config` points, then measures in the background.
    pub fn start(
        transport: Transport,
        config: Config,
        prefix: String,
        duration_s: f64,
        handshake_timeout: Duration,
        mut suit: Suit,
    ) -> Result<TeacherThread, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let flag = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("teacher".into())
            .spawn(move || {
                let opened = (|| -> Result<_, String> {
                    let c = tandem_ipc::config_with_prefix(&prefix).map_err(|e| e.to_string())?;
                    let ipc = tandem_ipc::Ipc::with_config("audit-teacher", &c)
                        .map_err(|e| e.to_string())?;
                    let answers = ipc
                        .subscriber::<TeacherAngles>(&tandem_contract::topic::TEACHER_ANGLES)
                        .map_err(|e| e.to_string())?;
                    let sender = Sender::open(transport, &config, &ipc)?;
                    Ok((ipc, answers, sender))
                })();
                let (_ipc, answers, mut sender) = match opened {
                    Ok(parts) => {
                        let _ = ready_tx.send(Ok(()));
                        parts
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.clone()));
                        return Err(e);
                    }
                };
                measure(
                    transport,
                    &mut sender,
                    &answers,
                    Plan {
                        rate_hz: config.imu.rate_hz,
                        duration_s,
                        stop: Some(&flag),
                        handshake_timeout,
                        ping: suit.ping,
                        pose: &mut *suit.pose,
                    },
                )
            })
            .map_err(|e| {
                format!("cannot start the teacher's thread ({e}): raise the process's thread limit")
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(TeacherThread {
                stop,
                handle: Some(handle),
            }),
            Ok(Err(e)) => {
                let _ = handle.join();
                Err(e)
            }
            Err(_) => {
                let _ = handle.join();
                Err("the teacher's thread ended while starting: see the panic above".into())
            }
        }
    }

    /// Ends the measurement (its last answers are still awaited).
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }

    /// Stops and waits for the measurement.
    pub fn join(mut self) -> Result<Measured, String> {
        self.stop();
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            _ => Err("the teacher's thread panicked: see the panic above".into()),
        }
    }
}

impl Drop for TeacherThread {
    fn drop(&mut self) {
        self.stop();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Whether `roscore` is installed here.
pub fn have_roscore() -> bool {
    Command::new("sh")
        .args(["-c", "command -v roscore >/dev/null 2>&1"])
        .status()
        .is_ok_and(|s| s.success())
}

/// Debian's `roscore -p PORT` on a free port of this host, its logs in
/// `dir`; stopped with what it started (rosmaster, rosout) on drop.
pub struct Roscore {
    child: Child,
    pub uri: String,
}

impl Roscore {
    /// Starts it and waits until its master listens (at most 30 s).
    pub fn start(dir: &Path) -> Result<Roscore, String> {
        let port = TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| format!("no free TCP port for roscore ({e}): free one"))?
            .port();
        std::fs::create_dir_all(dir.join("log")).map_err(|e| {
            format!(
                "cannot create {} ({e}): give a writable directory",
                dir.display()
            )
        })?;
        let log = std::fs::File::create(dir.join("roscore.log")).map_err(|e| {
            format!(
                "cannot write {}/roscore.log ({e}): give a writable directory",
                dir.display()
            )
        })?;
        let log2 = log.try_clone().map_err(|e| e.to_string())?;
        let uri = format!("http://127.0.0.1:{port}");
        let child = Command::new("roscore")
            .args(["-p", &port.to_string()])
            .env("ROS_MASTER_URI", &uri)
            .env("ROS_HOME", dir)
            .env("ROS_LOG_DIR", dir.join("log"))
            .env("ROS_IP", "127.0.0.1")
            .env_remove("ROS_HOSTNAME")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2)
            .process_group(0)
            .spawn()
            .map_err(|e| format!("cannot start roscore ({e}): apt-get install -y ros-core"))?;
        let mut core = Roscore { child, uri };
        let until = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            if Instant::now() > until || matches!(core.child.try_wait(), Ok(Some(_))) {
                return Err(format!(
                    "roscore -p {port} did not listen within 30 s: see {}/roscore.log",
                    dir.display()
                ));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(core)
    }
}

impl Drop for Roscore {
    fn drop(&mut self) {
        let group = self.child.id() as libc::pid_t;
        // SAFETY: signalling the process group our own child leads (not reaped yet).
        unsafe { libc::kill(-group, libc::SIGINT) };
        let until = Instant::now() + Duration::from_secs(5);
        while Instant::now() < until && !matches!(self.child.try_wait(), Ok(Some(_))) {
            std::thread::sleep(Duration::from_millis(20));
        }
        // SAFETY: as above; whatever is left of the group goes now.
        unsafe { libc::kill(-group, libc::SIGKILL) };
        let _ = self.child.wait();
    }
}

/// Whether the ROS master at `uri` (`http://host:port`) accepts a
/// connection within 2 s.
pub fn master_reachable(uri: &str) -> bool {
    let Some(hp) = tandem_supervisor::doctor::master_host_port(uri) else {
        return false;
    };
    hp.to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .is_some_and(|a| TcpStream::connect_timeout(&a, Duration::from_secs(2)).is_ok())
}

/// A UDP port of this host nobody listens on now.
pub fn free_udp_port() -> Result<u16, String> {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .map_err(|e| format!("no free UDP port ({e}): free one"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answer(seq: u64, published_ns: u64, valid: u8) -> TeacherAngles {
        let mut h = Header::new(0, 0);
        h.stamp(Stage::ImuIngest, published_ns);
        TeacherAngles {
            header: h,
            theta_rad: [0.0; 6],
            sample_ns: 0,
            seq,
            valid,
            imu_present: 0x3f,
            reserved: [0; 6],
        }
    }

    #[test]
    fn the_offset_is_agreed_by_three_answered_pings_in_a_row() {
        let mut h = Handshake::default();
        assert_eq!(h.answer(0, 10), None, "no ping yet");
        h.ping(100, 1_000);
        assert_eq!(h.answer(3, 900), None, "published before the ping");
        assert_eq!(h.answer(5, 1_100), None);
        assert_eq!(h.answer(6, 1_200), None, "one answer per ping");
        h.ping(120, 2_000);
        assert_eq!(h.answer(25, 2_100), None);
        // Unanswered: the count starts over.
        h.ping(140, 3_000);
        h.ping(160, 4_000);
        assert_eq!(h.answer(65, 4_100), None);
        h.ping(180, 5_000);
        assert_eq!(h.answer(85, 5_100), None);
        h.ping(200, 6_000);
        assert_eq!(h.answer(105, 6_100), Some(95));
        // A disagreeing answer restarts the agreement from itself:
        // offsets 95, 114, then 115 three times.
        let mut h = Handshake::default();
        for (i, out) in [5u64, 6, 25, 45].into_iter().enumerate() {
            h.ping(100 + 20 * i as u64, 1_000 * (i as u64 + 1));
            assert_eq!(h.answer(out, 1_000 * (i as u64 + 1) + 50), None);
        }
        h.ping(180, 9_000);
        assert_eq!(h.answer(65, 9_050), Some(115));
    }

    #[test]
    fn samples_are_matched_by_sequence_and_the_rest_counted() {
        let mut l = Ledger::new(1_000);
        for k in 0..5u64 {
            l.sent(1_000 + k, 10_000 * k);
        }
        l.sent(1_004, 50_000); // a collision: the chain drops the second
        assert_eq!(l.received(&answer(0, 2_000, 0)), Answer::Matched(2_000));
        assert_eq!(l.received(&answer(1, 13_000, 1)), Answer::Matched(3_000));
        assert_eq!(l.received(&answer(1, 14_000, 1)), Answer::Unmatched, "once");
        assert_eq!(l.received(&answer(3, 29_000, 1)), Answer::Early);
        assert_eq!(l.received(&answer(3, 31_000, 1)), Answer::Matched(1_000));
        assert_eq!(l.received(&answer(99, 1, 1)), Answer::Unmatched);
        assert_eq!((l.sent, l.received, l.lost()), (6, 3, 3));
        assert_eq!((l.collisions, l.unmatched, l.early, l.valid), (1, 2, 1, 2));
        assert_eq!(l.outstanding(), 2, "samples 2 and 4");
        let p = l.hist.percentiles();
        assert_eq!(p.count, 3);
        assert!((p.max_us - 3.0).abs() < 0.01, "{p:?}");
    }

    #[test]
    fn an_aligned_start_puts_the_wall_clock_just_past_a_period() {
        let p = 5_000_000;
        let offset = 1_700_000_000_123_456_789;
        let t = aligned_start(10_000_000_000, offset, p, 250_000);
        assert!(t > 10_000_000_000 && t <= 10_000_000_000 + p);
        assert_eq!((t + offset) % p, 250_000);
        // A stamp up to half a period minus the margin late keeps its period.
        let k = seq_of_stamp(t + offset, p);
        assert_eq!(seq_of_stamp(t + offset + p / 2 - 250_001, p), k);
        assert_eq!(seq_of_stamp(t + offset + p / 2 - 250_000, p), k + 1);
    }

    #[test]
    fn the_bench_pose_stands_then_moves_gently() {
        let still = gentle_pose(1.9, 2.0);
        assert_eq!(still.quat, [[1.0, 0.0, 0.0, 0.0]; 6]);
        assert_eq!(still.present, 0x3f);
        let mut max_hip: f64 = 0.0;
        for i in 0..2000 {
            let p = gentle_pose(2.0 + i as f64 * 0.005, 2.0);
            for q in p.quat {
                let n: f64 = q.iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-12, "unit quaternions");
            }
            let hip = 2.0 * p.quat[0][2].atan2(p.quat[0][0]);
            max_hip = max_hip.max(hip.abs());
        }
        assert!(max_hip > 0.3 && max_hip <= 0.35 + 1e-9, "{max_hip}");
    }

    fn endpoints() -> Endpoints {
        Endpoints {
            udp: "127.0.0.1:47001".parse().unwrap(),
            ros1_master: "http://127.0.0.1:47002".into(),
            ros1_topic: "tandem_bench/mcs_imu".into(),
            ros2_domain: 77,
        }
    }

    #[test]
    fn the_config_copy_points_each_transport_at_its_endpoint() {
        let base = tandem_config::EMBEDDED_DEFAULT;
        let e = endpoints();
        let (_, c) = config_for(base, "t.toml", Transport::Udp, &e).unwrap();
        assert_eq!(c.imu.source, tandem_config::ImuSourceKind::Udp);
        assert_eq!(c.imu.udp.address, "127.0.0.1:47001");
        let (_, c) = config_for(base, "t.toml", Transport::Ros1, &e).unwrap();
        assert_eq!(c.imu.source, tandem_config::ImuSourceKind::Ros1);
        assert_eq!(c.imu.ros1.master_uri, "http://127.0.0.1:47002");
        assert_eq!(c.imu.ros1.topic, "tandem_bench/mcs_imu");
        let (text, c) = config_for(base, "t.toml", Transport::Ros2, &e).unwrap();
        assert_eq!(c.imu.source, tandem_config::ImuSourceKind::Ros2);
        assert_eq!(
            (c.imu.ros2.domain_id, c.imu.ros2.networks.clone()),
            (77, vec!["127.0.0.1".to_string()])
        );
        // Everything else as in the base.
        let b = Config::parse(base, "base").unwrap();
        assert_eq!(c.realtime.services.len(), b.realtime.services.len());
        assert_eq!(c.imu.rate_hz, b.imu.rate_hz);
        assert!(Config::parse(&text, "again").is_ok());
        let (_, c) = config_for(base, "t.toml", Transport::Sim, &e).unwrap();
        assert_eq!(c.imu.source, tandem_config::ImuSourceKind::Sim);
        let err = config_for("[imu", "bad.toml", Transport::Udp, &e).unwrap_err();
        assert!(
            err.starts_with("bad.toml: not TOML") && !err.contains('\n'),
            "{err}"
        );
    }

    #[test]
    fn a_udp_sample_is_the_datagram_the_bridge_parses() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut s = Sender::Udp {
            socket: UdpSocket::bind("127.0.0.1:0").unwrap(),
            to: rx.local_addr().unwrap(),
        };
        let p = gentle_pose(3.0, 2.0);
        let before = monotonic_ns();
        let stamp = realtime_ns();
        let (seq, sent) = s.send(42, &p, stamp, 5_000_000).unwrap().unwrap();
        assert_eq!(seq, 42);
        assert!(sent >= before);
        let mut buf = [0u8; 512];
        let n = rx.recv(&mut buf).unwrap();
        let d = tandem_imu_net::udp::parse(&buf[..n]).unwrap();
        assert_eq!((d.seq, d.present, d.quat), (42, 0x3f, p.quat));
        assert!(
            d.hub_time_ns > 1_600_000_000_000_000_000,
            "on the Unix epoch"
        );
    }
}

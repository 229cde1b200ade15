//! The teacher's IMU suit over ROS 2, without a ROS install.
//!
//! A ROS 2 driver of the suit publishes every sensor as
//! `sensor_msgs/msg/Imu` on one topic (default `mcs_imu`), the sensor told
//! apart by `header.frame_id` (`imu_0` … `imu_5`), 200 Hz per sensor. ROS 2
//! is DDS underneath: the ROS topic `mcs_imu` is the DDS topic `rt/mcs_imu`
//! of type `sensor_msgs::msg::dds_::Imu_`, its samples plain CDR (XCDR1).
//! [`subscribe`] joins the DDS domain with RustDDS, reads that topic on a
//! thread of its own (non-realtime) and hands each sample to the caller's
//! closure as an [`ImuMessage`].
//!
//! Matching a ROS 2 publisher: the domain is the driver's `ROS_DOMAIN_ID`;
//! a [`Reliability::BestEffort`] reader matches every publisher, a
//! [`Reliability::Reliable`] one only reliable publishers (ROS's
//! `SensorDataQoS` is best effort). All six sensors share one topic, so
//! `depth` is per topic, not per sensor: keep it well above six.
//!
//! What is and is not checked against the publisher:
//! - The sample encoding is plain CDR (XCDR1, little or big endian), which
//!   every ROS 2 rmw sends. A DDS writer that offers only XCDR2 does not
//!   match, and nothing reports it: [`Ros2Subscription::participants_seen`]
//!   counts it while no message arrives.
//! - Matching is by DDS topic and type name. ROS 2 Jazzy's type hash (the
//!   `typehash=RIHS01_…` of a writer's USER_DATA) is neither read nor
//!   sent; a sample that does not decode as `sensor_msgs/msg/Imu` is
//!   counted in [`Ros2Subscription::errors`] and skipped.
//! - The reader is a DDS participant, not a ROS node (no
//!   `ros_discovery_info`): `ros2 node list` does not show it.

pub mod msg;
pub mod probe;
pub mod publish;

use std::net::IpAddr;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use rustdds::mio1::{Events, Interest, Poll, Token, Waker};
use rustdds::no_key::DataReader;
use rustdds::policy::{self, History};
use rustdds::{
    CDRDeserializerAdapter, DataReaderStatus, DomainParticipant, DomainParticipantBuilder,
    QosPolicyBuilder, ReadCondition, StatusEvented, TopicKind,
};
pub use tandem_imu_net::ImuMessage;

/// The DDS type name of `sensor_msgs/msg/Imu`.
pub const IMU_TYPE_NAME: &str = "sensor_msgs::msg::dds_::Imu_";

/// The largest ROS domain id with the default port mapping (ROS_DOMAIN_ID).
pub const MAX_DOMAIN_ID: u16 = 232;

/// The reader's reliability (DDS RELIABILITY QoS).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// Matches best-effort and reliable publishers; lost samples stay lost.
    BestEffort,
    /// Matches only reliable publishers; lost samples are resent.
    Reliable,
}

/// Where and how to subscribe.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Config {
    /// The driver's ROS_DOMAIN_ID, 0–232.
    pub domain_id: u16,
    /// The ROS topic name, e.g. `mcs_imu` or `/suit/mcs_imu` (DDS: `rt/…`).
    pub topic: String,
    pub reliability: Reliability,
    /// Samples the reader keeps for this thread to take (KEEP_LAST depth),
    /// for all sensors together; at least 1.
    pub depth: u32,
    /// The local addresses DDS may use (discovery, multicast, advertised
    /// locators); empty: every interface. `127.0.0.1` keeps it on this host.
    pub networks: Vec<IpAddr>,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Ros2Config {
            domain_id: 0,
            topic: "mcs_imu".to_string(),
            reliability: Reliability::BestEffort,
            depth: 64,
            networks: Vec::new(),
        }
    }
}

impl Ros2Config {
    /// The config's `[imu.ros2]` (its addresses were validated when the
    /// config was loaded).
    pub fn from_config(r: &tandem_config::ImuRos2) -> Ros2Config {
        Ros2Config {
            domain_id: r.domain_id,
            topic: r.topic.clone(),
            reliability: match r.reliability {
                tandem_config::Ros2Reliability::BestEffort => Reliability::BestEffort,
                tandem_config::Ros2Reliability::Reliable => Reliability::Reliable,
            },
            depth: r.depth,
            networks: r.networks.iter().filter_map(|a| a.parse().ok()).collect(),
        }
    }

    /// The DDS topic name of [`Ros2Config::topic`] (`mcs_imu` → `rt/mcs_imu`).
    pub fn dds_topic(&self) -> Result<String, String> {
        let name = self.topic.trim_start_matches('/');
        let valid = !name.is_empty()
            && !name.ends_with('/')
            && !name.contains("//")
            && !name.starts_with(|c: char| c.is_ascii_digit())
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/');
        if valid {
            Ok(format!("rt/{name}"))
        } else {
            Err(format!(
                "ROS 2 topic {:?} is not a valid ROS name: use letters, digits, '_' and '/' (e.g. \"mcs_imu\")",
                self.topic
            ))
        }
    }
}

/// A running subscription: its DDS participant and reader thread. Dropping
/// it stops the thread and leaves the domain.
pub struct Ros2Subscription {
    shared: Arc<Shared>,
    waker: Arc<Waker>,
    thread: Option<JoinHandle<()>>,
    participant: DomainParticipant,
    dds_topic: String,
}

struct Shared {
    stop: AtomicBool,
    errors: AtomicU64,
    last_error: Mutex<Option<String>>,
}

impl Shared {
    fn error(&self, e: String) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut last) = self.last_error.lock() {
            *last = Some(e);
        }
    }
}

impl Ros2Subscription {
    /// Errors since the start: samples that did not decode as
    /// `sensor_msgs/msg/Imu`, publishers whose QoS does not match, samples
    /// DDS reported lost, a handler that panicked.
    pub fn errors(&self) -> u64 {
        self.shared.errors.load(Ordering::Relaxed)
    }

    /// The latest of [`Ros2Subscription::errors`], one line: problem and fix.
    pub fn last_error(&self) -> Option<String> {
        self.shared.last_error.lock().ok().and_then(|e| e.clone())
    }

    /// Other DDS participants that discovery currently knows with a writer
    /// on the topic (whether or not its QoS and type match).
    pub fn participants_seen(&self) -> usize {
        let mut prefixes: Vec<_> = self
            .participant
            .discovered_writers()
            .into_iter()
            .filter(|w| w.publication_topic_data.topic_name == self.dds_topic)
            .map(|w| w.writer_proxy.remote_writer_guid.prefix)
            .collect();
        prefixes.sort();
        prefixes.dedup();
        prefixes.len()
    }

    /// The DDS topic read, e.g. `rt/mcs_imu`.
    pub fn dds_topic(&self) -> &str {
        &self.dds_topic
    }
}

impl Drop for Ros2Subscription {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        let _ = self.waker.wake();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

const DATA: Token = Token(0);
const STATUS: Token = Token(1);
const WAKE: Token = Token(2);

type ImuReader = DataReader<msg::Imu, CDRDeserializerAdapter<msg::Imu>>;

/// A participant in the config's domain with the suit's topic: what the
/// reader ([`subscribe`]) and the writer ([`publish::advertise`]) share, so
/// that their QoS match.
pub(crate) struct Joined {
    pub participant: DomainParticipant,
    pub topic: rustdds::Topic,
    pub qos: rustdds::QosPolicies,
    pub dds_topic: String,
}

impl Joined {
    /// Joins `cfg.domain_id` (only on `cfg.networks` when given) and makes
    /// the topic `rt/<topic>` of [`IMU_TYPE_NAME`] with the config's
    /// reliability, KEEP_LAST `depth` and volatile durability; `peer` names
    /// the other side in the domain id's fix ("suit driver's", "subscriber's").
    pub(crate) fn new(cfg: &Ros2Config, peer: &str) -> Result<Joined, String> {
        let dds_topic = cfg.dds_topic()?;
        if cfg.domain_id > MAX_DOMAIN_ID {
            return Err(format!(
                "ROS 2 domain id {} is out of range: set it to the {peer} ROS_DOMAIN_ID (0–{MAX_DOMAIN_ID})",
                cfg.domain_id
            ));
        }
        if cfg.depth == 0 || cfg.depth > i32::MAX as u32 {
            return Err(format!(
                "ROS 2 depth {} is out of range: set it to at least 1 (e.g. 64: six sensors share the topic)",
                cfg.depth
            ));
        }
        let mut builder = DomainParticipantBuilder::new(cfg.domain_id);
        if !cfg.networks.is_empty() {
            builder = builder.with_only_networks(cfg.networks.iter().copied());
        }
        let participant = builder.build().map_err(|e| {
            format!(
                "cannot join DDS domain {} ({e}): check that the network addresses {:?} are this host's and that UDP ports 7400+ are free",
                cfg.domain_id, cfg.networks
            )
        })?;
        let qos = QosPolicyBuilder::new()
            .reliability(match cfg.reliability {
                Reliability::BestEffort => policy::Reliability::BestEffort,
                Reliability::Reliable => policy::Reliability::Reliable {
                    max_blocking_time: rustdds::Duration::ZERO,
                },
            })
            .history(History::KeepLast {
                depth: cfg.depth as i32,
            })
            .durability(policy::Durability::Volatile)
            .build();
        let topic = participant
            .create_topic(
                dds_topic.clone(),
                IMU_TYPE_NAME.to_string(),
                &qos,
                TopicKind::NoKey,
            )
            .map_err(|e| dds_fail(&dds_topic, "topic", &e))?;
        Ok(Joined {
            participant,
            topic,
            qos,
            dds_topic,
        })
    }
}

/// The one line of an internal DDS failure creating `what` for `dds_topic`.
pub(crate) fn dds_fail(dds_topic: &str, what: &str, e: &dyn std::fmt::Display) -> String {
    format!(
        "cannot create the DDS {what} for {dds_topic} ({e}): an internal DDS failure; restart the process"
    )
}

/// Joins DDS domain `cfg.domain_id` and calls `on_message` (on the
/// subscription's own thread) for every `sensor_msgs/msg/Imu` received on
/// `cfg.topic`, until the returned subscription is dropped.
pub fn subscribe(
    cfg: &Ros2Config,
    on_message: impl FnMut(ImuMessage) + Send + 'static,
) -> Result<Ros2Subscription, String> {
    let Joined {
        participant,
        topic,
        qos,
        dds_topic,
    } = Joined::new(cfg, "suit driver's")?;
    let dds_fail = |what: &str, e: &dyn std::fmt::Display| dds_fail(&dds_topic, what, e);
    let subscriber = participant
        .create_subscriber(&qos)
        .map_err(|e| dds_fail("subscriber", &e))?;
    let mut reader: ImuReader = subscriber
        .create_datareader_no_key_cdr(&topic, Some(qos))
        .map_err(|e| dds_fail("reader", &e))?;

    let poll = Poll::new().map_err(|e| dds_fail("poller", &e))?;
    let waker = Arc::new(Waker::new(poll.registry(), WAKE).map_err(|e| dds_fail("waker", &e))?);
    poll.registry()
        .register(&mut reader, DATA, Interest::READABLE)
        .map_err(|e| dds_fail("reader's readiness", &e))?;
    poll.registry()
        .register(reader.as_status_source_mio1(), STATUS, Interest::READABLE)
        .map_err(|e| dds_fail("reader's status", &e))?;

    let shared = Arc::new(Shared {
        stop: AtomicBool::new(false),
        errors: AtomicU64::new(0),
        last_error: Mutex::new(None),
    });
    let worker = Worker {
        shared: Arc::clone(&shared),
        poll,
        reader,
        dds_topic: dds_topic.clone(),
        reliability: cfg.reliability,
    };
    let thread = std::thread::Builder::new()
        .name("ros2-imu".to_string())
        .spawn(move || worker.run(on_message))
        .map_err(|e| format!("cannot start the ROS 2 reader thread ({e}): the process is out of threads or memory; raise its limits"))?;
    // The reader holds handles of its own to its topic and subscriber.
    drop((topic, subscriber));
    Ok(Ros2Subscription {
        shared,
        waker,
        thread: Some(thread),
        participant,
        dds_topic,
    })
}

struct Worker {
    shared: Arc<Shared>,
    poll: Poll,
    reader: ImuReader,
    dds_topic: String,
    reliability: Reliability,
}

impl Worker {
    fn run(mut self, mut on_message: impl FnMut(ImuMessage)) {
        let mut events = Events::with_capacity(16);
        while !self.shared.stop.load(Ordering::SeqCst) {
            let waited = self
                .poll
                .poll(&mut events, Some(Duration::from_millis(200)));
            if let Err(e) = waited
                && e.kind() != std::io::ErrorKind::Interrupted
            {
                self.shared.error(format!(
                    "ROS 2 reader of {} stopped: waiting for data failed ({e}); restart the subscription",
                    self.dds_topic
                ));
                return;
            }
            if self.shared.stop.load(Ordering::SeqCst) {
                return;
            }
            // Drained every wake-up, readiness or timeout: a notification
            // folded into one already taken costs nothing.
            if !self.take_all(&mut on_message) {
                return;
            }
            self.statuses();
        }
    }

    /// Takes every sample there is; false when the handler panicked.
    fn take_all(&mut self, on_message: &mut impl FnMut(ImuMessage)) -> bool {
        let mut failures = 0;
        loop {
            match self.reader.take(64, ReadCondition::any()) {
                Ok(samples) if samples.is_empty() => return true,
                Ok(samples) => {
                    let recv_ns = monotonic_ns();
                    for s in samples {
                        let m = s.into_value().into_message(recv_ns);
                        if catch_unwind(AssertUnwindSafe(|| on_message(m))).is_err() {
                            self.shared.error(format!(
                                "ROS 2 reader of {} stopped: the message handler panicked; fix the handler and subscribe again",
                                self.dds_topic
                            ));
                            return false;
                        }
                    }
                }
                Err(e) => {
                    // The reader skips the sample it could not decode.
                    self.shared.error(format!(
                        "a sample on {} is not a sensor_msgs/msg/Imu in plain CDR ({e}): publish {IMU_TYPE_NAME} with XCDR1 (ROS 2's default)",
                        self.dds_topic
                    ));
                    failures += 1;
                    if failures > 64 {
                        return true;
                    }
                }
            }
        }
    }

    fn statuses(&mut self) {
        while let Some(status) = self.reader.try_recv_status() {
            match status {
                DataReaderStatus::RequestedIncompatibleQos { last_policy_id, .. } => {
                    let fix = match (last_policy_id, self.reliability) {
                        (rustdds::qos::QosPolicyId::Reliability, Reliability::Reliable) => {
                            "the publisher is best effort; set reliability = BestEffort"
                        }
                        _ => "make the reader's QoS match the publisher's (`ros2 topic info -v` shows it)",
                    };
                    self.shared.error(format!(
                        "a publisher on {} does not match this reader's QoS ({last_policy_id:?}): {fix}",
                        self.dds_topic
                    ));
                }
                DataReaderStatus::SampleLost { count } => self.shared.error(format!(
                    "{} samples on {} were lost in transit: check the network, or use reliability = Reliable with a reliable publisher",
                    count.count_change(),
                    self.dds_topic
                )),
                _ => {}
            }
        }
    }
}

/// CLOCK_MONOTONIC, ns.
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid out-pointer; CLOCK_MONOTONIC is always present.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configs_ros2_section_becomes_the_readers_and_writers_config() {
        let mut r = tandem_config::Config::embedded().imu.ros2;
        r.domain_id = 17;
        r.topic = "suit/mcs_imu".into();
        r.reliability = tandem_config::Ros2Reliability::Reliable;
        r.depth = 12;
        r.networks = vec!["127.0.0.1".into(), "::1".into()];
        let c = Ros2Config::from_config(&r);
        assert_eq!(
            c,
            Ros2Config {
                domain_id: 17,
                topic: "suit/mcs_imu".into(),
                reliability: Reliability::Reliable,
                depth: 12,
                networks: vec!["127.0.0.1".parse().unwrap(), "::1".parse().unwrap()],
            }
        );
        assert_eq!(c.dds_topic().unwrap(), "rt/suit/mcs_imu");
        let d = Ros2Config::from_config(&tandem_config::Config::embedded().imu.ros2);
        assert_eq!(d, Ros2Config::default(), "the defaults agree");
    }
}

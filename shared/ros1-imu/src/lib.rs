//! The teacher's IMU suit over ROS 1: a native subscriber in Rust.
//!
//! The suit's driver publishes every sensor as `sensor_msgs/Imu` on one
//! topic (default `mcs_imu`), the sensor told apart by `header.frame_id`
//! (`imu_0` … `imu_5`), 200 Hz per sensor. [`subscribe`] registers a ROS 1
//! node with the master (XML-RPC), connects to each publisher over TCPROS
//! and hands every message, as an [`ImuMessage`], to the caller's callback.
//! No ROS install is needed to build or to run it, only a reachable master.
//!
//! The API is synchronous. The async runtime lives on one thread of this
//! crate (`ros1-imu`), which runs under `SCHED_OTHER` whatever the policy
//! of the thread that called [`subscribe`]: the callback runs there, never
//! on a realtime thread, and should only hand the message on (e.g. into a
//! queue the realtime side drains).
//!
//! Errors: a master that cannot be reached when [`subscribe`] is called is
//! returned as its error (no retrying in the background). Everything that
//! goes wrong afterwards — the master going away, another message type on
//! the topic, messages that do not decode, messages dropped because the
//! callback was too slow — is counted ([`Ros1Subscription::errors`]) and the
//! latest kept as one line naming the problem and the fix
//! ([`Ros1Subscription::last_error`]); the subscription goes on. A state
//! (master unreachable, wrong type) counts once when it starts, not on every
//! check. Publishers that stop and come back are reconnected on their own.
//! A panic of the callback ends the subscription's thread (dropping the
//! [`Ros1Subscription`] still returns).

mod msg;
pub mod probe;
pub mod publish;

pub use msg::{IMU_DEFINITION, IMU_MD5SUM, IMU_TYPE, Imu};
use roslibrust::ros1::{MasterClient, NodeHandle, RosMasterError, Subscriber};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;
pub use tandem_imu_net::ImuMessage;

/// Where the suit's driver publishes and who this node is to the master.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros1Config {
    /// The ROS master, e.g. `http://192.168.1.10:11311`; empty: the
    /// environment's `ROS_MASTER_URI`.
    pub master_uri: String,
    /// The topic of `sensor_msgs/Imu`, e.g. `mcs_imu` (relative names are
    /// taken from the root namespace: `/mcs_imu`).
    pub topic: String,
    /// This node's name at the master, e.g. `tandem_imu`; empty:
    /// `tandem_imu`.
    pub node_name: String,
}

impl Default for Ros1Config {
    fn default() -> Self {
        Ros1Config {
            master_uri: String::new(),
            topic: "mcs_imu".into(),
            node_name: DEFAULT_NODE_NAME.into(),
        }
    }
}

const DEFAULT_NODE_NAME: &str = "tandem_imu";
/// How long [`subscribe`] waits for the master to register the node.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the master is asked which type the topic has.
const CHECK_PERIOD: Duration = Duration::from_secs(1);
/// How long one such question may take before the master counts as gone.
const CHECK_TIMEOUT: Duration = Duration::from_secs(2);
/// Messages held between the socket and the callback (6 sensors · 200 Hz:
/// about 0.8 s).
const QUEUE_SIZE: usize = 1000;

/// A running subscription; dropping it unregisters the node from the
/// master and joins its thread.
pub struct Ros1Subscription {
    shared: Arc<Shared>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Ros1Subscription {
    /// Problems counted since the start (see the crate's doc for which).
    pub fn errors(&self) -> u64 {
        self.shared.errors.load(Ordering::Relaxed)
    }

    /// The latest problem counted, one line: what and how to fix it.
    pub fn last_error(&self) -> Option<String> {
        self.shared.last_error.lock().ok()?.clone()
    }

    /// Messages handed to the callback since the start.
    pub fn received(&self) -> u64 {
        self.shared.received.load(Ordering::Relaxed)
    }
}

impl Drop for Ros1Subscription {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            // A panic of the caller's callback ended the thread already.
            let _ = thread.join();
        }
    }
}

#[derive(Default)]
struct Shared {
    errors: AtomicU64,
    received: AtomicU64,
    last_error: Mutex<Option<String>>,
}

impl Shared {
    fn count(&self, error: String) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut last) = self.last_error.lock() {
            *last = Some(error);
        }
    }
}

/// Subscribes to the suit's topic; `on_message` is called on this crate's
/// thread for every message received. Returns once the node is registered
/// with the master (publishers may connect later), or the one-line error
/// why it could not be.
pub fn subscribe(
    cfg: &Ros1Config,
    on_message: impl FnMut(ImuMessage) + Send + 'static,
) -> Result<Ros1Subscription, String> {
    let resolved = resolve(cfg, std::env::var("ROS_MASTER_URI").ok())?;
    let shared = Arc::new(Shared::default());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread_shared = shared.clone();
    let thread = std::thread::Builder::new()
        .name("ros1-imu".into())
        .spawn(move || {
            run(
                resolved,
                thread_shared,
                Box::new(on_message),
                stop_rx,
                ready_tx,
            )
        })
        .map_err(|e| format!("cannot start the ROS 1 subscriber's thread ({e}): free memory or raise the process's thread limit"))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(Ros1Subscription {
            shared,
            stop: Some(stop_tx),
            thread: Some(thread),
        }),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => {
            let _ = thread.join();
            Err("the ROS 1 subscriber's thread ended while starting: see the log above for its panic".into())
        }
    }
}

/// The configuration checked and completed.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Resolved {
    master_uri: String,
    topic: String,
    node_name: String,
}

fn resolve(cfg: &Ros1Config, env_master: Option<String>) -> Result<Resolved, String> {
    let master_uri = if cfg.master_uri.trim().is_empty() {
        match env_master {
            Some(uri) if !uri.trim().is_empty() => uri.trim().to_string(),
            _ => {
                return Err(
                    "no ROS master given: set [imu.ros1] master_uri or ROS_MASTER_URI (e.g. http://<host>:11311)"
                        .into(),
                );
            }
        }
    } else {
        cfg.master_uri.trim().to_string()
    };
    if !master_uri.starts_with("http://") || master_uri.len() <= "http://".len() {
        return Err(format!(
            "ROS master URI {master_uri:?} is not of the form http://<host>:<port>: fix [imu.ros1] master_uri / ROS_MASTER_URI"
        ));
    }
    let topic = cfg.topic.trim();
    if !valid_name(topic.trim_start_matches('/')) {
        return Err(format!(
            "ROS topic {topic:?} is not a valid ROS name: set [imu.ros1] topic to the suit driver's topic (e.g. mcs_imu)"
        ));
    }
    let topic = format!("/{}", topic.trim_start_matches('/'));
    let node_name = match cfg.node_name.trim().trim_start_matches('/') {
        "" => DEFAULT_NODE_NAME.to_string(),
        name if valid_name(name) && !name.contains('/') => name.to_string(),
        name => {
            return Err(format!(
                "ROS node name {name:?} is not valid: set [imu.ros1] node_name to letters, digits and _ (e.g. {DEFAULT_NODE_NAME})"
            ));
        }
    };
    Ok(Resolved {
        master_uri,
        topic,
        node_name,
    })
}

/// A ROS graph name: segments of a letter then letters, digits and `_`,
/// separated by `/`.
fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.split('/').all(|seg| {
            let mut chars = seg.chars();
            chars.next().is_some_and(|c| c.is_ascii_alphabetic())
                && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

type Callback = Box<dyn FnMut(ImuMessage) + Send>;

fn run(
    cfg: Resolved,
    shared: Arc<Shared>,
    on_message: Callback,
    stop: tokio::sync::oneshot::Receiver<()>,
    ready: mpsc::Sender<Result<(), String>>,
) {
    leave_realtime();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(format!(
                "cannot start the ROS 1 subscriber's async runtime ({e}): free memory or raise the process's file descriptor limit"
            )));
            return;
        }
    };
    runtime.block_on(async move {
        let started = tokio::time::timeout(STARTUP_TIMEOUT, start(&cfg)).await;
        let (node, subscriber, master) = match started {
            Ok(Ok(parts)) => parts,
            Ok(Err(e)) => {
                let _ = ready.send(Err(e));
                return;
            }
            Err(_) => {
                let _ = ready.send(Err(format!(
                    "ROS master at {} did not answer within {} s: check the address and the network, start roscore, or set [imu.ros1] master_uri / ROS_MASTER_URI",
                    cfg.master_uri,
                    STARTUP_TIMEOUT.as_secs()
                )));
                return;
            }
        };
        let _ = ready.send(Ok(()));
        receive(&cfg, &shared, on_message, stop, subscriber, &master).await;
        drop(node);
    });
}

/// Registers the node and its subscription with the master.
async fn start(cfg: &Resolved) -> Result<(NodeHandle, Subscriber<Imu>, MasterClient), String> {
    let node = NodeHandle::new(&cfg.master_uri, &cfg.node_name)
        .await
        .map_err(|e| start_error(cfg, &e.to_string(), is_address_error(&e)))?;
    let subscriber = node
        .subscribe::<Imu>(&cfg.topic, QUEUE_SIZE)
        .await
        .map_err(|e| start_error(cfg, &e.to_string(), false))?;
    let client_uri = node
        .get_client_uri()
        .await
        .map_err(|e| start_error(cfg, &e.to_string(), false))?;
    let master = MasterClient::new(
        &cfg.master_uri,
        client_uri,
        format!("/{}_check", cfg.node_name),
    )
    .await
    .map_err(|e| start_error(cfg, &e.to_string(), false))?;
    Ok((node, subscriber, master))
}

fn is_address_error(e: &roslibrust::ros1::NodeError) -> bool {
    matches!(
        e,
        roslibrust::ros1::NodeError::RosMasterError(RosMasterError::HostIpResolutionFailure(_))
    )
}

fn start_error(cfg: &Resolved, detail: &str, address: bool) -> String {
    let detail = one_line(detail);
    if address {
        format!(
            "cannot tell which address the ROS master should reach this node at ({detail}): set ROS_IP (or ROS_HOSTNAME) to this machine's address on the lab network"
        )
    } else {
        format!(
            "ROS master at {} not reachable ({detail}): start roscore or set [imu.ros1] master_uri / ROS_MASTER_URI",
            cfg.master_uri
        )
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// What the last check of the master found, so that a lasting state counts
/// once.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Check {
    Fine,
    MasterGone,
    WrongType(String),
}

async fn receive(
    cfg: &Resolved,
    shared: &Shared,
    mut on_message: Callback,
    mut stop: tokio::sync::oneshot::Receiver<()>,
    mut subscriber: Subscriber<Imu>,
    master: &MasterClient,
) {
    let mut check = tokio::time::interval(CHECK_PERIOD);
    check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut state = Check::Fine;
    loop {
        tokio::select! {
            _ = &mut stop => return,
            next = subscriber.next() => match next {
                Some(Ok(imu)) => {
                    let message = to_message(imu, monotonic_ns());
                    shared.received.fetch_add(1, Ordering::Relaxed);
                    on_message(message);
                }
                // roslibrust does not export its error type: it is either
                // Lagged(n) (the queue overflowed) or a failed decode.
                Some(Err(e)) if format!("{e:?}").starts_with("Lagged") => shared.count(format!(
                    "ROS 1 subscriber on {} dropped messages ({}): the IMU callback is too slow, hand messages on without blocking",
                    cfg.topic,
                    one_line(&e.to_string())
                )),
                Some(Err(e)) => shared.count(format!(
                    "a message on {} is not a sensor_msgs/Imu ({}): check that the suit driver publishes sensor_msgs/Imu on [imu.ros1] topic",
                    cfg.topic,
                    one_line(&e.to_string())
                )),
                None => {
                    shared.count(format!(
                        "ROS 1 subscription to {} closed by the node: restart tandem's IMU ingest",
                        cfg.topic
                    ));
                    // Wait for the drop rather than spin.
                    let _ = (&mut stop).await;
                    return;
                }
            },
            _ = check.tick() => {
                let now = check_master(cfg, master).await;
                if now != state {
                    match &now {
                        Check::Fine => {}
                        Check::MasterGone => shared.count(format!(
                            "ROS master at {} not reachable: start roscore or set [imu.ros1] master_uri / ROS_MASTER_URI (connected publishers keep sending)",
                            cfg.master_uri
                        )),
                        Check::WrongType(ty) => shared.count(format!(
                            "ROS topic {} has type {ty}, not {IMU_TYPE}: set [imu.ros1] topic to the suit driver's sensor_msgs/Imu topic or stop the other publisher",
                            cfg.topic
                        )),
                    }
                    state = now;
                }
            }
        }
    }
}

/// Asks the master which type the topic's publishers registered.
async fn check_master(cfg: &Resolved, master: &MasterClient) -> Check {
    match tokio::time::timeout(CHECK_TIMEOUT, master.get_published_topics("")).await {
        Ok(Ok(topics)) => match topics.into_iter().find(|(name, _)| *name == cfg.topic) {
            Some((_, ty)) if ty != IMU_TYPE && ty != "*" => Check::WrongType(ty),
            _ => Check::Fine,
        },
        _ => Check::MasterGone,
    }
}

/// One received `sensor_msgs/Imu` as the chain takes it.
pub fn to_message(imu: Imu, recv_ns: u64) -> ImuMessage {
    let q = imu.orientation;
    let w = imu.angular_velocity;
    let a = imu.linear_acceleration;
    ImuMessage {
        stamp_ns: u64::from(imu.header.stamp.secs) * 1_000_000_000
            + u64::from(imu.header.stamp.nsecs),
        frame_id: imu.header.frame_id,
        recv_ns,
        orientation_wxyz: [q.w, q.x, q.y, q.z],
        angular_velocity_rad_s: [w.x, w.y, w.z],
        linear_acceleration_m_s2: [a.x, a.y, a.z],
    }
}

/// CLOCK_MONOTONIC, ns.
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: ts is a valid timespec to write; CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Runs the calling thread (and the threads it starts) under SCHED_OTHER:
/// a thread inherits its creator's policy, and the creator may be realtime.
fn leave_realtime() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pid 0 is the calling thread; param is a valid sched_param.
    // Failure leaves the inherited policy, which needs no privilege to keep.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(master: &str, topic: &str, node: &str) -> Ros1Config {
        Ros1Config {
            master_uri: master.into(),
            topic: topic.into(),
            node_name: node.into(),
        }
    }

    #[test]
    fn resolves_names_and_the_master() {
        let r = resolve(&cfg("", "mcs_imu", ""), Some("http://h:11311".into())).unwrap();
        assert_eq!(r.master_uri, "http://h:11311");
        assert_eq!(r.topic, "/mcs_imu");
        assert_eq!(r.node_name, DEFAULT_NODE_NAME);
        let r = resolve(&cfg("http://a:1", "/suit/mcs_imu", "/n1"), None).unwrap();
        assert_eq!(r.master_uri, "http://a:1");
        assert_eq!(r.topic, "/suit/mcs_imu");
        assert_eq!(r.node_name, "n1");
    }

    #[test]
    fn bad_configs_are_one_line_errors_with_the_fix() {
        for (c, env, needle) in [
            (cfg("", "mcs_imu", ""), None, "ROS_MASTER_URI"),
            (cfg("h:11311", "mcs_imu", ""), None, "http://<host>:<port>"),
            (cfg("http://h:1", "", ""), None, "[imu.ros1] topic"),
            (cfg("http://h:1", "9x", ""), None, "[imu.ros1] topic"),
            (cfg("http://h:1", "t", "a b"), None, "[imu.ros1] node_name"),
            (cfg("http://h:1", "t", "a/b"), None, "[imu.ros1] node_name"),
        ] {
            let e = resolve(&c, env).unwrap_err();
            assert!(e.contains(needle), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn quaternion_is_reordered_and_the_stamp_joined() {
        let mut imu = Imu::default();
        imu.header.stamp = msg::Time {
            secs: 1_700_000_000,
            nsecs: 123_456_789,
        };
        imu.header.frame_id = "imu_4".into();
        imu.orientation = msg::Quaternion {
            x: 0.1,
            y: 0.2,
            z: 0.3,
            w: 0.4,
        };
        imu.angular_velocity = msg::Vector3 {
            x: 1.0,
            y: 2.0,
            z: 3.0,
        };
        imu.linear_acceleration = msg::Vector3 {
            x: 4.0,
            y: 5.0,
            z: 6.0,
        };
        let m = to_message(imu, 42);
        assert_eq!(m.frame_id, "imu_4");
        assert_eq!(m.stamp_ns, 1_700_000_000_123_456_789);
        assert_eq!(m.recv_ns, 42);
        assert_eq!(m.orientation_wxyz, [0.4, 0.1, 0.2, 0.3]);
        assert_eq!(m.angular_velocity_rad_s, [1.0, 2.0, 3.0]);
        assert_eq!(m.linear_acceleration_m_s2, [4.0, 5.0, 6.0]);
    }

    #[test]
    fn unreachable_master_is_returned_at_start() {
        // A port nobody listens on: bind one, then free it.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let uri = format!("http://127.0.0.1:{port}");
        let e = match subscribe(&cfg(&uri, "mcs_imu", "t"), |_| {}) {
            Err(e) => e,
            Ok(_) => panic!("subscribed without a master"),
        };
        assert!(
            e.starts_with(&format!("ROS master at {uri} not reachable")),
            "{e}"
        );
        assert!(e.contains("start roscore"), "{e}");
        assert!(!e.contains('\n'), "{e}");
    }
}

//! How tandem's processes use iceoryx2.
//!
//! - Every process of one installation uses the same iceoryx2 prefix
//!   (`TANDEM_IPC_PREFIX`, default `tandem_`) and root path
//!   (`TANDEM_IPC_ROOT`, default iceoryx2's), so tests and a running system
//!   never see each other's services.
//! - A topic is a publish-subscribe service plus an event service of the
//!   same name; publishing notifies, so the next stage wakes on its input
//!   (the 100 Hz chain is event-driven, docs/architecture.md "Timing").
//! - A subscriber's listener is created by its first [`Sub::wait`]: a
//!   subscriber that only polls (can-io's drive commands, wecc's joint
//!   state, every service's operator commands) has none, so publishers do
//!   not signal it and it never drains wake-ups it does not use (measured
//!   by `bench/src/bin/ipc_event_path.rs`).
//! - Topics are opened through [`tandem_contract::topic::open`], so a
//!   process of another build (another layout) is refused by name.
//! - [`cleanup_dead_nodes`] removes what crashed processes left behind.
use core::fmt::Debug;
use core::time::Duration;
use std::cell::OnceCell;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
use tandem_contract::topic::{Topic, TopicError};

pub mod bus;

/// The iceoryx2 service type of tandem's topics.
pub type Svc = ipc::Service;

/// Environment variable naming the iceoryx2 prefix of an installation.
pub const PREFIX_ENV: &str = "TANDEM_IPC_PREFIX";
/// Environment variable naming the iceoryx2 root path.
pub const ROOT_ENV: &str = "TANDEM_IPC_ROOT";

/// An IPC failure a user can hit, in one line with the fix.
#[derive(Debug)]
pub struct IpcError(pub String);

impl core::fmt::Display for IpcError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for IpcError {}

impl From<TopicError> for IpcError {
    fn from(e: TopicError) -> Self {
        IpcError(e.to_string())
    }
}

fn err(what: &str, e: impl Debug) -> IpcError {
    IpcError(format!(
        "{what} failed ({e:?}); check that /dev/shm is writable and has space (`df -h /dev/shm`)"
    ))
}

/// The iceoryx2 config of this installation (prefix and root from the environment).
pub fn config() -> Result<Config, IpcError> {
    let prefix = std::env::var(PREFIX_ENV).unwrap_or_else(|_| "tandem_".to_string());
    config_with_prefix(&prefix)
}

/// The iceoryx2 config of the installation with `prefix` (root from the
/// environment): how a test observes the processes it started.
pub fn config_with_prefix(prefix: &str) -> Result<Config, IpcError> {
    config_for(prefix, std::env::var(ROOT_ENV).ok().as_deref())
}

/// The iceoryx2 config for `prefix` under `root` (iceoryx2's default root
/// when `None`).
pub fn config_for(prefix: &str, root: Option<&str>) -> Result<Config, IpcError> {
    let mut c = Config::default();
    c.global.prefix = FileName::new(prefix.as_bytes()).map_err(|_| {
        IpcError(format!(
            "{PREFIX_ENV}={prefix:?} is not a valid file name prefix; use letters, digits and _"
        ))
    })?;
    if let Some(root) = root {
        let path = Path::new(root.as_bytes())
            .map_err(|_| IpcError(format!("{ROOT_ENV}={root:?} is not a valid absolute path")))?;
        c.global.set_root_path(&path);
    }
    Ok(c)
}

/// One process's node.
pub struct Ipc {
    node: Node<Svc>,
}

impl Ipc {
    /// A node named `name` (the service name shows up in `iox2 node list`).
    pub fn new(name: &str) -> Result<Ipc, IpcError> {
        Ipc::with_config(name, &config()?)
    }

    /// A node under an explicit config (tests give each their own prefix).
    pub fn with_config(name: &str, config: &Config) -> Result<Ipc, IpcError> {
        let node_name = NodeName::new(name).map_err(|e| err("node name", e))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(config)
            // The services handle SIGINT/SIGTERM themselves (safe shutdown order).
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| err("creating the iceoryx2 node", e))?;
        Ok(Ipc { node })
    }

    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    fn event(
        &self,
        topic: &Topic,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
        let name = ServiceName::new(topic.name).map_err(|e| err("service name", e))?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(topic.max_publishers.max(4))
            .max_listeners(topic.max_subscribers)
            .open_or_create()
            .map_err(|e| err(&format!("opening the event of `{}`", topic.name), e))
    }

    /// A publisher of `T` on `topic` that wakes its subscribers.
    pub fn publisher<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic,
    ) -> Result<Pub<T>, IpcError> {
        let f = tandem_contract::topic::open::<Svc, T>(&self.node, topic)?;
        Ok(Pub {
            publisher: f
                .publisher_builder()
                .create()
                .map_err(|e| err(&format!("publisher on `{}`", topic.name), e))?,
            notifier: self
                .event(topic)?
                .notifier_builder()
                .create()
                .map_err(|e| err(&format!("notifier on `{}`", topic.name), e))?,
        })
    }

    /// The wake-ups of `topic` alone, without a subscriber port (the
    /// samples are read elsewhere, e.g. by the shell's command polling).
    pub fn waker(&self, topic: &Topic) -> Result<Waker, IpcError> {
        let listener = self
            .event(topic)?
            .listener_builder()
            .create()
            .map_err(|e| err(&format!("listener on `{}`", topic.name), e))?;
        Ok(Waker { listener })
    }

    /// A subscriber of `T` on `topic` with the listener that wakes it.
    pub fn subscriber<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &Topic,
    ) -> Result<Sub<T>, IpcError> {
        let f = tandem_contract::topic::open::<Svc, T>(&self.node, topic)?;
        Ok(Sub {
            subscriber: f
                .subscriber_builder()
                .create()
                .map_err(|e| err(&format!("subscriber on `{}`", topic.name), e))?,
            event: self.event(topic)?,
            listener: OnceCell::new(),
        })
    }
}

static SPIN_WAIT: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// From now on [`Sub::wait`] in this process polls for a sample instead of
/// sleeping on the listener (`[realtime.services.<name>] wait = "spin"`:
/// no wake-up latency, the core fully busy; for a service alone on an
/// isolated core). The shell sets it from the plan.
pub fn set_spin_wait(on: bool) {
    SPIN_WAIT.store(on, std::sync::atomic::Ordering::Relaxed);
}

/// Whether this process waits by spinning ([`set_spin_wait`]).
pub fn spin_wait() -> bool {
    SPIN_WAIT.load(std::sync::atomic::Ordering::Relaxed)
}

/// A topic's wake-ups: readable when one of its publishers notifies.
pub struct Waker {
    listener: Listener<Svc>,
}

impl Waker {
    /// The descriptor to poll (see [`Sub::wake_fd`]).
    pub fn fd(&self) -> i32 {
        // SAFETY: only polled; it lives as long as the listener.
        unsafe { self.listener.file_descriptor().native_handle() }
    }

    /// Consumes pending wake-ups without blocking.
    pub fn clear(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

/// Publishes fixed-size samples and notifies the topic's listeners.
pub struct Pub<T: Debug + ZeroCopySend + Copy + 'static> {
    publisher: Publisher<Svc, T, ()>,
    notifier: Notifier<Svc>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Pub<T> {
    /// Writes `value` into shared memory, sends it, and wakes the listeners.
    /// No allocation: the sample is loaned from the publisher's segment.
    pub fn publish(&self, value: T) -> Result<(), IpcError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| err("loaning a sample", e))?;
        sample
            .write_payload(value)
            .send()
            .map_err(|e| err("sending a sample", e))?;
        self.notifier.notify().map_err(|e| err("notifying", e))?;
        Ok(())
    }
}

/// Receives fixed-size samples; copies them out of shared memory.
pub struct Sub<T: Debug + ZeroCopySend + Copy + 'static> {
    subscriber: Subscriber<Svc, T, ()>,
    event: iceoryx2::service::port_factory::event::PortFactory<Svc>,
    /// Created by the first [`Sub::wait`] (see the crate's doc).
    listener: OnceCell<Listener<Svc>>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Sub<T> {
    /// The next queued sample, oldest first.
    pub fn next(&self) -> Option<T> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Some(*s),
            _ => None,
        }
    }

    /// Drains the queue, keeping the newest sample (for state-like topics).
    pub fn latest(&self) -> Option<T> {
        let mut last = None;
        while let Some(v) = self.next() {
            last = Some(v);
        }
        last
    }

    /// Blocks until a publisher notifies or `timeout` passes; true when woken.
    ///
    /// The first call creates the listener (allocates, once): samples sent
    /// before it existed notified nobody, so it returns at once when some
    /// are queued. Should the listener not be created, it sleeps `timeout`
    /// and the caller polls, as it would after a timeout.
    pub fn wait(&self, timeout: Duration) -> bool {
        if spin_wait() {
            return self.spin_until_sample(timeout);
        }
        let listener = match self.listener.get() {
            Some(l) => l,
            None => match self.event.listener_builder().create() {
                Ok(l) => {
                    let l = self.listener.get_or_init(|| l);
                    if self.subscriber.has_samples().unwrap_or(false) {
                        return true;
                    }
                    l
                }
                Err(_) => {
                    std::thread::sleep(timeout);
                    return false;
                }
            },
        };
        matches!(listener.timed_wait(|_| {}, timeout), Ok(n) if n > 0)
    }

    /// Polls for a sample without sleeping, at most `timeout` ([`set_spin_wait`]).
    fn spin_until_sample(&self, timeout: Duration) -> bool {
        let start = std::time::Instant::now();
        loop {
            if self.subscriber.has_samples().unwrap_or(false) {
                return true;
            }
            if start.elapsed() >= timeout {
                return false;
            }
            core::hint::spin_loop();
        }
    }

    /// The file descriptor that turns readable when a publisher notifies,
    /// for waiting on several topics and a deadline at once
    /// (`tandem_rt::clock::wait_fds_until`); consume the wake-up with
    /// [`Sub::clear_wakeups`]. The first call creates the listener (as
    /// [`Sub::wait`] does); None when it cannot be created.
    pub fn wake_fd(&self) -> Option<i32> {
        let listener = match self.listener.get() {
            Some(l) => l,
            None => {
                let l = self.event.listener_builder().create().ok()?;
                self.listener.get_or_init(|| l)
            }
        };
        // SAFETY: the descriptor is only polled, never closed or read here;
        // it lives as long as the listener, which lives as long as `self`.
        Some(unsafe { listener.file_descriptor().native_handle() })
    }

    /// Consumes pending notifications without blocking (none are pending
    /// before the first [`Sub::wait`]: then it costs nothing).
    pub fn clear_wakeups(&self) {
        if let Some(l) = self.listener.get() {
            let _ = l.try_wait(|_| {});
        }
    }
}

/// Removes the iceoryx2 resources of dead processes of this installation;
/// returns how many nodes were cleaned. Run by the supervisor at start so
/// nobody deletes files in /dev/shm by hand.
pub fn cleanup_dead_nodes() -> Result<usize, IpcError> {
    let config = config()?;
    let mut cleaned = 0;
    Node::<Svc>::list(&config, |state| {
        if let NodeState::<Svc>::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing iceoryx2 nodes", e))?;
    Ok(cleaned)
}

/// Removes the files an installation with `prefix` left in /dev/shm once
/// none of its processes runs (iceoryx2 keeps a small management segment
/// per prefix). For test teardown and `tandem run`'s final cleanup only.
pub fn remove_shm_files(prefix: &str) -> usize {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    dir.flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}

/// A node in an installation of its own, for a test: the prefix is unique
/// to this process and `name`, so parallel tests never see each other's
/// samples; the installation's files in /dev/shm are removed on drop
/// (declare it first, so every port opened on it drops before it).
pub struct IsolatedIpc {
    ipc: Option<Ipc>,
    prefix: String,
}

impl IsolatedIpc {
    /// The node `name` (also part of the prefix) in its own installation.
    pub fn new(name: &str) -> Result<IsolatedIpc, IpcError> {
        let prefix = format!("tdm_{}_{}_", name.replace('-', "_"), std::process::id());
        let mut c = Config::default();
        c.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| {
            IpcError(format!(
                "prefix {prefix:?} is not an iceoryx2 file name ({e:?}); give a short node name of letters, digits and '-'"
            ))
        })?;
        Ok(IsolatedIpc {
            ipc: Some(Ipc::with_config(name, &c)?),
            prefix,
        })
    }
}

impl core::ops::Deref for IsolatedIpc {
    type Target = Ipc;
    fn deref(&self) -> &Ipc {
        self.ipc.as_ref().expect("present until drop")
    }
}

impl Drop for IsolatedIpc {
    fn drop(&mut self) {
        // The node goes first: its files are only stale once it is gone.
        self.ipc.take();
        remove_shm_files(&self.prefix);
    }
}

/// Names of the live nodes of this installation.
pub fn live_nodes() -> Result<Vec<String>, IpcError> {
    let config = config()?;
    let mut names = Vec::new();
    Node::<Svc>::list(&config, |state| {
        if let NodeState::<Svc>::Alive(view) = state
            && let Some(details) = view.details().as_ref()
        {
            names.push(details.name().to_string());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing iceoryx2 nodes", e))?;
    Ok(names)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::sample::DriveCommand;
    use tandem_contract::sample::JointState;
    use tandem_contract::sample::tests_support::zero_joint_state;
    use tandem_contract::topic;

    /// A config with its own prefix; its leftovers in /dev/shm are removed on drop.
    struct TestPrefix(String, Config);

    impl Drop for TestPrefix {
        fn drop(&mut self) {
            remove_shm_files(&self.0);
        }
    }

    fn test_config(tag: &str) -> TestPrefix {
        let mut c = Config::default();
        let prefix = format!("tdmi_{}_{tag}_", std::process::id());
        c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
        TestPrefix(prefix, c)
    }

    #[test]
    fn a_published_sample_wakes_the_subscriber_and_arrives_whole() {
        let prefix = test_config("pubsub");
        let ipc = Ipc::with_config("ipc-test", &prefix.1).unwrap();
        let sub = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
        let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
        assert!(!sub.wait(Duration::from_millis(1)), "nothing published yet");
        for cycle in 0..3 {
            let mut s = zero_joint_state();
            s.header.cycle = cycle;
            s.theta_rad[5] = 0.5;
            publ.publish(s).unwrap();
        }
        assert!(sub.wait(Duration::from_secs(1)));
        let got = sub.latest().unwrap();
        assert_eq!((got.header.cycle, got.theta_rad[5]), (2, 0.5));
        assert!(sub.next().is_none());
    }

    /// Whether `fd` is readable within `ms`.
    fn readable(fd: i32, ms: i32) -> bool {
        let mut p = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one pollfd we own for the call.
        unsafe { libc::poll(&mut p, 1, ms) == 1 }
    }

    #[test]
    fn a_spinning_wait_sees_a_sample_or_times_out() {
        let prefix = test_config("spin");
        let ipc = Ipc::with_config("ipc-test", &prefix.1).unwrap();
        let sub = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
        let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
        assert!(
            !sub.spin_until_sample(Duration::from_millis(2)),
            "nothing yet"
        );
        publ.publish(zero_joint_state()).unwrap();
        assert!(sub.spin_until_sample(Duration::from_secs(1)));
        assert!(sub.next().is_some());
        assert!(!spin_wait(), "blocking unless the plan says spin");
    }

    #[test]
    fn the_wake_descriptors_turn_readable_on_a_publish_until_cleared() {
        let prefix = test_config("wakefd");
        let ipc = Ipc::with_config("ipc-test", &prefix.1).unwrap();
        let sub = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
        let waker = ipc.waker(&topic::JOINT_STATE).unwrap();
        let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
        let fd = sub.wake_fd().expect("a listener");
        assert_eq!(sub.wake_fd(), Some(fd), "one listener, one descriptor");
        assert!(!readable(fd, 1) && !readable(waker.fd(), 1));
        publ.publish(zero_joint_state()).unwrap();
        assert!(readable(fd, 1000) && readable(waker.fd(), 1000));
        sub.clear_wakeups();
        waker.clear();
        assert!(!readable(fd, 1) && !readable(waker.fd(), 1));
        assert!(sub.next().is_some(), "the sample is still there to read");
    }

    #[test]
    fn a_subscriber_that_never_waits_has_no_listener_and_the_first_wait_sees_queued_samples() {
        let prefix = test_config("lazy");
        let ipc = Ipc::with_config("ipc-test", &prefix.1).unwrap();
        let sub = ipc.subscriber::<JointState>(&topic::JOINT_STATE).unwrap();
        let publ = ipc.publisher::<JointState>(&topic::JOINT_STATE).unwrap();
        let listeners = || {
            ipc.event(&topic::JOINT_STATE)
                .unwrap()
                .dynamic_config()
                .number_of_listeners()
        };
        sub.clear_wakeups();
        assert_eq!(listeners(), 0, "a polled subscriber is not signalled");
        publ.publish(zero_joint_state()).unwrap();
        // Published before the listener existed: the first wait finds it.
        assert!(sub.wait(Duration::from_secs(5)));
        assert_eq!(listeners(), 1);
        assert!(sub.next().is_some());
        // From now on a publish wakes it, and a drained queue does not.
        assert!(!sub.wait(Duration::from_millis(1)));
        publ.publish(zero_joint_state()).unwrap();
        assert!(sub.wait(Duration::from_secs(5)));
    }

    #[test]
    fn another_payload_on_a_topic_is_refused_by_name() {
        let prefix = test_config("mismatch");
        let ipc = Ipc::with_config("ipc-test", &prefix.1).unwrap();
        let _a = ipc.publisher::<JointState>(&topic::DRIVE_COMMAND).unwrap();
        let e = ipc
            .subscriber::<DriveCommand>(&topic::DRIVE_COMMAND)
            .err()
            .unwrap();
        assert!(e.to_string().contains("tandem/drive_command"), "{e}");
    }
}

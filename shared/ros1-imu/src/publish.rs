//! The suit driver's side of [`crate::subscribe`]: a native ROS 1
//! publisher of `sensor_msgs/Imu`, six messages per sample (one per
//! sensor, told apart by `header.frame_id`, all with the sample's stamp).
//!
//! For measuring the transport (bench/src/bin/teacher_transport.rs, `tandem
//! audit --teacher ros1`) and for a lab without the suit's own driver. Like
//! the subscriber it needs no ROS install, only a reachable master; its
//! async runtime lives on a thread of its own (`ros1-imu-pub`, under
//! SCHED_OTHER), while [`Ros1Publisher::publish`] serializes and queues on
//! the caller's thread, so the time a caller takes before it is the time
//! the message left.

use std::sync::mpsc;
use std::thread::JoinHandle;

use roslibrust::ros1::{NodeHandle, Publisher};

use crate::msg::{Header, Quaternion, Time};
use crate::{Imu, Ros1Config};

/// The node name a publisher registers when its config names none (the
/// subscriber's default, `tandem_imu`, would make the master shut one of
/// the two down).
pub const PUBLISHER_NODE_NAME: &str = "tandem_suit";

/// A running publisher; dropping it unregisters the node from the master
/// and joins its thread.
pub struct Ros1Publisher {
    publisher: Option<Publisher<Imu>>,
    runtime: tokio::runtime::Handle,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
    topic: String,
    /// `header.seq` of the next message.
    seq: u32,
}

/// One sensor's message as a suit driver sends it: `frame_id`, the stamp
/// (ns since the Unix epoch), the orientation (w, x, y, z) sensor → world;
/// no rates or accelerations (zero, covariances zero: unknown).
pub fn imu_message(frame_id: &str, seq: u32, stamp_ns: u64, orientation_wxyz: [f64; 4]) -> Imu {
    let [w, x, y, z] = orientation_wxyz;
    Imu {
        header: Header {
            seq,
            stamp: Time {
                secs: (stamp_ns / 1_000_000_000) as u32,
                nsecs: (stamp_ns % 1_000_000_000) as u32,
            },
            frame_id: frame_id.to_string(),
        },
        orientation: Quaternion { x, y, z, w },
        ..Imu::default()
    }
}

/// Registers a node with the master and advertises `sensor_msgs/Imu` on
/// `cfg.topic`. Returns once the master has the publication (subscribers
/// connect later: see [`Ros1Publisher::connected`]), or the one-line error
/// why it could not.
pub fn advertise(cfg: &Ros1Config) -> Result<Ros1Publisher, String> {
    let mut cfg = cfg.clone();
    if cfg.node_name.trim().is_empty() {
        cfg.node_name = PUBLISHER_NODE_NAME.into();
    }
    let resolved = crate::resolve(&cfg, std::env::var("ROS_MASTER_URI").ok())?;
    let topic = resolved.topic.clone();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread = std::thread::Builder::new()
        .name("ros1-imu-pub".into())
        .spawn(move || run(resolved, stop_rx, ready_tx))
        .map_err(|e| format!("cannot start the ROS 1 publisher's thread ({e}): free memory or raise the process's thread limit"))?;
    match ready_rx.recv() {
        Ok(Ok((publisher, runtime))) => Ok(Ros1Publisher {
            publisher: Some(publisher),
            runtime,
            stop: Some(stop_tx),
            thread: Some(thread),
            topic,
            seq: 0,
        }),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => {
            let _ = thread.join();
            Err("the ROS 1 publisher's thread ended while starting: see the log above for its panic".into())
        }
    }
}

type Ready = Result<(Publisher<Imu>, tokio::runtime::Handle), String>;

fn run(cfg: crate::Resolved, stop: tokio::sync::oneshot::Receiver<()>, ready: mpsc::Sender<Ready>) {
    crate::leave_realtime();
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            let _ = ready.send(Err(format!(
                "cannot start the ROS 1 publisher's async runtime ({e}): free memory or raise the process's file descriptor limit"
            )));
            return;
        }
    };
    runtime.block_on(async move {
        let started = tokio::time::timeout(crate::STARTUP_TIMEOUT, async {
            let node = NodeHandle::new(&cfg.master_uri, &cfg.node_name)
                .await
                .map_err(|e| crate::start_error(&cfg, &e.to_string(), crate::is_address_error(&e)))?;
            let publisher = node
                .advertise::<Imu>(&cfg.topic, crate::QUEUE_SIZE, false)
                .await
                .map_err(|e| crate::start_error(&cfg, &e.to_string(), false))?;
            Ok::<_, String>((node, publisher))
        })
        .await;
        let node = match started {
            Ok(Ok((node, publisher))) => {
                let _ = ready.send(Ok((publisher, tokio::runtime::Handle::current())));
                node
            }
            Ok(Err(e)) => {
                let _ = ready.send(Err(e));
                return;
            }
            Err(_) => {
                let _ = ready.send(Err(format!(
                    "ROS master at {} did not answer within {} s: check the address and the network, start roscore, or set [imu.ros1] master_uri / ROS_MASTER_URI",
                    cfg.master_uri,
                    crate::STARTUP_TIMEOUT.as_secs()
                )));
                return;
            }
        };
        // The node serves its subscribers (XML-RPC, TCPROS) until the drop.
        let _ = stop.await;
        drop(node);
    });
}

impl Ros1Publisher {
    /// The topic published, resolved (e.g. `/mcs_imu`).
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Whether a subscriber is connected: until one is, messages are not
    /// sent anywhere (ROS 1 keeps none for later).
    pub fn connected(&self) -> bool {
        self.publisher
            .as_ref()
            .is_some_and(|p| p.has_connected_clients())
    }

    /// Sends one message to every connected subscriber.
    pub fn publish(&self, imu: &Imu) -> Result<(), String> {
        let Some(p) = &self.publisher else {
            return Err("the ROS 1 publisher is closed: advertise again".into());
        };
        self.runtime.block_on(p.publish(imu)).map_err(|e| {
            format!(
                "cannot publish on {} ({}): the ROS 1 publisher's node stopped; advertise again",
                self.topic,
                crate::one_line(&e.to_string())
            )
        })
    }

    /// One sample: a message per sensor `s` present in `present` (bit `s`),
    /// `frame_ids[s]`, orientation `quat[s]`, all stamped `stamp_ns`.
    pub fn publish_sample(
        &mut self,
        frame_ids: &[String; 6],
        stamp_ns: u64,
        quat: &[[f64; 4]; 6],
        present: u8,
    ) -> Result<(), String> {
        for (s, (id, q)) in frame_ids.iter().zip(quat).enumerate() {
            if present & (1 << s) == 0 {
                continue;
            }
            let m = imu_message(id, self.seq, stamp_ns, *q);
            self.seq = self.seq.wrapping_add(1);
            self.publish(&m)?;
        }
        Ok(())
    }
}

impl Drop for Ros1Publisher {
    fn drop(&mut self) {
        self.publisher.take();
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_decodes_back_to_what_was_sent() {
        let m = imu_message("imu_2", 9, 1_700_000_000_123_456_789, [0.9, 0.1, 0.2, 0.3]);
        // Through the wire format and the subscriber's own conversion.
        let bytes = roslibrust_serde_rosmsg::to_vec(&m).unwrap();
        let back: Imu = roslibrust_serde_rosmsg::from_slice(&bytes).unwrap();
        assert_eq!(back, m);
        let got = crate::to_message(back, 5);
        assert_eq!(got.frame_id, "imu_2");
        assert_eq!(got.stamp_ns, 1_700_000_000_123_456_789);
        assert_eq!(got.orientation_wxyz, [0.9, 0.1, 0.2, 0.3]);
        assert_eq!(got.angular_velocity_rad_s, [0.0; 3]);
        assert_eq!(m.header.seq, 9);
    }

    #[test]
    fn no_master_is_a_one_line_error_with_the_fix() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cfg = Ros1Config {
            master_uri: format!("http://127.0.0.1:{port}"),
            ..Ros1Config::default()
        };
        let e = match advertise(&cfg) {
            Err(e) => e,
            Ok(_) => panic!("advertised without a master"),
        };
        assert!(
            e.contains("not reachable") && e.contains("start roscore"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }
}

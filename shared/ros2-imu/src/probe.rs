//! What `tandem doctor` asks of a ROS 2 source, as plain data: after
//! joining the domain for a short while, which DDS participants write the
//! suit's topic and under which type name, how many participants the
//! domain shows at all, and how many messages of each `header.frame_id`
//! arrived in a window ([`probe`]). Judging them is the doctor's
//! (services/supervisor/src/doctor.rs).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rustdds::RTPSEntity;

use crate::{Ros2Config, Ros2Subscription, monotonic_ns, subscribe};

/// One DDS participant's writer on the topic, as discovery announced it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct WriterSeen {
    /// The participant's GUID prefix, hex.
    pub participant: String,
    /// The DDS type name the writer offers, e.g. `sensor_msgs::msg::dds_::Imu_`.
    pub type_name: String,
}

/// What joining the domain showed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ros2Probe {
    /// The DDS topic read, e.g. `rt/mcs_imu`.
    pub dds_topic: String,
    /// The writers on the topic, one per participant and type name.
    pub writers: Vec<WriterSeen>,
    /// Other participants the domain showed (with any reader or writer,
    /// on any topic).
    pub participants: usize,
    /// Messages of each frame_id seen in the window, however many there were.
    pub counts: BTreeMap<String, u64>,
    /// The window they were counted in, s: from the first message on, or
    /// the whole wait when none came.
    pub window_s: f64,
    /// The reader's latest problem, one line with its fix (a publisher of
    /// another QoS, samples that do not decode), if any.
    pub last_error: Option<String>,
}

/// Joins `cfg.domain_id` and reads `cfg.topic`: waits for the first message
/// at most `discovery` (twice that when a writer on the topic is seen by
/// then but nothing came yet), counts the messages of each frame_id for
/// `window` from the first one on, and reports what discovery found. Err,
/// one line with the fix, when the domain could not be joined.
pub fn probe(cfg: &Ros2Config, discovery: Duration, window: Duration) -> Result<Ros2Probe, String> {
    let seen: Arc<Mutex<Vec<(String, u64)>>> = Arc::default();
    let sink = seen.clone();
    let sub = subscribe(cfg, move |m| {
        if let Ok(mut s) = sink.lock() {
            s.push((m.frame_id, m.recv_ns));
        }
    })?;
    let t0 = Instant::now();
    let first = loop {
        if let Some(&(_, ns)) = seen.lock().ok().as_ref().and_then(|s| s.first()) {
            break Some(ns);
        }
        let waited = t0.elapsed();
        if waited >= 2 * discovery || (waited >= discovery && writers(&sub).is_empty()) {
            break None;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut counts = BTreeMap::new();
    let window_s = match first {
        None => t0.elapsed().as_secs_f64(),
        Some(first) => {
            let end = first + window.as_nanos() as u64;
            let now = monotonic_ns();
            if end > now {
                std::thread::sleep(Duration::from_nanos(end - now));
            }
            if let Ok(s) = seen.lock() {
                for (frame, _) in s.iter().filter(|(_, ns)| *ns < end) {
                    *counts.entry(frame.clone()).or_insert(0) += 1;
                }
            }
            window.as_secs_f64()
        }
    };
    Ok(Ros2Probe {
        dds_topic: sub.dds_topic.clone(),
        writers: writers(&sub),
        participants: participants(&sub),
        counts,
        window_s,
        last_error: sub.last_error(),
    })
}

/// The writers discovery knows on the subscription's topic.
fn writers(sub: &Ros2Subscription) -> Vec<WriterSeen> {
    let mut out: Vec<WriterSeen> = sub
        .participant
        .discovered_writers()
        .into_iter()
        .filter(|w| w.publication_topic_data.topic_name == sub.dds_topic)
        .map(|w| WriterSeen {
            participant: format!("{:?}", w.writer_proxy.remote_writer_guid.prefix),
            type_name: w.publication_topic_data.type_name,
        })
        .collect();
    out.sort();
    out.dedup();
    out
}

/// Other participants with an endpoint discovery knows.
fn participants(sub: &Ros2Subscription) -> usize {
    let own = sub.participant.guid().prefix;
    let mut prefixes: Vec<_> = sub
        .participant
        .discovered_writers()
        .into_iter()
        .map(|w| w.writer_proxy.remote_writer_guid.prefix)
        .chain(
            sub.participant
                .discovered_readers()
                .into_iter()
                .map(|r| r.reader_proxy.remote_reader_guid.prefix),
        )
        .filter(|p| *p != own)
        .collect();
    prefixes.sort();
    prefixes.dedup();
    prefixes.len()
}

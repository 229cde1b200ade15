//! What `tandem doctor` asks of a ROS 1 source, as plain data: which type
//! the master has for the suit's topic ([`published_type`]) and how many
//! messages of each `header.frame_id` arrive in a short window
//! ([`count_frames`]). Judging them is the doctor's
//! (services/supervisor/src/doctor.rs).
//!
//! Both register with the master under a node name of their own
//! (`tandem_doctor_<pid>`), so they never take the name of a running
//! bridge (a ROS 1 master shuts down the older node of a name taken twice).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use roslibrust::ros1::MasterClient;

use crate::{Ros1Config, monotonic_ns, one_line, resolve};

/// Messages per `header.frame_id` received in a window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameCounts {
    /// Messages of each frame_id seen, however many there were.
    pub counts: BTreeMap<String, u64>,
    /// The window they were counted in, s: from the first message on, or
    /// the whole wait when none came.
    pub window_s: f64,
    /// The subscription's latest problem, one line with its fix (a decode
    /// failure, dropped messages), if any.
    pub last_error: Option<String>,
}

/// The configuration with this probe's node name.
fn doctor_config(cfg: &Ros1Config) -> Ros1Config {
    Ros1Config {
        node_name: format!("tandem_doctor_{}", std::process::id()),
        ..cfg.clone()
    }
}

/// The topic as the master names it (`mcs_imu` → `/mcs_imu`).
pub fn master_topic(cfg: &Ros1Config) -> String {
    format!("/{}", cfg.topic.trim().trim_start_matches('/'))
}

/// The type the publishers of `cfg.topic` registered with the master
/// (XML-RPC `getPublishedTopics`): `None` when nothing publishes it; Err,
/// one line with the fix, when the master did not answer within `timeout`.
pub fn published_type(cfg: &Ros1Config, timeout: Duration) -> Result<Option<String>, String> {
    let r = resolve(&doctor_config(cfg), std::env::var("ROS_MASTER_URI").ok())?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start an async runtime ({e}): free memory or raise the process's file descriptor limit"))?;
    let unreachable = |detail: &str| {
        format!(
            "ROS master at {} did not answer getPublishedTopics ({}): start roscore or set [imu.ros1] master_uri / ROS_MASTER_URI",
            r.master_uri,
            one_line(detail)
        )
    };
    runtime.block_on(async {
        let ask = async {
            // Only asking: the master never calls this node back, so the
            // node's own URI is a placeholder.
            let master = MasterClient::new(
                &r.master_uri,
                "http://127.0.0.1:0",
                format!("/{}", r.node_name),
            )
            .await?;
            master.get_published_topics("").await
        };
        match tokio::time::timeout(timeout, ask).await {
            Ok(Ok(topics)) => Ok(topics
                .into_iter()
                .find(|(name, _)| *name == r.topic)
                .map(|(_, ty)| ty)),
            Ok(Err(e)) => Err(unreachable(&e.to_string())),
            Err(_) => Err(unreachable(&format!(
                "no answer within {} s",
                timeout.as_secs_f64()
            ))),
        }
    })
}

/// Subscribes to `cfg.topic` and counts the messages of each frame_id: for
/// `window` from the first message on, or nothing when no message comes
/// within `first_within`. Err, one line with the fix, when the
/// subscription could not start.
pub fn count_frames(
    cfg: &Ros1Config,
    first_within: Duration,
    window: Duration,
) -> Result<FrameCounts, String> {
    let seen: Arc<Mutex<Vec<(String, u64)>>> = Arc::default();
    let sink = seen.clone();
    let sub = crate::subscribe(&doctor_config(cfg), move |m| {
        if let Ok(mut s) = sink.lock() {
            s.push((m.frame_id, m.recv_ns));
        }
    })?;
    let (counts, window_s) = count_window(&seen, first_within, window);
    let last_error = sub.last_error();
    drop(sub);
    Ok(FrameCounts {
        counts,
        window_s,
        last_error,
    })
}

/// Waits for the first message, then `window`; the messages in the window
/// per frame_id and the window's length, s.
pub(crate) fn count_window(
    seen: &Mutex<Vec<(String, u64)>>,
    first_within: Duration,
    window: Duration,
) -> (BTreeMap<String, u64>, f64) {
    let t0 = Instant::now();
    let first = loop {
        if let Some(&(_, ns)) = seen.lock().ok().as_ref().and_then(|s| s.first()) {
            break ns;
        }
        if t0.elapsed() >= first_within {
            return (BTreeMap::new(), t0.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let end = first + window.as_nanos() as u64;
    let now = monotonic_ns();
    if end > now {
        std::thread::sleep(Duration::from_nanos(end - now));
    }
    let mut counts = BTreeMap::new();
    if let Ok(s) = seen.lock() {
        for (frame, ns) in s.iter() {
            if *ns < end {
                *counts.entry(frame.clone()).or_insert(0) += 1;
            }
        }
    }
    (counts, window.as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_topic_is_named_from_the_root() {
        let cfg = |t: &str| Ros1Config {
            topic: t.into(),
            ..Ros1Config::default()
        };
        assert_eq!(master_topic(&cfg("mcs_imu")), "/mcs_imu");
        assert_eq!(master_topic(&cfg("/suit/mcs_imu")), "/suit/mcs_imu");
    }

    #[test]
    fn the_window_counts_from_the_first_message_and_stops_at_its_end() {
        let seen = Mutex::new(Vec::new());
        let (counts, window_s) =
            count_window(&seen, Duration::from_millis(50), Duration::from_secs(1));
        assert!(counts.is_empty());
        assert!(window_s >= 0.05, "waited {window_s} s");

        let now = monotonic_ns();
        let seen = Mutex::new(vec![
            ("imu_0".to_string(), now),
            ("imu_1".to_string(), now + 1_000_000),
            ("imu_0".to_string(), now + 5_000_000),
            // After the window's end (20 ms): not counted.
            ("imu_0".to_string(), now + 30_000_000),
        ]);
        let (counts, window_s) =
            count_window(&seen, Duration::from_secs(1), Duration::from_millis(20));
        assert_eq!(window_s, 0.02);
        assert_eq!(counts.get("imu_0"), Some(&2));
        assert_eq!(counts.get("imu_1"), Some(&1));
        assert_eq!(counts.len(), 2);
    }

    #[test]
    fn an_unreachable_master_is_one_line_with_the_fix() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cfg = Ros1Config {
            master_uri: format!("http://127.0.0.1:{port}"),
            ..Ros1Config::default()
        };
        let e = published_type(&cfg, Duration::from_secs(2)).unwrap_err();
        assert!(
            e.contains("getPublishedTopics") && e.contains("start roscore"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
    }
}

//! The recorder: every topic of the running pipeline into one MCAP file
//! (channels and encoding: `tandem_record::pipeline`).
//!
//! Two threads. The intake thread takes each sample off its topic (a copy
//! of a fixed-size value) and offers it to a bounded queue with
//! `try_send`: it never waits on the disk. When the queue is full the
//! sample is dropped and counted for its topic. The writer thread turns
//! queued samples into JSON and writes them into zstd chunks; it closes the
//! chunk and flushes the file every [`FLUSH_PERIOD_NS`], so a crash loses at
//! most that much (`tandem record recover` rewrites the cut file).
//!
//! Why the recorder cannot stall the pipeline: every topic is opened with
//! iceoryx2's safe overflow (`tandem_contract::topic::open`), so a publisher
//! whose subscriber's queue is full overwrites that subscriber's oldest
//! sample instead of waiting or failing; a recorder that falls behind loses
//! samples (counted as `missed` from the topics' sequence numbers), the
//! publishers never notice. The wake-up events cannot back up either: a
//! listener that never waits holds one pending notification, and further
//! notifies to it are no-ops. And the recorder runs SCHED_OTHER, below every
//! SCHED_FIFO service, off their CPUs where the host has a free one.
mod service;

pub use service::{Ports, Recorder};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::Duration;

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use tandem_config::Config;
use tandem_record::McapWriter;
use tandem_record::pipeline::{PIPELINE_CHANNELS, Sample};

/// Samples the queue between intake and writer holds: about three seconds
/// of every topic of the simulated pipeline (≈2.9 k samples/s).
pub const QUEUE_SAMPLES: usize = 8192;
/// The writer closes its chunk and flushes the file this often, ns.
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;
/// Channels recorded.
pub const N_CHANNELS: usize = PIPELINE_CHANNELS.len();

/// What happened to the samples of one topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicCounts {
    /// Taken off the topic.
    pub received: u64,
    /// Taken off the topic but dropped: the queue to the writer was full.
    pub dropped: u64,
    /// Never seen: gaps in the topic's sequence numbers (overwritten in the
    /// recorder's iceoryx2 queue before it took them, or never published).
    pub missed: u64,
    last_seq: Option<u64>,
}

/// A sample on its way to the writer, with the time the recorder took it, ns.
pub type Queued = (Sample, u64);

/// The intake side: counts and offers samples to the bounded queue.
pub struct Intake {
    tx: SyncSender<Queued>,
    pub counts: [TopicCounts; N_CHANNELS],
    /// The writer thread ended (its error is reported when joined).
    pub writer_gone: bool,
}

impl Intake {
    pub fn new(tx: SyncSender<Queued>) -> Intake {
        Intake {
            tx,
            counts: [TopicCounts::default(); N_CHANNELS],
            writer_gone: false,
        }
    }

    /// Counts `s` and queues it for the writer; never blocks.
    pub fn offer(&mut self, s: Sample, now_ns: u64) {
        let c = &mut self.counts[s.channel()];
        c.received += 1;
        if let Some(q) = s.sequence() {
            // A sequence that starts again is a restarted publisher, not a loss.
            if let Some(p) = c.last_seq
                && q > p
            {
                c.missed += q - p - 1;
            }
            c.last_seq = Some(q);
        }
        match self.tx.try_send((s, now_ns)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => c.dropped += 1,
            Err(TrySendError::Disconnected(_)) => {
                c.dropped += 1;
                self.writer_gone = true;
            }
        }
    }

    /// Ends the intake: the writer drains the queue and returns.
    pub fn close(self) -> [TopicCounts; N_CHANNELS] {
        self.counts
    }
}

/// The writer thread's loop: writes every queued sample until the intake
/// closes the queue, flushing every `flush_period`. Hands the writer back
/// for its summary.
pub fn write_queued<W: Write + Seek>(
    rx: Receiver<Queued>,
    mut w: McapWriter<W>,
    flush_period: Duration,
    now_ns: impl Fn() -> u64,
) -> Result<McapWriter<W>, String> {
    let mut next_flush = now_ns() + flush_period.as_nanos() as u64;
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok((s, recv_ns)) => {
                let t = match s.time_ns() {
                    0 => recv_ns,
                    t => t,
                };
                w.write(s.channel(), t, recv_ns, &s.to_json())?;
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(w),
        }
        let now = now_ns();
        if now >= next_flush {
            next_flush = now + flush_period.as_nanos() as u64;
            w.flush()?;
        }
    }
}

/// The `recorder` metadata record: per topic what was received, dropped,
/// missed and written.
pub fn counts_metadata(
    counts: &[TopicCounts; N_CHANNELS],
    written: &[u64],
) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    for (i, (topic, _)) in PIPELINE_CHANNELS.iter().enumerate() {
        let c = &counts[i];
        m.insert(format!("{topic}.received"), c.received.to_string());
        m.insert(format!("{topic}.dropped"), c.dropped.to_string());
        m.insert(format!("{topic}.missed"), c.missed.to_string());
        m.insert(
            format!("{topic}.written"),
            written.get(i).copied().unwrap_or(0).to_string(),
        );
    }
    m
}

/// One line per topic with any sample, for stderr at exit.
pub fn counts_summary(counts: &[TopicCounts; N_CHANNELS]) -> String {
    let mut parts = Vec::new();
    for (i, (topic, _)) in PIPELINE_CHANNELS.iter().enumerate() {
        let c = &counts[i];
        if c.received + c.missed > 0 {
            parts.push(format!(
                "{topic} {} (dropped {}, missed {})",
                c.received - c.dropped,
                c.dropped,
                c.missed
            ));
        }
    }
    if parts.is_empty() {
        "no sample on any topic".into()
    } else {
        parts.join(", ")
    }
}

/// The CPUs the recorder may use: those no realtime service (priority > 0
/// in `[realtime.services]`) is pinned to; when every online CPU has one
/// (a two-core host), the recorder's own configured CPU, where it runs
/// SCHED_OTHER below them; `None` leaves the affinity as inherited.
pub fn recorder_cpus(config: &Config, online: usize) -> Option<Vec<usize>> {
    let rt: Vec<usize> = config
        .realtime
        .services
        .iter()
        .filter(|(name, s)| name.as_str() != "recorder" && s.priority > 0)
        .map(|(_, s)| s.cpu)
        .collect();
    let free: Vec<usize> = (0..online).filter(|c| !rt.contains(c)).collect();
    if !free.is_empty() {
        return Some(free);
    }
    config
        .realtime
        .services
        .get("recorder")
        .map(|s| vec![s.cpu])
        .filter(|c| c[0] < online)
}

/// Makes the calling thread (and threads it starts later) SCHED_OTHER on
/// `cpus`; says what held, in one line.
pub fn apply_off_realtime(cpus: Option<&[usize]>) -> String {
    // SAFETY: plain syscalls on the calling thread with initialized arguments.
    let other = unsafe {
        let p = libc::sched_param { sched_priority: 0 };
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &p) == 0
    };
    let mut line = if other {
        "recorder: SCHED_OTHER".to_string()
    } else {
        "recorder: could not set SCHED_OTHER".to_string()
    };
    match cpus {
        Some(cpus) => {
            // SAFETY: cpu_set_t is plain data; CPU_SET bounds are checked by the filter.
            let ok = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
                    libc::CPU_SET(c, &mut set);
                }
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
            if ok {
                line.push_str(&format!(", CPUs {cpus:?}"));
            } else {
                line.push_str(&format!(
                    ", could not pin to CPUs {cpus:?} (sched_setaffinity refused)"
                ));
            }
        }
        None => line.push_str(", CPUs as inherited"),
    }
    line
}

#[cfg(test)]
mod tests;

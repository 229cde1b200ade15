//! Per-sensor messages (ROS `sensor_msgs/Imu`, one per sensor, told apart
//! by `frame_id`) → six-sensor samples, by hub time with a bounded wait.
//!
//! Messages whose stamps lie within half a sample period of the open
//! sample's belong to it. The sample is handed on as soon as all six are
//! in, or — when a later sample's message arrives, or `max_wait_ns` after
//! its first message was received — with the missing sensors marked
//! absent (the selector's gap rules then apply). Its sequence number is
//! its hub time in sample periods, so the [`crate::intake::Intake`] after
//! it sees lost samples as gaps and a hub whose clock jumped as a restart.
//! A message from a `frame_id` the segment map does not name is counted,
//! and named once, never guessed.
use crate::ImuMessage;
use crate::udp::Datagram;

/// What the assembler saw, cumulative.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AssemblyCounters {
    pub messages: u64,
    /// Messages of a `frame_id` not in the segment map.
    pub unmapped: u64,
    /// A sensor's second message for the same sample.
    pub duplicates: u64,
    /// Messages for a sample already handed on.
    pub late: u64,
    /// Samples handed on with all six sensors / with some absent.
    pub complete: u64,
    pub partial: u64,
}

struct Open {
    stamp_ns: u64,
    first_recv_ns: u64,
    present: u8,
    quat: [[f64; 4]; 6],
}

/// The assembler of one stream.
pub struct Assembler {
    frame_ids: [String; 6],
    period_ns: u64,
    max_wait_ns: u64,
    open: Option<Open>,
    /// Hub time of the last sample handed on.
    last_stamp_ns: Option<u64>,
    /// Unmapped frame ids already named (at most a few kept).
    named: Vec<String>,
    pub counters: AssemblyCounters,
}

/// The sample period at `rate_hz`, ns, as the assembler takes it.
pub fn period_ns(rate_hz: f64) -> u64 {
    (1e9 / rate_hz.max(1.0)) as u64
}

/// The sequence number of a sample whose hub time is `stamp_ns`: its stamp
/// in sample periods, rounded (what a publisher of per-sensor messages
/// needs to know which sample the chain will call its own).
pub fn seq_of_stamp(stamp_ns: u64, period_ns: u64) -> u64 {
    let p = period_ns.max(1);
    (stamp_ns + p / 2) / p
}

/// What one message did.
#[derive(Debug, Clone, PartialEq)]
pub enum Assembled {
    /// Nothing to hand on yet.
    Pending,
    /// A sample to hand on.
    Sample(Datagram, u64),
    /// A `frame_id` the segment map does not name, seen for the first time.
    Unmapped(String),
}

impl Assembler {
    /// `frame_ids` in segment order (right thigh, shank, foot, left thigh,
    /// shank, foot); samples at `rate_hz`; a sample waits at most
    /// `max_wait_ns` after its first message.
    pub fn new(frame_ids: [String; 6], rate_hz: f64, max_wait_ns: u64) -> Assembler {
        Assembler {
            frame_ids,
            period_ns: period_ns(rate_hz),
            max_wait_ns,
            open: None,
            last_stamp_ns: None,
            named: Vec::new(),
            counters: AssemblyCounters::default(),
        }
    }

    /// One message; what to hand on (the sample with its first receive time).
    pub fn push(&mut self, m: &ImuMessage) -> Assembled {
        self.counters.messages += 1;
        let Some(s) = self.frame_ids.iter().position(|f| *f == m.frame_id) else {
            self.counters.unmapped += 1;
            if !self.named.contains(&m.frame_id) && self.named.len() < 16 {
                self.named.push(m.frame_id.clone());
                return Assembled::Unmapped(m.frame_id.clone());
            }
            return Assembled::Pending;
        };
        let tol = self.period_ns / 2;
        if self.last_stamp_ns.is_some_and(|t| m.stamp_ns <= t + tol)
            && self
                .open
                .as_ref()
                .is_none_or(|o| m.stamp_ns + tol < o.stamp_ns)
        {
            self.counters.late += 1;
            return Assembled::Pending;
        }
        let mut out = Assembled::Pending;
        if let Some(o) = &self.open
            && m.stamp_ns > o.stamp_ns + tol
        {
            out = self.close();
        }
        let o = self.open.get_or_insert(Open {
            stamp_ns: m.stamp_ns,
            first_recv_ns: m.recv_ns,
            present: 0,
            quat: [[1.0, 0.0, 0.0, 0.0]; 6],
        });
        if o.present & (1 << s) != 0 {
            self.counters.duplicates += 1;
            return out;
        }
        o.present |= 1 << s;
        o.quat[s] = m.orientation_wxyz;
        if o.present == 0x3f {
            // Complete: it goes now (a sample closed just before by this
            // message's later stamp cannot also be complete and pending).
            if matches!(out, Assembled::Sample(..)) {
                return out;
            }
            return self.close();
        }
        out
    }

    /// The open sample once it has waited `max_wait_ns` since its first
    /// message (call it on every wake).
    pub fn poll(&mut self, now_ns: u64) -> Assembled {
        match &self.open {
            Some(o) if now_ns.saturating_sub(o.first_recv_ns) >= self.max_wait_ns => self.close(),
            _ => Assembled::Pending,
        }
    }

    fn close(&mut self) -> Assembled {
        let Some(o) = self.open.take() else {
            return Assembled::Pending;
        };
        if o.present == 0x3f {
            self.counters.complete += 1;
        } else {
            self.counters.partial += 1;
        }
        self.last_stamp_ns = Some(o.stamp_ns);
        let seq = seq_of_stamp(o.stamp_ns, self.period_ns);
        Assembled::Sample(
            Datagram {
                present: o.present,
                seq,
                hub_time_ns: o.stamp_ns,
                quat: o.quat,
            },
            o.first_recv_ns,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 5_000_000;

    fn ids() -> [String; 6] {
        core::array::from_fn(|s| format!("imu_{s}"))
    }

    fn msg(s: usize, k: u64, jitter: u64) -> ImuMessage {
        ImuMessage {
            frame_id: format!("imu_{s}"),
            stamp_ns: 1_000 * P + k * P + jitter,
            recv_ns: k * P + 100_000 + s as u64,
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            angular_velocity_rad_s: [0.0; 3],
            linear_acceleration_m_s2: [0.0; 3],
        }
    }

    fn sample(a: Assembled) -> Option<Datagram> {
        match a {
            Assembled::Sample(d, _) => Some(d),
            _ => None,
        }
    }

    #[test]
    fn six_messages_of_one_hub_time_make_one_complete_sample_in_any_order() {
        let mut a = Assembler::new(ids(), 200.0, 3 * P);
        let mut out = Vec::new();
        for k in 0..3 {
            for s in [3usize, 0, 5, 1, 4, 2] {
                if let Some(d) = sample(a.push(&msg(s, k, s as u64 * 10_000))) {
                    out.push(d);
                }
            }
        }
        assert_eq!(out.len(), 3);
        assert!(out.iter().all(|d| d.present == 0x3f));
        assert_eq!(out[1].seq, out[0].seq + 1);
        assert_eq!(out[0].seq, seq_of_stamp(1_000 * P, period_ns(200.0)));
        assert_eq!(a.counters.complete, 3);
    }

    #[test]
    fn a_missing_sensor_is_absent_when_the_next_sample_starts_or_the_wait_ends() {
        let mut a = Assembler::new(ids(), 200.0, 3 * P);
        for s in 0..5 {
            assert_eq!(a.push(&msg(s, 0, 0)), Assembled::Pending);
        }
        let d = sample(a.push(&msg(0, 1, 0))).expect("the next sample closes the open one");
        assert_eq!(d.present, 0x1f);
        // The wait bound: sensor 5 never comes for sample 1 either.
        assert_eq!(a.poll(P + 2 * P), Assembled::Pending);
        let d = sample(a.poll(P + 100_000 + 3 * P)).expect("closed by the wait");
        assert_eq!(d.present, 0x01);
        assert_eq!(a.counters.partial, 2);
    }

    #[test]
    fn unmapped_duplicate_and_late_messages_are_counted_and_named_once() {
        let mut a = Assembler::new(ids(), 200.0, 3 * P);
        let mut stray = msg(0, 0, 0);
        stray.frame_id = "imu_9".into();
        assert_eq!(a.push(&stray), Assembled::Unmapped("imu_9".into()));
        assert_eq!(a.push(&stray), Assembled::Pending, "named once");
        a.push(&msg(0, 0, 0));
        a.push(&msg(0, 0, 0));
        assert_eq!(a.counters.duplicates, 1);
        for s in 1..6 {
            a.push(&msg(s, 0, 0));
        }
        assert_eq!(a.counters.complete, 1);
        a.push(&msg(2, 0, 0));
        assert_eq!(a.counters.late, 1, "sample 0 was handed on already");
        assert_eq!(a.counters.unmapped, 2);
    }
}

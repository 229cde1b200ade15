//! Datagrams (or assembled per-sensor messages) → the chain's
//! [`ImuSample`]s, with everything a network does wrong counted: refused
//! datagrams, duplicates, reordered (late) samples, lost samples, a hub
//! restart that resets the sequence, non-finite or non-unit quaternions
//! (that sensor marked absent), and the message rate against the nominal.
use tandem_contract::sample::{Header, ImuSample};

use crate::udp::{self, Datagram, DatagramError};

/// A quaternion whose norm is further than this from 1 is refused.
pub const UNIT_TOLERANCE: f64 = 0.01;
/// A sequence this far below (or above) the last one is a hub restart, not a
/// late sample (or that many lost ones).
pub const RESTART_GAP: u64 = 1000;

/// What the intake saw, cumulative.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntakeCounters {
    /// Samples handed on.
    pub samples: u64,
    /// Datagrams refused by the parser.
    pub refused: u64,
    /// Samples seen twice (same sequence), dropped.
    pub duplicates: u64,
    /// Samples older than the last one handed on, dropped.
    pub reordered: u64,
    /// Samples missing between two handed on (sequence gaps).
    pub lost: u64,
    /// Sequence resets (the hub restarted).
    pub restarts: u64,
    /// Sensors refused for a non-finite or non-unit quaternion.
    pub bad_quaternions: u64,
}

/// The message rate, from receive times: an exponential mean of the
/// interval over about 50 samples.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RateMeter {
    last_ns: Option<u64>,
    mean_interval_s: Option<f64>,
}

impl RateMeter {
    pub fn on_sample(&mut self, recv_ns: u64) {
        if let Some(last) = self.last_ns
            && recv_ns > last
        {
            let dt = (recv_ns - last) as f64 * 1e-9;
            self.mean_interval_s = Some(match self.mean_interval_s {
                Some(m) => m + (dt - m) / 50.0,
                None => dt,
            });
        }
        self.last_ns = Some(recv_ns);
    }

    /// Samples per second (0 before two samples).
    pub fn hz(&self) -> f64 {
        self.mean_interval_s
            .filter(|&m| m > 0.0)
            .map_or(0.0, |m| 1.0 / m)
    }

    /// Whether the rate is off `nominal_hz` by more than 10 % (false
    /// before a rate is known).
    pub fn off(&self, nominal_hz: f64) -> bool {
        let hz = self.hz();
        hz > 0.0 && (hz - nominal_hz).abs() > 0.1 * nominal_hz
    }
}

/// The intake of one stream.
#[derive(Debug, Clone, Default)]
pub struct Intake {
    last_seq: Option<u64>,
    out_seq: u64,
    pub counters: IntakeCounters,
    pub rate: RateMeter,
    /// Hub time of the last sample handed on, ns (0 if none).
    pub last_hub_time_ns: u64,
}

/// A usable orientation: finite and of unit norm within [`UNIT_TOLERANCE`].
pub fn unit_quaternion(q: &[f64; 4]) -> bool {
    let n2: f64 = q.iter().map(|v| v * v).sum();
    n2.is_finite() && (n2.sqrt() - 1.0).abs() <= UNIT_TOLERANCE
}

impl Intake {
    pub fn new() -> Intake {
        Intake::default()
    }

    /// One received datagram at CLOCK_MONOTONIC `recv_ns`: the sample to
    /// hand on, or why not (a parse refusal; `Ok(None)` for a duplicate
    /// or late one, counted).
    pub fn on_datagram(
        &mut self,
        bytes: &[u8],
        recv_ns: u64,
    ) -> Result<Option<ImuSample>, DatagramError> {
        let d = match udp::parse(bytes) {
            Ok(d) => d,
            Err(e) => {
                self.counters.refused += 1;
                return Err(e);
            }
        };
        Ok(self.on_sample(&d, recv_ns))
    }

    /// One six-sensor sample (a datagram, or per-sensor messages assembled).
    pub fn on_sample(&mut self, d: &Datagram, recv_ns: u64) -> Option<ImuSample> {
        match self.last_seq {
            Some(last) if d.seq == last => {
                self.counters.duplicates += 1;
                return None;
            }
            Some(last) if d.seq < last && last - d.seq < RESTART_GAP => {
                self.counters.reordered += 1;
                return None;
            }
            Some(last) if d.seq < last => {
                self.counters.restarts += 1;
                self.out_seq = self.out_seq.wrapping_add(1);
            }
            Some(last) if d.seq - last > RESTART_GAP => {
                // A jump far ahead is a hub that restarted elsewhere in its
                // numbering (or garbage), not that many lost samples.
                self.counters.restarts += 1;
                self.out_seq = self.out_seq.wrapping_add(1);
            }
            Some(last) => {
                let gap = d.seq - last - 1;
                self.counters.lost += gap;
                self.out_seq = self.out_seq.wrapping_add(1 + gap);
            }
            None => {}
        }
        self.last_seq = Some(d.seq);
        let mut present = d.present & 0x3f;
        let mut quat = [[1.0, 0.0, 0.0, 0.0]; 6];
        for (s, q) in d.quat.iter().enumerate() {
            if present & (1 << s) == 0 {
                continue;
            }
            if unit_quaternion(q) {
                quat[s] = *q;
            } else {
                present &= !(1 << s);
                self.counters.bad_quaternions += 1;
            }
        }
        self.counters.samples += 1;
        self.rate.on_sample(recv_ns);
        self.last_hub_time_ns = d.hub_time_ns;
        Some(ImuSample {
            header: Header::new(0, recv_ns),
            stamp_ns: recv_ns,
            seq: self.out_seq,
            present,
            reserved: [0; 7],
            quat,
            gyro_rad_s: [[0.0; 3]; 6],
            accel_m_s2: [[0.0; 3]; 6],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(seq: u64) -> Datagram {
        Datagram {
            present: 0x3f,
            seq,
            hub_time_ns: seq.wrapping_mul(5_000_000),
            quat: [[1.0, 0.0, 0.0, 0.0]; 6],
        }
    }

    #[test]
    fn duplicates_late_samples_gaps_and_restarts_are_counted_and_the_output_stays_ordered() {
        let mut i = Intake::new();
        let mut seqs = Vec::new();
        for (k, s) in [10u64, 11, 11, 13, 12, 14, 3, 4].into_iter().enumerate() {
            if let Some(out) = i.on_sample(&d(s), k as u64 * 5_000_000) {
                seqs.push(out.seq);
            }
        }
        assert_eq!(seqs, vec![0, 1, 3, 4]);
        let c = i.counters;
        assert_eq!(
            (c.duplicates, c.reordered, c.lost),
            (1, 3, 1),
            "12, 3 and 4 are late"
        );
        assert_eq!(c.restarts, 0, "3 after 14 is late, not a restart");
        let mut j = Intake::new();
        j.on_sample(&d(5000), 0);
        let out = j
            .on_sample(&d(1), 5_000_000)
            .expect("a restarted hub is taken");
        assert_eq!((out.seq, j.counters.restarts), (1, 1));
        // Far ahead: a restart too, not millions of lost samples.
        let out = j.on_sample(&d(u64::MAX), 10_000_000).unwrap();
        assert_eq!((out.seq, j.counters.restarts, j.counters.lost), (2, 2, 0));
    }

    #[test]
    fn a_bad_quaternion_marks_its_sensor_absent() {
        let mut i = Intake::new();
        let mut x = d(1);
        x.quat[2] = [f64::NAN, 0.0, 0.0, 0.0];
        x.quat[4] = [2.0, 0.0, 0.0, 0.0];
        x.present = 0x3f & !0x01;
        let out = i.on_sample(&x, 0).unwrap();
        assert_eq!(out.present, 0x3f & !0x01 & !0x04 & !0x10);
        assert_eq!(i.counters.bad_quaternions, 2);
        assert_eq!(out.quat[1], [1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn the_rate_is_measured_and_judged_against_the_nominal() {
        let mut r = RateMeter::default();
        for k in 0..200u64 {
            r.on_sample(k * 5_000_000);
        }
        assert!((r.hz() - 200.0).abs() < 1e-6);
        assert!(!r.off(200.0));
        for k in 200..600u64 {
            r.on_sample(200 * 5_000_000 + (k - 200) * 7_000_000);
        }
        assert!(
            r.off(200.0),
            "143 Hz is off 200 Hz by more than 10 %: {}",
            r.hz()
        );
    }
}

//! One teacher sample between the hosts: a fixed 96-byte little-endian
//! message (zenoh payload), so either side can check it before use.
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `TDMR` |
//! | 4..6 | version (1) |
//! | 6..8 | reserved (0) |
//! | 8..16 | sequence (u64, +1 per sample, restarts at 0) |
//! | 16..24 | origin time: the sample's time on the teacher host's CLOCK_MONOTONIC, ns |
//! | 24..72 | six joint angles, rad (f64; right hip, knee, ankle, left hip, knee, ankle) |
//! | 72 | valid joints (bit i = joint i) |
//! | 73 | IMUs present (bit s) |
//! | 74..80 | reserved (0) |
//! | 80..88 | the teacher's own seq of the IMU sample (u64) |
//! | 88..96 | reserved (0) |
use tandem_contract::{JointArray, N_JOINTS};

pub const MAGIC: [u8; 4] = *b"TDMR";
pub const VERSION: u16 = 1;
pub const LEN: usize = 96;

/// A teacher sample on the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub seq: u64,
    /// On the sender's clock, ns.
    pub origin_ns: u64,
    pub theta_rad: JointArray,
    pub valid: u8,
    pub imu_present: u8,
    pub imu_seq: u64,
}

/// Why a message was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    Length(usize),
    Magic,
    Version(u16),
    /// A valid joint's angle is not finite.
    NotFinite,
}

pub fn encode(s: &Sample) -> [u8; LEN] {
    let mut b = [0u8; LEN];
    b[0..4].copy_from_slice(&MAGIC);
    b[4..6].copy_from_slice(&VERSION.to_le_bytes());
    b[8..16].copy_from_slice(&s.seq.to_le_bytes());
    b[16..24].copy_from_slice(&s.origin_ns.to_le_bytes());
    for (j, v) in s.theta_rad.iter().enumerate() {
        b[24 + 8 * j..32 + 8 * j].copy_from_slice(&v.to_le_bytes());
    }
    b[72] = s.valid;
    b[73] = s.imu_present;
    b[80..88].copy_from_slice(&s.imu_seq.to_le_bytes());
    b
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

pub fn decode(b: &[u8]) -> Result<Sample, Refused> {
    if b.len() != LEN {
        return Err(Refused::Length(b.len()));
    }
    if b[0..4] != MAGIC {
        return Err(Refused::Magic);
    }
    let version = u16::from_le_bytes([b[4], b[5]]);
    if version != VERSION {
        return Err(Refused::Version(version));
    }
    let mut theta = [0.0; N_JOINTS];
    for (j, v) in theta.iter_mut().enumerate() {
        *v = f64::from_bits(u64_at(b, 24 + 8 * j));
    }
    let valid = b[72] & 0x3f;
    if theta
        .iter()
        .enumerate()
        .any(|(j, v)| valid & (1 << j) != 0 && !v.is_finite())
    {
        return Err(Refused::NotFinite);
    }
    Ok(Sample {
        seq: u64_at(b, 8),
        origin_ns: u64_at(b, 16),
        theta_rad: theta,
        valid,
        imu_present: b[73],
        imu_seq: u64_at(b, 80),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sample_survives_the_wire_and_junk_is_refused_by_name() {
        let s = Sample {
            seq: 7,
            origin_ns: 123_456_789,
            theta_rad: [0.1, -0.2, 0.3, -0.4, 0.5, f64::NAN],
            valid: 0x1f,
            imu_present: 0x3f,
            imu_seq: 99,
        };
        let b = encode(&s);
        let d = decode(&b).unwrap();
        assert_eq!(
            (d.seq, d.origin_ns, d.valid, d.imu_seq),
            (7, 123_456_789, 0x1f, 99)
        );
        assert_eq!(&d.theta_rad[..5], &s.theta_rad[..5]);
        assert_eq!(decode(&b[..95]), Err(Refused::Length(95)));
        let mut bad = b;
        bad[0] = b'X';
        assert_eq!(decode(&bad), Err(Refused::Magic));
        let mut bad = b;
        bad[4] = 2;
        assert_eq!(decode(&bad), Err(Refused::Version(2)));
        let mut bad = b;
        bad[72] = 0x3f;
        assert_eq!(
            decode(&bad),
            Err(Refused::NotFinite),
            "a NaN on a valid joint"
        );
    }
}

//! The UDP datagram of the teacher's suit: one datagram per 200 Hz sample,
//! all six sensors, for a lab that bridges its hub's SDK to a plain stream.
//!
//! Layout, little-endian, 216 bytes, no padding:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `TDMI` |
//! | 4 | 2 | version, u16 = [`VERSION`] |
//! | 6 | 1 | present mask, u8: bit `s` = sensor `s` delivered (segment order: right thigh, shank, foot, left thigh, shank, foot) |
//! | 7 | 1 | reserved, 0 |
//! | 8 | 8 | sequence, u64: +1 per sample; a gap is a lost sample, a smaller one a hub restart |
//! | 16 | 8 | hub time, u64 ns (the hub's clock; Unix epoch when it has one) |
//! | 24 | 192 | six orientations, each (w, x, y, z) f64, sensor → world |
//!
//! Anything else — another length, magic or version, a reserved byte not
//! 0 — is refused by [`parse`] and counted by the receiver.

/// Datagram magic.
pub const MAGIC: [u8; 4] = *b"TDMI";
/// The version this build reads and writes.
pub const VERSION: u16 = 1;
/// Bytes of a datagram.
pub const LEN: usize = 216;

/// One datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Datagram {
    pub present: u8,
    pub seq: u64,
    pub hub_time_ns: u64,
    /// (w, x, y, z) per sensor, in segment order.
    pub quat: [[f64; 4]; 6],
}

/// Why a datagram was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatagramError {
    /// Not [`LEN`] bytes.
    Length(usize),
    Magic,
    Version(u16),
    Reserved,
}

impl core::fmt::Display for DatagramError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            DatagramError::Length(n) => write!(
                f,
                "a datagram of {n} bytes: a suit datagram is {LEN} bytes (docs/imu-network.md)"
            ),
            DatagramError::Magic => write!(
                f,
                "not a suit datagram (magic is not TDMI): check what sends to imu.udp.address"
            ),
            DatagramError::Version(v) => write!(
                f,
                "suit datagram version {v}: this build reads version {VERSION}; update the sender or tandem"
            ),
            DatagramError::Reserved => write!(
                f,
                "suit datagram with a non-zero reserved byte: the sender writes another layout"
            ),
        }
    }
}

/// Parses one datagram. Never panics; the values are not checked here
/// (non-finite or non-unit quaternions are the assembler's to refuse).
pub fn parse(b: &[u8]) -> Result<Datagram, DatagramError> {
    if b.len() != LEN {
        return Err(DatagramError::Length(b.len()));
    }
    if b[0..4] != MAGIC {
        return Err(DatagramError::Magic);
    }
    let version = u16::from_le_bytes([b[4], b[5]]);
    if version != VERSION {
        return Err(DatagramError::Version(version));
    }
    if b[7] != 0 {
        return Err(DatagramError::Reserved);
    }
    let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"));
    let f64_at = |o: usize| f64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"));
    let mut quat = [[0.0; 4]; 6];
    for (s, q) in quat.iter_mut().enumerate() {
        for (k, v) in q.iter_mut().enumerate() {
            *v = f64_at(24 + (s * 4 + k) * 8);
        }
    }
    Ok(Datagram {
        present: b[6],
        seq: u64_at(8),
        hub_time_ns: u64_at(16),
        quat,
    })
}

/// Writes `d` as a datagram (for senders and tests).
pub fn encode(d: &Datagram) -> [u8; LEN] {
    let mut b = [0u8; LEN];
    b[0..4].copy_from_slice(&MAGIC);
    b[4..6].copy_from_slice(&VERSION.to_le_bytes());
    b[6] = d.present;
    b[8..16].copy_from_slice(&d.seq.to_le_bytes());
    b[16..24].copy_from_slice(&d.hub_time_ns.to_le_bytes());
    for (s, q) in d.quat.iter().enumerate() {
        for (k, v) in q.iter().enumerate() {
            let o = 24 + (s * 4 + k) * 8;
            b[o..o + 8].copy_from_slice(&v.to_le_bytes());
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Datagram {
        let mut quat = [[1.0, 0.0, 0.0, 0.0]; 6];
        quat[3] = [0.5, -0.5, 0.5, -0.5];
        Datagram {
            present: 0x3f,
            seq: 7,
            hub_time_ns: 1_700_000_000_123_456_789,
            quat,
        }
    }

    #[test]
    fn a_datagram_round_trips_bit_exactly() {
        let d = sample();
        let b = encode(&d);
        assert_eq!(&b[0..4], b"TDMI");
        assert_eq!(parse(&b), Ok(d));
        // The documented offsets.
        assert_eq!(u64::from_le_bytes(b[8..16].try_into().unwrap()), 7);
        assert_eq!(
            f64::from_le_bytes(b[24 + 12 * 8..24 + 13 * 8].try_into().unwrap()),
            0.5
        );
    }

    #[test]
    fn anything_else_is_refused_with_its_reason() {
        let b = encode(&sample());
        assert_eq!(parse(&b[..215]), Err(DatagramError::Length(215)));
        let mut m = b;
        m[0] = b'X';
        assert_eq!(parse(&m), Err(DatagramError::Magic));
        let mut v = b;
        v[4] = 2;
        assert_eq!(parse(&v), Err(DatagramError::Version(2)));
        let mut r = b;
        r[7] = 1;
        assert_eq!(parse(&r), Err(DatagramError::Reserved));
        assert!(DatagramError::Length(3).to_string().contains("216 bytes"));
    }
}

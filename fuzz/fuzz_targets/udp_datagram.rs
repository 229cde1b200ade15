//! Arbitrary bytes as the suit's UDP datagrams (docs/imu-network.md): the
//! parser never panics, whatever it accepts re-encodes to the same bytes,
//! and the intake — fed the input as a stream of datagram-sized records —
//! never panics, hands on only unit quaternions of present sensors and
//! accounts for every datagram (a sample, refused, a duplicate or late).
#![no_main]

use libfuzzer_sys::fuzz_target;
use tandem_imu_net::intake::{Intake, unit_quaternion};
use tandem_imu_net::udp;

fuzz_target!(|input: &[u8]| {
    if let Ok(d) = udp::parse(input) {
        assert_eq!(input.len(), udp::LEN);
        assert_eq!(&udp::encode(&d)[..], input, "re-encodes to its own bytes");
    }
    let mut intake = Intake::new();
    let mut seen = 0u64;
    // Records of LEN bytes, and the input's own length once, in turn.
    for (k, rec) in input
        .chunks(udp::LEN)
        .chain(std::iter::once(input))
        .enumerate()
    {
        seen += 1;
        if let Ok(Some(s)) = intake.on_datagram(rec, k as u64 * 5_000_000) {
            assert_eq!(s.present & !0x3f, 0);
            for (i, q) in s.quat.iter().enumerate() {
                if s.present & (1 << i) != 0 {
                    assert!(unit_quaternion(q), "sensor {i}: {q:?}");
                }
            }
        }
    }
    let c = intake.counters;
    assert_eq!(
        c.samples + c.refused + c.duplicates + c.reordered,
        seen,
        "{c:?}"
    );
});

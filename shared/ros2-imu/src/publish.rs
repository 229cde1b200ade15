//! The suit driver's side of [`crate::subscribe`]: a DDS writer of
//! `sensor_msgs/msg/Imu`, six samples per suit sample (one per sensor,
//! told apart by `header.frame_id`, all with the sample's stamp).
//!
//! For measuring the transport (bench/src/bin/teacher_transport.rs, `tandem
//! audit --teacher ros2`) and for a lab without the suit's own driver. The
//! writer has what the reader of [`crate::subscribe`] asks for from the
//! same [`Ros2Config`]: DDS topic `rt/<topic>`, type
//! [`crate::IMU_TYPE_NAME`], plain CDR little endian, the config's
//! reliability, KEEP_LAST `depth`, volatile durability. A plain DDS
//! participant, like the reader; [`Ros2Publisher::write`] serializes and
//! sends on the caller's thread.

use rustdds::no_key::DataWriter;
use rustdds::{CDRSerializerAdapter, DataWriterStatus, DomainParticipant, StatusEvented};

use crate::msg::{Header, Imu, Quaternion, Time};
use crate::{Joined, Ros2Config, dds_fail};

type ImuWriter = DataWriter<Imu, CDRSerializerAdapter<Imu>>;

/// A DDS writer of the suit's topic; dropping it leaves the domain.
pub struct Ros2Publisher {
    writer: ImuWriter,
    dds_topic: String,
    /// Readers matched, as the writer's status events last said.
    matched: i32,
    /// Kept for as long as the writer (it owns the DDS threads).
    _participant: DomainParticipant,
}

/// One sensor's sample as a ROS 2 driver of the suit sends it: `frame_id`,
/// the stamp (ns since the Unix epoch), the orientation (w, x, y, z)
/// sensor → world; no rates or accelerations (zero, covariances zero).
pub fn imu_message(frame_id: &str, stamp_ns: u64, orientation_wxyz: [f64; 4]) -> Imu {
    let [w, x, y, z] = orientation_wxyz;
    Imu {
        header: Header {
            stamp: Time {
                sec: (stamp_ns / 1_000_000_000).min(i32::MAX as u64) as i32,
                nanosec: (stamp_ns % 1_000_000_000) as u32,
            },
            frame_id: frame_id.to_string(),
        },
        orientation: Quaternion { x, y, z, w },
        ..Imu::default()
    }
}

/// Joins DDS domain `cfg.domain_id` with a writer on `cfg.topic` (readers
/// match later: see [`Ros2Publisher::matched`]), or the one-line error why
/// it could not.
pub fn advertise(cfg: &Ros2Config) -> Result<Ros2Publisher, String> {
    // The reader's participant, topic and QoS (crate::subscribe), so that the two match.
    let Joined {
        participant,
        topic,
        qos,
        dds_topic,
    } = Joined::new(cfg, "subscriber's")?;
    let dds_fail = |what: &str, e: &dyn std::fmt::Display| dds_fail(&dds_topic, what, e);
    let publisher = participant
        .create_publisher(&qos)
        .map_err(|e| dds_fail("publisher", &e))?;
    let writer: ImuWriter = publisher
        .create_datawriter_no_key_cdr(&topic, Some(qos))
        .map_err(|e| dds_fail("writer", &e))?;
    Ok(Ros2Publisher {
        writer,
        dds_topic,
        matched: 0,
        _participant: participant,
    })
}

impl Ros2Publisher {
    /// The DDS topic written, e.g. `rt/mcs_imu`.
    pub fn dds_topic(&self) -> &str {
        &self.dds_topic
    }

    /// Readers matched now (discovery and QoS agree); until one is, samples
    /// go nowhere.
    pub fn matched(&mut self) -> i32 {
        while let Some(status) = self.writer.try_recv_status() {
            if let DataWriterStatus::PublicationMatched { current, .. } = status {
                self.matched = current.count();
            }
        }
        self.matched
    }

    /// Writes one sample to every matched reader.
    pub fn write(&self, imu: Imu) -> Result<(), String> {
        self.writer.write(imu, None).map_err(|e| {
            format!(
                "cannot write on {} ({e}): a reliable reader is not keeping up, or the participant stopped; use best effort or restart",
                self.dds_topic
            )
        })
    }

    /// One suit sample: a message per sensor `s` present in `present` (bit
    /// `s`), `frame_ids[s]`, orientation `quat[s]`, all stamped `stamp_ns`.
    pub fn publish_sample(
        &self,
        frame_ids: &[String; 6],
        stamp_ns: u64,
        quat: &[[f64; 4]; 6],
        present: u8,
    ) -> Result<(), String> {
        for (s, (id, q)) in frame_ids.iter().zip(quat).enumerate() {
            if present & (1 << s) != 0 {
                self.write(imu_message(id, stamp_ns, *q))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::RepresentationIdentifier;
    use rustdds::no_key::{DeserializerAdapter, SerializerAdapter};

    #[test]
    fn a_sample_decodes_back_through_the_readers_decoder() {
        let m = imu_message("imu_3", 1_700_000_000_123_456_789, [0.9, 0.1, 0.2, 0.3]);
        let bytes = CDRSerializerAdapter::<Imu>::to_bytes(&m).unwrap();
        // The layout of msg.rs's hand-encoded sample: "imu_3" pads to 24.
        assert_eq!(bytes.len(), 24 + 32 + 72 + 24 + 72 + 24 + 72);
        assert_eq!(
            CDRSerializerAdapter::<Imu>::output_encoding(),
            RepresentationIdentifier::CDR_LE
        );
        let back = rustdds::CDRDeserializerAdapter::<Imu>::from_bytes(
            &bytes,
            RepresentationIdentifier::CDR_LE,
        )
        .unwrap();
        assert_eq!(back, m);
        let got = back.into_message(5);
        assert_eq!(got.frame_id, "imu_3");
        assert_eq!(got.stamp_ns, 1_700_000_000_123_456_789);
        assert_eq!(got.orientation_wxyz, [0.9, 0.1, 0.2, 0.3]);
    }

    #[test]
    fn bad_configs_are_one_line_errors_with_the_fix() {
        for (cfg, needle) in [
            (
                Ros2Config {
                    domain_id: 233,
                    ..Ros2Config::default()
                },
                "out of range",
            ),
            (
                Ros2Config {
                    depth: 0,
                    ..Ros2Config::default()
                },
                "at least 1",
            ),
            (
                Ros2Config {
                    topic: "9x".into(),
                    ..Ros2Config::default()
                },
                "not a valid ROS name",
            ),
        ] {
            let Err(e) = advertise(&cfg) else {
                panic!("{cfg:?} advertised");
            };
            assert!(e.contains(needle), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }
}

//! `sensor_msgs/msg/Imu` and the messages it is made of, field for field
//! in ROS 2's order: serde's struct order is the CDR layout.

use serde::{Deserialize, Serialize};
use tandem_imu_net::ImuMessage;

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// ns since the epoch; 0 for a time before it.
    pub fn as_ns(&self) -> u64 {
        if self.sec < 0 {
            0
        } else {
            self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec)
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Quaternion`: x, y, z, w (ROS's order).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `sensor_msgs/msg/Imu` (DDS type `sensor_msgs::msg::dds_::Imu_`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: [f64; 9],
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: [f64; 9],
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: [f64; 9],
}

impl Imu {
    /// The transport-neutral message, received at `recv_ns`
    /// (CLOCK_MONOTONIC); the quaternion reordered to (w, x, y, z).
    pub fn into_message(self, recv_ns: u64) -> ImuMessage {
        let q = self.orientation;
        let (w, a) = (self.angular_velocity, self.linear_acceleration);
        ImuMessage {
            stamp_ns: self.header.stamp.as_ns(),
            frame_id: self.header.frame_id,
            recv_ns,
            orientation_wxyz: [q.w, q.x, q.y, q.z],
            angular_velocity_rad_s: [w.x, w.y, w.z],
            linear_acceleration_m_s2: [a.x, a.y, a.z],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustdds::RepresentationIdentifier;
    use rustdds::no_key::DeserializerAdapter;

    /// XCDR1 little endian, laid out by hand: doubles aligned to 8 from the
    /// start of the payload (after the 4-byte encapsulation header).
    fn hand_encoded() -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&12i32.to_le_bytes()); // sec
        b.extend_from_slice(&345u32.to_le_bytes()); // nanosec
        b.extend_from_slice(&6u32.to_le_bytes()); // "imu_3\0"
        b.extend_from_slice(b"imu_3\0");
        while b.len() % 8 != 0 {
            b.push(0);
        }
        let mut f64s = |vs: &[f64]| {
            for v in vs {
                b.extend_from_slice(&v.to_le_bytes());
            }
        };
        let cov = |first: f64| std::array::from_fn::<f64, 9, _>(|i| first + i as f64);
        f64s(&[0.1, 0.2, 0.3, 0.9]); // x y z w
        f64s(&cov(100.0));
        f64s(&[1.0, 2.0, 3.0]);
        f64s(&cov(200.0));
        f64s(&[4.0, 5.0, 6.0]);
        f64s(&cov(300.0));
        b
    }

    #[test]
    fn decodes_ros2_cdr_and_reorders_the_quaternion() {
        let bytes = hand_encoded();
        assert_eq!(bytes.len(), 24 + 32 + 72 + 24 + 72 + 24 + 72);
        let imu: Imu = rustdds::CDRDeserializerAdapter::<Imu>::from_bytes(
            &bytes,
            RepresentationIdentifier::CDR_LE,
        )
        .expect("decodes");
        assert_eq!(imu.header.frame_id, "imu_3");
        assert_eq!(imu.orientation_covariance[8], 108.0);
        assert_eq!(imu.linear_acceleration_covariance[0], 300.0);
        let m = imu.into_message(7);
        assert_eq!(m.frame_id, "imu_3");
        assert_eq!(m.stamp_ns, 12_000_000_345);
        assert_eq!(m.recv_ns, 7);
        assert_eq!(m.orientation_wxyz, [0.9, 0.1, 0.2, 0.3]);
        assert_eq!(m.angular_velocity_rad_s, [1.0, 2.0, 3.0]);
        assert_eq!(m.linear_acceleration_m_s2, [4.0, 5.0, 6.0]);
    }

    #[test]
    fn a_stamp_before_the_epoch_is_none() {
        assert_eq!(
            Time {
                sec: -1,
                nanosec: 5
            }
            .as_ns(),
            0
        );
    }
}

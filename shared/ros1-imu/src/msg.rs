//! `sensor_msgs/Imu` and the messages it is made of, as ROS 1 sends them.
//!
//! Written out by hand (no ROS install, no code generation at build time):
//! the field order is the wire order of TCPROS, the md5sum and the full
//! definition (`gendeps --cat`) are what a ROS 1 publisher of
//! `sensor_msgs/Imu` checks against in the connection header.

use roslibrust::RosMessageType;
use serde::{Deserialize, Serialize};

/// ROS 1 `time`: seconds and nanoseconds since the publisher's epoch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub secs: u32,
    pub nsecs: u32,
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub seq: u32,
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/Quaternion`: note the order x, y, z, w.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `sensor_msgs/Imu`.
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

/// ROS 1 type name of [`Imu`].
pub const IMU_TYPE: &str = "sensor_msgs/Imu";
/// md5sum of `sensor_msgs/Imu` (ROS 1, unchanged since its first release).
pub const IMU_MD5SUM: &str = "6a62c6daae103f4ff57a132d6f95cec2";
/// The full definition of `sensor_msgs/Imu` with its dependencies, as
/// `gendeps --cat` prints it (sent in the connection header).
pub const IMU_DEFINITION: &str = include_str!("msg/sensor_msgs_Imu.def");

impl RosMessageType for Imu {
    const DESCRIPTION: roslibrust::MessageDescriptor = roslibrust::MessageDescriptor::new::<Self>(
        IMU_TYPE,
        IMU_MD5SUM,
        IMU_DEFINITION,
        "",
        &[0; 32],
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn md5sum_is_that_of_the_definition() {
        let md5 = roslibrust::md5sum::from_message_definition(IMU_TYPE, IMU_DEFINITION).unwrap();
        assert_eq!(md5, IMU_MD5SUM);
    }

    #[test]
    fn wire_layout_round_trips() {
        let imu = Imu {
            header: Header {
                seq: 7,
                stamp: Time {
                    secs: 1_700_000_000,
                    nsecs: 5,
                },
                frame_id: "imu_3".into(),
            },
            orientation: Quaternion {
                x: 0.1,
                y: 0.2,
                z: 0.3,
                w: 0.9,
            },
            orientation_covariance: [1.0; 9],
            angular_velocity: Vector3 {
                x: 1.0,
                y: 2.0,
                z: 3.0,
            },
            angular_velocity_covariance: [2.0; 9],
            linear_acceleration: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 9.81,
            },
            linear_acceleration_covariance: [3.0; 9],
        };
        let bytes = roslibrust_serde_rosmsg::to_vec(&imu).unwrap();
        // 4 (length) + 4 seq + 8 stamp + 4+5 frame_id + 4·8 quaternion
        // + 3·(9·8 covariance) + 2·(3·8 vectors) = 4 + 21 + 32 + 216 + 48.
        assert_eq!(bytes.len(), 4 + 21 + 32 + 216 + 48);
        let back: Imu = roslibrust_serde_rosmsg::from_slice(&bytes).unwrap();
        assert_eq!(back, imu);
    }
}

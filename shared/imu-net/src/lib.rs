//! The teacher's IMU suit from the lab's network.
//!
//! A hub (Tech-HUB V3 or a bridge of its SDK) sends every sensor's
//! orientation as its own message — ROS 1 or ROS 2 `sensor_msgs/Imu`, told
//! apart by `header.frame_id` — or all six in one UDP datagram. Each
//! transport turns what it receives into [`ImuMessage`]s on a non-realtime
//! thread; they are assembled into the 200 Hz, six-IMU samples the chain
//! takes (`tandem_contract::sample::ImuSample`, topic `tandem/imu_raw`).
//!
//! Units and conventions: orientation is the unit quaternion (w, x, y, z)
//! from the sensor frame to the hub's world frame as the hub's fusion
//! reports it; angular velocity rad/s and linear acceleration m/s² in the
//! sensor frame (ROS REP 103/145). Times are ns.

pub mod assemble;
pub mod intake;
pub mod udp;

/// One sensor's message as a transport received it.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuMessage {
    /// Which sensor: the message's `header.frame_id` (ROS), or the
    /// transport's own name for the slot (UDP: `imu_0` … `imu_5`).
    pub frame_id: String,
    /// The message's own stamp (`header.stamp`: the hub's clock, ns since
    /// its epoch — for ROS the Unix epoch); 0 when the message has none.
    pub stamp_ns: u64,
    /// CLOCK_MONOTONIC when this process received it, ns.
    pub recv_ns: u64,
    /// Orientation (w, x, y, z), sensor → world; not checked here.
    pub orientation_wxyz: [f64; 4],
    /// Angular velocity in the sensor frame, rad/s.
    pub angular_velocity_rad_s: [f64; 3],
    /// Linear acceleration (specific force) in the sensor frame, m/s².
    pub linear_acceleration_m_s2: [f64; 3],
}

#!/usr/bin/python3
"""A stand-in for the suit's ROS 1 driver, for the tests of tandem-ros1-imu.

    publish_imu.py imu TOPIC [RATE_HZ]     six sensor_msgs/Imu per tick,
                                           frame_id imu_0 … imu_5
    publish_imu.py string TOPIC [RATE_HZ]  std_msgs/String (the wrong type)

The values are exact binary fractions so that the subscriber can compare
them bit for bit: sensor i sends orientation (x, y, z, w) =
(0.125·(i+1), -0.25, 0.0625·(i+1), 0.5), angular velocity
(i/8, 2i/8, 3i/8) and linear acceleration (0, 0, 9.8125). Runs with
ROS_MASTER_URI from the environment until killed.
"""

import sys
import time


def main():
    kind = sys.argv[1]
    topic = sys.argv[2]
    rate_hz = float(sys.argv[3]) if len(sys.argv) > 3 else 200.0

    import rospy

    rospy.init_node("suit_driver_" + kind, anonymous=False, disable_signals=True)
    if kind == "imu":
        from sensor_msgs.msg import Imu

        pub = rospy.Publisher(topic, Imu, queue_size=100, tcp_nodelay=True)
        msgs = []
        for i in range(6):
            m = Imu()
            m.header.frame_id = "imu_%d" % i
            m.orientation.x = 0.125 * (i + 1)
            m.orientation.y = -0.25
            m.orientation.z = 0.0625 * (i + 1)
            m.orientation.w = 0.5
            m.angular_velocity.x = i / 8.0
            m.angular_velocity.y = 2 * i / 8.0
            m.angular_velocity.z = 3 * i / 8.0
            m.linear_acceleration.z = 9.8125
            msgs.append(m)
    else:
        from std_msgs.msg import String

        pub = rospy.Publisher(topic, String, queue_size=100)
    print("ready", flush=True)

    period = 1.0 / rate_hz
    next_t = time.monotonic()
    seq = 0
    while not rospy.is_shutdown():
        if kind == "imu":
            stamp = rospy.Time.now()
            for m in msgs:
                m.header.seq = seq
                m.header.stamp = stamp
                pub.publish(m)
        else:
            pub.publish(String(data="not an imu %d" % seq))
        seq += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.5:
            # Far behind (a loaded machine): do not burst to catch up.
            next_t = time.monotonic()


if __name__ == "__main__":
    main()

#!/usr/bin/python3
"""The teacher's suit as a ROS 1 driver publishes it: every 5 ms six
sensor_msgs/Imu on one topic, frame_id imu_0 … imu_5, one stamp per tick.

Usage: ros1_suit_publisher.py TOPIC STAND_SAMPLES

For the first STAND_SAMPLES ticks every orientation is the identity (the
teacher stands still for the standing calibration); then sensor s holds
the unit quaternion POSE[s] (below), the same in the test that checks them
bit for bit. ROS_MASTER_URI from the environment; runs until killed.
"""
import sys
import time

# (w, x, y, z) per sensor: rotations about y by 0.05·(s+1) rad, written out.
POSE = [
    (0.9996875162757026, 0.0, 0.024997395914712332, 0.0),
    (0.9987502603949663, 0.0, 0.04997916927067833, 0.0),
    (0.9971888181122075, 0.0, 0.07492970727274235, 0.0),
    (0.9950041652780258, 0.0, 0.09983341664682815, 0.0),
    (0.992197667229329, 0.0, 0.12467473338522769, 0.0),
    (0.9887710779360422, 0.0, 0.14943813247359924, 0.0),
]


def main():
    topic, stand = sys.argv[1], int(sys.argv[2])
    import rospy
    from sensor_msgs.msg import Imu

    rospy.init_node("suit_driver", anonymous=True, disable_signals=True)
    pub = rospy.Publisher(topic, Imu, queue_size=100, tcp_nodelay=True)
    msgs = []
    for s in range(6):
        m = Imu()
        m.header.frame_id = "imu_%d" % s
        m.linear_acceleration.z = 9.81
        msgs.append(m)
    period = 0.005
    next_t = time.monotonic()
    k = 0
    while not rospy.is_shutdown():
        stamp = rospy.Time.now()
        for s, m in enumerate(msgs):
            w, x, y, z = (1.0, 0.0, 0.0, 0.0) if k < stand else POSE[s]
            m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = w, x, y, z
            m.header.seq = k
            m.header.stamp = stamp
            pub.publish(m)
        k += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()


if __name__ == "__main__":
    main()

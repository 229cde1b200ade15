#!/usr/bin/env python3
"""Publishes the suit as a ROS 2 driver does, with Cyclone DDS and no ROS.

sensor_msgs/msg/Imu on DDS topic rt/<topic> (type sensor_msgs::msg::dds_::Imu_,
plain CDR as every ROS 2 rmw sends it), one sample per sensor imu_0 ... imu_5
every period. Sample n of sensor k carries:
  orientation   x = k + 0.25, y = n / 2, z = -(k + 0.75), w = 1 / (k + 3)
  angular_velocity    (n, k, 0.5)
  linear_acceleration (0, 0, 9.81)
  header.stamp  the Unix time of the tick (one stamp for the six)

With --suit N it is the teacher instead: orientation the identity for the
first N ticks (standing still), then sensor k holds a rotation about y by
0.05·(k+1) rad, (cos(a/2), 0, sin(a/2), 0) — what the end-to-end test of
the bridge (tests/tests/teacher_ros.rs) checks bit for bit.
usage: publish_imu.py DOMAIN [--reliability best_effort|reliable] [--rate HZ]
                      [--seconds S] [--topic NAME] [--loopback] [--truncated]
                      [--suit N]
Prints "ready" once the writer exists; runs until --seconds or a signal.
--loopback keeps Cyclone DDS on 127.0.0.1 with unicast discovery (tests).
"""

import argparse
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field

LOOPBACK_CONFIG = """<CycloneDDS><Domain id="any">
  <General>
    <Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
    <AllowMulticast>false</AllowMulticast>
  </General>
  <Discovery>
    <ParticipantIndex>auto</ParticipantIndex>
    <MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>
    <Peers><Peer address="127.0.0.1"/></Peers>
  </Discovery>
</Domain></CycloneDDS>"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("domain", type=int)
    ap.add_argument("--reliability", choices=["best_effort", "reliable"], default="best_effort")
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--seconds", type=float, default=0.0, help="0: until a signal")
    ap.add_argument("--topic", default="mcs_imu")
    ap.add_argument("--loopback", action="store_true")
    ap.add_argument("--truncated", action="store_true",
                    help="send only the header under the Imu_ type name (a broken driver)")
    ap.add_argument("--suit", type=int, default=-1,
                    help="the teacher: N ticks standing (identity), then a fixed pose")
    args = ap.parse_args()
    if args.loopback:
        # Read when the first participant starts: set before the import.
        os.environ["CYCLONEDDS_URI"] = LOOPBACK_CONFIG

    try:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.idl import IdlStruct
        import cyclonedds.idl.types as types
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration
    except ImportError:
        print("error: the Python module cyclonedds is missing; install it: python3 -m pip install cyclonedds",
              file=sys.stderr)
        return 2

    @dataclass
    class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
        sec: types.int32 = 0
        nanosec: types.uint32 = 0

    @dataclass
    class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
        stamp: Time_ = field(default_factory=Time_)
        frame_id: str = ""

    @dataclass
    class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
        x: types.float64 = 0.0
        y: types.float64 = 0.0
        z: types.float64 = 0.0
        w: types.float64 = 1.0

    @dataclass
    class Vector3_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
        x: types.float64 = 0.0
        y: types.float64 = 0.0
        z: types.float64 = 0.0

    @dataclass
    class Imu_(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
        header: Header_
        orientation: Quaternion_
        orientation_covariance: types.array[types.float64, 9]
        angular_velocity: Vector3_
        angular_velocity_covariance: types.array[types.float64, 9]
        linear_acceleration: Vector3_
        linear_acceleration_covariance: types.array[types.float64, 9]

    @dataclass
    class TruncatedImu_(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
        header: Header_

    if args.reliability == "reliable":
        reliability = Policy.Reliability.Reliable(duration(milliseconds=100))
    else:
        reliability = Policy.Reliability.BestEffort
    qos = Qos(
        reliability,
        Policy.History.KeepLast(10),
        Policy.Durability.Volatile,
        # Plain CDR (XCDR1), as ROS 2's rmw implementations send it.
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    dp = DomainParticipant(args.domain)
    topic = Topic(dp, "rt/" + args.topic.lstrip("/"), TruncatedImu_ if args.truncated else Imu_, qos=qos)
    writer = DataWriter(dp, topic, qos=qos)

    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    print("ready", flush=True)

    cov = [0.0] * 9

    def suit_pose(k, n):
        if n < args.suit:
            return Quaternion_(x=0.0, y=0.0, z=0.0, w=1.0)
        a = 0.05 * (k + 1)
        return Quaternion_(x=0.0, y=math.sin(a / 2.0), z=0.0, w=math.cos(a / 2.0))
    period = 1.0 / args.rate
    start = time.monotonic()
    next_tick = start
    n = 0
    while not stop and (args.seconds <= 0 or time.monotonic() - start < args.seconds):
        now_ns = time.time_ns()
        stamp = Time_(sec=now_ns // 1_000_000_000, nanosec=now_ns % 1_000_000_000)
        for k in range(6):
            if args.truncated:
                writer.write(TruncatedImu_(header=Header_(stamp=stamp, frame_id=f"imu_{k}")))
                continue
            writer.write(Imu_(
                header=Header_(stamp=stamp, frame_id=f"imu_{k}"),
                orientation=suit_pose(k, n) if args.suit >= 0 else
                Quaternion_(x=k + 0.25, y=n / 2, z=-(k + 0.75), w=1 / (k + 3)),
                orientation_covariance=cov,
                angular_velocity=Vector3_(x=float(n), y=float(k), z=0.5),
                angular_velocity_covariance=cov,
                linear_acceleration=Vector3_(x=0.0, y=0.0, z=9.81),
                linear_acceleration_covariance=cov,
            ))
        n += 1
        next_tick += period
        delay = next_tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_tick = time.monotonic()
    print(f"published {n} ticks", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

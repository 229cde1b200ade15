#!/usr/bin/env python3
"""Sends the teacher's suit as UDP datagrams (docs/imu-network.md) at 200 Hz.

Usage: udp_imu_sender.py HOST PORT [--start-seq N]

Sample seq carries, for sensor s, a rotation about the sensor's y axis by
angle(seq, s) = 0 for the first 400 samples (the teacher stands still for
the standing calibration), then 0.02 * s * sin(seq / 50): the tests
recompute the same quaternions from the sequence number. Hub time
is the wall clock (Unix epoch, ns). Runs until killed.
"""
import math
import socket
import struct
import sys
import time

MAGIC = b"TDMI"
VERSION = 1


STAND = 400


def quaternion(seq, s):
    a = 0.0 if seq < STAND else 0.02 * s * math.sin(seq / 50.0)
    return (math.cos(a / 2.0), 0.0, math.sin(a / 2.0), 0.0)


def datagram(seq, present=0x3F):
    quats = [c for s in range(6) for c in quaternion(seq, s)]
    return struct.pack("<4sHBBQQ24d", MAGIC, VERSION, present, 0, seq, time.time_ns(), *quats)


def main():
    host, port = sys.argv[1], int(sys.argv[2])
    seq = int(sys.argv[4]) if len(sys.argv) > 4 and sys.argv[3] == "--start-seq" else 0
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period = 1.0 / 200.0
    next_t = time.monotonic()
    while True:
        d = datagram(seq)
        assert len(d) == 216
        out.sendto(d, (host, port))
        seq += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_t = time.monotonic()


if __name__ == "__main__":
    main()

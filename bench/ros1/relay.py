#!/usr/bin/python3
"""Baseline (c) of `tandem audit`: ROS 1 (rospy, Debian's packages).

The same chain shape and sample sizes as tandem: a source plays can-io and
publishes the joint state at 100 Hz from a 1 kHz absolute-time loop; three
relay nodes (trajectory -> controller -> wecc) each republish a message of
the next stage's sample size; a recorder and a status monitor subscribe to
every topic, as tandem's topics fan out. The source takes the drive
commands that arrived on each tick, as can-io does, and records
take - cycle start. Writes one latency per line, microseconds, to --out.

No stage computation runs here: this measures ROS 1 transport, the cost a
ROS system adds on top of tandem's in-process floor (baseline_inproc).
"""
import argparse
import collections
import os
import subprocess
import sys
import time

MONO = time.CLOCK_MONOTONIC
TICK_NS = 1_000_000


def mono_ns():
    return time.clock_gettime_ns(MONO)


def message(size_bytes, stamp_ns):
    from std_msgs.msg import Float64MultiArray

    m = Float64MultiArray()
    m.data = [float(stamp_ns)] + [0.0] * max(0, size_bytes // 8 - 1)
    return m


def relay(role, sizes):
    import rospy
    from std_msgs.msg import Float64MultiArray

    rospy.init_node(role, anonymous=False, disable_signals=True)
    hops = {
        "trajectory": ("joint_state", "reference", sizes[1]),
        "controller": ("reference", "torque", sizes[2]),
        "wecc": ("torque", "drive", sizes[3]),
    }
    if role in hops:
        src, dst, size = hops[role]
        pub = rospy.Publisher(dst, Float64MultiArray, queue_size=10, tcp_nodelay=True)

        def on(m):
            pub.publish(message(size, m.data[0]))

        rospy.Subscriber(src, Float64MultiArray, on, tcp_nodelay=True)
        if role == "wecc":
            rospy.Subscriber("joint_state", Float64MultiArray, lambda m: None, tcp_nodelay=True)
    else:  # recorder, monitor
        for t in ("joint_state", "reference", "torque", "drive"):
            rospy.Subscriber(t, Float64MultiArray, lambda m: None, tcp_nodelay=True)
    rospy.spin()


def source(duration_s, out, sizes):
    import rospy
    from std_msgs.msg import Float64MultiArray

    rospy.init_node("source", anonymous=False, disable_signals=True)
    pub = rospy.Publisher("joint_state", Float64MultiArray, queue_size=10, tcp_nodelay=True)
    arrived = collections.deque()
    rospy.Subscriber("drive", Float64MultiArray, lambda m: arrived.append(m.data[0]), tcp_nodelay=True)
    # Let every subscriber connect before the clock starts.
    deadline = time.time() + 20
    while pub.get_num_connections() < 3 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    start = mono_ns()
    end = start + int(duration_s * 1e9)
    lat = []
    k = 0
    while True:
        sched = start + k * TICK_NS
        now = mono_ns()
        if sched > now:
            time.sleep((sched - now) / 1e9)
        now = mono_ns()
        if now >= end:
            break
        while arrived:
            t0 = arrived.popleft()
            if start <= t0 <= now:
                lat.append((now - t0) / 1000.0)
        if k % 10 == 0:
            pub.publish(message(sizes[0], mono_ns()))
        k += 1
        late = (mono_ns() - start) // TICK_NS
        if late >= k:
            k = late + 1
    with open(out, "w") as f:
        f.write("".join(f"{v:.3f}\n" for v in lat))
    print(f"ros1: {len(lat)} cycles relayed")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--sizes", required=True, help="bytes: state,reference,torque,drive")
    ap.add_argument("--role")
    ap.add_argument("--port", type=int, default=11311 + os.getpid() % 2000)
    a = ap.parse_args()
    sizes = [int(x) for x in a.sizes.split(",")]
    if a.role:
        relay(a.role, sizes)
        return
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{a.port}", ROS_HOSTNAME="127.0.0.1")
    os.environ.update(env)
    procs = [subprocess.Popen(["rosmaster", "--core", "-p", str(a.port)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        import rosgraph

        for _ in range(200):
            if rosgraph.is_master_online():
                break
            time.sleep(0.05)
        else:
            sys.exit("ros1: rosmaster did not come up")
        for role in ("trajectory", "controller", "wecc", "recorder", "monitor"):
            procs.append(subprocess.Popen(
                [sys.executable, __file__, "--duration", "0", "--out", "-", "--sizes", a.sizes,
                 "--role", role], env=env))
        source(a.duration, a.out, sizes)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


if __name__ == "__main__":
    main()

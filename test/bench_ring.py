"""Ring benchmark: 3 processes relay a small JointState (not collected by pytest).

    python test/bench_ring.py [--seconds 3] [--executors events,single] [--clock both]
    python test/bench_ring.py --jointstate     # JointState build/serialize micro-benchmark

A publishes k on ring/ab, B answers on ring/bc, C answers on ring/ca, A publishes k+1 on
receipt -- the message pattern of a lockstep plant -> observer -> controller loop.
With ``--clock on`` A also publishes /clock (sim time = k ms) before every k and B and C
run with use_sim_time:=true (stamping their answers with the sim time).
Prints cycles per second per configuration.
"""

import argparse
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "src", "r2r_control"))


def role_main(role, executor, seconds, clock):
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from r2r_control.ros.node_runtime import (QOS_CONTROL, StackNode, labeled_vector,
                                              read_labeled, run_node, stamp_to_ns)
    sub_topic, pub_topic = {"A": ("ring/ca", "ring/ab"), "B": ("ring/ab", "ring/bc"),
                            "C": ("ring/bc", "ring/ca")}[role]

    class RingNode(StackNode):
        def __init__(self):
            super().__init__(f"ring_{role.lower()}")
            self.pub = self.create_publisher(JointState, pub_topic, QOS_CONTROL)
            self.sub = self.create_subscription(JointState, sub_topic, self.on_msg, QOS_CONTROL)
            if role == "A":
                self.clock_pub = self.create_publisher(Clock, "/clock", 10) if clock else None
                self.k, self.t0, self.k0 = 0, None, 0
                self.kick = self.create_timer(0.2, lambda: self.send(0) if self.k == 0 else None)

        def send(self, k):
            stamp = k * 1_000_000
            if self.clock_pub is not None:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
                self.clock_pub.publish(msg)
            self.pub.publish(labeled_vector(stamp, ["k"], [float(k)]))

        def on_msg(self, msg):
            k = int(read_labeled(msg)["k"])
            if role != "A":
                self.pub.publish(labeled_vector(self.get_clock().now().nanoseconds
                                                if clock else stamp_to_ns(msg), ["k"], [k]))
                return
            if k != self.k:
                return  # a repeated kick-off sample
            now = time.monotonic()
            if self.t0 is None and k == 0:
                self.kick.cancel()
                self.t_start = now
            if self.t0 is None and now - self.t_start > 0.5:  # warm-up
                self.t0, self.k0 = now, k
            if self.t0 is not None and now - self.t0 >= seconds:
                print(f"RESULT {(k - self.k0) / (now - self.t0):.0f}", flush=True)
                self.request_shutdown(0)
                return
            self.k += 1
            self.send(self.k)

    # A is the clock source (like the plant); only B and C run on sim time.
    sim = clock and role != "A"
    args = [sys.argv[0], "--ros-args", "-p", f"use_sim_time:={'true' if sim else 'false'}"]
    return run_node(RingNode, args, executor=executor)


def run_config(executor, clock, seconds, domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [sys.executable, os.path.abspath(__file__), "--executors", executor,
           "--seconds", str(seconds), "--clock", "on" if clock else "off", "--role"]
    others = [subprocess.Popen(cmd + [r], env=env) for r in ("B", "C")]
    try:
        a = subprocess.run(cmd + ["A"], env=env, capture_output=True, text=True,
                           timeout=seconds + 30)
    finally:
        for p in others:
            p.send_signal(2)
        for p in others:
            p.wait(timeout=10)
    lines = [ln for ln in a.stdout.splitlines() if ln.startswith("RESULT")]
    return float(lines[0].split()[1]) if lines else float("nan")


def bench_jointstate():
    import array
    import timeit

    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from r2r_control.ros.node_runtime import labeled_vector, make_joint_state, read_labeled
    names, vals = ["tension", "omega_u", "omega_r"], [50.1, 10.2, 20.3]
    big = [float(i) for i in range(1000)]
    abig, m = array.array("d", big), JointState()
    msg = make_joint_state(1, names, vals, vals, vals)
    raw = serialize_message(msg)
    cases = [
        ("JointState()", JointState),
        ("make_joint_state 3x3", lambda: make_joint_state(1, names, vals, vals, vals)),
        ("labeled_vector 3", lambda: labeled_vector(1, names, vals)),
        ("read_labeled 3", lambda: read_labeled(msg)),
        ("serialize 3x3", lambda: serialize_message(msg)),
        ("deserialize 3x3", lambda: deserialize_message(raw, JointState)),
        ("set effort list 3", lambda: setattr(m, "effort", vals)),
        ("set effort list 1000", lambda: setattr(m, "effort", big)),
        ("set effort array('d') 1000", lambda: setattr(m, "effort", abig)),
    ]
    for name, fn in cases:
        t = min(timeit.repeat(fn, number=5000, repeat=3)) / 5000
        print(f"{name:28s} {t * 1e6:7.2f} us")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--executors", default="events,single")
    ap.add_argument("--clock", choices=("on", "off", "both"), default="both")
    ap.add_argument("--role", choices=("A", "B", "C"))
    ap.add_argument("--jointstate", action="store_true")
    opts = ap.parse_args()
    if opts.jointstate:
        return bench_jointstate()
    if opts.role:
        return role_main(opts.role, opts.executors, opts.seconds, opts.clock == "on")
    domain = 100 + os.getpid() % 100
    for executor in opts.executors.split(","):
        for clock in {"on": [True], "off": [False], "both": [False, True]}[opts.clock]:
            rate = run_config(executor, clock, opts.seconds, domain)
            print(f"executor={executor:7s} clock={'on ' if clock else 'off'} "
                  f"{rate:8.0f} cycles/s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Section 2, ``transport``: a ring of three processes (A -> B -> C -> A) relaying a
one-label JointState with the stack's QoS, and the Python-side cost of the stack's
messages.  The ring's processes are this package's command line with ``--ring-role``.

rclpy, the message types and ``ros.node_runtime`` (which imports rclpy) are imported in
the functions that need them: only the ring's processes and the message-cost timing
load ROS, not a benchmark of other sections (nor ``--help``)."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
import timeit
from typing import Any, Dict, List, Sequence, Tuple

from ..core.values import INTERNAL_LABELS
from ..core.plant import Measurement
from ..launcher import signal_and_wait
from .stats import log, median, percentile, proc_cpu

#: (key, executor, /clock divider) of the ring configurations.
RING_CONFIGS = (("events", "events", 0), ("single", "single", 0), ("events_clock10", "events", 10))
#: Topics each role subscribes to and publishes on.
RING_TOPICS = {"A": ("ring/ca", "ring/ab"), "B": ("ring/ab", "ring/bc"),
               "C": ("ring/bc", "ring/ca")}


def _ring_node_class(role: str, seconds: float, clock_divider: int, warmup: float):
    """The ring's node class for ``role``.  Built in a function: its base, StackNode, and
    its messages need rclpy (see the module notes)."""
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from ..ros.node_runtime import (QOS_CONTROL, StackNode, labeled_vector, read_labeled,
                                    stamp_to_ns)

    sub_topic, pub_topic = RING_TOPICS[role]
    clock = clock_divider > 0

    class RingNode(StackNode):
        def __init__(self):
            super().__init__(f"ring_{role.lower()}")
            self.pub = self.create_publisher(JointState, pub_topic, QOS_CONTROL)
            self.sub = self.create_subscription(JointState, sub_topic, self.on_msg, QOS_CONTROL)
            if role == "A":
                self.clock_pub = self.create_publisher(Clock, "/clock", 10) if clock else None
                self.k = 0
                self.t_first = None
                self.t0 = None
                self.k0 = 0
                self.t_send = 0.0
                self.rtts: List[float] = []
                self.kick = self.create_timer(0.2, lambda: self.send(0) if self.k == 0 else None)

        def send(self, k):
            stamp = k * 1_000_000
            if self.clock_pub is not None and k % clock_divider == 0:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
                self.clock_pub.publish(msg)
            self.t_send = time.perf_counter()
            self.pub.publish(labeled_vector(stamp, ["k"], [float(k)]))

        def on_msg(self, msg):
            k = int(read_labeled(msg)["k"])
            if role != "A":
                self.pub.publish(labeled_vector(self.get_clock().now().nanoseconds
                                                if clock else stamp_to_ns(msg), ["k"], [k]))
                return
            if k != self.k:
                return  # an answer to a repeated kick-off sample
            now = time.perf_counter()
            if self.t_first is None:
                self.kick.cancel()
                self.t_first = now
            elif self.t0 is None and now - self.t_first > warmup:
                self.t0, self.k0 = now, k
                print("START", flush=True)
            elif self.t0 is not None:
                self.rtts.append(now - self.t_send)
                if now - self.t0 >= seconds:
                    self.finish(now, k)
                    return
            self.k += 1
            self.send(self.k)

        def finish(self, now, k):
            cycles = k - self.k0
            print("RESULT " + json.dumps({
                "cycles_per_s": cycles / (now - self.t0), "cycles": cycles,
                "window_s": now - self.t0,
                "rtt_us_p50": 1e6 * percentile(self.rtts, 50),
                "rtt_us_p99": 1e6 * percentile(self.rtts, 99),
                "rtt_us_max": 1e6 * max(self.rtts)}), flush=True)
            self.request_shutdown(0)

    return RingNode


def ring_role_main(role: str, executor: str, seconds: float, clock_divider: int,
                   warmup: float = 0.3) -> int:
    """One process of the ring (``--ring-role``).  A publishes k on ring/ab, B answers on
    ring/bc, C on ring/ca, A publishes k+1 on receipt.  A prints ``START`` when its
    measuring window opens and ``RESULT {json}`` when it closes."""
    from ..ros.node_runtime import run_node  # rclpy: see the module notes

    node_class = _ring_node_class(role, seconds, clock_divider, warmup)
    sim = clock_divider > 0 and role != "A"
    args = [sys.argv[0], "--ros-args", "-p", f"use_sim_time:={'true' if sim else 'false'}"]
    return run_node(node_class, args, executor=executor)


def _stop_procs(procs: Sequence[subprocess.Popen], sig: int = signal.SIGINT,
                wait: float = 10.0) -> None:
    for p in signal_and_wait(procs, sig, wait):
        p.kill()
        p.wait()


def _await_ring_result(a: subprocess.Popen, procs: Dict[str, subprocess.Popen],
                       deadline: float) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """Read A's ``START`` and ``RESULT`` lines; CPU snapshots of the three processes at
    both.  Returns (snapshots, result); the result is empty when A gave none."""
    snaps: Dict[str, Any] = {}
    while time.monotonic() < deadline:
        ready, _, _ = select.select([a.stdout], [], [], 0.5)
        if not ready:
            if a.poll() is not None:
                break
            continue
        line = a.stdout.readline()
        if not line:
            break
        if line.startswith("START"):
            snaps["start"] = {n: proc_cpu(p.pid) for n, p in procs.items()}
            snaps["start_wall"] = time.monotonic()
        elif line.startswith("RESULT"):
            snaps["end"] = {n: proc_cpu(p.pid) for n, p in procs.items()}
            snaps["end_wall"] = time.monotonic()
            return snaps, json.loads(line.split(" ", 1)[1])
    return snaps, {}


def _ring_cpu(procs: Dict[str, subprocess.Popen], snaps: Dict[str, Any],
              cycles: int) -> Dict[str, Dict[str, float]]:
    cpu = {}
    for n in procs:
        s, e = snaps["start"].get(n), snaps["end"].get(n)
        if s is not None and e is not None:
            wall = snaps["end_wall"] - snaps["start_wall"]
            cpu[n] = {"cpu_cores": (e - s) / wall, "cpu_us_per_cycle": 1e6 * (e - s) / cycles}
    return cpu


def run_ring(executor: str, clock_divider: int, seconds: float, env: Dict[str, str],
             log_dir: str) -> Dict[str, Any]:
    """Start B and C, then A; CPU of the three processes over A's measuring window."""
    cmd = [sys.executable, "-m", "r2r_control.bench", "--ring-executor", executor,
           "--ring-seconds", str(seconds), "--ring-clock-divider", str(clock_divider),
           "--ring-role"]
    os.makedirs(log_dir, exist_ok=True)
    logs = {r: open(os.path.join(log_dir, f"ring_{executor}_{clock_divider}_{r}.log"), "ab")
            for r in "ABC"}
    others = [subprocess.Popen(cmd + [r], env=env, stdout=logs[r], stderr=subprocess.STDOUT)
              for r in ("B", "C")]
    a = subprocess.Popen(cmd + ["A"], env=env, stdout=subprocess.PIPE, stderr=logs["A"],
                         text=True, bufsize=1)
    procs = {"A": a, "B": others[0], "C": others[1]}
    try:
        snaps, result = _await_ring_result(a, procs, time.monotonic() + seconds + 60.0)
    finally:
        _stop_procs([a] + others)
        for f in logs.values():
            f.close()
    if not result:
        raise RuntimeError(f"ring ({executor}, clock divider {clock_divider}) gave no result")
    result["cpu"] = _ring_cpu(procs, snaps, result["cycles"])
    result.update(executor=executor, clock_divider=clock_divider)
    return result


def _message_costs() -> Dict[str, float]:
    """Microseconds of the Python-side message work of one node (no transport): build,
    serialize and deserialize the stack's messages (rclpy.serialization, no rclpy.init),
    against the stack's own codec of the serialized bytes (``ros.messages``: encode
    from a Measurement, decode with the layout and finiteness checks)."""
    # rclpy and the modules that import it: see the module notes
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from ..ros import messages
    from ..ros.node_runtime import labeled_vector, make_joint_state, read_labeled

    names, vals = ["unwinder", "rewinder", "web"], [50.1, 10.2, 20.3]
    internals = [0.1] * len(INTERNAL_LABELS)
    msg = make_joint_state(1, names, vals, vals, vals)
    lab = labeled_vector(1, INTERNAL_LABELS, internals)
    raw, raw_lab = serialize_message(msg), serialize_message(lab)
    m = Measurement(1e-9, *(vals * 3))
    cases = {
        "make_joint_state_3x3": lambda: make_joint_state(1, names, vals, vals, vals),
        f"labeled_vector_{len(INTERNAL_LABELS)}": lambda: labeled_vector(1, INTERNAL_LABELS,
                                                                          internals),
        "read_labeled": lambda: read_labeled(lab),
        "serialize_3x3": lambda: serialize_message(msg),
        f"serialize_labeled_{len(INTERNAL_LABELS)}": lambda: serialize_message(lab),
        "deserialize_3x3": lambda: deserialize_message(raw, JointState),
        f"deserialize_labeled_{len(INTERNAL_LABELS)}": lambda: deserialize_message(raw_lab,
                                                                                 JointState),
        "codec_encode_3x3": lambda: messages.measurement_bytes(m, 1),
        "codec_decode_3x3": lambda: messages.measurement_from_msg(raw),
    }
    out = {}
    for name, fn in cases.items():
        times = timeit.repeat(fn, number=500, repeat=5)
        out[name] = 1e6 * median(times) / 500
    return out


def _ring_summary(runs: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Medians over the rounds of one ring configuration."""
    entry: Dict[str, Any] = {"executor": runs[0]["executor"],
                             "clock_divider": runs[0]["clock_divider"]}
    for k in ("cycles_per_s", "rtt_us_p50", "rtt_us_p99", "rtt_us_max"):
        entry[k] = median([r[k] for r in runs])
    entry["cycles_per_s_per_round"] = [r["cycles_per_s"] for r in runs]
    entry["cpu"] = {p: {k: median([r["cpu"][p][k] for r in runs if p in r["cpu"]])
                        for k in ("cpu_cores", "cpu_us_per_cycle")}
                    for p in runs[0]["cpu"]}
    return entry


def bench_transport(cfg: Dict[str, Any], env: Dict[str, str], log_dir: str) -> Dict[str, Any]:
    """The ring configurations in interleaved rounds; medians over the rounds, ratios
    taken within each round."""
    seconds, rounds = cfg["ring_seconds"], cfg["ring_rounds"]
    out: Dict[str, Any] = {"message": "sensor_msgs/JointState, 1 label", "qos": "QOS_CONTROL "
                           "(reliable, volatile, keep_last 10)", "processes": 3,
                           "window_s": seconds, "rounds": rounds}
    configs = [c for c in RING_CONFIGS if c[0] in cfg["ring_configs"]]
    res: Dict[str, List[Dict[str, Any]]] = {k: [] for k, _e, _d in configs}
    for rnd in range(rounds):
        for key, executor, divider in configs:
            r = run_ring(executor, divider, seconds, env, log_dir)
            res[key].append(r)
            log(f"ring {key} (round {rnd + 1}/{rounds}): {r['cycles_per_s']:.0f} cycles/s, "
                f"rtt p50 {r['rtt_us_p50']:.0f} us p99 {r['rtt_us_p99']:.0f} us")
    for key, runs in res.items():
        out[key] = _ring_summary(runs)
    out["message_costs_us"] = _message_costs()
    out["ratios"] = {
        f"{key}_over_events": median([a["cycles_per_s"] / b["cycles_per_s"]
                                      for a, b in zip(res[key], res["events"])])
        for key in res if key != "events"}
    return out

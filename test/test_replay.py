"""replay node: a replayed bag re-recorded equals the original; --rate scales time only."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rosbags.rosbag2 import Reader  # noqa: E402

from r2r_control.dataio import bagio, topics  # noqa: E402
from r2r_control.dataio.run_data import write_result_bag  # noqa: E402
from r2r_control.core.simulation import simulate  # noqa: E402

# rclpy's message modules import lark, which imports a deprecated module.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_parse' is deprecated")

REPLAY = [sys.executable, "-m", "r2r_control.ros.replay_node"]
RECORDER = [sys.executable, "-m", "r2r_control.ros.recorder_node"]
FIELDS = ("stamp_ns", "log_time_ns", "position", "velocity", "effort")


def _bag_raw(path, wanted):
    """[(topic, bytes)] of the bag's messages on ``wanted``, in bag order."""
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic in wanted]
        return [(c.topic, bytes(raw)) for c, _t, raw in reader.messages(connections=conns)]


def _finish(proc, timeout):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{proc.args} did not finish in {timeout} s:\n{err}")
    return proc.returncode, out, err


def test_replayed_bag_rerecorded_equals_original(tmp_path, ros_env):
    src = write_result_bag(simulate(loop__duration=2.0, observer__type="hgdob"),
                           str(tmp_path / "hgdob"))
    dst = str(tmp_path / "rerecorded")
    rec = subprocess.Popen(RECORDER + ["--ros-args", "-p", f"recorder.bag_path:={dst}",
                                       "-p", 'recorder.wait_for_topics:=""'],
                           env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    try:
        rep = subprocess.run(REPLAY + [src, "--rate", "4", "--wait-subscribers", "1",
                                       "--wait-timeout", "30", "--topics",
                                       "/r2r/measurement,/r2r/truth,/r2r/status,/clock"],
                             env=ros_env, capture_output=True, text=True, timeout=60)
        assert rep.returncode == 0, rep.stderr
        # the replayed latched /r2r/status ("finished", 2001 samples) ends the recorder
        rc, _out, err = _finish(rec, 30)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert rc == 0, err
    a = bagio.read_bag(src, [topics.MEASUREMENT, topics.TRUTH])
    b = bagio.read_bag(dst, [topics.MEASUREMENT, topics.TRUTH, topics.CLOCK])
    for topic in (topics.MEASUREMENT, topics.TRUTH):
        assert len(b[topic]) == len(a[topic]) == 2001, topic
        assert b[topic].names == a[topic].names
        for field in FIELDS:
            assert np.array_equal(getattr(b[topic], field), getattr(a[topic], field)), \
                (topic, field)
    # /clock: one tick per sample stamp (the bag's own /clock has every 10th only)
    assert np.array_equal(b[topics.CLOCK].stamp_ns, a[topics.MEASUREMENT].stamp_ns)
    assert bagio.bag_summary(src)["topics"][topics.CLOCK]["count"] == 201
    assert "replayed" in rep.stderr and "/r2r/measurement 2001" in rep.stderr


class _Listener:
    """Raw subscriber in a private rclpy context, spinning in a thread."""

    def __init__(self, wanted):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("replay_listener", context=self.context)
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE,
                         history=HistoryPolicy.KEEP_LAST, depth=10000)
        self.lock = threading.Lock()
        self.messages = []       # (topic, bytes, monotonic receive time)
        for topic in wanted:
            self.node.create_subscription(JointState, topic, self._cb(topic), qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _cb(self, topic):
        def cb(raw):
            with self.lock:
                self.messages.append((topic, bytes(raw), time.monotonic()))
        return cb

    def _spin(self):
        while self.running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def take(self, expected, timeout=10.0):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            with self.lock:
                if len(self.messages) >= expected:
                    break
            time.sleep(0.02)
        time.sleep(0.1)
        with self.lock:
            out, self.messages = self.messages, []
        return out

    def close(self):
        self.running = False
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def test_rate_changes_wall_time_not_content(tmp_path, ros_env):
    # 2 s at 250 Hz: at --rate 4 that is 2000 messages/s, which the listener in this
    # process keeps up with on a slow machine (at 1 kHz, 8000 messages/s, it once could
    # not, and the receive times measured the listener instead of the replay)
    # sigma 2e4: at 250 Hz the default 5e4 is refused (docs/discrete_stability.md)
    slow = {f"observer__fuzzy__sigma_{ch}": 2e4 for ch in ("tension", "unwinder", "rewinder")}
    src = write_result_bag(simulate(loop__duration=2.0, loop__rate_hz=250.0,
                                    observer__type="fuzzy", **slow), str(tmp_path / "fuzzy"))
    wanted = (topics.MEASUREMENT, topics.TRUTH)
    original = _bag_raw(src, wanted)
    assert len(original) == 2 * 501
    listener = _Listener(wanted)
    spans = {}
    try:
        for rate in ("1.0", "4.0"):
            rep = subprocess.run(REPLAY + [src, "--rate", rate, "--wait-subscribers", "1",
                                           "--wait-timeout", "30", "--no-clock"],
                                 env=ros_env, capture_output=True, text=True, timeout=60)
            assert rep.returncode == 0, rep.stderr
            got = listener.take(len(original))
            per_topic = {t: [m[1] for m in got if m[0] == t] for t in wanted}
            for topic in wanted:
                assert per_topic[topic] == [raw for t, raw in original if t == topic], \
                    f"rate {rate}: {topic} differs ({len(per_topic[topic])} messages)"
            # receive times of the middle 80 % of the samples (a sample re-sent after a
            # loss arrives late, with the next heartbeat: it must not count)
            times = np.array([m[2] for m in got if m[0] == topics.MEASUREMENT])
            spans[rate] = float(np.percentile(times, 90) - np.percentile(times, 10))
    finally:
        listener.close()
    print(f"[replay] 10-90 % receive span: {spans}")
    # 1.6 s of bag: ~1.6 s at rate 1, ~0.4 s at rate 4 (loose: only the ordering)
    assert spans["1.0"] > 1.0, spans
    assert spans["1.0"] > 2.0 * spans["4.0"], spans


def test_bad_bags_exit_2(tmp_path, ros_env):
    cut = write_result_bag(simulate(loop__duration=0.3), str(tmp_path / "cut"))
    mcap = os.path.join(cut, [f for f in os.listdir(cut) if f.endswith(".mcap")][0])
    with open(mcap, "r+b") as fh:
        fh.truncate(os.path.getsize(mcap) // 2)
    for bag, what in ((str(tmp_path / "missing"), "no such file"), (cut, "truncated")):
        proc = subprocess.run(REPLAY + [bag], env=ros_env, capture_output=True, text=True,
                              timeout=30)
        assert proc.returncode == 2, proc.stderr
        assert bag in proc.stderr and what in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr
    good = write_result_bag(simulate(loop__duration=0.3), str(tmp_path / "good"))
    proc = subprocess.run(REPLAY + [good, "--topics", "/r2r/nope"], env=ros_env,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "/r2r/nope" in proc.stderr, proc.stderr


def test_sigint_exits_0(tmp_path, ros_env):
    src = write_result_bag(simulate(loop__duration=2.0), str(tmp_path / "run"))
    proc = subprocess.Popen(REPLAY + [src, "--rate", "0.2"], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    line = ""
    while "replaying" not in line and time.monotonic() - t0 < 20:
        line = proc.stderr.readline()
        if not line and proc.poll() is not None:
            break
    assert "replaying" in line, line
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    rc, _out, err = _finish(proc, 10)
    assert rc == 0, err
    assert time.monotonic() - t0 < 8       # 2 s of bag at rate 0.2 would take 10 s

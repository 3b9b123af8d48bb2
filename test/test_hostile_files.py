"""Foreign or damaged bags, bad metadata and bad options of ``report``, ``replay`` and
``sweep`` (issue 11): each is ONE line on stderr naming the problem and exit 2, never a
traceback, never metrics computed from garbage.

Bags are written here (in-process simulations and hand-made messages), the commands
run as subprocesses (``report``, ``replay``) or in-process (``sweep``, whose errors come
before any run).  The ``--scheduler`` cases use local socket servers started by the
tests (garbage, an HTTP answer, a real HTTP server, silence) with a 2 s
``--scheduler-timeout``: each must end within a bounded time.
"""

import http.server
import os
import re
import shutil
import socket
import socketserver
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from r2r_control.dataio import bagio, topics
from r2r_control import sweep as S
from r2r_control.dataio.run_data import bag_completeness, load_run, write_result_bag
from r2r_control.core.values import INTERNAL_LABELS
from r2r_control.core.observers import ESTIMATE_LABELS
from r2r_control.core.simulation import simulate

# rclpy's message modules (replay) import lark, which imports a deprecated module.
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_parse' is deprecated")

REPORT = [sys.executable, "-m", "r2r_control.report"]
REPLAY = [sys.executable, "-m", "r2r_control.ros.replay_node"]
PERIOD_NS = 1_000_000                   # 1 kHz
LABELS = {topics.ESTIMATE: ESTIMATE_LABELS, topics.INTERNALS: INTERNAL_LABELS,
          topics.TRUTH: topics.TRUTH_LABELS}


# ------------------------------------------------------------------------------------
# Helpers
# ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):
    """A complete in-process run of 0.6 s (601 samples)."""
    return write_result_bag(simulate(loop__duration=0.6),
                            str(tmp_path_factory.mktemp("good") / "run"))


def _run(cmd, env, timeout=60):
    t0 = time.monotonic()
    proc = subprocess.run([*cmd], env=env, capture_output=True, text=True, timeout=timeout)
    proc.elapsed = time.monotonic() - t0
    return proc


def _refused(code, err, *needles):
    """Exit 2, exactly one line on stderr containing every needle, no traceback."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    print(lines[0])
    return lines[0]


def _report(args, env):
    return _run(REPORT + [str(a) for a in args], env)


_TS = get_typestore(Stores.ROS2_JAZZY)


def _joint_state(stamp_ns, names, position=(), velocity=(), effort=()):
    js, hdr, tim = (_TS.types[t] for t in ("sensor_msgs/msg/JointState",
                                           "std_msgs/msg/Header",
                                           "builtin_interfaces/msg/Time"))
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    msg = js(header=hdr(stamp=tim(sec=sec, nanosec=nsec), frame_id=""), name=list(names),
             position=np.asarray(position, float), velocity=np.asarray(velocity, float),
             effort=np.asarray(effort, float))
    return bytes(_TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


def _stack_bag(path, n=20, *, stamp=lambda k: k * PERIOD_NS, value=lambda topic, k: 1.0,
               names=None):
    """A bag with the stack's five signal topics, ``n`` messages each, logged at
    k * 1 ms; ``stamp(k)`` is the header stamp, ``value(topic, k)`` every value of
    message k, ``names`` overrides topic -> names."""
    names = dict(names or {})
    with bagio.BagWriter(path) as bag:
        for topic in topics.SIGNAL_TOPICS:
            bag.add_topic(topic, topics.JOINT_STATE)
        for k in range(n):
            log = k * PERIOD_NS
            for topic, (_type, labels) in topics.SIGNAL_TOPICS.items():
                labels = names.get(topic, labels)
                v = [value(topic, k)] * len(labels)
                if topic == topics.MEASUREMENT:
                    raw = _joint_state(stamp(k), labels, v, v, v)
                else:
                    raw = _joint_state(stamp(k), labels, effort=v)
                bag.write_raw(topic, log, raw)
    return str(path)


def _edit_metadata(src, dst, pattern, replacement):
    shutil.copytree(src, dst)
    meta = Path(dst) / "metadata.yaml"
    text, count = re.subn(pattern, replacement, meta.read_text())
    assert count, pattern
    meta.write_text(text)
    return str(dst)


# ------------------------------------------------------------------------------------
# Foreign and damaged bags (load_run, report)
# ------------------------------------------------------------------------------------
def test_foreign_joint_names_refused(tmp_path, ros_env):
    # another robot's JointState on /r2r/measurement (was: IndexError in load_run)
    bag = _stack_bag(tmp_path / "robot", names={topics.MEASUREMENT: ("shoulder", "elbow")})
    with pytest.raises(bagio.BagError) as err:
        load_run(bag)
    text = str(err.value)
    assert text.startswith(f"bag {bag}") and topics.MEASUREMENT in text, text
    assert "['shoulder', 'elbow']" in text and "['unwinder', 'rewinder', 'web']" in text
    proc = _report([bag, "--output", tmp_path / "out"], ros_env)
    _refused(proc.returncode, proc.stderr, bag, topics.MEASUREMENT, "shoulder")
    assert not (tmp_path / "out").exists()


def test_foreign_labels_on_command_refused(tmp_path):
    bag = _stack_bag(tmp_path / "cmd", names={topics.COMMAND: ("left", "right")})
    with pytest.raises(bagio.BagError, match=r"/r2r/command has joint names \['left', "
                                             r"'right'\], expected \['unwinder', 'rewinder'\]"):
        load_run(bag)


def test_nan_values_refused_naming_topic_and_message(tmp_path, ros_env):
    nan_at = {topics.ESTIMATE: 7}
    bag = _stack_bag(tmp_path / "nan", value=lambda topic, k: float("nan")
                     if nan_at.get(topic) == k else 1.0)
    with pytest.raises(bagio.BagError) as err:
        load_run(bag)
    text = str(err.value)
    assert f"{topics.ESTIMATE}: message 7 (stamp 7000000 ns) has effort d_T = nan" in text
    proc = _report([bag, "--output", tmp_path / "out"], ros_env)
    _refused(proc.returncode, proc.stderr, topics.ESTIMATE, "message 7", "nan")


@pytest.mark.parametrize("damage", [b"\x00\x01\x00\x00abc", "garbage"],
                         ids=["short_cdr", "text_row"])
def test_damaged_health_report_refused_naming_the_topic(tmp_path, damage):
    """A /diagnostics message that does not decode (damaged on disk: the writer refuses
    to write one) is a damaged topic like any other: BagError naming it (report: one
    line, exit 2), never a traceback, never a run's health dropped as "not recorded"."""
    import sqlite3

    from r2r_control import report as R

    good = _stack_bag(tmp_path / "good")
    assert R._health(good) is None                   # no /diagnostics: not recorded
    bag = str(tmp_path / "bad")
    arr = _TS.types["diagnostic_msgs/msg/DiagnosticArray"]
    hdr, tim = _TS.types["std_msgs/msg/Header"], _TS.types["builtin_interfaces/msg/Time"]
    msg = arr(header=hdr(stamp=tim(sec=0, nanosec=0), frame_id=""), status=[])
    with bagio.BagWriter(bag, storage="sqlite3") as out:
        out.add_topic(topics.ROS_DIAGNOSTICS, topics.DIAGNOSTIC_ARRAY)
        out.write_raw(topics.ROS_DIAGNOSTICS, 0,
                      bytes(_TS.serialize_cdr(msg, topics.DIAGNOSTIC_ARRAY)))
    db = next(Path(bag).glob("*.db3"))
    with sqlite3.connect(db) as con:     # 7 bytes of garbage, or a text row (TypeError)
        con.execute("UPDATE messages SET data = ?", (damage,))
    with pytest.raises(bagio.BagError, match=f"{topics.ROS_DIAGNOSTICS}"):
        R._health(bag)


def test_inf_in_a_measurement_refused(tmp_path):
    bag = _stack_bag(tmp_path / "inf", value=lambda topic, k: float("inf")
                     if topic == topics.MEASUREMENT and k == 3 else 1.0)
    with pytest.raises(bagio.BagError, match=r"/r2r/measurement: message 3 .* = inf"):
        load_run(bag)


def test_backward_stamps_refused(tmp_path, ros_env):
    # logged in order, but the header stamps go back at message 5
    bag = _stack_bag(tmp_path / "back", stamp=lambda k: (k if k < 5 else k - 3) * PERIOD_NS)
    with pytest.raises(bagio.BagError) as err:
        load_run(bag)
    text = str(err.value)
    assert f"{topics.MEASUREMENT}: message 5 (stamp 2000000 ns) goes back in time" in text
    proc = _report([bag, "--output", tmp_path / "out"], ros_env)
    _refused(proc.returncode, proc.stderr, topics.MEASUREMENT, "message 5", "back in time")


def test_bag_of_nans_with_backward_stamps_refused(tmp_path, ros_env):
    # (was: exit 0, every metric n/a and a settling time of 0)
    bag = _stack_bag(tmp_path / "garbage", stamp=lambda k: (100 - k) * PERIOD_NS,
                     value=lambda topic, k: float("nan"))
    out = tmp_path / "out"
    proc = _report([bag, "--output", out], ros_env)
    _refused(proc.returncode, proc.stderr, bag, topics.MEASUREMENT, "message 0", "nan")
    assert not out.exists()                      # no metrics.json from garbage


def test_repeated_stamp_with_other_values_refused(tmp_path):
    bag = _stack_bag(tmp_path / "twice", stamp=lambda k: min(k, 10) * PERIOD_NS,
                     value=lambda topic, k: float(k))
    with pytest.raises(bagio.BagError, match=r"message 11 \(stamp 10000000 ns\) repeats "
                                             r"the stamp of message 10 with other values"):
        load_run(bag)


def test_exact_resend_is_not_a_problem(tmp_path):
    # a sample the lockstep plant re-sent (same stamp, same values), as `ros2 bag record`
    # keeps it: counted once, the run is read
    bag = _stack_bag(tmp_path / "resent", stamp=lambda k: (k if k <= 6 else k - 1) * PERIOD_NS,
                     value=lambda topic, k: float(k if k <= 6 else k - 1))
    run = load_run(bag, warn=None)
    assert len(run.t) == 19
    np.testing.assert_array_equal(run.measurement["tension"], np.arange(19.0))


# ------------------------------------------------------------------------------------
# metadata.yaml
# ------------------------------------------------------------------------------------
def test_metadata_counts_zero_do_not_hide_the_messages(tmp_path, good_bag, ros_env):
    # (was: "no messages on /r2r/measurement" though 601 are there)
    bag = _edit_metadata(good_bag, tmp_path / "zero", r"message_count: \d+",
                         "message_count: 0")
    run = load_run(bag)
    assert len(run.t) == 601
    assert run.completeness.complete, run.completeness.reasons
    assert bag_completeness(bag).complete
    assert run.summary["tension_rms"] == load_run(good_bag).summary["tension_rms"]


@pytest.mark.parametrize("bad", ["abc", "-1", "1.5", "true", "[3]"])
def test_metadata_count_not_a_non_negative_integer(tmp_path, good_bag, bad):
    bag = _edit_metadata(good_bag, tmp_path / "bad", r"(?<=\n  - message_count: )\d+",
                         bad)
    with pytest.raises(bagio.BagError) as err:
        load_run(bag)
    text = str(err.value)
    assert text.startswith(f"bag {Path(bag) / 'metadata.yaml'}: "), text
    assert "topics_with_message_count[0]" in text and "message_count is" in text, text
    assert "not a non-negative integer" in text, text


def test_metadata_count_abc_report_and_replay_exit_2(tmp_path, good_bag, ros_env):
    # (was: a TypeError traceback from rosbags)
    bag = _edit_metadata(good_bag, tmp_path / "abc", r"message_count: \d+",
                         "message_count: abc")
    proc = _report([bag, "--output", tmp_path / "out"], ros_env)
    _refused(proc.returncode, proc.stderr, "metadata.yaml", "message_count", "'abc'")
    proc = _run(REPLAY + [bag], ros_env)
    _refused(proc.returncode, proc.stderr, "metadata.yaml", "message_count", "'abc'")


def test_metadata_start_time_not_an_integer(tmp_path, good_bag):
    bag = _edit_metadata(good_bag, tmp_path / "start", r"nanoseconds_since_epoch: \d+",
                         "nanoseconds_since_epoch: soon")
    with pytest.raises(bagio.BagError, match=r"starting_time.nanoseconds_since_epoch is "
                                             r"'soon', not a non-negative integer"):
        load_run(bag)


# ------------------------------------------------------------------------------------
# report options and output
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("option,value", [
    ("--transient", "nan"), ("--transient", "inf"), ("--transient", "-5"),
    ("--transient", "soon"), ("--max-points", "0"), ("--max-points", "-3"),
    ("--max-points", "2.5"),
])
def test_report_bad_option_exit_2(tmp_path, good_bag, ros_env, option, value):
    # (was: accepted, "errors after t >= nan s")
    out = tmp_path / "out"
    proc = _report([good_bag, "--output", out, option, value], ros_env)
    _refused(proc.returncode, proc.stderr, f"argument {option}", repr(value))
    assert not out.exists()


def test_report_function_refuses_bad_values(tmp_path, good_bag):
    from r2r_control import report as R
    for kwargs in ({"transient": float("nan")}, {"transient": -1.0},
                   {"max_points": 0}):
        with pytest.raises(ValueError):
            R.report([good_bag], str(tmp_path / "out"), figures=False, log=None, **kwargs)


def _read_only_output(tmp_path):
    """An output path whose folder cannot be written (also for root: /sys)."""
    if os.geteuid() != 0:
        folder = tmp_path / "read_only"
        folder.mkdir()
        folder.chmod(0o555)
        return folder / "report"
    if not os.path.isdir("/sys"):
        pytest.skip("root without /sys: no read-only folder to test with")
    try:
        fd, name = tempfile.mkstemp(dir="/sys")
    except OSError:
        return Path("/sys/r2r_hostile_report")
    os.close(fd)
    os.unlink(name)
    pytest.skip("/sys is writable here")


@pytest.mark.parametrize("case", ["read_only", "file_in_the_way", "output_is_a_file"])
def test_report_unwritable_output_exit_2_before_any_work(tmp_path, good_bag, ros_env, case):
    # (was: an OSError traceback after the bags were read)
    if case == "read_only":
        out = _read_only_output(tmp_path)
    else:
        (tmp_path / "a_file").write_text("x")
        out = tmp_path / "a_file" / "report" if case == "file_in_the_way" else \
            tmp_path / "a_file"
    proc = _report([good_bag, "--output", out], ros_env)
    _refused(proc.returncode, proc.stderr, f"--output {out}")
    assert "[1/1]" not in proc.stdout            # no bag was read
    assert not (tmp_path / "read_only" / "report").exists()


# ------------------------------------------------------------------------------------
# replay options and bags
# ------------------------------------------------------------------------------------
@pytest.mark.parametrize("option,value", [
    ("--rate", "inf"), ("--rate", "nan"), ("--rate", "-1"), ("--settle", "nan"),
    ("--ack-timeout", "-1"), ("--wait-timeout", "inf"), ("--depth", "0"),
    ("--wait-subscribers", "-2"),
])
def test_replay_bad_option_exit_2(good_bag, ros_env, option, value):
    proc = _run(REPLAY + [good_bag, option, value], ros_env)
    _refused(proc.returncode, proc.stderr, f"argument {option}", repr(value))


def test_replay_foreign_joint_names_exit_2(tmp_path, ros_env):
    bag = _stack_bag(tmp_path / "robot", names={topics.MEASUREMENT: ("shoulder", "elbow")})
    proc = _run(REPLAY + [bag, "--rate", "0"], ros_env)
    _refused(proc.returncode, proc.stderr, bag, topics.MEASUREMENT, "shoulder")


# ------------------------------------------------------------------------------------
# sweep options and --scheduler
# ------------------------------------------------------------------------------------
GRID = ["--grid", "controller.k_T2=50,100", "--duration", "0.6", "--workers", "1",
        "--no-plot"]


def _sweep(capsys, tmp_path, *args):
    t0 = time.monotonic()
    code = S.main(GRID + ["--output", str(tmp_path / "sweep"), *args])
    captured = capsys.readouterr()
    assert not (tmp_path / "sweep" / "results.csv").exists()
    return code, captured.out, captured.err, time.monotonic() - t0


@pytest.mark.parametrize("address,needle", [
    ("http://127.0.0.1:8786", "scheme http:// is not supported"),
    ("https://scheduler:8786", "scheme https:// is not supported"),
    ("tcp://127.0.0.1", "expected dask-local, tcp://HOST:PORT or HOST:PORT"),
    ("127.0.0.1", "expected dask-local, tcp://HOST:PORT or HOST:PORT"),
    ("tcp://127.0.0.1:0", "port '0' is not a number in 1-65535"),
    ("tcp://127.0.0.1:99999", "port '99999'"),
    ("tcp://127.0.0.1:http", "port 'http'"),
    ("a b:8786", "'a b' is not a host name"),
])
def test_sweep_scheduler_address_checked_up_front(tmp_path, capsys, address, needle):
    # (was: for http://, a ValueError traceback from dask)
    code, out, err, _ = _sweep(capsys, tmp_path, "--scheduler", address)
    _refused(code, err, "sweep: error: --scheduler", needle)
    assert "runs (grid" not in out               # refused before anything started


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


def _start_server(mode):
    """A local server on 127.0.0.1:<free port> that is not a Dask scheduler."""
    stop = threading.Event()

    class Handler(socketserver.BaseRequestHandler):
        def handle(self):
            sock = self.request
            if mode == "garbage":            # announces 2**64 - 1 bytes
                sock.sendall(b"\xff" * 64 + b"not dask" * 8)
            elif mode == "garbage_frames":   # a plausible length and frame, not msgpack
                sock.sendall((24).to_bytes(8, "little") + (1).to_bytes(8, "little")
                             + (8).to_bytes(8, "little") + b"\xc1" * 8)
            elif mode == "http_answer":      # answers at once, as some servers do
                sock.sendall(b"HTTP/1.0 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
            stop.wait(30)                    # then say nothing more ("silent": at all)

    if mode == "http_server":
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                                 http.server.SimpleHTTPRequestHandler)
        server.daemon_threads = True
    else:
        server = _Server(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, stop


@pytest.mark.parametrize("mode,needle", [
    ("garbage", "not in the Dask protocol"),
    ("garbage_frames", "does not decode"),
    ("http_answer", "not in the Dask protocol"),
    ("http_server", "sent no Dask handshake within 2 s"),
    ("silent", "sent no Dask handshake within 2 s"),
])
def test_sweep_scheduler_that_is_not_dask_exit_2_in_bounded_time(tmp_path, capsys, mode,
                                                                 needle):
    # (was: an HTTP server hung the sweep, killed at 120 s; an odd answer gave
    # "_ArrayMemoryError: Unable to allocate 3.07 EiB")
    pytest.importorskip("distributed")
    server, stop = _start_server(mode)
    port = server.server_address[1]
    try:
        code, _out, err, elapsed = _sweep(capsys, tmp_path, "--scheduler",
                                          f"tcp://127.0.0.1:{port}",
                                          "--scheduler-timeout", "2")
    finally:
        stop.set()
        server.shutdown()
        server.server_close()
    _refused(code, err, f"--scheduler tcp://127.0.0.1:{port}", needle)
    assert elapsed < 20, elapsed


def test_sweep_nothing_listening_exit_2(tmp_path, capsys):
    pytest.importorskip("distributed")
    with socket.socket() as s:                   # a port that was just free
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, _out, err, elapsed = _sweep(capsys, tmp_path, "--scheduler", f"127.0.0.1:{port}",
                                      "--scheduler-timeout", "2")
    _refused(code, err, f"tcp://127.0.0.1:{port}", "cannot connect")
    assert elapsed < 20


@pytest.mark.parametrize("args,needle", [
    (["--scheduler-timeout", "nan"], "argument --scheduler-timeout"),
    (["--scheduler-timeout", "0"], "argument --scheduler-timeout"),
    (["--duration", "inf"], "argument --duration"),
    (["--seed", "-1"], "argument --seed"),
    (["--workers", "0"], "argument --workers"),
    (["--params-file", "/nonexistent/r2r.yaml"], "/nonexistent/r2r.yaml"),
])
def test_sweep_bad_option_exit_2(tmp_path, capsys, args, needle):
    code, _out, err, _ = _sweep(capsys, tmp_path, *args)
    _refused(code, err, "sweep: error:", needle)


def test_sweep_unwritable_output_exit_2_before_the_runs(tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    out = tmp_path / "a_file" / "sweep"
    code = S.main(GRID + ["--output", str(out)])
    captured = capsys.readouterr()
    _refused(code, captured.err, f"--output {out}", "not a folder")
    assert "runs (grid" not in captured.out

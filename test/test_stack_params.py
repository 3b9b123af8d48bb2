"""Parameters of real node processes: YAML at start, run-time sets (accepted and used,
refused with a reason), and refused start-up values.

The test process talks to the nodes with its own rclpy context (no signal handlers, so
pytest keeps its Ctrl-C; in the stack tests' ROS domain, ``helpers.stack_common.
stack_domain``) through ``rclpy.parameter_client.AsyncParameterClient``, i.e. the
``/<node>/get_parameters`` and ``/<node>/set_parameters`` services.
"""

import math
import re
import signal
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rcl_interfaces.msg import ParameterType
from rosgraph_msgs.msg import Clock

from helpers import stack_common as S

from r2r_control.dataio import bagio, run_data, topics
from r2r_control.launcher import node_command

SERVICE_TIMEOUT = 30.0


@pytest.fixture(scope="module")
def ros():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=S.stack_domain(),
               signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("stack_params_test", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)

    def call(future, timeout=SERVICE_TIMEOUT):
        ex.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), "no answer from the parameter service"
        return future.result()

    try:
        yield SimpleNamespace(ctx=ctx, node=node, ex=ex, call=call)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _client(ros, name):
    """A parameter client of node ``name`` whose answers are known to come back.

    ``wait_for_services`` sees only the request side.  Under load the node's response
    writer can match the client's reader later: Fast DDS then drops the response
    ("failed to send response (timeout)", seen in a fresh-clone CI run) and the call
    never completes.  So a harmless get is repeated until one is answered."""
    client = AsyncParameterClient(ros.node, name)
    assert client.wait_for_services(timeout_sec=SERVICE_TIMEOUT), f"/{name} parameter services"
    deadline = time.monotonic() + SERVICE_TIMEOUT
    while time.monotonic() < deadline:
        probe = client.get_parameters(["use_sim_time"])
        ros.ex.spin_until_future_complete(probe, timeout_sec=3.0)
        if probe.done():
            return client
    pytest.fail(f"/{name} never answered a parameter request in {SERVICE_TIMEOUT:g} s")


def _get(ros, client, names):
    response = ros.call(client.get_parameters(list(names)))
    assert len(response.values) == len(names)
    return {n: (v.type, parameter_value_to_python(v)) for n, v in zip(names, response.values)}


def _set(ros, client, *params):
    return ros.call(client.set_parameters(list(params))).results


# ----------------------------------------------------------------------------------------
# the controller alone, started with a YAML file
# ----------------------------------------------------------------------------------------

OVERLAY = """\
/**:
  ros__parameters:
    controller:
      k_T2: 150
      switching: sign
"""


@pytest.fixture(scope="class")
def controller(ros, tmp_path_factory):
    """A lone controller node (it would answer the measurements of any stack in this
    domain, so it lives only while the tests of TestControllerAlone run)."""
    root = tmp_path_factory.mktemp("controller_alone")
    overlay = root / "overlay.yaml"
    overlay.write_text(OVERLAY)
    cmd = node_command("controller", [str(S.SCENARIO), str(overlay)], {}, python=sys.executable)
    proc = S.popen(cmd, S.stack_env(), root / "controller.log")
    try:
        client = _client(ros, "controller")
        yield SimpleNamespace(proc=proc, client=client, log=root / "controller.log")
    finally:
        S.kill_all({"controller": proc})


class TestControllerAlone:
    """The controller alone, started with the scenario and an overlay YAML."""

    def test_yaml_applied(self, ros, controller):
        """``k_T2: 150`` (a YAML integer) after the scenario's 100.0 gives the double 150.0."""
        values = _get(ros, controller.client, ["controller.k_T2", "controller.switching",
                                               "controller.k_T1"])
        print(f"[params] controller: {values}")
        assert values["controller.k_T2"] == (ParameterType.PARAMETER_DOUBLE, 150.0)
        assert values["controller.switching"] == (ParameterType.PARAMETER_STRING, "sign")
        assert values["controller.k_T1"] == (ParameterType.PARAMETER_DOUBLE, 5.0)   # scenario

    @pytest.mark.parametrize("name, value, reason", [
        ("controller.k_T2", -1.0, r"controller\.k_T2 = -1: .*\(allowed: \(0, 1e\+06\] 1/s\)"),
        ("controller.k_T2", math.nan, r"controller\.k_T2 = nan: .*not finite"),
        ("controller.k_T2", "fast", r"controller\.k_T2 = 'fast': expected a number"),
        ("web.thickness", 1e-4, r"web\.thickness can only be set at start"),
        ("controller.switching", "bang-bang", r"controller\.switching = 'bang-bang'.*'sign', "
                                              r"'saturation'"),
    ], ids=["out-of-range", "nan", "wrong-type", "read-only", "bad-choice"])
    def test_refused_set_keeps_old_value(self, ros, controller, name, value, reason):
        before = _get(ros, controller.client, [name])[name]
        (result,) = _set(ros, controller.client, Parameter(name, value=value))
        print(f"[params] set {name} = {value!r}: successful={result.successful}, "
              f"reason={result.reason!r}")
        assert not result.successful
        assert name in result.reason and re.search(reason, result.reason), result.reason
        assert _get(ros, controller.client, [name])[name] == before
        assert controller.proc.poll() is None, S.log_tail(controller.log)

    def test_undeclared_set_names_the_parameter(self, ros, controller):
        """Issue 11: rclpy 7.1.6 said "Invalid access to undeclared parameter(s): []"."""
        (result,) = _set(ros, controller.client, Parameter("controller.k_T9", value=1.0))
        print(f"[params] set controller.k_T9: reason={result.reason!r}")
        assert not result.successful
        assert "'controller.k_T9' is not a parameter of this node" in result.reason, result.reason
        assert "did you mean 'controller.k_T" in result.reason, result.reason
        assert controller.proc.poll() is None, S.log_tail(controller.log)

    def test_integer_set_for_double_accepted(self, ros, controller):
        (result,) = _set(ros, controller.client, Parameter("controller.k_T2", value=120))
        assert result.successful, result.reason
        assert _get(ros, controller.client, ["controller.k_T2"])["controller.k_T2"] == \
            (ParameterType.PARAMETER_DOUBLE, 120.0)
        (result,) = _set(ros, controller.client, Parameter("controller.k_T2", value=150.0))
        assert result.successful, result.reason


# ----------------------------------------------------------------------------------------
# a run-time change during a lockstep run is used
# ----------------------------------------------------------------------------------------

def _param_events(bag, node="/controller"):
    """[(log_time_ns, {name: value})] of the ParameterEvents of ``node`` in the bag."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    out = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topics.PARAMETER_EVENTS]
        for conn, log_time, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if msg.node == node and msg.changed_parameters:
                out.append((log_time, {p.name: p.value for p in msg.changed_parameters}))
    return out


def test_runtime_setpoint_change_used(ros, tmp_path):
    files = S.param_files("hgdob")
    bag = str(tmp_path / "bag")
    cmd = [sys.executable, "-m", "r2r_control.launcher", "--bag", bag,
           "-p", "loop.duration:=30.0", "--timeout", "300"]
    for f in files:
        cmd += ["--params-file", f]
    clock = {"ns": -1}

    def on_clock(msg):
        clock["ns"] = max(clock["ns"], msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST,
                     depth=10)
    sub = ros.node.create_subscription(Clock, topics.CLOCK, on_clock, qos)

    def spin_until_clock(t_ns, timeout, proc):
        deadline = time.monotonic() + timeout
        while clock["ns"] < t_ns:
            assert time.monotonic() < deadline, f"sim time {clock['ns']} ns < {t_ns} ns"
            assert proc.poll() is None, out.read_text()
            ros.ex.spin_once(timeout_sec=0.05)

    out = tmp_path / "launcher.log"
    proc = S.popen(cmd, S.stack_env(), out, cwd=str(tmp_path))
    try:
        client = _client(ros, "controller")
        spin_until_clock(1_000_000_000, 90.0, proc)
        t_req = clock["ns"]
        (result,) = _set(ros, client, Parameter("setpoint.tension.values", value=[55.0]))
        t_resp = clock["ns"]
        print(f"[runtime] set setpoint.tension.values = [55.0] at sim time "
              f"{t_req / 1e9:.3f}..{t_resp / 1e9:.3f} s: {result.successful} {result.reason!r}")
        assert result.successful, result.reason
        spin_until_clock(t_resp + 1_500_000_000, 60.0, proc)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(40.0)
    finally:
        ros.node.destroy_subscription(sub)
        S.kill_all({"launcher": proc})
    launcher_log = out.read_text(errors="replace")
    assert "interrupted" in launcher_log, launcher_log
    # one controller answered every sample: no command for another sample arrived
    diag = bagio.read_bag(bag, [topics.DIAGNOSTICS["plant"]])[topics.DIAGNOSTICS["plant"]]
    assert diag.signal("ignored_commands")[-1] == 0 and diag.signal("resends")[-1] == 0

    res = run_data.load_run(bag)
    t, ref, tension = res.t, res.control["tension_ref"], res.measurement["tension"]
    # interrupted mid-sample: the last measurement(s) may have no internals yet
    have = np.isfinite(ref)
    n = int(have.sum())
    assert n >= len(ref) - 2 and have[:n].all(), res.summary["missing_samples"]
    t, ref, tension = t[:n], ref[:n], tension[:n]
    assert set(np.unique(ref)) == {50.0, 55.0}
    k = int(np.argmax(ref == 55.0))
    assert np.all(ref[:k] == 50.0) and np.all(ref[k:] == 55.0), "one step 50 -> 55 N"
    t_switch = t[k]
    print(f"[runtime] tension_ref 50 -> 55 N at sample {k} (t = {t_switch:.3f} s); "
          f"{len(t)} samples in the bag")
    assert t_req / 1e9 - 0.011 <= t_switch <= t_resp / 1e9 + 0.5
    late = t >= t_switch + 0.5
    assert late.sum() >= 500
    err = tension[late] - 55.0
    before = (t >= 0.5) & (t < t_switch)
    print(f"[runtime] tension before: {tension[before].mean():.4f} N, 0.5 s after the change "
          f"and later: mean {tension[late].mean():.4f} N, max |T - 55| {np.abs(err).max():.3g}")
    assert abs(tension[before].mean() - 50.0) < 0.05
    assert np.abs(err).max() < 0.01      # in process the HGDOB keeps |T - T_d| ~ 1e-4 N
    events = _param_events(bag)
    print(f"[runtime] /controller parameter events in the bag: {events}")
    changes = [list(v["setpoint.tension.values"].double_array_value) for _, v in events
               if "setpoint.tension.values" in v]
    assert changes == [[55.0]], events
    # the SIGINT ended every node cleanly; an interrupted run exits 130, not 0
    assert re.search(r"exit codes: plant 0, observer 0, controller 0, recorder 0",
                     launcher_log), launcher_log
    assert rc == 130, launcher_log


# ----------------------------------------------------------------------------------------
# refused start-up values
# ----------------------------------------------------------------------------------------

BAD_STARTS = [
    # node, overrides, use the scenario file, texts that stderr must hold, output topic
    ("plant", {"web.thickness": "-1.0"}, True,
     ["web.thickness = -1", "(allowed: (0, 0.01] m)"], topics.MEASUREMENT),
    ("plant", {"loop.rate_hz": "0.0"}, True,
     ["loop.rate_hz = 0", "(allowed: [1, 100000] Hz)"], topics.MEASUREMENT),
    ("observer", {"observer.hgdob.eps_tension": "nan"}, True,
     ["observer.hgdob.eps_tension = nan", "not finite", "(allowed: (0, 100] s)"],
     topics.ESTIMATE),
    ("controller", {"controller.k_T22": "1.0"}, True,
     ["unknown parameter 'controller.k_T22'", "did you mean 'controller.k_T2'?"],
     topics.COMMAND),
    # without a params file: after one that sets k_T2, rcl keeps the file's double (see
    # the report), so the string never reaches the node
    ("controller", {"controller.k_T2": "fast"}, False,
     ["controller.k_T2 = 'fast'", "expected a number", "(allowed: (0, 1e+06] 1/s)"],
     topics.COMMAND),
]


@pytest.mark.parametrize("node, overrides, with_file, texts, topic", BAD_STARTS,
                         ids=["plant-thickness", "plant-rate", "observer-eps-nan",
                              "controller-typo", "controller-type"])
def test_bad_startup_value_exits_2(ros, tmp_path, node, overrides, with_file, texts, topic):
    files = [str(S.SCENARIO)] if with_file else []
    cmd = node_command(node, files, overrides, python=sys.executable)
    err = tmp_path / "stderr.txt"
    t0 = time.monotonic()
    proc = S.popen(cmd, S.stack_env(), tmp_path / "stdout.txt", stderr_path=err)
    seen_publishers = 0
    try:
        while proc.poll() is None and time.monotonic() - t0 < 30.0:
            seen_publishers += sum(1 for i in ros.node.get_publishers_info_by_topic(topic)
                                   if i.node_name == node and i.node_namespace == "/")
            time.sleep(0.01)
        rc = proc.wait(5.0)
    finally:
        S.kill_all({node: proc})
    text = err.read_text(errors="replace")
    print(f"[startup] {node} {overrides}: exit {rc} after {time.monotonic() - t0:.2f} s; "
          f"stderr: {text.strip()}")
    assert rc == 2, text
    for needle in texts:
        assert needle in text, (needle, text)
    assert seen_publishers == 0, f"a {topic} publisher of /{node} appeared"
    assert (tmp_path / "stdout.txt").read_text().strip() == ""

"""Fault injection, bad parameters: refused at start (exit status 2, nothing published)
and at run time (the node keeps its old value and says why).

The bulk runs in process: ``declare_table`` on an rclpy Node built with
``parameter_overrides`` (or ``--ros-args`` for a few) for every (parameter, bad value)
pair of every node table; a few real processes (one per node) check the exit status,
the FATAL message and that no data publisher of the refused node ever appears, and the
``/<node>/set_parameters`` services of running nodes.

(``test_param_table.py`` covers the mechanics on the controller table with a handful of
values; here every physical group of every node is hit.)
"""

import math
import os
import signal
import sys
import time

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "helpers"))
sys.path.insert(0, os.path.join(HERE, "..", "src", "r2r_control"))

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from r2r_control.dataio import topics  # noqa: E402
from r2r_control.core.parameters import (DOUBLE_ARRAY, SPECS, ParameterError,  # noqa: E402
                                         node_table)
from r2r_control.ros.param_table import ParameterGuard, declare_table  # noqa: E402

from faults_stack import NodeProcess, Watcher, node_env  # noqa: E402

NODES = ("plant", "observer", "controller", "recorder")
NAN, INF = math.nan, math.inf


def value_text(value):
    """How a refusal message writes a value (param_table._value_text)."""
    return f"{value:g}" if isinstance(value, float) else repr(value)


#: (parameter, bad value): out of its physical range, wrong type, NaN/inf.
BAD_VALUES = [
    # inertia
    ("unwinder.core_inertia", -1.5), ("unwinder.core_inertia", 0.0),
    ("rewinder.core_inertia", -1.0), ("rewinder.core_inertia", 2e4),
    # lengths
    ("web.span_length", 0.0), ("web.span_length", -0.3), ("web.width", 0.0),
    ("unwinder.initial_radius", -0.1), ("rewinder.core_radius", 0.0),
    # modulus, thickness, density
    ("web.youngs_modulus", 0.0), ("web.youngs_modulus", -2.5e9),
    ("web.thickness", 0.0), ("web.thickness", -5e-5), ("web.thickness", 0.5),
    ("web.density", 0.0),
    # rates and times
    ("loop.rate_hz", 0.0), ("loop.rate_hz", -1000.0), ("loop.rate_hz", 0.5),
    ("loop.duration", 0.0), ("plant.command_timeout", 0.0), ("plant.resend_period", -1.0),
    ("safety.measurement_timeout", -0.1), ("safety.torque_ramp", 0.0),
    ("controller.observer_timeout", 0.0), ("recorder.finish_timeout", 0.0),
    # observer time constants and adaptation rates
    ("observer.hgdob.eps_tension", 0.0), ("observer.hgdob.eps_unwinder", -1e-3),
    ("observer.hgdob.eps_rewinder", 0.0), ("observer.fuzzy.sigma_tension", 0.0),
    ("observer.fuzzy.sigma_unwinder", -5e4), ("observer.fuzzy.sigma_rewinder", 0.0),
    ("observer.fuzzy.bound_tension", 0.0), ("observer.fuzzy.rules", 1),
    # gains, limits, fractions
    ("controller.k_T2", 0.0), ("controller.k_u1", -5.0), ("unwinder.torque_limit", 0.0),
    ("plant.drop_fraction", 0.95), ("plant.substeps", 0), ("safety.min_tension", 1.0),
    ("safety.max_roll_speed", 0.0), ("web.break_tension", -1.0),
    # wrong type
    ("web.thickness", "thin"), ("plant.substeps", 2.5), ("loop.rate_hz", True),
    ("controller.use_observer", 1.0), ("loop.mode", "fast"), ("observer.type", "kalman"),
    ("controller.switching", "bang"), ("recorder.storage", "zip"),
    # not finite
    ("web.youngs_modulus", NAN), ("loop.rate_hz", NAN), ("controller.k_T2", INF),
    ("plant.initial_tension", NAN), ("observer.hgdob.eps_tension", NAN),
    ("safety.max_roll_speed", -INF), ("disturbance.tension.amplitude", NAN),
    ("setpoint.tension.values", [50.0, NAN]), ("setpoint.tension.times", [INF]),
]

#: Constraints between parameters: (overrides, text every refusal must contain).
CROSS = [
    ({"unwinder.initial_radius": 0.03},
     ["unwinder.initial_radius = 0.03 m", "unwinder.core_radius = 0.04 m", "below its core"]),
    ({"rewinder.initial_radius": 0.04}, ["rewinder.initial_radius = 0.04 m",
                                         "must be larger than rewinder.core_radius"]),
    ({"loop.rate_hz": 10.0},   # the default eps 1 ms is far below the 100 ms period
     ["observer.hgdob.eps_tension = 0.001 s is below a tenth of the sample period 0.1 s",
      "loop.rate_hz = 10", "raise the rate or eps"]),
    ({"observer.hgdob.discretization": "euler", "loop.rate_hz": 400.0},
     ["observer.hgdob.eps_unwinder = 0.001 s: explicit Euler", "unstable unless eps > period/2"]),
    ({"web.entry_tension": 1e5}, ["web.entry_tension = 100000 N must be below E S = 37500 N"]),
    # discrete-time stability (docs/discrete_stability.md)
    ({"loop.rate_hz": 100.0},
     ["loop.rate_hz = 100 Hz is too slow for the tension/unwinder cascade",
      "controller.k_T2 + controller.k_T1 / controller.boundary_layer.tension = 100 + 5/0.05",
      "(k_T + k_u) / rate < 1.9", "raise loop.rate_hz above 210.6 Hz"]),
    ({"controller.type": "pi", "loop.rate_hz": 50.0},
     ["loop.rate_hz = 50 Hz is too slow for the PI baseline", "controller.pi.kp_tension = 100",
      "raise loop.rate_hz above 86.4 Hz", "docs/discrete_stability.md"]),
    ({"observer.type": "fuzzy", "observer.fuzzy.sigma_rewinder": 1e7},
     ["observer.fuzzy.sigma_rewinder = 1e+07 1/s^2 is too high for loop.rate_hz = 1000 Hz"]),
    ({"setpoint.tension.times": [0.0, 1.0]},
     ["setpoint.tension.times has 2 elements but setpoint.tension.values has 1"]),
    ({"setpoint.line_speed.times": [0.0, 2.0, 1.0], "setpoint.line_speed.values": [1.0, 1.0, 1.0]},
     ["setpoint.line_speed.times = [0.0, 2.0, 1.0] must be strictly increasing"]),
]


def _cases(pairs):
    out = []
    for node in NODES:
        table = {p.name for p in node_table(node)}
        for name, value in pairs:
            if name in table:
                out.append(pytest.param(node, name, value, id=f"{node}-{name}={value!r}"))
    return out


def _cross_cases():
    out = []
    for node in NODES:
        table = {p.name for p in node_table(node)}
        for i, (over, needles) in enumerate(CROSS):
            names = set(over) | {n.split(" ")[0] for n in needles if n.split(" ")[0] in SPECS}
            if names <= table:
                out.append(pytest.param(node, over, needles, id=f"{node}-cross{i}"))
    return out


@pytest.fixture(scope="module")
def context():
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def _node(ctx, name, overrides, **kwargs):
    return Node(name, context=ctx, enable_rosout=False, start_parameter_services=False,
                parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
                **kwargs)


def test_every_group_is_covered():
    """Every table gets inertia, length, modulus, thickness, rate and NaN cases."""
    for node in NODES:
        names = {name for name, _ in BAD_VALUES if name in {p.name for p in node_table(node)}}
        for needed in ("unwinder.core_inertia", "web.span_length", "web.youngs_modulus",
                       "web.thickness", "loop.rate_hz"):
            assert needed in names, (node, needed)
    assert len(_cases(BAD_VALUES)) > 150


# ---------------------------------------------------------------------------------------
# At start, in process
# ---------------------------------------------------------------------------------------

def _refusal(node, node_name) -> ParameterError:
    """The ParameterError that declaring ``node_name``'s table on ``node`` must raise."""
    with pytest.raises(ParameterError) as err:
        declare_table(node, node_table(node_name))
    return err.value


@pytest.mark.parametrize("node_name, name, value", _cases(BAD_VALUES))
def test_bad_value_refused_at_start(context, node_name, name, value):
    node = _node(context, node_name, {name: value})
    try:
        text = str(_refusal(node, node_name))
        spec = SPECS[name]
        assert f"node /{node_name}" in text        # where
        if spec.type == DOUBLE_ARRAY:
            assert f"{name} = " in text and "allowed: every element in" in text, text
            assert "not finite" in text, text
        else:
            assert f"{name} = {value_text(value)}:" in text, text   # the parameter, its value
            assert f"(allowed: {spec.range_text()})" in text, text  # and the allowed range
        assert not node.has_parameter(name)           # nothing declared
        assert not node.has_parameter("loop.mode")
    finally:
        node.destroy_node()


@pytest.mark.parametrize("node_name, overrides, needles", _cross_cases())
def test_inconsistent_values_refused_at_start(context, node_name, overrides, needles):
    node = _node(context, node_name, overrides)
    try:
        text = str(_refusal(node, node_name))
        for needle in needles:
            assert needle in text, text
    finally:
        node.destroy_node()


@pytest.mark.parametrize("node_name", NODES)
def test_several_bad_values_all_reported(context, node_name):
    """One start attempt lists every refused parameter (not only the first)."""
    node = _node(context, node_name, {"web.thickness": -1.0, "loop.rate_hz": NAN,
                                      "unwinder.core_inertia": 0.0})
    try:
        errors = _refusal(node, node_name).errors
        assert len(errors) == 3, errors
    finally:
        node.destroy_node()


@pytest.mark.parametrize("node_name, arg, needles", [
    ("plant", "web.youngs_modulus:=-2.5e9", ["web.youngs_modulus = -2.5e+09", "(0, 1e+12] Pa"]),
    ("observer", "observer.hgdob.eps_tension:=0.0",
     ["observer.hgdob.eps_tension = 0: value 0 must be > 0", "(0, 100] s"]),
    ("controller", "unwinder.core_inertia:=nan", ["unwinder.core_inertia = nan", "not finite"]),
    ("recorder", "loop.rate_hz:=fast", ["loop.rate_hz = 'fast'", "expected a number"]),
    ("plant", "plant.substeps:=1.5", ["plant.substeps = 1.5", "expected an integer", "[1, 10000]"]),
])
def test_bad_command_line_value_refused(node_name, arg, needles):
    """The ``--ros-args -p`` path (rcl parses the value) gives the same refusal."""
    ctx = rclpy.Context()
    rclpy.init(args=["--ros-args", "-p", arg], context=ctx)
    node = Node(node_name, context=ctx, enable_rosout=False, start_parameter_services=False)
    try:
        text = str(_refusal(node, node_name))
        for needle in needles:
            assert needle in text, text
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------------------------
# At run time, in process
# ---------------------------------------------------------------------------------------

def _runtime_cases():
    out = []
    for node in ("plant", "observer", "controller"):
        table = {p.name: p for p in node_table(node)}
        for name, value in BAD_VALUES:
            if name in table:
                out.append(pytest.param(node, name, value, id=f"{node}-{name}={value!r}"))
    return out


@pytest.mark.parametrize("node_name, name, value", _runtime_cases())
def test_bad_value_refused_at_run_time(context, node_name, name, value):
    node = _node(context, node_name, {})
    try:
        specs = node_table(node_name)
        values = declare_table(node, specs)
        changes = []
        guard = ParameterGuard(node, specs, changes.append, values)
        old = node.get_parameter(name).value
        result = node.set_parameters([Parameter(name, value=value)])[0]
        assert not result.successful
        spec = SPECS[name]
        if not spec.runtime:
            assert f"{name} can only be set at start" in result.reason, result.reason
        elif spec.type == DOUBLE_ARRAY:
            assert name in result.reason and "not finite" in result.reason, result.reason
        else:
            assert f"{name} = {value_text(value)}:" in result.reason, result.reason
            assert f"(allowed: {spec.range_text()})" in result.reason, result.reason
        new = node.get_parameter(name).value
        if spec.type == DOUBLE_ARRAY:
            assert list(new) == list(old)
        else:
            assert new == old
        assert guard.values[name] == values[name] and changes == []
    finally:
        node.destroy_node()


@pytest.mark.parametrize("node_name, name, value, needle", [
    ("observer", "observer.hgdob.eps_tension", 1e-5, "below a tenth of the sample period"),
    ("controller", "setpoint.tension.values", [50.0, 60.0], "has 1 elements but"),
    ("controller", "controller.k_T2", 2000.0, "raise loop.rate_hz above 1211 Hz"),
    ("controller", "controller.boundary_layer.unwinder", 1e-3, "100 + 5/0.001 = 5100 1/s"),
    ("controller", "controller.pi.kp_speed", 1e6, None),    # the SMC runs: not checked
])
def test_inconsistent_value_refused_at_run_time(context, node_name, name, value, needle):
    node = _node(context, node_name, {})
    try:
        specs = node_table(node_name)
        guard = ParameterGuard(node, specs, None, declare_table(node, specs))
        result = node.set_parameters([Parameter(name, value=value)])[0]
        if needle is None:
            assert result.successful and guard.values[name] == value, result.reason
            return
        assert not result.successful and needle in result.reason, result.reason
        assert guard.values[name] == SPECS[name].default
    finally:
        node.destroy_node()


# ---------------------------------------------------------------------------------------
# Real processes: one per node
# ---------------------------------------------------------------------------------------

DATA_TOPICS = (topics.MEASUREMENT, topics.COMMAND, topics.ESTIMATE, topics.INTERNALS,
               topics.TRUTH, topics.STATUS, *topics.DIAGNOSTICS.values())

#: One bad start-up value per node process.  (test_stack_params.py::
#: test_bad_startup_value_exits_2 starts plant, observer and controller with other values,
#: one at a time; these four start together, which takes as long as one.)
START_FAULTS = {
    "plant": ("web.thickness", "-5.0e-05", "web.thickness = -5e-05", "(0, 0.01] m"),
    "observer": ("observer.fuzzy.sigma_tension", "0.0", "observer.fuzzy.sigma_tension = 0",
                 "(0, 1e+09] 1/s^2"),
    "controller": ("rewinder.core_inertia", "-1.0", "rewinder.core_inertia = -1",
                   "(0, 10000] kg m^2"),
    "recorder": ("loop.rate_hz", "nan", "loop.rate_hz = nan", "[1, 100000] Hz"),
}


@pytest.fixture
def watcher():
    w = Watcher()
    yield w
    w.close()


def test_nodes_exit_2_before_publishing(tmp_path, watcher):
    """Each node started with one bad value exits 2 within seconds, says which parameter,
    its value and range at FATAL level, and never shows up as a data publisher."""
    seen = watcher.watch_publishers(DATA_TOPICS)
    procs = {}
    for node, (name, value, _text, _rng) in START_FAULTS.items():
        extra = {"recorder.bag_path": str(tmp_path / "never")} if node == "recorder" else {}
        procs[node] = NodeProcess(node, node_env(), tmp_path / "logs",
                                  overrides={name: value, **extra})
    try:
        for node, proc in procs.items():
            status = proc.wait(60.0)
            name, _value, text, rng = START_FAULTS[node]
            err = proc.stderr()
            assert status == 2, (node, status, proc.log()[-2000:])
            assert "FATAL" in err and "refusing to start" in err, err
            assert text in err and rng in err, err
            print(f"{node}: exit 2 after {time.monotonic() - proc.started:.1f} s: "
                  f"{[line for line in err.splitlines() if text in line][0].strip()}")
        time.sleep(0.2)
        for topic, nodes in seen.items():
            assert not (nodes & set(START_FAULTS)), (topic, nodes)
        assert not (tmp_path / "never").exists()   # the recorder did not create its bag
    finally:
        for proc in procs.values():
            proc.stop()


RUNTIME_FAULTS = {
    "plant": [("plant.command_timeout", -0.05, "plant.command_timeout = -0.05", "(0, 3600] s"),
              ("plant.drop_fraction", 1.5, "plant.drop_fraction = 1.5", "[0, 0.9]"),
              ("web.thickness", 1e-5, "web.thickness can only be set at start", "keeping 5e-05")],
    "observer": [("observer.hgdob.eps_tension", 0.0, "observer.hgdob.eps_tension = 0",
                  "must be > 0"),
                 ("observer.hgdob.eps_unwinder", 1e-5, "observer.hgdob.eps_unwinder = 1e-05 s",
                  "below a tenth of the sample period"),
                 ("safety.min_tension", NAN, "safety.min_tension = nan", "not finite")],
    "controller": [("controller.k_T2", NAN, "controller.k_T2 = nan", "(0, 1e+06] 1/s"),
                   ("safety.torque_ramp", 0.0, "safety.torque_ramp = 0", "must be > 0"),
                   ("controller.use_observer", "yes", "controller.use_observer = 'yes'",
                    "expected a bool")],
    "recorder": [("controller.k_T2", 0.0, "controller.k_T2 = 0", "must be > 0"),
                 ("observer.hgdob.eps_tension", 1e-5, "observer.hgdob.eps_tension = 1e-05",
                  "below a tenth")],
}


def test_running_nodes_refuse_bad_values_through_services(tmp_path, watcher):
    """``/<node>/set_parameters`` with a bad value: unsuccessful with the reason, a get
    returns the old value, the node keeps running."""
    seen = watcher.watch_publishers((topics.MEASUREMENT, topics.COMMAND, topics.ESTIMATE))
    extra = {"recorder": {"recorder.bag_path": str(tmp_path / "bag")},
             "plant": {"plant.wait_for_subscribers": 100}}   # idle: the run never starts
    procs = {node: NodeProcess(node, node_env(), tmp_path / "logs", overrides=extra.get(node, {}))
             for node in RUNTIME_FAULTS}
    try:
        for node, faults in RUNTIME_FAULTS.items():
            for name, value, text, rng in faults:
                old = watcher.get_parameter(node, name)
                result = watcher.set_parameter(node, name, value)
                assert not result.successful, (node, name, value)
                assert text in result.reason and rng in result.reason, result.reason
                assert watcher.get_parameter(node, name) == old
                print(f"{node}: set {name} = {value!r} refused: {result.reason}")
            # a good value is still accepted (the refusal did not wedge the node)
            name = {"plant": "plant.command_timeout", "observer": "safety.min_tension",
                    "controller": "controller.k_T2", "recorder": "controller.k_T2"}[node]
            good = {"plant": 0.08, "observer": -4.0, "controller": 120.0, "recorder": 120.0}[node]
            assert watcher.set_parameter(node, name, good).successful
            assert watcher.get_parameter(node, name) == good
        # positive control of the publisher watch used in test_nodes_exit_2_before_publishing
        watcher.wait_for(lambda: "plant" in seen[topics.MEASUREMENT], 10.0, "plant publisher")
        assert "controller" in seen[topics.COMMAND] and "observer" in seen[topics.ESTIMATE]
        for node, proc in procs.items():
            assert proc.poll() is None, (node, proc.log()[-2000:])
    finally:
        for proc in procs.values():
            proc.signal(signal.SIGINT)
        codes = {node: proc.stop() for node, proc in procs.items()}
    assert codes == {node: 0 for node in procs}, codes

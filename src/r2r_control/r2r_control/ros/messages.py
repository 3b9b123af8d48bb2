"""Conversions between the core's NamedTuples and the stack's JointState messages.

Layouts are documented in :mod:`r2r_control.topics`.  Every ``*_from_msg`` function
checks the layout and that every value is finite, and raises :class:`BadMessage`
with the reason otherwise, so a node can keep its last good state and count the event
instead of propagating a NaN.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

from sensor_msgs.msg import JointState

from r2r_control import topics
from r2r_control.core.controller import INTERNAL_LABELS, ControlOutput
from r2r_control.core.observers import ESTIMATE_LABELS, DisturbanceEstimate, Surfaces
from r2r_control.core.plant import Measurement, Truth, stamp_seconds
from r2r_control.ros.node_runtime import labeled_vector, make_joint_state, stamp_to_ns


class BadMessage(ValueError):
    """A received message does not have the expected layout or holds non-finite values."""


def _finite(values: Sequence[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise BadMessage(f"{what} holds a non-finite value ({v!r})")


def _names(msg: JointState, expected: Sequence[str], what: str) -> None:
    if tuple(msg.name) != tuple(expected):
        raise BadMessage(f"{what} has names {list(msg.name)}, expected {list(expected)}")


def stamp_of(msg) -> Optional[int]:
    """The stamp of a JointState in ns, or None if it has none usable."""
    try:
        return stamp_to_ns(msg)
    except Exception:  # pragma: no cover - malformed header
        return None


# -- measurement --------------------------------------------------------------------------
def measurement_msg(m: Measurement, stamp_ns: int) -> JointState:
    pos, vel, eff = topics.measurement_fields(m)
    return make_joint_state(stamp_ns, topics.MEASUREMENT_NAMES, pos, vel, eff)


def measurement_from_msg(msg: JointState) -> Tuple[int, Measurement]:
    """(stamp_ns, Measurement) of a ``/r2r/measurement`` message."""
    _names(msg, topics.MEASUREMENT_NAMES, "measurement")
    if not (len(msg.position) == len(msg.velocity) == len(msg.effort) == 3):
        raise BadMessage("measurement needs 3 positions, velocities and efforts")
    pos, vel, eff = msg.position, msg.velocity, msg.effort
    _finite(pos, "measurement.position")
    _finite(vel, "measurement.velocity")
    _finite(eff, "measurement.effort")
    stamp_ns = stamp_to_ns(msg)
    return stamp_ns, Measurement(stamp_seconds(stamp_ns), eff[2], vel[0], vel[1], pos[0],
                                 pos[1], eff[0], eff[1], vel[2], pos[2])


# -- command ------------------------------------------------------------------------------
def command_msg(stamp_ns: int, torque_u: float, torque_r: float) -> JointState:
    return make_joint_state(stamp_ns, topics.COMMAND_NAMES, effort=(torque_u, torque_r))


def command_from_msg(msg: JointState) -> Tuple[int, float, float]:
    """(stamp_ns, M_u, M_r) of a ``/r2r/command`` message."""
    _names(msg, topics.COMMAND_NAMES, "command")
    if len(msg.effort) != 2:
        raise BadMessage("command needs 2 efforts")
    _finite(msg.effort, "command.effort")
    return stamp_to_ns(msg), msg.effort[0], msg.effort[1]


# -- labelled vectors ----------------------------------------------------------------------
def _labeled_values(msg: JointState, labels: Sequence[str], what: str) -> Sequence[float]:
    _names(msg, labels, what)
    if len(msg.effort) != len(labels):
        raise BadMessage(f"{what} has {len(msg.effort)} values for {len(labels)} labels")
    _finite(msg.effort, what)
    return msg.effort


def estimate_msg(stamp_ns: int, est: DisturbanceEstimate) -> JointState:
    return labeled_vector(stamp_ns, ESTIMATE_LABELS, est)


def estimate_from_msg(msg: JointState) -> Tuple[int, DisturbanceEstimate]:
    values = _labeled_values(msg, ESTIMATE_LABELS, "disturbance estimate")
    return stamp_to_ns(msg), DisturbanceEstimate(*values)


def internals_msg(stamp_ns: int, out: ControlOutput) -> JointState:
    return labeled_vector(stamp_ns, INTERNAL_LABELS, out[3:])


def surfaces_from_internals(msg: JointState, torque_limit_u: float,
                            torque_limit_r: float) -> Tuple[int, Surfaces]:
    """(stamp_ns, Surfaces) of a ``/r2r/controller/internals`` message; a drive counts as
    saturated when its unclipped torque exceeds its limit."""
    v = dict(zip(INTERNAL_LABELS, _labeled_values(msg, INTERNAL_LABELS, "internals")))
    return stamp_to_ns(msg), Surfaces(v["S_T"], v["S_u"], v["S_r"],
                                      abs(v["torque_u_unclipped"]) > torque_limit_u,
                                      abs(v["torque_r_unclipped"]) > torque_limit_r)


def truth_msg(stamp_ns: int, truth: Truth) -> JointState:
    return labeled_vector(stamp_ns, topics.TRUTH_LABELS, truth[1:])


class Diagnostics:
    """Event counters of a node, published on ``/r2r/<node>/diagnostics`` when they change
    (at most once per ``min_interval`` s of sample time, and always with ``force``).

    ``counters`` holds the values of ``topics.DIAGNOSTIC_LABELS[node]``; call
    :meth:`bump` / :meth:`set` and then :meth:`publish_if_changed` (cheap when nothing
    changed).
    """

    def __init__(self, node, name: str, min_interval: float = 0.1):
        from r2r_control.ros.node_runtime import QOS_PUBLISH

        self.labels = topics.DIAGNOSTIC_LABELS[name]
        self.counters = {label: 0.0 for label in self.labels}
        self._published = None
        self._published_stamp: Optional[int] = None
        self._interval_ns = int(min_interval * 1e9)
        self.stamp_ns = 0
        self._pub = node.create_publisher(JointState, topics.DIAGNOSTICS[name], QOS_PUBLISH)

    def bump(self, label: str, by: float = 1.0) -> None:
        self.counters[label] += by

    def set(self, label: str, value: float) -> None:
        self.counters[label] = float(value)

    def publish_if_changed(self, stamp_ns: Optional[int] = None, force: bool = False) -> None:
        if stamp_ns is not None:
            self.stamp_ns = max(self.stamp_ns, int(stamp_ns))
        values = tuple(self.counters[label] for label in self.labels)
        if values == self._published and not force:
            return
        # at most one message per min_interval of sample time (the first change at once)
        if (not force and self._published_stamp is not None
                and self.stamp_ns - self._published_stamp < self._interval_ns):
            return
        self._pub.publish(labeled_vector(self.stamp_ns, self.labels, values))
        self._published, self._published_stamp = values, self.stamp_ns

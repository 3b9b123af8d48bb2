"""A node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, REP-107).

The judging is :class:`r2r_control.core.health.HealthMonitor`'s (its rules table says
what each counter means, and its holds run on the node's sample time); this wrapper
reads the node's counters every ``_CHECK`` s of steady time, and publishes one
``DiagnosticStatus`` when a report is due: at once when the level or the message change,
else once a second.  The status is named after the node (``controller``, or
``line/controller`` in a namespace), has
``hardware_id`` ``r2r_control`` and the counters as key/values; ``header.frame_id``
carries the run id (``loop.run_id``) as every other message of a run does.
"""

from __future__ import annotations

import time
from typing import Callable, Mapping

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType

from r2r_control.core.health import HealthMonitor
from r2r_control.dataio import topics
from r2r_control.ros import run_identity
from r2r_control.ros.node_runtime import QOS_ROS_DIAGNOSTICS


class HealthReporter:
    """Publishes the health of ``node`` judged by the rules of ``kind``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose health this is (it owns the publisher and the timer).
    kind : str
        Key of ``core.health.RULES``: ``plant``, ``observer``, ``controller`` or
        ``recorder``.
    values : callable
        Returns the node's counters and conditions now (label -> number).
    sample_ns : callable
        Returns the stamp (ns) of the newest sample the node handled: the clock of the
        monitor's holds.
    """

    _CHECK = 0.1   # s of steady time between checks: a change is out within this

    def __init__(self, node, kind: str, values: Callable[[], Mapping[str, float]],
                 sample_ns: Callable[[], int]):
        self.node = node
        self.monitor = HealthMonitor(kind)
        self._values = values
        self._sample_s = lambda: sample_ns() * 1e-9
        self._name = node.get_fully_qualified_name().lstrip("/")
        self._pub = node.create_publisher(DiagnosticArray, topics.ROS_DIAGNOSTICS,
                                          QOS_ROS_DIAGNOSTICS)
        self._timer = node.create_timer(self._CHECK, self.report,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def report(self, force: bool = False) -> None:
        """Publish the health if a report is due (always with ``force``: the end of
        the run, a node's last words)."""
        health = self.monitor.due(time.monotonic(), self._sample_s(), self._values(), force)
        if health is None:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id = run_identity.RUN_ID
        msg.status = [DiagnosticStatus(
            level=bytes([health.level]), name=self._name, message=health.message,
            hardware_id=topics.HEALTH_HARDWARE_ID,
            values=[KeyValue(key=k, value=f"{v:g}") for k, v in health.values])]
        self._pub.publish(msg)


def of_the_stack(raw: bytes) -> bool:
    """Whether a serialized DiagnosticArray is the stack's (every status with its
    ``hardware_id``): ``/diagnostics`` is shared with every other driver of the graph,
    whose health a run's bag does not hold."""
    from rclpy.serialization import deserialize_message

    if topics.HEALTH_HARDWARE_ID.encode() not in raw:
        return False                # (cheap: most of a busy graph's traffic ends here)
    try:
        msg = deserialize_message(raw, DiagnosticArray)
    except Exception:  # noqa: BLE001 - undecodable: not ours
        return False
    return bool(msg.status) and all(s.hardware_id == topics.HEALTH_HARDWARE_ID
                                    for s in msg.status)

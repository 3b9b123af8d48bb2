"""Follow the plant's ``/r2r/status`` so that every node ends with the run."""

from __future__ import annotations

import json
from typing import Any, Callable, Dict, Optional

from rclpy.clock import Clock, ClockType
from std_msgs.msg import String

from r2r_control import topics
from r2r_control.ros.node_runtime import QOS_LATCHED

END_STATES = ("finished", "ended")


def parse_status(text: str) -> Dict[str, Any]:
    """The JSON status of the plant as a dict (``{"state": "unknown"}`` if unreadable)."""
    try:
        status = json.loads(text)
    except ValueError:
        return {"state": "unknown", "reason": text}
    return status if isinstance(status, dict) else {"state": "unknown", "reason": text}


class StatusFollower:
    """Subscribes to the latched ``/r2r/status``; when the run is over, calls ``on_end``
    (default: ``node.request_shutdown(0)`` after ``grace`` seconds of wall time, so that
    the node's last messages leave first)."""

    def __init__(self, node, on_end: Optional[Callable[[Dict[str, Any]], None]] = None,
                 grace: float = 0.3, before_end: Optional[Callable[[], None]] = None):
        self.node = node
        self.latest: Dict[str, Any] = {}
        self._on_end = on_end
        self._before_end = before_end
        self._grace = grace
        self._ended = False
        self._timer = None
        node.create_subscription(String, topics.STATUS, self._on_status, QOS_LATCHED)

    def _on_status(self, msg: String) -> None:
        self.latest = parse_status(msg.data)
        if self._ended or self.latest.get("state") not in END_STATES:
            return
        self._ended = True
        if self._before_end is not None:
            self._before_end()          # e.g. the final diagnostics, while the recorder listens
        if self._on_end is not None:
            self._on_end(self.latest)
            return
        self._timer = self.node.create_timer(
            self._grace, lambda: self.node.request_shutdown(0, "the run is over"),
            clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def ended(self) -> bool:
        return self._ended

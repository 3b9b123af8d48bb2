"""Follow the plant's ``/r2r/status`` so that every node ends with the run."""

from __future__ import annotations

import json
from typing import Any, Callable, Dict, Optional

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
    (default: the node shuts down once its readers have acknowledged every message it
    published, at least ``grace`` and at most ``linger`` seconds of wall time later; see
    :meth:`StackNode.shutdown_when_delivered`)."""

    def __init__(self, node, on_end: Optional[Callable[[Dict[str, Any]], None]] = None,
                 grace: float = 0.3, before_end: Optional[Callable[[], None]] = None,
                 linger: float = 5.0):
        self.node = node
        self.latest: Dict[str, Any] = {}
        self._on_end = on_end
        self._before_end = before_end
        self._grace = grace
        self._linger = linger
        self._ended = False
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
        self.node.shutdown_when_delivered(0, "the run is over", max_wait=self._linger,
                                          min_wait=self._grace)

    @property
    def ended(self) -> bool:
        return self._ended

"""The run a process belongs to (``loop.run_id``; ``docs/run_identity.md``).

Every signal and diagnostics message of a run carries its id in ``header.frame_id``,
every JSON message (``/r2r/status``, ``/r2r/recorder/status``, repair requests) in a
``run_id`` field.  A node bound to a run (a non-empty id) ignores, counts and logs
what another run publishes; an unbound one (``""``: nodes started by hand, the
listeners of a replay) accepts every run's.  One process, one run: the id is set once,
by :func:`r2r_control.ros.messages.bind_run`, right after the parameters are declared.
No rclpy here.
"""

from __future__ import annotations

import struct
from typing import Any, Mapping, Optional

#: The run this process publishes as and listens to ("": any run).
RUN_ID = ""
_PREFIX = b""            # bytes 12.. of a CDR JointState of RUN_ID: length, id, NUL
_U32 = struct.Struct("<I")


def bind(run_id: str) -> None:
    """Make ``run_id`` this process's run (see the module doc)."""
    global RUN_ID, _PREFIX
    encoded = run_id.encode()
    RUN_ID, _PREFIX = run_id, _U32.pack(len(encoded) + 1) + encoded + b"\0"


def run_of(raw: bytes) -> Optional[str]:
    """The run id (``header.frame_id``) of a serialized JointState; None if unreadable."""
    try:
        n = _U32.unpack_from(raw, 12)[0]
        if n < 1 or 16 + n > len(raw):
            return None
        return bytes(raw[16:15 + n]).decode()
    except (struct.error, UnicodeDecodeError, TypeError):
        return None


def foreign_run(raw: Any) -> Optional[str]:
    """None if the serialized JointState ``raw`` (or a JointState message) may be of this
    process's run; else the run id it carries ("?" when unreadable).  None when unbound."""
    if not RUN_ID:
        return None
    header = getattr(raw, "header", None)
    if header is not None:
        return None if header.frame_id == RUN_ID else header.frame_id
    if raw[12:12 + len(_PREFIX)] == _PREFIX:
        return None
    other = run_of(raw)
    return "?" if other is None else other


def foreign_json(message: Mapping[str, Any]) -> Optional[str]:
    """Like :func:`foreign_run` for a decoded JSON message (its ``run_id`` field)."""
    if not RUN_ID:
        return None
    other = message.get("run_id", "") if isinstance(message, Mapping) else "?"
    return None if other == RUN_ID else str(other)

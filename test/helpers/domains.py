"""A free ROS_DOMAIN_ID for the tests that start whole stacks (not a test module).

conftest gives each pytest process ``1 + pid % 100``; with several runs on one machine two
of them can share it, and then one run's plant feeds the other's controller.  The stack
and fault tests therefore take a domain in 101..231 (conftest never uses them) whose DDS
ports (7400 + 250 d ... + 249) no process on this machine has bound, and hold it for the
life of the process by binding its last port (which only a 120th participant of the
domain would use; the scan counts it as in use, so another process skips the domain).
"""

from __future__ import annotations

import os
import socket
from typing import List

_RESERVED: List[socket.socket] = []   # keeps the reserving sockets open


def _udp_ports_in_use() -> set:
    ports = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table, encoding="ascii") as fh:
                next(fh)
                for line in fh:
                    ports.add(int(line.split()[1].rsplit(":", 1)[1], 16))
        except (OSError, ValueError, IndexError, StopIteration):
            pass
    return ports


def free_domain(forced_env: str, seed: int) -> int:
    """A reserved free domain in 101..231, scanning from ``seed``; the environment
    variable ``forced_env`` forces one (no reservation then)."""
    forced = os.environ.get(forced_env)
    if forced:
        return int(forced)
    used = _udp_ports_in_use()
    # 101..231: the last port of domain 232 (7400 + 250 * 232 + 249) is beyond 65535
    for i in range(131):
        d = 101 + (seed + i) % 131
        base = 7400 + 250 * d
        if any(base <= port < base + 250 for port in used):
            continue
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("0.0.0.0", base + 249))
        except OSError:
            sock.close()
            continue
        _RESERVED.append(sock)
        return d
    return int(os.environ.get("ROS_DOMAIN_ID", "0"))  # pragma: no cover - every domain busy

"""SIGINT/SIGTERM of a node process, noted from the first line the package runs.

A node process spends its first second importing rclpy, numpy and the core.  A Ctrl-C
in that window (``ros2 launch`` sends SIGINT to every process at once) used to raise
``KeyboardInterrupt`` inside an import and print a traceback per node.  So
:mod:`r2r_control.ros` installs :func:`note_signal` as soon as it is imported by a node
process (``python -m r2r_control.ros.<node>_node`` or a ``ros2 run`` console script;
nothing else, so a test or a tool importing the package keeps its own Ctrl-C), and
:func:`r2r_control.ros.node_runtime.run_node` hands what was noted to the node once it
exists.  This module imports nothing heavy on purpose.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from typing import List

#: Node executables (console scripts) and ``python -m`` modules of the stack.
NODE_EXECUTABLES = ("plant", "observer", "controller", "recorder", "replay")
NODE_MODULES = tuple(f"r2r_control.ros.{n}_node" for n in NODE_EXECUTABLES)

#: Signals noted by :func:`note_signal` (numbers, in order of arrival).
received: List[int] = []


def note_signal(signum, frame) -> None:
    """Python-level SIGINT/SIGTERM handler of the nodes: note the signal, raise nothing
    (see :func:`r2r_control.ros.node_runtime.run_node`)."""
    received.append(signum)


def is_node_process() -> bool:
    """This process was started as one of the stack's nodes."""
    argv0 = os.path.basename(sys.argv[0]) if sys.argv else ""
    if argv0 in NODE_EXECUTABLES:
        return True
    try:
        with open("/proc/self/cmdline", "rb") as fh:
            args = fh.read().split(b"\0")
    except OSError:
        return False
    return any(a.decode("utf-8", "replace") in NODE_MODULES for a in args)


def install() -> None:
    """:func:`note_signal` for SIGINT and SIGTERM, unless a handler of someone else's is
    in place (only Python's defaults, or SIG_IGN inherited, are replaced)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum, default in ((signal.SIGINT, signal.default_int_handler),
                            (signal.SIGTERM, signal.SIG_DFL)):
        if signal.getsignal(signum) in (default, signal.SIG_IGN, signal.SIG_DFL):
            signal.signal(signum, note_signal)

"""An exit that needs no Python thread: a POSIX timer whose expiry calls ``_exit(status)``.

Why.  A node's teardown (executor shutdown, ``destroy_node``, ``rclpy.shutdown``) runs in
native code.  Seen twice in CI (about 1 teardown in 500): that code hung *holding the
GIL*, so the Python watchdog of :class:`~r2r_control.ros.node_runtime.ExitDeadline`
could not run, and only its SIGALRM ended the process -- with -14, not with the status
the node had already decided (a clean stop reported as a crash).

How.  ``timer_create`` with ``SIGEV_THREAD``: at expiry, the C library starts a thread
that calls the notify function with the timer's ``sigval``.  The notify function here
is libc's own ``_exit`` and the ``sigval`` holds the status, so the exit runs no Python
code and takes no lock of the interpreter's.  (A ``sigval`` is passed like a pointer-
sized integer, the first integer argument of ``_exit(int)``, on the Linux ABIs: x86-64
and AArch64.)  Where the C library lacks the calls, :meth:`NativeExitTimer.set` returns
False and the caller keeps its SIGALRM.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform
import sys
from typing import Optional

_CLOCK_MONOTONIC = 1
#: machines whose C ABI passes a sigval like the int argument of _exit (see above)
_ABIS = ("x86_64", "aarch64")
_SIGEV_THREAD = 2


class _SigEvent(ctypes.Structure):
    """``struct sigevent`` of Linux (64 bytes): value, signo, notify, then the union whose
    ``SIGEV_THREAD`` member is (function, attributes)."""

    _fields_ = [("sigev_value", ctypes.c_void_p),
                ("sigev_signo", ctypes.c_int),
                ("sigev_notify", ctypes.c_int),
                ("sigev_notify_function", ctypes.c_void_p),
                ("sigev_notify_attributes", ctypes.c_void_p),
                ("_pad", ctypes.c_int * 8)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [("it_interval", _TimeSpec), ("it_value", _TimeSpec)]


def _libc() -> Optional[ctypes.CDLL]:
    """The C library with ``timer_create`` (glibc >= 2.34 has it in libc, older in librt),
    or None (not Linux, or a C library without it)."""
    if not sys.platform.startswith("linux") or platform.machine() not in _ABIS:
        return None
    for name in (None, "rt"):
        try:   # librt looked up only when libc lacks the calls (find_library runs ldconfig)
            lib = ctypes.CDLL(name if name is None else ctypes.util.find_library(name),
                              use_errno=True)
            lib.timer_create, lib.timer_settime, lib.timer_delete, lib._exit
        except (OSError, AttributeError, TypeError):
            continue
        return lib
    return None


class NativeExitTimer:
    """One armed ``_exit(status)`` at a time, ``seconds`` after :meth:`set`."""

    def __init__(self) -> None:
        self._lib = _libc()
        self._timer: Optional[ctypes.c_void_p] = None

    def set(self, seconds: float, status: int) -> bool:
        """Replace any armed exit by ``_exit(status)`` in ``seconds``; False if this C
        library cannot (nothing is armed then)."""
        self.cancel()
        if self._lib is None:
            return False
        event = _SigEvent(sigev_value=int(status) & 0xFF, sigev_notify=_SIGEV_THREAD,
                          sigev_notify_function=ctypes.cast(self._lib._exit,
                                                            ctypes.c_void_p).value)
        timer = ctypes.c_void_p()
        if self._lib.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event),
                                  ctypes.byref(timer)) != 0:
            return False
        seconds = max(float(seconds), 1e-3)
        spec = _ITimerSpec(it_value=_TimeSpec(int(seconds), int(seconds % 1.0 * 1e9)))
        if self._lib.timer_settime(timer, 0, ctypes.byref(spec), None) != 0:
            self._lib.timer_delete(timer)
            return False
        self._timer = timer
        return True

    def cancel(self) -> None:
        """Disarm (idempotent)."""
        if self._timer is not None and self._lib is not None:
            self._lib.timer_delete(self._timer)
        self._timer = None

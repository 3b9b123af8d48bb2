"""Command-line helpers shared by ``report``, ``replay`` and ``sweep`` (no ROS, no numpy).

Every bad option, bag or output folder of these commands is one line on stderr and exit
status 2, never a traceback or a usage block:

* :class:`OneLineParser`: argparse errors as ``prog: error: ... (see --help)``;
* :func:`number`, :func:`integer`: argparse ``type`` functions that refuse NaN, inf and
  values below a bound;
* :func:`check_writable_output`: an output folder that cannot be written is refused
  before any work (probed with a real file, so also right for root and read-only
  mounts);
* :func:`one_line`: a multi-line error message as one line.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (``prog: error: ...``, exit
    2), without the usage block (``--help`` still shows it)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see --help)\n")


def one_line(text: Any) -> str:
    """``text`` on one line: its lines joined (a multi-line error stays one stderr line)."""
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    out = ""
    for ln in lines:
        out = ln if not out else (f"{out} {ln}" if out.endswith(":") else f"{out}; {ln}")
    return out


def number(low: float = -math.inf, *, strict: bool = False, what: str = "a number"):
    """argparse ``type``: a finite float ``>= low`` (``> low`` if ``strict``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(value) or (value <= low if strict else value < low):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value
    return parse


def integer(low: int, what: str):
    """argparse ``type``: an int ``>= low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value
    return parse


def check_writable_output(output: str, option: str = "--output") -> None:
    """Refuse an output folder that cannot be written, before any work is done.

    A probe file is created (and removed at once) in ``output`` or, if it does not
    exist yet, in the nearest folder above it that does, so the answer is the
    filesystem's own (read-only mounts, permissions, a file in the way), also for root.
    Nothing is left behind.

    Raises
    ------
    OSError
        With a message naming ``option``, the folder and the reason.
    """
    import tempfile

    target = os.path.abspath(output)
    if os.path.exists(target) and not os.path.isdir(target):
        raise NotADirectoryError(f"{option} {output}: exists and is not a folder")
    probe_dir = target
    while not os.path.isdir(probe_dir):
        parent = os.path.dirname(probe_dir)
        if os.path.lexists(probe_dir) or parent == probe_dir:
            # a file (or a dangling link) where a folder would have to be created
            raise NotADirectoryError(f"{option} {output}: cannot be created: "
                                     f"{probe_dir} is not a folder")
        probe_dir = parent
    try:
        fd, name = tempfile.mkstemp(prefix=".write_probe_", dir=probe_dir)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        where = "" if probe_dir == target else f" (it would be created in {probe_dir})"
        raise OSError(f"{option} {output} cannot be written{where}: "
                      f"{exc.strerror or exc}") from None

"""Statistics, ``/proc`` readings and the progress log shared by the sections."""

from __future__ import annotations

import os
import re
import sys
from typing import Dict, List, Optional, Sequence, Tuple

from ..core.metrics import percentile

__all__ = ["CLK_TCK", "log", "median", "percentile", "ratio", "proc_cpu", "proc_threads",
           "machine_jiffies", "thread_group", "rusage_dict", "loadavg"]

CLK_TCK = os.sysconf("SC_CLK_TCK")


def log(text: str) -> None:
    """A progress line on stderr (stdout carries the table and the JSON document)."""
    print(f"[bench] {text}", file=sys.stderr, flush=True)


def median(values: Sequence[float]) -> float:
    return percentile(values, 50.0)


def ratio(a: float, b: float) -> float:
    try:
        return a / b if b else float("nan")
    except TypeError:
        return float("nan")


def proc_cpu(pid: int) -> Optional[float]:
    """utime + stime of a process (all its threads), s; None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def proc_threads(pid: int) -> Dict[int, Tuple[str, float]]:
    """``{tid: (thread name, utime + stime s)}`` of a process."""
    out: Dict[int, Tuple[str, float]] = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat", "rb") as fh:
                raw = fh.read()
        except OSError:
            continue
        head, tail = raw.rsplit(b")", 1)
        name = head.split(b"(", 1)[1].decode("utf-8", "replace")
        fields = tail.split()
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / CLK_TCK)
    return out


def machine_jiffies() -> Tuple[int, int]:
    """(busy, total) jiffies of all CPUs since boot (``/proc/stat``)."""
    with open("/proc/stat", "r") as fh:
        parts = [int(x) for x in fh.readline().split()[1:]]
    idle = parts[3] + (parts[4] if len(parts) > 4 else 0)
    total = sum(parts[:8])
    return total - idle, total


def thread_group(name: str, tid: int, pid: int) -> str:
    """Name of a thread's group: ``main`` (the Python thread) or the name without its
    trailing numbers (Fast DDS: ``dds.udp``, ``dds.shm``, ``dds.ev``...)."""
    if tid == pid:
        return "main"
    return re.sub(r"[.\-_]?\d+$", "", name) or name


def rusage_dict(ru) -> Dict[str, float]:
    return {"cpu_total_s": ru.ru_utime + ru.ru_stime, "user_s": ru.ru_utime,
            "sys_s": ru.ru_stime, "maxrss_mb": ru.ru_maxrss / 1024.0,
            "voluntary_ctx_switches": ru.ru_nvcsw, "involuntary_ctx_switches": ru.ru_nivcsw}


def loadavg() -> List[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:  # pragma: no cover
        return []

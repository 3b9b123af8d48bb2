"""Tracking metrics of a run (plain numpy on time series)."""

from __future__ import annotations

import math
from typing import Any, Dict, Sequence

import numpy as np

#: Metrics ignore the first half second (the initial transient), as the issue asks.
TRANSIENT = 0.5


def json_safe(value: Any) -> Any:
    """A metrics (or benchmark) document in strict-JSON form: NaN/inf -> None, numpy
    scalars -> Python, tuples -> lists, keys -> str."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (q in 0..100) of ``values`` by linear interpolation between the
    closest ranks (numpy's default method); nan for no values.  The one percentile of the
    project: the plant's latency figures and the benchmark's use it alike."""
    if not len(values):
        return float("nan")
    s = sorted(values)
    pos = (len(s) - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def rms(x: np.ndarray) -> float:
    """Root mean square (nan for an empty array)."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def peak(x: np.ndarray) -> float:
    """Largest magnitude (nan for an empty array)."""
    x = np.asarray(x, dtype=float)
    return float(np.max(np.abs(x))) if x.size else float("nan")


def total_variation(x: np.ndarray) -> float:
    """sum |x[k+1] - x[k]|: a chattering measure for a torque signal, N m."""
    x = np.asarray(x, dtype=float)
    return float(np.sum(np.abs(np.diff(x)))) if x.size > 1 else 0.0


def summarize(result: Any, transient: float = TRANSIENT) -> Dict[str, Any]:
    """Metrics of a :class:`~r2r_control.core.simulation.SimulationResult`.

    All errors use the true plant state and are computed over ``t >= transient``:

    * ``tension_rms``/``tension_peak`` (N): T - T_d;
    * ``line_speed_rms``/``line_speed_peak`` (m/s): v_r - v_ref;
    * ``S_u_rms``, ``S_r_rms`` (rad/s): speed loop tracking errors;
    * ``d_T_err_rms``, ``d_u_err_rms``, ``d_r_err_rms``: estimate minus lumped true
      disturbance (N/s, rad/s^2, rad/s^2);
    * ``torque_u_tv``, ``torque_r_tv`` (N m per second of run): total variation of the
      commanded torques, a chattering measure; ``torque_u_rms``/``torque_r_rms`` (N m).
    """
    t = result.measurement["t"]
    sel = t >= transient
    tr, c, e = result.truth, result.control, result.estimate
    span = float(t[sel][-1] - t[sel][0]) if sel.sum() > 1 else float("nan")
    tension_err = tr["tension"][sel] - c["tension_ref"][sel]
    line_speed = tr["omega_r"] * tr["r_r"]
    speed_err = line_speed[sel] - c["line_speed_ref"][sel]
    out: Dict[str, Any] = {
        "samples": int(t.size),
        "duration": float(t[-1]) if t.size else 0.0,
        "end_reason": result.end_reason,
        "tension_rms": rms(tension_err),
        "tension_peak": peak(tension_err),
        "line_speed_rms": rms(speed_err),
        "line_speed_peak": peak(speed_err),
        "S_u_rms": rms(c["S_u"][sel]),
        "S_r_rms": rms(c["S_r"][sel]),
        "torque_u_rms": rms(c["torque_u"][sel]),
        "torque_r_rms": rms(c["torque_r"][sel]),
        "torque_u_tv": total_variation(c["torque_u"][sel]) / span,
        "torque_r_tv": total_variation(c["torque_r"][sel]) / span,
    }
    for ch in ("T", "u", "r"):
        out[f"d_{ch}_err_rms"] = rms(e[f"d_{ch}"][sel] - tr[f"d_{ch}"][sel])
    return out

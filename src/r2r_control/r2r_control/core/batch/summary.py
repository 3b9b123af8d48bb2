"""The metrics of :func:`~r2r_control.core.metrics.summarize` accumulated sample by
sample for B runs at once (bounded memory: a few arrays of shape (B,), whatever the
length of the runs).  Sums replace numpy's pairwise means, so the RMS values agree with
``summarize`` to round-off (about 1e-15 relative), not to the bit."""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..metrics import TRANSIENT

#: summarize()'s RMS metrics: name -> what is squared, from (truth, estimate, control).
_RMS = {
    "tension_rms": lambda tr, e, c: tr["tension"] - c["tension_ref"],
    "line_speed_rms": lambda tr, e, c: tr["omega_r"] * tr["r_r"] - c["line_speed_ref"],
    "S_u_rms": lambda tr, e, c: c["S_u"],
    "S_r_rms": lambda tr, e, c: c["S_r"],
    "torque_u_rms": lambda tr, e, c: c["torque_u"],
    "torque_r_rms": lambda tr, e, c: c["torque_r"],
    "d_T_err_rms": lambda tr, e, c: e["d_T"] - tr["d_T"],
    "d_u_err_rms": lambda tr, e, c: e["d_u"] - tr["d_u"],
    "d_r_err_rms": lambda tr, e, c: e["d_r"] - tr["d_r"],
}
#: summarize()'s keys, in its order.
SUMMARY_KEYS = ("samples", "duration", "end_reason", "tension_rms", "tension_peak",
                "line_speed_rms", "line_speed_peak", "S_u_rms", "S_r_rms", "torque_u_rms",
                "torque_r_rms", "torque_u_tv", "torque_r_tv", "d_T_err_rms", "d_u_err_rms",
                "d_r_err_rms")
#: summarize()'s peaks: name -> the RMS metric whose error it is the peak of.
_PEAK = {"tension_peak": "tension_rms", "line_speed_peak": "line_speed_rms"}


class SummaryAccumulator:
    """Running sums for :func:`~r2r_control.core.metrics.summarize` of B runs."""

    def __init__(self, B: int, transient: float = TRANSIENT):
        self.transient = transient
        self.samples = np.zeros(B, dtype=np.int64)
        self.last_t = np.full(B, np.nan)
        self.n_sel = np.zeros(B, dtype=np.int64)
        self.first_sel_t = np.full(B, np.nan)
        self.squares = {k: np.zeros(B) for k in _RMS}
        self.peaks = {k: np.full(B, -np.inf) for k in _PEAK}
        self.tv = {k: np.zeros(B) for k in ("torque_u", "torque_r")}
        self._prev = {k: np.full(B, np.nan) for k in self.tv}

    def add(self, rows: np.ndarray, t: float, truth: Dict[str, np.ndarray],
            estimate: Dict[str, np.ndarray], control: Dict[str, np.ndarray]) -> None:
        """One sample of the runs of the mask ``rows`` (all runs share the time ``t``)."""
        self.samples += rows
        self.last_t = np.where(rows, t, self.last_t)
        if t < self.transient:
            return
        first = rows & (self.n_sel == 0)
        if first.any():
            self.first_sel_t = np.where(first, t, self.first_sel_t)
        self.n_sel += rows
        every = bool(rows.all())

        def only(x, otherwise):
            return x if every else np.where(rows, x, otherwise)
        errors = {}
        for name, of in _RMS.items():
            x = errors[name] = of(truth, estimate, control)
            self.squares[name] += only(x * x, 0.0)
        for name, source in _PEAK.items():
            self.peaks[name] = only(np.maximum(self.peaks[name], np.abs(errors[source])),
                                    self.peaks[name])
        for name in self.tv:
            x = control[name]
            step = np.abs(x - self._prev[name])
            if first.any():
                step = np.where(first, 0.0, step)
            self.tv[name] += only(step, 0.0)
            self._prev[name] = only(x, self._prev[name])

    def summaries(self, end_reasons: Sequence[Optional[str]]) -> List[Dict[str, Any]]:
        """summarize()'s dict of every run."""
        return [self._one(i, reason) for i, reason in enumerate(end_reasons)]

    def _one(self, i: int, end_reason: Optional[str]) -> Dict[str, Any]:
        n = int(self.n_sel[i])
        nan = float("nan")
        span = float(self.last_t[i] - self.first_sel_t[i]) if n > 1 else nan
        out: Dict[str, Any] = {"samples": int(self.samples[i]),
                               "duration": float(self.last_t[i]) if self.samples[i] else 0.0,
                               "end_reason": end_reason}
        for name in _RMS:
            out[name] = float(np.sqrt(self.squares[name][i] / n)) if n else nan
        for name in _PEAK:
            out[name] = float(self.peaks[name][i]) if n else nan
        for name in self.tv:
            total = float(self.tv[name][i]) if n > 1 else 0.0
            out[f"{name}_tv"] = total / span
        return {k: out[k] for k in SUMMARY_KEYS}

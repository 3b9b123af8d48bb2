"""Per-run constants of a batch as arrays of shape (B,): stacked from the scalar objects
of each run, so that every constant is computed by the same code, to the same bits, as
in :func:`~r2r_control.core.simulation.simulate`."""

from __future__ import annotations

from typing import Any, Sequence, Tuple

import numpy as np

from ..model import R2RModel
from ..signals import PiecewiseLinear


def stack(objects: Sequence[Any], attribute: str) -> np.ndarray:
    """``getattr(o, attribute)`` of every object as a float array of shape (B,)."""
    return np.array([float(getattr(o, attribute)) for o in objects], dtype=float)


class StackedModel(R2RModel):
    """An :class:`~r2r_control.core.model.R2RModel` whose float attributes are arrays of
    shape (B,), one entry per run (:func:`stacked_model`).  Its ``radii``,
    ``radius_rates``, ``inertias``, ``coefficients_of`` and ``drift_terms`` use only +, -,
    *, / and therefore give, run by run, the bits of the scalar models; ``coefficients``
    keeps the last result, as the scalar model does, for radii of equal values."""

    def coefficients(self, r_u, r_r):
        last = self._last_coefficients
        if (last is not None and np.array_equal(last.r_u, r_u)
                and np.array_equal(last.r_r, r_r)):
            return last
        c = self._last_coefficients = self.coefficients_of(r_u, r_r)
        return c


def stacked_model(models: Sequence[R2RModel]) -> StackedModel:
    """The :class:`StackedModel` of the scalar models of B runs."""
    out = StackedModel.__new__(StackedModel)
    for name, value in vars(models[0]).items():
        if isinstance(value, float):
            setattr(out, name, stack(models, name))
    out.params = None
    out._last_coefficients = None
    return out


class StackedProfile:
    """B :class:`~r2r_control.core.signals.PiecewiseLinear` profiles evaluated together
    at one time: breakpoints padded to the longest profile (times with +inf)."""

    def __init__(self, profiles: Sequence[PiecewiseLinear]):
        width = max(len(p.times) for p in profiles)
        B = len(profiles)
        self.times = np.full((B, width), np.inf)
        self.values = np.empty((B, width))
        self.slopes = np.zeros((B, max(width - 1, 1)))
        self.count = np.array([len(p.times) for p in profiles])
        for i, p in enumerate(profiles):
            n = len(p.times)
            self.times[i, :n] = p.times
            self.values[i, :n] = p.values
            self.values[i, n:] = p.values[-1]
            self.slopes[i, :n - 1] = p._slopes
        self.first = self.times[:, 0]
        self.last = self.times[np.arange(B), self.count - 1]
        self.rows = np.arange(B)
        same = all(p.times == profiles[0].times and p.values == profiles[0].values
                   for p in profiles)
        self._common = profiles[0] if same else None   # one profile for all: evaluated once
        self._ones = np.ones(B)

    def value_and_slope(self, t: float) -> Tuple[np.ndarray, np.ndarray]:
        """Values and slopes at ``t``, run by run as ``PiecewiseLinear.value_and_slope``."""
        if self._common is not None:
            value, slope = self._common.value_and_slope(t)
            return value * self._ones, slope * self._ones
        i = np.clip((self.times <= t).sum(axis=1) - 1, 0, None)
        i_slope = np.minimum(i, self.slopes.shape[1] - 1)
        slope = self.slopes[self.rows, i_slope]
        value = self.values[self.rows, i] + slope * (t - self.times[self.rows, i])
        before = t <= self.first
        after = t >= self.last
        at_start = before & (self.count > 1) & (t == self.first)
        value = np.where(before, self.values[:, 0], np.where(after, self.values[self.rows,
                                                                                self.count - 1],
                                                             value))
        slope = np.where(before, np.where(at_start, self.slopes[:, 0], 0.0),
                         np.where(after, 0.0, slope))
        return value, slope

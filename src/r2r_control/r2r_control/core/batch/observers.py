"""The disturbance observers of a batch (Section 4), vectorised over B runs: the
arithmetic of :class:`~r2r_control.core.observers.HighGainObserver` and
:class:`~r2r_control.core.observers.FuzzyObserver` operation for operation, with the
per-run constants stacked from the scalar observers."""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from ..observers import FuzzyObserver, HighGainObserver
from ..model import R2RModel

Arrays = Tuple[np.ndarray, np.ndarray, np.ndarray]


class BatchNullObserver:
    """No compensation (eqs. 38-40): zero estimates."""

    def __init__(self, B: int):
        self._zero = (np.zeros(B),) * 3

    def update(self, m, surfaces) -> Arrays:
        return self._zero


class BatchHighGainObserver:
    """:class:`~r2r_control.core.observers.HighGainObserver` (eqs. 53-56, exactly
    discretised or Euler) for B runs."""

    def __init__(self, observers: Sequence[HighGainObserver], model: R2RModel):
        self.model = model      # the stacked nominal model (shared with the controller)
        self.alpha = [np.array([o._alpha[j] for o in observers]) for j in range(3)]
        self.beta = [np.array([o._beta[j] for o in observers]) for j in range(3)]
        self.euler = np.array([o.discretization == "euler" for o in observers])
        self.any_euler = bool(self.euler.any())
        self._chi: Optional[list] = None
        self._prev = None

    def _model_terms(self, m):
        model = self.model
        c = model.coefficients(*model.radii(m[4], m[5]))
        f_T, g_T, f_u, g_u, f_r, g_r = model.drift_terms(c, m[1], m[2], m[3])
        return f_T + g_T * m[2], f_u, g_u, f_r, g_r

    def update(self, m, surfaces) -> Arrays:
        x = (m[1], m[2], m[3])
        terms = self._model_terms(m)
        b = self.beta
        if self._chi is None:
            chi = [-b[j] * x[j] for j in range(3)]
        else:
            p, (F_T0, f_u0, g_u0, f_r0, g_r0) = self._prev
            F_T1, f_u1, g_u1, f_r1, g_r1 = terms
            exact = (0.5 * (F_T0 + F_T1),
                     0.5 * (f_u0 + f_u1) + 0.5 * (g_u0 + g_u1) * m[6],
                     0.5 * (f_r0 + f_r1) + 0.5 * (g_r0 + g_r1) * m[7])
            if self.any_euler:     # Euler evaluates the model at the start of the interval
                euler = (F_T0, f_u0 + g_u0 * m[6], f_r0 + g_r0 * m[7])
                exact = tuple(np.where(self.euler, a, b) for a, b in zip(euler, exact))
            rate = exact
            a = self.alpha
            chi = [a[j] * self._chi[j] - (1.0 - a[j]) * (b[j] * p[j] + rate[j])
                   for j in range(3)]
        self._chi = chi
        self._prev = (x, terms)
        return tuple(chi[j] + b[j] * x[j] for j in range(3))


class BatchFuzzyObserver:
    """:class:`~r2r_control.core.observers.FuzzyObserver` (eqs. 73-79 with projection,
    leakage and anti-windup) for B runs of the same number of rules."""

    def __init__(self, observers: Sequence[FuzzyObserver]):
        self.rules = observers[0].rules
        self.centres = [np.array([o._centre_list[j] for o in observers]) for j in range(3)]
        self.inv_width2 = [np.array([o._inv_width2[j] for o in observers])[:, None]
                           for j in range(3)]
        self.gain_rate = [np.array([o.period * o.sigmas[j] for o in observers])
                          for j in range(3)]
        self.bounds = [np.array([o.bounds[j] for o in observers])[:, None] for j in range(3)]
        self.leak = np.array([o.period * o.leakage for o in observers])[:, None]
        B = len(observers)
        self.weights = [np.zeros((B, self.rules)) for _ in range(3)]

    def _sum(self, a: np.ndarray) -> np.ndarray:
        """Row sums in the scalar order (left to right, as Python's ``sum``)."""
        total = a[:, 0].copy()
        for j in range(1, self.rules):
            total += a[:, j]
        return total

    def _lambda(self, channel: int, s: np.ndarray) -> np.ndarray:
        """Normalised firing strengths (eqs. 74-76), as ``FuzzyObserver._lambda``."""
        d = s[:, None] - self.centres[channel]
        z = np.exp(-d * d * self.inv_width2[channel])
        total = self._sum(z)
        far = ~(total > 1e-300)
        lam = z * (1.0 / np.where(far, 1.0, total))[:, None]
        if far.any():
            onehot = np.zeros_like(lam[far])
            onehot[np.arange(onehot.shape[0]), np.where(s[far] < 0, 0, self.rules - 1)] = 1.0
            lam[far] = onehot
        return lam

    def update(self, m, surfaces) -> Arrays:
        if surfaces is None:
            zero = np.zeros(m[0].shape)
            s, frozen = (zero, zero, zero), (True, True, True)
        else:
            S_T, S_u, S_r, sat_u, sat_r = surfaces
            s, frozen = (S_T, S_u, S_r), (sat_u, sat_u, sat_r)
        out = []
        for i in range(3):
            finite = np.isfinite(s[i])
            si = np.where(finite, s[i], 0.0)       # never a NaN into the weights
            frozen_i = np.asarray(frozen[i]) | ~finite
            lam = self._lambda(i, si)
            w = self.weights[i]
            gain = (self.gain_rate[i] * si)[:, None]
            b = self.bounds[i]
            new = w + gain * lam - self.leak * w                        # eqs. 77-79
            new = np.where(new > b, b, np.where(new < -b, -b, new))     # projection
            w = self.weights[i] = np.where(np.broadcast_to(frozen_i, si.shape)[:, None], w, new)
            out.append(self._sum(w * lam))                              # eq. 74
        return tuple(out)

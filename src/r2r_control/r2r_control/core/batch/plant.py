"""The plant of a batch: B :class:`~r2r_control.core.plant.Plant` s advanced together,
each step one vectorised RK4 period over arrays of shape (B,).

The arithmetic is the scalar plant's, operation for operation (``Plant._integrate`` for
the step, with ``np.sin`` where it calls ``math.sin``; ``Plant._truth_math`` itself for
the ground truth; ``Plant.measure`` for the samples, including its ``random.Random``
noise stream per run), so each run equals its scalar twin.  A run that has ended
(unwinder core, non-finite state) keeps its last state while the others go on.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..plant import Plant, core_reached_text, not_finite_text
from ..values import sample_time
from .stacked import stack, stacked_model


class BatchPlant:
    """B plants of one sample period and substep count (see the module docstring)."""

    def __init__(self, plants: Sequence[Plant]):
        self.plants = list(plants)
        p0 = plants[0]
        self.B = len(plants)
        self.period_ns = p0.config.period_ns
        self.substeps, self.h, self.hh, self.h6 = p0._constants[:4]
        names = ("L", "es_L", "Tin_L", "k_a", "hrwp", "awr", "Ru0", "Rr0", "Ju_c", "Jr_c",
                 "bu", "br")
        for j, name in enumerate(names):
            setattr(self, name, np.array([pl._constants[4 + j] for pl in plants]))
        # (offset, amplitude, frequency, phase) of d_T, d_u, d_r: arrays of shape (3, B)
        self.signals = [np.array([[pl._constants[16][ch][q] for pl in plants]
                                  for ch in range(3)]) for q in range(4)]
        self.lim_u, self.lim_r = stack(plants, "_lim_u"), stack(plants, "_lim_r")
        self.core_radius = stack(plants, "_Rcu")
        self.break_tension = np.array([pl._p.web.break_tension for pl in plants])
        self.break_time = np.array([pl.config.break_time for pl in plants])
        self._truth_of = SimpleNamespace(
            model=stacked_model([pl.model for pl in plants]),
            nominal_model=stacked_model([pl.nominal_model for pl in plants]),
            _L=stack(plants, "_L"), _es=stack(plants, "_es"))
        #: the nominal model the observer and the controller share (as in simulate())
        self.nominal_model = self._truth_of.nominal_model
        self._noisy = [i for i, pl in enumerate(plants)
                       if pl.config.tension_noise_std > 0.0 or pl.config.speed_noise_std > 0.0]
        self.state = [np.array([pl.state[j] for pl in plants]) for j in range(5)]
        self.applied = (np.zeros(self.B), np.zeros(self.B))
        self.broken = np.zeros(self.B, dtype=bool)
        self._any_broken = False
        self.active = np.ones(self.B, dtype=bool)
        self.end_reasons: List[Optional[str]] = [None] * self.B
        self.step_index = 0
        self.t = 0.0
        self._cache: dict = {}

    def _disturbances(self, t: float) -> Tuple[np.ndarray, ...]:
        """d_T, d_u, d_r at ``t`` (``Sinusoid``: offset + amplitude sin(frequency t + phase));
        the last two times are kept (a step's end is the next sample's truth and start)."""
        cached = self._cache.get(t)
        if cached is None:
            o, a, f, p = self.signals
            cached = tuple(o + a * np.sin(f * t + p))
            if len(self._cache) > 2:
                self._cache.clear()
            self._cache[t] = cached
        return cached

    def _rates(self, z, wu, wr, thu, thr, dT, du, dr, m_u, m_r):
        """``Plant._integrate``'s stage rates, for arrays."""
        r_u = self.Ru0 - self.k_a * thu
        r_r = self.Rr0 + self.k_a * thr
        r_u2 = r_u * r_u
        r_r2 = r_r * r_r
        J_u = self.Ju_c + self.hrwp * r_u2 * r_u2
        J_r = self.Jr_c + self.hrwp * r_r2 * r_r2
        broken = self._any_broken
        T = np.where((z > 0.0) & ~self.broken, z, 0.0) if broken else np.where(z > 0.0, z, 0.0)
        es_L, L = self.es_L, self.L
        dz = (r_u * self.Tin_L - es_L * r_u) * wu - (r_r / L) * wr * T + es_L * r_r * wr + dT
        if broken:
            dz = np.where(self.broken, 0.0, dz)
        awr = self.awr
        dwu = (-m_u + r_u * T - self.bu * wu + awr * r_u2 * r_u * wu * wu) / J_u + du
        dwr = (m_r - r_r * T - self.br * wr - awr * r_r2 * r_r * wr * wr) / J_r + dr
        return dz, dwu, dwr, wu, wr

    def _integrate(self, x, m_u, m_r):
        """One control period of RK4 (``Plant._integrate``) for every run."""
        t, h, hh, h6 = self.t, self.h, self.hh, self.h6
        for _ in range(self.substeps):
            tm, te = t + hh, t + h
            d_start, d_mid, d_end = (self._disturbances(s) for s in (t, tm, te))
            k1 = self._rates(*x, *d_start, m_u, m_r)
            k2 = self._rates(*(xi + hh * ki for xi, ki in zip(x, k1)), *d_mid, m_u, m_r)
            k3 = self._rates(*(xi + hh * ki for xi, ki in zip(x, k2)), *d_mid, m_u, m_r)
            k4 = self._rates(*(xi + h * ki for xi, ki in zip(x, k3)), *d_end, m_u, m_r)
            x = [xi + h6 * (a + 2.0 * b + 2.0 * c + d)
                 for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]
            t = te
        return x

    def step(self, torque_u: np.ndarray, torque_r: np.ndarray) -> np.ndarray:
        """``Plant.step`` for every active run; returns the mask of the runs that ended
        at this step (their reasons in :attr:`end_reasons`)."""
        m_u = np.where(np.isnan(torque_u), 0.0, np.minimum(np.maximum(torque_u, -self.lim_u),
                                                           self.lim_u))
        m_r = np.where(np.isnan(torque_r), 0.0, np.minimum(np.maximum(torque_r, -self.lim_r),
                                                           self.lim_r))
        with np.errstate(all="ignore"):
            new = self._integrate(self.state, m_u, m_r)
        act = self.active
        if act.all():
            self.state, self.applied = new, (m_u, m_r)
        else:               # the runs that ended keep their last state
            self.state = [np.where(act, n, o) for n, o in zip(new, self.state)]
            self.applied = (np.where(act, m_u, self.applied[0]),
                            np.where(act, m_r, self.applied[1]))
        self.step_index += 1
        self.t = sample_time(self.step_index, self.period_ns)
        self._check_break()
        return self._check_limits()

    def _check_break(self) -> None:
        """``Plant._check_break``: the web breaks above its break tension or at
        ``plant.break_time``; z is set to 0."""
        z = self.state[0]
        t = self.t
        breaks = self.active & ~self.broken & ((z > self.break_tension)
                                               | ((0.0 <= self.break_time)
                                                  & (self.break_time <= t)))
        if breaks.any():
            self.broken |= breaks
            self._any_broken = True
            self.state[0] = np.where(breaks, 0.0, z)

    def _check_limits(self) -> np.ndarray:
        """``Plant._check_limits`` for the active runs: core reached, state not finite."""
        z, w_u, w_r, th_u, th_r = self.state
        r_u = self.Ru0 - self.k_a * th_u
        core = r_u <= self.core_radius
        with np.errstate(all="ignore"):     # the sum first, each value where it fails
            finite = np.isfinite(z + w_u + w_r + th_u + th_r)
            if not finite.all():
                finite |= (np.isfinite(z) & np.isfinite(w_u) & np.isfinite(w_r)
                           & np.isfinite(th_u) & np.isfinite(th_r))
        ended = self.active & (core | ~finite)
        for i in np.flatnonzero(ended):
            self.end_reasons[i] = self._end_text(i, float(r_u[i]), bool(core[i]))
        self.active = self.active & ~ended
        return ended

    def _end_text(self, i: int, r_u: float, core: bool) -> str:
        if core:
            return core_reached_text(r_u, float(self.core_radius[i]), self.t)
        return not_finite_text(self.t)

    def measure(self, drawing: np.ndarray) -> Tuple[np.ndarray, ...]:
        """``Plant.measure`` of every run: the Measurement fields as arrays (noise drawn
        run by run from each run's own ``random.Random`` stream, in the scalar order, for
        the runs of the mask ``drawing``: those whose scalar twin measures now)."""
        z, w_u, w_r, th_u, th_r = self.state
        tension = np.where((z > 0.0) & ~self.broken, z, 0.0)
        if self._noisy:
            tension, w_u, w_r = self._add_noise(drawing, tension, w_u.copy(), w_r.copy())
        r_r = self.Rr0 + self.k_a * th_r
        web_length = self.Rr0 * th_r + 0.5 * self.k_a * th_r * th_r
        t = np.full(self.B, self.t)
        return (t, tension, w_u, w_r, th_u, th_r, self.applied[0], self.applied[1],
                w_r * r_r, web_length)

    def _add_noise(self, drawing, tension, w_u, w_r):
        for i in self._noisy:
            if not drawing[i]:
                continue
            pl = self.plants[i]
            cfg, gauss = pl.config, pl._rng.gauss
            if cfg.tension_noise_std > 0.0:
                tension[i] += gauss(0.0, cfg.tension_noise_std)
            if cfg.speed_noise_std > 0.0:
                w_u[i] += gauss(0.0, cfg.speed_noise_std)
                w_r[i] += gauss(0.0, cfg.speed_noise_std)
        return tension, w_u, w_r

    def truth(self) -> Tuple[np.ndarray, ...]:
        """The :class:`~r2r_control.core.values.Truth` fields of every run at this sample
        (``Plant._truth_math`` itself, on arrays)."""
        z, w_u, w_r, th_u, th_r = self.state
        ext = self._disturbances(self.t)
        t = np.full(self.B, self.t)
        cols = Plant._truth_math(self._truth_of, t, z, w_u, w_r, th_u, th_r, *self.applied,
                                 self.broken.astype(float), *ext, np.where,
                                 self.nominal_model.coefficients)
        return tuple(c if getattr(c, "shape", None) == (self.B,) else np.full(self.B, c)
                     for c in cols)

"""Time signals of a scenario: set-point profiles and injected disturbances."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence, Tuple, Union

from .parameter_groups import (DisturbanceRewinderGroup, DisturbanceTensionGroup,
                               DisturbanceUnwinderGroup, RunParameters)

DisturbanceChannel = Union[DisturbanceTensionGroup, DisturbanceUnwinderGroup,
                           DisturbanceRewinderGroup]


class PiecewiseLinear:
    """Piecewise-linear profile through breakpoints, constant outside them.

    Parameters
    ----------
    times : sequence of float
        Strictly increasing breakpoint times, s.
    values : sequence of float
        Values at the breakpoints (same length).

    Notes
    -----
    ``slope(t)`` is the exact derivative between breakpoints and the right-hand
    derivative at a breakpoint; the second derivative is zero (the impulses at the
    breakpoints are not represented).
    """

    def __init__(self, times: Sequence[float], values: Sequence[float]):
        if len(times) != len(values) or not times:
            raise ValueError("times and values must be non-empty and of equal length")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"times must be strictly increasing, got {list(times)}")
        self.times = [float(t) for t in times]
        self.values = [float(v) for v in values]
        self._slopes = [(v1 - v0) / (t1 - t0) for t0, t1, v0, v1 in
                        zip(self.times, self.times[1:], self.values, self.values[1:])]

    def value_and_slope(self, t: float) -> Tuple[float, float]:
        """Value and time derivative at ``t``."""
        times = self.times
        if t <= times[0]:
            return self.values[0], (self._slopes[0] if len(times) > 1 and t == times[0] else 0.0)
        if t >= times[-1]:
            return self.values[-1], 0.0
        i = bisect.bisect_right(times, t) - 1
        slope = self._slopes[i]
        return self.values[i] + slope * (t - times[i]), slope

    def __call__(self, t: float) -> float:
        return self.value_and_slope(t)[0]


@dataclass(frozen=True)
class Sinusoid:
    """offset + amplitude sin(frequency t + phase) (Section 5 disturbances)."""

    amplitude: float = 0.0
    frequency: float = 0.0
    phase: float = 0.0
    offset: float = 0.0

    def __call__(self, t: float) -> float:
        return self.offset + self.amplitude * math.sin(self.frequency * t + self.phase)

    def rate(self, t: float) -> float:
        """Time derivative."""
        return self.amplitude * self.frequency * math.cos(self.frequency * t + self.phase)

    @classmethod
    def from_group(cls, d: DisturbanceChannel) -> "Sinusoid":
        """The disturbance of one channel, e.g. ``Sinusoid.from_group(p.disturbance.tension)``."""
        return cls(amplitude=float(d.amplitude), frequency=float(d.frequency),
                   phase=float(d.phase), offset=float(d.offset))

    @classmethod
    def from_flat(cls, params: Mapping[str, Any], channel: str) -> "Sinusoid":
        """The disturbance of ``channel`` (tension, unwinder or rewinder) of a flat dict."""
        p = RunParameters.from_flat(params, check=False)
        return cls.from_group(getattr(p.disturbance, channel))

"""Safety logic shared by the in-process simulation and the nodes (no ROS import).

* :func:`check_measurement` refuses physically impossible samples (non-finite values,
  tension below ``safety.min_tension``, roll speed beyond ``safety.max_roll_speed``);
  the nodes keep their last good state instead of propagating them.
* :class:`SafetySupervisor` decides when the controller must stop driving the line:
  a web that has carried tension and then reads below ``safety.slack_tension`` for
  ``safety.slack_time`` is slack or broken; the safe action ramps both torques to zero
  at ``safety.torque_ramp`` and is latched (a broken web needs an operator).  The nodes
  also enter the safe action on stale measurements (real time), and leave it when the
  measurements return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Tuple


@dataclass
class SafetyLimits:
    """Thresholds of the safety logic (see ``safety.*`` parameters)."""

    slack_tension: float = 2.0
    slack_time: float = 0.02
    torque_ramp: float = 50.0
    max_roll_speed: float = 500.0
    min_tension: float = -5.0

    @classmethod
    def from_flat(cls, params: Mapping[str, Any]) -> "SafetyLimits":
        s = "safety."
        return cls(slack_tension=params[s + "slack_tension"], slack_time=params[s + "slack_time"],
                   torque_ramp=params[s + "torque_ramp"],
                   max_roll_speed=params[s + "max_roll_speed"],
                   min_tension=params[s + "min_tension"])


def check_measurement(m, limits: SafetyLimits) -> Optional[str]:
    """Why measurement ``m`` is physically impossible, or None if it is plausible."""
    for name in ("tension", "omega_u", "omega_r", "theta_u", "theta_r"):
        v = getattr(m, name)
        if not math.isfinite(v):
            return f"{name} = {v!r} is not finite"
    if m.tension < limits.min_tension:
        return f"tension {m.tension:.6g} N is below {limits.min_tension:g} N"
    for name in ("omega_u", "omega_r"):
        v = getattr(m, name)
        if abs(v) > limits.max_roll_speed:
            return f"{name} = {v:.6g} rad/s is beyond +-{limits.max_roll_speed:g} rad/s"
    return None


class SafetySupervisor:
    """Slack/broken-web detection and the safe action (torques ramped to zero).

    Parameters
    ----------
    limits : SafetyLimits
    period : float
        Sample period, s (the ramp advances ``torque_ramp * period`` per sample).
    """

    def __init__(self, limits: SafetyLimits, period: float):
        self.limits = limits
        self.period = float(period)
        self.reset()

    def reset(self) -> None:
        self.armed = False           # the web has carried tension
        self.low_since: Optional[float] = None
        self.reason: Optional[str] = None    # latched reason of the safe action
        self._torques: Optional[Tuple[float, float]] = None

    @property
    def safe(self) -> bool:
        return self.reason is not None

    def observe(self, t: float, tension: float) -> Optional[str]:
        """Update with a measured tension; returns the reason when the safe action starts."""
        lim = self.limits
        if self.reason is not None:
            return None
        if tension > lim.slack_tension:
            self.armed = True
            self.low_since = None
            return None
        if not self.armed:
            return None
        if self.low_since is None:
            self.low_since = t
        if t - self.low_since >= lim.slack_time - 1e-12:
            self.reason = (f"web slack or broken: tension {tension:.3g} N below "
                           f"{lim.slack_tension:g} N since t = {self.low_since:.6g} s")
            return self.reason
        return None

    def enter(self, reason: str) -> None:
        """Start the safe action for an external reason (e.g. stale measurements)."""
        if self.reason is None:
            self.reason = reason

    def leave(self) -> None:
        """End a safe action entered with :meth:`enter` (data back)."""
        self.reason = None
        self._torques = None

    def ramp(self, last_torques: Tuple[float, float],
             dt: Optional[float] = None) -> Tuple[float, float]:
        """Torques of the safe action at this sample: one ramp step towards zero.

        The step is ``torque_ramp * dt``; ``dt`` defaults to the sample period (one call per
        sample).  A caller driven by a wall-clock timer passes the time since its previous
        call, so that a late or skipped timer tick does not slow the ramp down.
        """
        if self._torques is None:
            self._torques = last_torques
        step = self.limits.torque_ramp * (self.period if dt is None else max(0.0, dt))

        def towards_zero(m: float) -> float:
            return 0.0 if abs(m) <= step else m - math.copysign(step, m)

        self._torques = (towards_zero(self._torques[0]), towards_zero(self._torques[1]))
        return self._torques


def supervise(safety: Optional["SafetySupervisor"], t: float, tension: float, M_u: float,
              M_r: float, last_torques: Tuple[float, float], who: str
              ) -> Tuple[float, float, float]:
    """The last stage of both controllers: the safe action overrides the torques.

    Returns ``(M_u, M_r, safe)`` with ``safe`` 1.0 while the safe action (torques ramped
    from ``last_torques`` towards zero) is on, else 0.0.  Raises ``FloatingPointError``
    for a non-finite torque (``who`` names the controller), which the callers never
    publish.
    """
    safe = 0.0
    if safety is not None:
        safety.observe(t, tension)
        if safety.safe:
            M_u, M_r = safety.ramp(last_torques)
            safe = 1.0
    if not (math.isfinite(M_u) and math.isfinite(M_r)):
        raise FloatingPointError(f"{who} produced a non-finite torque at t = {t}")
    return M_u, M_r, safe

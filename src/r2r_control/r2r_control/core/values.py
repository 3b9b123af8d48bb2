"""The values that travel along the loop plant -> observer -> controller -> plant, and the
sample-time helpers (no ROS import, no numpy).

* :class:`Measurement`: what the plant publishes at a sample (``/r2r/measurement``);
  :class:`Truth`: what only the analysis sees (``/r2r/truth``).
* :class:`DisturbanceEstimate`: an observer's d_T, d_u, d_r (eqs. 21-23;
  ``/r2r/disturbance_estimate``); :class:`Surfaces`: the controller's sliding surfaces
  and saturation flags, the fuzzy observer's input.
* :class:`ControlOutput`: a controller's torque commands and internals (``/r2r/command``,
  ``/r2r/controller/internals``).
* :func:`sample_period`, :func:`sample_time`, :func:`stamp_seconds`: one formula each for
  the sample grid, so that every node computes the same times to the last bit.

Their wire layouts are in :mod:`r2r_control.dataio.topics`.
"""

from __future__ import annotations

from typing import NamedTuple


def sample_period(rate_hz: float) -> float:
    """Sample period h, s, as a whole number of nanoseconds (stamps are exact)."""
    return int(round(1e9 / rate_hz)) / 1e9


def sample_time(step: int, period_ns: int) -> float:
    """Time of sample ``step``, s: ``step * period_ns / 1e9`` (the one formula used by the
    plant and by every node that reads a stamp, so times agree to the last bit)."""
    return (step * period_ns) / 1e9


def stamp_seconds(stamp_ns: int) -> float:
    """Seconds of an integer-nanosecond stamp (same rounding as :func:`sample_time`)."""
    return stamp_ns / 1e9


class Measurement(NamedTuple):
    """What the plant publishes at one sample (SI units).

    ``torque_u``/``torque_r`` are the torques applied over the interval that ends at
    ``t`` (zero at t = 0).  ``web_length`` is the web length wound on the rewinder.
    """

    t: float
    tension: float
    omega_u: float
    omega_r: float
    theta_u: float
    theta_r: float
    torque_u: float
    torque_r: float
    line_speed: float
    web_length: float


class Truth(NamedTuple):
    """Ground truth at one sample, for analysis only (never fed to a controller).

    ``d_*`` are the lumped disturbances of eqs. 21-23 with respect to the nominal
    model (external disturbance plus the model mismatch terms), evaluated with the
    state at ``t`` and the torques applied over the interval ending at ``t``;
    ``ext_*`` are the injected external disturbances alone.
    """

    t: float
    tension: float
    omega_u: float
    omega_r: float
    r_u: float
    r_r: float
    J_u: float
    J_r: float
    d_T: float
    d_u: float
    d_r: float
    ext_T: float
    ext_u: float
    ext_r: float
    slack: float
    broken: float


class DisturbanceEstimate(NamedTuple):
    """Estimated lumped disturbances of eqs. 21-23: N/s, rad/s^2, rad/s^2."""

    d_T: float
    d_u: float
    d_r: float


ZERO_ESTIMATE = DisturbanceEstimate(0.0, 0.0, 0.0)
ESTIMATE_LABELS = ("d_T", "d_u", "d_r")


class Surfaces(NamedTuple):
    """Sliding surfaces (N, rad/s, rad/s) and drive saturation flags of one sample."""

    S_T: float
    S_u: float
    S_r: float
    saturated_u: bool = False
    saturated_r: bool = False


class ControlOutput(NamedTuple):
    """Torque commands (clipped to the drive limits) and the controller's internals."""

    t: float
    torque_u: float
    torque_r: float
    S_T: float
    S_u: float
    S_r: float
    W_ud: float
    dW_ud: float
    W_rd: float
    dW_rd: float
    tension_ref: float
    line_speed_ref: float
    torque_u_unclipped: float
    torque_r_unclipped: float
    safe_mode: float = 0.0


#: Labels of ``/r2r/controller/internals`` (every ControlOutput field after the torques).
INTERNAL_LABELS = ControlOutput._fields[3:]

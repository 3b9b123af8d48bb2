"""The tension controllers (no ROS import): one :class:`Controller` protocol, two
implementations and one factory.

* :mod:`.smc`: :class:`CascadedSMC`, the paper's cascaded sliding-mode controller
  (Section 3, eqs. 24-40; with observer compensation eqs. 60-62, 70-72), switching by
  ``sgn`` or by saturation in a boundary layer.
* :mod:`.pi`: :class:`PIController`, the industrial baseline (cascaded PI with
  feed-forward).
* :func:`make_controller`: the one ``controller.type`` names.

Both return a :class:`~r2r_control.core.values.ControlOutput` per sample.
"""

from __future__ import annotations

from typing import Any, Mapping, Union

from ..parameter_groups import RunParameters, as_run_parameters
from .pi import PIController, PIGains
from .protocol import Controller, wants_safety_supervisor
from .smc import SATURATION, SIGN, CascadedSMC, SMCGains, saturation, sign

__all__ = ["Controller", "CascadedSMC", "SMCGains", "PIController", "PIGains",
           "make_controller", "SIGN", "SATURATION", "sign", "saturation"]


def make_controller(params: Union[RunParameters, Mapping[str, Any]]) -> Controller:
    """The controller selected by ``controller.type``: the cascaded SMC or the PI baseline,
    from the parameter groups ``params`` or a flat parameter dict (as given; without a
    safety supervisor when it has no ``safety.*`` parameters)."""
    safety = wants_safety_supervisor(params)
    p = as_run_parameters(params, check=False)
    kind = p.controller.type
    if kind == "pi":
        return PIController.from_params(p, safety)
    if kind == "smc":
        return CascadedSMC.from_params(p, safety)
    raise ValueError(f"unknown controller type {kind!r} (expected smc or pi)")

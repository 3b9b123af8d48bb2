"""The :class:`Controller` protocol: what a node and ``simulate()`` need of a controller."""

from __future__ import annotations

from typing import Any, Mapping, Optional, Protocol, Tuple

from ..parameter_groups import RunParameters
from ..values import ControlOutput, DisturbanceEstimate, Measurement


class Controller(Protocol):
    """What ``simulate()`` needs of a tension controller, and the core of what the
    controller node needs (it also sets ``gains``, the set points and the ``safety`` and
    ``resume`` guards both implementations have): the commands of one sample.
    Implemented by :class:`~.smc.CascadedSMC` (the paper's, eqs. 24-40) and
    :class:`~.pi.PIController` (the industrial baseline);
    :func:`~r2r_control.core.controllers.make_controller` builds the one
    ``controller.type`` names."""

    #: The torques (M_u, M_r) of the last command: what a node holds when it cannot
    #: compute, and where the safe action's ramp to zero starts (its steps write it).
    last_torques: Tuple[float, float]
    #: The drive limits (|M_u|, |M_r| at most), N m, that its commands are clipped to.
    torque_limits: Tuple[float, float]

    def compute(self, m: Measurement,
                estimate: Optional[DisturbanceEstimate] = None) -> ControlOutput:
        """Torque commands for measurement ``m`` and disturbance estimate ``estimate``
        (None: no compensation)."""


def wants_safety_supervisor(params: Mapping[str, Any]) -> bool:
    """Whether a controller built from ``params`` gets a safety supervisor: always from
    typed groups; from a flat dict only when it has the ``safety.*`` parameters (a flat
    dict of the controller's gains alone builds a bare controller, as before)."""
    return isinstance(params, RunParameters) or "safety.slack_tension" in params

"""The classical controllers by name: the one map that every script and agent looks them up in."""

from __future__ import annotations

from typing import Any

from controllers.heading import ForceHeadingController
from controllers.policies import ForcePositionController, IndependentWheelController, WheelPolicy
from hermies_env.vehicle import VehicleSpec

__all__ = ["CONTROLLERS", "controller_class", "make_controller"]

#: ``"independent"``: the independent-wheel baseline (the report without force control);
#: ``"force"``: the report's force/position controller; ``"force_heading"``: the force/position
#: controller with a heading and pose loop on the gyro and the pose fixes (the env's ``sensors``;
#: without any it is ``"force"``). Tables list them in this order.
CONTROLLERS: dict[str, type[WheelPolicy]] = {
    "independent": IndependentWheelController,
    "force": ForcePositionController,
    "force_heading": ForceHeadingController,
}


def controller_class(name: str) -> type[WheelPolicy]:
    """The class of controller ``name``; raises ``ValueError`` naming the allowed names."""
    if name not in CONTROLLERS:
        raise ValueError(f"controller must be one of {sorted(CONTROLLERS)}, got {name!r}")
    return CONTROLLERS[name]


def make_controller(name: str, vehicle: VehicleSpec, dt: float, **kwargs: Any) -> WheelPolicy:
    """Controller ``name`` for the nominal ``vehicle`` at control period ``dt`` (s, must be > 0).

    ``kwargs`` go to the constructor (e.g. ``integer=True``, ``record=True``). Raises
    ``ValueError`` for an unknown name, naming the allowed ones.
    """
    return controller_class(name)(vehicle, dt, **kwargs)

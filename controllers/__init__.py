"""Classical controllers of vehicles with N >= 2 steerable drive wheels.

* :mod:`controllers.constraints`: rigid-body constraints and the pseudovelocity
  decomposition (Sections 2-3 of the report);
* :mod:`controllers.motor_driver`: the per-wheel Motor Driver, in floating point
  and as the robot's integer loop (Section 6);
* :mod:`controllers.policies`: the independent-wheel baseline and the
  force/position controller (Sections 4-5) as SB3-style policies;
* :mod:`controllers.registry`: those policies by name, the one list the experiments read
  (:data:`CONTROLLERS`, :func:`register_controller`, :func:`controller_names`,
  :func:`make_controller`).
"""

from controllers.motor_driver import Int32Checker, IntegerMotorDriver, MotorDriver
from controllers.policies import (
    ForceGains,
    ForcePositionController,
    IndependentWheelController,
    Signals,
    WheelPolicy,
)
from controllers.registry import *  # noqa: F403 (the registry's public names: its __all__)
from controllers.registry import __all__ as _REGISTRY_NAMES

__all__ = [
    "ForceGains",
    "ForcePositionController",
    "IndependentWheelController",
    "Int32Checker",
    "IntegerMotorDriver",
    "MotorDriver",
    "Signals",
    "WheelPolicy",
    *_REGISTRY_NAMES,
]

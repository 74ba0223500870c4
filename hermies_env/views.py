"""What a reward term or an observation block registered from outside the package reads.

:class:`StepArrays` holds read-only arrays of the vehicles being evaluated, one row
per vehicle (``S`` rows: one for the single env, up to ``M`` for the vector env), as
they are right after a step (or at a reset). The functions of
:func:`hermies_env.rewards.register_reward_term` and
:func:`hermies_env.observation.register_observation_block` take one and return one
value (a reward term) or one row of values (a block) per vehicle, computed with
numpy over the leading axis: the same function serves the single and the vector env.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class StepArrays(NamedTuple):
    """Read-only arrays of ``S`` vehicles after a step, or at their reset (row ``s``: vehicle ``index[s]``).

    Attributes
    ----------
    index:
        (S,) int, the vehicles' indices in their simulation.
    k:
        (S,) int, Motor Driver ticks since the reset (plan samples).
    time:
        (S,) float, s since the reset (``k dt``).
    readings:
        (S, N) :data:`hermies_env.core.WHEEL_READINGS`: each wheel's last command
        (``action``, a torque fraction), ``encoder`` (m), ``encoder_velocity`` (m/s),
        Motor Driver state and ``correction`` (rad).
    plan:
        (S, N) :data:`hermies_env.core.PLAN_SAMPLE`: the plan's sample at tick ``k``
        (``velocity``, ``distance``, ``steering``, ``acceleration``, ``steering_rate``).
    plan_next:
        (S, N) :data:`hermies_env.core.PLAN_SAMPLE` for the end of the next step (what
        the observation's plan blocks show).
    pose:
        (S, 3) the true pose (x m, y m, yaw rad) of the reference point (privileged).
    plan_pose:
        (S, 3) the planned pose at tick ``k``.
    action:
        (S, A) the step's action as the env received it (zeros at a reset).
    info:
        The step's info values by key (``time``, ``wheel_distance``, ``pose``,
        ``slip_velocity``, ``tyre_force``, ..., the built-in ``reward_*`` terms;
        :func:`hermies_env.core.info_slices`), (S,) or (S, N) each; at a reset, the state
        at the reset. The registered terms' keys are not among them.
    dt:
        Control period (one tick), s.
    step_dt:
        Env step, s (``hold * dt``).
    """

    index: np.ndarray
    k: np.ndarray
    time: np.ndarray
    readings: np.ndarray
    plan: np.ndarray
    plan_next: np.ndarray
    pose: np.ndarray
    plan_pose: np.ndarray
    action: np.ndarray
    info: dict[str, np.ndarray]
    dt: float
    step_dt: float


def frozen(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a``."""
    v = a.view()
    v.flags.writeable = False
    return v

"""The reward's terms: one open table, :data:`REWARD_TABLE`.

Each step's reward is ``sum_k w_k * term_k``, over the terms switched on, and each
weighted term ``w_k * term_k`` is in ``info["reward_<name>"]``. A term is a
:class:`RewardTerm`: a name, a function of the step's
:class:`~hermies_env.views.StepArrays` returning one value per vehicle, a default
weight, whether the robot could compute it (``privileged``: it reads the ground
truth) and a line of doc.

The four built-in terms (``ratio``, ``tracking``, ``effort``, ``slip``) are always on
(weights: their defaults, or :class:`RewardWeights`). The compiled step computes them
at every Motor Driver tick and sums them over the env step; their ``fn`` is the same
definition in numpy, for one tick. A term registered with :func:`register_reward_term`
(from any module) is on in an env whose ``reward_weights`` name it
(``HermiesEnv(reward_weights={"ratio": 10, "my_term": 0.5})``); it is computed once per
env step, right after the compiled step, over all vehicles stepped at once, in the
single and the vector env alike. An env whose weights name no such term is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hermies_env.views import StepArrays

__all__ = [
    "PACKAGE_TERMS",
    "REWARD_TABLE",
    "RewardTerm",
    "RewardWeights",
    "register_reward_term",
    "reward_table_markdown",
]

#: The package's own switchable terms: the pose against the plan, which the episode's
#: ``rotation_error_pct`` and ``final_position_error_m`` grade and the encoder terms do not see.
#: Privileged (they read the true pose): a critic may learn from them, the robot cannot compute
#: them. Off unless ``reward_weights`` names them; the default weights are suggestions, per rad
#: and per m, on the scale of the ``-v1`` tracking weight (10 per m).
PACKAGE_TERMS = ("true_rotation", "true_position")
#: The ratio term's distance floor, m (``max(|p|, 0.1 m)``).
RATIO_DISTANCE_FLOOR = 0.1


@dataclass(frozen=True)
class RewardTerm:
    """One term of the reward.

    Attributes
    ----------
    name:
        Its name: the key of ``reward_weights`` and, as ``reward_<name>``, of ``info``.
    fn:
        ``fn(arrays: StepArrays) -> (S,) float``, the term's value per vehicle before its weight.
    default_weight:
        Its weight when ``reward_weights`` does not name it (built-in terms; a registered
        term is off unless named, and this is its suggested weight), >= 0.
    privileged:
        Whether it reads what the robot cannot measure (the ground truth).
    doc:
        One line: what it measures, with units.
    builtin:
        Computed in the compiled step (the four terms of the package).
    """

    name: str
    fn: Callable[[StepArrays], np.ndarray]
    default_weight: float
    privileged: bool
    doc: str
    builtin: bool = False

    @property
    def info_key(self) -> str:
        """``reward_<name>``."""
        return f"reward_{self.name}"


def _ratio(a: StepArrays) -> np.ndarray:
    q, p = a.readings["encoder"], a.plan["distance"]
    pp = np.sum(p * p, axis=1)
    pn = np.sqrt(pp)
    safe = np.where(pn > 0.0, pp, 1.0)
    o = np.where((pn > 0.0)[:, None], q - (np.sum(q * p, axis=1) / safe)[:, None] * p, q)
    return -100.0 * np.sqrt(np.sum(o * o, axis=1)) / np.maximum(pn, RATIO_DISTANCE_FLOOR)


def _tracking(a: StepArrays) -> np.ndarray:
    return -np.mean(np.abs(a.readings["encoder"] - a.plan["distance"]), axis=1)


def _effort(a: StepArrays) -> np.ndarray:
    return -np.mean(a.readings["action"] ** 2, axis=1)


def _slip(a: StepArrays) -> np.ndarray:
    return -np.mean(a.info["slip_velocity"], axis=1)


#: name -> term, in the order of ``info``'s ``reward_*`` keys (the built-in terms first).
REWARD_TABLE: dict[str, RewardTerm] = {
    t.name: t
    for t in (
        RewardTerm(
            "ratio", _ratio, 0.02, False,
            "``-100 |q - (q.p) p / |p|^2| / max(|p|, 0.1 m)``: percent of constraint violation",
            builtin=True,
        ),
        RewardTerm("tracking", _tracking, 1.0, False, "``-mean_i |q_i - p_i|`` (m)", builtin=True),
        RewardTerm(
            "effort", _effort, 0.05, False, "``-mean_i a_i^2`` (``a``: the torque as a fraction of the limit)",
            builtin=True,
        ),
        RewardTerm("slip", _slip, 1.0, True, "``-mean_i |s_i|`` (m/s, true slip)", builtin=True),
    )
}  # fmt: skip
#: The built-in terms' names, in the order of the compiled step's weights.
BUILTIN_TERMS = tuple(REWARD_TABLE)


def register_reward_term(
    name: str,
    fn: Callable[[StepArrays], np.ndarray],
    default_weight: float = 1.0,
    privileged: bool = False,
    doc: str = "",
) -> RewardTerm:
    """Add a term to :data:`REWARD_TABLE`; an env switches it on by naming it in ``reward_weights``.

    ``fn(arrays)`` returns the term's (S,) values for the vehicles of ``arrays`` (a
    :class:`~hermies_env.views.StepArrays`), without its weight. Registering a name again
    replaces its entry (not a built-in's). Returns the entry.
    """
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"reward term name must be an identifier, got {name!r}")
    old = REWARD_TABLE.get(name)
    if old is not None and (old.builtin or name in PACKAGE_TERMS):
        raise ValueError(f"reward term {name!r} is built in; choose another name")
    if not callable(fn):
        raise ValueError(f"reward term {name!r}: fn must be callable (arrays) -> (S,) values, got {fn!r}")
    _check_weight(f"reward term {name} default_weight", default_weight)
    term = RewardTerm(name, fn, float(default_weight), bool(privileged), str(doc))
    REWARD_TABLE[name] = term
    return term


def reward_table_markdown() -> str:
    """The table of reward terms (Markdown), as the env's docstring shows it."""
    rows = ["| term | value | privileged |", "|---|---|---|"]
    for t in REWARD_TABLE.values():
        rows.append(
            f"| ``{t.info_key}`` | ``w.{t.name}`` times {t.doc} | {'yes' if t.privileged else 'no'} |"
        )
    return "\n".join(rows)


def _check_weight(name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise ValueError(f"{name} must be a number >= 0, got {v!r}")
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be >= 0, got {v!r}")


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward's named terms (each built-in term is <= 0).

    Attributes
    ----------
    ratio:
        Per percent of constraint violation: the encoder distances' deviation
        from the planned wheel-distance *direction*, relative to the planned
        distance (for two wheels, about the rotation-ratio error).
    tracking:
        Per metre of mean |encoder distance - planned distance|.
    effort:
        Per unit of mean squared action (torque fraction).
    slip:
        Per m/s of mean true contact slip speed (ground truth the policy does
        not observe).
    extra:
        ``((name, weight), ...)``: the registered terms switched on
        (:func:`register_reward_term`), in the table's order.
    """

    ratio: float = REWARD_TABLE["ratio"].default_weight
    tracking: float = REWARD_TABLE["tracking"].default_weight
    effort: float = REWARD_TABLE["effort"].default_weight
    slip: float = REWARD_TABLE["slip"].default_weight
    extra: tuple[tuple[str, float], ...] = field(default=())

    def __post_init__(self) -> None:
        for name in BUILTIN_TERMS:
            _check_weight(f"reward weight {name}", getattr(self, name))
        for name, w in self.extra:
            term = REWARD_TABLE.get(name)
            if term is None or term.builtin:
                raise ValueError(f"reward weight {name!r} names no registered term; allowed: {_allowed()}")
            _check_weight(f"reward weight {name}", w)

    @classmethod
    def resolve(cls, weights: RewardWeights | Mapping[str, float] | None) -> RewardWeights:
        """``weights`` as a :class:`RewardWeights` (``None``: the defaults; a dict: weights by term name)."""
        if weights is None:
            return cls()
        if isinstance(weights, cls):
            return weights
        if isinstance(weights, dict):
            unknown = sorted(set(weights) - set(REWARD_TABLE))
            if unknown:
                raise ValueError(f"reward_weights has unknown keys {unknown}; allowed: {_allowed()}")
            extra = tuple((n, weights[n]) for n in REWARD_TABLE if n in weights and n not in BUILTIN_TERMS)
            return cls(**{n: weights[n] for n in BUILTIN_TERMS if n in weights}, extra=extra)
        raise ValueError(f"reward_weights must be a RewardWeights, a dict or None, got {weights!r}")

    def as_tuple(self) -> tuple[float, float, float, float]:
        """(ratio, tracking, effort, slip)."""
        return (self.ratio, self.tracking, self.effort, self.slip)

    @property
    def terms(self) -> tuple[str, ...]:
        """The registered (not built-in) terms switched on, in the table's order."""
        return tuple(name for name, _ in self.extra)

    def by_name(self) -> dict[str, float]:
        """Every term's weight by name (the built-in terms, then the registered ones switched on)."""
        return {**{n: float(getattr(self, n)) for n in BUILTIN_TERMS}, **{n: float(w) for n, w in self.extra}}


def _allowed() -> str:
    return ", ".join(REWARD_TABLE)


# ------------------------------------------------- the package's own switchable terms
def _wrapped_yaw_error(a: StepArrays) -> np.ndarray:
    d = a.pose[:, 2] - a.plan_pose[:, 2]
    return np.abs(np.arctan2(np.sin(d), np.cos(d)))


def _true_rotation(a: StepArrays) -> np.ndarray:
    return -_wrapped_yaw_error(a)


def _true_position(a: StepArrays) -> np.ndarray:
    return -np.hypot(a.pose[:, 0] - a.plan_pose[:, 0], a.pose[:, 1] - a.plan_pose[:, 1])


register_reward_term(
    "true_rotation", _true_rotation, 10.0, True,
    "``-|wrap(yaw - yaw_plan)|`` (rad, true yaw against the planned yaw at the same tick)",
)  # fmt: skip
register_reward_term(
    "true_position", _true_position, 10.0, True,
    "``-|(x, y) - (x, y)_plan|`` (m, true reference point against the planned one)",
)  # fmt: skip

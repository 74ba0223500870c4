"""The classical controllers by name: the one list that every script and agent reads, open from outside.

Built in, in this order (the order of every table): ``"independent"``, the independent-wheel
baseline (the report without force control); ``"force"``, the report's force/position
controller; ``"force_heading"``, the force/position controller with a heading and pose loop on
the gyro and the pose fixes (the env's ``sensors``; without any it is ``"force"``).

Adding one (from any module, without editing the package)::

    from controllers import register_controller

    register_controller("proportional", MyController, title="proportional wheel-speed law")

after which ``experiments.evaluate --policy proportional`` (:func:`agents.registry.make_policy`)
finds it in a process that registered it, and the comparison runs it as a classical arm when
it is named: ``CompareConfig(controllers=(..., "proportional"))`` or
``experiments.compare --controllers independent force force_heading proportional`` from a script
that registered it and then calls ``experiments.compare.main``. The comparison's default arms
are the entries registered with ``compared=True`` (the built-in three); a controller with
``sensors=True`` runs in the comparison's sensor group, the others through each action mode.

What a registered class must provide (checked by :func:`register_controller`):

* ``cls.from_env(env, **kwargs)``: a policy for a (wrapped) Hermies env or a vector env of them
  (kwargs such as ``integer=True`` or ``record=True`` are the controller's to accept or refuse
  with ``ValueError``). It may raise ``ValueError`` when it cannot act on that env (e.g. a
  two-wheel law on the four-wheel vehicle): the comparison then marks it unsupported there.
* ``policy.predict(observation, state=None, episode_start=None, deterministic=True)``, as
  stable-baselines3's: one observation ``(obs_dim,)`` or a batch ``(n_envs, obs_dim)`` of the
  env's layout; returns ``(action, state)``, the action ``(action_dim,)`` or
  ``(n_envs, action_dim)`` in the env's action space; ``episode_start`` (one bool per env)
  marks the first observation of an episode.
* For :func:`make_controller` only: a constructor ``cls(vehicle, dt, **kwargs)``.

A :class:`~controllers.policies.WheelPolicy` subclass has all of it (it implements ``_act``
over the batch's observation blocks; see :mod:`controllers.policies`).
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from controllers.heading import ForceHeadingController
from controllers.policies import ForcePositionController, IndependentWheelController, WheelPolicy
from hermies_env.vehicle import VehicleSpec

__all__ = [
    "CONTROLLERS",
    "ControllerInfo",
    "controller_class",
    "controller_info",
    "controller_names",
    "make_controller",
    "register_controller",
    "report_controller",
    "unregister_controller",
]


@dataclass(frozen=True)
class ControllerInfo:
    """One registered controller: its class and what the experiments need to know of it."""

    name: str
    """Its name in the registry, the tables and the command lines."""
    cls: type
    """The policy class (``from_env`` and SB3-style ``predict``)."""
    title: str
    """A display title for figures."""
    sensors: bool = False
    """It reads the env's sensors (gyro, pose fixes): the comparison runs it in its sensor group."""
    compared: bool = False
    """One of the comparison's default classical arms (``CompareConfig.controllers`` unset)."""
    force_control: bool | None = None
    """The report's controller with force control off (False) or on (True), Table 3's two
    columns; None for any other controller."""


_BUILT_IN = ("independent", "force", "force_heading")
_ENTRIES: dict[str, ControllerInfo] = {}
_CLASSES: dict[str, type] = {}

#: Name -> class of every registered controller, in registration order (read-only; add with
#: :func:`register_controller`).
CONTROLLERS: MappingProxyType[str, type] = MappingProxyType(_CLASSES)


def _check_policy_class(cls: Any) -> None:
    """``cls`` is a WheelPolicy subclass, or a class with ``from_env`` and an SB3-style ``predict``."""
    if not isinstance(cls, type):
        raise ValueError(f"cls must be a class, got {cls!r}")
    if issubclass(cls, WheelPolicy):
        return
    if not callable(getattr(cls, "from_env", None)):
        raise ValueError(
            f"cls {cls.__name__} must be a WheelPolicy subclass or have a from_env(env, **kwargs)"
        )
    predict = getattr(cls, "predict", None)
    try:
        inspect.signature(predict).bind(None, None, None, None, True)  # self, obs, state, start, det.
    except (TypeError, ValueError):
        raise ValueError(
            f"cls {cls.__name__} must have an SB3-style predict(observation, state, episode_start, "
            f"deterministic), got {predict!r}"
        ) from None


def register_controller(
    name: str,
    cls: type,
    *,
    title: str | None = None,
    sensors: bool = False,
    compared: bool = False,
    force_control: bool | None = None,
    replace: bool = False,
) -> ControllerInfo:
    """Register controller ``cls`` under ``name`` (see the module docstring for what ``cls`` needs).

    ``name``: a non-empty string without whitespace or ``/``, not already registered unless
    ``replace=True`` (which keeps its place in the order). ``title``: for figures (default
    ``name``). ``sensors``, ``compared``, ``force_control``: see :class:`ControllerInfo`; at most
    one controller has each ``force_control`` value. Returns the entry; raises ``ValueError``
    naming the field, the value and what is allowed.
    """
    if not isinstance(name, str) or not name or any(c.isspace() or c == "/" for c in name):
        raise ValueError(f"name must be a non-empty str without whitespace or '/', got {name!r}")
    if name in _ENTRIES and not replace:
        raise ValueError(f"controller {name!r} is already registered (pass replace=True to replace it)")
    _check_policy_class(cls)
    title = name if title is None else title
    if not isinstance(title, str) or not title:
        raise ValueError(f"title must be a non-empty str, got {title!r}")
    for field, value in (("sensors", sensors), ("compared", compared), ("replace", replace)):
        if not isinstance(value, bool):
            raise ValueError(f"{field} must be a bool, got {value!r}")
    if force_control is not None:
        if not isinstance(force_control, bool):
            raise ValueError(f"force_control must be None or a bool, got {force_control!r}")
        other = next((e.name for e in _ENTRIES.values() if e.force_control is force_control), name)
        if other != name:
            raise ValueError(f"force_control={force_control} is already controller {other!r}'s")
    info = ControllerInfo(name, cls, title, sensors, compared, force_control)
    _ENTRIES[name] = info
    _CLASSES[name] = cls
    return info


def unregister_controller(name: str) -> None:
    """Remove controller ``name``; the built-in ones stay (replace them with ``replace=True``)."""
    controller_info(name)
    if name in _BUILT_IN:
        raise ValueError(f"the built-in controller {name!r} cannot be unregistered (use replace=True)")
    del _ENTRIES[name], _CLASSES[name]


def controller_info(name: str) -> ControllerInfo:
    """The entry of controller ``name``; raises ``ValueError`` naming the registered names."""
    if not isinstance(name, str) or name not in _ENTRIES:
        raise ValueError(f"controller must be one of {list(_ENTRIES)}, got {name!r}")
    return _ENTRIES[name]


def controller_class(name: str) -> type:
    """The class of controller ``name``; raises ``ValueError`` naming the allowed names."""
    return controller_info(name).cls


def controller_names(*, sensors: bool | None = None, compared: bool | None = None) -> tuple[str, ...]:
    """The registered names in order, those with the given ``sensors`` / ``compared`` (None: any)."""
    return tuple(
        e.name
        for e in _ENTRIES.values()
        if (sensors is None or e.sensors == sensors) and (compared is None or e.compared == compared)
    )


def report_controller(force_control: bool) -> str:
    """The name of the report's controller with force control on (True) or off (False)."""
    for e in _ENTRIES.values():
        if e.force_control is bool(force_control):
            return e.name
    raise ValueError(f"no controller is registered with force_control={bool(force_control)}")


def make_controller(name: str, vehicle: VehicleSpec, dt: float, **kwargs: Any) -> Any:
    """Controller ``name`` for the nominal ``vehicle`` at control period ``dt`` (s, must be > 0).

    ``kwargs`` go to the constructor (e.g. ``integer=True``, ``record=True``). Raises
    ``ValueError`` for an unknown name, naming the allowed ones.
    """
    return controller_class(name)(vehicle, dt, **kwargs)


register_controller(
    "independent", IndependentWheelController, title="independent-wheel controller (no force control)",
    compared=True, force_control=False,
)  # fmt: skip
register_controller(
    "force", ForcePositionController, title="force/position controller", compared=True, force_control=True
)
register_controller(
    "force_heading", ForceHeadingController, title="force/position controller with a heading and pose loop",
    sensors=True, compared=True,
)  # fmt: skip

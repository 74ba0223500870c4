"""The off-policy learners' throughput tables (SAC, TQC through the Motor Driver) and their checks.

The entries here replace :mod:`agents.algorithms`' generic off-policy entries for the pure
variant through the Motor Driver (``action_mode="motor_driver"``). They keep the interface of
PPO's ``pure``/``motor_driver`` entry (``agents.config._PURE_MOTOR_DRIVER``: the 20 Hz Wheel
Driver, the ``tracking_error`` feature, reward weights ``tracking`` 10 and ``ratio`` 0.2), so
that SAC or TQC learns exactly the task PPO learns, with the same sensors.

Shape: parallel off-policy RL as FastTD3 does it, scaled to 2 CPU cores: many sub-envs of the
native vector env (:mod:`agents.vec_env`) feeding one replay buffer, large batches, an
update-to-data ratio (UTD, gradient steps per collected transition) well below one, and a
buffer that holds the whole budget (nothing is ever evicted). With ``n_envs`` sub-envs,
``train_freq`` vector steps between updates and ``gradient_steps`` per update,

    UTD = gradient_steps / (n_envs * train_freq).

Measured (``HermiesRandom-v0``, training seed 0, the validation curve ``agents.training``
records: mean |ratio error| of the 5 validation episodes; each run stopped by wall-clock; one
run after another under ``nice -n 5`` on the 2-core machine while other jobs kept its load
average at 9-13 (4-6 processes per core), so the seconds are far from an idle machine's;
compare the ratios between neighbouring rows, not the seconds):

| run | steps/s | validation |ratio error| at wall-clock (steps) |
|---|---|---|
| (a) TQC, 2 gradient steps (UTD 1/16), 5 critics x 25 quantiles, ``ent_coef`` auto, 5k random steps | 62 | 63 % at 126 s (7.8k) |
| (b) SAC, as (a) | 508 | 67 % at 38 s (20k), 154 % at 124 s (63k) |
| (c) SAC, as (b) with ``ent_coef`` auto from 0.1 and 2k random steps | 370 | 46 / 27 / 24 / 17 % at 51 / 115 / 195 / 274 s (25k / 50k / 75k / 102k) |
| (d) PPO ``pure-md`` (``agents.config``), after (c) | 747 | 7.7 / 14 / 3.2 / 2.6 % at 93 / 157 / 216 / 279 s (53k / 106k / 160k / 209k) |
| (e) SAC, as (c) with 4 gradient steps (UTD 1/8), load 20-26 | 166 | 40 / 22 % at 143 / 245 s (25k / 41k) |
| (f) SAC, as (e) with 1k random steps | 232 | 1,294 / 162 / 83 % at 89 / 169 / 204 s (20k / 40k / 47k) |
| (g) SAC, this table: as (e) with 5k random steps | 290 | 70 / 37 / 120 % (median 30 %) at 94 / 151 / 186 s (20k / 40k / 54k) |

Each row is one seed (seed-to-seed spread not measured: (e) and (f) differ by their random
start alone). TQC's quantile loss (125 x 115 pairs per sample) made it 8x slower per step
than SAC, so the table is SAC's (TQC's entry keeps the shape for ``--algo tqc``). SAC learns
(411 % at the untrained start) but more slowly than PPO per step and per second, at about
half PPO's throughput (the update is the cost: 256x256 networks cost 0.24 s per gradient
step at batch 1024 here). The table's values lie in ``experiments.tune``'s SAC space (its
random-start choices are 1k, 5k, 10k, 20k), so a study starts from it. The budget, 100k
steps, is about the end of the measured curves, still falling there: cheap (at half PPO's
steps/s it costs what 200k PPO steps cost, a tenth of ``pure-md``'s 2M-step run) but not a
useful policy (PPO's ``pure-md`` levels off at about 0.04 % from 1.3M steps on), so the
comparison's SAC arm is opt-in (``python -m experiments.compare --extra-arms sac``).

SAC's entry has been tuned by the comparison's protocol since 2026-12-21 (``agents/tuned_hyperparams.json``,
docs/tuning/README.md, "SAC through the Motor Driver"): learning rate 1.2e-3 and 32 gradient steps
per vector step (UTD 1). At 100k steps it beat this table on the mean validation reward (-205
against -512, seeds 100-102) at 6.6x the training time. The table below is what it starts from.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "OFFPOLICY_MOTOR_DRIVER",
    "check_offpolicy_hyperparams",
    "update_to_data_ratio",
]

#: SAC through the Motor Driver: 32 native sub-envs, batches of 512, 4 gradient steps per vector
#: step of 32 transitions (UTD 1/8), 64x64 networks (256x256 cost 0.24 s per gradient step at
#: batch 1024 here, more than the simulation of 64 vehicles), a buffer of the whole budget.
_SAC_MD: dict[str, Any] = {
    "policy": "MlpPolicy",
    "n_envs": 32,
    "n_timesteps": 100_000,
    "normalize": {"norm_obs": True, "norm_reward": False, "clip_obs": 10.0},
    "learning_rate": 1e-3,
    "buffer_size": 100_000,
    "learning_starts": 5_000,
    "batch_size": 512,
    "gamma": 0.98,
    "tau": 0.02,
    "train_freq": 1,
    "gradient_steps": 4,
    "ent_coef": "auto_0.1",
    "policy_kwargs": {"net_arch": [64, 64]},
}
#: TQC: SAC's entry with 5 critics of 25 quantiles, 2 dropped per critic (sb3-contrib defaults).
_TQC_MD: dict[str, Any] = {
    **_SAC_MD,
    "top_quantiles_to_drop_per_net": 2,
    "policy_kwargs": {"net_arch": [64, 64], "n_critics": 5, "n_quantiles": 25},
}

#: ``OFFPOLICY_MOTOR_DRIVER[algo]``: the entry of the pure variant through the Motor Driver
#: (merged over the interface settings of PPO's entry by :func:`agents.algorithms.tables_like`).
OFFPOLICY_MOTOR_DRIVER: dict[str, dict[str, Any]] = {"sac": _SAC_MD, "tqc": _TQC_MD}


def update_to_data_ratio(hp: dict[str, Any]) -> float:
    """Gradient steps per collected transition of an off-policy entry (``train_freq`` in steps)."""
    freq = hp.get("train_freq", 1)
    steps = freq[0] if isinstance(freq, (list, tuple)) else freq
    return float(hp.get("gradient_steps", 1)) / (int(hp.get("n_envs", 1)) * int(steps))


def _positive_int(hp: dict[str, Any], key: str, minimum: int = 1) -> None:
    value = hp[key]
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{key} must be an integer >= {minimum}, got {value!r}")


def check_offpolicy_hyperparams(hp: dict[str, Any]) -> None:
    """Raise ``ValueError`` naming the key, its value and what is allowed, for an off-policy
    entry whose update schedule or buffer cannot work: ``gradient_steps``, ``batch_size``,
    ``n_envs`` and ``buffer_size`` integers >= 1, ``learning_starts`` >= 0, ``train_freq`` an
    integer >= 1 or ``[n, "step" | "episode"]``, ``tau`` in (0, 1], ``gamma`` in [0, 1), a buffer
    at least one batch large. (SB3's ``gradient_steps=-1``, "as many as collected", is refused:
    it ties the update-to-data ratio to the sub-env count, which is what these tables set.)
    """
    for key in ("gradient_steps", "batch_size", "n_envs", "buffer_size"):
        if key in hp:
            _positive_int(hp, key)
    if "learning_starts" in hp:
        _positive_int(hp, "learning_starts", minimum=0)
    freq = hp.get("train_freq", 1)
    if isinstance(freq, (list, tuple)):
        if len(freq) != 2 or freq[1] not in ("step", "episode"):
            raise ValueError(f'train_freq must be an integer or [n, "step" | "episode"], got {freq!r}')
        freq = freq[0]
    _positive_int({"train_freq": freq}, "train_freq")
    if "tau" in hp and not 0.0 < float(hp["tau"]) <= 1.0:
        raise ValueError(f"tau must lie in (0, 1], got {hp['tau']!r}")
    if "gamma" in hp and not 0.0 <= float(hp["gamma"]) < 1.0:
        raise ValueError(f"gamma must lie in [0, 1), got {hp['gamma']!r}")
    if "buffer_size" in hp and "batch_size" in hp and hp["buffer_size"] < hp["batch_size"]:
        raise ValueError(f"buffer_size must be >= batch_size ({hp['batch_size']}), got {hp['buffer_size']}")

"""Tests for controllers.policies: the SB3-style API, the force/position law, closed loops.

Closed-loop comparisons run on a HERMIES-III whose physical imperfections are made
explicit here (``MISALIGNED``: the right wheel's true steering angle is 0.02 rad
below its reading, the left's 0.02 rad above), so that the tests do not depend on
the calibration of the default preset, which is tuned elsewhere. Measured on it
(full-length report experiments, the plant at the time of writing), ratio error
in percent:

=======================  ===========  ======  ===========
case                     independent  force   force, int
=======================  ===========  ======  ===========
rotation +120 deg        -3.53        +0.004  -0.002
rotation -120 deg        -3.51        +0.004  -0.002
translation +10 ft       +5.78        -0.006  -0.006
translation -10 ft       +5.79        -0.006  -0.006
=======================  ===========  ======  ===========

(The default preset, calibrated to Table 3: -5.52 / -5.51 / +9.27 / +9.27 against
+0.006 / +0.006 / -0.010 / -0.010.) Four-wheel vehicle (45 deg about (0, 3) m,
steering offsets 0.02, -0.02, -0.015, 0.01 rad): largest pairwise ratio error
0.157 % (independent) against 0.003 % (force); largest pair-row residual 2.6 mm
against 0.04 mm. Largest int32 magnitude in the integer Motor Driver: 8.3e7
(force), 3.1e7 (independent), against 2.1e9.
"""

from __future__ import annotations

import functools
import math
from itertools import combinations

import gymnasium as gym
import numpy as np
import pytest

from controllers import ForceGains, ForcePositionController, IndependentWheelController, Signals
from controllers.constraints import constraint_matrix, decompose, pair_constraint_rows
from hermies_env import tasks
from hermies_env.env import HermiesEnv
from hermies_env.observation import ObservationLayout
from hermies_env.vehicle import FOUR_WHEEL, HERMIES_III, VehicleSpec

ROTATE = "hermies_env:HermiesRotate-v0"
TRANSLATE = "hermies_env:HermiesTranslate-v0"

#: HERMIES-III with explicit steering misalignment (true angle = reading + offset).
MISALIGNED = HERMIES_III.with_wheel(0, steering_offset=-0.02).with_wheel(1, steering_offset=0.02)

FOUR_OFFSETS = (0.02, -0.02, -0.015, 0.01)


def _four_wheel_misaligned() -> VehicleSpec:
    spec = FOUR_WHEEL
    for i, off in enumerate(FOUR_OFFSETS):
        spec = spec.with_wheel(i, steering_offset=off)
    return spec


def _episode(env, policy, record: bool = False):
    """Run one episode; return (final info, number of steps)."""
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        action, state = policy.predict(obs, deterministic=True)
        assert state is None
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if terminated or truncated:
            return info, steps


@functools.cache
def _report_case(env_id: str, direction: int, controller: str, integer: bool = False):
    """Full-length report experiment on MISALIGNED: (episode metrics, largest int magnitude)."""
    env = gym.make(env_id, vehicle=MISALIGNED, direction=direction)
    cls = ForcePositionController if controller == "force" else IndependentWheelController
    policy = cls.from_env(env, integer=integer)
    info, _ = _episode(env, policy)
    drivers = policy.motor_drivers
    assert len(drivers) == (1 if integer else 0)
    return info["episode_metrics"], (drivers[0].checker.max_magnitude if integer else 0)


def _obs(layout: ObservationLayout, **blocks) -> np.ndarray:
    """A flat observation from named blocks (the others zero)."""
    o = np.zeros(layout.size)
    for name, value in blocks.items():
        o[layout.slices[name]] = value
    return o


REPORT_CASES = [(ROTATE, +1), (ROTATE, -1), (TRANSLATE, +1), (TRANSLATE, -1)]


# ----------------------------------------------------------------------------
# the policy API
# ----------------------------------------------------------------------------


def test_predict_single_and_batch_shapes_and_range():
    env = gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30)
    obs, _ = env.reset(seed=0)
    for cls in (IndependentWheelController, ForcePositionController):
        policy = cls.from_env(env)
        assert policy.vehicle is env.unwrapped.base_vehicle
        assert policy.dt == env.unwrapped.dt
        assert policy.action_space == env.action_space
        action, state = policy.predict(obs)
        assert state is None
        assert action.shape == (2,) and action.dtype == np.float32
        batch = np.stack([obs, obs, obs])
        policy.reset()
        actions, state = policy.predict(batch, episode_start=np.ones(3, dtype=bool))
        assert state is None
        assert actions.shape == (3, 2) and actions.dtype == np.float32
        assert np.all(np.abs(actions) <= 1.0)
        assert isinstance(policy.signals, tuple) and len(policy.signals) == 3


def test_batch_keeps_per_env_state_and_episode_start_resets_one_env():
    envs = [gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30, direction=d) for d in (1, -1)]
    obs = np.stack([e.reset(seed=0)[0] for e in envs])
    batched = ForcePositionController.from_env(envs[0])
    singles = [ForcePositionController.from_env(e) for e in envs]
    for step in range(400):  # through the steering segment and into the motion
        acts, _ = batched.predict(obs, episode_start=np.array([step == 0, step == 0]))
        for k in range(len(envs)):
            a, _ = singles[k].predict(obs[k])
            np.testing.assert_array_equal(acts[k], a)
        obs = np.stack([e.step(acts[k])[0] for k, e in enumerate(envs)])
    assert np.any(np.abs(batched.signals[0].v_sp) > 0.1)  # moving, integrators loaded
    # episode_start resets env 0 only: env 0 acts like a fresh controller, env 1 carries on
    fresh = ForcePositionController.from_env(envs[0])
    acts, _ = batched.predict(obs, episode_start=[True, False])
    np.testing.assert_array_equal(acts[0], fresh.predict(obs[0])[0])
    np.testing.assert_array_equal(acts[1], singles[1].predict(obs[1])[0])


def test_observation_validation():
    env = gym.make(ROTATE, angle_deg=30)
    obs, _ = env.reset(seed=0)
    for cls in (IndependentWheelController, ForcePositionController):
        policy = cls.from_env(env)
        bad = obs.copy()
        bad[3] = np.nan
        with pytest.raises(ValueError, match="finite"):
            policy.predict(bad)
        with pytest.raises(ValueError, match="finite"):
            policy.predict(np.stack([obs, bad]))
        with pytest.raises(ValueError, match="values"):
            policy.predict(obs[:-1])
        with pytest.raises(ValueError, match="shape"):
            policy.predict(obs[None, None, :])
        with pytest.raises(ValueError, match="episode_start"):
            policy.predict(np.stack([obs, obs]), episode_start=[True])
    with pytest.raises(ValueError, match="dt"):
        ForcePositionController(HERMIES_III, dt=0.0)
    with pytest.raises(ValueError, match="steering"):
        ForcePositionController(HERMIES_III, dt=0.01, steering="guessed")
    with pytest.raises(ValueError, match="k2"):
        ForceGains(k2=-1.0)


def test_ground_truth_blocks_are_accepted_and_ignored():
    plain = gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30)
    truth = gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30, observe_ground_truth=True)
    p1, p2 = ForcePositionController.from_env(plain), ForcePositionController.from_env(truth)
    o1, _ = plain.reset(seed=0)
    o2, _ = truth.reset(seed=0)
    for _ in range(320):
        a1, _ = p1.predict(o1)
        a2, _ = p2.predict(o2)
        np.testing.assert_array_equal(a1, a2)
        o1 = plain.step(a1)[0]
        o2 = truth.step(a2)[0]


def test_signals_and_history():
    env = gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30)
    policy = ForcePositionController.from_env(env, record=True)
    info, steps = _episode(env, policy)
    assert len(policy.history) == steps
    sig = policy.history[-1]
    assert isinstance(sig, Signals)
    assert sig.t == pytest.approx((steps - 1) * env.unwrapped.dt)
    assert sig.u1.shape == sig.e.shape == (1,) and sig.u2.shape == sig.eps.shape == (1,)
    assert sig.tau.shape == sig.torque.shape == sig.v_sp.shape == (2,)
    assert sig.pairs == ((0, 1),)
    torques = np.array([s.torque for s in policy.history])
    assert np.all(np.abs(torques) <= np.array([w.torque_limit for w in MISALIGNED.wheels]))
    # Fig. 5 of the report: the wheels pull against each other during the motion
    moving = np.array([not s.stopping for s in policy.history])
    assert np.mean(torques[moving, 0] * torques[moving, 1] < 0) > 0.5
    policy.reset()
    assert policy.history == [] and policy.signals is None
    off = IndependentWheelController.from_env(env)
    off.predict(env.reset(seed=0)[0])
    assert off.history == [] and off.signals.u1.shape == (0,)


# ----------------------------------------------------------------------------
# the control law
# ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "env_id, kwargs", [(ROTATE, {"angle_deg": 30}), (TRANSLATE, {"distance": 1.0, "direction": -1})]
)
def test_zero_gains_reduce_to_independent_controller(env_id, kwargs):
    """With k1 = k2 = kv = keps = 0 the force controller is the independent one (consistent plan)."""
    env = gym.make(env_id, vehicle=MISALIGNED, **kwargs)
    independent = IndependentWheelController.from_env(env)
    zero = ForcePositionController.from_env(env, gains=ForceGains.zero(), record=True)
    obs, _ = env.reset(seed=0)
    worst = 0.0
    while True:  # the same observations to both
        a, _ = independent.predict(obs)
        b, _ = zero.predict(obs)
        worst = max(worst, float(np.abs(a - b).max()))
        np.testing.assert_allclose(
            zero.signals.v_sp, obs[env.unwrapped.layout.slices["plan_velocity"]], atol=1e-6
        )
        obs, _, terminated, _, _ = env.step(a)
        if terminated:
            break
    assert worst < 1e-5  # measured 1.8e-7: float32 rounding of the plan in the observation
    # and in closed loop on separate envs the episodes agree (an encoder click that flips on a
    # 1e-7 difference makes them drift apart slightly: measured up to 0.005 points of -3.5 %)
    m_ind = _episode(
        gym.make(env_id, vehicle=MISALIGNED, **kwargs), IndependentWheelController.from_env(env)
    )[0]
    m_zero = _episode(
        gym.make(env_id, vehicle=MISALIGNED, **kwargs),
        ForcePositionController.from_env(env, gains=ForceGains.zero()),
    )[0]
    assert m_zero["episode_metrics"]["ratio_error_pct"] == pytest.approx(
        m_ind["episode_metrics"]["ratio_error_pct"], abs=0.05
    )


def _kinematic_run(spec, steering, q_dot0, q_dot_goal, gains, dt, steps, stop_after=None):
    """Close the loop on the kinematic model q_ddot = tau (the Motor Driver bypassed)."""
    layout = ObservationLayout(spec.n_wheels)
    policy = ForcePositionController(spec, dt, gains=gains, anti_windup=False)
    q = np.zeros(spec.n_wheels)
    q_dot = np.array(q_dot0, dtype=float)
    goal = np.array(q_dot_goal, dtype=float)
    out = []
    for k in range(steps):
        if stop_after is not None and k == stop_after:
            goal[:] = 0.0
            q_dot[:] = 0.0
        o = _obs(
            layout, encoder_distance=q, encoder_velocity=q_dot, plan_velocity=goal,
            plan_distance=goal * (k + 1) * dt, plan_steering=steering, phase=0.0,
        )  # fmt: skip
        policy.predict(o)
        sig = policy.signals
        out.append(sig)
        q_dot = q_dot + sig.tau * dt
        q = q + q_dot * dt
    return out


def test_constraint_error_decays_analytically_two_wheels():
    """e_ddot = -k1 e_dot - k2 e: from e(0) = 0 and e_dot(0) = c, e(t) = c t exp(-w t) (critical)."""
    steering = np.array([-0.6985, -0.8905])  # the report's rotation about (2, 2)
    A = constraint_matrix(HERMIES_III.wheel_positions, steering).A
    F = decompose(A).F[:, 0]
    goal = 0.45 * F / F[0]
    c = 0.01  # m/s of constraint violation
    gains = ForceGains()  # k1 = 2 w, k2 = w^2, w = 20 rad/s
    w = math.sqrt(gains.k2)
    assert gains.k1 == pytest.approx(2 * w)
    dt = 1e-3
    sigs = _kinematic_run(HERMIES_III, steering, goal + c * A[0], goal, gains, dt, 1000)
    t = (np.arange(1000) + 1) * dt
    e = np.array([s.e[0] for s in sigs])
    analytic = c * t * np.exp(-w * t)
    peak = c / (w * math.e)
    assert np.abs(e - analytic).max() < 0.03 * peak  # forward-Euler error, w dt = 0.02
    assert abs(e[-1]) < 1e-3 * peak  # e(1 s) = c exp(-20): gone
    # the pseudovelocity is orthogonal to the violation: eps stays zero, v stays vG
    assert max(abs(s.eps[0]) for s in sigs) < 1e-12
    # sign: u1 opposes the error it sees
    assert sigs[0].u1[0] < 0


def test_constraint_errors_decay_four_wheels():
    """K' = 3: e_ddot + k1 G e_dot + k2 G e = 0 with G = A A^T SPD still decays."""
    pos = FOUR_WHEEL.wheel_positions
    icr = np.array([0.0, 3.0])
    rel = icr - pos
    steering = np.arctan2(-rel[:, 0], rel[:, 1])
    A = constraint_matrix(pos, steering).A
    assert A.shape == (3, 4)
    G = A @ A.T
    assert np.linalg.eigvalsh(G).min() > 0 and not np.allclose(G, np.eye(3))
    F = decompose(A).F[:, 0]
    goal = 0.3 * F / np.abs(F).max()
    kick = A.T @ np.array([0.01, -0.005, 0.008])
    sigs = _kinematic_run(FOUR_WHEEL, steering, goal + kick, goal, ForceGains(), 1e-3, 1500)
    geo = ForcePositionController(FOUR_WHEEL, 1e-3).geometry(steering, np.zeros(4))
    np.testing.assert_allclose(geo.rows[geo.selected], A, atol=1e-12)  # e_pairs[selected] is e of A
    e = np.array([s.e for s in sigs])
    peak = np.abs(e).max()
    assert peak > 1e-4
    assert np.abs(e[-1]).max() < 1e-4 * peak
    # all six pairs, selected or not, end consistent
    assert np.abs(sigs[-1].e_pairs).max() < 1e-3 * peak


def test_alpha_decay_after_stop_kinematic():
    """When vG = 0, e_dot = A q_dot - alpha e (Eq. 53): at rest e shrinks by (1 - alpha dt) per step."""
    steering = np.array([-0.6985, -0.8905])
    A = constraint_matrix(HERMIES_III.wheel_positions, steering).A
    F = decompose(A).F[:, 0]
    goal = 0.45 * F / F[0]
    dt = 0.01
    gains = ForceGains.zero()  # e integrates the violation untouched while moving
    sigs = _kinematic_run(HERMIES_III, steering, goal + 0.01 * A[0], goal, gains, dt, 150, stop_after=100)
    e = np.array([s.e[0] for s in sigs])
    assert not sigs[99].stopping and all(s.stopping for s in sigs[100:])
    assert e[99] == pytest.approx(0.01 * 100 * dt)
    np.testing.assert_allclose(e[100:] / e[99:-1], 1.0 - gains.alpha * dt, rtol=1e-12)
    assert e[-1] / e[99] == pytest.approx(0.9**50)  # about exp(-alpha * 0.5 s)


def test_alpha_decay_closed_loop_and_forces_vanish():
    env = gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30)
    policy = ForcePositionController.from_env(env, record=True)
    _episode(env, policy)
    h = policy.history
    moving = np.flatnonzero([not s.stopping for s in h])
    stop = moving[-1] + 1
    e = np.array([s.e[0] for s in h])
    mpc = MISALIGNED.wheels[0].metres_per_click
    assert np.abs(e[moving]).max() > 2 * mpc
    # 1 s after the stop the cumulative error is within one encoder click (exp(-10) of it is left)
    assert np.abs(e[stop + 100 :]).max() < mpc
    # and the steady torque that held the fight is gone (encoder-click jitter remains)
    final = np.array([s.torque for s in h[-100:]])
    cruise = np.array([s.torque for s in h[moving[len(moving) // 2] : moving[len(moving) // 2] + 100]])
    assert np.abs(final.mean(axis=0)).max() < 0.1 * np.abs(cruise.mean(axis=0)).max()


def test_anti_windup_keeps_integrators_bounded_with_tiny_torque_limit():
    weak = MISALIGNED.with_wheels(torque_limit=5.0)  # cannot even overcome rolling resistance
    results = {}
    for aw in (True, False):
        env = gym.make(ROTATE, vehicle=weak, angle_deg=30)
        policy = ForcePositionController.from_env(env, record=True, anti_windup=aw)
        _episode(env, policy)
        h = policy.history
        assert np.mean([s.saturated.any() for s in h]) > 0.5
        results[aw] = (
            max(np.abs(s.v_sp).max() for s in h),
            max(np.abs(s.eps).max() for s in h),
            max(np.abs(s.e).max() for s in h),
        )
        assert all(np.all(np.isfinite(s.tau)) for s in h)
    v_sp, eps, e = results[True]
    assert v_sp < 0.45 and eps < 0.05 and e < 0.05  # bounded by the plan, not by the run length
    assert results[False][0] > 10.0  # without it the setpoint runs away (measured 45 m/s)
    # the integer driver holds its integrators the same way
    env = gym.make(ROTATE, vehicle=weak, angle_deg=30)
    policy = ForcePositionController.from_env(env, record=True, integer=True)
    _episode(env, policy)
    assert max(np.abs(s.v_sp).max() for s in policy.history) < 0.45


def test_fdot_term_makes_feedforward_exact_on_moving_icr_plan():
    """On the plan itself (q_dot = q_dot_G), zero-gain tau equals the planned acceleration;
    the F_dot v term that makes it so is clearly nonzero."""
    for spec in (HERMIES_III, FOUR_WHEEL):
        plan = tasks.moving_icr_path(spec, dt=0.01)
        layout = ObservationLayout(spec.n_wheels)
        policy = ForcePositionController(spec, 0.01, gains=ForceGains.zero(), anti_windup=False)
        err, fdot = 0.0, 0.0
        for k in range(0, plan.n_steps, 4):  # with zero gains tau depends on this step's observation only
            o = _obs(
                layout, encoder_distance=plan.distance[k], encoder_velocity=plan.velocity[k + 1],
                plan_velocity=plan.velocity[k + 1], plan_distance=plan.distance[k + 1],
                plan_steering=plan.steering[k + 1], plan_acceleration=plan.acceleration[k],
                plan_steering_rate=plan.steering_rate[k],
            )  # fmt: skip
            policy.predict(o)
            err = max(err, float(np.abs(policy.signals.tau - plan.acceleration[k]).max()))
            fdot = max(fdot, float(np.abs(policy.signals.tau_fdot).max()))
        assert fdot > 5e-3  # measured 7.7e-3 (two wheels), 1.7e-2 (four) m/s^2
        assert err < 0.01 * fdot  # measured 7.8e-6, 1.7e-5 m/s^2


def test_moving_icr_closed_loop_stays_finite_and_consistent():
    plan = tasks.moving_icr_path(MISALIGNED, length=2.5, dt=0.01)
    metrics = {}
    for cls in (IndependentWheelController, ForcePositionController):
        env = HermiesEnv(vehicle=MISALIGNED, task=plan)
        policy = cls.from_env(env, record=True)
        info, _ = _episode(env, policy)
        metrics[cls] = info["episode_metrics"]["ratio_error_pct"]
        for s in policy.history:
            assert all(np.all(np.isfinite(x)) for x in (s.tau, s.torque, s.e, s.eps, s.u1, s.u2))
        if cls is ForcePositionController:
            assert max(np.abs(s.tau_fdot).max() for s in policy.history) > 1e-3
    assert abs(metrics[ForcePositionController]) < 0.1 * abs(metrics[IndependentWheelController])


def test_rank_changes_mid_episode():
    """Both wheels forward (K' = 0, M = 2: a differential drive) while moving, then steered to
    30 deg (K' = 1, M = 1) and back: no exception, no NaN, the constraint holds afterwards."""
    spec = MISALIGNED
    segs = (
        tasks.Segment(1.0, (0.0, 0.0), (0.0, 0.0)),
        tasks.Segment(2.0, (0.3, 0.3), (0.0, 0.0)),
        tasks.Segment(2.0, (0.3, 0.3), (0.5236, 0.5236)),
        tasks.Segment(1.5, (0.3, 0.3), (0.0, 0.0)),
        tasks.Segment(2.5, (0.0, 0.0), (0.0, 0.0)),
    )
    plan = tasks.from_segments(spec, segs, dt=0.01, kind="translation")
    for integer in (False, True):
        env = HermiesEnv(vehicle=spec, task=plan)
        policy = ForcePositionController.from_env(env, record=True, integer=integer)
        _episode(env, policy)
        ranks = [len(s.e) for s in policy.history]
        assert set(ranks) == {0, 1}
        changes = np.flatnonzero(np.diff(ranks))
        assert len(changes) >= 2
        for s in policy.history:
            assert len(s.e) + len(s.eps) == 2 and len(s.u1) + len(s.u2) == 2
            assert all(np.all(np.isfinite(x)) for x in (s.tau, s.torque, s.e, s.eps, s.e_pairs))
        steered = [s for s in policy.history if len(s.e) == 1 and not s.stopping]
        assert max(abs(s.e[0]) for s in steered[len(steered) // 2 :]) < 1e-3


def test_measured_steering_option():
    env = gym.make(TRANSLATE, vehicle=MISALIGNED)
    policy = ForcePositionController.from_env(env, steering="measured")
    info, _ = _episode(env, policy)
    independent = _report_case(TRANSLATE, 1, "independent")[0]["ratio_error_pct"]
    assert abs(info["episode_metrics"]["ratio_error_pct"]) < 0.1 * abs(independent)


# ----------------------------------------------------------------------------
# the report's experiments (Table 3) and a four-wheel vehicle
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("env_id, direction", REPORT_CASES)
def test_force_control_cuts_ratio_error_tenfold(env_id, direction):
    independent, _ = _report_case(env_id, direction, "independent")
    force, _ = _report_case(env_id, direction, "force")
    # the misalignment makes independent wheels fight (measured -3.6 % / +5.9 %)
    assert abs(independent["ratio_error_pct"]) > 2.0
    assert abs(force["ratio_error_pct"]) < 0.1 * abs(independent["ratio_error_pct"])
    assert abs(force["ratio_error_pct"]) < 0.2  # the report's "under 0.2 %"


@pytest.mark.parametrize("env_id, direction", REPORT_CASES)
def test_integer_motor_driver_matches_float(env_id, direction):
    """No int32 overflow over the report's full experiments; ratio error within 0.05 points
    of the float controller's (measured: at most 0.006 points)."""
    force, _ = _report_case(env_id, direction, "force")
    integer, max_int = _report_case(env_id, direction, "force", integer=True)
    assert 1e6 < max_int < 2**31 - 1  # measured 0.9e8-1.2e8: 16 x 16-bit products
    assert integer["ratio_error_pct"] == pytest.approx(force["ratio_error_pct"], abs=0.05)


def test_integer_independent_controller_matches_float():
    ind_int, ind_max = _report_case(ROTATE, 1, "independent", integer=True)
    ind_float, _ = _report_case(ROTATE, 1, "independent")
    assert 1e6 < ind_max < 2**31 - 1  # measured 2.8e7
    assert ind_int["ratio_error_pct"] == pytest.approx(ind_float["ratio_error_pct"], abs=0.05)  # 0.0002


def test_four_wheel_force_control_keeps_every_pair_consistent():
    spec = _four_wheel_misaligned()
    worst = {}
    for cls in (IndependentWheelController, ForcePositionController):
        env = gym.make(ROTATE, vehicle=spec, center=(0.0, 3.0), angle_deg=45)
        policy = cls.from_env(env)
        info, _ = _episode(env, policy)
        q = info["wheel_distance"]
        p = env.unwrapped.plan.distance[-1]
        pair_err = [100.0 * ((q[i] / q[j]) / (p[i] / p[j]) - 1.0) for i, j in combinations(range(4), 2)]
        # the constraint residual of each pair's row on the final distances (constant steering)
        raw, _ = pair_constraint_rows(spec.wheel_positions, env.unwrapped.plan.steering[-1])
        resid = (raw / np.linalg.norm(raw, axis=1, keepdims=True)) @ q
        worst[cls] = (max(abs(x) for x in pair_err), float(np.abs(resid).max()))
    ind, force = worst[IndependentWheelController], worst[ForcePositionController]
    assert ind[0] > 0.05  # measured 0.157 %
    assert force[0] < 0.1 * ind[0]  # measured 0.003 %
    assert force[1] < 0.1 * ind[1]  # measured 0.04 mm vs 2.6 mm


def test_vector_env_batch_with_episode_start():
    """Driven like SB3 drives a VecEnv: one batched predict per step, episode_start on resets."""
    venv = gym.make_vec(ROTATE, num_envs=2, vectorization_mode="sync", vehicle=MISALIGNED, angle_deg=30)
    policy = ForcePositionController.from_env(venv)
    obs, _ = venv.reset(seed=0)
    start = np.ones(2, dtype=bool)
    while True:
        actions, _ = policy.predict(obs, episode_start=start)
        obs, _, terminated, truncated, info = venv.step(actions)
        start = terminated | truncated
        if start.all():
            break
    single = _episode(
        gym.make(ROTATE, vehicle=MISALIGNED, angle_deg=30), ForcePositionController.from_env(venv)
    )[0]
    np.testing.assert_allclose(
        info["episode_metrics"]["ratio_error_pct"], single["episode_metrics"]["ratio_error_pct"]
    )


# ----------------------------------------------------------------------------
# the int32 Motor Driver path against recorded numbers
# ----------------------------------------------------------------------------

_RANK_CHANGE_SEGMENTS = (
    tasks.Segment(1.0, (0.0, 0.0), (0.0, 0.0)),
    tasks.Segment(2.0, (0.3, 0.3), (0.0, 0.0)),
    tasks.Segment(2.0, (0.3, 0.3), (0.5236, 0.5236)),
    tasks.Segment(1.5, (0.3, 0.3), (0.0, 0.0)),
    tasks.Segment(2.5, (0.0, 0.0), (0.0, 0.0)),
)

#: ``integer=True``, seed 0, recorded with the per-env law the integer path ran before it became
#: a batch of one of the batched law: steps, the sum of |torque counts| over the episode, the
#: ratio error (%), the largest int32 magnitude, the sum of |e| over the Signals and the number of
#: saturated wheel-steps. The counts and the int32 magnitude are integers: they must match exactly.
INTEGER_REFERENCE = {
    "independent rotate 30": ("independent", 1127, 2866560, -3.6641311137816253, 23177765, 0.0, 0),
    "force rotate 30": ("force", 1127, 16473571, 0.020211250907579748, 98500740, 0.08594626674875765, 0),
    "force four-wheel 45": ("force", 1376, 5930449, 0.009171186585955858, 15811800, 0.040616927379330404, 0),
    "force rank changes": ("force", 900, 8276483, -0.06848533272457713, 76427585, 0.04789743029575396, 0),
    "force saturating": ("force", 1127, 49459194, -4.672742023255941, 20652052, 0.12989961001164355, 1269),
}


def _integer_case_env(case: str):
    if case.startswith("force four-wheel"):
        return gym.make(ROTATE, vehicle=_four_wheel_misaligned(), center=(0.0, 3.0), angle_deg=45)
    if case == "force rank changes":
        plan = tasks.from_segments(MISALIGNED, _RANK_CHANGE_SEGMENTS, dt=0.01, kind="translation")
        return HermiesEnv(vehicle=MISALIGNED, task=plan)
    weak = MISALIGNED.with_wheels(torque_limit=5.0)
    return gym.make(ROTATE, vehicle=weak if case == "force saturating" else MISALIGNED, angle_deg=30)


@pytest.mark.parametrize("case", list(INTEGER_REFERENCE))
def test_integer_motor_driver_matches_recorded_numbers(case):
    name, steps, counts, ratio, max_int, e_sum, saturated = INTEGER_REFERENCE[case]
    env = _integer_case_env(case)
    cls = ForcePositionController if name == "force" else IndependentWheelController
    policy = cls.from_env(env, integer=True, record=True)
    obs, _ = env.reset(seed=0)
    actions = []
    while True:
        action, _ = policy.predict(obs)
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    h = policy.history
    assert len(actions) == steps
    assert int(np.rint(np.abs(np.array(actions, dtype=np.float64)) * 32767).sum()) == counts
    assert info["episode_metrics"]["ratio_error_pct"] == pytest.approx(ratio, rel=1e-12, abs=1e-15)
    assert policy.motor_drivers[0].checker.max_magnitude == max_int
    assert float(sum(np.abs(s.e).sum() for s in h)) == pytest.approx(e_sum, rel=1e-9, abs=1e-15)
    assert int(sum(np.abs(s.saturated).sum() for s in h)) == saturated
    assert all(np.isnan(s.d_sp).all() for s in h)  # the distance error lives in the driver

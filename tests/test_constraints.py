"""Tests for controllers.constraints: pair rows, row selection, decomposition."""

from __future__ import annotations

import os
from itertools import combinations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from controllers.constraints import (
    DEFAULT_TOL,
    REPORT_PAIRS_4,
    ConstraintSet,
    Decomposition,
    _cofactors,
    constraint_matrix,
    decompose,
    decomposition_rate,
    pair_constraint_rows,
    two_wheel_decompositions,
)

HERMIES = np.array([[0.0, -0.3816], [0.0, 0.3816]])  # wheel 1 right, wheel 2 left
C, D = 0.6, 0.4  # half wheelbase, half track of the four-wheel layout (Fig. 1)
FOUR = np.array([[C, -D], [C, D], [-C, -D], [-C, D]])  # 1 FR, 2 FL, 3 RR, 4 RL

FAST = settings(
    max_examples=int(os.environ.get("HERMIES_HYPOTHESIS_EXAMPLES", "120")),
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)
special_angles = st.sampled_from([0.0, np.pi / 2, -np.pi / 2, np.pi, -np.pi, 1e-12, 1e-7, 0.3, -1.2])


@st.composite
def layouts(draw: st.DrawFn, n: int | None = None) -> np.ndarray:
    """N wheels in a 3 m x 3 m square, at least 5 cm apart."""
    n = draw(st.sampled_from([2, 3, 4, 6])) if n is None else n
    xy = draw(st.lists(st.floats(-1.5, 1.5), min_size=2 * n, max_size=2 * n))
    pos = np.array(xy).reshape(n, 2)
    gaps = [np.linalg.norm(pos[i] - pos[j]) for i, j in combinations(range(n), 2)]
    assume(min(gaps) > 0.05)
    return pos


@st.composite
def icr_configs(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Layout, steering consistent with one ICR P, and the signed radii."""
    pos = draw(layouts())
    p = np.array(draw(st.lists(st.floats(-5, 5), min_size=2, max_size=2)))
    x = p[0] - pos[:, 0]  # x_i = Px - px_i
    y = p[1] - pos[:, 1]
    r = np.hypot(x, y)
    assume(r.min() > 0.05)
    theta = np.arctan2(-x, y)  # x_i = -r sin th, y_i = r cos th (Eq. 1 setup)
    flips = np.array(draw(st.lists(st.booleans(), min_size=len(r), max_size=len(r))))
    theta = np.where(flips, theta + np.pi, theta)  # a wheel may roll backwards
    return pos, theta, np.where(flips, -r, r)


def _cond_tol(s_mat: np.ndarray) -> float:
    return 1e-13 * max(1.0, float(np.linalg.cond(s_mat))) * s_mat.shape[0]


def _check_identities(dec: Decomposition, a: np.ndarray) -> None:
    n = a.shape[1]
    k = a.shape[0]
    m = n - k
    tol = _cond_tol(dec.S)
    for arr in (dec.B, dec.F, dec.E, dec.S):
        assert np.all(np.isfinite(arr))
    assert dec.B.shape == (m, n) and dec.F.shape == (n, m)
    assert dec.E.shape == (n, k) and dec.S.shape == (n, n)
    np.testing.assert_allclose(dec.S, np.vstack((a, dec.B)), atol=0)
    np.testing.assert_allclose(a @ dec.E, np.eye(k), atol=tol)
    np.testing.assert_allclose(a @ dec.F, np.zeros((k, m)), atol=tol)
    np.testing.assert_allclose(dec.B @ dec.E, np.zeros((m, k)), atol=tol)
    np.testing.assert_allclose(dec.B @ dec.F, np.eye(m), atol=tol)
    np.testing.assert_allclose(dec.E @ a + dec.F @ dec.B, np.eye(n), atol=tol)
    np.testing.assert_allclose(dec.S @ np.hstack((dec.E, dec.F)), np.eye(n), atol=tol)


def _row_projector(a: np.ndarray) -> np.ndarray:
    """Orthogonal projector onto the row space of a."""
    if a.shape[0] == 0:
        return np.zeros((a.shape[1], a.shape[1]))
    return a.T @ np.linalg.solve(a @ a.T, a)


# ----------------------------------------------------------------------------
# pair rows (Section 2)
# ----------------------------------------------------------------------------


@given(th1=angles, th2=angles)
@FAST
def test_two_wheel_row_is_eq15(th1: float, th2: float) -> None:
    rows, pairs = pair_constraint_rows(HERMIES, [th1, th2])
    assert pairs == [(0, 1)]
    np.testing.assert_allclose(rows, [[np.sin(th1), -np.sin(th2)]], atol=1e-15)


@given(th=st.lists(angles, min_size=4, max_size=4))
@FAST
def test_four_wheel_rows_are_eqs_15_to_18(th: list[float]) -> None:
    s, c = np.sin(th), np.cos(th)
    rows, pairs = pair_constraint_rows(FOUR, th, pairs=REPORT_PAIRS_4)
    assert pairs == list(REPORT_PAIRS_4)
    expected = [
        [s[0], -s[1], 0, 0],  # Eq. 15, v1 s1 = v2 s2
        [-c[0], 0, c[2], 0],  # Eq. 16, v1 c1 = v3 c3 (u points backwards)
        [0, 0, s[2], -s[3]],  # Eq. 17, v3 s3 = v4 s4
        [0, -c[1], 0, c[3]],  # Eq. 18, v2 c2 = v4 c4 (u points backwards)
    ]
    np.testing.assert_allclose(rows, expected, atol=1e-15)


def test_default_pairs_are_all_pairs_in_order() -> None:
    rows, pairs = pair_constraint_rows(np.arange(12.0).reshape(6, 2), np.zeros(6))
    assert pairs == list(combinations(range(6), 2))
    assert rows.shape == (15, 6)


@given(pos=layouts(), twist=st.lists(st.floats(-2, 2), min_size=3, max_size=3))
@FAST
def test_rigid_body_wheel_velocities_satisfy_every_pair_row(pos: np.ndarray, twist: list[float]) -> None:
    vx, vy, omega = twist
    vel = np.column_stack((vx - omega * pos[:, 1], vy + omega * pos[:, 0]))
    speed = np.hypot(vel[:, 0], vel[:, 1])
    assume(speed.min() > 1e-3)
    theta = np.arctan2(vel[:, 1], vel[:, 0])
    rows, _ = pair_constraint_rows(pos, theta)
    np.testing.assert_allclose(rows @ speed, 0.0, atol=1e-12)


# ----------------------------------------------------------------------------
# constraint_matrix: normalisation, selection, ranks
# ----------------------------------------------------------------------------


@given(th1=angles, th2=angles)
@FAST
def test_two_wheel_a_is_beta1_minus_beta2(th1: float, th2: float) -> None:
    s1, s2 = np.sin(th1), np.sin(th2)
    norm = np.hypot(s1, s2)
    assume(norm > 1e-6)
    cs = constraint_matrix(HERMIES, [th1, th2])
    beta = np.array([s1, s2]) / norm  # Eq. 31
    np.testing.assert_allclose(cs.A, [[beta[0], -beta[1]]], atol=1e-14)
    assert cs.rank == 1 and cs.pairs == ((0, 1),) and not cs.degenerate


@given(pos=layouts(), data=st.data())
@FAST
def test_selected_rows_are_unit_full_rank_and_in_pair_order(pos: np.ndarray, data: st.DataObject) -> None:
    n = len(pos)
    theta = np.array(data.draw(st.lists(angles, min_size=n, max_size=n)))
    cs = constraint_matrix(pos, theta)
    assert isinstance(cs, ConstraintSet)
    assert cs.A.shape == (cs.rank, n) and len(cs.pairs) == cs.rank
    assert 0 <= cs.rank <= n - 1 and cs.degenerate == (cs.rank < n - 1)
    np.testing.assert_allclose(np.linalg.norm(cs.A, axis=1), 1.0, rtol=1e-14)
    all_pairs = list(combinations(range(n), 2))
    order = [all_pairs.index(p) for p in cs.pairs]
    assert order == sorted(order)
    raw, _ = pair_constraint_rows(pos, theta, pairs=cs.pairs)
    np.testing.assert_allclose(cs.A, raw / np.linalg.norm(raw, axis=1, keepdims=True), atol=0)
    if cs.rank:
        assert np.linalg.matrix_rank(cs.A) == cs.rank


def test_selection_is_deterministic_and_breaks_ties_in_pair_order() -> None:
    first = constraint_matrix(FOUR, np.zeros(4))
    for _ in range(3):
        again = constraint_matrix(FOUR.copy(), np.zeros(4))
        assert again.pairs == first.pairs
        np.testing.assert_array_equal(again.A, first.A)
    # all rows have unit norm: the earliest non-empty pairs win the ties
    assert first.pairs == ((0, 2), (0, 3), (1, 3))


def test_outputs_are_read_only() -> None:
    cs = constraint_matrix(HERMIES, [0.2, 0.3])
    dec = decompose(cs.A)
    for arr in (cs.A, dec.B, dec.F, dec.E, dec.S):
        with pytest.raises(ValueError):
            arr[0, 0] = 1.0


def test_hermies_experiment_1() -> None:
    """Rotation about P = (2, 2): v1/v2 = sin th2 / sin th1 = r1/r2 = 1.2088."""
    th_exact = np.arctan2(-2.0, 2.0 + np.array([0.3816, -0.3816]))
    np.testing.assert_allclose(th_exact, [-0.6985, -0.8905], atol=5e-5)
    for th, digits in ((th_exact, 4), (np.array([-0.6985, -0.8905]), 3)):
        cs = constraint_matrix(HERMIES, th)
        s1, s2 = np.sin(th)
        beta = np.array([s1, s2]) / np.hypot(s1, s2)
        np.testing.assert_allclose(cs.A, [[beta[0], -beta[1]]], atol=1e-15)
        ratio = s2 / s1
        # the rounded angles give 1.20887; the exact ones 1.20880 (digest: 1.2088)
        assert round(ratio, digits) == round(1.2088, digits)
        q_dot = np.array([0.45, 0.45 / ratio])  # right 0.45 m/s, left 0.3723 m/s
        np.testing.assert_allclose(cs.A @ q_dot, 0.0, atol=1e-15)
        dec = decompose(cs.A)
        np.testing.assert_allclose(dec.F[0, 0] / dec.F[1, 0], ratio, rtol=1e-13)
        v = dec.B @ q_dot  # pseudovelocity, Eq. 20
        np.testing.assert_allclose(dec.F @ v, q_dot, atol=1e-15)  # Eq. 39
    assert round(0.45 / (np.sin(th_exact[1]) / np.sin(th_exact[0])), 4) == 0.3723


# ----------------------------------------------------------------------------
# decompose (Section 3)
# ----------------------------------------------------------------------------


@given(pos=layouts(), data=st.data())
@FAST
def test_decomposition_identities_random_steering(pos: np.ndarray, data: st.DataObject) -> None:
    n = len(pos)
    theta = np.array(data.draw(st.lists(angles, min_size=n, max_size=n)))
    cs = constraint_matrix(pos, theta)
    dec = decompose(cs.A)
    _check_identities(dec, np.asarray(cs.A))
    if not cs.degenerate:
        np.testing.assert_allclose(np.linalg.det(dec.S), 1.0, rtol=_cond_tol(dec.S))


@given(pos=layouts(), data=st.data())
@FAST
def test_decomposition_never_fails_at_special_angles(pos: np.ndarray, data: st.DataObject) -> None:
    n = len(pos)
    theta = np.array(data.draw(st.lists(special_angles, min_size=n, max_size=n)))
    cs = constraint_matrix(pos, theta)
    assert np.all(np.isfinite(cs.A)) and np.isfinite(cs.inconsistency)
    _check_identities(decompose(cs.A), np.asarray(cs.A))
    rate = decomposition_rate(pos, theta, np.linspace(-1.0, 1.0, n))
    for arr in (rate.F_dot, rate.B_dot, rate.E_dot):
        assert np.all(np.isfinite(arr))


@given(pos=layouts(), data=st.data())
@FAST
def test_b_spans_the_svd_null_space(pos: np.ndarray, data: st.DataObject) -> None:
    n = len(pos)
    theta = np.array(data.draw(st.lists(angles, min_size=n, max_size=n)))
    cs = constraint_matrix(pos, theta)
    dec = decompose(cs.A)
    k = cs.rank
    if k:
        _, _, vt = np.linalg.svd(cs.A)
        null = vt[k:]
    else:
        null = np.eye(n)
    tol = _cond_tol(dec.S)
    if k == n - 1:
        b_unit = dec.B[0] / np.linalg.norm(dec.B[0])
        assert abs(abs(b_unit @ null[0]) - 1.0) < tol
    else:
        np.testing.assert_allclose(dec.B.T @ dec.B, null.T @ null, atol=tol)
        np.testing.assert_allclose(dec.B @ dec.B.T, np.eye(n - k), atol=tol)


@given(cfg=icr_configs())
@FAST
def test_icr_steering_free_direction_is_the_rigid_rotation(
    cfg: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    pos, theta, radii = cfg
    cs = constraint_matrix(pos, theta)
    dec = decompose(cs.A)
    all_rows, _ = pair_constraint_rows(pos, theta)
    scale = np.linalg.norm(all_rows, axis=1, keepdims=True)
    nonempty = scale[:, 0] >= DEFAULT_TOL
    # a row of raw norm r has a direction good to ~1e-16 / r (round-off)
    noise = 1e-16 / scale[nonempty].min() if nonempty.any() else 0.0
    tol = _cond_tol(dec.S) * (1.0 + 1e3 * noise / 1e-13)
    assert cs.inconsistency < 1e-8
    # every pair, dropped or kept, annihilates the free directions
    unit = all_rows[nonempty] / scale[nonempty]
    np.testing.assert_allclose(unit @ dec.F, 0.0, atol=tol)
    if not cs.degenerate:  # v_i = Omega r_i (Eq. 1): F is parallel to the radii
        f = dec.F[:, 0] / np.linalg.norm(dec.F[:, 0])
        w = radii / np.linalg.norm(radii)
        assert abs(abs(f @ w) - 1.0) < tol


def test_inconsistent_steering_is_measured() -> None:
    tri = np.array([[0.5, 0.0], [-0.5, -0.4], [-0.5, 0.4]])
    steering = [0.3, 0.1, 0.0]  # the three wheel normals miss a common ICR
    cs = constraint_matrix(tri, steering)
    assert cs.rank == 2 and not cs.degenerate and cs.inconsistency > 1e-2
    dec = decompose(cs.A)
    all_rows, _ = pair_constraint_rows(tri, steering)
    assert np.max(np.abs(all_rows @ dec.F)) > 1e-2  # a dropped row is violated


@given(th1=angles, th2=angles)
@FAST
def test_two_wheel_s_is_orthogonal(th1: float, th2: float) -> None:
    s1, s2 = np.sin(th1), np.sin(th2)
    assume(np.hypot(s1, s2) > 1e-6)
    dec = decompose(constraint_matrix(HERMIES, [th1, th2]).A)
    beta = np.array([s1, s2]) / np.hypot(s1, s2)
    np.testing.assert_allclose(dec.B, [[beta[1], beta[0]]], atol=1e-14)  # rho = 1
    np.testing.assert_allclose(dec.F, [[beta[1]], [beta[0]]], atol=1e-14)
    np.testing.assert_allclose(dec.S, [[beta[0], -beta[1]], [beta[1], beta[0]]])
    np.testing.assert_allclose(dec.S @ dec.S.T, np.eye(2), atol=1e-14)  # Eq. 34


@given(th=st.lists(angles, min_size=4, max_size=4))
@FAST
def test_report_cofactor_example(th: list[float]) -> None:
    s, c = np.sin(th), np.cos(th)
    a = np.array(
        [[s[0], -s[1], 0, 0], [c[0], 0, -c[2], 0], [0, c[1], 0, -c[3]]]
    )  # Eqs. 15, 16, 18 as written in the report
    d = _cofactors(a)
    np.testing.assert_allclose(d[3], s[0] * c[1] * c[2], atol=1e-14)  # D_4
    # the cofactors are the generalised cross product: orthogonal to A's rows
    np.testing.assert_allclose(a @ d, 0.0, atol=1e-14)
    rho = d @ d
    assume(rho > 1e-6 and np.linalg.matrix_rank(a) == 3)
    dec = decompose(a)
    np.testing.assert_allclose(dec.F[:, 0], d, atol=1e-14)
    np.testing.assert_allclose(dec.B[0], d / rho, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(dec.S), 1.0, rtol=_cond_tol(dec.S))


def test_cofactor_sign_convention_two_wheels() -> None:
    d = _cofactors(np.array([[0.6, -0.8]]))
    np.testing.assert_allclose(d, [0.8, 0.6])  # D_1 = beta2, D_2 = beta1


# ----------------------------------------------------------------------------
# degenerate configurations and the report's four-wheel choices
# ----------------------------------------------------------------------------


@pytest.mark.parametrize("theta", [[0.0, 0.0], [np.pi, 0.0], [1e-12, -1e-12]])
def test_two_wheels_forward_are_unconstrained(theta: list[float]) -> None:
    cs = constraint_matrix(HERMIES, theta)
    assert cs.rank == 0 and cs.degenerate and cs.pairs == ()
    assert cs.A.shape == (0, 2)
    dec = decompose(cs.A)
    np.testing.assert_array_equal(dec.B, np.eye(2))  # each wheel its own DOF
    np.testing.assert_array_equal(dec.F, np.eye(2))
    assert dec.E.shape == (2, 0)
    _check_identities(dec, np.asarray(cs.A))


@pytest.mark.parametrize(
    ("theta", "report_pairs"),
    [(0.0, ((0, 2), (1, 3))), (np.pi / 2, ((0, 1), (2, 3)))],
)
def test_four_wheels_all_parallel(theta: float, report_pairs: tuple) -> None:
    steering = np.full(4, theta)
    # all pairs: the diagonals make the rectangle rigid -> 1 DOF, equal speeds
    cs = constraint_matrix(FOUR, steering)
    assert cs.rank == 3 and not cs.degenerate
    dec = decompose(cs.A)
    _check_identities(dec, np.asarray(cs.A))
    np.testing.assert_allclose(np.abs(dec.F[:, 0]) / np.abs(dec.F).max(), 1.0)
    # the report's Eqs. 15-18 only: two pairs, one constraint each -> 2 DOF
    rep = constraint_matrix(FOUR, steering, pairs=REPORT_PAIRS_4)
    assert rep.rank == 2 and rep.degenerate and rep.pairs == report_pairs
    dec = decompose(rep.A)
    _check_identities(dec, np.asarray(rep.A))
    groups = np.zeros((2, 4))
    for row, (i, j) in enumerate(report_pairs):
        groups[row, [i, j]] = 1.0 / np.sqrt(2.0)  # pairs of wheels at equal speed
    np.testing.assert_allclose(dec.B, groups, atol=1e-15)


def _icr_steering(pos: np.ndarray, p: tuple[float, float]) -> np.ndarray:
    return np.arctan2(-(p[0] - pos[:, 0]), p[1] - pos[:, 1])


@pytest.mark.parametrize(
    ("icr", "report_pairs", "hand_rows"),
    [
        ((-C, 2.5), ((0, 1), (0, 2), (1, 3)), (0, 1, 3)),  # front steer: drop 17
        ((C, -2.5), ((0, 2), (2, 3), (1, 3)), (1, 2, 3)),  # rear steer: drop 15
        ((1.3, 2.1), ((0, 1), (0, 2), (2, 3)), (0, 1, 3)),  # general: any three
        ((1.3, 2.1), ((0, 1), (0, 2), (2, 3)), (1, 2, 3)),
    ],
)
def test_general_rule_spans_the_report_choice(
    icr: tuple[float, float], report_pairs: tuple, hand_rows: tuple
) -> None:
    th = _icr_steering(FOUR, icr)
    s, c = np.sin(th), np.cos(th)
    eqs = np.array(  # Eqs. 15-18 by hand, the report's signs
        [[s[0], -s[1], 0, 0], [c[0], 0, -c[2], 0], [0, 0, s[2], -s[3]], [0, c[1], 0, -c[3]]]
    )
    hand = eqs[list(hand_rows)]
    assert np.linalg.matrix_rank(hand) == 3
    rep = constraint_matrix(FOUR, th, pairs=REPORT_PAIRS_4)
    assert rep.pairs == report_pairs and rep.rank == 3
    gen = constraint_matrix(FOUR, th)
    assert gen.rank == 3 and not gen.degenerate
    for cs in (rep, gen):
        np.testing.assert_allclose(_row_projector(np.asarray(cs.A)), _row_projector(hand), atol=1e-12)
        dec = decompose(cs.A)
        _check_identities(dec, np.asarray(cs.A))
        np.testing.assert_allclose(np.linalg.det(dec.S), 1.0, rtol=1e-12)
        np.testing.assert_allclose(hand @ dec.F, 0.0, atol=1e-12)


def test_front_steer_rear_forward_drops_eq17() -> None:
    th = _icr_steering(FOUR, (-C, 2.5))
    np.testing.assert_allclose(th[2:], 0.0, atol=1e-15)  # rear wheels forward
    rows, _ = pair_constraint_rows(FOUR, th, pairs=REPORT_PAIRS_4)
    assert np.linalg.norm(rows[2]) < 1e-15  # Eq. 17 is empty


def test_collinear_wheels_degenerate_fallback() -> None:
    axle = np.array([[0.0, -0.5], [0.0, 0.1], [0.0, 0.5]])
    cs = constraint_matrix(axle, np.zeros(3))  # all perpendicular to the axle
    assert cs.rank == 0 and cs.degenerate
    dec = decompose(cs.A)
    np.testing.assert_array_equal(dec.F, np.eye(3))
    cs = constraint_matrix(axle, [np.pi / 2, 0.0, 0.0])  # wheel 0 rolls along it
    assert cs.rank == 1 and cs.degenerate and cs.pairs == ((0, 1),)
    dec = decompose(cs.A)
    _check_identities(dec, np.asarray(cs.A))
    np.testing.assert_allclose(dec.B, [[0, 1, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(dec.E[:, 0], [1, 0, 0], atol=1e-15)


# ----------------------------------------------------------------------------
# decomposition_rate
# ----------------------------------------------------------------------------


def _fixed_pair_fd(
    pos: np.ndarray, theta: np.ndarray, rate: np.ndarray, pairs: tuple, step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    plus = decompose(constraint_matrix(pos, theta + step * rate, pairs=pairs).A)
    minus = decompose(constraint_matrix(pos, theta - step * rate, pairs=pairs).A)
    return tuple((getattr(plus, x) - getattr(minus, x)) / (2 * step) for x in ("F", "B", "E"))


@pytest.mark.parametrize("n_case", ["two", "four_icr", "six_random"])
def test_rate_matches_fd_at_another_step(n_case: str) -> None:
    rng = np.random.default_rng(7)
    if n_case == "two":
        pos, theta = HERMIES, np.array([-0.6985, -0.8905])
    elif n_case == "four_icr":
        pos, theta = FOUR, _icr_steering(FOUR, (1.3, 2.1))
    else:
        pos = rng.uniform(-1, 1, (6, 2))
        theta = rng.uniform(-np.pi, np.pi, 6)
    rate = rng.uniform(-1.0, 1.0, len(pos))
    res = decomposition_rate(pos, theta, rate)
    pairs = res.constraints.pairs
    f_dot, b_dot, e_dot = _fixed_pair_fd(pos, theta, rate, pairs, 1e-4)
    np.testing.assert_allclose(res.F_dot, f_dot, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.B_dot, b_dot, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.E_dot, e_dot, rtol=1e-6, atol=1e-7)
    # d/dt (A F) = 0 and d/dt (B F) = 0 along the trajectory
    a_dot = (
        constraint_matrix(pos, theta + 1e-5 * rate, pairs=pairs).A
        - constraint_matrix(pos, theta - 1e-5 * rate, pairs=pairs).A
    ) / 2e-5
    dec = res.decomposition
    np.testing.assert_allclose(a_dot @ dec.F + res.constraints.A @ res.F_dot, 0, atol=1e-7)
    np.testing.assert_allclose(res.B_dot @ dec.F + dec.B @ res.F_dot, 0, atol=1e-7)


@given(th1=angles, th2=angles, r1=st.floats(-2, 2), r2=st.floats(-2, 2))
@FAST
def test_two_wheel_rate_matches_analytic_derivative(th1: float, th2: float, r1: float, r2: float) -> None:
    s1, s2 = np.sin(th1), np.sin(th2)
    norm = np.hypot(s1, s2)
    assume(norm > 0.1)
    # F = [beta2, beta1], beta_i = s_i / norm
    ds = np.array([np.cos(th1) * r1, np.cos(th2) * r2])
    dnorm = (s1 * ds[0] + s2 * ds[1]) / norm
    dbeta = (ds * norm - np.array([s1, s2]) * dnorm) / norm**2
    res = decomposition_rate(HERMIES, [th1, th2], [r1, r2])
    np.testing.assert_allclose(res.F_dot[:, 0], dbeta[::-1], atol=1e-6)
    np.testing.assert_allclose(res.B_dot[0], dbeta[::-1], atol=1e-6)  # rho = 1


@given(pos=layouts(), data=st.data())
@FAST
def test_zero_steering_rate_gives_exactly_zero(pos: np.ndarray, data: st.DataObject) -> None:
    n = len(pos)
    theta = np.array(data.draw(st.lists(angles, min_size=n, max_size=n)))
    res = decomposition_rate(pos, theta, np.zeros(n))
    assert not np.any(res.F_dot) and not np.any(res.B_dot) and not np.any(res.E_dot)
    assert res.F_dot.shape == res.decomposition.F.shape
    assert res.E_dot.shape == res.decomposition.E.shape


def test_rate_with_unconstrained_wheels_is_zero() -> None:
    res = decomposition_rate(HERMIES, [0.0, 0.0], [1.0, -0.5])  # empty row set
    np.testing.assert_array_equal(res.F_dot, np.zeros((2, 2)))
    assert res.E_dot.shape == (2, 0)


def test_rate_in_degenerate_fallback_keeps_an_orthonormal_basis() -> None:
    axle = np.array([[0.0, -0.5], [0.0, 0.1], [0.0, 0.5]])
    theta, rate = np.array([np.pi / 2, 0.0, 0.0]), np.array([0.3, 0.5, -0.4])
    res = decomposition_rate(axle, theta, rate)
    assert res.constraints.rank == 1 and res.F_dot.shape == (3, 2)
    f = res.decomposition.F
    # d/dt (F^T F) = 0 and d/dt (A F) = 0
    np.testing.assert_allclose(res.F_dot.T @ f + f.T @ res.F_dot, 0.0, atol=1e-8)
    pairs = res.constraints.pairs
    a_dot = (
        constraint_matrix(axle, theta + 1e-5 * rate, pairs=pairs).A
        - constraint_matrix(axle, theta - 1e-5 * rate, pairs=pairs).A
    ) / 2e-5
    np.testing.assert_allclose(a_dot @ f + res.constraints.A @ res.F_dot, 0.0, atol=1e-7)
    assert np.max(np.abs(res.F_dot)) > 1e-3  # the null space really turns


def test_rate_row_sign_flip_is_not_a_jump() -> None:
    # both sines pass through zero within +-h: the normalised row flips sign,
    # but th1 = 2 th2 all along, so F = [beta2, beta1] is constant
    res = decomposition_rate(HERMIES, [2e-6, 1e-6], [1.0, 0.5], h=1e-5)
    assert res.constraints.rank == 1
    np.testing.assert_allclose(res.F_dot, 0.0, atol=1e-3)


# ----------------------------------------------------------------------------
# input validation
# ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("positions", "steering", "match"),
    [
        ([0.0, 1.0], [0.0], r"positions must have shape \(N, 2\).*got shape \(2,\)"),
        (np.zeros((3, 3)), np.zeros(3), r"positions .*got shape \(3, 3\)"),
        ([[0.0, 0.0]], [0.0], r"positions .*N >= 2.*got shape \(1, 2\)"),
        ([[0.0, np.nan], [0.0, 1.0]], [0, 0], "positions must be finite"),
        ([[0.0, np.inf], [0.0, 1.0]], [0, 0], "positions must be finite"),
        ([[0.0, 0.3], [0.0, 0.3]], [0, 0], "positions .*wheels 0 and 1"),
        ([[1j, 0.3], [0.0, 0.3]], [0, 0], "positions must be a real"),
        ([["a", "b"], [0.0, 0.3]], [0, 0], "positions must be a real"),
        ([[0.0, 1.0], [0.0]], [0, 0], "positions must be a real"),
        (HERMIES, [0.0], r"steering must have shape \(2,\).*got shape \(1,\)"),
        (HERMIES, [[0.0, 0.0]], r"steering .*got shape \(1, 2\)"),
        (HERMIES, [0.0, np.nan], "steering must be finite"),
    ],
)
def test_bad_geometry_raises(positions, steering, match: str) -> None:
    for func in (pair_constraint_rows, constraint_matrix):
        with pytest.raises(ValueError, match=match):
            func(positions, steering)
    with pytest.raises(ValueError, match=match):
        decomposition_rate(positions, steering, np.zeros(np.shape(steering)))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"tol": 0.0}, "tol must be finite, > 0"),
        ({"tol": -1.0}, "tol must be finite"),
        ({"tol": np.nan}, "tol must be finite"),
        ({"rtol": 1.0}, "rtol must be finite"),
        ({"rtol": 0.0}, "rtol must be finite, >= 1e-12"),
        ({"pairs": [(1, 0)]}, r"pairs must satisfy 0 <= i < j < N = 2, got \(1, 0\)"),
        ({"pairs": [(0, 0)]}, "pairs must satisfy"),
        ({"pairs": [(0, 2)]}, "pairs must satisfy"),
        ({"pairs": [(0, 1), (0, 1)]}, "pairs must not repeat"),
        ({"pairs": [(0, 1, 2)]}, "pairs must be a sequence"),
        ({"pairs": [(0.5, 1)]}, "pairs must be a sequence"),
    ],
)
def test_bad_options_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        constraint_matrix(HERMIES, [0.1, 0.2], **kwargs)


@pytest.mark.parametrize(
    ("a", "match"),
    [
        ([0.6, -0.8], r"A must have shape \(K, N\).*got shape \(2,\)"),
        ([[1.0, 0.0], [0.0, 1.0]], r"0 <= K <= N - 1, got shape \(2, 2\)"),
        (np.zeros((0, 1)), r"N >= 2.*got shape \(0, 1\)"),
        ([[np.nan, 1.0]], "A must be finite"),
        ([[0.0, 0.0]], "A must have full row rank"),
        ([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], "A must have full row rank"),
    ],
)
def test_bad_a_raises(a, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        decompose(a)


@pytest.mark.parametrize(
    ("rate", "h", "match"),
    [
        ([1.0], 1e-6, r"steering_rate must have shape \(2,\).*got shape \(1,\)"),
        ([1.0, np.inf], 1e-6, "steering_rate must be finite"),
        ([1.0, 0.0], 0.0, "h must be finite, > 0"),
        ([1.0, 0.0], -1e-6, "h must be finite, > 0"),
    ],
)
def test_bad_rate_raises(rate, h: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        decomposition_rate(HERMIES, [0.1, 0.2], rate, h=h)


# ----------------------------------------------------------------------------
# many two-wheel vehicles at once
# ----------------------------------------------------------------------------


def _check_against_decomposition_rate(pos: np.ndarray, theta: np.ndarray, rate: np.ndarray) -> None:
    got = two_wheel_decompositions(pos, theta, rate)
    for m in range(len(theta)):
        want = decomposition_rate(pos, theta[m], rate[m])
        k = want.constraints.rank
        assert got.rank[m] == k
        free = 2 - k
        np.testing.assert_allclose(got.A[m, :k], want.constraints.A, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.F[m][:, :free], want.decomposition.F, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.B[m][:free], want.decomposition.B, rtol=0, atol=1e-15)
        # a difference over h = 1e-6 turns an ulp of F into 1e-10 of F_dot
        np.testing.assert_allclose(got.F_dot[m][:, :free], want.F_dot, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.B_dot[m][:free], want.B_dot, rtol=0, atol=1e-9)
        # padding: nothing beyond the vehicle's own counts
        assert not got.A[m, k:].any() and not got.B[m][free:].any() and not got.F[m][:, free:].any()
        assert not got.B_dot[m][free:].any() and not got.F_dot[m][:, free:].any()


@given(
    th=st.lists(
        st.tuples(st.one_of(angles, special_angles), st.one_of(angles, special_angles)),
        min_size=1,
        max_size=8,
    ),
    rates=st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=8, max_size=8),
    pos=layouts(n=2),
)
@FAST
def test_two_wheel_decompositions_are_decomposition_rate_per_vehicle(th, rates, pos) -> None:
    theta = np.array(th)
    rate = np.array(rates[: len(th)])
    rate[::3] = 0.0  # constant steering: zero rates
    for layout in (HERMIES, pos):
        _check_against_decomposition_rate(layout, theta, rate)


def test_two_wheel_decompositions_degenerate_and_one_sided() -> None:
    theta = np.array(
        [
            [0.0, 0.0],  # both forward: unconstrained, F = B = I
            [np.pi, 0.0],  # one backwards: still unconstrained
            [2e-6, 1e-6],  # the row flips sign within +-h (see test_rate_row_sign_flip_is_not_a_jump)
            [5e-7, 0.0],  # the base row is empty (norm 5e-7 < tol)
            [1.2e-6, 3e-7],  # non-empty; with the rate, the lower side is empty: one-sided difference
            [-0.6985, -0.8905],  # the report's rotation about (2, 2)
        ]
    )
    rate = np.array([[1.0, -0.5], [0.3, 0.3], [1.0, 0.5], [1.0, 0.0], [1.0, 0.0], [0.2, -0.1]])
    _check_against_decomposition_rate(HERMIES, theta, rate)
    got = two_wheel_decompositions(HERMIES, theta, rate)
    np.testing.assert_array_equal(got.rank, [0, 0, 1, 0, 1, 1])
    np.testing.assert_array_equal(got.F[0], np.eye(2))
    np.testing.assert_array_equal(got.B[1], np.eye(2))
    assert not got.F_dot[:2].any() and not got.B_dot[:2].any()
    s1, s2 = np.sin(theta[5])
    beta = np.array([s1, s2]) / np.hypot(s1, s2)
    np.testing.assert_allclose(got.A[5, 0], [beta[0], -beta[1]], atol=1e-15)  # Eq. 31
    np.testing.assert_allclose(got.F[5][:, 0], beta[::-1], atol=1e-15)  # Eq. 34
    lower = pair_constraint_rows(HERMIES, theta[4] - 1e-6 * rate[4])[0]
    assert (
        np.linalg.norm(lower) < DEFAULT_TOL and np.abs(got.F_dot[4]).max() > 1e4
    )  # the one-sided difference


@pytest.mark.parametrize(
    "positions, steering, rate, match",
    [
        (FOUR, np.zeros((1, 4)), np.zeros((1, 4)), "two wheels"),
        (HERMIES, np.zeros(2), np.zeros(2), r"shape \(M, 2\)"),
        (HERMIES, np.zeros((0, 2)), np.zeros((0, 2)), r"shape \(M, 2\)"),
        (HERMIES, np.zeros((3, 2)), np.zeros((2, 2)), "steering_rate must have the shape"),
        (HERMIES, np.array([[0.0, np.nan]]), np.zeros((1, 2)), "finite"),
        (HERMIES, np.zeros((1, 2)), np.array([[np.inf, 0.0]]), "finite"),
        (np.zeros((2, 2)), np.zeros((1, 2)), np.zeros((1, 2)), "apart"),
    ],
)
def test_two_wheel_decompositions_bad_inputs_raise(positions, steering, rate, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        two_wheel_decompositions(positions, steering, rate)

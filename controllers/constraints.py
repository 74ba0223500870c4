"""Rigid-body wheel-velocity constraints and the pseudovelocity decomposition.

Sections 2 and 3 of the report (Reister & Unseren, HERMIES-III) for a vehicle
with N >= 2 steerable drive wheels. Pure numpy/scipy; nothing else from the
project is imported.

Conventions
-----------
- Vehicle frame: x forward, y left, metres. Wheel ``i`` sits at
  ``positions[i]`` and rolls along ``d_i = (cos theta_i, sin theta_i)``
  (``theta = 0`` is forward). Generalised coordinates ``q = w`` are the rolled
  wheel distances, so ``q_dot`` holds the N wheel speeds (m/s).
- Wheel indices are 0-based. The report's wheel ``k`` is index ``k - 1``; its
  four-wheel Eqs. 15-18 are the pairs in :data:`REPORT_PAIRS_4`.
- Pair rows: for a pair ``i < j`` with ``u`` the unit vector from wheel ``i`` to
  wheel ``j``, the raw row has ``+d_i.u`` in column ``i`` and ``-d_j.u`` in column
  ``j``: "the velocity components along the joining line are equal". For the
  y-direction pairs this is the report's row exactly (Eqs. 15, 17); for the
  x-direction pairs of the four-wheel layout, ``u`` points backwards, so the row
  is the negative of the report's Eqs. 16 and 18 as written in its example
  (``[c1, 0, -c3, 0]``, ``[0, c2, 0, -c4]``): the same constraint, opposite sign.

Row selection (:func:`constraint_matrix`)
-----------------------------------------
1. Build the raw row of every pair (all ``i < j`` by default).
2. Drop "empty" rows, whose raw Euclidean norm is below ``tol``: both wheels are
   perpendicular to their joining line, so the pair constrains nothing (the
   report's "does not constrain the velocities").
3. Normalise the remaining rows to unit norm.
4. Pivoted QR (``scipy.linalg.qr(..., pivoting=True)``) of the stacked rows,
   transposed; the rank is the number of ``|R_kk| > rtol * |R_00|``, capped at
   N - 1, and the first ``rank`` pivots are kept, in their original pair order.
   Rows are scaled by ``1 - 1e-8 * k`` (k = position in pair order) before the
   factorisation only, so that rows whose residual norms tie to round-off (all
   normalised rows have norm 1; symmetric layouts tie often) are chosen in pair
   order: the selection is reproducible and predictable.

Whenever the steering angles share one instantaneous centre of rotation (ICR),
every pair row annihilates the rigid-body wheel-velocity vector, so any N - 1
independent rows span the same row space. In particular the general rule spans
the same row space as the report's hand-picked four-wheel choice whenever that
choice has rank 3: Eqs. 15, 16, 18 for front steering with the rear forward
(Eq. 17 is empty), Eqs. 16, 17, 18 for rear steering with the front forward
(Eq. 15 is empty), and any three of Eqs. 15-18 for general steering.
With ``pairs=REPORT_PAIRS_4`` the function reproduces the report's choice of
rows itself.

Degenerate configurations (rank < N - 1)
----------------------------------------
With all pairs, the wheel-velocity space has more than one degree of freedom
only when all wheels lie on one line and all point perpendicular to it (every
row empty, rank 0, N DOF), or some subset does so (e.g. the two-wheel
HERMIES layout with both wheels forward: rank 0, 2 DOF, a differential drive).
Note that this differs from the report's four-wheel statement: with all wheels
at 0 deg (or all at 90 deg) the report keeps only Eqs. 15-18 and finds 2 DOF
(rank 2), but the diagonal pairs (1, 4) and (2, 3) are not empty, and a rigid
chassis with four parallel wheels can only translate along them: all four
speeds equal, rank 3, 1 DOF. Differential speeds would shear the rectangle
(a parallelogram mechanism), i.e. the wheels would slip. ``pairs=REPORT_PAIRS_4``
gives the report's rank 2 for these two cases.

Inconsistent steering
---------------------
When the angles do not share one ICR (e.g. measured angles in a transient, or
arbitrary angles), the non-empty rows of three or more non-collinear wheels
have rank N: only ``q_dot = 0`` satisfies all of them. The selection still
returns N - 1 rows, and :attr:`ConstraintSet.inconsistency` measures how far the
dropped rows are from being implied by the kept ones.
"""

from __future__ import annotations

import operator
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DEFAULT_RTOL",
    "DEFAULT_TOL",
    "MIN_SEPARATION",
    "REPORT_PAIRS_4",
    "ConstraintSet",
    "Decomposition",
    "DecompositionRate",
    "TwoWheelDecompositions",
    "constraint_matrix",
    "decompose",
    "decomposition_rate",
    "pair_constraint_rows",
    "two_wheel_decompositions",
]

FloatArray = NDArray[np.float64]
Pair = tuple[int, int]

DEFAULT_TOL: float = 1e-6
"""Raw row norm below which a pair row is empty (dimensionless: entries are
dot products of unit vectors, so a raw norm lies in [0, sqrt(2)]). Raw entries
carry absolute round-off of about 1e-16 (``cos(pi/2) = 6e-17``), so a row of raw
norm r has a normalised direction good to about 1e-16 / r: 1e-6 keeps that
below 1e-10, and is far below steering resolution (HERMIES: 1024 values per
90 deg, 1.5e-3 rad)."""

DEFAULT_RTOL: float = 1e-6
"""Relative rank tolerance on the pivoted-QR diagonal of the normalised rows:
above the 1e-10 direction noise that ``DEFAULT_TOL`` allows, and it bounds the
condition number of the selected ``A`` by about 1e6 (a constraint closer than that
to dependence on the others is physically meaningless: it is treated as dependent)."""

MIN_SEPARATION: float = 1e-9
"""Smallest allowed distance between two wheels (m)."""

REPORT_PAIRS_4: tuple[Pair, ...] = ((0, 1), (0, 2), (2, 3), (1, 3))
"""The report's four-wheel pairs, Eqs. 15, 16, 17, 18 (0-based wheel indices;
wheels 1-4 = front right, front left, rear right, rear left)."""

_TIE_BREAK = 1e-8  # relative row scaling step that breaks pivot ties in pair order
_MIN_RTOL = 1e-12  # keeps the selected A well inside what decompose() accepts


@dataclass(frozen=True)
class ConstraintSet:
    """The selected rigid-body constraints ``A q_dot = 0`` (Eq. 19).

    Attributes
    ----------
    A : ndarray, shape (K', N)
        Selected rows, each normalised to unit Euclidean norm, in pair order
        (read-only). ``K' = rank``; ``A`` is ``(0, N)`` when nothing is
        constrained.
    pairs : tuple of (int, int)
        The wheel pair of each row of ``A`` (0-based, ``i < j``).
    rank : int
        ``K'``, the number of independent constraints, ``0 <= K' <= N - 1``.
    degenerate : bool
        ``K' < N - 1``: more than one degree of freedom.
    inconsistency : float
        ``sigma_N / sigma_1`` of all non-empty normalised rows when there are at
        least N of them, else 0. Round-off level (about 1e-16) when the steering
        angles share one ICR; clearly larger when they do not, in which case
        the rows dropped to reach N - 1 are violated by the free direction F.
    """

    A: FloatArray
    pairs: tuple[Pair, ...]
    rank: int
    degenerate: bool
    inconsistency: float


@dataclass(frozen=True)
class Decomposition:
    """``S = [A; B]`` and its inverse ``S^-1 = [E F]`` (Eq. 23), read-only arrays.

    With ``M = N - K'`` free directions:
    ``A E = I``, ``A F = 0``, ``B E = 0``, ``B F = I_M``, ``E A + F B = I_N``.

    Attributes
    ----------
    B : ndarray, shape (M, N)
        Pseudovelocity rows, ``v = B q_dot`` (Eq. 20).
    F : ndarray, shape (N, M)
        Free directions, ``q_dot = F v`` when the constraints hold (Eq. 39).
    E : ndarray, shape (N, K')
        ``A^T (A A^T)^-1`` (Eq. 47); ``(N, 0)`` when ``K' = 0``.
    S : ndarray, shape (N, N)
        ``[A; B]``. ``det S = 1`` in the non-degenerate (cofactor) case.
    """

    B: FloatArray
    F: FloatArray
    E: FloatArray
    S: FloatArray


@dataclass(frozen=True)
class DecompositionRate:
    """Time derivatives of a :class:`Decomposition` for time-varying steering.

    Attributes
    ----------
    F_dot : ndarray, shape (N, M)
        dF/dt, the term of Eqs. 40 and 43 (``tau = A^T u1 + F u2 + F_dot v``).
    B_dot : ndarray, shape (M, N)
        dB/dt.
    E_dot : ndarray, shape (N, K')
        dE/dt.
    constraints : ConstraintSet
        The constraints at the given steering (their pairs are held fixed).
    decomposition : Decomposition
        ``decompose(constraints.A)`` at the given steering.
    """

    F_dot: FloatArray
    B_dot: FloatArray
    E_dot: FloatArray
    constraints: ConstraintSet
    decomposition: Decomposition


# ----------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------


def _real_array(name: str, value: ArrayLike) -> FloatArray:
    """Convert to float64, rejecting non-numeric, complex and ragged input."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested sequences
        raise ValueError(f"{name} must be a real numeric array, got {value!r}") from exc
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be a real numeric array, got dtype {raw.dtype} ({value!r})")
    return raw.astype(np.float64)


def _check_finite(name: str, arr: FloatArray) -> None:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {arr.tolist()}")


def _as_positions(positions: ArrayLike) -> FloatArray:
    pos = _real_array("positions", positions)
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 2:
        raise ValueError(f"positions must have shape (N, 2) with N >= 2 wheels, got shape {pos.shape}")
    _check_finite("positions", pos)
    i_idx, j_idx = np.triu_indices(pos.shape[0], 1)
    gaps = np.linalg.norm(pos[j_idx] - pos[i_idx], axis=1)
    k = int(np.argmin(gaps))
    if gaps[k] < MIN_SEPARATION:
        i, j = int(i_idx[k]), int(j_idx[k])
        raise ValueError(
            f"positions must be at least {MIN_SEPARATION} m apart, but wheels {i} "
            f"and {j} are {gaps[k]:.3g} m apart at {pos[i].tolist()} and "
            f"{pos[j].tolist()}"
        )
    return pos


def _as_angles(name: str, value: ArrayLike, n: int) -> FloatArray:
    arr = _real_array(name, value)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},) to match positions (N = {n}), got shape {arr.shape}")
    _check_finite(name, arr)
    return arr


def _as_pairs(pairs: Iterable[Sequence[int]] | None, n: int) -> list[Pair]:
    if pairs is None:
        return list(combinations(range(n), 2))
    out: list[Pair] = []
    try:
        items = list(pairs)
        for item in items:
            i, j = (operator.index(x) for x in item)
            out.append((i, j))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"pairs must be a sequence of (i, j) integer pairs, got {pairs!r}") from exc
    for i, j in out:
        if not 0 <= i < j < n:
            raise ValueError(f"pairs must satisfy 0 <= i < j < N = {n}, got ({i}, {j}) in {out}")
    if len(set(out)) != len(out):
        raise ValueError(f"pairs must not repeat a pair, got {out}")
    return out


def _check_scalar(name: str, value: float, low: float, high: float) -> float:
    """Check ``low <= value < high`` (``low < value`` when low is 0)."""
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    ok = np.isfinite(x) and (x > low if low == 0.0 else x >= low) and x < high
    if not ok:
        lower = f"> {low}" if low == 0.0 else f">= {low}"
        upper = "" if high == np.inf else f" and < {high}"
        raise ValueError(f"{name} must be finite, {lower}{upper}, got {value!r}")
    return x


def _as_constraint_array(A: ArrayLike) -> FloatArray:
    a = _real_array("A", A)
    if a.ndim != 2 or a.shape[1] < 2 or a.shape[0] > a.shape[1] - 1:
        raise ValueError(f"A must have shape (K, N) with N >= 2 and 0 <= K <= N - 1, got shape {a.shape}")
    _check_finite("A", a)
    return a


def _readonly(arr: FloatArray) -> FloatArray:
    arr = np.ascontiguousarray(arr, dtype=np.float64) + 0.0  # copy; -0.0 -> 0.0
    arr.flags.writeable = False
    return arr


# ----------------------------------------------------------------------------
# constraints (Section 2)
# ----------------------------------------------------------------------------


def _raw_rows(pos: FloatArray, theta: FloatArray, pairs: Sequence[Pair]) -> FloatArray:
    n = pos.shape[0]
    rows = np.zeros((len(pairs), n))
    if not pairs:
        return rows
    i_idx = np.array([p[0] for p in pairs])
    j_idx = np.array([p[1] for p in pairs])
    d = np.column_stack((np.cos(theta), np.sin(theta)))  # rolling directions
    u = pos[j_idx] - pos[i_idx]
    u /= np.linalg.norm(u, axis=1, keepdims=True)  # unit, wheel i -> wheel j
    k = np.arange(len(pairs))
    rows[k, i_idx] = np.einsum("ij,ij->i", d[i_idx], u)  # +d_i.u
    rows[k, j_idx] = -np.einsum("ij,ij->i", d[j_idx], u)  # -d_j.u
    return rows


def pair_constraint_rows(
    positions: ArrayLike,
    steering: ArrayLike,
    *,
    pairs: Iterable[Sequence[int]] | None = None,
) -> tuple[FloatArray, list[Pair]]:
    """Raw rigid-body constraint rows for wheel pairs (Eqs. 15-18, general N).

    Parameters
    ----------
    positions : array_like, shape (N, 2)
        Wheel positions in the vehicle frame (m), x forward, y left; N >= 2,
        finite, no two wheels closer than :data:`MIN_SEPARATION`.
    steering : array_like, shape (N,)
        Steering angles (rad), 0 = forward; wheel i rolls along
        ``(cos theta_i, sin theta_i)``. Finite.
    pairs : iterable of (int, int), optional
        Pairs ``(i, j)`` with ``0 <= i < j < N``, no repeats. Default: every pair
        ``i < j`` in lexicographic order.

    Returns
    -------
    rows : ndarray, shape (P, N)
        Row k has ``+d_i.u`` in column i and ``-d_j.u`` in column j, with ``u``
        the unit vector from wheel i to wheel j of ``pairs[k]``; unnormalised.
        ``rows @ q_dot = 0`` says that the two wheel velocities have equal
        components along the joining line. For the two-wheel HERMIES layout
        (wheel 0 right at (0, -0.3816), wheel 1 left at (0, +0.3816)) the row
        is ``[sin th1, -sin th2]`` (Eq. 15).
    pairs : list of (int, int)
        The pair of each row.

    Raises
    ------
    ValueError
        On a wrong shape, N < 2, NaN/inf, coincident wheels or bad pairs.
    """
    pos = _as_positions(positions)
    theta = _as_angles("steering", steering, pos.shape[0])
    pair_list = _as_pairs(pairs, pos.shape[0])
    return _raw_rows(pos, theta, pair_list), pair_list


def constraint_matrix(
    positions: ArrayLike,
    steering: ArrayLike,
    *,
    tol: float = DEFAULT_TOL,
    rtol: float = DEFAULT_RTOL,
    pairs: Iterable[Sequence[int]] | None = None,
) -> ConstraintSet:
    """Select a full-rank set of normalised constraint rows ``A`` (Eq. 19).

    See the module docstring for the selection rule, its relation to the
    report's four-wheel choice, and the degenerate cases.

    Parameters
    ----------
    positions, steering : array_like
        As in :func:`pair_constraint_rows`.
    tol : float, optional
        Rows with raw norm below ``tol`` are empty and dropped; must be > 0 and
        < sqrt(2).
    rtol : float, optional
        Relative rank tolerance on the pivoted-QR diagonal; must be in
        [1e-12, 1).
    pairs : iterable of (int, int), optional
        Candidate pairs (default all ``i < j``). Pass ``REPORT_PAIRS_4`` for the
        report's Eqs. 15-18, or a previous ``ConstraintSet.pairs`` to keep a
        selection while the steering changes.

    Returns
    -------
    ConstraintSet
        ``A`` (K' x N, unit rows, original pair order), ``pairs``, ``rank`` K',
        ``degenerate`` (K' < N - 1) and ``inconsistency``. For two wheels
        ``A = [beta1, -beta2]``, ``beta_i = sin th_i / sqrt(sin^2 th1 +
        sin^2 th2)`` (Eq. 31), or ``(0, 2)`` when both sines vanish.

    Raises
    ------
    ValueError
        On bad inputs (see :func:`pair_constraint_rows`) or tolerances.
    """
    pos = _as_positions(positions)
    n = pos.shape[0]
    theta = _as_angles("steering", steering, n)
    pair_list = _as_pairs(pairs, n)
    tol = _check_scalar("tol", tol, 0.0, float(np.sqrt(2.0)))
    rtol = _check_scalar("rtol", rtol, _MIN_RTOL, 1.0)

    raw = _raw_rows(pos, theta, pair_list)
    norms = np.linalg.norm(raw, axis=1)
    keep = np.flatnonzero(norms >= tol)  # empty rows constrain nothing
    if keep.size == 0:
        return ConstraintSet(
            A=_readonly(np.zeros((0, n))),
            pairs=(),
            rank=0,
            degenerate=True,
            inconsistency=0.0,
        )
    unit = raw[keep] / norms[keep, None]

    weights = 1.0 - _TIE_BREAK * np.arange(keep.size)  # ties -> pair order
    r_factor, pivots = scipy.linalg.qr((unit * weights[:, None]).T, mode="r", pivoting=True)
    diag = np.abs(np.diag(r_factor))
    rank = min(int(np.count_nonzero(diag > rtol * diag[0])), n - 1)
    chosen = np.sort(pivots[:rank])

    sigma = np.linalg.svd(unit, compute_uv=False)
    inconsistency = float(sigma[n - 1] / sigma[0]) if sigma.size >= n else 0.0

    return ConstraintSet(
        A=_readonly(unit[chosen]),
        pairs=tuple(pair_list[int(keep[c])] for c in chosen),
        rank=rank,
        degenerate=rank < n - 1,
        inconsistency=inconsistency,
    )


# ----------------------------------------------------------------------------
# pseudovelocity (Section 3)
# ----------------------------------------------------------------------------


def _cofactors(a: FloatArray) -> FloatArray:
    """Cofactors of the last row of ``S = [A; B]`` for ``A`` of shape (N-1, N).

    ``D_i = (-1)^(N+i) det(S without row N and column i)`` with 1-based ``i``;
    the minor is ``A`` without column ``i``, so ``D`` depends on ``A`` only.
    """
    k, n = a.shape
    if k != n - 1:
        raise ValueError(f"A must have shape (N - 1, N) for cofactors, got {a.shape}")
    minors = np.stack([np.delete(a, i, axis=1) for i in range(n)])
    signs = (-1.0) ** (n + np.arange(1, n + 1))
    return signs * np.linalg.det(minors)


def _orthonormal_columns(x: FloatArray) -> FloatArray:
    """Q of a thin QR of ``x`` with the signs chosen so that diag(R) >= 0."""
    q, r = np.linalg.qr(x)
    signs = np.where(np.diag(r) < 0.0, -1.0, 1.0)
    return q * signs


def _canonical_null_basis(null_rows: FloatArray) -> FloatArray:
    """A reproducible orthonormal basis (columns) of the span of ``null_rows``.

    An SVD null-space basis is fixed only up to a rotation, which round-off can
    change. The projector ``P = N^T N`` is unique; a pivoted QR of its columns
    (ties broken in column order) with ``diag(R) >= 0`` gives a basis that
    depends on the subspace only: e.g. the coordinate vectors ``e_i`` when the
    free wheels are individual wheels.
    """
    m, n = null_rows.shape
    proj = null_rows.T @ null_rows
    weights = 1.0 - _TIE_BREAK * np.arange(n)
    _, pivots = scipy.linalg.qr(proj * weights, mode="r", pivoting=True)
    return _orthonormal_columns(proj[:, pivots[:m]])


def _decompose(a: FloatArray, f_ref: FloatArray | None = None) -> Decomposition:
    """:func:`decompose` on a validated ``a``; ``f_ref`` orients a fallback basis."""
    k, n = a.shape
    if k == 0:
        e = np.zeros((n, 0))
        f = np.eye(n) if f_ref is None else f_ref.copy()
        b = f.T.copy()
    else:
        u, s, vt = np.linalg.svd(a)
        if not s[-1] > s[0] * max(k, n) * np.finfo(np.float64).eps:
            raise ValueError(f"A must have full row rank {k}, got singular values {s.tolist()}")
        e = (vt[:k].T / s) @ u.T  # = A^T (A A^T)^-1, Eq. 47 (via the SVD)
        if k == n - 1:  # the report's cofactor choice of B
            d = _cofactors(a)
            rho = float(d @ d)  # Eq. 25
            if not (np.isfinite(rho) and rho > 0.0):
                raise ValueError(f"A must have full row rank {k}, got cofactors {d}")
            f = d[:, None]  # F_i = D_i / det S = D_i (Eq. 24, det S = 1)
            b = f.T / rho  # B = F^T / rho (Eqs. 26, 44)
        else:  # degenerate fallback: orthonormal null-space basis
            if f_ref is None:
                f = _canonical_null_basis(vt[k:])
            else:  # follow a reference basis: project it onto the null space
                f = _orthonormal_columns(f_ref - e @ (a @ f_ref))
            b = f.T.copy()
    return Decomposition(B=_readonly(b), F=_readonly(f), E=_readonly(e), S=_readonly(np.vstack((a, b))))


def decompose(A: ArrayLike) -> Decomposition:
    """Pseudovelocity decomposition ``S = [A; B]``, ``S^-1 = [E F]`` (Section 3).

    Non-degenerate case, ``K' = N - 1`` (the report's method):
    ``D_i = (-1)^(N+i) det(S without row N and column i)`` (1-based),
    ``rho = sum_i D_i^2`` (Eq. 25), ``B = D / rho`` (Eq. 26), ``F = D^T``
    (Eq. 24), so ``B = F^T / rho`` (Eq. 44) and ``det S = 1``;
    ``E = A^T (A A^T)^-1`` (Eq. 47).

    Degenerate fallback, ``K' < N - 1`` (not in the report): ``B`` is an
    orthonormal basis (M = N - K' rows) of the null space of ``A``, from an SVD
    and made reproducible by a pivoted QR of the null-space projector (so e.g.
    two free wheels give ``B = I``), ``F = B^T`` and ``E = A^T (A A^T)^-1``
    (``(N, 0)`` when ``K' = 0``). Here ``det S`` is not normalised to 1.

    The sign of ``F`` (the direction of positive ``v``) follows the cofactors:
    it flips with the sign of any row of ``A`` and can change when the selected
    pairs change; ``F B`` and ``E A`` do not depend on it.

    Parameters
    ----------
    A : array_like, shape (K', N)
        Constraint rows with full row rank, ``N >= 2``, ``0 <= K' <= N - 1``,
        finite; e.g. ``constraint_matrix(...).A``, for which this never raises.

    Returns
    -------
    Decomposition
        ``B`` (M x N), ``F`` (N x M), ``E`` (N x K'), ``S`` (N x N), read-only.
        ``A E = I``, ``A F = 0``, ``B E = 0``, ``B F = I``, ``E A + F B = I``.

    Raises
    ------
    ValueError
        On a wrong shape, NaN/inf, or ``A`` without full row rank.
    """
    return _decompose(_as_constraint_array(A))


def _fixed_side(
    pos: FloatArray, theta: FloatArray, base: ConstraintSet, ref: Decomposition, tol: float
) -> Decomposition | None:
    """Decomposition at ``theta`` with the rows of ``base`` (same pairs), or None."""
    raw = _raw_rows(pos, theta, base.pairs)
    norms = np.linalg.norm(raw, axis=1)
    if np.any(norms < tol):
        return None
    unit = raw / norms[:, None]
    unit *= np.where(np.einsum("ij,ij->i", unit, base.A) < 0.0, -1.0, 1.0)[:, None]
    try:
        return _decompose(unit, f_ref=ref.F if base.degenerate else None)
    except ValueError:
        return None


def decomposition_rate(
    positions: ArrayLike,
    steering: ArrayLike,
    steering_rate: ArrayLike,
    *,
    h: float = 1e-6,
    tol: float = DEFAULT_TOL,
    rtol: float = DEFAULT_RTOL,
    pairs: Iterable[Sequence[int]] | None = None,
) -> DecompositionRate:
    """Time derivatives ``F_dot``, ``B_dot``, ``E_dot`` for time-varying steering.

    Central finite difference along the steering trajectory:
    ``X_dot ~ (X(theta + h theta_dot) - X(theta - h theta_dot)) / (2 h)`` for
    ``X`` in ``F, B, E`` of ``decompose(constraint_matrix(...))``, with the row
    selection held fixed: both sides use the pairs chosen at ``theta``, with
    each row normalised on its side and its sign matched to the base row (a
    row's normalised sign flips when both its entries pass through zero). In
    the degenerate fallback each side's basis is the base ``F`` projected onto
    that side's null space and re-orthonormalised, so the family is smooth and
    passes through the base ``F``. If a selected row becomes empty or the
    fixed rows lose rank on one side, a one-sided difference is used; if on
    both sides, the rates are zero. With ``K' = 0`` (fixed empty row set) or
    zero ``steering_rate`` the rates are exactly zero. The truncation error is
    ``O((h |theta_dot|)^2)``.

    Parameters
    ----------
    positions, steering : array_like
        As in :func:`pair_constraint_rows`.
    steering_rate : array_like, shape (N,)
        d(steering)/dt (rad/s), finite.
    h : float, optional
        Time step of the difference (s); must be > 0.
    tol, rtol, pairs
        As in :func:`constraint_matrix` (used at ``theta`` only).

    Returns
    -------
    DecompositionRate
        ``F_dot`` (N x M, the term in Eq. 43), ``B_dot`` (M x N), ``E_dot``
        (N x K'), and the base ``constraints`` and ``decomposition``.

    Raises
    ------
    ValueError
        On bad inputs.
    """
    pos = _as_positions(positions)
    n = pos.shape[0]
    theta = _as_angles("steering", steering, n)
    rate = _as_angles("steering_rate", steering_rate, n)
    h = _check_scalar("h", h, 0.0, np.inf)
    cs = constraint_matrix(pos, theta, tol=tol, rtol=rtol, pairs=pairs)
    base = _decompose(np.asarray(cs.A))

    plus = minus = None
    if cs.rank > 0 and np.any(rate != 0.0):
        plus = _fixed_side(pos, theta + h * rate, cs, base, tol)
        minus = _fixed_side(pos, theta - h * rate, cs, base, tol)
    if plus is not None and minus is not None:
        hi, lo, step = plus, minus, 2.0 * h
    elif plus is not None:
        hi, lo, step = plus, base, h
    elif minus is not None:
        hi, lo, step = base, minus, h
    else:
        hi, lo, step = base, base, 1.0  # exactly zero rates

    return DecompositionRate(
        F_dot=_readonly((hi.F - lo.F) / step),
        B_dot=_readonly((hi.B - lo.B) / step),
        E_dot=_readonly((hi.E - lo.E) / step),
        constraints=cs,
        decomposition=base,
    )


# ----------------------------------------------------------------------------
# many two-wheel vehicles at once
# ----------------------------------------------------------------------------


@dataclass(frozen=True)
class TwoWheelDecompositions:
    """:func:`decomposition_rate` of M two-wheel vehicles, arrays over a leading axis.

    Vehicle ``m`` has ``rank[m] = 1`` constraint and one pseudovelocity, or
    ``rank[m] = 0`` and two free wheels (both perpendicular to their joining line:
    a differential drive). The arrays have room for the larger count of each
    kind; the entries beyond vehicle ``m``'s ``rank[m]`` constraint rows and
    ``2 - rank[m]`` pseudovelocities are zero. ``E`` (``= A^T`` for a unit row)
    is not computed.

    Attributes
    ----------
    rank : ndarray, shape (M,), int
        ``K'`` of each vehicle, 0 or 1.
    A : ndarray, shape (M, 1, 2)
        ``[beta1, -beta2]`` (Eq. 31; zero when ``rank = 0``).
    B : ndarray, shape (M, 2, 2)
        Row 0 is ``F^T / rho`` (Eq. 44), row 1 zero; the identity when ``rank = 0``.
    F : ndarray, shape (M, 2, 2)
        Column 0 is the cofactor column ``[beta2, beta1]`` (Eq. 34), column 1 zero;
        the identity when ``rank = 0``.
    F_dot, B_dot : ndarray, shape (M, 2, 2)
        Their time derivatives along the steering rate, zero where ``F``, ``B``
        are zero.
    """

    rank: NDArray[np.int64]
    A: FloatArray
    B: FloatArray
    F: FloatArray
    F_dot: FloatArray
    B_dot: FloatArray


def _as_angle_rows(name: str, value: ArrayLike, n: int) -> FloatArray:
    arr = _real_array(name, value)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] != n:
        raise ValueError(f"{name} must have shape (M, {n}) with M >= 1, got shape {arr.shape}")
    _check_finite(name, arr)
    return arr


def two_wheel_decompositions(
    positions: ArrayLike, steering: ArrayLike, steering_rate: ArrayLike, *, h: float = 1e-6, tol: float = DEFAULT_TOL
) -> TwoWheelDecompositions:  # fmt: skip
    """``A``, ``B``, ``F`` and their rates for M two-wheel vehicles in one vectorised call.

    The closed forms of Section 3 for ``N = 2``: with ``u`` the unit vector from
    wheel 1 to wheel 2 and ``a_i = d_i.u`` (``sin theta_i`` for HERMIES-III), the
    pair row ``[a_1, -a_2]`` (Eq. 15) normalised is ``A = [beta1, -beta2]``
    (Eq. 31); it is empty (``rank = 0``) when its norm is below ``tol``. The
    cofactors are ``D = (beta2, beta1)``, so ``F = D^T``, ``rho = |D|^2 = 1`` and
    ``B = F^T / rho`` (Eqs. 24-26, 34). ``F_dot`` and ``B_dot`` are
    :func:`decomposition_rate`'s central difference over ``h`` (with its sign
    matching of the shifted rows and its one-sided and zero fallbacks), on the
    closed forms; vehicle ``m`` agrees with
    ``decomposition_rate(positions, steering[m], steering_rate[m], h=h, tol=tol)``
    to round-off (and the difference with the analytic derivative of ``beta``
    is ``O((h theta_dot)^2)`` plus a round-off of about ``1e-16 / h``).

    Parameters
    ----------
    positions : array_like, shape (2, 2)
        The two wheel positions (m), as in :func:`pair_constraint_rows`.
    steering, steering_rate : array_like, shape (M, 2)
        Steering angles (rad) and their rates (rad/s) of each vehicle, finite.
    h : float, optional
        Time step of the difference (s); must be > 0.
    tol : float, optional
        As in :func:`constraint_matrix`.

    Returns
    -------
    TwoWheelDecompositions

    Raises
    ------
    ValueError
        On a layout with other than two wheels, wrong shapes, NaN/inf or bad ``h``, ``tol``.
    """
    pos = _as_positions(positions)
    if pos.shape[0] != 2:
        raise ValueError(f"positions must hold two wheels, got {pos.shape[0]}")
    theta = _as_angle_rows("steering", steering, 2)
    rate = _as_angle_rows("steering_rate", steering_rate, 2)
    if rate.shape != theta.shape:
        raise ValueError(f"steering_rate must have the shape of steering {theta.shape}, got {rate.shape}")
    h = _check_scalar("h", h, 0.0, np.inf)
    tol = _check_scalar("tol", tol, 0.0, float(np.sqrt(2.0)))
    u = pos[[1]] - pos[[0]]
    u /= np.linalg.norm(u, axis=1, keepdims=True)  # as _raw_rows: unit, wheel 1 -> wheel 2
    ux, uy = u[0]

    # the pair row (Eqs. 15, 31) at the base angles and at both sides of the difference: (3, M, 2)
    th = np.array((theta, theta + h * rate, theta - h * rate))
    raw = np.cos(th) * ux + np.sin(th) * uy  # d_i.u
    raw[..., 1] *= -1.0
    norm = np.sqrt(np.add.reduce(raw * raw, axis=-1))  # np.linalg.norm's arithmetic
    ok = norm >= tol  # non-empty
    a = raw / np.where(ok, norm, 1.0)[..., None]
    # the shifted rows take the base row's sign (a row flips when both its entries pass through zero)
    a[1:] *= np.where((a[1:] * a[0]).sum(axis=-1) < 0.0, -1.0, 1.0)[..., None]

    # cofactors D = (-a_2, a_1), F = D, rho = |D|^2, B = D / rho (Eqs. 24-26), with _cofactors' own
    # operations (1 x 1 determinants, a dot product): each vehicle's values are decompose()'s to the bit
    unit = np.where(ok[..., None], a, 1.0)  # (1, 1) where empty: finite and unused
    d = np.array([-1.0, 1.0]) * np.linalg.det(unit[..., ::-1, None, None])  # minors: A without column i
    rho = (d[..., None, :] @ d[..., :, None])[..., 0]
    f, b = d, d / rho

    # central difference along the steering rate, one-sided where a side's row is empty
    moving = ok[0] & (rate != 0.0).any(axis=1)
    hi, lo = ok[1] & moving, ok[2] & moving
    step = np.where(hi & lo, 2.0 * h, np.where(hi | lo, h, 1.0))[:, None]
    f_dot = (np.where(hi[:, None], f[1], f[0]) - np.where(lo[:, None], f[2], f[0])) / step
    b_dot = (np.where(hi[:, None], b[1], b[0]) - np.where(lo[:, None], b[2], b[0])) / step

    m = theta.shape[0]
    F, B, F_dot, B_dot = np.zeros((4, m, 2, 2))
    F[:, :, 0], B[:, 0, :], F_dot[:, :, 0], B_dot[:, 0, :] = f[0], b[0], f_dot, b_dot
    free = ~ok[0]
    F[free] = B[free] = np.eye(2)
    A = np.where(ok[0, :, None], a[0], 0.0)[:, None, :]
    return TwoWheelDecompositions(rank=ok[0].astype(np.int64), A=A, B=B, F=F, F_dot=F_dot, B_dot=B_dot)

"""The linear-Gaussian pieces both intruder trackers share (thesis 3.2.1): the per-axis
model, the `Track` they return, the transitions, and the small-matrix algebra of their
steps on nested lists of arrays (`tracking` for the Kalman filter, `imm` for the
interacting multiple model)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np


@partial(jax.tree_util.register_dataclass, data_fields=["Q", "R"], meta_fields=["order", "dt"])
@dataclass(frozen=True)
class AxisModel:
    """One axis of the linear-Gaussian model (leading axis d when stacked over axes).

    Q: (..., k, k) process noise; R: (..., m, m) report noise; the transition F (k, k)
    is fixed by `order` and `dt`, and H picks the first m state entries (position, and
    velocity when reported).
    """

    Q: jax.Array
    R: jax.Array
    order: int
    dt: float

    @property
    def F(self) -> np.ndarray:
        return transition(self.order, self.dt, 1.0)[0]

    @property
    def H(self) -> np.ndarray:
        m = self.R.shape[-1]
        return np.eye(m, self.order)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Track:
    """Filtered intruder estimates, time-major like `Scenario.intruder`.

    position: (T, ..., d) m; velocity: (T, ..., d) m/s; acceleration: (T, ..., d) m/s²
    for the CA model, else None; cov: (T, ..., d, k, k) per-axis covariance of
    [p, v(, a)], None when the filter ran without keeping it; rejected: (T, ...) bool,
    the received reports the innovation gate kept out. IMM only (else None):
    mode_probability (T, ..., M) each step's posterior mode probabilities; mode_mean
    (T, ..., M, 4) [px, py, vx, vy] m, m/s and mode_cov (T, ..., M, 4, 4) the modes'
    horizontal estimates (with the covariance history).
    """

    position: jax.Array
    velocity: jax.Array
    acceleration: jax.Array | None = None
    cov: jax.Array | None = None
    rejected: jax.Array | None = None
    mode_probability: jax.Array | None = None
    mode_mean: jax.Array | None = None
    mode_cov: jax.Array | None = None

    @property
    def mean(self) -> jax.Array:
        """(T, ..., d, k): the per-axis state [p, v(, a)]."""
        parts = [self.position, self.velocity] + ([self.acceleration] if self.acceleration is not None else [])
        return jnp.stack(parts, axis=-1)


def transition(order: int, dt: float, q: float):
    """F and Q for one axis: CV with white acceleration, CA with white jerk (Bar-Shalom §6.2)."""
    if order == 2:
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    else:
        F = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    return F, Q


# The filter works on nested lists of per-track scalars (structure of arrays): every
# product below is an elementwise op on the whole batch, which XLA fuses into one loop
# per step, and entries that are structurally zero (Python 0) drop out at trace time.


def _is_zero(v):
    return isinstance(v, (int, float)) and v == 0


def _dot(u, v):
    """Σ u_i v_i over the pairs where neither is a structural zero (0 when none is left)."""
    terms = [a * b for a, b in zip(u, v) if not (_is_zero(a) or _is_zero(b))]
    return sum(terms[1:], terms[0]) if terms else 0


def _matmul(a, b):
    return [[_dot(row, col) for col in zip(*b)] for row in a]


def _transpose(a):
    return [list(col) for col in zip(*a)]


def _add(a, b):
    return [[x + y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def _inverse(s):
    """Inverse of a 1x1 or 2x2 SPD matrix in closed form, of a 4x4 one blockwise (its
    2x2 blocks and their Schur complement)."""
    if len(s) == 1:
        return [[1.0 / s[0][0]]]
    if len(s) == 4:
        A, B = [r[:2] for r in s[:2]], [r[2:] for r in s[:2]]
        C, D = [r[:2] for r in s[2:]], [r[2:] for r in s[2:]]
        A_inv = _inverse(A)
        AB = _matmul(A_inv, B)
        schur_inv = _inverse(_add(D, [[-v for v in r] for r in _matmul(C, AB)]))
        top_right = [[-v for v in r] for r in _matmul(AB, schur_inv)]
        top_left = _add(A_inv, [[-v for v in r] for r in _matmul(top_right, _matmul(C, A_inv))])
        bottom_left = _transpose(top_right)  # s is symmetric
        return [a + b for a, b in zip(top_left, top_right)] + [a + b for a, b in zip(bottom_left, schur_inv)]
    det = s[0][0] * s[1][1] - s[0][1] * s[1][0]
    inv_det = 1.0 / det
    return [[s[1][1] * inv_det, -s[0][1] * inv_det], [-s[1][0] * inv_det, s[0][0] * inv_det]]


def _lists(a, ndim):
    """Array (..., k[, k]) -> nested lists of (...,) arrays."""
    if ndim == 1:
        return [a[..., i] for i in range(a.shape[-1])]
    return [[a[..., i, j] for j in range(a.shape[-1])] for i in range(a.shape[-2])]


def _const(a):
    """A constant numpy matrix as nested Python floats, exact zeros kept as int 0."""
    return [[0 if v == 0 else float(v) for v in row] for row in np.asarray(a)]


def _predict_cov(F, Q, P):
    return _add(_matmul(_matmul(F, P), _transpose(F)), Q)


def _predict_mean(F, x):
    return [r[0] for r in _matmul(F, [[v] for v in x])]


def _gain_and_update(R, P, received):
    """Kalman gain K (k, m) of a report, zero where none was received, and the updated
    covariance (P where none was), with H = the first m state entries and R diagonal.

    In general Joseph's form (I-KH) P (I-KH)' + K R K': it keeps float32 accurate where
    P - KHP cancels (a prior far wider than the report noise). Only the upper triangle
    is computed and mirrored, so P stays exactly symmetric."""
    m, k = len(R), len(P)
    S = _add([row[:m] for row in P[:m]], R)
    K = _matmul([row[:m] for row in P], _inverse(S))
    if m == k:
        # Every state is reported (CV with velocity): then (I-K)P = KR = (P⁻¹ + R⁻¹)⁻¹
        # exactly, a product with no cancellation, and far cheaper than Joseph's form.
        P_new = [[None] * k for _ in range(k)]
        for i in range(k):
            for j in range(i, k):
                P_new[i][j] = P_new[j][i] = jnp.where(received, K[i][j] * R[j][j], P[i][j])
        return [[jnp.where(received, v, 0.0) for v in row] for row in K], P_new
    K = [[jnp.where(received, v, 0.0) for v in row] for row in K]
    IKH = [[(1 if i == j else 0) - (K[i][j] if j < m else 0) for j in range(k)] for i in range(k)]
    A = _matmul(IKH, P)
    P_new = [[None] * k for _ in range(k)]
    for i in range(k):
        for j in range(i, k):
            noise = sum(K[i][l] * R[l][l] * K[j][l] for l in range(m))
            P_new[i][j] = P_new[j][i] = _dot(A[i], IKH[j]) + noise
    return K, P_new


def _diagonal(R):
    """A diagonal (m, m) array as nested lists whose off-diagonal entries are exact zeros."""
    return [[R[..., i, i] if i == j else 0 for j in range(R.shape[-1])] for i in range(R.shape[-1])]


def _update_mean(x, z, K):
    """x + K (z - H x); K (k, m) per track broadcasts over the axes that share it."""
    m = len(K[0])
    innovation = [z[j] - x[j] for j in range(m)]
    return [x[i] + sum(K[i][j] * innovation[j] for j in range(m)) for i in range(len(x))]

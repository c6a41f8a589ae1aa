"""Batched linear Kalman filter for intruder tracking (thesis 3.2.1, MODELS §4).

Constant-velocity (CV) and constant-acceleration (CA) models in 2-D and 3-D. Process
noise is white acceleration (CV) or white jerk (CA) of spectral density q, independent
per axis, and ADS-B noise is independent per axis (a circular horizontal error, a
separate vertical one). With both block-diagonal by axis, the d-axis filter factors
EXACTLY into d independent filters of k = 2 (CV) or 3 (CA) states: we run those, which
keeps the working set small (the test compares with filterpy's full 2d- or 3d-state filter).

Missing reports skip the update (masked update); covariance updates use the Joseph
form and are symmetrised, so they stay symmetric positive definite.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

MODELS = ("cv", "ca")


@dataclass(frozen=True)
class TrackerConfig:
    """Static tracker settings.

    model: "cv" or "ca"; accel_psd_h / accel_psd_v: process-noise spectral density
    (m²/s³ for CV, m²/s⁵ for CA) horizontally / vertically; use_velocity: fuse the
    reported velocity too; init_*_sigma: prior standard deviations (m, m/s, m/s²)
    about the first received report; established_after: reports before a track counts.
    """

    model: str = "cv"
    accel_psd_h: float = 1.0
    accel_psd_v: float = 0.1
    use_velocity: bool = True
    init_pos_sigma: float = 500.0
    init_vel_sigma: float = 150.0
    init_acc_sigma: float = 5.0
    established_after: int = 3

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"tracking.model: must be one of {MODELS}, got {self.model!r}")
        for name in ("accel_psd_h", "accel_psd_v", "init_pos_sigma", "init_vel_sigma", "init_acc_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"tracking.{name}: must be > 0, got {getattr(self, name)}")

    @property
    def order(self) -> int:
        """States per axis k: 2 (p, v) or 3 (p, v, a)."""
        return 2 if self.model == "cv" else 3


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
    """Filtered intruder estimates; k = 2 (CV) or 3 (CA) states per axis.

    mean: (..., T, d, k) [m, m/s, (m/s²)] per axis; cov: (..., T, d, k, k);
    n_reports: (..., T) int, reports fused so far.
    """

    mean: jax.Array
    cov: jax.Array
    n_reports: jax.Array

    @property
    def position(self) -> jax.Array:
        """(..., T, d) m."""
        return self.mean[..., 0]

    @property
    def velocity(self) -> jax.Array:
        """(..., T, d) m/s."""
        return self.mean[..., 1]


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


def axis_models(cfg: TrackerConfig, dt: float, pos_sigma, vel_sigma) -> AxisModel:
    """The per-axis models stacked over d axes (leading axis d).

    pos_sigma, vel_sigma: (d,) report noise std per axis (m, m/s), from the ADS-B model.
    """
    pos_sigma = jnp.asarray(pos_sigma)
    vel_sigma = jnp.asarray(vel_sigma)
    dim = pos_sigma.shape[0]
    k = cfg.order
    q = jnp.array([cfg.accel_psd_h] * 2 + [cfg.accel_psd_v] * (dim - 2))
    _, Q1 = transition(k, dt, 1.0)
    if cfg.use_velocity:
        R = jax.vmap(lambda a, b: jnp.diag(jnp.array([a**2, b**2])))(pos_sigma, vel_sigma)
    else:
        R = (pos_sigma**2)[:, None, None]
    return AxisModel(Q=q[:, None, None] * jnp.asarray(Q1), R=R, order=k, dt=float(dt))


def prior_cov(cfg: TrackerConfig) -> jax.Array:
    """(k, k) diagonal prior covariance."""
    sig = jnp.array([cfg.init_pos_sigma, cfg.init_vel_sigma, cfg.init_acc_sigma][: cfg.order])
    return jnp.diag(sig**2)


# The filter works on nested lists of per-track scalars (structure of arrays): every
# product below is an elementwise op on the whole batch, which XLA fuses into one loop
# per step, and entries that are structurally zero (Python 0) drop out at trace time.


def _matmul(a, b):
    out = []
    for row in a:
        out.append([])
        for j in range(len(b[0])):
            terms = [r * b[l][j] for l, r in enumerate(row) if not _is_zero(r) and not _is_zero(b[l][j])]
            out[-1].append(sum(terms[1:], terms[0]) if terms else 0)
    return out


def _is_zero(v):
    return isinstance(v, (int, float)) and v == 0


def _transpose(a):
    return [list(col) for col in zip(*a)]


def _add(a, b):
    return [[x + y for x, y in zip(ra, rb)] for ra, rb in zip(a, b)]


def _inverse(s):
    """Inverse of a 1x1 or 2x2 SPD matrix in closed form."""
    if len(s) == 1:
        return [[1.0 / s[0][0]]]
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
    dot = lambda u, v: sum(a * b for a, b in zip(u, v) if not (_is_zero(a) or _is_zero(b)))
    P_new = [[None] * k for _ in range(k)]
    for i in range(k):
        for j in range(i, k):
            noise = sum(K[i][l] * R[l][l] * K[j][l] for l in range(m))
            P_new[i][j] = P_new[j][i] = dot(A[i], IKH[j]) + noise
    return K, P_new


def _diagonal(R):
    """A diagonal (m, m) array as nested lists whose off-diagonal entries are exact zeros."""
    return [[R[..., i, i] if i == j else 0 for j in range(R.shape[-1])] for i in range(R.shape[-1])]


def predict_step(model: AxisModel, x, P):
    """x (k,), P (k, k) -> prior one step later."""
    F = _const(model.F)
    xs = _predict_mean(F, _lists(x, 1))
    Ps = _predict_cov(F, _lists(model.Q, 2), _lists(P, 2))
    return jnp.stack(xs, -1), jnp.stack([jnp.stack(r, -1) for r in Ps], -2)


def _stack(nested):
    """Nested lists of (T, ...) arrays -> one array (T, ..., k[, m])."""
    if not isinstance(nested[0], list):
        return jnp.stack(nested, -1)
    return jnp.stack([jnp.stack(row, -1) for row in nested], -2)


def filter_axes(model: AxisModel, x0, P0, z, received, keep_cov: bool = True):
    """Kalman filter of g axes of one track that share one model, hence one covariance.

    model: one axis's Q (k, k), R (m, m); x0 (g, ..., k), P0 (..., k, k): the prior one
    step BEFORE the first report; z: m arrays (T, g, ...), the reported position (and
    velocity); received (T, ...) bool. Time-major, so every per-track scalar is a
    contiguous array over the batch. Every step predicts, then updates with its report
    if received. The covariance recursion does not depend on the data, so x and y (equal
    noise, the same reports) share it exactly.
    Returns means (T, g, ..., k) and covariances (T, ..., k, k) after each update (None
    unless `keep_cov`).
    """
    F = _const(model.F)
    Q, R = _lists(model.Q, 2), _diagonal(model.R)

    def step(carry, inputs):
        x, P = carry
        z_t, r_t = inputs
        K, P = _gain_and_update(R, _predict_cov(F, Q, P), r_t)
        x = _update_mean(_predict_mean(F, x), z_t, K)
        return (x, P), (x, P if keep_cov else None)

    _, (x, P) = jax.lax.scan(step, (_lists(x0, 1), _lists(P0, 2)), (z, received))
    return _stack(x), (_stack(P) if keep_cov else None)


def _update_mean(x, z, K):
    """x + K (z - H x); K (k, m) per track broadcasts over the g axes."""
    m = len(K[0])
    innovation = [z[j] - x[j] for j in range(m)]
    return [x[i] + sum(K[i][j] * innovation[j] for j in range(m)) for i in range(len(x))]


def track(cfg: TrackerConfig, model: AxisModel, pos, vel, received, keep_cov: bool = True) -> Track:
    """Track intruders from their reports; any leading batch shape `...` (none for one).

    pos (..., T, d) m and vel (..., T, d) m/s reported; received (..., T) bool. Without
    `keep_cov` the covariance history is not written out (Track.cov is None): estimates
    only, at about twice the speed. The
    prior, one step before step 0, is centred on each track's first received report with zero velocity, and the
    filter works relative to that origin so float32 keeps millimetres at tens of
    kilometres. The filter runs time-major over the whole batch at once (one scan, every
    product elementwise over the batch); the horizontal axes share one covariance (their
    models are equal by construction), z has its own.
    """
    first = jnp.argmax(received, axis=-1)
    origin = jnp.take_along_axis(pos, first[..., None, None], axis=-2)[..., 0, :]
    origin = jnp.where(jnp.any(received, axis=-1)[..., None], origin, 0.0)  # (..., d)
    rel = pos - origin[..., None, :]
    z = [rel, vel] if cfg.use_velocity else [rel]  # m arrays (..., T, d)
    # Time-major with the axis next: (T, d, ...), so the batch is the contiguous minor
    # part of every per-axis scalar and the shared covariance broadcasts along a major axis.
    nb = received.ndim - 1
    z = [jnp.moveaxis(zj, (-2, -1), (0, 1)) for zj in z]  # (T, d, ...)
    r = jnp.moveaxis(received, -1, 0)  # (T, ...)
    T, dim, k = pos.shape[-2], pos.shape[-1], cfg.order
    batch = pos.shape[:-2]
    P0 = jnp.broadcast_to(prior_cov(cfg), batch + (k, k))
    means, covs = [], []
    for axes in ([0, 1], [2])[: dim - 1]:
        group = jax.tree_util.tree_map(lambda a: a[axes[0]], model)
        x0 = jnp.zeros((len(axes),) + batch + (k,))
        m, c = filter_axes(group, x0, P0, [zj[:, axes] for zj in z], r, keep_cov)
        means.append(m)
        if keep_cov:
            covs.append(jnp.broadcast_to(c[:, None], (T, len(axes)) + c.shape[1:]))
    to_batch_major = lambda a: jnp.moveaxis(a, (0, 1), (nb, nb + 1))  # (..., T, d, k[, k])
    means = to_batch_major(jnp.concatenate(means, axis=1))
    means = means.at[..., 0].add(origin[..., None, :])
    covs = to_batch_major(jnp.concatenate(covs, axis=1)) if keep_cov else None
    return Track(mean=means, cov=covs, n_reports=jnp.cumsum(received.astype(jnp.int32), axis=-1))


@partial(jax.jit, static_argnames=("cfg", "chunk", "keep_cov"))
def track_batch(
    cfg: TrackerConfig, model: AxisModel, pos, vel, received, chunk: int = 512, keep_cov: bool = True
) -> Track:
    """Track a large batch: pos, vel (N, ..., T, d), received (N, ..., T) -> Track.

    The tracks are flattened and filtered `chunk` at a time (`lax.map`), so everything a
    chunk touches stays in cache, and the chunks are split over all local devices
    (`shard_map`; on a CPU, `jax_num_cpu_devices` sets how many cores take part).
    """
    lead = pos.shape[:-2]
    T, dim = pos.shape[-2:]
    arrays = (pos.reshape(-1, T, dim), vel.reshape(-1, T, dim), received.reshape(-1, T))
    total = arrays[0].shape[0]
    devices = jax.devices()
    chunk = min(chunk, -(-total // len(devices)))
    pad = (-total) % (chunk * len(devices))
    if pad:
        arrays = [jnp.concatenate([a, jnp.zeros((pad,) + a.shape[1:], a.dtype)]) for a in arrays]

    def per_device(*local):
        chunked = [a.reshape((-1, chunk) + a.shape[1:]) for a in local]
        out = jax.lax.map(lambda args: track(cfg, model, *args, keep_cov=keep_cov), chunked)
        return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out)

    if len(devices) > 1:
        from jax.sharding import Mesh, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("tracks",))
        spec = PartitionSpec("tracks")
        per_device = jax.shard_map(per_device, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    out = per_device(*arrays)
    return jax.tree_util.tree_map(lambda a: a[:total].reshape(lead + a.shape[1:]), out)


def predict(model: AxisModel, mean, cov, n_steps: int):
    """Prediction over a horizon (the sigma that inflates intruder boxes, MODELS §2).

    mean (d, k), cov (d, k, k) -> means (n_steps+1, d, k), covs (n_steps+1, d, k, k),
    index 0 being the input itself.
    """

    def step(carry, _):
        x, P = jax.vmap(predict_step)(model, *carry)
        return (x, P), (x, P)

    _, (xs, Ps) = jax.lax.scan(step, (mean, cov), None, length=n_steps)
    return jnp.concatenate([mean[None], xs]), jnp.concatenate([cov[None], Ps])


def position_sigma(cov) -> jax.Array:
    """Standard deviation of the position per axis: cov (..., d, k, k) -> (..., d) m."""
    return jnp.sqrt(cov[..., 0, 0])


def lookahead_position(model: AxisModel, track_: Track, steps: int) -> jax.Array:
    """Position predicted `steps` ahead from every filtered estimate: (..., T, d) m."""
    row = np.linalg.matrix_power(model.F, steps)[0]
    return jnp.sum(jnp.asarray(row, track_.mean.dtype) * track_.mean, axis=-1)

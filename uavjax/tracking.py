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


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class AxisModel:
    """One axis of the linear-Gaussian model: F (k, k), Q (k, k), H (m, k), R (m, m)."""

    F: jax.Array
    Q: jax.Array
    H: jax.Array
    R: jax.Array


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
        F = jnp.array([[1.0, dt], [0.0, 1.0]])
        Q = q * jnp.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    else:
        F = jnp.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        Q = q * jnp.array(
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
    F, Q1 = transition(k, dt, 1.0)
    m = 2 if cfg.use_velocity else 1
    H = jnp.eye(m, k)
    if cfg.use_velocity:
        R = jax.vmap(lambda a, b: jnp.diag(jnp.array([a**2, b**2])))(pos_sigma, vel_sigma)
    else:
        R = (pos_sigma**2)[:, None, None]
    return AxisModel(
        F=jnp.broadcast_to(F, (dim, k, k)),
        Q=q[:, None, None] * Q1,
        H=jnp.broadcast_to(H, (dim, m, k)),
        R=R,
    )


def prior_cov(cfg: TrackerConfig) -> jax.Array:
    """(k, k) diagonal prior covariance."""
    sig = jnp.array([cfg.init_pos_sigma, cfg.init_vel_sigma, cfg.init_acc_sigma][: cfg.order])
    return jnp.diag(sig**2)


# Explicit small products: XLA fuses broadcast-multiply-sum far better than tiny batched dots.
def _mm(a, b):
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def _mv(a, x):
    return jnp.sum(a * x[..., None, :], axis=-1)


def _t(a):
    return jnp.swapaxes(a, -1, -2)


def _inv(s):
    """Inverse of a (m, m) SPD innovation covariance, m = 1 or 2, in closed form."""
    if s.shape[-1] == 1:
        return 1.0 / s
    a, b, c, d = s[..., 0, 0], s[..., 0, 1], s[..., 1, 0], s[..., 1, 1]
    det = a * d - b * c
    return jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2) / det[..., None, None]


def predict_step(model: AxisModel, x, P):
    """x (k,), P (k, k) -> prior one step later."""
    return _mv(model.F, x), _mm(_mm(model.F, P), _t(model.F)) + model.Q


def update_step(model: AxisModel, x, P, z, received):
    """Masked Kalman update: returns (x, P) unchanged where `received` is False."""
    H, R = model.H, model.R
    PHt = _mm(P, _t(H))
    S = _mm(H, PHt) + R
    K = _mm(PHt, _inv(S))
    x_new = x + _mv(K, z - _mv(H, x))
    IKH = jnp.eye(x.shape[-1]) - _mm(K, H)
    P_new = _mm(_mm(IKH, P), _t(IKH)) + _mm(_mm(K, R), _t(K))
    P_new = 0.5 * (P_new + _t(P_new))
    return jnp.where(received, x_new, x), jnp.where(received, P_new, P)


def filter_axis(model: AxisModel, x0, P0, z, received):
    """Kalman filter of one axis of one track.

    x0 (k,), P0 (k, k): the prior at step 0; z (T, m) reports; received (T,) bool.
    Step t predicts from t-1 (t >= 1) and then updates with report t if received.
    Returns means (T, k) and covariances (T, k, k) after each step's update.
    """

    def step(carry, inputs):
        x, P, first = carry
        z_t, r_t = inputs
        xp, Pp = predict_step(model, x, P)
        xp = jnp.where(first, x, xp)
        Pp = jnp.where(first, P, Pp)
        x, P = update_step(model, xp, Pp, z_t, r_t)
        return (x, P, False), (x, P)

    _, (xs, Ps) = jax.lax.scan(step, (x0, P0, True), (z, received))
    return xs, Ps


def track(cfg: TrackerConfig, model: AxisModel, pos, vel, received) -> Track:
    """Track ONE intruder from its reports.

    pos (T, d) m and vel (T, d) m/s reported; received (T,) bool. The prior is centred
    on the first received report with zero velocity, and the filter works relative to
    that origin so float32 keeps millimetres at tens of kilometres.
    """
    first = jnp.argmax(received)
    origin = jnp.where(jnp.any(received), pos[first], 0.0)
    rel = pos - origin
    z = jnp.stack([rel, vel], axis=-1) if cfg.use_velocity else rel[..., None]  # (T, d, m)
    dim = pos.shape[-1]
    x0 = jnp.zeros((dim, cfg.order))
    P0 = jnp.broadcast_to(prior_cov(cfg), (dim, cfg.order, cfg.order))
    means, covs = jax.vmap(filter_axis, in_axes=(0, 0, 0, 1, None), out_axes=(1, 1))(
        model, x0, P0, z, received
    )
    means = means.at[..., 0].add(origin)
    return Track(mean=means, cov=covs, n_reports=jnp.cumsum(received.astype(jnp.int32)))


@partial(jax.jit, static_argnames=("cfg", "chunk"))
def track_batch(cfg: TrackerConfig, model: AxisModel, pos, vel, received, chunk: int = 256) -> Track:
    """Track a batch: pos, vel (N, ..., T, d), received (N, ..., T) -> Track (N, ..., T, ...).

    The leading axis is processed `chunk` tracks at a time (`lax.map` over chunks of a
    `vmap`), so the filter's working set stays in cache at any batch size.
    """
    n = pos.shape[0]
    lead = pos.shape[1:-2]
    flat = lambda a, tail: a.reshape((-1,) + a.shape[len(a.shape) - tail :])
    pos_f, vel_f, rec_f = flat(pos, 2), flat(vel, 2), flat(received, 1)
    total = pos_f.shape[0]
    chunk = min(chunk, total)
    pad = (-total) % chunk
    padded = [jnp.concatenate([a, jnp.zeros((pad,) + a.shape[1:], a.dtype)]) for a in (pos_f, vel_f, rec_f)]
    chunked = [a.reshape((-1, chunk) + a.shape[1:]) for a in padded]
    one = jax.vmap(lambda p, v, r: track(cfg, model, p, v, r))
    out = jax.lax.map(lambda args: one(*args), chunked)
    unchunk = lambda a: a.reshape((-1,) + a.shape[2:])[:total].reshape((n,) + lead + a.shape[2:])
    return jax.tree_util.tree_map(unchunk, out)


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
    F = model.F[0]
    Fn = jnp.linalg.matrix_power(F, steps)
    return jnp.sum(Fn[0] * track_.mean, axis=-1)

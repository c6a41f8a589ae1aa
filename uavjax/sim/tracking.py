"""Batched linear Kalman filter for intruder tracking (thesis 3.2.1).

Constant-velocity (CV) and constant-acceleration (CA) models in 2-D and 3-D. Process
noise is white acceleration (CV) or white jerk (CA) of spectral density q, independent
per axis, and ADS-B noise is independent per axis (a circular horizontal error, a
separate vertical one). With both block-diagonal by axis, the d-axis filter factors
EXACTLY into d filters of k = 2 (CV) or 3 (CA) states; x and y, with equal noise and
the same reports, even share one covariance. The tests compare with filterpy's full
2d- or 3d-state filter.

Missing reports skip the update (masked update), and so do the reports the innovation
gate rejects (`TrackerConfig.gate`: a χ² test of the position's normalised innovation;
after `gate_reset` rejections in a row, a further report outside the gate restarts the
track from itself). Covariances are symmetric by construction and updated in a
cancellation-free form, so they stay positive definite.
Predictions follow the turn the filtered heading shows over the last
`TrackerConfig.turn_window` s (`turn_rates`, `turn_path`; docs/models.md, "Turn-aware
prediction"). Everything is time-major, (T, ..., d), like `Scenario.intruder`.
Model "imm" (`uavjax.sim.imm`) mixes a CV mode with coordinated turns; `track`,
`axis_models` and `lookahead_position` hand it over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from . import imm
from .linear import (  # noqa: F401  (AxisModel, Track and transition are tracking's API too)
    AxisModel,
    Track,
    _const,
    _diagonal,
    _gain_and_update,
    _lists,
    _predict_cov,
    _predict_mean,
    _update_mean,
    transition,
)

MODELS = ("cv", "ca", "imm")


@dataclass(frozen=True)
class TrackerConfig:
    """Static tracker settings.

    model: "cv", "ca" or "imm" (the interacting multiple model of `uavjax.sim.imm`: a
    constant-velocity mode and coordinated turns at `turn_rates_deg`); accel_psd_h /
    accel_psd_v: process-noise spectral density (m²/s³ for CV and IMM, m²/s⁵ for CA)
    horizontally / vertically; use_velocity: fuse the
    reported velocity too; init_*_sigma: prior standard deviations (m, m/s, m/s²)
    about the first received report; established_after: reports before a track counts;
    gate: the probability with which a report that fits the model passes the innovation
    gate (a χ² test of the position's normalised innovation squared over every axis; the
    reported velocity is not gated: a turn moves it beyond a CV model's expectation long
    before the position; 0: every report is fused); gate_reset: rejections in a row after
    which a further report outside the gate restarts the track from itself (the track
    jumped for good: a single outlier is rejected, a second in a row is the new position);
    turn_window s: predict along a coordinated turn at the turn rate the filtered heading
    shows over the last `turn_window` s (`turn_rates`, `turn_path`; the CA model's
    acceleration is then not extrapolated); 0: predict with the model's own transition.
    IMM only (its forecast is its modes' mixture; `turn_window` does not apply):
    turn_rates_deg °/s, one mode per rate, counter-clockwise seen from above (0: constant
    velocity); mode_stay, the probability per filter step of staying in a mode, the rest
    spread evenly over the others, or switching, the whole matrix row-major (M·M entries,
    π_ij = P(mode j next | mode i now)); mode_accel_psd m²/s³, each mode's horizontal
    process noise (empty: accel_psd_h for every mode); initial_modes, a new track's mode
    probabilities (empty: uniform).
    """

    model: str = "cv"
    accel_psd_h: float = 1.0
    accel_psd_v: float = 0.1
    use_velocity: bool = True
    init_pos_sigma: float = 500.0
    init_vel_sigma: float = 150.0
    init_acc_sigma: float = 5.0
    established_after: int = 3
    gate: float = 0.9999
    gate_reset: int = 1
    turn_window: float = 10.0
    turn_rates_deg: tuple[float, ...] = (0.0, 1.5, -1.5, 3.0, -3.0)
    mode_stay: float = 0.99
    switching: tuple[float, ...] = ()
    mode_accel_psd: tuple[float, ...] = ()
    initial_modes: tuple[float, ...] = ()

    def __post_init__(self):
        if self.model not in MODELS:
            raise ValueError(f"tracking.model: must be one of {MODELS}, got {self.model!r}")
        M = len(self.turn_rates_deg)
        if M < 1:
            raise ValueError("tracking.turn_rates_deg: the IMM needs at least one mode, got ()")
        if not 0 < self.mode_stay <= 1:
            raise ValueError(f"tracking.mode_stay: must be a probability in (0, 1], got {self.mode_stay!r}")
        for name, size in (("switching", M * M), ("mode_accel_psd", M), ("initial_modes", M)):
            v = getattr(self, name)
            if v and len(v) != size:
                raise ValueError(f"tracking.{name}: needs {size} entries for the {M} modes of turn_rates_deg, "
                                 f"got {len(v)}")
            if any(not x >= 0 for x in v):
                raise ValueError(f"tracking.{name}: entries must be >= 0, got {tuple(v)}")
        for name, rows in (("switching", self.switching_rows()), ("initial_modes", (self.initial_modes,))):
            if getattr(self, name) and any(abs(sum(r) - 1) > 1e-9 for r in rows):
                raise ValueError(f"tracking.{name}: each row of probabilities must sum to 1, got {tuple(rows)}")
        if any(not x > 0 for x in self.mode_accel_psd):
            raise ValueError(f"tracking.mode_accel_psd: must be > 0, got {self.mode_accel_psd}")
        if not 0 <= self.gate < 1:
            raise ValueError(f"tracking.gate: must be a probability in [0, 1) (0: no gate), got {self.gate!r}")
        if not self.turn_window >= 0:
            raise ValueError(f"tracking.turn_window: must be >= 0 s (0: no turn), got {self.turn_window!r}")
        if self.gate_reset < 1:
            raise ValueError(f"tracking.gate_reset: must be >= 1, got {self.gate_reset!r}")
        for name in ("accel_psd_h", "accel_psd_v", "init_pos_sigma", "init_vel_sigma", "init_acc_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"tracking.{name}: must be > 0, got {getattr(self, name)}")

    @property
    def order(self) -> int:
        """States per axis k: 2 (p, v) or 3 (p, v, a)."""
        return 3 if self.model == "ca" else 2

    def switching_rows(self) -> tuple[tuple[float, ...], ...]:
        """The IMM's switching matrix π (M, M) as rows."""
        M = len(self.turn_rates_deg)
        if self.switching:
            return tuple(tuple(self.switching[i * M:(i + 1) * M]) for i in range(M))
        if M == 1:
            return ((1.0,),)
        off = (1 - self.mode_stay) / (M - 1)
        return tuple(tuple(self.mode_stay if i == j else off for j in range(M)) for i in range(M))

    def turn_steps(self, dt: float) -> int:
        """The turn window in filter steps of dt s (0: the model's own prediction)."""
        return max(int(round(self.turn_window / dt)), 1) if self.turn_window > 0 else 0

    def gate_threshold(self, dim: int) -> float:
        """The χ² quantile of `gate` with one degree of freedom per axis (inf: no gate)."""
        if self.gate == 0:
            return math.inf
        return chi2_quantile(self.gate, dim)


def chi2_cdf(x: float, dof: int) -> float:
    """P(χ²_dof <= x): the regularised lower incomplete gamma P(dof/2, x/2) by its series."""
    if x <= 0:
        return 0.0
    a, y = dof / 2, x / 2
    term = math.exp(a * math.log(y) - y - math.lgamma(a + 1))
    total, n = term, 1
    while term > 1e-17 * total:
        term *= y / (a + n)
        total, n = total + term, n + 1
    return min(total, 1.0)


def chi2_quantile(p: float, dof: int) -> float:
    """x with P(χ²_dof <= x) = p, by bisection (to 1e-10 relative)."""
    lo, hi = 0.0, 10.0 * dof + 100.0
    while hi - lo > 1e-10 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_cdf(mid, dof) < p else (lo, mid)
    return 0.5 * (lo + hi)


def axis_models(cfg: TrackerConfig, dt: float, pos_sigma, vel_sigma):
    """The tracker's model: the per-axis models stacked over d axes (leading axis d), or
    for model "imm" its `imm.ImmModel`.

    pos_sigma, vel_sigma: (d,) report noise std per axis (m, m/s), from the ADS-B model.
    """
    if cfg.model == "imm":
        return imm.model(cfg, dt, pos_sigma, vel_sigma)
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


def predict_step(model: AxisModel, x, P):
    """x (k,), P (k, k) -> prior one step later."""
    F = _const(model.F)
    xs = _predict_mean(F, _lists(x, 1))
    Ps = _predict_cov(F, _lists(model.Q, 2), _lists(P, 2))
    return jnp.stack(xs, -1), jnp.stack([jnp.stack(r, -1) for r in Ps], -2)


def track(cfg: TrackerConfig, model: AxisModel, pos, vel, received, keep_cov: bool = True) -> Track:
    """Kalman-filter intruder reports, time-major, any batch shape `...` (none for one).

    pos (T, ..., d) m and vel (T, ..., d) m/s reported; received (T, ...) bool. Every
    step predicts, then updates with its report if one was received. The prior, one
    step before step 0, is centred on each track's first received report with zero
    velocity. The filter works relative to the centre of the track's reports, so float32
    keeps about a millimetre at ten kilometres. Without `keep_cov`, Track.cov is None
    (estimates only, faster).

    One `lax.scan` over time; every quantity is a contiguous array over the batch and
    every product elementwise, so XLA fuses each step into a few loops. x and y have
    equal noise and the same reports, and the covariance recursion does not depend on
    the data, so they share one covariance and gain exactly. Model "imm": `imm.track`.
    """
    if cfg.model == "imm":
        return imm.track(cfg, model, pos, vel, received, keep_cov)
    dim, k = pos.shape[-1], cfg.order
    batch = pos.shape[1:-1]
    seen = jnp.any(received, axis=0)[..., None]
    report = lambda t: jnp.where(seen, jnp.take_along_axis(pos, t[None, ..., None], axis=0)[0], 0.0)
    origin = report(jnp.argmax(received, axis=0))  # (..., d) the first report
    last = report(received.shape[0] - 1 - jnp.argmax(received[::-1], axis=0))
    frame = 0.5 * (origin + last)  # the filter's frame: halfway along the track, so |p| stays small
    F = _const(model.F)
    groups = []  # (axes, Q, R) per set of axes sharing a model: horizontal, vertical
    for axes in ([0, 1], [2])[: dim - 1]:
        groups.append((axes, _lists(model.Q[axes[0]], 2), _diagonal(model.R[axes[0]])))
    P0 = _lists(jnp.broadcast_to(prior_cov(cfg), batch + (k, k)), 2)
    zero = jnp.zeros(batch, pos.dtype)
    x0 = [[origin[..., a] - frame[..., a]] + [zero] * (k - 1) for a in range(dim)]

    threshold = cfg.gate_threshold(dim)

    def step(carry, inputs):
        x, P, misses = carry
        p_t, v_t, r_t = inputs
        z = [[p_t[..., a] - frame[..., a]] + ([v_t[..., a]] if cfg.use_velocity else []) for a in range(dim)]
        x_pred = [_predict_mean(F, x[a]) for a in range(dim)]
        P_pred = [_predict_cov(F, Q, P_g) for (_, Q, _), P_g in zip(groups, P)]
        fused = r_t
        if math.isfinite(threshold):  # the position's normalised innovation squared over every axis
            nis = 0.0
            for (axes, _, R), P_g in zip(groups, P_pred):
                for a in axes:
                    nis = nis + (z[a][0] - x_pred[a][0]) ** 2 / (P_g[0][0] + R[0][0])
            outside = nis > threshold
            restart = r_t & outside & (misses >= cfg.gate_reset)  # the track jumped: start again here
            fused = r_t & (~outside | restart)
            x_pred = [[jnp.where(restart, z[a][0] if i == 0 else 0.0, v) for i, v in enumerate(x_pred[a])]
                      for a in range(dim)]
            P_pred = [[[jnp.where(restart, p0, v) for p0, v in zip(r0, r)] for r0, r in zip(P0, P_g)]
                      for P_g in P_pred]
        misses = jnp.where(r_t, jnp.where(fused, 0, misses + 1), misses)
        x_new, P_new, cov_axes = [None] * dim, [], [None] * dim
        for (axes, _, R), P_g in zip(groups, P_pred):
            K, P_g = _gain_and_update(R, P_g, fused)
            P_new.append(P_g)
            for a in axes:
                x_new[a] = _update_mean(x_pred[a], z[a], K)
                cov_axes[a] = P_g
        # written per state as (..., d): stacking over the axes inside the step costs no pass
        states = [jnp.stack([x_new[a][s] for a in range(dim)], -1) for s in range(k)]
        states[0] = states[0] + frame
        cov = None
        if keep_cov:
            cov = jnp.stack([jnp.stack([jnp.stack(row, -1) for row in c], -2) for c in cov_axes], -3)
        return (x_new, P_new, misses), (states, cov, r_t & ~fused)

    P0s = [P0 for _ in groups]
    misses0 = jnp.zeros(batch, jnp.int32)
    _, (states, cov, rejected) = jax.lax.scan(step, (x0, P0s, misses0), (pos, vel, received))
    return Track(position=states[0], velocity=states[1], acceleration=states[2] if k == 3 else None, cov=cov,
                 rejected=rejected)


@partial(jax.jit, static_argnames=("cfg", "keep_cov"))
def track_batch(cfg: TrackerConfig, model: AxisModel, pos, vel, received, keep_cov: bool = True) -> Track:
    """`track`, jit-compiled once per configuration and shape: the entry point for big
    time-major batches, e.g. reports (T, scenarios, intruders, d)."""
    return track(cfg, model, pos, vel, received, keep_cov)


def predict(model: AxisModel, mean, cov, n_steps: int):
    """Prediction over a horizon (the sigma that inflates intruder boxes, thesis 3.34).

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


def lookahead_position(model: AxisModel, track_: Track, steps: int, turn_steps: int = 0) -> jax.Array:
    """Position predicted `steps` ahead from every filtered estimate, p + v τ (+ a τ²/2)
    with τ = steps · dt (row 0 of F^steps), or with `turn_steps` > 0 along the turn of
    `turn_path` at the rate of `turn_rates`; an IMM track's, its modes' mixture
    (`imm.ahead`): (T, ..., d) m."""
    if track_.mode_probability is not None:
        return imm.ahead(model, track_, steps)[0]
    if turn_steps:
        return turn_ahead(track_.position, track_.velocity, turn_rates(track_, turn_steps, model.dt), steps, model.dt)
    tau = steps * model.dt
    ahead = track_.position + tau * track_.velocity
    if track_.acceleration is not None:
        ahead = ahead + 0.5 * tau**2 * track_.acceleration
    return ahead


def turn_rates(track_: Track, window: int, dt: float) -> jax.Array:
    """(T, ...) rad/s, counter-clockwise seen from above: the turn rate of every estimate,
    the angle from the filtered horizontal velocity `window` steps before to now over
    window · dt. Where the heading then was not yet known (its velocity σ above a tenth
    of the speed: the track had not started), or the track is younger than the window,
    the rate is 0 (straight)."""
    if track_.cov is None:
        raise ValueError("turn_rates: the track needs its covariance history (keep_cov=True)")
    v = track_.velocity[..., :2]
    T = v.shape[0]
    lag = min(window, T)  # the first `lag` steps have no heading `window` steps before
    before = jnp.concatenate([jnp.repeat(v[:1], lag, 0), v[: T - lag]])
    sigma = jnp.sqrt(track_.cov[..., 0, 1, 1])  # x and y share one covariance
    sigma_before = jnp.concatenate([jnp.full((lag, *sigma.shape[1:]), jnp.inf, sigma.dtype), sigma[: T - lag]])
    speed_before = jnp.sqrt(jnp.sum(before**2, -1))
    known = sigma_before < 0.1 * speed_before
    cross = before[..., 0] * v[..., 1] - before[..., 1] * v[..., 0]
    dot = jnp.sum(before * v, -1)
    angle = jnp.arctan2(cross, jnp.where(known, dot, 1.0))
    return jnp.where(known, angle, 0.0) / (window * dt)


def turn_path(position, velocity, omega, n_steps: int, dt: float) -> jax.Array:
    """Positions (n_steps + 1, ..., d) m predicted from (..., d) position and velocity along
    a coordinated turn of rate omega (...,) rad/s at constant speed, index 0 the position
    itself; the vertical is linear. The velocity turns by omega τ and the positions
    integrate it with the trapezoid rule on the step grid, as the encounter family flies
    its turning intruders (`scenario.intruder_track`), so a true state and rate give its path."""
    angle = omega * dt * jnp.arange(n_steps + 1).reshape(-1, *([1] * jnp.ndim(omega)))  # (n_steps + 1, ...)
    c, s = jnp.cos(angle), jnp.sin(angle)
    vx, vy = velocity[..., 0], velocity[..., 1]
    vertical = [jnp.broadcast_to(velocity[..., k], angle.shape) for k in range(2, velocity.shape[-1])]
    vel = jnp.stack([c * vx - s * vy, s * vx + c * vy, *vertical], -1)
    steps = 0.5 * dt * (vel[1:] + vel[:-1])
    return position + jnp.concatenate([jnp.zeros_like(vel[:1]), jnp.cumsum(steps, 0)])


def turn_ahead(position, velocity, omega, n_steps: int, dt: float) -> jax.Array:
    """`turn_path(...)[-1]` in closed form (..., d) m, for one look-ahead of many estimates:
    the trapezoid sum of the turning velocity is a geometric series of rotations,
    Σ_{k=0..n} e^{ikθ} - (1 + e^{inθ})/2 with θ = ω dt, and Σ_{k=0..n} e^{ikθ} =
    e^{inθ/2} sin((n+1)θ/2) / sin(θ/2) (n + 1 for θ -> 0)."""
    n, half = n_steps, 0.5 * omega * dt
    small = jnp.abs(half) < 1e-6
    gain = jnp.where(small, n + 1.0, jnp.sin((n + 1) * half) / jnp.where(small, 1.0, jnp.sin(half)))
    re = gain * jnp.cos(n * half) - 0.5 * (1.0 + jnp.cos(2 * n * half))
    im = gain * jnp.sin(n * half) - 0.5 * jnp.sin(2 * n * half)
    vx, vy = velocity[..., 0], velocity[..., 1]
    horizontal = [position[..., 0] + dt * (re * vx - im * vy), position[..., 1] + dt * (im * vx + re * vy)]
    vertical = [position[..., k] + n * dt * velocity[..., k] for k in range(2, position.shape[-1])]
    return jnp.stack(horizontal + vertical, -1)

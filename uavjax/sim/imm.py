"""Interacting multiple model (IMM) tracking of intruders: a constant-velocity mode and
coordinated turns at fixed rates, mixed every step by a Markov chain of mode switches
(Blom & Bar-Shalom 1988; Bar-Shalom, Li & Kirubarajan 2001, §11.6; docs/models.md, "IMM
tracking").

Each mode is a linear Kalman filter (thesis 3.2.1) on the horizontal state [px, py, vx, vy]:
a turn at a FIXED rate ω rotates the velocity by ω dt per step, so every mode stays linear
and exact. Every mode flies the same constant-velocity vertical with the same reports: that
part is one filter, identical in each mode, and its likelihood the same factor in each, so
it is run once (the full-state IMM exactly: the tests compare with filterpy's
`IMMEstimator` on the whole state).

One step (for a batch of tracks, every entry an array over them: see "one step" below):
  interaction   c̄_j = Σ_i π_ij μ_i, x0_j = Σ_i (π_ij μ_i / c̄_j) x_i (and the spread in P0_j);
  prediction    each mode's Kalman prediction from its mixed state;
  gate          the position's normalised innovation against the FUSED prediction;
  update        each mode's Kalman update and likelihood Λ_j; μ_j ∝ c̄_j Λ_j;
  output        the moment-matched fusion Σ_j μ_j x_j, Σ_j μ_j (P_j + (x_j - x)(x_j - x)ᵀ).
A missing (or gated-out) report is predict-only: the interaction and prediction run and
the mode probabilities become the predicted ones, μ = c̄.

The forecast over a look-ahead (`forecast`, `ahead`) is the mixture of the modes' own
predictions, each mode held over the look-ahead and weighted by its probability now: a
turning intruder's forecast follows its turn mode, and the mixture's covariance holds the
modes' spread, so its 2σ box covers the turn and the straight path while the modes are
still undecided.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .linear import (
    AxisModel,
    Track,
    _const,
    _diagonal,
    _gain_and_update,
    _inverse,
    _lists,
    _predict_cov,
    _predict_mean,
    _update_mean,
    transition,
)

LOG_2PI = math.log(2 * math.pi)
BLOCK = 4096  # tracks filtered together: a block's states stay in the CPU's cache


@partial(jax.tree_util.register_dataclass, data_fields=["R", "vertical"],
         meta_fields=["dt", "turn_rates", "accel_psd", "switching", "initial"])
@dataclass(frozen=True)
class ImmModel:
    """The IMM's modes and their reports.

    R: (m,) horizontal report variances [σp², σp²(, σv², σv²)] (m², m²/s²); vertical: the
    1-axis constant-velocity `AxisModel` of the vertical (None in 2-D); dt s; turn_rates:
    (M,) rad/s per mode, counter-clockwise seen from above (0: constant velocity);
    accel_psd: (M,) m²/s³ each mode's horizontal white-acceleration density; switching:
    (M, M) π_ij = P(mode j next step | mode i now), rows summing to 1; initial: (M,) mode
    probabilities of a new track.
    """

    R: jax.Array
    vertical: AxisModel | None
    dt: float
    turn_rates: tuple[float, ...]
    accel_psd: tuple[float, ...]
    switching: tuple[tuple[float, ...], ...]
    initial: tuple[float, ...]

    @property
    def n_modes(self) -> int:
        return len(self.turn_rates)

    @property
    def F(self) -> np.ndarray:
        """(M, 4, 4) the modes' transitions on [px, py, vx, vy]."""
        return np.stack([turn_transition(w, self.dt) for w in self.turn_rates])

    @property
    def Q(self) -> np.ndarray:
        """(M, 4, 4) the modes' process noise: white acceleration per horizontal axis."""
        _, q1 = transition(2, self.dt, 1.0)
        per_axis = np.kron(q1, np.eye(2))  # [px, py, vx, vy] ordering
        return np.stack([q * per_axis for q in self.accel_psd])


def turn_transition(omega: float, dt: float) -> np.ndarray:
    """(4, 4) the coordinated turn at a known rate ω rad/s on [px, py, vx, vy] over dt
    (Bar-Shalom, Li & Kirubarajan eq. 11.7.1-4; constant velocity for ω = 0)."""
    wt = omega * dt
    if abs(wt) < 1e-12:
        s_w, c_w, c, s = dt, 0.0, 1.0, 0.0
    else:
        s_w, c_w, c, s = math.sin(wt) / omega, (1 - math.cos(wt)) / omega, math.cos(wt), math.sin(wt)
    return np.array([[1, 0, s_w, -c_w], [0, 1, c_w, s_w], [0, 0, c, -s], [0, 0, s, c]], float)


def model(cfg, dt: float, pos_sigma, vel_sigma) -> ImmModel:
    """The IMM of `cfg` (a `TrackerConfig` with model "imm") on a filter step of dt s.

    pos_sigma, vel_sigma: (d,) report noise std per axis (m, m/s), from the ADS-B model."""
    pos_sigma, vel_sigma = jnp.asarray(pos_sigma), jnp.asarray(vel_sigma)
    dim = pos_sigma.shape[0]
    var = [pos_sigma[0] ** 2] * 2 + ([vel_sigma[0] ** 2] * 2 if cfg.use_velocity else [])
    vertical = None
    if dim == 3:  # the plain filter's CV axis (`tracking.axis_models`)
        _, q1 = transition(2, dt, 1.0)
        r = [pos_sigma[2] ** 2] + ([vel_sigma[2] ** 2] if cfg.use_velocity else [])
        vertical = AxisModel(Q=jnp.asarray(cfg.accel_psd_v * q1)[None], R=jnp.diag(jnp.stack(r))[None], order=2,
                             dt=float(dt))
    M = len(cfg.turn_rates_deg)
    return ImmModel(
        R=jnp.stack(var), vertical=vertical, dt=float(dt),
        turn_rates=tuple(math.radians(w) for w in cfg.turn_rates_deg),
        accel_psd=tuple(cfg.mode_accel_psd) or (cfg.accel_psd_h,) * M,
        switching=cfg.switching_rows(),
        initial=tuple(cfg.initial_modes) or (1.0 / M,) * M,
    )


# ---------------------------------------------------------------- one step
# The step works on Python lists of per-entry arrays, like `tracking.track`: (B,) over the
# tracks, or (M, B) over the modes and tracks, so every product is one elementwise
# operation along the contiguous track axis (batching one track with vmap would make the
# short mode axis the contiguous one: several times slower), and entries that are
# structurally zero (or the same) in every mode's transition drop out (or become scalars)
# at trace time.


def _per_mode(mats) -> list:
    """(M, k, k) constant matrices as a k x k nested list of entries: 0 where every mode
    has 0, a float where every mode has the same value, else an (M, 1) numpy array (it
    broadcasts over the tracks)."""
    mats = np.asarray(mats)
    out = []
    for i in range(mats.shape[1]):
        row = []
        for j in range(mats.shape[2]):
            v = mats[:, i, j]
            row.append(0 if not v.any() else float(v[0]) if np.all(v == v[0]) else v[:, None])
        out.append(row)
    return out


def _fuse(w, x, P):
    """The moment-matched mixture over the modes (axis 0 of every entry) with weights w
    (M, B): Σ w_i x_i and Σ w_i (P_i + (x_i - x)(x_i - x)ᵀ), upper triangle computed and
    mirrored, so the result is exactly symmetric."""
    n = len(x)
    mean = [jnp.sum(w * x[a], 0) for a in range(n)]
    d = [x[a] - mean[a] for a in range(n)]
    cov = [[None] * n for _ in range(n)]
    for a in range(n):
        for b in range(a, n):
            cov[a][b] = cov[b][a] = jnp.sum(w * (P[a][b] + d[a] * d[b]), 0)
    return mean, cov


def _interact(pi: np.ndarray, mu, x, P):
    """The IMM interaction: the predicted mode probabilities c̄_j = Σ_i π_ij μ_i and each
    mode's mixed start, the mixture with weights π_ij μ_i / c̄_j of the modes' estimates.
    The weighted sums are one product of the constant π with the modes' first and second
    moments (taken about the fused mean, so that float32 loses nothing to cancellation)."""
    n = len(x)
    cbar = jnp.einsum("ij,ib->jb", pi, mu)
    mean = [jnp.sum(mu * x[a], 0) for a in range(n)]
    d = [x[a] - mean[a] for a in range(n)]
    upper = [(a, b) for a in range(n) for b in range(a, n)]
    moments = jnp.stack([mu * v for v in d + [P[a][b] + d[a] * d[b] for a, b in upper]], 1)  # (M, K, B)
    M, K, B = moments.shape
    mixed = (pi.T @ moments.reshape(M, K * B)).reshape(M, K, B).swapaxes(0, 1) / cbar[None]  # one GEMM
    x0 = [mixed[a] + mean[a] for a in range(n)]
    P0 = [[None] * n for _ in range(n)]
    for k, (a, b) in enumerate(upper):
        P0[a][b] = P0[b][a] = mixed[n + k] - mixed[a] * mixed[b]
    return cbar, x0, P0


def _log_likelihood(P, R, innovation):
    """log N(y; 0, S) with S = H P Hᵀ + R, H the first m states, R diagonal (m,)."""
    m = len(innovation)
    S = [[P[i][j] + (R[i] if i == j else 0) for j in range(m)] for i in range(m)]
    S_inv, det = _inverse(S), _det(S)
    quad = sum(innovation[i] * S_inv[i][j] * innovation[j] for i in range(m) for j in range(m))
    return -0.5 * (quad + jnp.log(det) + m * LOG_2PI)


def _det(s):
    """Determinant of a 1x1, 2x2 or 4x4 SPD matrix (4x4 by its 2x2 Schur complement)."""
    if len(s) == 1:
        return s[0][0]
    if len(s) == 2:
        return s[0][0] * s[1][1] - s[0][1] * s[1][0]
    A = [row[:2] for row in s[:2]]
    B = [row[2:] for row in s[:2]]
    A_inv = _inverse(A)
    schur = [[s[2 + i][2 + j] - sum(B[k][i] * A_inv[k][l] * B[l][j] for k in range(2) for l in range(2))
              for j in range(2)] for i in range(2)]
    return _det(A) * _det(schur)


def _step(cfg, model: ImmModel, threshold: float, prior, state, report):
    """One IMM step of B tracks. state: (the modes' x (4 entries) and P (4 x 4 entries),
    each entry (M, B), μ (M, B), the vertical (x (2 entries), P (2 x 2 entries), each (B,))
    or None, misses (B,)); report: (z horizontal (m entries), z vertical (2) or None, each
    (B,), received (B,)). Returns the new state and (fused
    x, fused P, the vertical, μ, the fused-report flag). `prior`: the state a restarted
    track takes, as a function of the report."""
    (x, P), mu, vert, misses = state
    z_h, z_v, received = report
    pi = np.asarray(model.switching)
    F, Q = _per_mode(model.F), _per_mode(model.Q)

    # interaction: the predicted mode probabilities c̄ and each mode's mixed start
    cbar, x, P = _interact(pi, mu, x, P)
    x, P = _predict_mean(F, x), _predict_cov(F, Q, P)
    if vert is not None:
        Fv = _const(model.vertical.F)
        vert = (_predict_mean(Fv, vert[0]), _predict_cov(Fv, _lists(model.vertical.Q[0], 2), vert[1]))

    fused = received
    if math.isfinite(threshold):  # the fused prediction's position innovation, every axis
        x_f, P_f = _fuse(cbar, x[:2], [r[:2] for r in P[:2]])
        y = [z_h[a] - x_f[a] for a in range(2)]
        S_inv = _inverse([[P_f[i][j] + (model.R[i] if i == j else 0) for j in range(2)] for i in range(2)])
        nis = sum(y[i] * S_inv[i][j] * y[j] for i in range(2) for j in range(2))
        if vert is not None:
            nis = nis + (z_v[0] - vert[0][0]) ** 2 / (vert[1][0][0] + model.vertical.R[0, 0, 0])
        outside = nis > threshold
        restart = received & outside & (misses >= cfg.gate_reset)  # the track jumped: start again here
        fused = received & (~outside | restart)
        pick = lambda new, old: jax.tree_util.tree_map(lambda a, b: jnp.where(restart, a, b), new, old)
        (x, P), cbar, vert = pick(prior(z_h, z_v), ((x, P), cbar, vert))
    misses = jnp.where(received, jnp.where(fused, 0, misses + 1), misses)

    R = model.R
    m = len(z_h)
    log_w = jnp.log(cbar) + _log_likelihood(P, R, [z_h[a] - x[a] for a in range(m)])
    K, P = _gain_and_update([[R[i] if i == j else 0 for j in range(m)] for i in range(m)], P, fused)
    x = _update_mean(x, z_h, K)
    w = jnp.exp(log_w - jnp.max(log_w, 0))
    mu = jnp.where(fused, w / jnp.sum(w, 0), cbar)
    if vert is not None:
        Kv, Pv = _gain_and_update(_diagonal(model.vertical.R[0]), vert[1], fused)
        vert = (_update_mean(vert[0], z_v, Kv), Pv)
    x_f, P_f = _fuse(mu, x, P)
    return ((x, P), mu, vert, misses), (x_f, P_f, vert, mu, fused)


def _track_flat(cfg, model: ImmModel, pos, vel, received, keep_cov: bool):
    """IMM-filter B tracks' reports: pos, vel (T, B, d), received (T, B) bool. Same prior
    and frame conventions as `tracking.track`. Every entry is an array over the tracks (B,),
    or over the modes and tracks (M, B): the tracks are the contiguous axis, so every
    operation, the sums over the modes included, runs along them."""
    T, B, dim = pos.shape
    seen = jnp.any(received, axis=0)[:, None]
    at = lambda t: jnp.where(seen, jnp.take_along_axis(pos, t[None, :, None], axis=0)[0], 0.0)
    origin = at(jnp.argmax(received, axis=0))  # (B, d) the first report
    frame = 0.5 * (origin + at(T - 1 - jnp.argmax(received[::-1], axis=0)))  # small |p|: float32 keeps mm
    frame = [frame[:, a] for a in range(dim)]
    P0 = [[cfg.init_pos_sigma**2, 0.0], [0.0, cfg.init_vel_sigma**2]]  # `prior_cov` per axis: [p, v]
    # [px, py, vx, vy]: the per-axis prior with no correlation between the axes
    P0h = [[P0[i // 2][j // 2] if i % 2 == j % 2 else 0.0 for j in range(4)] for i in range(4)]
    M = model.n_modes
    use_v = cfg.use_velocity
    ones, zero = jnp.ones((M, B), pos.dtype), jnp.zeros(B, pos.dtype)

    def prior(z_h, z_v):
        modes = ([z_h[0] * ones, z_h[1] * ones, 0 * ones, 0 * ones], [[v * ones for v in r] for r in P0h])
        v = ([z_v[0], zero], [[v + zero for v in r] for r in P0]) if dim == 3 else None
        return modes, jnp.asarray(model.initial, pos.dtype)[:, None] * ones, v

    def split(p, v):
        z_h = [p[:, 0] - frame[0], p[:, 1] - frame[1]] + ([v[:, 0], v[:, 1]] if use_v else [])
        z_v = [p[:, 2] - frame[2]] + ([v[:, 2]] if use_v else []) if dim == 3 else None
        return z_h, z_v

    state0 = (*prior(*split(origin, jnp.zeros((B, dim), pos.dtype))), jnp.zeros(B, jnp.int32))
    threshold = cfg.gate_threshold(dim)

    def step(state, inputs):
        p, v, r = inputs
        z_h, z_v = split(p, v)
        state, (x, P, vert, mu, fused) = _step(cfg, model, threshold, prior, state, (z_h, z_v, r))
        x_m, P_m = state[0]
        position = jnp.stack([x[0] + frame[0], x[1] + frame[1]] + ([vert[0][0] + frame[2]] if dim == 3 else []), -1)
        velocity = jnp.stack([x[2], x[3]] + ([vert[0][1]] if dim == 3 else []), -1)
        out = dict(position=position, velocity=velocity, mode_probability=mu.T, rejected=r & ~fused)
        if keep_cov:
            pair = lambda c, i, j: jnp.stack([jnp.stack([c[i][i], c[i][j]], -1), jnp.stack([c[j][i], c[j][j]], -1)], -2)
            out["cov"] = jnp.stack([pair(P, 0, 2), pair(P, 1, 3)] + ([pair(vert[1], 0, 1)] if dim == 3 else []), -3)
            shift = [frame[0], frame[1], zero, zero]
            out["mode_mean"] = jnp.stack([x_m[a] + shift[a] for a in range(4)], -1).swapaxes(0, 1)  # (B, M, 4)
            out["mode_cov"] = jnp.stack([jnp.stack(r, -1) for r in P_m], -2).swapaxes(0, 1)  # (B, M, 4, 4)
        return state, out

    _, out = jax.lax.scan(step, state0, (pos, vel, received))
    return out


def track(cfg, model: ImmModel, pos, vel, received, keep_cov: bool = True) -> Track:
    """IMM-filter intruder reports, time-major like `tracking.track`: pos (T, ..., d) m, vel
    (T, ..., d) m/s, received (T, ...) bool, any batch shape `...` (none for one track).
    Track.mode_probability (T, ..., M) is each step's posterior; with `keep_cov`, Track.cov
    (T, ..., d, 2, 2) is the fused per-axis covariance and mode_mean (T, ..., M, 4) /
    mode_cov (T, ..., M, 4, 4) the modes' horizontal estimates, which `forecast` and
    `ahead` predict from."""
    T, batch = pos.shape[0], pos.shape[1:-1]
    B = math.prod(batch)
    if B <= BLOCK:
        flat = lambda a: a.reshape(T, B, *a.shape[1 + len(batch):])
        out = _track_flat(cfg, model, flat(pos), flat(vel), flat(received), keep_cov)
        return Track(**{k: v.reshape(T, *batch, *v.shape[2:]) for k, v in out.items()})
    blocks = -(-B // BLOCK)
    size = -(-B // blocks)  # tracks per block: the batch in the fewest blocks of at most BLOCK

    def blocked(a):  # (T, ..., tail) -> (blocks, T, size, tail), padded with copies of track 0
        a = a.reshape(T, B, *a.shape[1 + len(batch):])
        a = jnp.concatenate([a, jnp.repeat(a[:, :1], blocks * size - B, 1)], 1)
        return jnp.moveaxis(a.reshape(T, blocks, size, *a.shape[2:]), 1, 0)

    one = lambda p, v, r: _track_flat(cfg, model, p, v, r, keep_cov)
    out = jax.lax.map(lambda a: one(*a), (blocked(pos), blocked(vel), blocked(received)))
    unblock = lambda v: jnp.moveaxis(v, 0, 1).reshape(T, blocks * size, *v.shape[3:])[:, :B].reshape(
        T, *batch, *v.shape[3:])
    return Track(**{k: unblock(v) for k, v in out.items()})


# ---------------------------------------------------------------- the look-ahead mixture


def _held(F: np.ndarray, Q, n_steps: int):
    """For n = 0..n_steps: F^n and Σ_{k<n} F^k Q F^kᵀ, (n_steps+1, ..., k, k) each, for
    constant transitions F (..., k, k) and noise Q (same shape; it may be traced)."""
    powers = [np.broadcast_to(np.eye(F.shape[-1]), F.shape)]
    for _ in range(n_steps):
        powers.append(F @ powers[-1])
    powers = np.stack(powers)
    terms = jnp.einsum("n...ij,...jl,n...ml->n...im", powers[:-1], Q, powers[:-1])
    return powers, jnp.concatenate([jnp.zeros((1, *F.shape), terms.dtype), jnp.cumsum(terms, 0)])


def _mixture(track_: Track, A, N):
    """The forecast mixture from every estimate of `track_` with mode transitions A and
    accumulated noise N ((..., M, 4, 4), broadcasting): the horizontal mean (..., 2) and
    per-axis variance (..., 2) of the position."""
    mu = track_.mode_probability
    mean = jnp.einsum("...mij,...mj->...mi", A, track_.mode_mean)[..., :2]
    cov = jnp.einsum("...mij,...mjk,...mlk->...mil", A[..., :2, :], track_.mode_cov, A[..., :2, :]) + N[..., :2, :2]
    centre = jnp.einsum("...m,...mi->...i", mu, mean)
    spread = mean - centre[..., None, :]
    var = jnp.einsum("...m,...mi->...i", mu, jnp.diagonal(cov, axis1=-2, axis2=-1) + spread**2)
    return centre, var


def _vertical(track_: Track, A, N):
    """The vertical forecast with transitions A and noise N ((..., 2, 2), broadcasting):
    position (...,) and variance (...,)."""
    p, v, c = track_.position[..., 2], track_.velocity[..., 2], track_.cov[..., 2, :, :]
    a, b = A[..., 0, 0], A[..., 0, 1]
    var = a**2 * c[..., 0, 0] + 2 * a * b * c[..., 0, 1] + b**2 * c[..., 1, 1] + N[..., 0, 0]
    return a * p + b * v, var


def _forecast(model: ImmModel, track_: Track, n_steps: int, path: bool):
    """The forecast mixture of `track_`'s estimates, centres and per-axis σ (..., d) m:
    `n_steps` ahead, or with `path` at every look-ahead 0..n_steps on a new leading axis
    (`track_` then has a leading axis of 1 to broadcast over it)."""
    pick = (lambda a: a[:, None]) if path else (lambda a: a[-1])
    A, N = _held(model.F, model.Q, n_steps)
    centre, var = _mixture(track_, pick(A), pick(N))
    if model.vertical is not None:
        Av, Nv = _held(transition(2, model.dt, 1.0)[0], model.vertical.Q[0], n_steps)
        z, var_z = _vertical(track_, pick(Av), pick(Nv))
        centre, var = jnp.concatenate([centre, z[..., None]], -1), jnp.concatenate([var, var_z[..., None]], -1)
    return centre, jnp.sqrt(var)


def ahead(model: ImmModel, track_: Track, n_steps: int):
    """The forecast `n_steps` ahead from EVERY estimate of `track_`: position (T, ..., d) m
    and its standard deviation per axis (T, ..., d) m (the mixture's, the modes' spread
    included)."""
    if track_.mode_cov is None:
        raise ValueError("imm.ahead: the track needs its mode history (keep_cov=True)")
    return _forecast(model, track_, n_steps, path=False)


def forecast(model: ImmModel, track_: Track, step, n_steps: int):
    """The forecast from the estimate at `step` (may be traced) over 0..n_steps steps ahead:
    centres (I, n_steps + 1, d) m and standard deviations per axis (same shape) m, from a
    track (T, I, ...) of one scenario."""
    if track_.mode_cov is None:
        raise ValueError("imm.forecast: the track needs its mode history (keep_cov=True)")
    at = jax.tree_util.tree_map(lambda a: a[step][None], track_)  # (1, I, ...): broadcast over the look-ahead
    centre, sigma = _forecast(model, at, n_steps, path=True)  # (n+1, I, d)
    return jnp.swapaxes(centre, 0, 1), jnp.swapaxes(sigma, 0, 1)

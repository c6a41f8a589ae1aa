"""Conflict detection over a whole recording: every pair of aircraft at every step.

The recording's tracks are resampled onto one time grid (`adsb.resample`: linear, invalid
outside a track's span and across gaps over 30 s). At each step and for each pair:
- loss of separation (LoS): horizontal distance < `horizontal` and vertical < `vertical`
  (defaults 5 NM / 1,000 ft, the en-route minima; the UAV ones are in `SafetyConfig`);
- DO-365 loss of well clear (`safety.well_clear_violation`);
- a state-based predicted conflict, the test of BlueSky's `StateBased` detection: with
  straight-line motion, the horizontal and the vertical intrusion intervals overlap
  within [0, lookahead] s (horizontal: the pair's closest point of approach is inside
  the horizontal minimum; vertical: |Δz + Δv_z t| < vertical).
Pairs go by blocks of `block` x `block` aircraft, each block one compiled call over all
steps that returns per pair only its summary (steps in LoS, first and last of them, the
smallest horizontal distance while vertically within the minimum and when it came), so
memory stays bounded for 10,000 aircraft.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .adsb import FT
from .recording import Recording, resample
from .safety import SafetyConfig, well_clear_violation

NM = 1852.0


@dataclass(frozen=True)
class TrafficConfig:
    """dt: s between steps; horizontal, vertical: separation minima (m); lookahead: s of the
    state-based conflict test; block: aircraft per block of pairs."""

    dt: float = 1.0
    horizontal: float = 5 * NM
    vertical: float = 1000 * FT
    lookahead: float = 300.0
    block: int = 256

    def __post_init__(self):
        for name in ("dt", "horizontal", "vertical", "lookahead"):
            if not getattr(self, name) > 0:
                raise ValueError(f"traffic.{name}: must be > 0, got {getattr(self, name)!r}")
        if self.block < 1:
            raise ValueError(f"traffic.block: must be >= 1, got {self.block!r}")


@dataclass(frozen=True)
class TrafficStates:
    """times: (T,) s; pos: (T, N, 3) m east, north, altitude; vel: (T, N, 3) m/s east,
    north, up; valid: (T, N) bool; icao24: (N,)."""

    times: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    icao24: tuple


def states(recording: Recording, dt: float = 1.0) -> TrafficStates:
    """Every track of the recording on one grid of `dt` s: east, north of the local ENU
    frame and the ALTITUDE (not ENU up: 100 km from the reference the tangent plane lies
    780 m under the ellipsoid, and two aircraft 5 NM apart there differ by 145 m in up at
    the same altitude, half the vertical minimum)."""
    import pymap3d

    end = max(float(t.time[-1]) for t in recording.tracks)
    times = np.arange(0.0, end + 1e-9, dt)
    parts = [resample(t, times) for t in recording.tracks]
    truth = np.stack([p[0] for p in parts], axis=1)  # (T, N, 6)
    valid = np.stack([p[1] for p in parts], axis=1)
    pos = truth[..., :3].copy()
    pos[..., 2] = pymap3d.enu2geodetic(pos[..., 0], pos[..., 1], pos[..., 2], *recording.reference)[2]
    return TrafficStates(times, pos, truth[..., 3:], valid, tuple(t.icao24 for t in recording.tracks))


def pair_step(cfg: TrafficConfig, pa, va, pb, vb):
    """One step, pairs (A, B) by broadcasting (pa (A, 1, 3), pb (1, B, 3)): horizontal and
    vertical distance, LoS, well-clear loss, state-based conflict."""
    d = pb - pa
    v = vb - va
    horizontal = jnp.sqrt(jnp.sum(d[..., :2] ** 2, -1))
    vertical = jnp.abs(d[..., 2])
    los = (horizontal < cfg.horizontal) & (vertical < cfg.vertical)
    wcv = well_clear_violation(d[..., :2], v[..., :2], vertical, SafetyConfig())
    # BlueSky StateBased: horizontal intrusion interval around t_cpa, vertical interval, overlap
    vv = jnp.sum(v[..., :2] ** 2, -1)
    safe_vv = jnp.where(vv > 1e-12, vv, 1.0)
    tcpa = -jnp.sum(d[..., :2] * v[..., :2], -1) / safe_vv
    dcpa2 = jnp.maximum(jnp.sum(d[..., :2] ** 2, -1) - tcpa**2 * vv, 0.0)
    half = jnp.sqrt(jnp.maximum(cfg.horizontal**2 - dcpa2, 0.0) / safe_vv)
    moving = vv > 1e-12
    t_in_h = jnp.where(moving, tcpa - half, jnp.where(horizontal < cfg.horizontal, -jnp.inf, jnp.inf))
    t_out_h = jnp.where(moving, tcpa + half, jnp.where(horizontal < cfg.horizontal, jnp.inf, -jnp.inf))
    vz = v[..., 2]
    safe_vz = jnp.where(jnp.abs(vz) > 1e-9, vz, 1.0)
    t1, t2 = (-d[..., 2] - cfg.vertical) / safe_vz, (-d[..., 2] + cfg.vertical) / safe_vz
    climbing = jnp.abs(vz) > 1e-9
    t_in_v = jnp.where(climbing, jnp.minimum(t1, t2), jnp.where(vertical < cfg.vertical, -jnp.inf, jnp.inf))
    t_out_v = jnp.where(climbing, jnp.maximum(t1, t2), jnp.where(vertical < cfg.vertical, jnp.inf, -jnp.inf))
    t_in, t_out = jnp.maximum(t_in_h, t_in_v), jnp.minimum(t_out_h, t_out_v)
    conflict = (dcpa2 < cfg.horizontal**2) & (t_in < t_out) & (t_in < cfg.lookahead) & (t_out > 0)
    return horizontal, vertical, los, wcv, conflict | los


@partial(jax.jit, static_argnames=("cfg",))
def block_summary(cfg: TrafficConfig, index_a, index_b, pos_a, vel_a, valid_a, pos_b, vel_b, valid_b):
    """Per pair of the block (A, B) over all steps: steps in LoS, in loss of well clear and
    in predicted conflict; first and last LoS step (-1: none); the smallest horizontal
    distance while vertically within the minimum (inf: never) and its step. Only pairs
    index_a < index_b count (each unordered pair once). Inputs (A,), (B,), (T, A, 3) ...
    (T, B); outputs (A, B) each, plus LoS pairs per step (T,)."""
    ordered = index_a[:, None] < index_b[None]
    n_steps = pos_a.shape[0]

    def step(carry, inputs):
        los_n, wcv_n, conf_n, first, last, best, when = carry
        t, pa, va, oka, pb, vb, okb = inputs
        h, vert, los, wcv, conflict = pair_step(cfg, pa[:, None], va[:, None], pb[None], vb[None])
        ok = oka[:, None] & okb[None] & ordered
        los, wcv, conflict = los & ok, wcv & ok, conflict & ok
        close = jnp.where(ok & (vert < cfg.vertical), h, jnp.inf)
        better = close < best
        carry = (los_n + los, wcv_n + wcv, conf_n + conflict, jnp.where(los & (first < 0), t, first),
                 jnp.where(los, t, last), jnp.where(better, close, best), jnp.where(better, t, when))
        return carry, jnp.sum(los)

    shape = (pos_a.shape[1], pos_b.shape[1])
    zeros = jnp.zeros(shape, jnp.int32)
    init = (zeros, zeros, zeros, zeros - 1, zeros - 1, jnp.full(shape, jnp.inf, pos_a.dtype), zeros - 1)
    steps = jnp.arange(n_steps, dtype=jnp.int32)
    carry, per_step = jax.lax.scan(step, init, (steps, pos_a, vel_a, valid_a, pos_b, vel_b, valid_b))
    return carry, per_step


def detect(s: TrafficStates, cfg: TrafficConfig, progress=lambda done, total: None) -> tuple[list[dict], np.ndarray]:
    """(one row per pair that lost separation, was in predicted conflict or lost well
    clear; LoS pairs per step (T,)). Pairs i < j, by blocks; `progress(done, total)`."""
    n, b = s.pos.shape[1], cfg.block
    starts = list(range(0, n, b))
    jobs = [(i, j) for i in starts for j in starts if j >= i]
    pad = lambda a, lo: np.concatenate([a[:, lo:lo + b], np.zeros((a.shape[0], b - min(b, a.shape[1] - lo))
                                                                     + a.shape[2:], a.dtype)], axis=1)
    rows, per_step = [], np.zeros(len(s.times), np.int64)
    for done, (i, j) in enumerate(jobs):
        args = [pad(x, lo) for lo in (i, j) for x in (s.pos, s.vel, s.valid)]  # padding: never valid
        a_idx, b_idx = np.arange(i, i + b)[:, None], np.arange(j, j + b)[None, :]
        (los_n, wcv_n, conf_n, first, last, best, when), los_t = jax.device_get(
            block_summary(cfg, a_idx[:, 0], b_idx[0], *args))
        keep = (los_n > 0) | (conf_n > 0) | (wcv_n > 0)
        per_step += los_t
        for a, c in zip(*np.nonzero(keep)):
            ia, ib = int(a_idx[a, 0]), int(b_idx[0, c])
            rows.append({
                "aircraft_a": s.icao24[ia], "aircraft_b": s.icao24[ib],
                "los_s": float(los_n[a, c] * cfg.dt),
                "los_start_s": float(s.times[first[a, c]]) if first[a, c] >= 0 else None,
                "los_end_s": float(s.times[last[a, c]]) if last[a, c] >= 0 else None,
                "min_horizontal_m": float(best[a, c]) if np.isfinite(best[a, c]) else None,
                "closest_at_s": float(s.times[when[a, c]]) if when[a, c] >= 0 else None,
                "well_clear_loss_s": float(wcv_n[a, c] * cfg.dt),
                "conflict_s": float(conf_n[a, c] * cfg.dt),
            })
        progress(done + 1, len(jobs))
    return rows, per_step

"""Conflict detection over a whole recording: every pair of aircraft at every step.

The recording's flights are resampled onto one time grid (`recording.resample`: linear,
invalid outside a flight's span and across gaps over 30 s). At each step and for each pair:
- loss of separation (LoS): horizontal distance < `horizontal` and vertical < `vertical`
  (defaults 5 NM / 1,000 ft, the en-route minima; the UAV ones are in `SafetyConfig`);
- DO-365 loss of well clear (`safety.well_clear_violation`);
- a state-based predicted conflict, the test of BlueSky's `StateBased` detection: with
  straight-line motion, the horizontal and the vertical intrusion intervals overlap
  within [0, lookahead] s (horizontal: the pair's closest point of approach is inside
  the horizontal minimum; vertical: |Δz + Δv_z t| < vertical).
The recording goes by blocks of `time_block` s, and within each block its pairs by blocks
of `block` x `block` flights, each one compiled call over the block's steps that returns
per pair only its summary (steps in LoS, first and last of them, the smallest horizontal
distance while vertically within the minimum and when it came); the summaries of a pair
of aircraft are merged over the blocks. Memory stays bounded for days of 10,000 aircraft:
it grows with the flights in the air at once, not with the recording's span.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .adsb import FT
from .recording import RecordedTrack, Recording, resample
from .safety import SafetyConfig, well_clear_violation

NM = 1852.0


@dataclass(frozen=True)
class TrafficConfig:
    """dt: s between steps; horizontal, vertical: separation minima (m); lookahead: s of the
    state-based conflict test; block: flights per block of pairs; time_block: s of the
    recording's grid held at once."""

    dt: float = 1.0
    horizontal: float = 5 * NM
    vertical: float = 1000 * FT
    lookahead: float = 300.0
    block: int = 256
    time_block: float = 1800.0

    def __post_init__(self):
        for name in ("dt", "horizontal", "vertical", "lookahead", "time_block"):
            if not getattr(self, name) > 0:
                raise ValueError(f"traffic.{name}: must be > 0, got {getattr(self, name)!r}")
        if self.block < 1:
            raise ValueError(f"traffic.block: must be >= 1, got {self.block!r}")


@dataclass(frozen=True)
class TrafficStates:
    """times: (T,) s; pos: (T, N, 3) m east, north, altitude; vel: (T, N, 3) m/s east,
    north, up; valid: (T, N) bool; icao24: (N,); aircraft: (N,) int, each column's index
    into `Recording.names` (a column is a flight)."""

    times: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    valid: np.ndarray
    icao24: tuple
    aircraft: np.ndarray


def grid_steps(recording: Recording, dt: float) -> int:
    """Steps of `dt` s from the recording's first report to its last."""
    return int(np.floor(recording.time.max() / dt + 1e-9)) + 1


def states(recording: Recording, dt: float = 1.0, steps: tuple[int, int] | None = None,
           enu: np.ndarray | None = None) -> TrafficStates:
    """The flights of the recording on steps [lo, hi) of one grid of `dt` s (default: the
    whole recording), the flights outside them left out: east, north of the local ENU frame
    and the ALTITUDE (not ENU up: 100 km from the reference the tangent plane lies 780 m
    under the ellipsoid, and two aircraft 5 NM apart there differ by 145 m in up at the same
    altitude, half the vertical minimum). `enu`: `recording.enu()`, when the caller has it."""
    lo, hi = steps if steps is not None else (0, grid_steps(recording, dt))
    times = np.arange(lo, hi) * dt
    if enu is None:
        enu = recording.enu()
    first, last = recording.time[recording.flight[:-1]], recording.time[recording.flight[1:] - 1]
    inside = np.flatnonzero((last >= times[0]) & (first <= times[-1]))
    parts = []
    for k in inside:
        rows = slice(recording.flight[k], recording.flight[k + 1])
        position = np.c_[enu[rows, :2], recording.altitude[rows]]
        parts.append(resample(RecordedTrack("", recording.time[rows], position, recording.vel[rows]), times))
    truth = np.stack([p[0] for p in parts], axis=1) if parts else np.zeros((len(times), 0, 6))
    valid = np.stack([p[1] for p in parts], axis=1) if parts else np.zeros((len(times), 0), bool)
    return TrafficStates(times, truth[..., :3], truth[..., 3:], valid, tuple(recording.icao24(k) for k in inside),
                         recording.aircraft[inside])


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


def detect(source: Recording | TrafficStates, cfg: TrafficConfig, progress=lambda done, total: None,
           enu: np.ndarray | None = None) -> tuple[list[dict], np.ndarray]:
    """(one row per pair of aircraft that lost separation, was in predicted conflict or
    lost well clear, in the order of the aircraft; LoS pairs per step (T,)). A recording
    goes by blocks of time and of flights (module docstring), states on one grid (their
    columns the aircraft) by blocks of flights; `progress(done, total)` in blocks of time;
    `enu`: the recording's `enu()`, when the caller has it."""
    if isinstance(source, TrafficStates):
        n_steps = span = len(source.times)
        names, blocks = source.icao24, [(0, lambda: source)]
    else:
        n_steps = grid_steps(source, cfg.dt)
        span = max(1, int(round(cfg.time_block / cfg.dt)))
        enu = source.enu() if enu is None else enu
        names = source.names
        blocks = [(lo, lambda lo=lo: states(source, cfg.dt, (lo, min(lo + span, n_steps)), enu))
                  for lo in range(0, n_steps, span)]
    b, n_aircraft = cfg.block, len(names)
    merged: dict[tuple[int, int], list] = {}
    # the closest approach of every pair that was ever vertically within the minimum, as
    # (pair code ka * A + kb, distance, step): a pair's may lie in a block where it had no
    # conflict
    closest = (np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64))
    per_step = np.zeros(n_steps, np.int64)
    for done, (lo, block_states) in enumerate(blocks):
        s = block_states()
        n, t = s.pos.shape[1], len(s.times)
        starts = list(range(0, n, b))
        found = [closest]
        # every block of time padded to `span` steps and of flights to `b`, never valid: one compile
        pad = lambda a, at: np.pad(a[:, at:at + b], [(0, span - t), (0, b - min(b, n - at))] + [(0, 0)] * (a.ndim - 2))
        for i in starts:
            for j in (j for j in starts if j >= i):
                idx_a, idx_b = (np.pad(s.aircraft[at:at + b], (0, b - min(b, n - at)), constant_values=-1 - k)
                                for k, at in ((0, i), (1, j)))
                args = [pad(x, at) for at in (i, j) for x in (s.pos, s.vel, s.valid)]
                (los_n, wcv_n, conf_n, first, last, best, when), los_t = jax.device_get(
                    block_summary(cfg, idx_a, idx_b, *args))
                per_step[lo:lo + t] += los_t[:t]
                near = np.nonzero(np.isfinite(best))
                found.append((idx_a[near[0]] * n_aircraft + idx_b[near[1]], best[near], lo + when[near]))
                for a, c in zip(*np.nonzero((los_n > 0) | (conf_n > 0) | (wcv_n > 0))):
                    key = (int(idx_a[a]), int(idx_b[c]))
                    m = merged.setdefault(key, [0, 0, 0, -1, -1, np.inf, -1, None])  # best: `closest`
                    m[0] += int(los_n[a, c])
                    m[1] += int(wcv_n[a, c])
                    m[2] += int(conf_n[a, c])
                    if first[a, c] >= 0:
                        if m[3] < 0:
                            m[3], m[7] = lo + int(first[a, c]), float(s.pos[first[a, c], i + a, 2])
                        m[4] = lo + int(last[a, c])
        code, dist, step = (np.concatenate(x) for x in zip(*found))
        order = np.lexsort((step, dist, code))  # per pair the nearest, the first of equals
        keep = order[np.r_[True, code[order][1:] != code[order][:-1]]]
        closest = code[keep], dist[keep], step[keep]
        progress(done + 1, len(blocks))
    for (ka, kb), m in merged.items():
        at_ = np.searchsorted(closest[0], ka * n_aircraft + kb)
        if at_ < len(closest[0]) and closest[0][at_] == ka * n_aircraft + kb:
            m[5], m[6] = float(closest[1][at_]), int(closest[2][at_])
    at = lambda step: float(step * cfg.dt) if step >= 0 else None
    rows = [{"aircraft_a": names[ka], "aircraft_b": names[kb], "los_s": float(m[0] * cfg.dt),
             "los_start_s": at(m[3]), "los_end_s": at(m[4]),
             "min_horizontal_m": m[5] if np.isfinite(m[5]) else None, "closest_at_s": at(m[6]),
             "well_clear_loss_s": float(m[1] * cfg.dt), "conflict_s": float(m[2] * cfg.dt), "los_altitude_m": m[7]}
            for (ka, kb), m in sorted(merged.items())]
    return rows, per_step

"""The path smoother (thesis 3.2.9): a C1 cubic Bézier arc at every interior
waypoint, straight lines between the arcs.

At waypoint W with unit vectors u1 (towards the previous waypoint) and u2 (towards the
next) the arc has control points P0 = W + d u1, P1 = W + d u1 / 2, P2 = W + d u2 / 2,
P3 = W + d u2: it leaves the incoming line at P0 and joins the outgoing one at P3 along
both lines (C1). The arc is W + d·S(u) for a shape S fixed by u1, u2, so its curvature is
κ_S(u) / d: the smallest d that meets the turn limit κ_max = a_max / v² (v: the speed on
the two segments) is max κ_S / κ_max, which keeps the smoothed path closest to the
verified waypoints. (The usual reading, "shrink d until the curvature meets the limit": the
curvature only falls as d grows, so we take that smallest admissible d.) d is capped at
half of each adjacent segment so arcs never overlap; a corner whose cap binds is reported
(`capped`): there the limit cannot be met by this smoother.

Time along the smoothed path follows the flown schedule: segment k is flown from t = k to
k + 1 at constant speed, and a point x m along the original polyline maps to the arc (or
line) point at the same x, so the endpoints and the timing of every straight part are
exact. One path here; `jax.vmap` batches UAVs.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

_U = jnp.linspace(0.0, 1.0, 1025)  # where the shape's curvature is sampled (its maximum is smooth in u)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Smoothed:
    """A smoothed path. waypoints: (N, d) m; d: (N,) m the arc size at each waypoint (0 at
    the ends and where the path does not turn); capped: (N,) bool the curvature limit is
    not met there; kappa_max: (N,) 1/m the turn limit at each waypoint."""

    waypoints: jax.Array
    d: jax.Array
    capped: jax.Array
    kappa_max: jax.Array


def bezier(p0, p1, p2, p3, u):
    """Cubic Bézier points at parameters u (n,) -> (n, d)."""
    u = u[:, None]
    return (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * p1 + 3 * (1 - u) * u**2 * p2 + u**3 * p3


def curvature(p0, p1, p2, p3, u):
    """Curvature |B' x B''| / |B'|³ of the cubic Bézier at u (n,), 1/m (2-D or 3-D)."""
    u = u[:, None]
    d1 = 3 * (1 - u) ** 2 * (p1 - p0) + 6 * (1 - u) * u * (p2 - p1) + 3 * u**2 * (p3 - p2)
    d2 = 6 * (1 - u) * (p2 - 2 * p1 + p0) + 6 * u * (p3 - 2 * p2 + p1)
    if d1.shape[-1] == 2:
        cross = jnp.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    else:
        cross = jnp.linalg.norm(jnp.cross(d1, d2), axis=-1)
    return cross / jnp.maximum(jnp.linalg.norm(d1, axis=-1), 1e-30) ** 3


def control_points(waypoints, d):
    """(N, 4, dim) P0..P3 of the arc at every waypoint (a point where d = 0)."""
    w = waypoints
    seg = w[1:] - w[:-1]
    length = jnp.linalg.norm(seg, axis=-1, keepdims=True)
    unit = seg / jnp.maximum(length, 1e-12)
    zero = jnp.zeros_like(w[:1])
    u1 = jnp.concatenate([zero, -unit])  # towards the previous waypoint
    u2 = jnp.concatenate([unit, zero])  # towards the next one
    d = d[:, None]
    return jnp.stack([w + d * u1, w + d * u1 / 2, w + d * u2 / 2, w + d * u2], axis=1)


def smooth(waypoints: jax.Array, dt: float, a_max: float) -> Smoothed:
    """Smooth the path through `waypoints` (N, d) m flown one segment per `dt` s under the
    lateral acceleration limit `a_max` m/s² (module docstring)."""
    w = jnp.asarray(waypoints)
    n = w.shape[0]
    length = jnp.linalg.norm(w[1:] - w[:-1], axis=-1)
    pad = jnp.zeros(1, w.dtype)
    before, after = jnp.concatenate([pad, length]), jnp.concatenate([length, pad])
    speed = (before + after) / (2 * dt)
    kappa_max = a_max / jnp.maximum(speed, 1e-12) ** 2
    unit = control_points(w, jnp.ones(n, w.dtype))
    shape_kappa = jax.vmap(lambda c: jnp.max(curvature(c[0], c[1], c[2], c[3], _U)))(unit)
    interior = (before > 1e-9) & (after > 1e-9)
    turns = interior & (shape_kappa > 1e-9)
    needed = jnp.where(turns, shape_kappa / kappa_max, 0.0)
    cap = jnp.minimum(before, after) / 2
    return Smoothed(w, jnp.minimum(needed, cap), turns & (needed > cap), kappa_max)


def positions(path: Smoothed, per_step: int) -> jax.Array:
    """((N-1)·per_step + 1, dim) points of the smoothed path at t = 0, 1/per_step, ... (N-1) steps."""
    w, d = path.waypoints, path.d
    n = w.shape[0]
    cps = control_points(w, d)
    seg = w[1:] - w[:-1]
    length = jnp.linalg.norm(seg, axis=-1)
    s = jnp.arange(per_step) / per_step

    def segment(k):
        x = s * length[k]  # m along segment k from waypoint k
        line = w[k] + s[:, None] * seg[k]
        c0, c1 = cps[k], cps[k + 1]
        leave = bezier(c0[0], c0[1], c0[2], c0[3], 0.5 + x / jnp.maximum(2 * d[k], 1e-12))
        arrive = bezier(c1[0], c1[1], c1[2], c1[3], 0.5 - (length[k] - x) / jnp.maximum(2 * d[k + 1], 1e-12))
        out = jnp.where((x < d[k])[:, None], leave, line)
        return jnp.where((length[k] - x < d[k + 1])[:, None], arrive, out)

    body = jax.vmap(segment)(jnp.arange(n - 1)).reshape(-1, w.shape[1])
    return jnp.concatenate([body, w[-1:]])

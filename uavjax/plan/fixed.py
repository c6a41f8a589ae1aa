"""The plan's MILP with every discrete choice fixed: one linear program whose matrix is the
same for every instance of a shape and every choice (docs/models.md, "Discrete choice + one
convex solve"); `interior` solves it.

Once the faces of every box at every step, the separation face of every vehicle pair at
every step, the arrival step and the minimum-speed face are fixed, every constraint of the
MILP (thesis 3.11-3.39) is a bound on a FIXED linear function of the forces f (C, T, d):
a position coordinate at a step (a box face, the airspace, the goal window from the arrival
on, 3.38), the velocity along one H-gon normal (speed limit 3.30; the minimum speed on its
chosen face), a force along one normal (3.33), the difference of two vehicles' coordinates
(separation, the formation). A row for every constraint that CAN apply, with bounds ±∞
where it does not, makes the matrix the same for every instance of a shape and for every
choice; only the bounds (and the initial states, in them) change, so the rows are one
structured linear map (`rows`: time maps ⊗ directions) for the whole batch. The variables
are the positions' forced parts, not the forces (`_time_maps`).

Constraints are planned `margin` inside (δ m on positions, δ/dt on speeds, δ m/dt² on
forces, as `verify.Formulation(tighten=δ)`), and a candidate is feasible when its plan
passes the exact constraints WITHOUT the margin (`violations.violation`, `residual`): an
infeasible choice is never returned as a plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from verify.kinematics import hgon

from ..sim.dynamics import hgon_normals
from .instance import Instance, RelaxConfig
from .violations import response, vehicle_pairs


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Choice:
    """Every discrete choice of ONE instance's MILP (plan steps 1..T).

    box_face: (C, B+I, T) int, per box (static and pop-ups, then moving) the face the
    vehicle stays outside of: 2k below lo_k, 2k+1 above hi_k (`verify.Plan.active_face`);
    separation_face: (P, T) int, per vehicle pair i < j (np.triu_indices order) the face of
    p_i - p_j: 2k at most -separation on axis k, 2k+1 at least +separation;
    arrival: (C,) int in [0, T], the step from which the goal window holds;
    speed_face: (C, T) int, the H-gon normal along which the speed is >= v_min before arrival;
    visit: (C, W) int in [1, T], the step at which each waypoint is visited (thesis 3.35);
    min_speed_until: (C,) int, the minimum speed holds at the steps before it: the arrival,
    in the MILP; a soft round of `choice` ends it where the path reaches its goal window.
    """

    box_face: jax.Array
    separation_face: jax.Array
    arrival: jax.Array
    speed_face: jax.Array
    visit: jax.Array
    min_speed_until: jax.Array


@dataclass(frozen=True)
class Layout:
    """The constant part of the LP of a shape, as numpy: the row scale (m,) that gives every
    row of A unit norm, the forces of the variables B (T, T) (f = B x along time, per
    vehicle and axis), and where each block of rows starts: name -> (start, shape)."""

    scale: np.ndarray
    force: np.ndarray
    blocks: dict


def _time_maps(cfg: RelaxConfig) -> tuple[np.ndarray, np.ndarray]:
    """(B, V) (T, T): the forces and the forced velocities at steps 1..T of the variables x,
    the forced positions at steps 1..T (x = Gp f, Gp the ZOH response of thesis 3.23).
    Positions, not forces, are the variables: a position row is then a unit row and a force
    a second difference of x, where in f a position is a double sum (a first-order solver
    on the forces converged far slower: docs/models.md)."""
    _, g = response(cfg)
    force = np.linalg.inv(g[1:, :, 0])
    return force, g[1:, :, 1] @ force


def rows(cfg: RelaxConfig, x: jax.Array, slowest: jax.Array) -> dict:
    """The LP's rows (unscaled) of the variables x (C, T, d), block by block: a fixed
    linear map (the same for every instance and choice of the shape) but for the minimum
    speed's, one row a step: the velocity along the normal slowest (C, T, 2) the choice
    picks (`slowest`), where a lower bound on each of the H rows of the speed limit would
    leave H - 1 of them unused."""
    d, C = cfg.dim, x.shape[0]
    force_map, velocity_map = (jnp.asarray(m, x.dtype) for m in _time_maps(cfg))
    normals = jnp.asarray(hgon(cfg.vehicle.n_faces), x.dtype)
    f = jnp.einsum("ts,csk->ctk", force_map, x)
    v = jnp.einsum("ts,csk->ctk", velocity_map, x)
    out = {"position": x, "speed": v[..., :2] @ normals.T, "min_speed": jnp.sum(v[..., :2] * slowest, -1),
           "force": f[..., :2] @ normals.T, "control": f}
    if d == 3:
        out["climb"] = v[..., 2]
    i, j = vehicle_pairs(C)
    out["separation"] = x[i] - x[j]
    if cfg.formation:
        out["formation"] = (x - x[:1]).at[0].set(0.0)  # row 0 is the leader's own: no bound
    return out


def _flat(cfg: RelaxConfig, blocks: dict) -> jax.Array:
    return jnp.concatenate([blocks[name].reshape(-1) for name in _order(cfg)])


def _order(cfg: RelaxConfig) -> tuple[str, ...]:
    """The blocks in row order, grouped by which bounds they can have (`interior` takes each
    group as one slice): an upper bound only (force, speed), both (min_speed ... position;
    control in 3-D), none (control in 2-D: only the fuel's cost)."""
    return ("force", "speed", "min_speed") + (("climb",) if cfg.dim == 3 else ()) + ("separation",) + (
        ("formation",) if cfg.formation else ()) + ("position", "control")


def slowest(cfg: RelaxConfig, choice: Choice, dtype) -> jax.Array:
    """(C, T, 2) the H-gon normal of each step's minimum-speed face."""
    return jnp.asarray(hgon(cfg.vehicle.n_faces), dtype)[choice.speed_face]


def _dense(cfg: RelaxConfig, C: int, slowest=None) -> np.ndarray:
    """The rows (m, n) as a matrix, for the minimum-speed normals slowest (C, T, 2) (by
    default the first face's: every normal has unit length, so the rows' norms are these)."""
    n = C * cfg.horizon * cfg.dim
    if slowest is None:
        slowest = np.broadcast_to(hgon(cfg.vehicle.n_faces)[0], (C, cfg.horizon, 2))
    jacobian = jax.jit(jax.jacfwd(lambda x: _flat(cfg, rows(cfg, x.reshape(C, cfg.horizon, cfg.dim), slowest))))
    with jax.ensure_compile_time_eval():  # one compiled call (op by op, it took seconds inside a trace)
        return np.asarray(jacobian(jnp.zeros(n, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32)), np.float64)


@lru_cache(maxsize=32)
def layout(cfg: RelaxConfig, C: int) -> Layout:
    """The LP's rows for C vehicles of `cfg`'s shape: scale, force map, blocks (numpy, built once)."""
    shapes = {k: v.shape for k, v in jax.eval_shape(partial(rows, cfg), jax.ShapeDtypeStruct((C, cfg.horizon, cfg.dim), float),
                                                     jax.ShapeDtypeStruct((C, cfg.horizon, 2), float)).items()}
    norm = np.linalg.norm(_dense(cfg, C), axis=1)
    scale = np.where(norm > 0, 1.0 / np.where(norm > 0, norm, 1.0), 1.0)
    blocks, start = {}, 0
    for name in _order(cfg):
        blocks[name] = (start, shapes[name])
        start += int(np.prod(shapes[name]))
    return Layout(scale, _time_maps(cfg)[0], blocks)


def _free(cfg: RelaxConfig, inst: Instance) -> tuple[jax.Array, jax.Array]:
    """The positions and velocities (C, T, d) at steps 1..T with no force: the initial
    states' part of every row (the forced part is the variables')."""
    d = cfg.dim
    phi, _ = response(cfg)
    p0, v0 = inst.start[:, None, :d], inst.start[:, None, d:]
    return phi[None, 1:, 0, 0, None] * p0 + phi[None, 1:, 0, 1, None] * v0, phi[None, 1:, 1, 1, None] * v0


def bounds(cfg: RelaxConfig, inst: Instance, choice: Choice, margin: float, soft: bool = False):
    """The rows' bounds for ONE instance and choice, before scaling: lo, hi (m,) on the
    rows, the free response of the initial states already moved to the bounds' side.
    soft: the box faces and the goal window apart, as a third item (lo, hi, static)
    (C·T·d,) on the position rows (static: whether a static box's face is among the row's
    bounds), and lo, hi without them (the airspace only)."""
    lim, d, T, dt = cfg.vehicle, cfg.dim, cfg.horizon, cfg.dt
    C = inst.start.shape[0]
    dv, df = margin / dt, margin * lim.mass / dt**2
    inf = jnp.inf
    free_p, free_v = _free(cfg, inst)
    steps = jnp.arange(1, T + 1)
    on = inst.active[:, None, None]

    # positions: airspace ∩ every box's chosen face ∩ the goal window from the arrival on ∩
    # each waypoint's window at its visit step
    airspace = (jnp.broadcast_to(inst.position_min + margin, (C, T, d)),
                jnp.broadcast_to(inst.position_max - margin, (C, T, d)))
    lo, hi = jnp.full((C, T, d), -inf), jnp.full((C, T, d), inf)
    box_lo = jnp.concatenate([jnp.broadcast_to(inst.box_lo[:, None], (inst.box_lo.shape[0], T + 1, d)),
                              inst.moving_lo])[:, 1:]  # (B+I, T, d)
    box_hi = jnp.concatenate([jnp.broadcast_to(inst.box_hi[:, None], (inst.box_hi.shape[0], T + 1, d)),
                              inst.moving_hi])[:, 1:]
    K = T if cfg.moving_steps is None else cfg.moving_steps
    counts = jnp.concatenate([inst.box_active[:, None] & (steps[None] >= inst.box_from[:, None]),
                              inst.moving_active[:, None] & (steps[None] <= jnp.minimum(inst.moving_until, K)[:, None])])
    axis = jnp.arange(d)
    face_axis, above = choice.box_face // 2, choice.box_face % 2 == 1  # (C, B+I, T)
    picked = counts[None, :, :, None] & (face_axis[..., None] == axis)  # (C, B+I, T, d)
    below_bound = jnp.where(picked & ~above[..., None], box_lo[None] - margin, inf)
    above_bound = jnp.where(picked & above[..., None], box_hi[None] + margin, -inf)
    hi = jnp.minimum(hi, jnp.min(below_bound, 1, initial=inf))
    lo = jnp.maximum(lo, jnp.max(above_bound, 1, initial=-inf))
    holding = (steps[None] >= choice.arrival[:, None])[..., None]
    tol = lim.goal_tolerance - margin
    lo = jnp.where(holding, jnp.maximum(lo, inst.goal[:, None] - tol), lo)
    hi = jnp.where(holding, jnp.minimum(hi, inst.goal[:, None] + tol), hi)
    visiting = (inst.waypoint_active[..., None] & (choice.visit[..., None] == steps))[..., None]  # (C, W, T, 1)
    lo = jnp.maximum(lo, jnp.max(jnp.where(visiting, inst.waypoint[:, :, None] - tol, -inf), 1, initial=-inf))
    hi = jnp.minimum(hi, jnp.min(jnp.where(visiting, inst.waypoint[:, :, None] + tol, inf), 1, initial=inf))
    placed = lambda lo, hi: (jnp.where(on, lo - free_p, -inf), jnp.where(on, hi - free_p, inf))
    if soft:
        static = jnp.any(picked[:, : inst.box_lo.shape[0]], 1)  # (C, T, d): a static box's face bounds the row
        faces, limits = placed(lo, hi) + (static,), {"position": placed(*airspace)}
    else:
        limits = {"position": placed(jnp.maximum(lo, airspace[0]), jnp.minimum(hi, airspace[1]))}

    # speeds along the H-gon normals; the minimum speed on the chosen face before arrival
    normals = hgon_normals(lim.n_faces)
    along = free_v[..., :2] @ normals.T  # (C, T, H)
    limits["speed"] = (jnp.full(along.shape, -inf), jnp.where(on, lim.v_max - dv - along, inf))
    slow = (steps[None] < choice.min_speed_until[:, None]) & inst.active[:, None] & (lim.v_min > 0)
    chosen = jnp.take_along_axis(along, choice.speed_face[..., None], -1)[..., 0]
    limits["min_speed"] = (jnp.where(slow, lim.v_min + dv - chosen, -inf), jnp.full(chosen.shape, inf))
    H = lim.n_faces
    limits["force"] = (jnp.full((C, T, H), -inf), jnp.where(on, lim.f_max - df, inf) * jnp.ones((C, T, H)))
    if d == 3:
        force_lo = jnp.concatenate([jnp.full((C, T, 2), -inf), jnp.full((C, T, 1), lim.fz_min + df)], -1)
        force_hi = jnp.concatenate([jnp.full((C, T, 2), inf), jnp.full((C, T, 1), lim.fz_max - df)], -1)
        limits["control"] = (force_lo, force_hi)
        limits["climb"] = (jnp.where(on[..., 0], lim.vz_min + dv - free_v[..., 2], -inf),
                         jnp.where(on[..., 0], lim.vz_max - dv - free_v[..., 2], inf))
    else:
        limits["control"] = (jnp.full((C, T, d), -inf), jnp.full((C, T, d), inf))
    i, j = vehicle_pairs(C)
    sep = inst.separation + margin
    both = (inst.active[i] & inst.active[j])[:, None, None]
    chosen = both & (choice.separation_face[..., None] // 2 == axis)
    up = choice.separation_face[..., None] % 2 == 1
    gap = free_p[i] - free_p[j]
    limits["separation"] = (jnp.where(chosen & up, sep - gap, -inf), jnp.where(chosen & ~up, -sep - gap, inf))
    if cfg.formation:
        held = inst.active[:, None, None] & inst.formation_on[None, 1:, None] & (jnp.arange(C) > 0)[:, None, None]
        ftol = inst.formation_tolerance - margin
        rel = inst.formation[:, None] - (free_p - free_p[:1])
        limits["formation"] = (jnp.where(held, rel - ftol, -inf), jnp.where(held, rel + ftol, inf))
    out = tuple(_flat(cfg, {k: b[n] for k, b in limits.items()}) for n in (0, 1))
    return out + (tuple(f.reshape(-1) for f in faces),) if soft else out


def residual(cfg: RelaxConfig, inst: Instance, choice: Choice, forces: jax.Array) -> jax.Array:
    """() the largest excess of forces (C, T, d) over the rows the choice fixes, without
    the margin (m, m/s or N; <= 0: the choice holds; > 0 for every choice no plan meets)."""
    _, g = response(cfg)
    x = jnp.einsum("ts,csk->ctk", jnp.asarray(g[1:, :, 0], forces.dtype), forces)
    lo, hi = bounds(cfg, inst, choice, 0.0)
    values = _flat(cfg, rows(cfg, x, slowest(cfg, choice, x.dtype)))
    return jnp.max(jnp.maximum(lo - values, values - hi))

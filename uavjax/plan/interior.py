"""The fixed-choice LP (`fixed`) solved by a batched primal-dual interior point
(docs/models.md, "Discrete choice + one convex solve").

A first-order solver (ADMM, measured: docs/models.md) reaches a residual of ~0.5 m in a few
hundred steps but not 0.01 m in thousands, so its plans had to be made 0.5 m (and 1 N: 5 %
of the force limit) inside every constraint, and a choice at the MILP's optimal arrival
step, which saturates the force on its way, is infeasible at that margin. An interior
point converges in 20-30 Newton steps, so the margin is a centimetre and the planner can
arrive when SCIP does.

The problem, in the scaled rows r = A x of `fixed` (every row of A unit norm):
    min  Σ_i w_i dist(r_i, [a_i, b_i]) + γ/2 |f|²   s.t.  l ≤ r ≤ u,
the fuel Σ|f| (thesis 3.1) on the force rows, optionally a pull Σ|p - g| on rows of their
own and the box faces and goal window made soft on the position rows, each distance an
epigraph t. Each Newton step is one Cholesky factorisation of the n × n matrix
Aᵀ D A + Q, D diagonal over the rows (the epigraph variables eliminated into it; each
group of inequalities only on the rows that can have it, `_groups`), which
`gram` forms from the rows' structure (time maps ⊗ directions) in O(C T³) rather than
O(m n²). Mehrotra's predictor-corrector, one step length for primal and dual, the
fraction 0.99 to the boundary; an infeasible choice never converges, and
`fixed.residual` rejects it. `iterate` also starts from the point of a neighbouring LP
(a warm start: 8-12 steps, not 15-30).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from verify.kinematics import hgon

from . import fixed
from .instance import Instance, RelaxConfig


@dataclass(frozen=True)
class InteriorConfig:
    """Static settings of the interior-point solve.

    iterations: Newton steps (predictor + corrector, one factorisation each);
    margin m: δ, how far inside each constraint a plan is planned (δ on positions, δ/dt on speeds, δ·mass/dt² on forces: `fixed.bounds`);
    elastic 1/N: γ, the cost is Σ|f| + γ/2 |f|² (a tie-break among plans of equal fuel);
    regularization: added to the Newton matrix's diagonal (its smallest eigenvalue);
    warm_floor: a warm start's slacks (m, m/s, N: the scaled rows' units) and duals (× the
    cold start's) are moved at least this far off zero, so that its first steps are not
    blocked by the bounds the last point touched (0.01 measured 4x the gap of 1).
    """

    iterations: int = 30
    margin: float = 0.01
    elastic: float = 1e-4
    regularization: float = 1e-7
    warm_floor: float = 1.0

    def __post_init__(self):
        for name, ok, why in (("iterations", self.iterations >= 1, ">= 1"), ("margin", self.margin >= 0, ">= 0"),
                              ("elastic", self.elastic >= 0, ">= 0"),
                              ("regularization", self.regularization > 0, "> 0"),
                              ("warm_floor", self.warm_floor > 0, "> 0")):
            if not ok:
                raise ValueError(f"interior.{name}: must be {why}, got {getattr(self, name)}")


def gram(cfg: RelaxConfig, C: int, weight: dict, slowest: jax.Array) -> jax.Array:
    """Aᵀ diag(w) A (n, n) for the UNSCALED rows A of `fixed.rows` (of the minimum-speed
    normals slowest (C, T, 2)) and row weights w, given block by block as `fixed.rows`
    returns them; n = C·T·d in the variables' (C, T, d) order."""
    d, T = cfg.dim, cfg.horizon
    dtype = weight["position"].dtype
    force_map, velocity_map = fixed._time_maps(cfg)
    # a row at step t of a time map M contributes M[t, s] M[t, u]: (T, T, T) per map, once
    outer = lambda m: jnp.asarray(np.einsum("ts,tu->tsu", m, m), dtype)
    normals = jnp.asarray(hgon(cfg.vehicle.n_faces), dtype)
    own = jnp.zeros((C, T, d, T, d), dtype)
    along = lambda name: jnp.einsum("cth,hk,hl->ctkl", weight[name], normals, normals)  # (C, T, 2, 2)
    speed = along("speed") + jnp.einsum("ct,ctk,ctl->ctkl", weight["min_speed"], slowest, slowest)
    own = own.at[:, :, :2, :, :2].add(sum(jnp.einsum("ctkl,tsu->cskul", w, outer(m))
                                          for w, m in ((speed, velocity_map), (along("force"), force_map))))
    axes = jnp.arange(d)
    own = own.at[:, :, axes, :, axes].add(jnp.einsum("ctk,tsu->ksuc", weight["control"], outer(force_map)).transpose(0, 3, 1, 2))
    if d == 3:
        own = own.at[:, :, 2, :, 2].add(jnp.einsum("ct,tsu->csu", weight["climb"], outer(velocity_map)))
    # rows on positions (the position rows; separation and formation, differences of two
    # vehicles' positions): diagonal in (t, k), an incidence matrix over the vehicles
    i, j = np.triu_indices(C, 1)
    incidence = [("position", np.eye(C)), ("separation", np.eye(C)[:, i] - np.eye(C)[:, j])]
    if cfg.formation:
        incidence.append(("formation", np.eye(C) - np.eye(C)[:, :1]))  # x_c - x_0; row 0 is none
    pairs = sum(jnp.einsum("cp,ep,ptk->cetk", jnp.asarray(m, dtype), jnp.asarray(m, dtype), weight[name])
                for name, m in incidence if m.shape[1])  # (C, C, T, d)
    full = jnp.einsum("cskul,ce->cskeul", own, jnp.eye(C, dtype=dtype))
    steps, dims = np.meshgrid(np.arange(T), np.arange(d), indexing="ij")
    full = full.at[:, steps, dims, :, steps, dims].add(jnp.moveaxis(pairs, (0, 1), (-2, -1)))
    n = C * T * d
    return full.reshape(n, n)


def _blocks(layout: fixed.Layout, flat: jax.Array) -> dict:
    return {name: flat[start : start + int(np.prod(shape))].reshape(shape)
            for name, (start, shape) in layout.blocks.items()}


def _groups(cfg: RelaxConfig, layout: fixed.Layout, m: int) -> tuple[tuple[slice, float, float], ...]:
    """The inequalities σ r + τ t <= h as groups of rows, each a slice of the rows r (in
    `fixed._order`, then the goal rows) with its σ and τ: the upper bounds (σ 1), the lower
    bounds (σ -1), and on the rows with a cost w·dist(r, [a, b]) its epigraph t (the first
    group's rows): r - t <= b, -r - t <= -a, -t <= 0, the last on the soft position rows
    only (elsewhere a = b, and t >= |r - a| already). Rows that can have no such bound have
    no slot."""
    start = lambda name: layout.blocks[name][0]
    end = lambda name: start(name) + int(np.prod(layout.blocks[name][1]))
    bounded = end("control") if cfg.dim == 3 else end("position")  # 2-D forces: no bound but the H-gon
    weighted = slice(start("position"), m)  # the position rows' slots are off unless soft: one shape for all
    return ((slice(0, bounded), 1.0, 0.0), (slice(start("min_speed"), bounded), -1.0, 0.0),
            (weighted, 1.0, -1.0), (weighted, -1.0, -1.0), (slice(start("position"), end("position")), 0.0, -1.0))


class Iterate(NamedTuple):
    """A primal-dual point of ONE instance's LP: x (n,) the variables; t (W,) the epigraphs
    of the weighted rows; slack, dual: (K,) s >= 0 and z >= 0 on every inequality slot (the
    groups of `_groups`, one after the other)."""

    x: jax.Array
    t: jax.Array
    slack: jax.Array
    dual: jax.Array


def solve(cfg: RelaxConfig, solver: InteriorConfig, inst: Instance, choice: fixed.Choice, pull=0.0,
          soft=None) -> jax.Array:
    """ONE instance's LP for ONE choice: the forces (C, T, d) N of least fuel that keep
    every constraint the choice fixes `solver.margin` inside. pull () 1/m: adds
    pull·Σ_t |p_t - g|₁, so that the plan gets as close to its goal as early as it can (a
    surrogate of the arrival step, which an LP cannot move). soft () 1/m, if given: the box
    faces and the goal window become a cost, soft × the distance outside them (an exact
    penalty: the plan that violates the choice least, which always exists). After
    `solver.iterations` Newton steps; `fixed.residual` decides whether the choice holds."""
    return iterate(cfg, solver, inst, choice, pull, soft)[0]


# jitted so that the LPs of one shape, solved at several places of a plan (every round, path
# and re-plan), are traced once: tracing each call anew was a quarter of a closed loop's lowering
@partial(jax.jit, static_argnames=("cfg", "solver"))
def iterate(cfg: RelaxConfig, solver: InteriorConfig, inst: Instance, choice: fixed.Choice, pull=0.0,
            soft=None, warm: Iterate | None = None, primal: jax.Array | None = None,
            static_soft=None) -> tuple[jax.Array, Iterate]:
    """`solve`, and the last primal-dual point; static_soft () 1/m: the weight of the soft
    position rows a static box's face bounds (default `soft`: boxes of every kind alike);
    warm: start from the point of an LP of the
    same shape (the same `soft`, another choice or goal), its slacks and duals moved
    `solver.warm_floor` off their bounds, which costs a few Newton steps where a cold start
    costs 15-20 (docs/models.md); primal (n,): start from these variables, the duals cold."""
    C, T, d = inst.start.shape[0], cfg.horizon, cfg.dim
    n = C * T * d
    layout = fixed.layout(cfg, C)
    dtype = inst.start.dtype
    limits = fixed.bounds(cfg, inst, choice, solver.margin, soft=soft is not None)
    # the LP's rows (scaled), then the positions again: the goal rows that carry the pull
    scale = jnp.concatenate([jnp.asarray(layout.scale, dtype), jnp.ones(n, dtype)])
    m = scale.shape[0]
    slowest = fixed.slowest(cfg, choice, dtype)
    forward = lambda x: scale * jnp.concatenate([fixed._flat(cfg, fixed.rows(cfg, x.reshape(C, T, d), slowest)), x])
    x0 = jnp.zeros(n, dtype)
    backward = lambda r: jax.linear_transpose(forward, x0)(r)[0]
    unbounded = jnp.full(n, jnp.inf, dtype)
    lo, hi = jnp.concatenate([limits[0], -unbounded]) * scale, jnp.concatenate([limits[1], unbounded]) * scale

    # w·dist(r, [a, b]) terms: the fuel |f| on the force rows, the pull |p - g| on the goal
    # rows, the soft faces on the position rows
    start, shape = layout.blocks["control"]
    control = slice(start, start + int(np.prod(shape)))
    first = layout.blocks["position"][0]
    goal_rows, position_rows = slice(m - n, m), slice(first, first + n)
    per_vehicle = lambda w, rows: jnp.repeat(w * inst.active, n // C) / scale[rows]  # every block here is (C, T, d)
    weight = jnp.zeros(m, dtype).at[control].set(per_vehicle(1.0, control)).at[goal_rows].set(
        per_vehicle(pull, goal_rows))
    free = fixed._free(cfg, inst)[0]
    goal = (jnp.broadcast_to(inst.goal[:, None], (C, T, d)) - free).reshape(-1)
    near = far = jnp.zeros(m, dtype).at[goal_rows].set(goal)
    if soft is not None:
        row_weight = soft if static_soft is None else jnp.where(limits[2][2], static_soft, soft)
        weight = weight.at[position_rows].set(per_vehicle(1.0, position_rows) * row_weight)
        near = near.at[position_rows].set(limits[2][0] * scale[position_rows])
        far = far.at[position_rows].set(limits[2][1] * scale[position_rows])
    quadratic = jnp.zeros(m, dtype).at[control].set(solver.elastic / scale[control] ** 2)

    # every inequality slot in one vector (K,), group after group: σ r[rows] + τ t <= h,
    # so that each step's elementwise work is one pass, not one per group
    groups = _groups(cfg, layout, m)
    epigraph = groups[2][0]
    weight, near, far = weight[epigraph], near[epigraph], far[epigraph]
    absolute = weight > 0
    sizes = [len(range(m)[rows]) for rows, _, _ in groups]
    cut = np.cumsum([0] + sizes)
    part = lambda v, g: v[cut[g] : cut[g + 1]]
    sigma = np.concatenate([np.full(k, sign) for k, (_, sign, _) in zip(sizes, groups)])
    # the epigraphs' groups (τ = -1), each on a slice of the epigraphs t
    within = {g: slice(rows.start - epigraph.start, rows.stop - epigraph.start)
              for g, (rows, _, tau) in enumerate(groups) if tau}
    h = jnp.concatenate([hi[groups[0][0]], -lo[groups[1][0]], far, -near, jnp.zeros(sizes[4], dtype)])
    on = jnp.concatenate([jnp.isfinite(hi[groups[0][0]]), jnp.isfinite(lo[groups[1][0]]), absolute & jnp.isfinite(far),
                          absolute & jnp.isfinite(near), absolute[within[4]]])
    h = jnp.where(on, h, 0.0)
    count = jnp.maximum(jnp.sum(on), 1)
    mask = lambda v: jnp.where(on, v, 0.0)
    lhs = lambda r, t: jnp.concatenate([sign * r[rows] + (tau * t[within[g]] if tau else 0.0)
                                        for g, (rows, sign, tau) in enumerate(groups)])
    # slot values summed into the rows (with σ: Gᵀ v), and into the epigraphs (the sum
    # over their groups; with their τ = -1 it is -Hᵀ v)
    spread = lambda v, signs=sigma: sum(jnp.zeros(m, dtype).at[rows].add(part(signs * v, g))
                                        for g, (rows, sign, _) in enumerate(groups) if sign)
    W = epigraph.stop - epigraph.start
    on_t = lambda v: sum(jnp.pad(part(v, g), (t.start, W - t.stop)) for g, t in within.items())

    def residuals(x, t, s, z):
        r = forward(x)
        primal = mask(lhs(r, t) + s - h)
        dual_x = solver.regularization * x + backward(quadratic * r + spread(z))
        dual_t = jnp.where(absolute, weight - on_t(z), 0.0)
        return primal, dual_x, dual_t

    def newton(state, _):
        x, t, s, z = state
        primal, dual_x, dual_t = residuals(x, t, s, z)
        w = mask(z / s)
        d_xt, d_t = part(w, 3) - part(w, 2), jnp.where(absolute, on_t(w), 1.0)
        rows = spread(w, np.abs(sigma)).at[epigraph].add(-jnp.where(absolute, d_xt**2 / d_t, 0.0)) + quadratic
        gram_ = gram(cfg, C, _blocks(layout, rows[: m - n] * scale[: m - n] ** 2), slowest) + jnp.diag(
            rows[m - n :] + solver.regularization)
        # a pivot floor of eps × the largest pivot: in float32 the matrix's condition near
        # the optimum (weights z/s from 1e-6 to 1e6) breaks the Cholesky down from ~450
        # unknowns (the eval's 5 UAVs × 30 steps × 3 axes), a NaN step, and the iterate
        # stalls; the residuals stay exact, so only the step is inexact
        pivot = jnp.finfo(dtype).eps * jnp.max(jnp.diag(gram_))
        factor = jax.scipy.linalg.cho_factor(gram_ + pivot * jnp.eye(n, dtype=dtype), lower=True)

        def direction(complementarity):
            rho = mask(w * primal - complementarity / s)
            b_t = jnp.where(absolute, -dual_t + on_t(rho), 0.0)
            # the epigraphs eliminated: t's row folds d_xt b_t / d_t into the rows' side
            folded = rho.at[cut[2] : cut[3]].add(jnp.where(absolute, d_xt * b_t / d_t, 0.0))
            dx = jax.scipy.linalg.cho_solve(factor, -dual_x - backward(spread(folded)))
            dr = forward(dx)
            dt = jnp.where(absolute, (b_t - d_xt * dr[epigraph]) / d_t, 0.0)
            dz = mask(w * (lhs(dr, dt) + primal) - complementarity / s)
            ds = mask(-(complementarity + s * dz) / jnp.where(on, z, 1.0))
            return dx, dt, ds, dz

        def longest(ds, dz):  # the largest step <= 1 that keeps s and z >= 0
            ratio = lambda v, dv: jnp.min(jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf))
            return jnp.minimum(1.0, jnp.minimum(ratio(s, ds), ratio(z, dz)))

        mu = jnp.maximum(jnp.sum(mask(s * z)) / count, jnp.finfo(dtype).tiny)
        _, _, ds, dz = direction(mask(s * z))  # predictor: the affine step
        a = longest(ds, dz)
        mu_affine = jnp.sum(mask((s + a * ds) * (z + a * dz))) / count
        centring = (mu_affine / mu) ** 3
        dx, dt, ds, dz = direction(mask(s * z + ds * dz - centring * mu))  # corrector
        a = 0.99 * longest(ds, dz)
        new = Iterate(x + a * dx, t + a * dt, jnp.where(on, s + a * ds, 1.0), jnp.where(on, z + a * dz, 0.0))
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for v in new]))
        # an infeasible choice drives the iterate off to infinity: keep the last finite one
        return jax.tree_util.tree_map(lambda a_, b_: jnp.where(finite, a_, b_), new, state), None

    outside = lambda r: jnp.maximum(jnp.where(part(on, 2), r - far, 0.0), jnp.where(part(on, 3), near - r, 0.0))
    t0 = jnp.where(absolute, outside(0.0) + 1.0, 0.0)
    s0 = jnp.where(on, jnp.maximum(h - lhs(jnp.zeros(m, dtype), t0), 1.0), 1.0)
    # duals that meet the epigraphs' stationarity w = z_2 + z_3 + z_4 from the start
    share = weight / jnp.maximum(on_t(on.astype(dtype)), 1)
    z0 = mask(jnp.concatenate([jnp.ones(cut[2], dtype), share, share, share[within[4]]]))
    state = Iterate(x0, t0, s0, z0)
    if primal is not None:
        warm = Iterate(primal, jnp.zeros_like(t0), s0, jnp.zeros_like(z0))
    if warm is not None:
        floor, r = solver.warm_floor, forward(warm.x)
        t = jnp.where(absolute, jnp.maximum(warm.t, outside(r[epigraph]) + floor), 0.0)
        state = Iterate(warm.x, t, jnp.where(on, jnp.maximum(h - lhs(r, t), floor), 1.0),
                        jnp.where(on, jnp.maximum(warm.dual, floor * z0), 0.0))
    state = jax.lax.scan(newton, state, None, length=solver.iterations)[0]
    return jnp.einsum("ts,csk->ctk", jnp.asarray(layout.force, dtype), state.x.reshape(C, T, d)), state

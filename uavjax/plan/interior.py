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
Aᵀ D A + Q, D diagonal over the rows (the epigraph variables eliminated into it), which
`gram` forms from the rows' structure (time maps ⊗ directions) in O(C T³) rather than
O(m n²). Mehrotra's predictor-corrector, one step length for primal and dual, the
fraction 0.99 to the boundary; an infeasible choice never converges, and
`fixed.residual` rejects it.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from verify.kinematics import hgon

from . import fixed
from .relax import Instance, RelaxConfig


@dataclass(frozen=True)
class InteriorConfig:
    """Static settings of the interior-point solve.

    iterations: Newton steps (predictor + corrector, one factorisation each);
    margin m: δ, how far inside each constraint a plan is planned (δ on positions, δ/dt on speeds, δ·mass/dt² on forces: `fixed.bounds`);
    elastic 1/N: γ, the cost is Σ|f| + γ/2 |f|² (a tie-break among plans of equal fuel);
    regularization: added to the Newton matrix's diagonal (its smallest eigenvalue).
    """

    iterations: int = 30
    margin: float = 0.01
    elastic: float = 1e-4
    regularization: float = 1e-7

    def __post_init__(self):
        for name, ok, why in (("iterations", self.iterations >= 1, ">= 1"), ("margin", self.margin >= 0, ">= 0"),
                              ("elastic", self.elastic >= 0, ">= 0"),
                              ("regularization", self.regularization > 0, "> 0")):
            if not ok:
                raise ValueError(f"interior.{name}: must be {why}, got {getattr(self, name)}")


def gram(cfg: RelaxConfig, C: int, weight: dict) -> jax.Array:
    """Aᵀ diag(w) A (n, n) for the UNSCALED rows A of `fixed.rows` and row weights w, given
    block by block as `fixed.rows` returns them; n = C·T·d in the variables' (C, T, d) order."""
    d, T = cfg.dim, cfg.horizon
    dtype = weight["position"].dtype
    force_map, velocity_map = fixed._time_maps(cfg)
    # a row at step t of a time map M contributes M[t, s] M[t, u]: (T, T, T) per map, once
    outer = lambda m: jnp.asarray(np.einsum("ts,tu->tsu", m, m), dtype)
    normals = jnp.asarray(hgon(cfg.vehicle.n_faces), dtype)
    own = jnp.zeros((C, T, d, T, d), dtype)
    own = own.at[:, :, :2, :, :2].add(sum(
        jnp.einsum("ctkl,tsu->cskul", jnp.einsum("cth,hk,hl->ctkl", weight[name], normals, normals), outer(m))
        for name, m in (("speed", velocity_map), ("force", force_map))))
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


def solve(cfg: RelaxConfig, solver: InteriorConfig, inst: Instance, choice: fixed.Choice, pull=0.0,
          soft=None) -> jax.Array:
    """ONE instance's LP for ONE choice: the forces (C, T, d) N of least fuel that keep
    every constraint the choice fixes `solver.margin` inside. pull () 1/m: adds
    pull·Σ_t |p_t - g|₁, so that the plan gets as close to its goal as early as it can (a
    surrogate of the arrival step, which an LP cannot move). soft () 1/m, if given: the box
    faces and the goal window become a cost, soft × the distance outside them (an exact
    penalty: the plan that violates the choice least, which always exists). After
    `solver.iterations` Newton steps; `fixed.residual` decides whether the choice holds."""
    C, T, d = inst.start.shape[0], cfg.horizon, cfg.dim
    n = C * T * d
    layout = fixed.layout(cfg, C)
    dtype = inst.start.dtype
    limits = fixed.bounds(cfg, inst, choice, solver.margin, soft=soft is not None)
    # the LP's rows (scaled), then the positions again: the goal rows that carry the pull
    scale = jnp.concatenate([jnp.asarray(layout.scale, dtype), jnp.ones(n, dtype)])
    m = scale.shape[0]
    forward = lambda x: scale * jnp.concatenate([fixed._flat(cfg, fixed.rows(cfg, x.reshape(C, T, d))), x])
    x0 = jnp.zeros(n, dtype)
    backward = lambda r: jax.linear_transpose(forward, x0)(r)[0]
    unbounded = jnp.full(n, jnp.inf, dtype)
    lo, hi = jnp.concatenate([limits[0], -unbounded]) * scale, jnp.concatenate([limits[1], unbounded]) * scale

    # w·dist(r, [a, b]) terms: the fuel |f| on the force rows, the pull |p - g| on the goal
    # rows, the soft faces on the position rows
    start, shape = layout.blocks["control"]
    control = slice(start, start + int(np.prod(shape)))
    goal_rows, position_rows = slice(m - n, m), slice(0, n)
    per_vehicle = lambda w, rows: jnp.repeat(w * inst.active, n // C) / scale[rows]  # every block here is (C, T, d)
    weight = jnp.zeros(m, dtype).at[control].set(per_vehicle(1.0, control)).at[goal_rows].set(
        per_vehicle(pull, goal_rows))
    free = fixed._free(cfg, inst)[0]
    goal = (jnp.broadcast_to(inst.goal[:, None], (C, T, d)) - free).reshape(-1)
    near = far = jnp.zeros(m, dtype).at[goal_rows].set(goal)
    if soft is not None:
        weight = weight.at[position_rows].set(per_vehicle(soft, position_rows))
        near = near.at[position_rows].set(limits[2][0] * scale[position_rows])
        far = far.at[position_rows].set(limits[2][1] * scale[position_rows])
    quadratic = jnp.zeros(m, dtype).at[control].set(solver.elastic / scale[control] ** 2)

    # five inequalities per row, σ r + τ t ≤ h: r ≤ u, -r ≤ -l; and t ≥ dist(r, [a, b]):
    # r - t ≤ b, -r - t ≤ -a, -t ≤ 0
    sign = jnp.asarray([1.0, -1.0, 1.0, -1.0, 0.0], dtype)[:, None]
    tau = jnp.asarray([0.0, 0.0, -1.0, -1.0, -1.0], dtype)[:, None]
    absolute = weight > 0
    on = jnp.stack([jnp.isfinite(hi), jnp.isfinite(lo), absolute & jnp.isfinite(far), absolute & jnp.isfinite(near),
                    absolute])
    h = jnp.where(on, jnp.stack([hi, -lo, far, -near, jnp.zeros_like(hi)]), 0.0)
    count = jnp.maximum(jnp.sum(on), 1)

    def residuals(x, t, s, z):
        r = forward(x)
        primal = jnp.where(on, sign * r + tau * t + s - h, 0.0)
        dual_x = solver.regularization * x + backward(quadratic * r + jnp.sum(sign * z, 0))
        dual_t = jnp.where(absolute, weight + jnp.sum(tau * z, 0), 0.0)
        return r, primal, dual_x, dual_t

    def newton(state, _):
        x, t, s, z = state
        r, primal, dual_x, dual_t = residuals(x, t, s, z)
        w = jnp.where(on, z / s, 0.0)
        d_x, d_xt, d_t = jnp.sum(sign**2 * w, 0), w[3] - w[2], jnp.where(absolute, w[2] + w[3] + w[4], 1.0)
        rows = d_x - jnp.where(absolute, d_xt**2 / d_t, 0.0) + quadratic
        gram_ = gram(cfg, C, _blocks(layout, rows[: m - n] * scale[: m - n] ** 2)) + jnp.diag(
            rows[m - n :] + solver.regularization)
        factor = jax.scipy.linalg.cho_factor(gram_, lower=True)

        def direction(complementarity):
            rho = jnp.where(on, w * primal - complementarity / s, 0.0)
            b_x = -dual_x - backward(jnp.sum(sign * rho, 0))
            b_t = jnp.where(absolute, -dual_t - jnp.sum(tau * rho, 0), 0.0)
            dx = jax.scipy.linalg.cho_solve(factor, b_x - backward(jnp.where(absolute, d_xt * b_t / d_t, 0.0)))
            dr = forward(dx)
            dt = jnp.where(absolute, (b_t - d_xt * dr) / d_t, 0.0)
            dz = jnp.where(on, w * (sign * dr + tau * dt + primal) - complementarity / s, 0.0)
            ds = jnp.where(on, -(complementarity + s * dz) / jnp.where(on, z, 1.0), 0.0)
            return dx, dt, ds, dz

        def longest(ds, dz):  # the largest step <= 1 that keeps s and z >= 0
            ratio = lambda v, dv: jnp.min(jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf))
            return jnp.minimum(1.0, jnp.minimum(ratio(s, ds), ratio(z, dz)))

        mu = jnp.maximum(jnp.sum(jnp.where(on, s * z, 0.0)) / count, jnp.finfo(dtype).tiny)
        _, _, ds, dz = direction(jnp.where(on, s * z, 0.0))  # predictor: the affine step
        a = longest(ds, dz)
        mu_affine = jnp.sum(jnp.where(on, (s + a * ds) * (z + a * dz), 0.0)) / count
        centring = (mu_affine / mu) ** 3
        dx, dt, ds, dz = direction(jnp.where(on, s * z + ds * dz - centring * mu, 0.0))  # corrector
        a = 0.99 * longest(ds, dz)
        new = (x + a * dx, t + a * dt, jnp.where(on, s + a * ds, 1.0), jnp.where(on, z + a * dz, 0.0))
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(v)) for v in new]))
        # an infeasible choice drives the iterate off to infinity: keep the last finite one
        return jax.tree_util.tree_map(lambda a_, b_: jnp.where(finite, a_, b_), new, state), None

    r0 = jnp.zeros(m, dtype)
    t0 = jnp.where(absolute, jnp.maximum(jnp.where(on[2], r0 - far, 0.0), jnp.where(on[3], near - r0, 0.0)) + 1.0, 0.0)
    s0 = jnp.where(on, jnp.maximum(h - sign * r0 - tau * t0, 1.0), 1.0)
    # duals that meet the epigraphs' stationarity w = z_2 + z_3 + z_4 from the start
    share = weight / jnp.maximum(jnp.sum(on[2:], 0), 1)
    z0 = jnp.where(on, jnp.concatenate([jnp.ones((2, m), dtype), jnp.broadcast_to(share, (3, m))]), 0.0)
    state = (x0, t0, s0, z0)
    x = jax.lax.scan(newton, state, None, length=solver.iterations)[0][0]
    return jnp.einsum("ts,csk->ctk", jnp.asarray(layout.force, dtype), x.reshape(C, T, d))

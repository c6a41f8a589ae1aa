"""A smooth relaxation of the plan's MILP, optimised by gradient descent (optax) under vmap.

ONE instance at a time (vmap at the edge). The instance is the MILP's own data
(`verify.Problem` fields, via `from_problem`, or straight from a JAX scenario via
`from_scenario`); the constraints are those of `verify.constraints`, relaxed:
- decision variables: unconstrained w (C, T, d); the force f = f_max w / sqrt(1 + |w|²)
  horizontally (inside the circle, so inside the force H-gon of 3.33) and
  fz = mid + half tanh(w_z) vertically, so the force limits always hold;
- arrival: not smoothed; every vehicle descends once per candidate arrival step (its
  earliest possible arrival + each of `arrival_offsets`), each candidate adding the hold
  constraint "inside the goal window from step a to T" (thesis 3.38) as a penalty;
- cost: ε Σ sqrt(f² + η) (fuel, 3.1) + μ Σ penalties: every other constraint is a squared
  hinge with a margin: speed H-gon and vertical speed, the minimum speed before arrival,
  the airspace, boxes and intruder boxes as a smooth max (τ log Σ exp(slack/τ)) over the
  face slacks, vehicle separation as a smooth max over axes, the formation;
- continuation: μ grows and τ shrinks geometrically over the iterations; several random
  restarts per instance run in the same vmap; each vehicle keeps its cheapest candidate
  that meets its own constraints (docs/models.md, "The relaxation").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import optax

import verify
from verify.constraints import formation_steps
from verify.kinematics import axis_dynamics

from ..sim.dynamics import Trajectory, VehicleLimits, discretize, hgon_normals, rollout
from ..sim.setup import Setup, plan_horizon
from ..sim.tracking import TrackerConfig, axis_models, track
from .baseline import steer
from .convert import corner_margin, fuel_weight, intruder_boxes, lookahead_steps

STATIC_WEIGHT = 10.0  # safety first: a static box's depth and penalty over an intruder box's


@dataclass(frozen=True)
class RelaxConfig:
    """Static settings of the relaxation (shapes, limits, schedule).

    iterations: Adam steps; restarts: random starts per instance (restart 0 flies the
    straight line); learning_rate m: Adam's first step, stated as the displacement it causes
    at the end of the horizon when every force moves together (so one setting suits any
    dt, T and vehicle: the rate on w is this over (f_max/m) dt² T²/2); margin m: how far inside each position
    constraint the relaxation aims (so that the repair LP has room); penalty: (μ first,
    μ last); temperature m: (τ first, τ last) of the smooth max and the arrival sigmoid;
    spread: how far off the straight line the restarts' via points lie (× route length);
    arrival_offsets: the candidate arrival steps, after each vehicle's earliest possible;
    moving_steps: the plan steps 1..moving_steps on which moving boxes can count at all (a
    static bound on every instance's `moving_until`, so the steps after it cost nothing;
    None: the horizon); formation: whether any instance may hold a formation (False drops
    the formation's terms, which `planner=relax` does for families without formations);
    safety_first: a candidate inside a box ranks below every candidate outside, the deeper
    the worse, depth into a static box or revealed pop-up counting `STATIC_WEIGHT` times
    depth into an intruder's predicted box, whose penalty in the loss it also outweighs so
    (a no-fly zone is certain, an intruder's box a prediction); near_term (plan steps): in
    that rank, depth at plan step k counts exp(-(k-1)/near_term) of itself (0: every step
    alike), for a loop that re-plans: its far steps will be planned again against narrower
    boxes, and a candidate clear for now should not lose to one that is in a box now for
    being less deep in the widest, farthest ones; prediction_tolerance m: in that rank, a
    depth into an intruder's predicted box (after the near-term discount) up to this counts
    as none, so that a candidate that arrives is not traded for one that never does for a
    few metres deep into a far, wide prediction (static boxes and pop-ups: none tolerated).
    """

    dim: int = 2
    dt: float = 1.0
    horizon: int = 20
    vehicle: VehicleLimits = field(default_factory=VehicleLimits)
    iterations: int = 300
    restarts: int = 8
    learning_rate: float = 100.0
    margin: float = 0.5
    penalty: tuple[float, float] = (1.0, 1000.0)
    temperature: tuple[float, float] = (20.0, 0.2)
    spread: float = 0.4
    arrival_offsets: tuple[int, ...] = (0, 1, 2, 3, 5, 8)
    moving_steps: int | None = None
    formation: bool = True
    safety_first: bool = False
    near_term: float = 0.0
    prediction_tolerance: float = 0.0

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"relax.{name}: {reason}")

        if self.iterations < 1:
            bad("iterations", f"must be >= 1, got {self.iterations}")
        if self.restarts < 1:
            bad("restarts", f"must be >= 1, got {self.restarts}")
        if not self.learning_rate > 0:
            bad("learning_rate", f"must be > 0, got {self.learning_rate}")
        if not self.margin >= 0:
            bad("margin", f"must be >= 0, got {self.margin}")
        if not 0 < self.penalty[0] <= self.penalty[1]:
            bad("penalty", f"must be 0 < first <= last, got {self.penalty}")
        if not 0 < self.temperature[1] <= self.temperature[0]:
            bad("temperature", f"must be first >= last > 0, got {self.temperature}")
        if self.moving_steps is not None and not 0 <= self.moving_steps <= self.horizon:
            bad("moving_steps", f"must lie in [0, horizon = {self.horizon}], got {self.moving_steps}")
        if not self.near_term >= 0:
            bad("near_term", f"must be >= 0 plan steps, got {self.near_term}")
        if not self.prediction_tolerance >= 0:
            bad("prediction_tolerance", f"must be >= 0 m, got {self.prediction_tolerance}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Instance:
    """One MILP instance as arrays (padded to maxima; masks say what is real).

    start: (C, 2d) [p m, v m/s]; goal: (C, d) m; active: (C,) bool.
    box_lo, box_hi: (B, d) m, static boxes then pop-ups, inflated by the corner margin;
    box_from: (B,) int, the first step a box counts (1, or a pop-up's reveal step);
    box_active: (B,) bool. moving_lo, moving_hi: (I, T+1, d) m intruder boxes, inflated;
    moving_until: (I,) int, the last step each counts; moving_active: (I,) bool.
    position_min, position_max: (d,) m. separation, fuel_weight,
    formation_tolerance: () m, 1/N, m. formation: (C, d) m offsets from vehicle 0;
    formation_on: (T+1,) bool, the steps at which the formation holds.
    """

    start: jax.Array
    goal: jax.Array
    active: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    box_from: jax.Array
    box_active: jax.Array
    moving_lo: jax.Array
    moving_hi: jax.Array
    moving_until: jax.Array
    moving_active: jax.Array
    position_min: jax.Array
    position_max: jax.Array
    separation: jax.Array
    fuel_weight: jax.Array
    formation: jax.Array
    formation_on: jax.Array
    formation_tolerance: jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Relaxed:
    """The relaxation's plan for one instance.

    states: (C, T+1, 2d); controls: (C, T, d) N; arrival_step: (C,) int, -1 never;
    cost: () Σ arrival + ε Σ|f| over active vehicles (the MILP's cost of this plan; a
    vehicle that never arrives counts T+1);
    violation: () the largest excess over any constraint (m or m/s; 0: none);
    active_face: (C, B+I, T+1) int, per box the face with the most room (plan order).
    """

    states: jax.Array
    controls: jax.Array
    arrival_step: jax.Array
    cost: jax.Array
    violation: jax.Array
    active_face: jax.Array


# ---------------------------------------------------------------- instances


def config_for(problem: verify.Problem, **kw) -> RelaxConfig:
    """A RelaxConfig matching a Problem (its vehicles must share their limits; `formation`
    whether it holds one, unless given)."""
    v = problem.vehicles[0]
    fields = ("mass", "damping", "v_min", "v_max", "vz_min", "vz_max", "f_max", "fz_min", "fz_max", "n_faces",
              "goal_tolerance")
    for i, other in enumerate(problem.vehicles[1:], 1):
        for name in fields:
            if getattr(other, name) != getattr(v, name):
                raise ValueError(f"relax: vehicles[{i}].{name} differs from vehicles[0]'s; the relaxation "
                                 "needs one vehicle type")
    limits = VehicleLimits(**{name: getattr(v, name) for name in fields})
    kw.setdefault("formation", problem.formation is not None)
    return RelaxConfig(dim=problem.dim, dt=problem.dt, horizon=problem.horizon, vehicle=limits, **kw)


def from_problem(problem: verify.Problem, n_vehicles=None, n_boxes=None, n_moving=None) -> Instance:
    """A Problem as an Instance (numpy), padded to the given counts (for stacking)."""
    if any(len(v.waypoints) for v in problem.vehicles):
        raise ValueError("relax: waypoints are not relaxed yet; plan this problem with verify.solve")
    d, T, m = problem.dim, problem.horizon, problem.corner_margin
    C = n_vehicles or len(problem.vehicles)
    boxes = [(b.lo - m, b.hi + m, 1) for b in problem.static_boxes]
    boxes += [(b.lo - m, b.hi + m, max(b.reveal_step, 1)) for b in problem.popups]
    B = n_boxes if n_boxes is not None else len(boxes)
    Im = n_moving if n_moving is not None else len(problem.moving_boxes)
    if C < len(problem.vehicles) or B < len(boxes) or Im < len(problem.moving_boxes):
        raise ValueError("from_problem: the padding counts must hold the problem's vehicles and boxes")

    def pad(rows, n, shape, fill=0.0):
        out = np.full((n, *shape), fill, dtype=float)
        if rows:
            out[: len(rows)] = np.asarray(rows, dtype=float)
        return out

    starts = [v.initial_state for v in problem.vehicles]
    formation = np.zeros((C, d))
    on = np.zeros(T + 1, bool)
    tol = 0.0
    if problem.formation is not None:
        formation[: len(problem.vehicles)] = problem.formation.offsets
        on[formation_steps(problem)] = True
        tol = problem.formation.tolerance
    moving_lo = [b.center - b.half_size - m for b in problem.moving_boxes]
    moving_hi = [b.center + b.half_size + m for b in problem.moving_boxes]
    return Instance(
        start=pad(starts, C, (2 * d,)) + (np.arange(C) >= len(starts))[:, None] * pad(starts[:1], 1, (2 * d,)),
        goal=pad([v.goal for v in problem.vehicles], C, (d,)),
        active=np.arange(C) < len(problem.vehicles),
        box_lo=pad([b[0] for b in boxes], B, (d,)),
        box_hi=pad([b[1] for b in boxes], B, (d,), 1.0),
        box_from=np.asarray([b[2] for b in boxes] + [T + 1] * (B - len(boxes)), dtype=np.int32),
        box_active=np.arange(B) < len(boxes),
        moving_lo=pad(moving_lo, Im, (T + 1, d)),
        moving_hi=pad(moving_hi, Im, (T + 1, d), 1.0),
        moving_until=np.asarray([T if b.until is None else b.until for b in problem.moving_boxes] + [T] * (Im - len(moving_lo)),
                                dtype=np.int32),
        moving_active=np.arange(Im) < len(problem.moving_boxes),
        position_min=np.asarray(problem.position_min, float),
        position_max=np.asarray(problem.position_max, float),
        separation=np.asarray(problem.vehicle_separation, float),
        fuel_weight=np.asarray(problem.fuel_weight, float),
        formation=formation,
        formation_on=on,
        formation_tolerance=np.asarray(tol, float),
    )


def from_scenario(setup: Setup, scenario, boxes, known) -> Instance:
    """ONE scenario (uavjax.Scenario, no batch axes) on the plan grid of `setup.planner.step`
    as an Instance, in JAX (it runs inside the batched pipeline): the instance of
    `from_problem(convert.to_problem(setup, scenario, boxes, step, known, until))` (tested,
    until = the planner's look-ahead in plan steps), padded
    to the scenario's maxima with its masks. boxes: (centres, half-sizes) (I, T/step + 1, d)
    m of the predicted intruders; known: (I,) bool, the intruders the tracker has seen."""
    cfg, step = setup.scenario, setup.planner.step
    d, T = cfg.dim, plan_horizon(cfg, step)
    m = corner_margin(cfg, setup.safety, step)
    s = scenario
    ones = lambda n: jnp.ones(n, jnp.int32)
    centres, halves = boxes
    if cfg.formation != "none":
        formation = (s.uav_start[:, :d] - s.uav_start[:1, :d]) * s.uav_active[:, None]
        formation_on, tolerance = jnp.arange(T + 1) >= 1, verify.Formation.tolerance
    else:
        formation, formation_on, tolerance = jnp.zeros((cfg.max_uavs, d)), jnp.zeros(T + 1, bool), 0.0
    return Instance(
        start=s.uav_start,
        goal=s.uav_goal,
        active=s.uav_active,
        box_lo=jnp.concatenate([s.box_lo, s.popup_lo]) - m,
        box_hi=jnp.concatenate([s.box_hi, s.popup_hi]) + m,
        box_from=jnp.concatenate([ones(s.box_lo.shape[0]), jnp.maximum(-(-s.popup_reveal // step), 1)]),
        box_active=jnp.concatenate([s.box_active, s.popup_active]),
        moving_lo=centres - halves - m,
        moving_hi=centres + halves + m,
        moving_until=jnp.full(centres.shape[0], lookahead_steps(cfg, step, setup.planner.lookahead), jnp.int32),
        moving_active=s.intruder_active & known,
        position_min=jnp.asarray(cfg.lo),
        position_max=jnp.asarray(cfg.hi),
        separation=jnp.asarray(setup.safety.uav_separation),
        fuel_weight=jnp.asarray(fuel_weight(cfg, step)),
        formation=formation,
        formation_on=formation_on,
        formation_tolerance=jnp.asarray(tolerance),
    )


def stack(instances: list[Instance]) -> Instance:
    """A batch (leading axis) of same-shaped instances."""
    return jax.tree_util.tree_map(lambda *a: np.stack(a), *instances)


def take(batch, i: int):
    """Item i of a batched pytree (an Instance or a Relaxed)."""
    return jax.tree_util.tree_map(lambda a: a[i], batch)


# ---------------------------------------------------------------- the relaxation


def _force(cfg: RelaxConfig, w: jax.Array) -> jax.Array:
    """Unconstrained w (..., d) -> a force inside the limits (..., d) N."""
    lim = cfg.vehicle
    xy = lim.f_max * w[..., :2] / jnp.sqrt(1.0 + jnp.sum(w[..., :2] ** 2, -1, keepdims=True))
    if cfg.dim == 2:
        return xy
    mid, half = (lim.fz_max + lim.fz_min) / 2, (lim.fz_max - lim.fz_min) / 2
    return jnp.concatenate([xy, mid + half * jnp.tanh(w[..., 2:])], -1)


def unforce(cfg: RelaxConfig, f: jax.Array) -> jax.Array:
    """The w that gives force f (inverse of `_force`, f pulled slightly inside)."""
    lim = cfg.vehicle
    r = f[..., :2] / lim.f_max
    r = r * jnp.minimum(1.0, 0.95 / jnp.maximum(jnp.linalg.norm(r, axis=-1, keepdims=True), 1e-12))
    xy = r / jnp.sqrt(1.0 - jnp.sum(r**2, -1, keepdims=True))
    if cfg.dim == 2:
        return xy
    mid, half = (lim.fz_max + lim.fz_min) / 2, (lim.fz_max - lim.fz_min) / 2
    return jnp.concatenate([xy, jnp.arctanh(jnp.clip((f[..., 2:] - mid) / half, -0.95, 0.95))], -1)


def _response(cfg: RelaxConfig) -> tuple[np.ndarray, np.ndarray]:
    """The exact ZOH rollout (thesis 3.23) of one axis as matrices: x_t = Φ_t x_0 + Σ_s G_ts f_s
    with x = [p, v]. Φ: (T+1, 2, 2); G: (T+1, T, 2), zero for s >= t. Every axis shares them
    (the dynamics are per axis), so a whole rollout is one contraction, not a scan."""
    lim, T = cfg.vehicle, cfg.horizon
    ax = axis_dynamics(cfg.dt, lim.mass, lim.damping)  # the verifier's own step
    ad = np.array([[1.0, float(ax.a_pv)], [0.0, float(ax.a_vv)]])
    bd = np.array([float(ax.b_p), float(ax.b_v)])
    phi = np.stack([np.linalg.matrix_power(ad, t) for t in range(T + 1)])
    g = np.zeros((T + 1, T, 2))
    for t in range(1, T + 1):
        for s in range(t):
            g[t, s] = phi[t - 1 - s] @ bd
    return phi, g


def _rollout(cfg: RelaxConfig, inst: Instance, f: jax.Array) -> jax.Array:
    """States (C, T+1, 2d) of every vehicle for forces f (C, T, d)."""
    d = cfg.dim
    phi, g = _response(cfg)
    p0, v0 = inst.start[:, None, :d], inst.start[:, None, d:]
    free = [phi[None, :, i, 0, None] * p0 + phi[None, :, i, 1, None] * v0 for i in range(2)]
    forced = jnp.einsum("tsi,csk->ictk", jnp.asarray(g, f.dtype), f)
    return jnp.concatenate([free[0] + forced[0], free[1] + forced[1]], -1)


def _smooth_max(x, tau, axis=-1):
    return tau * jax.nn.logsumexp(x / tau, axis=axis)


def _faces(below, above):
    """(..., d) slacks below lo and above hi -> (..., 2d) in face order 2k, 2k+1 (verify.Plan)."""
    return jnp.stack([below, above], -1).reshape(*below.shape[:-1], 2 * below.shape[-1])


def _slacks(cfg: RelaxConfig, inst: Instance, p: jax.Array):
    """Face slacks (>= 0 outside) of every box: p (C, T, d) for steps 1..T ->
    static (C, B, T, 2d) with mask (C, B, T), moving (C, I, K, 2d) with mask (C, I, K) for
    steps 1..K, K = `cfg.moving_steps` (after it no moving box counts)."""
    steps = jnp.arange(1, cfg.horizon + 1)
    lo, hi = inst.box_lo[None, :, None], inst.box_hi[None, :, None]
    pb = p[:, None]
    static = _faces(lo - pb, pb - hi)
    static_mask = inst.active[:, None, None] & inst.box_active[None, :, None] & (steps >= inst.box_from[:, None])[None]
    K = cfg.horizon if cfg.moving_steps is None else cfg.moving_steps
    mlo, mhi, pm = inst.moving_lo[None, :, 1 : K + 1], inst.moving_hi[None, :, 1 : K + 1], pb[:, :, :K]
    moving = _faces(mlo - pm, pm - mhi)
    moving_mask = inst.active[:, None, None] & (inst.moving_active[:, None] & (steps[:K] <= inst.moving_until[:, None]))[None]
    return static, static_mask, moving, moving_mask


def _pairs(n: int):
    i, j = np.triu_indices(n, 1)
    return jnp.asarray(i), jnp.asarray(j)


def arrival_steps(cfg: RelaxConfig, inst: Instance, states: jax.Array) -> jax.Array:
    """(C,) the first step from which each vehicle stays in its goal window; -1 never."""
    d = cfg.dim
    inside = jnp.all(jnp.abs(states[..., :d] - inst.goal[:, None]) <= cfg.vehicle.goal_tolerance, -1)  # (C, T+1)
    trailing = jnp.sum(jnp.cumprod(inside[:, ::-1], axis=1), axis=1)
    return jnp.where(trailing > 0, cfg.horizon + 1 - trailing, -1)


def violations(cfg: RelaxConfig, inst: Instance, states: jax.Array, controls: jax.Array):
    """The largest excess of a plan over the MILP's constraints (verify.constraints), with
    hard maxima and no margin (m or m/s; 0 for a plan the exact check accepts, up to
    rounding): (C,) over each vehicle's own constraints, and () over the coupling ones
    (separation, formation)."""
    lim, d = cfg.vehicle, cfg.dim
    p, v = states[:, 1:, :d], states[:, 1:, d:]
    normals = hgon_normals(lim.n_faces)
    own = [jnp.max(jnp.max(v[..., :2] @ normals.T, -1) - lim.v_max, -1),
           jnp.max(jnp.max(controls[..., :2] @ normals.T, -1) - lim.f_max, -1)]
    if d == 3:
        own.append(jnp.max(jnp.maximum(v[..., 2] - lim.vz_max, lim.vz_min - v[..., 2]), -1))
        own.append(jnp.max(jnp.maximum(controls[..., 2] - lim.fz_max, lim.fz_min - controls[..., 2]), -1))
    arrival = arrival_steps(cfg, inst, states)
    if lim.v_min > 0:
        before = jnp.arange(1, cfg.horizon + 1)[None] < jnp.where(arrival < 0, cfg.horizon + 1, arrival)[:, None]
        own.append(jnp.max(jnp.where(before, lim.v_min - jnp.max(v[..., :2] @ normals.T, -1), 0.0), -1))
    own.append(jnp.max(jnp.maximum(inst.position_min - p, p - inst.position_max), (-2, -1)))
    own.append(box_excess(cfg, inst, p))
    # never arrives: by how far it misses the window at T (as the exact check reports it)
    own.append(jnp.where(arrival < 0, jnp.max(jnp.abs(states[:, -1, :d] - inst.goal), -1) - lim.goal_tolerance, 0.0))
    own = jnp.where(inst.active, jnp.max(jnp.maximum(jnp.stack(own), 0.0), 0), 0.0)
    coupled = [jnp.zeros(())]
    i, j = _pairs(inst.start.shape[0])
    if i.size:
        gap = jnp.max(jnp.abs(p[i] - p[j]), -1) - inst.separation
        coupled.append(jnp.max(jnp.where((inst.active[i] & inst.active[j])[:, None], -gap, 0.0)))
    if cfg.formation:
        off = jnp.max(jnp.abs(p - p[:1] - inst.formation[:, None]), -1) - inst.formation_tolerance  # (C, T)
        coupled.append(jnp.max(jnp.where(inst.active[:, None] & inst.formation_on[None, 1:], off, 0.0)))
    return own, jnp.maximum(jnp.max(jnp.stack(coupled)), 0.0)


def box_depths(cfg: RelaxConfig, inst: Instance, p: jax.Array, near_term: float = 0.0
               ) -> tuple[jax.Array, jax.Array]:
    """(C,) m each, how deep each vehicle goes into any static box or revealed pop-up, and
    into any moving box that counts, at positions p (C, T, d) of steps 1..T; 0 outside.
    near_term > 0 (steps): the depth at step k counts exp(-(k-1)/near_term) of itself."""
    static, sm, moving, mm = _slacks(cfg, inst, p)

    def deepest(slack, mask):
        depth = jnp.max(jnp.where(mask, -jnp.max(slack, -1), 0.0), -2, initial=0.0)  # (C, steps)
        if near_term > 0:
            depth = depth * jnp.exp(-jnp.arange(depth.shape[-1]) / near_term)
        return jnp.max(depth, -1, initial=0.0)

    return deepest(static, sm), deepest(moving, mm)


def box_excess(cfg: RelaxConfig, inst: Instance, p: jax.Array) -> jax.Array:
    """(C,) m how deep each vehicle goes into any box that counts (static, pop-up, moving),
    at positions p (C, T, d) of steps 1..T; 0 outside all of them."""
    return jnp.maximum(*box_depths(cfg, inst, p))


def violation(cfg: RelaxConfig, inst: Instance, states: jax.Array, controls: jax.Array) -> jax.Array:
    """() the largest excess over any constraint (see `violations`)."""
    own, coupled = violations(cfg, inst, states, controls)
    return jnp.maximum(jnp.max(own), coupled)


def _loss(cfg: RelaxConfig, inst: Instance, w: jax.Array, arrive: jax.Array, mu, tau):
    """ε·fuel + μ·(squared hinges of every constraint), for a plan that must hold its goal
    window from step `arrive` (C,) on."""
    lim, d, T = cfg.vehicle, cfg.dim, cfg.horizon
    f = _force(cfg, w)
    states = _rollout(cfg, inst, f)
    p, v = states[:, 1:, :d], states[:, 1:, d:]
    m, hinge = cfg.margin, lambda x: jnp.square(jax.nn.relu(x))
    on = inst.active[:, None]
    steps = jnp.arange(1, T + 1)
    speed = v[..., :2] @ hgon_normals(lim.n_faces).T
    pen = jnp.sum(on[..., None] * hinge(speed - lim.v_max + 0.01))
    if d == 3:
        pen += jnp.sum(on * (hinge(v[..., 2] - lim.vz_max + 0.01) + hinge(lim.vz_min + 0.01 - v[..., 2])))
    if lim.v_min > 0:
        pen += jnp.sum((on & (steps[None] < arrive[:, None])) * hinge(lim.v_min + 0.01 - _smooth_max(speed, 0.1)))
    pen += jnp.sum(on[..., None] * (hinge(inst.position_min + m - p) + hinge(p - inst.position_max + m)))
    static, sm, moving, mm = _slacks(cfg, inst, p)
    pen += (STATIC_WEIGHT if cfg.safety_first else 1.0) * jnp.sum(sm * hinge(m - _smooth_max(static, tau)))
    pen += jnp.sum(mm * hinge(m - _smooth_max(moving, tau)))
    i, j = _pairs(inst.start.shape[0])
    if i.size:
        dist = jnp.sqrt(jnp.square(p[i] - p[j]) + 1e-6) - inst.separation
        pen += jnp.sum((inst.active[i] & inst.active[j])[:, None] * hinge(m - _smooth_max(dist, tau)))
    if cfg.formation:
        form_margin = jnp.minimum(m, inst.formation_tolerance / 2)
        off = jnp.abs(p - p[:1] - inst.formation[:, None]) - inst.formation_tolerance + form_margin
        pen += jnp.sum((on & inst.formation_on[None, 1:])[..., None] * hinge(off))
    hold = (on & (steps[None] >= arrive[:, None]))[..., None]
    pen += jnp.sum(hold * hinge(jnp.abs(p - inst.goal[:, None]) - lim.goal_tolerance + m))
    fuel = inst.fuel_weight * jnp.sum(on[..., None] * jnp.sqrt(jnp.square(f) + 1e-6))
    return fuel + mu * pen


def earliest_arrival(cfg: RelaxConfig, inst: Instance) -> jax.Array:
    """(C,) a lower bound on each vehicle's arrival step: the horizontal distance to the
    goal window at the speed limit or, in 3-D, the vertical one at the climb or descent
    limit, whichever takes longer (the default UAV climbs at 5 m/s and cruises at 35: near the goal,
    a climb left to do is what decides when it can arrive)."""
    lim = cfg.vehicle
    gap = inst.goal - inst.start[:, : cfg.dim]
    steps = (jnp.sqrt(jnp.sum(jnp.square(gap[:, :2]), -1)) - lim.goal_tolerance) / (lim.v_max * cfg.dt)
    if cfg.dim == 3:
        rate = jnp.where(gap[:, 2] > 0, lim.vz_max, -lim.vz_min)
        steps = jnp.maximum(steps, (jnp.abs(gap[:, 2]) - lim.goal_tolerance) / (rate * cfg.dt))
    return jnp.clip(jnp.ceil(steps), 0, cfg.horizon).astype(jnp.int32)


def steered(cfg: RelaxConfig, s0: jax.Array, via: jax.Array, goal: jax.Array, n_steps: int) -> jax.Array:
    """Forces (n_steps, d) N of ONE vehicle from state s0 (2d,): fly at each via point
    (V, d) in turn, then at the goal, braking in time (the `straight` planner's law)."""
    lim, d = cfg.vehicle, cfg.dim
    ad, bd = discretize(d, cfg.dt, lim.mass, lim.damping)
    cruise = 0.97 * lim.v_max
    targets = jnp.concatenate([via, goal[None]])

    def step(carry, _):
        s, k = carry
        p = s[:d]
        for _ in range(via.shape[0]):  # a via point counts as passed within a step's flight of it
            k = k + ((k < via.shape[0]) & (jnp.sqrt(jnp.sum((targets[k] - p) ** 2)) <= cruise * cfg.dt))
        # no faster than what covers the distance left in one step, (v + v')/2 dt <= d:
        # on a coarse plan grid the steering law alone overshoots the goal every step
        left = jnp.maximum(jnp.sqrt(jnp.sum((goal - p) ** 2)) - 0.5 * lim.goal_tolerance, 0.0)
        near = jnp.maximum(2 * left / cfg.dt - jnp.sqrt(jnp.sum(s[d:] ** 2)), 0.0)
        f = steer(lim, cfg.dt, p, s[d:], targets[k], goal, jnp.minimum(cruise, near))
        return (ad @ s + bd @ f, k), f

    return jax.lax.scan(step, (s0, jnp.int32(0)), None, length=n_steps)[1]


def initial(cfg: RelaxConfig, inst: Instance, key) -> jax.Array:
    """w of every restart (R, C, T, d): `steered` by via points. Restart 0 flies the
    straight line; the others fly at a via point halfway, off the line by ±`spread` × the
    route length at random, so that the restarts start on different sides of the boxes in
    the way, except that for a vehicle whose straight route crosses boxes restart 1 passes
    them on the nearer side and restart 2 on the other (`_beside`): a box near the start
    is seldom cleared by a random via point halfway along, and the gradient cannot turn a
    plan that runs through a box's middle to either side of it."""
    d = cfg.dim
    route = inst.goal - inst.start[:, :d]
    length = jnp.sqrt(jnp.sum(route[:, :2] ** 2, -1, keepdims=True) + 1e-9)
    lateral = jnp.concatenate([jnp.stack([-route[:, 1], route[:, 0]], -1) / length, jnp.zeros_like(route[:, 2:])], -1)
    offset = cfg.spread * jax.random.uniform(key, (cfg.restarts, route.shape[0], 1), minval=-1.0, maxval=1.0)
    offset = offset.at[0].set(0.0)
    via = inst.start[None, :, :d] + 0.5 * route[None] + offset * length[None] * lateral[None]  # (R, C, d)
    via = jnp.repeat(via[:, :, None], 2, axis=2)  # (R, C, 2, d): both at the one via point
    crosses, sides = jax.vmap(lambda s, g: _beside(cfg, inst, s, g))(inst.start[:, :d], inst.goal)  # (C,), (2, C, 2, d)
    n = min(2, cfg.restarts - 1)
    via = via.at[1 : 1 + n].set(jnp.where(crosses[None, :, None, None], jnp.moveaxis(sides, 1, 0)[:n], via[1 : 1 + n]))
    fly = lambda s0, v, goal: steered(cfg, s0, v, goal, cfg.horizon)
    forces = jax.vmap(lambda v: jax.vmap(fly)(inst.start, v, inst.goal))(via)
    return unforce(cfg, forces)


def _beside(cfg: RelaxConfig, inst: Instance, start: jax.Array, goal: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Whether ONE vehicle's straight route start -> goal (d,) m crosses any active box
    horizontally, and the via points (2 sides, 2, d) m of a route that passes every box it
    crosses (as one obstacle: boxes touch or overlap) on the nearer side, then of one on
    the farther side: across the route a tenth of the route length beyond the boxes'
    farthest extent, where the first of them begins along the route and where the last
    ends, at the route's height."""
    d = cfg.dim
    route = goal - start
    length = jnp.sqrt(jnp.sum(route[:2] ** 2) + 1e-9)
    lo, hi = inst.box_lo[:, :2], inst.box_hi[:, :2]  # (B, 2), with the corner margin
    # the slab test: the segment's parameter range inside each box, per axis
    safe = jnp.where(jnp.abs(route[:2]) < 1e-9, 1e-9, route[:2])
    t1, t2 = (lo - start[:2]) / safe, (hi - start[:2]) / safe
    enter, leave = jnp.max(jnp.minimum(t1, t2), -1), jnp.min(jnp.maximum(t1, t2), -1)
    crosses = inst.box_active & (enter <= leave) & (leave >= 0) & (enter <= 1)
    centre, half = (lo + hi) / 2 - start[:2], (hi - lo) / 2
    along_unit, across = route[:2] / length, jnp.array([-route[1], route[0]]) / length
    offset, reach = centre @ across, half @ jnp.abs(across)  # (B,) m across the route
    left = jnp.max(jnp.where(crosses, offset + reach, -jnp.inf), initial=-jnp.inf) + 0.1 * length
    right = jnp.min(jnp.where(crosses, offset - reach, jnp.inf), initial=jnp.inf) - 0.1 * length
    middle, extent = centre @ along_unit, half @ jnp.abs(along_unit)  # (B,) m along the route
    first = jnp.clip(jnp.min(jnp.where(crosses, middle - extent, jnp.inf), initial=jnp.inf), 0.0, length)
    last = jnp.clip(jnp.max(jnp.where(crosses, middle + extent, -jnp.inf), initial=-jnp.inf), 0.0, length)
    along = jnp.stack([first, last]) / length  # (2,) fractions of the route
    sideways = jnp.stack([left, right])
    # 0, not ±inf, where nothing is crossed: `initial` discards these via points then, but
    # their gradient would still be 0·inf = NaN through the via point's position
    sideways = jnp.where(jnp.any(crosses), jnp.where(-right < left, sideways[::-1], sideways), 0.0)  # nearer first
    xy = start[:2] + along[None, :, None] * route[:2] + sideways[:, None, None] * across  # (2, 2, 2)
    z = jnp.broadcast_to((start[2:] + along[:, None] * route[2:])[None], (2, 2, d - 2))
    return jnp.any(crosses), jnp.concatenate([xy, z], -1)


def relax(cfg: RelaxConfig, inst: Instance, key) -> Relaxed:
    """The relaxation's best plan for ONE instance.

    Every restart (a homotopy guess) and every candidate arrival step (the vehicle's
    earliest possible arrival + each of `cfg.arrival_offsets`) is descended in the same
    vmap; each vehicle then takes its cheapest candidate that meets its own constraints,
    and when those pieces conflict (separation, formation) the best joint candidate wins.
    """
    return refine(cfg, inst, initial(cfg, inst, key))[0]


def descents(cfg: RelaxConfig, inst: Instance, starts: jax.Array, arrivals=None) -> jax.Array:
    """Every descent of `refine`, unranked: w (R K, C, T, d) of each start w (R, C, T, d)
    descended for each candidate arrival step (K, C) (default: `relax`'s)."""
    n = cfg.iterations
    frac = jnp.arange(n) / max(n - 1, 1)
    mus = cfg.penalty[0] * (cfg.penalty[1] / cfg.penalty[0]) ** frac
    taus = cfg.temperature[0] * (cfg.temperature[1] / cfg.temperature[0]) ** frac
    lim = cfg.vehicle
    rate = cfg.learning_rate / (lim.f_max / lim.mass * cfg.dt**2 * cfg.horizon**2 / 2)
    # a short second-moment memory: the penalty weight grows 1000-fold, and a long memory of
    # its early gradients would freeze the cost's small ones; eps_root keeps the gradient
    # THROUGH the descent finite where a second moment is 0 (an inactive vehicle's forces)
    opt = optax.adam(optax.cosine_decay_schedule(rate, n, alpha=0.1), b2=0.9, eps_root=1e-18)
    if arrivals is None:
        arrivals = earliest_arrival(cfg, inst)[None] + jnp.asarray(cfg.arrival_offsets)[:, None]
    arrivals = jnp.minimum(arrivals, cfg.horizon)

    def descend(w, arrive):
        grad = jax.grad(lambda w, mu, tau: _loss(cfg, inst, w, arrive, mu, tau))

        def step(carry, schedule):
            w, state = carry
            updates, state = opt.update(grad(w, *schedule), state, w)
            return (optax.apply_updates(w, updates), state), None

        return jax.lax.scan(step, (w, opt.init(w)), (mus, taus))[0][0]

    ws = jax.vmap(lambda w: jax.vmap(lambda a: descend(w, a))(arrivals))(starts)  # (R, K, C, T, d)
    return ws.reshape(-1, *ws.shape[2:])


def refine(cfg: RelaxConfig, inst: Instance, starts: jax.Array, arrivals=None, incumbent=None
           ) -> tuple[Relaxed, jax.Array]:
    """`relax` from given starts w (R, C, T, d) (a warm start: R = 1, the previous plan's
    w) instead of the straight line and random via points, for the candidate arrival steps
    `arrivals` (K, C) (default: `relax`'s): the best plan and its w (C, T, d). An
    `incumbent` w (C, T, d) is a candidate as it is, not descended, and wins ties: a
    re-plan keeps a plan that still holds rather than trade it for an equal one."""
    ws = descents(cfg, inst, starts, arrivals)
    if incumbent is not None:
        ws = jnp.concatenate([incumbent[None], ws])  # first: argmin keeps the first of equals
    parts = jax.vmap(lambda w: _result(cfg, inst, w))(ws)  # (R K, ...)
    own, _ = jax.vmap(lambda r: violations(cfg, inst, r.states, r.controls))(parts)
    held = lambda excess: excess <= 1e-9
    ranked = lambda excess: jnp.where(held(excess), 0.0, 1e6 + excess)
    def first(depth):
        """Safety first: any depth into a box outranks every other excess, the deeper the
        worse; a static box's or revealed pop-up's depth (..., 0) counts `STATIC_WEIGHT`
        times an intruder box's (..., 1); the depths are `cfg.near_term`'s."""
        predicted = jnp.where(depth[..., 1] <= cfg.prediction_tolerance, 0.0, depth[..., 1])
        deepest = jnp.maximum(STATIC_WEIGHT * depth[..., 0], predicted)
        return jnp.where(held(deepest), 0.0, 1e9 * (1.0 + deepest)) if cfg.safety_first else 0.0

    def depth_of(r):
        return jnp.stack(box_depths(cfg, inst, r.states[:, 1:, : cfg.dim], cfg.near_term), -1) * inst.active[:, None]

    depth = jax.vmap(depth_of)(parts)  # (R K, C, 2)
    # per vehicle: its cheapest candidate among those that keep its own constraints
    per_vehicle = first(depth) + ranked(own) + jnp.where(parts.arrival_step < 0, 1e3, parts.arrival_step)
    pick = jnp.argmin(per_vehicle, axis=0)  # (C,)
    mixed_w = ws[pick, jnp.arange(ws.shape[1])]
    mixed = _result(cfg, inst, mixed_w)
    joint = jnp.argmin(first(jnp.max(depth, -2)) + ranked(parts.violation) + parts.cost)
    best = jax.tree_util.tree_map(lambda a: a[joint], parts)
    use_mixed = held(mixed.violation) | (mixed.violation <= best.violation)
    if cfg.safety_first:
        mixed_depth, best_depth = first(jnp.max(depth_of(mixed), 0)), first(jnp.max(depth[joint], 0))
        use_mixed = jnp.where(mixed_depth == best_depth, use_mixed, mixed_depth < best_depth)
    choose = lambda a, b: jnp.where(use_mixed, a, b)
    return jax.tree_util.tree_map(choose, mixed, best), choose(mixed_w, ws[joint])


def _result(cfg: RelaxConfig, inst: Instance, w) -> Relaxed:
    return plan_of(cfg, inst, _force(cfg, w))


def plan_of(cfg: RelaxConfig, inst: Instance, f: jax.Array) -> Relaxed:
    """The plan that flies forces f (C, T, d) N, with its MILP cost and exact violation."""
    d = cfg.dim
    states = _rollout(cfg, inst, f)
    arrival = arrival_steps(cfg, inst, states)
    fuel = jnp.sum(inst.active[:, None, None] * jnp.abs(f))
    late = jnp.where(arrival < 0, cfg.horizon + 1, arrival)  # never arriving costs more than arriving at T
    cost = jnp.sum(jnp.where(inst.active, late, 0)) + inst.fuel_weight * fuel
    # the face with the most room, per box and step (plan order: static, pop-ups, moving)
    p = states[..., :d][:, None]  # (C, 1, T+1, d)
    static = _faces(inst.box_lo[None, :, None] - p, p - inst.box_hi[None, :, None])
    moving = _faces(inst.moving_lo[None] - p, p - inst.moving_hi[None])
    faces = jnp.argmax(jnp.concatenate([static, moving], 1), -1)
    return Relaxed(states, f, arrival, cost, violation(cfg, inst, states, f), faces)


@partial(jax.jit, static_argnames=("cfg",))
def relax_batch(cfg: RelaxConfig, instances: Instance, key) -> Relaxed:
    """`relax` over a batch of instances (leading axis), one key per instance."""
    keys = jax.random.split(key, instances.start.shape[0])
    return jax.vmap(lambda inst, k: relax(cfg, inst, k))(instances, keys)


def to_plan(result: Relaxed, inst: Instance, problem: verify.Problem) -> verify.Plan:
    """ONE instance's relaxed plan as a verify.Plan of the problem's real vehicles and boxes
    (the instance's masks say which they are, in order)."""
    r, inst = (jax.tree_util.tree_map(np.asarray, x) for x in (result, inst))
    vehicles = np.flatnonzero(inst.active)
    boxes = np.flatnonzero(np.concatenate([inst.box_active, inst.moving_active]))
    n_boxes = len(problem.static_boxes) + len(problem.popups) + len(problem.moving_boxes)
    if len(vehicles) != len(problem.vehicles) or len(boxes) != n_boxes:
        raise ValueError("to_plan: the instance's masks do not match the problem's vehicles and boxes")
    arrival = r.arrival_step[vehicles]
    return verify.Plan(r.states[vehicles].astype(float), r.controls[vehicles].astype(float),
                       None if np.any(arrival < 0) else arrival.astype(np.int64),
                       r.active_face[vehicles][:, boxes].astype(np.int64))


# ---------------------------------------------------------------- planner=relax


def scenario_config(setup: Setup) -> RelaxConfig:
    """The RelaxConfig of `planner=relax`: the scenario's vehicle on the plan grid, the
    planner's schedule (errors name the planner's field)."""
    cfg, pl = setup.scenario, setup.planner
    try:
        return RelaxConfig(dim=cfg.dim, dt=cfg.dt * pl.step, horizon=plan_horizon(cfg, pl.step), vehicle=cfg.vehicle,
                           iterations=pl.iterations, restarts=pl.restarts, learning_rate=pl.learning_rate,
                           margin=pl.margin, arrival_offsets=tuple(pl.arrival_offsets),
                           moving_steps=lookahead_steps(cfg, pl.step, pl.lookahead),  # = from_scenario's until
                           formation=cfg.formation != "none")
    except ValueError as e:
        raise ValueError(str(e).replace("relax.", "planner.", 1)) from None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Planned:
    """What `planner=relax` decided for one scenario, on its plan grid (T/step + 1 steps).

    instance: the relaxed problem; plan: the relaxation's plan; intruder_centre,
    intruder_half: (I, T/step + 1, d) m the predicted intruder boxes (before the corner
    margin); known: (I,) bool, the intruders that had reported when the plan was made;
    until: () int, the last plan step the intruder boxes count; replans: () int, how many
    plans were made (1: open loop; the closed loop's `plan` is the flight it committed to,
    see `uavjax.plan.closed_loop`).
    """

    instance: Instance
    plan: Relaxed
    intruder_centre: jax.Array
    intruder_half: jax.Array
    known: jax.Array
    until: jax.Array
    replans: jax.Array


def plan(setup: Setup, scenario, track_, received, key, solve=None) -> tuple[Trajectory, Planned]:
    """`planner=relax` for ONE scenario: at step 0, predict every intruder the tracker has a
    report of (box: `Setup.intruder_half`, the `planner.protect` volume, + 2σ, thesis 3.34),
    plan the scenario's MILP on the plan grid (`solve(cfg, inst, key) -> Relaxed`; default
    the relaxation, `planner=choice` the discrete-choice planner), and fly the plan's forces,
    each held for `step` scenario steps (zero-order hold, so the flight passes exactly
    through the plan's states)."""
    cfg, step = setup.scenario, setup.planner.step
    boxes = intruder_boxes(setup.axis_model(), track_, 0, cfg.horizon, setup.intruder_half(), every=step,
                           turn_steps=setup.tracking.turn_steps(cfg.dt))
    known = received[0]
    inst = from_scenario(setup, scenario, boxes, known)
    result = (solve or relax)(scenario_config(setup), inst, key)
    controls = jnp.repeat(result.controls, step, axis=1)
    ad, bd = discretize(cfg.dim, cfg.dt, cfg.vehicle.mass, cfg.vehicle.damping)
    states = jax.vmap(lambda s0, u: rollout(ad, bd, s0, u))(scenario.uav_start, controls)
    until = jnp.asarray(lookahead_steps(cfg, step, setup.planner.lookahead), jnp.int32)
    return Trajectory(states, controls), Planned(inst, result, boxes[0], boxes[1], known, until, jnp.asarray(1, jnp.int32))


# ---------------------------------------------------------------- sensitivities


def tracked_boxes(cfg: RelaxConfig, tracker: TrackerConfig, path: jax.Array, report_error: jax.Array, adsb_sigma,
                  vel_sigma, half_size: float):
    """The intruder's box per step as the planner sees it (the `planner=relax` pipeline for
    one intruder): one ADS-B report at step 0, the true position and velocity plus
    adsb_sigma·ε m and vel_sigma·ε m/s (ε = report_error (2, d)), Kalman-filtered (thesis
    3.2.1) with that report noise and predicted over the horizon; centres = the predicted
    positions (T+1, d), half-sizes = half_size + 2σ (T+1, d) (thesis 3.34). Differentiable
    in the path and both σ."""
    d = cfg.dim
    velocity = jnp.gradient(path, cfg.dt, axis=0)
    pos = path[:1] + adsb_sigma * report_error[:1]
    vel = velocity[:1] + vel_sigma * report_error[1:]
    model = axis_models(tracker, cfg.dt, jnp.full(d, adsb_sigma), jnp.full(d, vel_sigma))
    estimate = track(tracker, model, pos[:, None], vel[:, None], jnp.ones((1, 1), bool))  # one intruder
    centre, half = intruder_boxes(model, estimate, 0, cfg.horizon, half_size)
    return centre[0], half[0]


def encounter(cfg: RelaxConfig, inst: Instance, intruder: jax.Array, speed_scale, adsb_sigma, half_size: float,
              tracker: TrackerConfig | None = None, report_error=None, vel_sigma: float = 1.0,
              margin: float = 0.0) -> Instance:
    """`inst` with its first moving box replaced by one intruder: its true path (T+1, d)
    flown `speed_scale` times as fast about the middle step, seen through one noisy ADS-B
    report and the tracker (`tracked_boxes`; report_error defaults to a 1-σ error along
    every axis; tracker defaults to `TrackerConfig()`), inflated by `margin` (the corner
    margin)."""
    error = jnp.ones((2, cfg.dim)) if report_error is None else report_error
    path = true_path(intruder, speed_scale)
    centre, half = tracked_boxes(cfg, tracker or TrackerConfig(), path, error, adsb_sigma, vel_sigma, half_size)
    return Instance(**{**inst.__dict__, "moving_lo": inst.moving_lo.at[0].set(centre - half - margin),
                       "moving_hi": inst.moving_hi.at[0].set(centre + half + margin),
                       "moving_active": inst.moving_active.at[0].set(True)})


def true_path(intruder: jax.Array, speed_scale) -> jax.Array:
    """The intruder's path (T+1, d) flown `speed_scale` times as fast about its middle step."""
    T = intruder.shape[0] - 1
    mid = T // 2
    tt = mid + speed_scale * (jnp.arange(T + 1) - mid)
    lo = jnp.clip(jnp.floor(tt), 0, T - 1).astype(jnp.int32)
    frac = (tt - lo)[:, None]
    return (1 - frac) * intruder[lo] + frac * intruder[lo + 1]  # linear, extrapolated at the ends


def min_separation(cfg: RelaxConfig, inst: Instance, key, intruder: jax.Array, speed_scale, adsb_sigma,
                   half_size: float, **kw) -> jax.Array:
    """() the smallest horizontal distance (m) between any vehicle's relaxed plan and the
    intruder's TRUE path, for the encounter of `encounter` (kw: its tracker, report_error,
    vel_sigma, margin)."""
    plan = relax(cfg, encounter(cfg, inst, intruder, speed_scale, adsb_sigma, half_size, **kw), key)
    gap = plan.states[:, :, :2] - true_path(intruder, speed_scale)[None, :, :2]
    dist = jnp.sqrt(jnp.sum(gap**2, -1) + 1e-9)
    return jnp.min(jnp.where(inst.active[:, None], dist, jnp.inf))


def separation_sensitivity(cfg: RelaxConfig, inst: Instance, key, intruder, speed_scale, adsb_sigma,
                           half_size: float, **kw):
    """The minimum separation and its gradient with respect to (intruder speed scale, ADS-B
    position σ), through the ADS-B report, the Kalman filter and prediction, the
    relaxation's optimisation and the rollout: (value, (d/dspeed, d/dσ))."""
    f = lambda s, g: min_separation(cfg, inst, key, intruder, s, g, half_size, **kw)
    return jax.value_and_grad(f, argnums=(0, 1))(speed_scale, adsb_sigma)

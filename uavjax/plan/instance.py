"""The plan's MILP as arrays for the JAX planners: the static settings (`RelaxConfig`), ONE
instance (`Instance`, padded to maxima with masks, from a `verify.Problem` or straight from
a JAX scenario), a plan on it (`Relaxed`), and the way back to `verify.Plan`."""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

import verify
from verify.constraints import formation_steps

from ..sim.dynamics import VehicleLimits
from ..sim.setup import Setup, plan_horizon
from .convert import corner_margin, fuel_weight, lookahead_steps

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
    formation_on: (T+1,) bool, the steps at which the formation holds. waypoint: (C, W, d)
    m, each visited (inside the goal tolerance) at some step 1..T, in any order (thesis
    3.35); waypoint_active: (C, W) bool (W >= 1: padded with unused slots).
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
    waypoint: jax.Array
    waypoint_active: jax.Array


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


def from_problem(problem: verify.Problem, n_vehicles=None, n_boxes=None, n_moving=None, n_waypoints=None
                 ) -> Instance:
    """A Problem as an Instance (numpy), padded to the given counts (for stacking)."""
    d, T, m = problem.dim, problem.horizon, problem.corner_margin
    C = n_vehicles or len(problem.vehicles)
    boxes = [(b.lo - m, b.hi + m, 1) for b in problem.static_boxes]
    boxes += [(b.lo - m, b.hi + m, max(b.reveal_step, 1)) for b in problem.popups]
    B = n_boxes if n_boxes is not None else len(boxes)
    Im = n_moving if n_moving is not None else len(problem.moving_boxes)
    W = max((len(v.waypoints) for v in problem.vehicles), default=0) if n_waypoints is None else n_waypoints
    if C < len(problem.vehicles) or B < len(boxes) or Im < len(problem.moving_boxes) or any(
            len(v.waypoints) > W for v in problem.vehicles):
        raise ValueError("from_problem: the padding counts must hold the problem's vehicles, boxes and waypoints")
    W = max(W, 1)  # one slot at least, unused: `jax.lax.map` cannot batch a zero-size axis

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
        waypoint=np.stack([pad(list(v.waypoints), W, (d,)) for v in problem.vehicles] + [np.zeros((W, d))] * (
            C - len(problem.vehicles))),
        waypoint_active=np.arange(W)[None] < np.asarray([len(v.waypoints) for v in problem.vehicles]
                                                         + [0] * (C - len(problem.vehicles)))[:, None],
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
        waypoint=jnp.zeros((cfg.max_uavs, 1, d)),  # the encounter families have none (one unused slot,
        waypoint_active=jnp.zeros((cfg.max_uavs, 1), bool),  # as `from_problem` pads)
    )


def stack(instances: list[Instance]) -> Instance:
    """A batch (leading axis) of same-shaped instances."""
    return jax.tree_util.tree_map(lambda *a: np.stack(a), *instances)


def take(batch, i: int):
    """Item i of a batched pytree (an Instance or a Relaxed)."""
    return jax.tree_util.tree_map(lambda a: a[i], batch)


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

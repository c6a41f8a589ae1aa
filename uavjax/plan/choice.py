"""The batched planner as discrete choice + one exact convex solve (docs/models.md,
"Discrete choice + one convex solve").

ONE instance at a time (vmap at the edge). The discrete choice (per box and step the face
a vehicle stays outside of, per vehicle pair and step the separation face, the arrival
step, the minimum-speed face, the step each waypoint is visited) is read off a path
(`choice_of`: the face with the most room), and the LP of that choice (`fixed`) is solved
exactly by an interior point (`interior`). The path starts as `starts.initial`'s (the
straight line, past the crossed boxes on the nearer and the farther side, random via
points; the waypoints first) and is improved by sequential convex programming:
1. `approach_rounds` rounds: the faces read off the path, the goal window held at T only,
   the faces (and window) SOFT, a cost `soft` × the distance outside them, and the pull
   `pull` × Σ_t |p_t - g|₁ drawing the plan to its goal as early as it can. The plan meets
   the faces read off it (they have the most room), so each round's plan is feasible for
   the next round's faces: the rounds slide the path out of the boxes and forward in time.
2. `earlier_rounds` rounds the same, from each vehicle's `keep` best paths of the
   approach only (held first, then the earliest arrival, then the least fuel: `rank`),
   the goal window soft from one step before the arrival of the last round where that
   plan held (an exact penalty: where an earlier arrival is possible, the plan makes it,
   else it stays as early as it can get). More starts find more ways round the boxes;
   the earlier rounds only pull a way found earlier in time, so one way each does about
   as well. Each round moves the arrival at most a step, so there are 5 of them: with a
   minimum speed, the eval's plans come out of the approach late (4 starts keeping 1:
   113 Newton steps an instance; docs/models.md).
   The minimum speed holds in these rounds until the path reaches its goal window, not
   until the target: in the approach, whose target is T, it would keep a vehicle flying.
Without a formation, each vehicle's LP of a round is solved alone: every other vehicle is
a moving box of half the separation about the two vehicles' midpoint on the last path
(`_alone`), so that a round is C LPs of T·d variables where one joint LP would factor a
matrix of C·T·d (a formation's vehicles, which move as one, are solved as one LP).
Each round's LP differs from the one before only in some faces, boxes and the goal
window, so after each start's first round (a cold interior point, 10 Newton steps) a
round starts from the last one's primal-dual point and takes `round_iterations` (7).
Per vehicle, the plan that meets its own constraints exactly and arrives first wins (a
formation's vehicles take theirs from one plan, the best summed); the vehicles' plans are
put together, their choice read off again and solved as one LP with
every constraint hard, at those arrivals, started from those plans (10 steps). Its plan
is the answer, feasible when it meets every constraint exactly (no margin); an instance
whose plan does not flies it, reported as infeasible.

In a closed loop (`replan`) a re-plan starts from the last plan, shifted on: one soft
round from it, from a few fresh paths and, for a vehicle in conflict, from the shifted
plan flown slower (waiting behind an intruder) and faster (passing ahead of it), each
vehicle's best of those and of the shifted plan itself flown; no joint solve. A padding
vehicle's LPs are never solved, nor those that cannot change a re-plan (`compaction`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..sim.dynamics import hgon_normals
from . import compaction, fixed, interior
from .instance import Instance, Relaxed, RelaxConfig
from .starts import initial, to_force
from .violations import box_depths, face_slacks, plan_of, vehicle_pairs, violations, waypoint_distances


@dataclass(frozen=True)
class ChoiceConfig:
    """Static settings of the planner.

    starts: paths to start from per vehicle (`starts.initial`'s restarts); keep: how many
    of them each vehicle takes on from the approach to the earlier rounds; approach_rounds,
    earlier_rounds: the soft rounds (see the module docstring); pull 1/m: the weight of
    Σ_t |p_t - g|₁ against the fuel (1/N); soft 1/m: the weight of the distance outside a
    soft face or goal window; solver: the interior point of every LP, its `iterations` those
    of a cold start (each start's first round); round_iterations: the Newton steps of every
    later round, warm-started from the round before; hard_iterations: those of the last
    joint solve, started from the picked plans' positions (the duals cold);
    replan_starts: the paths a re-plan (`replan`) starts from: the last plan shifted on and
    replan_starts - 1 of `starts.initial`'s from the current states; replan_iterations: the
    Newton steps of its one soft round, started from each path's positions; static_weight:
    in it, a static box's or revealed pop-up's faces weigh static_weight × soft (an
    intruder's predicted box may be entered to keep out of them, never the other way);
    replan_rates: more paths a re-plan starts from, for a vehicle whose shifted plan breaks a
    constraint: the shifted plan flown at each rate × its speed (`_warped`: < 1 waits behind
    an intruder, > 1 passes ahead of it).
    """

    starts: int = 4
    keep: int = 1
    approach_rounds: int = 2
    earlier_rounds: int = 5
    pull: float = 1.0
    soft: float = 100.0
    solver: interior.InteriorConfig = field(default_factory=lambda: interior.InteriorConfig(iterations=10))
    round_iterations: int = 7
    hard_iterations: int = 10
    replan_starts: int = 3
    replan_iterations: int = 10
    static_weight: float = 10.0
    replan_rates: tuple[float, ...] = (0.6, 0.8, 1.25)

    @property
    def newton_steps(self) -> int:
        """Newton steps per instance: each start's cold round and warm approach rounds, the
        kept paths' earlier rounds, then the joint solve."""
        approach = self.starts * (self.solver.iterations + (self.approach_rounds - 1) * self.round_iterations)
        return approach + self.keep * self.earlier_rounds * self.round_iterations + self.hard_iterations

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"choice.{name}: {reason}, got {getattr(self, name)}")

        if self.starts < 1:
            bad("starts", "must be >= 1")
        if not 1 <= self.keep <= self.starts:
            bad("keep", f"must be in [1, starts = {self.starts}]")
        if self.approach_rounds < 1:
            bad("approach_rounds", "must be >= 1")
        if not self.static_weight >= 1:
            bad("static_weight", "must be >= 1")
        if not all(r > 0 for r in self.replan_rates):
            bad("replan_rates", "must all be > 0")
        for name in ("round_iterations", "hard_iterations", "replan_starts", "replan_iterations"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        if self.earlier_rounds < 0:
            bad("earlier_rounds", "must be >= 0")
        if not self.pull > 0:
            bad("pull", "must be > 0 (1/m)")
        if not self.soft > self.pull * 10:
            bad("soft", "must exceed 10 x pull (1/m), or the pull outweighs the faces")


LP_CHUNK = 32  # vehicle LPs solved at a time (`compaction.map_where`)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Chosen:
    """The planner's answer for ONE instance: plan, its plan (its cost and exact violation;
    `Relaxed`); feasible: () bool, whether it meets every constraint exactly (violation 0);
    choice: the discrete choice it was solved for; candidates: () int, how many LPs were
    solved for it; feasible_candidates: () int, how many of their plans held (every
    vehicle's own constraints in the soft rounds, every constraint in the last solve)."""

    plan: Relaxed
    feasible: jax.Array
    choice: fixed.Choice
    candidates: jax.Array
    feasible_candidates: jax.Array


def choice_of(cfg: RelaxConfig, inst: Instance, positions: jax.Array, velocities: jax.Array, arrival) -> fixed.Choice:
    """The choice a path takes: positions, velocities (C, T+1, d) at steps 0..T; arrival
    (C,) int. Per box, pair and step the face with the most room; the H-gon face the
    velocity points along for the minimum speed; per waypoint the step nearest it, or,
    where the path misses it there still heading for it, the step after (a plan can always
    reach a point later by slowing, not always sooner)."""
    p = positions[:, None]
    static = face_slacks(inst.box_lo[None, :, None] - p, p - inst.box_hi[None, :, None])
    moving = face_slacks(inst.moving_lo[None] - p, p - inst.moving_hi[None])
    box_face = jnp.argmax(jnp.concatenate([static, moving], 1), -1)[:, :, 1:]
    i, j = vehicle_pairs(positions.shape[0])
    gap = positions[i, 1:] - positions[j, 1:]
    separation_face = jnp.argmax(face_slacks(-gap, gap), -1)
    speed_face = jnp.argmax(velocities[:, 1:, :2] @ hgon_normals(cfg.vehicle.n_faces).T, -1)
    miss = waypoint_distances(inst, positions[:, 1:])  # (C, W, T)
    nearest = jnp.argmin(miss, -1) + 1  # (C, W)
    at = lambda x: jnp.take_along_axis(x, nearest[..., None], 1)  # (C, T+1, d) -> (C, W, d)
    heading_for = jnp.sum((inst.waypoint - at(positions)) * at(velocities), -1) > 0
    missed = jnp.min(miss, -1) > cfg.vehicle.goal_tolerance
    visit = jnp.minimum(nearest + (heading_for & missed), cfg.horizon)
    arrival = jnp.asarray(arrival, jnp.int32)
    return fixed.Choice(box_face.astype(jnp.int32), separation_face.astype(jnp.int32), arrival,
                        speed_face.astype(jnp.int32), visit.astype(jnp.int32), arrival)


def _reached(cfg: RelaxConfig, inst: Instance, positions: jax.Array) -> jax.Array:
    """(C,) int the first step 1..T at which each path, positions (C, T+1, d), is inside its
    goal window; T where it never is."""
    inside = jnp.all(jnp.abs(positions[:, 1:] - inst.goal[:, None]) <= cfg.vehicle.goal_tolerance, -1)  # (C, T)
    return jnp.where(jnp.any(inside, -1), jnp.argmax(inside, -1) + 1, cfg.horizon).astype(jnp.int32)


def _soft_choice(cfg: RelaxConfig, inst: Instance, states: jax.Array, target: jax.Array) -> fixed.Choice:
    """The choice of a soft round read off paths of states (C, T+1, 2d), at the target
    arrivals (C,). The minimum speed holds until the path reaches its goal window, not until
    the target: in the approach, whose target is T, it would keep every vehicle flying
    until T."""
    d = cfg.dim
    c = choice_of(cfg, inst, states[..., :d], states[..., d:], target)
    return dataclasses.replace(c, min_speed_until=jnp.minimum(target, _reached(cfg, inst, states[..., :d])))


def _alone(cfg: RelaxConfig, inst: Instance, positions: jax.Array) -> tuple[RelaxConfig, Instance]:
    """Each vehicle's own instance (leading axis C, one vehicle each) for a round of
    per-vehicle LPs, and their config. Each other vehicle becomes a moving box of
    half-size separation/2 about the midpoint of the two vehicles' positions (C, T+1, d) on
    the last path: the pair outside it on opposite faces (as `choice_of` reads them off that
    path) is separated whatever each does, so the vehicles' LPs need not be solved as one
    (C Cholesky factorisations of T·d where the joint LP has one of C·T·d)."""
    C, T = inst.start.shape[0], cfg.horizon
    others = np.array([[j for j in range(C) if j != c] for c in range(C)], int).reshape(C, C - 1)  # static
    centre = (positions[:, None] + positions[others]) / 2  # (C, C-1, T+1, d)
    half = inst.separation / 2
    K = T if cfg.moving_steps is None else cfg.moving_steps  # the intruders' boxes count to K, the pairs' to T
    shared = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (C,) + a.shape), inst)
    alone = dataclasses.replace(
        shared, start=inst.start[:, None], goal=inst.goal[:, None], active=inst.active[:, None],
        moving_lo=jnp.concatenate([shared.moving_lo, centre - half], 1),
        moving_hi=jnp.concatenate([shared.moving_hi, centre + half], 1),
        moving_until=jnp.concatenate([jnp.minimum(shared.moving_until, K), jnp.full((C, C - 1), T)], 1),
        moving_active=jnp.concatenate([shared.moving_active, inst.active[:, None] & inst.active[others]], 1),
        formation=jnp.zeros((C, 1, cfg.dim), inst.formation.dtype), waypoint=inst.waypoint[:, None],
        waypoint_active=inst.waypoint_active[:, None])
    return dataclasses.replace(cfg, moving_steps=None, formation=False), alone


def _rounds(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, states: jax.Array):
    """The soft rounds from paths of states (N, C, T+1, 2d), every round's plans: states
    (M, C, T+1, 2d), controls (M, C, T, d), each vehicle's excess over its own constraints
    (M, C; <= 0: it holds exactly) and its arrival step (M, C). Without a formation each
    vehicle's LP is solved alone (`_alone`); a formation's vehicles are solved as one LP."""
    d, T = cfg.dim, cfg.horizon
    later = dataclasses.replace(choice_cfg.solver, iterations=choice_cfg.round_iterations)

    def joint(solver, states, target, warm):
        c = _soft_choice(cfg, inst, states, target)
        return interior.iterate(cfg, solver, inst, c, choice_cfg.pull, choice_cfg.soft, warm)

    def alone(solver, states, target, warm):
        own_cfg, own = _alone(cfg, inst, states[..., :d])

        def one(i, s, a, w):
            c = _soft_choice(own_cfg, i, s[None], a[None])
            return interior.iterate(own_cfg, solver, i, c, choice_cfg.pull, choice_cfg.soft, w)

        # a padding vehicle's LP is not solved (`compaction`): no forces, its point kept
        args = (own, states, target, warm)
        shape = jax.eval_shape(lambda *a: jax.vmap(one)(*a), *args)
        fallback = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shape)
        if warm is not None:
            fallback = (fallback[0], warm)
        forces, it = compaction.map_where(one, inst.active, fallback, args, chunk=LP_CHUNK)
        return forces[:, 0], it

    lp = joint if cfg.formation else alone
    cold = jax.vmap(partial(lp, choice_cfg.solver))
    warm = jax.vmap(partial(lp, later))

    def round_(solve, carry, k):
        states, target, it = carry
        forces, it = solve(states, target, it)
        plans = jax.vmap(lambda f: plan_of(cfg, inst, f))(forces)
        own = jax.vmap(lambda r: violations(cfg, inst, r.states, r.controls)[0])(plans)
        arrival = jnp.where(plans.arrival_step < 0, T, plans.arrival_step)
        # after the approach, each round aims one step earlier where the last one held
        earlier = jnp.where(own <= 0, jnp.maximum(arrival - 1, 1), jnp.minimum(target, arrival))
        target = jnp.where(k >= choice_cfg.approach_rounds - 1, earlier, target).astype(jnp.int32)
        return (plans.states, target, it), (plans.states, plans.controls, own, arrival)

    carry, first = round_(cold, (states, jnp.full(states.shape[:2], T, jnp.int32), None), 0)
    carry, approach = jax.lax.scan(partial(round_, warm), carry, jnp.arange(1, choice_cfg.approach_rounds))
    outs = [jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, approach)]
    if choice_cfg.earlier_rounds:
        # the earlier rounds go on from the `keep` best paths of the approach, each vehicle's
        # own (a formation's: the best for all)
        score = rank(inst, *jax.tree_util.tree_map(lambda a: a[-1], outs[0])[1:])  # (N, C)
        if cfg.formation:
            carry = jax.tree_util.tree_map(lambda a: a[jnp.argsort(jnp.sum(score, 1))[: choice_cfg.keep]], carry)
        else:
            best = jnp.argsort(score, 0)[: choice_cfg.keep]  # (keep, C)
            carry = jax.tree_util.tree_map(lambda a: a[best, jnp.arange(score.shape[1])], carry)
        rounds = jnp.arange(choice_cfg.approach_rounds, choice_cfg.approach_rounds + choice_cfg.earlier_rounds)
        outs.append(jax.lax.scan(partial(round_, warm), carry, rounds)[1])
    return jax.tree_util.tree_map(lambda *a: jnp.concatenate([x.reshape(-1, *x.shape[2:]) for x in a]), *outs)


def rank(inst: Instance, controls: jax.Array, own: jax.Array, arrival: jax.Array) -> jax.Array:
    """Per path and vehicle (M, C), lower is better: held first, then the earliest arrival,
    then the least fuel (the MILP's cost)."""
    fuel = jnp.sum(jnp.abs(controls), (-2, -1))
    return jnp.where(own <= 0, 0.0, 1e4 + own) + arrival + inst.fuel_weight * fuel


def plan(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, key, polish: bool = True) -> Chosen:
    """The planner's best plan for ONE instance (see the module docstring). polish=False
    (a closed loop's first plan, which the next re-plan starts from): where the vehicles'
    picked plans already meet every constraint together, they are the plan, and the joint
    solve (a quarter of a fresh plan's time) runs only where they do not."""
    d = cfg.dim
    C = inst.start.shape[0]
    short = dataclasses.replace(cfg, restarts=choice_cfg.starts)
    paths = jax.vmap(lambda w: plan_of(cfg, inst, to_force(cfg, w)).states)(initial(short, inst, key))  # (N, C, T+1, 2d)
    states, controls, own, arrival = _rounds(cfg, choice_cfg, inst, paths)
    score = rank(inst, controls, own, arrival)  # (M, C)
    # per vehicle, but a formation's vehicles from one plan: each other's plans were solved as one
    pick = jnp.broadcast_to(jnp.argmin(jnp.sum(score, 1)), (C,)) if cfg.formation else jnp.argmin(score, 0)
    vehicles = jnp.arange(C)
    states, arrival, picked = states[pick, vehicles], arrival[pick, vehicles], controls[pick, vehicles]
    # all together, every constraint hard, at those arrivals
    chosen = choice_of(cfg, inst, states[..., :d], states[..., d:], arrival)
    primal = (states[:, 1:, :d] - fixed._free(cfg, inst)[0]).reshape(-1)
    hard = dataclasses.replace(choice_cfg.solver, iterations=choice_cfg.hard_iterations)
    solve = lambda inst, chosen, primal: interior.iterate(cfg, hard, inst, chosen, primal=primal)[0]
    if polish:
        forces = solve(inst, chosen, primal)
    else:
        needed = plan_of(cfg, inst, picked).violation > 0
        one = lambda a: jax.tree_util.tree_map(lambda x: x[None], a)
        forces = compaction.map_where(solve, one(needed), one(picked), one((inst, chosen, primal)), chunk=4)[0]
    joint = plan_of(cfg, inst, forces)
    ok = joint.violation <= 0.0
    held = jnp.sum(jnp.all(own <= 0, -1)) + ok
    return Chosen(joint, ok, chosen, jnp.asarray(own.shape[0] + 1, jnp.int32), held.astype(jnp.int32))


def _warped(cfg: RelaxConfig, states: jax.Array, rate: float) -> jax.Array:
    """Paths of states (C, T+1, 2d) flown along the same track at `rate` × their speed
    (static): step t at the path's time rate·t, linearly between its steps, held at its
    end."""
    d, T = cfg.dim, cfg.horizon
    at = np.minimum(np.arange(T + 1) * rate, T)
    lo = np.floor(at).astype(int)
    hi, w = np.minimum(lo + 1, T), (at - lo)[None, :, None]
    between = (1 - w) * states[:, lo] + w * states[:, hi]
    moving = (at < T)[None, :, None]
    return jnp.concatenate([between[..., :d], jnp.where(moving, rate * between[..., d:], 0.0)], -1)


def replan(cfg: RelaxConfig, choice_cfg: ChoiceConfig, inst: Instance, previous: Relaxed, key) -> Chosen:
    """A re-plan of ONE instance in a closed loop: `previous` is the last plan shifted on,
    rolled out from the current states (`inst.start`), its arrival on the new plan grid.

    One soft round (the faces, the goal window from one step before that arrival, each
    vehicle's LP alone) from each of `replan_starts` paths: the shifted plan and fresh
    paths from the current states (`starts.initial`), and from the shifted plan flown at
    each of `replan_rates` × its speed (`_warped`), its goal window from one step before
    that path's own arrival. The faces read off a slower path keep the vehicle behind an
    intruder's box until it has crossed, those off a faster one ahead of it: the sides in
    time that the fresh paths, which differ in their track only, do not offer. Every
    vehicle's LP sees the others as the midpoint boxes of the SHIFTED plans, on the faces
    read off them, whatever path it starts from, so that any mix of the candidates' plans
    stays separated where the shifted plans were. Per vehicle the best of those plans and
    the shifted plan itself (`rank`: held, earliest, least fuel) is kept, so that a re-plan
    where nothing changed flies on as planned; a formation's vehicles take one candidate,
    the best summed. Only the LPs that can change the plan are solved
    (`compaction.map_where`): none for a vehicle that is padding or has arrived and holds,
    the one from the shifted plan for a vehicle whose shifted plan holds, all of them for
    the others."""
    d, T, C = cfg.dim, cfg.horizon, inst.start.shape[0]
    arrival = jnp.where(previous.arrival_step < 0, T, previous.arrival_step)
    target = jnp.clip(arrival - 1, 1, T).astype(jnp.int32)
    n_fresh = choice_cfg.replan_starts - 1
    paths = [previous.states[None]]
    if n_fresh:
        fresh = initial(dataclasses.replace(cfg, restarts=max(n_fresh, 2)), inst, key)[:n_fresh]
        paths.append(jax.vmap(lambda w: plan_of(cfg, inst, to_force(cfg, w)).states)(fresh))
    paths += [_warped(cfg, previous.states, r)[None] for r in choice_cfg.replan_rates]
    paths = jnp.concatenate(paths)  # (N, C, T+1, 2d)
    # a warped path aims at its own arrival, one step early
    late = [jnp.clip(jnp.ceil(arrival / r).astype(jnp.int32) - 1, 1, T) for r in choice_cfg.replan_rates]
    targets = jnp.stack([target] * (paths.shape[0] - len(late)) + late)  # (N, C)
    solver = dataclasses.replace(choice_cfg.solver, iterations=choice_cfg.replan_iterations)
    lp = partial(interior.iterate, pull=choice_cfg.pull, soft=choice_cfg.soft,
                 static_soft=choice_cfg.static_weight * choice_cfg.soft)
    own_before = violations(cfg, inst, previous.states, previous.controls)[0]  # (C,) boxes included

    if cfg.formation:
        def candidate(states, target):
            c = _soft_choice(cfg, inst, states, target)
            return lp(cfg, solver, inst, c, primal=(states[:, 1:, :d] - fixed._free(cfg, inst)[0]).reshape(-1))[0]

        candidates = jax.vmap(candidate)(paths, targets)
    else:
        own_cfg, own = _alone(cfg, inst, previous.states[..., :d])
        n_boxes = inst.box_lo.shape[0] + inst.moving_lo.shape[0]  # the midpoint boxes come after these
        read = lambda i, s, a: _soft_choice(own_cfg, i, s[None], a[None])
        pair_faces = jax.vmap(read)(own, previous.states, target).box_face[:, 0, n_boxes:]  # (C, C-1, T)

        def one(i, s, a, faces):
            c = read(i, s, a)
            c = dataclasses.replace(c, box_face=c.box_face.at[:, n_boxes:].set(faces[None]))
            return lp(own_cfg, solver, i, c, primal=(s[None, 1:, :d] - fixed._free(own_cfg, i)[0]).reshape(-1))[0][0]

        # only the LPs that can change the plan are solved (`compaction`): a vehicle that is
        # padding, or has arrived and holds, flies on as planned, and one whose shifted plan
        # holds is only pulled earlier from it (fresh paths won 6 % of those, measured);
        # two thirds of a closed loop's vehicle slots need no LP
        holds = own_before <= 0
        flying = inst.active & ~((previous.arrival_step == 0) & holds)  # (C,)
        N = paths.shape[0]
        needed = jnp.concatenate([flying[None], jnp.broadcast_to(flying & ~holds, (N - 1, C))]).reshape(-1)
        slots = lambda a: jnp.broadcast_to(a, (N,) + a.shape).reshape((N * C,) + a.shape[1:])
        args = (jax.tree_util.tree_map(slots, own), paths.reshape((N * C,) + paths.shape[2:]), targets.reshape(-1),
                slots(pair_faces))
        forces = compaction.map_where(one, needed, slots(previous.controls), args, chunk=LP_CHUNK)
        candidates = forces.reshape((N,) + previous.controls.shape)
    plans = jax.vmap(lambda f: plan_of(cfg, inst, f))(candidates)
    controls = jnp.concatenate([previous.controls[None], plans.controls])  # (N+1, C, T, d)
    states = jnp.concatenate([previous.states[None], plans.states])
    own = jnp.concatenate([own_before[None], jax.vmap(lambda s, u: violations(cfg, inst, s, u)[0])(
        plans.states, plans.controls)])  # (N+1, C)
    reached = jnp.concatenate([previous.arrival_step[None], plans.arrival_step])
    # depth into a static box or revealed pop-up before anything else
    static = jax.vmap(lambda s: box_depths(cfg, inst, s[:, 1:, :d])[0])(states)  # (N+1, C)
    score = 1e6 * static + rank(inst, controls, own, jnp.where(reached < 0, T, reached))
    pick = jnp.broadcast_to(jnp.argmin(jnp.sum(score, 1)), (C,)) if cfg.formation else jnp.argmin(score, 0)
    joint = plan_of(cfg, inst, controls[pick, jnp.arange(C)])
    ok = joint.violation <= 0.0
    arrival = jnp.where(joint.arrival_step < 0, T, joint.arrival_step)
    chosen = choice_of(cfg, inst, joint.states[..., :d], joint.states[..., d:], arrival)
    held = jnp.sum(jnp.all(own[1:] <= 0, -1)) + ok
    return Chosen(joint, ok, chosen, jnp.asarray(paths.shape[0], jnp.int32), held.astype(jnp.int32))


@partial(jax.jit, static_argnames=("cfg", "choice_cfg", "chunk"))
def plan_batch(cfg: RelaxConfig, choice_cfg: ChoiceConfig, instances: Instance, key, chunk: int = 16) -> Chosen:
    """`plan` over a batch of instances (leading axis), one key per instance, vmapped
    `chunk` instances at a time: the interior point's iterates of 16 instances stay in the
    CPU's cache, where those of a whole batch stream from memory at every step (1.4× the
    plans per second of one vmap over 256, measured)."""
    keys = jax.random.split(key, instances.start.shape[0])
    return jax.lax.map(lambda a: plan(cfg, choice_cfg, *a), (instances, keys), batch_size=chunk)

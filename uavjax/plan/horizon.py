"""The fast-dynamic finite horizon and the receding-horizon loop (thesis 3.2.1-3.2.2, 3.3.1).

A team of UAVs flies its predefined path: the verifier's optimal plan of the whole flight
against what is known before take-off (static boxes, the formation, intruders then in
range), replayed step by step. Every step, the intruders within ADS-B range report
position and velocity; one constant-velocity Kalman filter per intruder predicts its mean
path and σ over the look-ahead. An intruder whose predicted box (threat radius + 2σ, as in the MILP) meets a
UAV's predefined path is a predicted collision (3.3); so is a revealed pop-up on the path.
Both methods judge collisions against this take-off plan alike.

Method 2 ("dynamic"): when a predicted collision lies inside the cube of edge
L = max(L1..L4) (3.6-3.10) centred at the UAV, the finite horizon forms. Each UAV's local
goal is the last point of its predefined path inside its cube, and the verifier's MILP
from the team's current states to the local goals is solved (SCIP, warm-started from the
previous step's plan shifted by one step). The team flies the first step and re-plans at
the next; after `clear_steps` steps without a predicted collision in the cube, the team
re-plans its whole remaining flight once and replays that plan. Method 1 ("fixed"): the
whole airspace to the final goals, re-planned every step.

Formation (3.3.1): scenario 2 holds it in every plan; scenario 1 releases it while any UAV
senses a collision (a collision inside its cube) and restores it within `rejoin_steps`.

Every plan flown is exact: SCIP's float solution is repaired (`verify.repair`) and checked
in rationals (`verify.check`); it is certified when feasible and within `gap` of SCIP's
bound. Choices the thesis leaves open are written down in docs/models.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

import verify
from verify.kinematics import axis_dynamics

from ..sim import kalman

METHODS = ("dynamic", "fixed")
LOOP_PLANNERS = ("scip", "relax")


@dataclass(frozen=True)
class HorizonConfig:
    """Settings of the receding-horizon loop (`horizon.loop.*`; the thesis's values, §3.2).

    method: "dynamic" (Method 2) or "fixed" (Method 1); planner: "scip" (the verifier's
    MILP, warm-started from the previous plan) or "relax" (the JAX relaxation, batched over
    the missions of `fly_missions`, `relax_iterations` Adam steps from `relax_restarts`
    starts, made exact by `verify.repair`); threat_radius m: the threat area
    (3.3) and the separation part of an intruder's box (half-size threat_radius + 2σ);
    adsb_range m: intruders farther from every UAV are not received; lookahead s: how far
    ahead predictions are checked and planned against; q1 s, r, q2 s, q3 s, q4 s: the
    constants of (3.6)-(3.9); aligned_deg: an intruder flies on the UAV's line when its
    track is within this angle of the UAV's heading (from behind) or of its opposite
    (head-on); detour: a local horizon has ceil(detour · distance to the local goal /
    (v_max dt)) steps plus the steps to stop; clear_steps: the horizon ends after this many
    steps without a predicted collision in the cube (predictions flicker near its edge);
    rejoin_steps: a released formation is restored within this many steps (scenario 1);
    time_limit s: SCIP's limit per plan; gap: a plan is certified within it (SCIP stops at
    half of it); report_sigma m, report_vel_sigma m/s, dropout: the ADS-B reports (one per
    step); process_noise m²/s³: the Kalman filter's white-acceleration density.
    """

    method: str = "dynamic"
    planner: str = "scip"
    threat_radius: float = 75.0
    adsb_range: float = 800.0
    lookahead: float = 30.0
    q1: float = 10.0
    r: float = 1.05
    q2: float = 16.0
    q3: float = 5.0
    q4: float = 10.0
    aligned_deg: float = 20.0
    detour: float = 1.5
    rejoin_steps: int = 10
    clear_steps: int = 3
    time_limit: float = 60.0
    gap: float = 1e-4
    report_sigma: float = 10.0
    report_vel_sigma: float = 1.0
    dropout: float = 0.1
    process_noise: float = 0.05
    relax_iterations: int = 300
    relax_restarts: int = 8

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"horizon.loop.{name}: {reason}, got {getattr(self, name)!r}")

        if self.method not in METHODS:
            bad("method", f"must be one of {METHODS}")
        if self.planner not in LOOP_PLANNERS:
            bad("planner", f"must be one of {LOOP_PLANNERS}")
        for name in ("relax_iterations", "relax_restarts"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        for name in ("threat_radius", "adsb_range", "lookahead", "q1", "q2", "q3", "q4", "time_limit", "report_sigma",
                     "report_vel_sigma", "process_noise"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                bad(name, "must be a finite number > 0")
        if not self.r >= 1:
            bad("r", "must be >= 1 (3.6)")
        if not 0 <= self.aligned_deg < 90:
            bad("aligned_deg", "must lie in [0, 90)")
        if not self.detour >= 1:
            bad("detour", "must be >= 1")
        if self.rejoin_steps < 1:
            bad("rejoin_steps", "must be >= 1")
        if self.clear_steps < 1:
            bad("clear_steps", "must be >= 1")
        if not 0 <= self.gap < 1:
            bad("gap", "must lie in [0, 1)")
        if not 0 <= self.dropout < 1:
            bad("dropout", "must lie in [0, 1)")


# ---------------------------------------------------------------- sizing the horizon


def t_collision(position: np.ndarray, collision_point: np.ndarray, v_max: float, vz_max: float = 0.0) -> float:
    """(3.5): the time to the predicted collision point at the UAV's largest speed
    sqrt(v_max_forward² + v_max_z²), s."""
    return float(np.linalg.norm(np.asarray(collision_point) - np.asarray(position)) / math.hypot(v_max, vz_max))


def relation(cfg: HorizonConfig, uav_velocity: np.ndarray, intruder_velocity: np.ndarray) -> str:
    """How an intruder meets a UAV: "head_on" or "behind" (on the UAV's line, 3.7, 3.8),
    "ahead" (on its line, slower: overtaken), else "crossing"."""
    u, v = np.asarray(uav_velocity, float), np.asarray(intruder_velocity, float)
    nu, nv = np.linalg.norm(u), np.linalg.norm(v)
    if nu < 1e-9 or nv < 1e-9:
        return "crossing"
    angle = math.degrees(math.acos(np.clip(u @ v / (nu * nv), -1.0, 1.0)))
    if angle >= 180.0 - cfg.aligned_deg:
        return "head_on"
    if angle <= cfg.aligned_deg:
        return "behind" if nv > nu else "ahead"
    return "crossing"


@dataclass(frozen=True)
class Edge:
    """The cube edges of (3.6)-(3.9), m; a case that does not apply is 0. `length` is
    L = max(L1, L2, L3, L4) (3.10)."""

    l1: float
    l2: float
    l3: float
    l4: float

    @property
    def length(self) -> float:
        return max(self.l1, self.l2, self.l3, self.l4)


def cube_edge(cfg: HorizonConfig, v_max_total: float, uav_speed: float, encounters) -> Edge:
    """The cube for one UAV and its predicted collisions `encounters`, a list of
    (relation, intruder speed m/s); static obstacles and pop-ups count as "crossing" at
    speed 0. L1 = r^(O-1) Q1 v_max_total over all O collisions, when one is not on the
    UAV's line; L2 = Q2 (|v_uav| + |v_ia|) for the fastest head-on one; L3 = Q3 (|v_ia| -
    |v_uav|) for the fastest from behind; L4 = Q4 v_max_total."""
    n = len(encounters)
    l1 = cfg.r ** (n - 1) * cfg.q1 * v_max_total if any(k in ("crossing", "ahead") for k, _ in encounters) else 0.0
    l2 = max([cfg.q2 * (uav_speed + s) for k, s in encounters if k == "head_on"], default=0.0)
    l3 = max([cfg.q3 * (s - uav_speed) for k, s in encounters if k == "behind" and s > uav_speed], default=0.0)
    return Edge(l1, l2, l3, cfg.q4 * v_max_total)


# ---------------------------------------------------------------- the mission and its intruders


@dataclass(frozen=True)
class Mission:
    """One closed-loop flight (chapter 3).

    problem: the team (starts, final goals, limits), the airspace, static boxes, pop-ups
    (unknown before their reveal step), the formation, the separations, dt and the
    flight's length T steps; no moving boxes (intruders are known only through ADS-B).
    intruders: (N, T+1, dim) m their TRUE positions. hold_formation: scenario 2 (held at
    all times) rather than scenario 1 (released while a collision is sensed).
    """

    name: str
    problem: verify.Problem
    intruders: np.ndarray
    hold_formation: bool = True

    def __post_init__(self):
        p = self.problem
        verify.check_problem(p)
        if p.moving_boxes:
            raise ValueError("mission.problem.moving_boxes: intruders come from ADS-B (mission.intruders), not as boxes")
        for c, v in enumerate(p.vehicles):
            if len(v.waypoints):
                raise ValueError(f"mission.problem.vehicles[{c}].waypoints: the receding-horizon loop takes none")
        shape = (len(self.intruders), p.horizon + 1, p.dim)
        if np.shape(self.intruders) != shape:
            raise ValueError(f"mission.intruders: shape must be {shape}, got {np.shape(self.intruders)}")
        if not np.all(np.isfinite(self.intruders)):
            raise ValueError("mission.intruders: must be finite")


def _filter(cfg: HorizonConfig, dt: float, dim: int, position, velocity):
    """Constant-velocity Kalman filter on [p, v] measuring both (ADS-B), from a first report."""
    R = np.diag([cfg.report_sigma**2] * dim + [cfg.report_vel_sigma**2] * dim)
    return kalman.constant_velocity(np.concatenate([position, velocity]), R, dt,
                                    kalman.white_acceleration(dim, dt, cfg.process_noise), R, measure_velocity=True)


def _prediction(kf, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps+1, dim) predicted mean positions and position σ from now on, and the velocity."""
    dim = kf.dim_x // 2
    means, covs = kalman.forecast(kf, steps)
    return means[:, :dim], np.sqrt(np.diagonal(covs, axis1=1, axis2=2)[:, :dim]), kf.x[dim:].copy()


# ---------------------------------------------------------------- one flight

_MAYBE_NAN = ("edge", "gap", "t_collision")


@dataclass
class MissionFlight:
    """What one closed-loop flight did (numpy; JSON via `to_dict`).

    states: (C, T+1, 2·dim) [p m, v m/s] flown; controls: (C, T, dim) N; per step t (T):
    planned (a plan was made at t), horizon (Method 2's finite horizon formed), released
    (the formation was released), edge m (the cube's L, nan without a horizon), plan_s s
    (building, solving and repairing the plan; 0 without one), certified (None without a
    plan), gap (the plan's proven gap (cost - bound) / max(|cost|, 1)), t_collision s (3.5, to the nearest predicted
    collision inside the cube, nan without one); failures: "step t: why" for each plan that
    could not be made (the previous plan was flown on).
    """

    method: str
    states: np.ndarray
    controls: np.ndarray
    planned: list = field(default_factory=list)
    horizon: list = field(default_factory=list)
    released: list = field(default_factory=list)
    edge: list = field(default_factory=list)
    plan_s: list = field(default_factory=list)
    certified: list = field(default_factory=list)
    gap: list = field(default_factory=list)
    t_collision: list = field(default_factory=list)
    failures: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """Plain JSON values; nan (no horizon, no gap) becomes null."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["states"], out["controls"] = self.states.tolist(), self.controls.tolist()
        for k in _MAYBE_NAN:
            out[k] = [None if math.isnan(x) else float(x) for x in out[k]]
        return out

    @classmethod
    def from_dict(cls, d: dict) -> MissionFlight:
        d = dict(d)
        d["states"], d["controls"] = np.asarray(d["states"], float), np.asarray(d["controls"], float)
        for k in _MAYBE_NAN:
            d[k] = [math.nan if x is None else x for x in d[k]]
        return cls(**d)


def _step(problem: verify.Problem, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """One step of every vehicle's exact zero-order hold (thesis 3.23), in floats."""
    d = problem.dim
    out = states.copy()
    for c, v in enumerate(problem.vehicles):
        a = axis_dynamics(problem.dt, v.mass, v.damping)
        p, vel, f = states[c, :d], states[c, d:], controls[c]
        out[c, :d] = p + float(a.a_pv) * vel + float(a.b_p) * f
        out[c, d:] = float(a.a_vv) * vel + float(a.b_v) * f
    return out


def _shifted(plan: verify.Plan | None, by: int, horizon: int) -> verify.Plan | None:
    """`plan` from its step `by` on, cut or held (zero force) to `horizon` steps: a warm start."""
    if plan is None or by >= plan.controls.shape[1]:
        return None
    states, controls = plan.states[:, by:], plan.controls[:, by:]
    missing = horizon - controls.shape[1]
    if missing > 0:
        if np.any(np.abs(states[:, -1, states.shape[2] // 2 :]) > 1e-9):
            return None  # not at rest at its end: holding it is no plan
        states = np.concatenate([states, np.repeat(states[:, -1:], missing, 1)], 1)
        controls = np.concatenate([controls, np.zeros((controls.shape[0], missing, controls.shape[2]))], 1)
    return verify.Plan(states[:, : horizon + 1].copy(), controls[:, :horizon].copy())


@dataclass(frozen=True)
class MadePlan:
    """One plan made: the plan to fly (None: none could be made, see `reason`), the
    planning time s, whether it is certified, and its proven gap (nan: no bound)."""

    plan: verify.Plan | None
    seconds: float
    certified: bool
    gap: float
    reason: str = ""


def make_plan(cfg: HorizonConfig, problem: verify.Problem, start: verify.Plan | None) -> MadePlan:
    """Solve one plan with SCIP, repair it and certify it. `seconds` counts building,
    solving and repairing (what a planner must do to fly); the exact check that certifies
    it (exactly feasible, and (cost - bound) <= `cfg.gap` · max(|cost|, 1) for SCIP's bound)
    is not counted."""
    t0 = time.perf_counter()
    try:
        milp = verify.build(problem)
    except verify.ContractError as e:  # e.g. a UAV already inside a predicted box
        return MadePlan(None, time.perf_counter() - t0, False, math.nan, str(e))
    # SCIP stops at half the certifying gap: the repair's margin raises the cost a little past
    # SCIP's own (with SCIP stopping at the gap itself, one plan of the study came to 1.0024e-4)
    limits = verify.Limits(time_limit=cfg.time_limit, gap=cfg.gap / 2)
    solution = verify.solve(milp, limits, start=start)
    plan, reason = None, f"SCIP: {solution.status} {solution.reason}".strip()
    # SCIP's plan may use a constraint to within 1e-3 m (an arrival exactly at the goal
    # tolerance); its choices then leave no room for the repair's default margin: smaller ones
    for margin in (limits.tighten, limits.tighten / 10, limits.tighten / 100):
        if plan is not None or solution.plan is None:
            break
        plan, reason = verify.repair(problem, solution.plan, margin)
    seconds = time.perf_counter() - t0
    if plan is None:
        return MadePlan(None, seconds, False, math.nan, reason)
    feasibility = verify.check(problem, plan)
    gap = math.nan
    if feasibility.feasible and solution.bound is not None:
        gap = verify.relative_gap(feasibility.cost, solution.bound)
    certified = feasibility.feasible and gap <= cfg.gap + 1e-9
    reason = "" if feasibility.feasible else f"repaired plan breaks {feasibility.violations[0].describe()}"
    return MadePlan(plan if feasibility.feasible else None, seconds, certified, gap, reason)


def make_plans(cfg: HorizonConfig, problems: list, starts: list, seed: int = 0, warmed: set | None = None
               ) -> list[MadePlan]:
    """Plans for several problems at once, by `cfg.planner`. warmed: the relaxation shapes
    already compiled in this run (compiling is not planning time); filled in as it goes."""
    if not problems:
        return []
    if cfg.planner == "scip":
        return [make_plan(cfg, p, s) for p, s in zip(problems, starts, strict=True)]
    return _relaxed(cfg, problems, seed, set() if warmed is None else warmed)


def _extend(problem: verify.Problem, horizon: int) -> verify.Problem:
    """The same problem over `horizon` >= its own steps (the intruder boxes held at their
    last step, which `until` keeps out of the plan anyway)."""
    extra = horizon - problem.horizon
    if extra == 0:
        return problem

    def held(a):
        return np.concatenate([a, np.repeat(a[-1:], extra, 0)])

    moving = tuple(dataclasses.replace(b, center=held(b.center), half_size=held(b.half_size))
                   for b in problem.moving_boxes)
    return dataclasses.replace(problem, horizon=horizon, moving_boxes=moving)


def _relaxed(cfg: HorizonConfig, problems: list, seed: int, warmed: set) -> list[MadePlan]:
    """One batched relaxation of every problem (padded to one shape: horizons rounded up to
    multiples of 20 steps, the batch to a power of two), each plan then repaired into an exactly
    feasible one. Each plan's `seconds` is its share of the batch plus its repair; no plan
    is certified (the relaxation proves no bound)."""
    import jax

    from . import relax

    horizon = max(-(-p.horizon // 20) * 20 for p in problems)  # few shapes: compile once each
    padded = [_extend(p, horizon) for p in problems]
    counts = (max(len(p.vehicles) for p in padded), max(1, max(len(p.static_boxes) + len(p.popups) for p in padded)),
              max(1, max(len(p.moving_boxes) for p in padded)))
    tuning = dict(iterations=cfg.relax_iterations, restarts=cfg.relax_restarts,
                  formation=any(p.formation is not None for p in padded))
    rcfg = relax.config_for(padded[0], **tuning)
    for i, p in enumerate(padded[1:], 1):
        if relax.config_for(p, **tuning) != rcfg:
            raise ValueError(f"fly_missions: mission {i} has another vehicle type or dt; batch missions alike")
    instances = [relax.from_problem(p, *counts) for p in padded]
    size = 1 << (len(instances) - 1).bit_length()
    batch = relax.stack(instances + instances[:1] * (size - len(instances)))
    key = jax.random.key(seed)
    if (rcfg, size, counts) not in warmed:
        jax.block_until_ready(relax.relax_batch(rcfg, batch, key))
        warmed.add((rcfg, size, counts))
    t0 = time.perf_counter()
    out = jax.block_until_ready(relax.relax_batch(rcfg, batch, key))
    share = (time.perf_counter() - t0) / len(problems)
    made = []
    for i, p in enumerate(padded):
        t1 = time.perf_counter()
        proposal = relax.to_plan(relax.take(out, i), instances[i], p)
        plan, reason = verify.repair(p, proposal, free_arrival=True)
        seconds = share + time.perf_counter() - t1
        if plan is not None and not verify.check(p, plan).feasible:
            plan, reason = None, "the repaired relaxation is not exactly feasible"
        made.append(MadePlan(plan, seconds, False, math.nan, reason))
    return made


def _lookahead_steps(cfg: HorizonConfig, problem: verify.Problem) -> int:
    return max(round(cfg.lookahead / problem.dt), 1)


class _Sensor:
    """ADS-B and one Kalman filter per intruder: the loop's only randomness, and besides the
    growing flight record the only objects that change (filterpy filters update in place)."""

    def __init__(self, mission: Mission, cfg: HorizonConfig, seed: int):
        self.mission, self.cfg, self.rng = mission, cfg, np.random.default_rng(seed)
        self.filters: list = [None] * len(mission.intruders)

    def report(self, t: int, now: np.ndarray) -> list:
        """Step t's reports (one with probability 1 - dropout while an intruder is within
        ADS-B range of a UAV at `now` (C, 2·dim)) into the filters; each intruder's
        prediction over the look-ahead, None while never received."""
        cfg, p = self.cfg, self.mission.problem
        dim, T = p.dim, p.horizon
        for i, truth in enumerate(self.mission.intruders):
            if self.filters[i] is not None:
                self.filters[i].predict()
            near = np.min(np.linalg.norm(now[:, :dim] - truth[t], axis=1)) <= cfg.adsb_range
            if near and self.rng.random() >= cfg.dropout:
                a, b = max(t - 1, 0), min(t + 1, T)
                velocity = (truth[b] - truth[a]) / (p.dt * (b - a))
                z = np.concatenate([truth[t] + self.rng.normal(0, cfg.report_sigma, dim),
                                    velocity + self.rng.normal(0, cfg.report_vel_sigma, dim)])
                if self.filters[i] is None:
                    self.filters[i] = _filter(cfg, p.dt, dim, z[:dim], z[dim:])
                else:
                    self.filters[i].update(z)
        steps = _lookahead_steps(cfg, p)
        return [None if kf is None else _prediction(kf, steps) for kf in self.filters]


@dataclass(frozen=True)
class LoopState:
    """What one mission's loop has decided so far (advanced by `decide` and `adopt`).

    plan: the plan being flown, its step k the flight's step plan_t0 + k; nominal: the
    predefined path, the take-off plan's positions (C, T+1, dim) m; in_horizon: Method 2's
    finite horizon is formed; whole: this step re-plans the whole remaining flight;
    released_until: the step by which a released formation is restored; edge m: the cube's
    edge; clear: steps of the horizon without a predicted collision; retry_whole: a
    whole-flight plan failed, ask again at the next step."""

    plan: verify.Plan | None = None
    plan_t0: int = 0
    nominal: np.ndarray | None = None
    in_horizon: bool = False
    whole: bool = False
    released_until: int = 0
    edge: float = math.nan
    clear: int = 0
    retry_whole: bool = False


def decide(cfg: HorizonConfig, mission: Mission, state: LoopState, t: int, sensed) -> LoopState:
    """The next state after step t's sensing (`_sense`: (edge, t_collision) or None): the
    horizon forms on a predicted collision inside the cube and ends after `clear_steps`
    steps without one; the whole flight is re-planned at take-off, when the horizon ends,
    every step with Method 1, and after a failed whole-flight plan."""
    danger = sensed is not None
    released_until = t + cfg.rejoin_steps if danger and not mission.hold_formation else state.released_until
    edge, clear = (sensed[0], 0) if danger else (state.edge, state.clear + state.in_horizon)
    ending = state.in_horizon and clear >= cfg.clear_steps
    whole = cfg.method == "fixed" or state.plan is None or ending or state.retry_whole
    in_horizon = cfg.method == "dynamic" and state.plan is not None and (danger or state.in_horizon) and not ending
    return dataclasses.replace(state, released_until=released_until, edge=edge, clear=clear, whole=whole,
                               in_horizon=in_horizon)


def adopt(state: LoopState, t: int, made: MadePlan | None, dim: int) -> LoopState:
    """The state after step t's plan (None: none was asked for): a plan made is flown from
    now on, and the first one is the predefined path."""
    if made is None:
        return state
    state = dataclasses.replace(state, retry_whole=state.whole and made.plan is None)
    if made.plan is None:
        return state
    nominal = made.plan.states[:, :, :dim] if state.nominal is None else state.nominal
    return dataclasses.replace(state, plan=made.plan, plan_t0=t, nominal=nominal)


class _Loop:
    """One mission's closed loop, one step at a time: `request` senses and says what to
    plan (or None), `advance` flies the step; the flight record grows by a step each."""

    def __init__(self, mission: Mission, cfg: HorizonConfig, seed: int):
        p = mission.problem
        self.mission, self.cfg, self.sensor, self.state = mission, cfg, _Sensor(mission, cfg, seed), LoopState()
        self.v_total = max(math.hypot(v.v_max, v.vz_max if p.dim == 3 else 0.0) for v in p.vehicles)
        states = np.zeros((len(p.vehicles), p.horizon + 1, 2 * p.dim))
        states[:, 0] = [v.initial_state for v in p.vehicles]
        self.flight = MissionFlight(cfg.method, states, np.zeros((len(p.vehicles), p.horizon, p.dim)))

    def request(self, t: int) -> tuple[verify.Problem | None, verify.Plan | None]:
        """Step t's problem to plan (None: fly on) and its warm start."""
        cfg, mission, f = self.cfg, self.mission, self.flight
        p, now = mission.problem, f.states[:, t]
        predictions = self.sensor.report(t, now)
        sensed = _sense(cfg, p, t, now, self.state.nominal, predictions, self.v_total)
        s = self.state = decide(cfg, mission, self.state, t, sensed)
        problem = None
        if s.whole:
            problem = _whole(cfg, mission, t, now, predictions, sensed is not None, s.released_until)
        elif s.in_horizon:
            problem = _local(cfg, mission, t, now, s.nominal, predictions, s.edge)
        f.horizon.append(s.in_horizon)
        f.released.append(p.formation is not None and not mission.hold_formation and t < s.released_until)
        f.edge.append(s.edge if s.in_horizon else math.nan)
        f.t_collision.append(sensed[1] if sensed is not None else math.nan)
        start = None if problem is None else _shifted(s.plan, t - s.plan_t0, problem.horizon)
        return problem, start

    def advance(self, t: int, made: MadePlan | None) -> None:
        """Record step t's plan (None: none was asked for) and fly one step."""
        f = self.flight
        f.planned.append(made is not None)
        f.plan_s.append(0.0 if made is None else made.seconds)
        f.certified.append(None if made is None else made.certified)
        f.gap.append(math.nan if made is None else made.gap)
        if made is not None and made.plan is None:
            f.failures.append(f"step {t}: {made.reason}")
        s = self.state = adopt(self.state, t, made, self.mission.problem.dim)
        k = t - s.plan_t0
        f.controls[:, t] = s.plan.controls[:, k] if s.plan is not None and k < s.plan.controls.shape[1] else 0.0
        f.states[:, t + 1] = _step(self.mission.problem, f.states[:, t], f.controls[:, t])


def fly_mission(mission: Mission, cfg: HorizonConfig, seed: int = 0) -> MissionFlight:
    """Fly `mission` closed-loop with `cfg.method` and `cfg.planner` (module docstring)."""
    return fly_missions([mission], cfg, [seed])[0]


def fly_missions(missions: list[Mission], cfg: HorizonConfig, seeds=None, warmed: set | None = None
                 ) -> list[MissionFlight]:
    """Fly every mission closed-loop, all in lockstep: each step's plans are made together
    (with `planner="relax"` in one batched relaxation; with "scip" one after another).
    Mission i is seeded by seeds[i] (default i), so a flight does not depend on its batch;
    `warmed` (see `make_plans`) may be shared by several calls."""
    seeds = list(range(len(missions))) if seeds is None else list(seeds)
    loops = [_Loop(m, cfg, s) for m, s in zip(missions, seeds, strict=True)]
    warmed = set() if warmed is None else warmed
    for t in range(max(m.problem.horizon for m in missions)):
        active = [lp for lp in loops if t < lp.mission.problem.horizon]
        asked = [(lp, *lp.request(t)) for lp in active]
        todo = [(lp, problem, start) for lp, problem, start in asked if problem is not None]
        made = make_plans(cfg, [problem for _, problem, _ in todo], [start for _, _, start in todo], t, warmed)
        by_loop = {id(lp): m for (lp, _, _), m in zip(todo, made)}
        for lp in active:
            lp.advance(t, by_loop.get(id(lp)))
    return [lp.flight for lp in loops]


def _path_ahead(path: np.ndarray, position: np.ndarray, K: int) -> np.ndarray:
    """(K+1, dim) where one UAV's predefined path `path` (steps, dim) goes in the next K
    steps from its point nearest to `position` (held at its end)."""
    j = int(np.argmin(np.linalg.norm(path - position, axis=1)))
    return path[np.minimum(j + np.arange(K + 1), len(path) - 1)]


def _sense(cfg: HorizonConfig, p: verify.Problem, t: int, now: np.ndarray, nominal, predictions, v_total: float):
    """The team's cube edge L (m) and the time t_collision (3.5, s) to the nearest predicted
    collision inside a cube, or None when no UAV senses one (the horizon stays unformed)."""
    if nominal is None:
        return None
    dim = p.dim
    K = _lookahead_steps(cfg, p)
    team_edge, nearest = 0.0, math.inf
    for c, v in enumerate(p.vehicles):
        pos, vel = now[c, :dim], now[c, dim:]
        ahead = _path_ahead(nominal[c], pos, K)
        hits = []  # (relation, speed, point)
        for mean, sigma, velocity in (x for x in predictions if x is not None):
            half = cfg.threat_radius + 2 * sigma
            inside = np.all(np.abs(ahead - mean) <= half, axis=1)
            if inside.any():
                hits.append((relation(cfg, vel, velocity), float(np.linalg.norm(velocity)), ahead[np.argmax(inside)]))
        m = p.corner_margin
        for box in p.popups:
            if t >= box.reveal_step:
                inside = np.all((ahead >= box.lo - m) & (ahead <= box.hi + m), axis=1)
                if inside.any():
                    hits.append(("crossing", 0.0, ahead[np.argmax(inside)]))
        if not hits:
            continue
        edge = cube_edge(cfg, v_total, float(np.linalg.norm(vel)), [(k, s) for k, s, _ in hits]).length
        inside_cube = [h for h in hits if np.max(np.abs(h[2] - pos)) <= edge / 2]
        if inside_cube:
            team_edge = max(team_edge, edge)
            nearest = min(nearest, min(t_collision(pos, h[2], v.v_max, v.vz_max if dim == 3 else 0.0)
                                       for h in inside_cube))
    return None if team_edge == 0 else (team_edge, nearest)


def _known(cfg: HorizonConfig, p: verify.Problem, t: int, predictions, horizon: int) -> dict:
    """What the team knows at step t, as Problem fields over a plan of `horizon` steps."""
    K = min(_lookahead_steps(cfg, p), horizon)
    moving = []
    for pred in predictions:
        if pred is None:
            continue
        mean, sigma, _ = pred
        idx = np.minimum(np.arange(horizon + 1), len(mean) - 1)
        moving.append(verify.MovingBox(mean[idx], cfg.threat_radius + 2 * sigma[idx], until=K))
    popups = tuple(verify.PopUp(b.lo, b.hi, 0) for b in p.popups if t >= b.reveal_step)
    return {"moving_boxes": tuple(moving), "popups": popups}


def _formation(mission: Mission, t: int, danger: bool, released_until: int, horizon: int):
    """The whole-flight plan's formation: held (scenario 2); scenario 1: none while danger
    is sensed, then released for the steps left before `released_until`."""
    f = mission.problem.formation
    if f is None or mission.hold_formation:
        return f
    if danger:
        return None
    left = min(released_until - t, horizon)
    if left <= 0:
        return dataclasses.replace(f, mode="fixed", release_steps=())
    return dataclasses.replace(f, mode="released", release_steps=tuple(range(1, left + 1)))


def _whole(cfg, mission: Mission, t: int, now, predictions, danger: bool, released_until: int) -> verify.Problem:
    """The remaining flight over the whole airspace to the final goals (Method 1; Method 2's
    predefined path at take-off and after each encounter)."""
    p = mission.problem
    horizon = p.horizon - t
    vehicles = tuple(dataclasses.replace(v, initial_state=now[c]) for c, v in enumerate(p.vehicles))
    return dataclasses.replace(p, horizon=horizon, vehicles=vehicles, **_known(cfg, p, t, predictions, horizon),
                               formation=_formation(mission, t, danger, released_until, horizon))


def _local(cfg, mission: Mission, t: int, now, nominal, predictions, edge: float) -> verify.Problem:
    """The finite horizon: from the team's states to each UAV's local goal, the last point
    of its predefined path inside its cube of edge `edge` (with a formation held, the
    leader's choice of that point is every UAV's, so the goals keep the offsets)."""
    p = mission.problem
    dim = p.dim
    K = max(p.horizon, 1)
    aheads = [_path_ahead(nominal[c], now[c, :dim], K) for c in range(len(p.vehicles))]
    chosen = []  # per UAV, the last step of its path (from its nearest point on) inside its cube
    for c, ahead in enumerate(aheads):
        inside = np.all(np.abs(ahead - now[c, :dim]) <= edge / 2, axis=1)
        chosen.append(int(np.argmin(inside)) - 1 if not inside.all() else K)
    held = p.formation is not None and mission.hold_formation
    goals = [ahead[max(chosen[0] if held else chosen[c], 0)] for c, ahead in enumerate(aheads)]
    far = max(float(np.linalg.norm(g - now[c, :dim])) for c, g in enumerate(goals))
    stop = max(math.ceil(np.linalg.norm(now[c, dim:]) / (v.f_max / v.mass * p.dt)) for c, v in enumerate(p.vehicles))
    v_max = min(v.v_max for v in p.vehicles)
    horizon = min(math.ceil(cfg.detour * far / (v_max * p.dt)) + stop + 1, p.horizon - t)
    vehicles = tuple(dataclasses.replace(v, initial_state=now[c], goal=goals[c]) for c, v in enumerate(p.vehicles))
    # scenario 1: the local goals are each UAV's own, so the formation returns only with the
    # whole-flight plan after the horizon
    return dataclasses.replace(p, horizon=horizon, vehicles=vehicles, **_known(cfg, p, t, predictions, horizon),
                               formation=p.formation if mission.hold_formation else None)

"""The chapter-3 mixed-integer program of a `Problem` (thesis 3.1-3.39, formations 3.3.1).

`model(problem, formulation)` writes the constraints of `verify.constraints` as a MILP
of plain rows (`verify.linear`, no solver: what proofs and their checker read), and
`build` hands the same rows to SCIP:
states, controls and |f| slacks as continuous variables, exact dynamics as equalities,
H-gon rows for speed and force, and binaries for every disjunction — box avoidance
(one per face), vehicle separation, arrival, waypoint visits and the minimum speed.

Two formulations of the same problem:
- `PLAIN`, the thesis's own: M = 1000 in every big-M row, one arrival binary per step
  (Σ_t b_t = 1, cost Σ t b_t), every disjunction at every step;
- `TIGHT` (default): per-step reachable intervals of every vehicle's position and
  velocity (forward from the start, backward from the goal) become variable bounds; each
  big-M is the largest value its row's left-hand side can take there; disjunctions that
  the intervals already decide are dropped, faces they rule out have no binary, arrival
  before the earliest reachable step is fixed to "not yet"; arrival is a staircase
  `reached_t >= reached_{t-1}`; and two families of valid cuts join face binaries (the
  two faces of one axis exclude each other; no vehicle jumps across a box between steps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import linear
from .constraints import arrival_steps, formation_steps, obstacles_at
from .kinematics import axis_dynamics, hgon, hgon_axis_extent
from .linear import quicksum
from .problem import Plan, Problem, validate


@dataclass(frozen=True)
class Formulation:
    """How the MILP is written; every formulation has the same feasible plans and optimum.

    big_m: None for per-row M from the reachable intervals; a number for one constant M.
    reach: use the reachable intervals (bounds, dropped and fixed binaries, arrival bound).
    cuts: add the valid face-binary cuts. arrival: "staircase" or "per_step" (thesis).
    tighten: δ m; every safety inequality is tightened by δ (speeds by δ/dt, forces by
    δ m/dt²), so a float solution survives an exact re-check (`verify.repair`).
    arrival_first: SCIP branches on the arrival binaries before any face binary. The cost
    is arrival steps first and fuel after (ε F < 1), so the proof is mostly "no earlier
    arrival exists"; deciding the arrival first splits the tree along that question
    instead of along faces (cold solves of the reference family: median 2.6x faster). A
    solver setting only: the rows, and so proofs, are unchanged.
    """

    big_m: float | None = None
    reach: bool = True
    cuts: bool = True
    arrival: str = "staircase"
    tighten: float = 0.0
    arrival_first: bool = True

    def __post_init__(self):
        if self.arrival not in ("staircase", "per_step"):
            raise ValueError(f"Formulation.arrival: must be 'staircase' or 'per_step', got {self.arrival!r}")
        if self.big_m is None and not self.reach:
            raise ValueError("Formulation.big_m: a constant M is needed when reach is off")


TIGHT = Formulation()
PLAIN = Formulation(big_m=1000.0, reach=False, cuts=False, arrival="per_step", arrival_first=False)


def _scale(c: float, lo, hi):
    return (np.minimum(c * lo, c * hi), np.maximum(c * lo, c * hi))


def reach(problem: Problem, c: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Outer bounds on where vehicle c can be: p_lo, p_hi, v_lo, v_hi, each (T+1, dim).

    Forward from the initial state under the speed and force limits, intersected with the
    airspace and, backward, with the steps from which the goal is still reachable by T.
    An empty interval (lo > hi) means no plan exists.
    """
    v, dim, T = problem.vehicles[c], problem.dim, problem.horizon
    ax = axis_dynamics(problem.dt, v.mass, v.damping)
    a_pv, a_vv, b_p, b_v = (float(x) for x in (ax.a_pv, ax.a_vv, ax.b_p, ax.b_v))
    # p' - p = alpha v + beta v', from eliminating f between the two update rows
    alpha, beta = a_pv - b_p * a_vv / b_v, b_p / b_v
    vmax = np.concatenate([hgon_axis_extent(v.n_faces, v.v_max), [v.vz_max]])[:dim]
    vmin = np.concatenate([-hgon_axis_extent(v.n_faces, v.v_max), [v.vz_min]])[:dim]
    fmax = np.concatenate([hgon_axis_extent(v.n_faces, v.f_max), [v.fz_max]])[:dim]
    fmin = np.concatenate([-hgon_axis_extent(v.n_faces, v.f_max), [v.fz_min]])[:dim]
    pl, ph, vl, vh = (np.zeros((T + 1, dim)) for _ in range(4))
    pl[0] = ph[0] = v.initial_state[:dim]
    vl[0] = vh[0] = v.initial_state[dim:]
    for t in range(T):
        lo, hi = _scale(a_vv, vl[t], vh[t])
        flo, fhi = _scale(b_v, fmin, fmax)
        vl[t + 1], vh[t + 1] = np.maximum(lo + flo, vmin), np.minimum(hi + fhi, vmax)
        d1, d2 = _scale(alpha, vl[t], vh[t]), _scale(beta, vl[t + 1], vh[t + 1])
        pl[t + 1] = np.maximum(pl[t] + d1[0] + d2[0], problem.position_min)
        ph[t + 1] = np.minimum(ph[t] + d1[1] + d2[1], problem.position_max)
    pl[T] = np.maximum(pl[T], v.goal - v.goal_tolerance)
    ph[T] = np.minimum(ph[T], v.goal + v.goal_tolerance)
    for t in range(T - 1, 0, -1):
        d1, d2 = _scale(alpha, vl[t], vh[t]), _scale(beta, vl[t + 1], vh[t + 1])
        pl[t] = np.maximum(pl[t], pl[t + 1] - d1[1] - d2[1])
        ph[t] = np.minimum(ph[t], ph[t + 1] - d1[0] - d2[0])
    slack = 1e-6 * (1 + np.abs(problem.position_max - problem.position_min))  # float rounding, outward
    return pl - slack, ph + slack, vl - 1e-9, vh + 1e-9


@dataclass
class Milp:
    """A built MILP and its variables. Scalars are SCIP variables or numbers (fixed values).

    position, velocity: [c][t][k] for t = 0..T; force, fuel: [c][t][k] for t = 0..T-1;
    reached: [c][t] 1 once vehicle c holds its goal (an expression for "per_step");
    arrival: [c][t] the per-step arrival binaries ("per_step" only);
    faces: (c, plan box index, t) -> [(face, binary or 1, bound)], face 2k: p_k <= bound,
    2k+1: p_k >= bound; separations: (i, j, t) -> [(face, binary or 1, s)], face 2k:
    p_i,k - p_j,k <= -s, 2k+1: >= s; min_speed: (c, t) -> [(h, binary)];
    visits: (c, w) -> [(t, binary)]. infeasible: why no plan can exist, when building
    already found out (then the models are empty).
    linear: the rows as plain data (`verify.linear`, what proofs speak of); scip: the same
    model in SCIP after `build` (None after `model`), when the variables above are SCIP's.
    """

    problem: Problem
    formulation: Formulation
    linear: linear.Model
    scip: object = None
    position: list = field(default_factory=list)
    velocity: list = field(default_factory=list)
    force: list = field(default_factory=list)
    fuel: list = field(default_factory=list)
    reached: list = field(default_factory=list)
    arrival: list = field(default_factory=list)
    faces: dict = field(default_factory=dict)
    separations: dict = field(default_factory=dict)
    min_speed: dict = field(default_factory=dict)
    visits: dict = field(default_factory=dict)
    infeasible: str | None = None

    @property
    def n_binaries(self) -> int:
        return sum(1 for v in self.linear.vars if v.vtype() == "BINARY")


class _Infeasible(Exception):
    pass


def model(problem: Problem, formulation: Formulation = TIGHT) -> Milp:
    """The MILP of `problem` (thesis 3.1-3.39) as plain rows, no solver: `Milp.linear`, with
    `verify.linear.Var`s in the fields."""
    validate(problem)
    milp = Milp(problem, formulation, linear.Model("uavjax"))
    try:
        _Builder(milp).run()
    except _Infeasible as e:
        milp.infeasible = str(e)
        milp.linear = linear.Model("uavjax-infeasible")
    return milp


def build(problem: Problem, formulation: Formulation = TIGHT) -> Milp:
    """The MILP of `problem` (thesis 3.1-3.39) in SCIP: `model`'s rows, the fields now SCIP's variables."""
    milp = model(problem, formulation)
    milp.scip, of = linear.to_scip(milp.linear)
    if milp.infeasible:
        return milp
    for name in ("position", "velocity", "force", "fuel", "reached", "arrival", "faces", "separations", "min_speed",
                 "visits"):
        setattr(milp, name, _mapped(getattr(milp, name), of))
    if formulation.arrival_first:
        binaries = milp.arrival if formulation.arrival == "per_step" else milp.reached
        for var in (b for row in binaries for b in row if not isinstance(b, (int, float))):
            milp.scip.chgVarBranchPriority(var, 1)
    return milp


def _mapped(x, of: dict):
    if isinstance(x, (linear.Var, linear.Expr)):
        return linear.scip_expr(x, of)
    if isinstance(x, dict):
        return {k: _mapped(v, of) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_mapped(v, of) for v in x)
    return x


class _Builder:
    def __init__(self, milp: Milp):
        self.m, self.p, self.f = milp, milp.problem, milp.formulation
        self.s = milp.linear
        self.delta = self.f.tighten
        C = len(self.p.vehicles)
        if self.f.reach:
            self.bounds = [reach(self.p, c) for c in range(C)]
        else:
            inf = np.full((self.p.horizon + 1, self.p.dim), np.inf)
            self.bounds = [(-inf, inf, -inf, inf) for _ in range(C)]

    # ---------------------------------------------------------------- helpers

    def big_m(self, e_hi: float) -> float:
        return self.f.big_m if self.f.big_m is not None else e_hi

    def disjunction(self, name: str, terms: list) -> list | None:
        """At least one of `e <= 0` for terms (face, e, e_lo, e_hi, bound); None if redundant."""
        if self.f.reach:
            if any(hi <= 0 for _, _, _, hi, _ in terms):
                return None
            terms = [t for t in terms if t[2] <= 0]
            if not terms:
                raise _Infeasible(f"{name}: no face of the disjunction can hold")
            if len(terms) == 1:
                face, e, _, _, bound = terms[0]
                self.s.addCons(e <= 0, name=f"{name}.face{face}")
                return [(face, 1, bound)]
        out = []
        for face, e, _, hi, bound in terms:
            b = self.s.addVar(f"{name}.b{face}", vtype="B")
            self.s.addCons(e <= self.big_m(hi) * (1 - b), name=f"{name}.face{face}")
            out.append((face, b, bound))
        self.s.addCons(quicksum(b for _, b, _ in out) >= 1, name=f"{name}.any")
        if self.f.cuts:
            by_face = {face: b for face, b, _ in out}
            for k in range(self.p.dim):
                if 2 * k in by_face and 2 * k + 1 in by_face:
                    self.s.addCons(by_face[2 * k] + by_face[2 * k + 1] <= 1, name=f"{name}.axis{k}")
        return out

    # ---------------------------------------------------------------- parts

    def run(self):
        p = self.p
        for c in range(len(p.vehicles)):
            if self.f.reach:
                pl, ph, _, _ = self.bounds[c]
                bad = np.argwhere(pl > ph)
                if bad.size:
                    t = int(bad[0, 0])
                    raise _Infeasible(
                        f"vehicles[{c}]: cannot reach its goal within the horizon ({p.horizon} steps)"
                        + (f"; step {t} has no reachable position" if t < p.horizon else "")
                    )
            self.vehicle(c)
        self.obstacles()
        self.vehicle_separation()
        self.formation()
        self.objective()

    def vehicle(self, c: int):
        p, s, m = self.p, self.s, self.m
        v, dim, T = p.vehicles[c], p.dim, p.horizon
        pl, ph, vl, vh = self.bounds[c]
        dv, df = self.delta / p.dt, self.delta * v.mass / p.dt**2
        ax = axis_dynamics(p.dt, v.mass, v.damping)
        a_pv, a_vv, b_p, b_v = (float(x) for x in (ax.a_pv, ax.a_vv, ax.b_p, ax.b_v))
        fext = hgon_axis_extent(v.n_faces, v.f_max)
        pos, vel = [list(v.initial_state[:dim])], [list(v.initial_state[dim:])]
        force, fuel = [], []

        def bound(lo, hi):
            return (None if not np.isfinite(lo) else float(lo)), (None if not np.isfinite(hi) else float(hi))

        for t in range(1, T + 1):
            row_p, row_v = [], []
            for k in range(dim):
                lo, hi = bound(max(pl[t, k], p.position_min[k] + self.delta), min(ph[t, k], p.position_max[k] - self.delta))
                row_p.append(s.addVar(f"p({c},{t},{k})", lb=lo, ub=hi))
                vlo, vhi = vl[t, k], vh[t, k]
                if k == 2:
                    vlo, vhi = max(vlo, v.vz_min + dv), min(vhi, v.vz_max - dv)
                lo, hi = bound(vlo, vhi)
                row_v.append(s.addVar(f"v({c},{t},{k})", lb=lo, ub=hi))
            pos.append(row_p)
            vel.append(row_v)
        for t in range(T):
            row_f, row_w = [], []
            for k in range(dim):
                if k == 2:
                    lo, hi = v.fz_min + df, v.fz_max - df
                elif self.f.reach:
                    lo, hi = -float(fext[k]), float(fext[k])
                else:
                    lo, hi = None, None
                row_f.append(s.addVar(f"f({c},{t},{k})", lb=lo, ub=hi))
                w = s.addVar(f"w({c},{t},{k})", lb=0.0, ub=None if hi is None else max(abs(lo), abs(hi)))
                s.addCons(w - row_f[k] >= 0, name=f"fuel_pos({c},{t},{k})")
                s.addCons(w + row_f[k] >= 0, name=f"fuel_neg({c},{t},{k})")
                row_w.append(w)
                s.addCons(pos[t + 1][k] == pos[t][k] + a_pv * vel[t][k] + b_p * row_f[k], name=f"dyn_p({c},{t},{k})")
                s.addCons(vel[t + 1][k] == a_vv * vel[t][k] + b_v * row_f[k], name=f"dyn_v({c},{t},{k})")
            force.append(row_f)
            fuel.append(row_w)
        normals = hgon(v.n_faces)
        for t in range(T):
            for h, (a0, a1) in enumerate(normals):
                s.addCons(a0 * force[t][0] + a1 * force[t][1] <= v.f_max - df, name=f"force({c},{t},{h})")
                s.addCons(a0 * vel[t + 1][0] + a1 * vel[t + 1][1] <= v.v_max - dv, name=f"speed({c},{t + 1},{h})")
        m.position.append(pos)
        m.velocity.append(vel)
        m.force.append(force)
        m.fuel.append(fuel)
        self.arrival(c)
        self.min_speed(c)
        self.waypoints(c)

    def window_terms(self, c: int, t: int, target, tol: float):
        """Per axis, the two rows |p_k - target_k| <= tol as (e, e_lo, e_hi)."""
        pl, ph, _, _ = self.bounds[c]
        p = self.m.position[c][t]
        out = []
        for k in range(self.p.dim):
            out.append((p[k] - target[k] - tol, pl[t, k] - target[k] - tol, ph[t, k] - target[k] - tol))
            out.append((target[k] - tol - p[k], target[k] - tol - ph[t, k], target[k] - tol - pl[t, k]))
        return out

    def reachable(self, c: int, t: int, target, tol: float) -> bool:
        return all(lo <= 0 for _, lo, _ in self.window_terms(c, t, target, tol))

    def arrival(self, c: int):
        s, p, m = self.s, self.p, self.m
        v, T = p.vehicles[c], p.horizon
        tol = v.goal_tolerance - self.delta
        if self.f.arrival == "per_step":
            b = [s.addVar(f"arrive({c},{t})", vtype="B") for t in range(T + 1)]
            s.addCons(quicksum(b) == 1, name=f"arrive_once({c})")
            reached = [quicksum(b[: t + 1]) for t in range(T + 1)]
            m.arrival.append(b)
        else:
            ok = [not self.f.reach or self.reachable(c, t, v.goal, tol) for t in range(T + 1)]
            reached = []
            for t in range(T + 1):
                if not all(ok[t:]):
                    reached.append(0)  # the goal is out of reach at t or later: not arrived yet
                    continue
                reached.append(s.addVar(f"reached({c},{t})", vtype="B", lb=1.0 if t == T else 0.0))
            for t in range(1, T + 1):
                if not isinstance(reached[t - 1], int):
                    s.addCons(reached[t] - reached[t - 1] >= 0, name=f"hold({c},{t})")
        m.reached.append(reached)
        for t in range(T + 1):
            if isinstance(reached[t], int):
                continue
            for n, (e, lo, hi) in enumerate(self.window_terms(c, t, v.goal, tol)):
                if self.f.reach and hi <= 0:
                    continue
                if t == 0 and self.f.reach:
                    continue  # reachable at step 0 means the start already lies in the window
                s.addCons(e <= self.big_m(hi) * (1 - reached[t]), name=f"goal({c},{t},{n})")

    def min_speed(self, c: int):
        p, s = self.p, self.s
        v = p.vehicles[c]
        if v.v_min <= 0:
            return
        dv = self.delta / p.dt
        radius = v.v_max / math.cos(math.pi / v.n_faces)  # no a_h·v in the H-gon is below -radius
        big = self.f.big_m if self.f.big_m is not None else v.v_min + dv + radius
        for t in range(1, p.horizon + 1):
            vel = self.m.velocity[c][t]
            zs = []
            for h, (a0, a1) in enumerate(hgon(v.n_faces)):
                z = s.addVar(f"vmin({c},{t},{h})", vtype="B")
                s.addCons(v.v_min + dv - a0 * vel[0] - a1 * vel[1] <= big * (1 - z), name=f"vmin({c},{t},{h})")
                zs.append((h, z))
            s.addCons(quicksum(z for _, z in zs) + self.m.reached[c][t] >= 1, name=f"vmin_any({c},{t})")
            self.m.min_speed[(c, t)] = zs

    def waypoints(self, c: int):
        p, s = self.p, self.s
        v = p.vehicles[c]
        tol = v.goal_tolerance - self.delta
        for w, point in enumerate(v.waypoints):
            visits = []
            for t in range(1, p.horizon + 1):
                terms = self.window_terms(c, t, point, tol)
                if self.f.reach and any(lo > 0 for _, lo, _ in terms):
                    continue
                u = s.addVar(f"visit({c},{w},{t})", vtype="B")
                for n, (e, lo, hi) in enumerate(terms):
                    if not (self.f.reach and hi <= 0):
                        s.addCons(e <= self.big_m(hi) * (1 - u), name=f"visit({c},{w},{t},{n})")
                visits.append((t, u))
            if not visits:
                raise _Infeasible(f"vehicles[{c}].waypoints[{w}]: out of reach at every step")
            s.addCons(quicksum(u for _, u in visits) >= 1, name=f"visit_once({c},{w})")
            self.m.visits[(c, w)] = visits

    def obstacles(self):
        p, d = self.p, self.delta
        previous = {}
        for t in range(1, p.horizon + 1):
            current = {}
            for ob in obstacles_at(p, t):
                lo, hi = ob.lo - d, ob.hi + d
                for c in range(len(p.vehicles)):
                    pl, ph, _, _ = self.bounds[c]
                    pos = self.m.position[c][t]
                    terms = []
                    for k in range(p.dim):
                        terms.append((2 * k, pos[k] - lo[k], pl[t, k] - lo[k], ph[t, k] - lo[k], lo[k]))
                        terms.append((2 * k + 1, hi[k] - pos[k], hi[k] - ph[t, k], hi[k] - pl[t, k], hi[k]))
                    name = f"{ob.kind}({ob.index}).vehicle({c}).step({t})"
                    try:
                        faces = self.disjunction(name, terms)
                    except _Infeasible:
                        raise _Infeasible(f"vehicles[{c}]: cannot stay out of {ob.kind}s[{ob.index}] at step {t}") from None
                    if faces is None:
                        continue
                    self.m.faces[(c, ob.plan_index, t)] = faces
                    current[(c, ob.plan_index)] = (faces, lo, hi)
                    if self.f.cuts and (c, ob.plan_index) in previous:
                        self.jump_cuts(c, t, previous[(c, ob.plan_index)], (faces, lo, hi), name)
            previous = current

    def jump_cuts(self, c, t, before, after, name):
        """No vehicle is below a box at t-1 and above it at t (or back) when the box is wider
        than the farthest it can move in one step."""
        _, _, vl, vh = self.bounds[c]
        v = self.p.vehicles[c]
        ax = axis_dynamics(self.p.dt, v.mass, v.damping)
        alpha, beta = float(ax.a_pv - ax.b_p * ax.a_vv / ax.b_v), float(ax.b_p / ax.b_v)
        step = abs(alpha) * np.maximum(abs(vl[t - 1]), abs(vh[t - 1])) + abs(beta) * np.maximum(abs(vl[t]), abs(vh[t]))
        (f0, lo0, hi0), (f1, lo1, hi1) = before, after
        b0 = {face: b for face, b, _ in f0 if not isinstance(b, int)}
        b1 = {face: b for face, b, _ in f1 if not isinstance(b, int)}
        for k in range(self.p.dim):
            if hi1[k] - lo0[k] > step[k] and 2 * k in b0 and 2 * k + 1 in b1:
                self.s.addCons(b0[2 * k] + b1[2 * k + 1] <= 1, name=f"{name}.jump{k}_up")
            if hi0[k] - lo1[k] > step[k] and 2 * k + 1 in b0 and 2 * k in b1:
                self.s.addCons(b0[2 * k + 1] + b1[2 * k] <= 1, name=f"{name}.jump{k}_down")

    def vehicle_separation(self):
        p = self.p
        C, sep = len(p.vehicles), p.vehicle_separation + self.delta
        if sep <= 0:
            return
        held = set(formation_steps(p))
        for t in range(1, p.horizon + 1):
            for i in range(C):
                for j in range(i + 1, C):
                    if t in held:
                        f = p.formation
                        apart = np.abs(f.offsets[i] - f.offsets[j]) - 2 * f.tolerance
                        if np.any(apart >= sep):
                            continue  # the formation keeps them apart
                    pli, phi, _, _ = self.bounds[i]
                    plj, phj, _, _ = self.bounds[j]
                    pi, pj = self.m.position[i][t], self.m.position[j][t]
                    terms = []
                    for k in range(p.dim):
                        dlo, dhi = pli[t, k] - phj[t, k], phi[t, k] - plj[t, k]
                        terms.append((2 * k, pi[k] - pj[k] + sep, dlo + sep, dhi + sep, sep))
                        terms.append((2 * k + 1, sep - pi[k] + pj[k], sep - dhi, sep - dlo, sep))
                    name = f"separation.vehicles({i},{j}).step({t})"
                    try:
                        faces = self.disjunction(name, terms)
                    except _Infeasible:
                        raise _Infeasible(f"vehicles[{i}] and vehicles[{j}] cannot keep apart at step {t}") from None
                    if faces is not None:
                        self.m.separations[(i, j, t)] = faces

    def formation(self):
        p = self.p
        if p.formation is None:
            return
        tol = p.formation.tolerance - self.delta
        for t in formation_steps(p):
            lead = self.m.position[0][t]
            for c in range(1, len(p.vehicles)):
                pos, off = self.m.position[c][t], p.formation.offsets[c]
                for k in range(p.dim):
                    self.s.addCons(pos[k] - lead[k] - off[k] <= tol, name=f"formation_upper({c},{t},{k})")
                    self.s.addCons(pos[k] - lead[k] - off[k] >= -tol, name=f"formation_lower({c},{t},{k})")

    def objective(self):
        p, m = self.p, self.m
        T = p.horizon
        time = []
        for c in range(len(p.vehicles)):
            if self.f.arrival == "per_step":
                time.append(quicksum(t * b for t, b in enumerate(m.arrival[c])))
            else:
                time.append(quicksum(1 - r for r in m.reached[c][:T]))
        fuel = quicksum(w for rows in m.fuel for row in rows for w in row)
        self.s.setObjective(quicksum(time) + p.fuel_weight * fuel, "minimize")


# ---------------------------------------------------------------- values of a plan


def plan_values(milp: Milp, plan: Plan, *, controls=True, discrete=True, pick_one=False) -> dict:
    """The value of every variable for `plan` (states, controls and the discrete choices
    derived from the plan's geometry), as [(variable, value)]; subsets for partial starts.

    Every face that holds gets 1, unless `pick_one`: then exactly one per disjunction, the
    plan's `active_face` where it names one the model kept, else the one with most room."""
    p = milp.problem
    T, dim = p.horizon, p.dim
    x = np.asarray(plan.states, float)
    out = []

    def put(var, value):
        if not isinstance(var, (int, float)) and hasattr(var, "vtype"):
            out.append((var, float(value)))

    arrival = arrival_steps(p, x) if plan.arrival_step is None else np.asarray(plan.arrival_step)
    if controls:
        for c in range(len(p.vehicles)):
            for t in range(T + 1):
                for k in range(dim):
                    put(milp.position[c][t][k], x[c, t, k])
                    put(milp.velocity[c][t][k], x[c, t, dim + k])
            for t in range(T):
                for k in range(dim):
                    put(milp.force[c][t][k], plan.controls[c, t, k])
                    put(milp.fuel[c][t][k], abs(plan.controls[c, t, k]))
    if discrete:
        for c in range(len(p.vehicles)):
            a = int(arrival[c]) if arrival[c] >= 0 else T + 1
            for t in range(T + 1):
                if milp.arrival:
                    put(milp.arrival[c][t], t == a)
                else:
                    put(milp.reached[c][t], t >= a)
        for (c, n, t), faces in milp.faces.items():
            named = None if plan.active_face is None else int(plan.active_face[c, n, t])
            _put_faces(put, faces, x[c, t, :dim], pick_one, named)
        for (i, j, t), faces in milp.separations.items():
            _put_faces(put, [(f, b, -s if f % 2 == 0 else s) for f, b, s in faces], x[i, t, :dim] - x[j, t, :dim],
                       pick_one)
        for (c, t), zs in milp.min_speed.items():
            speed = hgon(p.vehicles[c].n_faces) @ x[c, t, dim : dim + 2]
            best = int(np.argmax(speed))
            for h, z in zs:
                put(z, h == best if pick_one else speed[h] >= p.vehicles[c].v_min)
        for (c, w), visits in milp.visits.items():
            near = [np.all(np.abs(x[c, t, :dim] - p.vehicles[c].waypoints[w]) <= p.vehicles[c].goal_tolerance)
                    for t, _ in visits]
            first = int(np.argmax(near)) if any(near) else 0
            for n, (_, u) in enumerate(visits):
                put(u, n == first)
    return out


def _put_faces(put, faces, coord, pick_one, named=None):
    """Every face that holds at the point `coord` (dim,) gets 1, or only the best one
    (`pick_one`); when none holds, the one closest to holding."""
    slack = [(bound - coord[f // 2]) if f % 2 == 0 else (coord[f // 2] - bound) for f, _, bound in faces]
    best = int(np.argmax(slack))
    if pick_one and named is not None:
        best = next((n for n, (f, _, _) in enumerate(faces) if f == named), best)
    for n, (_, b, _) in enumerate(faces):
        put(b, n == best if pick_one else (slack[n] >= 0 or n == best))


def solution_plan(milp: Milp, values) -> Plan:
    """A Plan from a solution's values (`values(var) -> float`), discrete choices included."""
    p = milp.problem
    C, T, dim = len(p.vehicles), p.horizon, p.dim

    def val(x):
        return float(x) if isinstance(x, (int, float)) else float(values(x))

    states = np.array([[[val(milp.position[c][t][k]) for k in range(dim)] + [val(milp.velocity[c][t][k]) for k in range(dim)]
                        for t in range(T + 1)] for c in range(C)])
    controls = np.array([[[val(milp.force[c][t][k]) for k in range(dim)] for t in range(T)] for c in range(C)])
    arrival = np.array([next((t for t in range(T + 1) if val(milp.reached[c][t]) > 0.5), T) for c in range(C)])
    return Plan(states, controls, arrival, active_faces(p, states))


def active_faces(problem: Problem, states: np.ndarray) -> np.ndarray:
    """(C, n_boxes, T+1) the face of each box with the most room at each step (plan order)."""
    dim, T = problem.dim, problem.horizon
    out = np.zeros((len(problem.vehicles), problem.n_boxes, T + 1), dtype=np.int64)
    for t in range(T + 1):
        p = states[:, t, :dim]
        for ob in obstacles_at(problem, t, hidden=True):
            slack = np.stack([ob.lo - p, p - ob.hi], axis=-1).reshape(len(problem.vehicles), 2 * dim)
            out[:, ob.plan_index, t] = np.argmax(slack, axis=-1)
    return out

"""Exact feasibility of a plan, in rational arithmetic (`fractions.Fraction`).

The states are re-derived from the plan's controls and the initial states (the plan's
own states are only compared, never trusted), and every constraint of `verify.constraints`
is checked with no tolerance at all: a plan 1e-12 m inside a box is inside it. Every
float in the Problem and the Plan is taken at its exact binary value.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .constraints import arrival_step, formation_steps, obstacles_at
from .kinematics import axis_dynamics, hgon
from .problem import Plan, Problem, validate

KINDS = ("force", "vertical_force", "speed", "vertical_speed", "min_speed", "position", "static_box", "popup",
         "moving_box", "separation", "waypoint", "goal", "formation")


_LISTS = {"static_box": "static_boxes", "popup": "popups", "moving_box": "moving_boxes", "waypoint": "waypoints"}


@dataclass(frozen=True)
class Violation:
    """One broken constraint. amount: how far past its limit, in the constraint's unit
    (m, m/s or N); box: the index within its kind's list, or the waypoint; other: the
    second vehicle of a separation; face: the H-gon face."""

    kind: str
    vehicle: int
    step: int | None
    amount: float
    box: int | None = None
    other: int | None = None
    face: int | None = None

    def describe(self) -> str:
        where = f"vehicles[{self.vehicle}]"
        if self.other is not None:
            where += f" and vehicles[{self.other}]"
        if self.box is not None:
            where += f" {_LISTS[self.kind]}[{self.box}]"
        if self.step is not None:
            where += f" at step {self.step}"
        if self.face is not None:
            where += f" (face {self.face})"
        return f"{self.kind}: {where}, by {self.amount:.6g}"

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Feasibility:
    """The exact check of a plan.

    states: (C, T+1, 2*dim) object array of Fractions, re-derived from the controls;
    arrival_step: (C,) the first step from which each vehicle holds its goal, -1 never;
    fuel: Σ|f| exactly; cost: Σ arrival_step + fuel_weight · fuel, None when a vehicle
    never arrives; state_deviation: max |plan.states - states| (m or m/s, float).
    """

    violations: tuple[Violation, ...]
    states: np.ndarray
    arrival_step: tuple[int, ...]
    fuel: Fraction
    cost: Fraction | None
    state_deviation: float

    @property
    def feasible(self) -> bool:
        return not self.violations


def _frac(x) -> np.ndarray:
    """Exact Fractions of a float array (object dtype, elementwise arithmetic)."""
    arr = np.asarray(x, dtype=float)
    return np.vectorize(Fraction, otypes=[object])(arr) if arr.size else arr.astype(object)


def simulate(problem: Problem, controls: np.ndarray) -> np.ndarray:
    """(C, T+1, 2*dim) Fractions: the states the controls (C, T, dim) lead to, exactly."""
    dim, T = problem.dim, problem.horizon
    f = _frac(controls)
    out = np.empty((len(problem.vehicles), T + 1, 2 * dim), dtype=object)
    for c, v in enumerate(problem.vehicles):
        ax = axis_dynamics(problem.dt, v.mass, v.damping)
        s = _frac(v.initial_state)
        out[c, 0] = s
        p, vel = s[:dim], s[dim:]
        for t in range(T):
            p, vel = p + ax.a_pv * vel + ax.b_p * f[c, t], ax.a_vv * vel + ax.b_v * f[c, t]
            out[c, t + 1, :dim], out[c, t + 1, dim:] = p, vel
    return out


def _outside(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Fraction:
    """How deep p lies inside [lo, hi] (> 0 inside, <= 0 outside or on a face)."""
    return min(min(p - lo), min(hi - p))


def check(problem: Problem, plan: Plan) -> Feasibility:
    """Check every constraint of `problem` for `plan` exactly (see verify.constraints)."""
    validate(problem, plan)
    dim, T = problem.dim, problem.horizon
    x = simulate(problem, plan.controls)
    f = _frac(plan.controls)
    bad: list[Violation] = []
    pmin, pmax = _frac(problem.position_min), _frac(problem.position_max)
    arrival = []
    for c, v in enumerate(problem.vehicles):
        normals = _frac(hgon(v.n_faces))
        goal, tol = _frac(v.goal), Fraction(v.goal_tolerance)
        for t in range(T):
            proj = normals @ f[c, t, :2] - Fraction(v.f_max)
            if max(proj) > 0:
                h = int(np.argmax(proj))
                bad.append(Violation("force", c, t, float(proj[h]), face=h))
            if dim == 3 and not Fraction(v.fz_min) <= f[c, t, 2] <= Fraction(v.fz_max):
                bad.append(Violation("vertical_force", c, t, float(max(Fraction(v.fz_min) - f[c, t, 2],
                                                                        f[c, t, 2] - Fraction(v.fz_max)))))
        at_goal = [max(abs(x[c, t, :dim] - goal)) <= tol for t in range(T + 1)]
        a = arrival_step(at_goal)
        arrival.append(a)
        if a < 0:
            bad.append(Violation("goal", c, T, float(max(abs(x[c, T, :dim] - goal)) - tol)))
        for t in range(1, T + 1):
            p, vel = x[c, t, :dim], x[c, t, dim:]
            proj = normals @ vel[:2]
            over = proj - Fraction(v.v_max)
            if max(over) > 0:
                h = int(np.argmax(over))
                bad.append(Violation("speed", c, t, float(over[h]), face=h))
            if v.v_min > 0 and (a < 0 or t < a) and max(proj) < Fraction(v.v_min):
                bad.append(Violation("min_speed", c, t, float(Fraction(v.v_min) - max(proj))))
            if dim == 3 and not Fraction(v.vz_min) <= vel[2] <= Fraction(v.vz_max):
                bad.append(Violation("vertical_speed", c, t, float(max(Fraction(v.vz_min) - vel[2],
                                                                        vel[2] - Fraction(v.vz_max)))))
            out_of = max(max(pmin - p), max(p - pmax))
            if out_of > 0:
                bad.append(Violation("position", c, t, float(out_of)))
        for w, point in enumerate(_frac(v.waypoints)):
            miss = min(max(abs(x[c, t, :dim] - point)) - tol for t in range(1, T + 1))
            if miss > 0:
                bad.append(Violation("waypoint", c, None, float(miss), box=w))
    for t in range(1, T + 1):
        for ob in obstacles_at(problem, t):
            lo, hi = _frac(ob.lo), _frac(ob.hi)
            for c in range(len(problem.vehicles)):
                depth = _outside(x[c, t, :dim], lo, hi)
                if depth > 0:
                    bad.append(Violation(ob.kind, c, t, float(depth), box=ob.index))
        sep = Fraction(problem.vehicle_separation)
        for i in range(len(problem.vehicles)):
            for j in range(i + 1, len(problem.vehicles)):
                gap = max(abs(x[i, t, :dim] - x[j, t, :dim]))
                if gap < sep:
                    bad.append(Violation("separation", i, t, float(sep - gap), other=j))
    if problem.formation is not None:
        offsets, tol = _frac(problem.formation.offsets), Fraction(problem.formation.tolerance)
        for t in formation_steps(problem):
            for c in range(1, len(problem.vehicles)):
                off = max(abs(x[c, t, :dim] - x[0, t, :dim] - offsets[c])) - tol
                if off > 0:
                    bad.append(Violation("formation", c, t, float(off)))
    fuel = sum((abs(u) for u in f.ravel()), Fraction(0))
    cost = None if min(arrival) < 0 else sum(arrival) + Fraction(problem.fuel_weight) * fuel
    deviation = float(np.max(np.abs(np.asarray(plan.states, float) - x.astype(float)))) if x.size else 0.0
    return Feasibility(tuple(bad), x, tuple(arrival), fuel, cost, deviation)


def relative_gap(cost, bound) -> float | None:
    """How far a plan of `cost` can be from the optimum when no plan costs less than
    `bound`: max(cost - bound, 0) / max(|cost|, 1); None without either. Relative above one
    step of arrival (every real plan's cost), absolute below it, where only hover fuel is
    left and a 1e-3 m repair margin alone moves the cost by ~1e-5. Exact for Fractions
    until the final float."""
    if cost is None or bound is None:
        return None
    return float(max(cost - bound, 0) / max(abs(cost), 1))

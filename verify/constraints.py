"""What a `Problem`'s constraints ARE, written once for both the MILP (`verify.milp`) and
the exact checker (`verify.exact`), so the two can never describe different problems.

Conventions (thesis 3.23-3.39; docs/models.md):
- steps t = 0..T; the state at t = 0 is data; every constraint on states holds at
  t = 1..T, every constraint on controls at t = 0..T-1;
- the dynamics per axis: p' = p + a_pv v + b_p f, v' = a_vv v + b_v f (exact zero-order
  hold of p' = v, v' = (f - D v)/m); the coefficients are exact rationals of the float
  data when D = 0, else the float64 values of the closed form, taken as exact;
- H-gon normals are the float64 values [sin 2πh/H, cos 2πh/H], h = 1..H, taken as exact;
- boxes (static, pop-ups from their reveal step, moving) are inflated by the
  corner-cutting margin on every side; a vehicle is outside a box when at least one face
  holds: p_k <= lo_k (face 2k) or p_k >= hi_k (face 2k+1), closed on the boundary;
- vehicles i < j are separated when |p_i,k - p_j,k| >= separation on at least one axis;
- arrival: the vehicle reaches its goal (|p_k - g_k| <= goal_tolerance on every axis) at
  `arrival_step` and holds it until T; the cost of a plan is
  Σ_vehicles arrival_step + fuel_weight Σ_t Σ_k |f_k| (3.1-3.2, 3.38);
- v_min, when > 0, holds before arrival only (a vehicle holding its goal may hover);
- waypoints: each is visited (same per-axis tolerance as the goal) at some step 1..T;
- a formation holds |p_c,k - p_0,k - offset_c,k| <= tolerance at every step 1..T that is
  not one of its release steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .problem import Problem


@dataclass(frozen=True)
class Obstacle:
    """One box to stay out of at one step, already inflated by the corner margin.

    kind: "static_box" | "popup" | "moving_box"; index: within its kind's list;
    plan_index: within the plan's box order (static, pop-ups, moving).
    """

    kind: str
    index: int
    plan_index: int
    lo: np.ndarray
    hi: np.ndarray


def obstacles_at(problem: Problem, t: int, hidden: bool = False) -> list[Obstacle]:
    """Every box a vehicle must stay out of at step t >= 1 (with `hidden`, also the
    pop-ups not revealed yet and the moving boxes past their `until`, e.g. to name the
    faces of a plan)."""
    m = problem.corner_margin
    out = []
    for j, b in enumerate(problem.static_boxes):
        out.append(Obstacle("static_box", j, j, b.lo - m, b.hi + m))
    base = len(problem.static_boxes)
    for j, b in enumerate(problem.popups):
        if hidden or t >= b.reveal_step:
            out.append(Obstacle("popup", j, base + j, b.lo - m, b.hi + m))
    base += len(problem.popups)
    for j, b in enumerate(problem.moving_boxes):
        if not hidden and b.until is not None and t > b.until:
            continue
        half = b.half_size[t] + m
        out.append(Obstacle("moving_box", j, base + j, b.center[t] - half, b.center[t] + half))
    return out


def formation_steps(problem: Problem) -> list[int]:
    """Steps 1..T at which the formation holds (none without a formation)."""
    f = problem.formation
    if f is None:
        return []
    released = set(f.release_steps) if f.mode == "released" else set()
    return [t for t in range(1, problem.horizon + 1) if t not in released]


def arrival_step(inside) -> int:
    """The arrival step (3.38) from a vehicle's per-step "inside its goal window" flags
    (T+1,): the first step from which it stays inside until T; -1 if it never does."""
    step = -1
    for t in range(len(inside) - 1, -1, -1):
        if not inside[t]:
            break
        step = t
    return step


def arrival_steps(problem: Problem, states: np.ndarray) -> np.ndarray:
    """(C,) every vehicle's arrival step (`arrival_step`) for float states (C, T+1, 2d)."""
    dim = problem.dim
    return np.asarray([arrival_step(np.all(np.abs(states[c, :, :dim] - v.goal) <= v.goal_tolerance, axis=-1))
                       for c, v in enumerate(problem.vehicles)])

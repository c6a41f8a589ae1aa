"""Planners that turn a scenario into controls and states. `straight` is the baseline;
`relax` (in `uavjax.relax`) plans around what the scenario and the tracks say.

`PlannerConfig` is the `planner=` config group; `pipeline.PLANNERS` maps its names to
functions of ONE scenario.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from .dynamics import VehicleLimits, discretize, safe_norm
from .scenario import Scenario, ScenarioConfig

# bayes_grid: the grid study of chapter 4 (uavjax.bayes_grid); horizon: the receding-horizon
# formation study of chapter 3 (uavjax.chapter3)
NAMES = ("straight", "relax", "bayes_grid", "horizon")


@dataclass(frozen=True)
class PlannerConfig:
    """Static planner settings (`planner=` in `uavjax eval`).

    name: "straight" or "relax". For relax: step, the planning time step in scenario steps
    (the plan's forces are held for `step` steps; it must divide the horizon); lookahead s,
    how far ahead the intruders' predicted boxes count (beyond it their 2σ is too wide to
    plan against: re-planning, not a longer prediction, handles later encounters); the
    relaxation's schedule (see `relax.RelaxConfig`): iterations, restarts, learning_rate m,
    margin m, arrival_offsets.
    """

    name: str = "straight"
    step: int = 5
    lookahead: float = 30.0
    iterations: int = 100
    restarts: int = 2
    learning_rate: float = 100.0
    margin: float = 0.5
    arrival_offsets: tuple[int, ...] = (0, 2)

    def __post_init__(self):
        if self.name not in NAMES:
            raise ValueError(f"planner.name: must be one of {NAMES}, got {self.name!r}")
        if self.step < 1:
            raise ValueError(f"planner.step: must be >= 1, got {self.step}")
        if not self.lookahead >= 0:
            raise ValueError(f"planner.lookahead: must be >= 0 s, got {self.lookahead}")
        if not self.arrival_offsets or any(k < 0 for k in self.arrival_offsets):
            raise ValueError(f"planner.arrival_offsets: must be non-negative steps, got {self.arrival_offsets}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Trajectory:
    """Flown (or planned) motion of every UAV of a scenario.

    states: (..., C, T+1, 2d) [p m, v m/s]; controls: (..., C, T, d) N.
    """

    states: jax.Array
    controls: jax.Array


def clip_force(f, limits: VehicleLimits):
    """Scale a force (..., d) N down, keeping its direction, until the horizontal part
    lies in the circle of radius f_max (inside the force H-gon of thesis 3.33) and the
    vertical part in [fz_min, fz_max]."""
    scale = jnp.minimum(1.0, limits.f_max / jnp.maximum(safe_norm(f[..., :2]), 1e-12))
    if f.shape[-1] == 3:
        fz = f[..., 2]
        room = jnp.where(fz > 0, limits.fz_max, -limits.fz_min)
        scale = jnp.minimum(scale, room / jnp.maximum(jnp.abs(fz), 1e-12))
    return f * scale[..., None]


def steer(lim: VehicleLimits, dt: float, p, v, aim, goal, cruise):
    """The force (d,) N that turns velocity v at position p towards `aim` at speed
    min(cruise, sqrt(2 a d)), d the distance left to `goal` and a half the force limit over
    the mass (so the vehicle brakes in time to hold the goal), clipped to the limits."""
    brake = 0.5 * lim.f_max / lim.mass
    e = aim - p
    speed = jnp.minimum(cruise, jnp.sqrt(2 * brake * jnp.maximum(safe_norm(goal - p) - 0.25 * lim.goal_tolerance, 0.0)))
    v_want = speed * e / jnp.maximum(safe_norm(e), 1e-9)
    return clip_force(lim.mass * (v_want - v) / dt + lim.damping * v, lim)


def straight(cfg: ScenarioConfig, scenario: Scenario) -> Trajectory:
    """Fly the predefined straight path start -> goal at cruise speed (MODELS §5: the
    thesis's predefined path), braking in time to hold the goal.

    Each UAV starts on the line with its cruise velocity; a speed-tracking law aims the
    velocity at the goal with a speed of min(cruise, sqrt(2 a d)), a = half the force
    limit over the mass, and the forces are clipped to the limits before the exact
    discretised dynamics (thesis 3.23) move the vehicle.
    """
    lim = cfg.vehicle
    ad, bd = discretize(cfg.dim, cfg.dt, lim.mass, lim.damping)

    def fly(s0, goal, cruise):
        def step(s, _):
            f = steer(lim, cfg.dt, s[: cfg.dim], s[cfg.dim :], goal, goal, cruise)
            s_next = ad @ s + bd @ f
            return s_next, (s_next, f)

        _, (states, controls) = jax.lax.scan(step, s0, None, length=cfg.horizon)
        return jnp.concatenate([s0[None], states]), controls

    states, controls = jax.vmap(fly)(scenario.uav_start, scenario.uav_goal, scenario.uav_cruise)
    return Trajectory(states=states, controls=controls)


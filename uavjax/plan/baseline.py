"""The baseline planner: fly the predefined straight path, braking in time to hold the goal.

`steer` and `clip_force` are its steering law, which the relaxation reuses for its
initial guesses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..sim.dynamics import Trajectory, VehicleLimits, discretize, safe_norm
from ..sim.scenario import Scenario, ScenarioConfig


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
    the mass (so the vehicle brakes in time to hold the goal), slower still where the
    climb or descent limit needs it (the direction kept), clipped to the limits."""
    brake = 0.5 * lim.f_max / lim.mass
    e = aim - p
    speed = jnp.minimum(cruise, jnp.sqrt(2 * brake * jnp.maximum(safe_norm(goal - p) - 0.25 * lim.goal_tolerance, 0.0)))
    v_want = speed * e / jnp.maximum(safe_norm(e), 1e-9)
    if v_want.shape[-1] == 3:
        # the default UAV climbs at 5 m/s and cruises at 35: aimed steeply at cruise speed, it would
        # climb far past its limit
        room = jnp.where(v_want[..., 2] > 0, lim.vz_max, -lim.vz_min)
        v_want = v_want * jnp.minimum(1.0, room / jnp.maximum(jnp.abs(v_want[..., 2]), 1e-9))[..., None]
    return clip_force(lim.mass * (v_want - v) / dt + lim.damping * v, lim)


def straight(cfg: ScenarioConfig, scenario: Scenario) -> Trajectory:
    """Fly the predefined straight path start -> goal at cruise speed (the thesis's
    predefined path, §3.2), braking in time to hold the goal.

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


"""A reproducible family of hard reference instances for the verifier's benchmarks.

`crossing(seed)`: C UAVs on routes through the middle of a square airspace (so their
paths cross and the separation disjunctions matter), static boxes across the direct
routes, and intruders whose predicted boxes (separation + 2σ, σ growing with look-ahead)
sweep across the middle while the UAVs pass. Routes are sized so that the UAVs need
about three quarters of the horizon to arrive.
"""

from __future__ import annotations

import math

import numpy as np

from .problem import Box, MovingBox, Problem, Vehicle, check_problem


def crossing(seed: int, n_vehicles: int = 3, horizon: int = 20, n_boxes: int = 5, n_intruders: int = 1,
             size: float = 500.0) -> Problem:
    """One 2-D instance; the same seed gives the same instance on every machine."""
    rng = np.random.default_rng(seed)
    centre = np.array([size / 2, size / 2])
    radius, cruise, tol = 0.42 * size, 20.0, 5.0
    v_max, f_max, mass, dt = 35.0, 20.0, 2.0, 1.0
    theta0 = rng.uniform(0, 2 * np.pi)
    vehicles = []
    for c in range(n_vehicles):
        a = theta0 + 2 * np.pi * c / n_vehicles + rng.uniform(-0.3, 0.3)
        start = centre + radius * np.array([math.cos(a), math.sin(a)])
        b = a + np.pi + rng.uniform(-0.4, 0.4)
        goal = centre + radius * np.array([math.cos(b), math.sin(b)])
        heading = (goal - start) / np.linalg.norm(goal - start)
        vehicles.append(Vehicle(initial_state=np.concatenate([start, cruise * heading]), goal=goal, mass=mass,
                                v_max=v_max, f_max=f_max, goal_tolerance=tol, waypoints=np.zeros((0, 2))))
    ends = np.array([p for v in vehicles for p in (v.initial_state[:2], v.goal)])

    boxes = []
    while len(boxes) < n_boxes:
        v = vehicles[rng.integers(n_vehicles)]
        s, g = v.initial_state[:2], v.goal
        along = s + rng.uniform(0.25, 0.75) * (g - s)
        normal = np.array([-(g - s)[1], (g - s)[0]]) / np.linalg.norm(g - s)
        mid = along + rng.uniform(-20, 20) * normal
        half = rng.uniform(20, 45, size=2)
        if np.all(np.abs(ends - mid) < half + 40, axis=1).any():
            continue  # keep every start and goal well clear
        boxes.append(Box(mid - half, mid + half))

    moving = []
    t = np.arange(horizon + 1)
    while len(moving) < n_intruders:
        heading = rng.uniform(0, 2 * np.pi)
        velocity = 45.0 * np.array([math.cos(heading), math.sin(heading)])
        crossing_step = rng.uniform(0.3, 0.6) * horizon
        miss = rng.uniform(-50, 50) * np.array([-math.sin(heading), math.cos(heading)])
        path = centre + miss + (t[:, None] - crossing_step) * velocity
        sigma = 3.0 + 0.5 * t  # m, predicted position σ grows with look-ahead
        half = np.repeat((40.0 + 2 * sigma)[:, None], 2, axis=1)
        near_start = np.abs(ends[0::2][None, :3] - path[:3, None]) < half[:3, None] + 40
        near_goal = np.abs(ends[1::2][None] - path[:, None]) < half[:, None] + tol + 15
        if np.all(near_start, -1).any() or np.all(near_goal, -1).any():
            continue  # the UAVs can leave their starts and hold their goals
        moving.append(MovingBox(path, half))

    problem = Problem(
        dim=2, dt=dt, horizon=horizon, position_min=np.zeros(2), position_max=np.full(2, size),
        vehicles=tuple(vehicles), static_boxes=tuple(boxes), moving_boxes=tuple(moving),
        vehicle_separation=10.0, corner_margin=v_max * dt / 2 * math.sin(math.radians(45)),
        fuel_weight=1.0 / (2 * horizon * math.sqrt(2) * f_max),
    )
    check_problem(problem)
    return problem

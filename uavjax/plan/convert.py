"""From the JAX side to the verifier's contract: one scenario of a batch as a
`verify.Problem`, one flight as a `verify.Plan` (uavjax imports verify for this, and to ask
for certificates), and the plan grid both sides share (step, horizon, ε, corner margin)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

import verify

from ..sim import imm
from ..sim.dynamics import Trajectory
from ..sim.safety import SafetyConfig
from ..sim.scenario import Scenario, ScenarioConfig
from ..sim.setup import Setup, plan_horizon
from ..sim.tracking import AxisModel, Track, position_sigma, predict, turn_path, turn_rates


def intruder_boxes(model: AxisModel, track_: Track, step, n_steps: int, half_size: float, every: int = 1,
                   turn_steps: int = 0, growth_steps: int = 0):
    """Predicted intruder boxes from the estimate at `step` (thesis 3.34), on a plan grid
    of `every` steps; with `turn_steps` > 0 the centres follow the turn the track shows
    over that many steps (`tracking.turn_path`; the σ stays the model's); with
    `growth_steps` > 0 the σ grows that many steps ahead and holds its size beyond.

    track_: (T+1, I, ...) one scenario's tracks. Returns, at steps step, step + every, ...,
    step + n_steps, the centres (I, n_steps/every + 1, d) m and half-sizes (same shape) m:
    the box `half_size` (() or (d,) m) + 2σ of the predicted position, swept over the steps within
    every/2 of each plan step (`swept`). An IMM track's boxes are its modes' mixture: the
    mean path and its 2σ, the modes' spread included (`imm.forecast`). Pure JAX (it runs
    inside the planner; `step` may be traced).
    """
    if track_.cov is None:
        raise ValueError("intruder_boxes: the track needs its covariance history (keep_cov=True)")
    if track_.mode_probability is not None:  # an IMM track: its modes' mixture (`imm.forecast`)
        centre, sigma = imm.forecast(model, track_, step, n_steps)
        return swept(centre, jnp.asarray(half_size) + 2.0 * held(sigma, growth_steps), every)
    mean, cov = track_.mean[step], track_.cov[step]
    means, covs = jax.vmap(lambda m, c: predict(model, m, c, n_steps))(mean, cov)
    centre, half = means[..., 0], jnp.asarray(half_size) + 2.0 * held(position_sigma(covs), growth_steps)
    if turn_steps:
        omega = turn_rates(track_, turn_steps, model.dt)[step]
        centre = jnp.moveaxis(turn_path(track_.position[step], track_.velocity[step], omega, n_steps, model.dt), 0, 1)
    return swept(centre, half, every)


def planned_boxes(setup: Setup, track_: Track, step):
    """The boxes a plan made at scenario step `step` avoids (`intruder_boxes` on the plan
    grid over the horizon, with the setup's box, turn window and `planner.prediction_growth`)."""
    cfg = setup.scenario
    return intruder_boxes(setup.axis_model(), track_, step, cfg.horizon, setup.intruder_half(), every=setup.planner.step,
                          turn_steps=setup.tracking.turn_steps(cfg.dt),
                          growth_steps=int(round(setup.planner.prediction_growth / cfg.dt)))


def held(sigma, growth_steps: int):
    """σ (I, n+1, d) per step ahead, held at its value `growth_steps` ahead from there on
    (0, or past the last step: as it is)."""
    if not 0 < growth_steps < sigma.shape[1] - 1:
        return sigma
    return jnp.where(jnp.arange(sigma.shape[1])[:, None] > growth_steps, sigma[:, growth_steps : growth_steps + 1], sigma)


def swept(centre, half, every: int):
    """Boxes (I, n+1, d) per scenario step -> (I, n/every + 1, d) per plan step, each the
    hull of the boxes within every/2 steps of its plan step. An intruder crosses up to
    450 m in one 5-s plan step: boxes taken only AT the plan steps would let a plan pass
    between two of them, next to where the intruder is in between (the corner margin
    covers the UAV's motion between plan steps, this the intruder's)."""
    lo, hi = centre - half, centre + half
    n = lo.shape[1]
    around = jnp.clip(jnp.arange(0, n, every)[:, None] + jnp.arange(-(every // 2), every // 2 + 1), 0, n - 1)
    lo, hi = jnp.min(lo[:, around], axis=2), jnp.max(hi[:, around], axis=2)
    return (lo + hi) / 2, (hi - lo) / 2


def fuel_weight(cfg: ScenarioConfig, step: int = 1) -> float:
    """ε of thesis 3.1 on a plan grid of `step` scenario steps: so small that a plan's whole
    fuel term stays below one step of arrival time (docs/models.md): 1 / (2 T max|f|₁)."""
    lim = cfg.vehicle
    max_l1 = math.sqrt(2) * lim.f_max + (max(lim.fz_max, -lim.fz_min) if cfg.dim == 3 else 0.0)
    return 1.0 / (2.0 * plan_horizon(cfg, step) * max_l1)


def corner_margin(cfg: ScenarioConfig, safety: SafetyConfig, step: int = 1) -> float:
    """The corner-cutting margin v_max dt / 2 sin γ (thesis 3.36) of a plan step of dt·step."""
    return cfg.vehicle.v_max * cfg.dt * step / 2 * math.sin(math.radians(safety.corner_angle_deg))


def lookahead_steps(cfg: ScenarioConfig, step: int, lookahead: float) -> int:
    """The last plan step within `lookahead` seconds (at most the plan horizon)."""
    return min(math.floor(lookahead / (cfg.dt * step) + 1e-9), plan_horizon(cfg, step))


def to_problem(setup: Setup, scenario: Scenario, boxes=None, step: int = 1, known=None,
               until: int | None = None) -> verify.Problem:
    """ONE scenario (no batch axes) as a Problem; only active UAVs, boxes and pop-ups.

    step: the plan grid, in scenario steps (dt·step, horizon / step; a pop-up counts from
    the first plan step at or after its reveal). boxes: (centres, half_sizes) of the moving
    intruder boxes on that grid, (I, T/step + 1, d) each, e.g. from `intruder_boxes`; only
    active intruders are kept, and of those only the `known` ones (I,) bool when given;
    until: the last plan step their boxes count (None: all).
    """
    cfg, lim = setup.scenario, setup.scenario.vehicle
    horizon = plan_horizon(cfg, step)
    s = jax.tree_util.tree_map(np.asarray, scenario)
    if s.uav_active.ndim != 1:
        raise ValueError("to_problem: takes one scenario, not a batch (index it first)")
    vehicles = tuple(
        verify.Vehicle(
            initial_state=s.uav_start[c].astype(float),
            goal=s.uav_goal[c].astype(float),
            mass=lim.mass, v_max=lim.v_max, f_max=lim.f_max, v_min=lim.v_min,
            vz_min=lim.vz_min, vz_max=lim.vz_max, fz_min=lim.fz_min, fz_max=lim.fz_max,
            damping=lim.damping, n_faces=lim.n_faces, goal_tolerance=lim.goal_tolerance,
            waypoints=np.zeros((0, cfg.dim)),
        )
        for c in np.flatnonzero(s.uav_active)
    )
    static = tuple(verify.Box(s.box_lo[b].astype(float), s.box_hi[b].astype(float))
                   for b in np.flatnonzero(s.box_active))
    popups = tuple(verify.PopUp(s.popup_lo[b].astype(float), s.popup_hi[b].astype(float),
                                -(-int(s.popup_reveal[b]) // step))
                   for b in np.flatnonzero(s.popup_active))
    moving = ()
    if boxes is not None:
        centres, halves = (np.asarray(a, float) for a in boxes)
        keep = s.intruder_active if known is None else s.intruder_active & np.asarray(known)
        moving = tuple(verify.MovingBox(centres[i], halves[i], until) for i in np.flatnonzero(keep))
    formation = None
    if cfg.formation != "none":
        starts = np.stack([v.initial_state[: cfg.dim] for v in vehicles])
        formation = verify.Formation(offsets=starts - starts[0], mode="fixed")
    problem = verify.Problem(
        dim=cfg.dim,
        dt=cfg.dt * step,
        horizon=horizon,
        position_min=cfg.lo,
        position_max=cfg.hi,
        vehicles=vehicles,
        static_boxes=static,
        popups=popups,
        moving_boxes=moving,
        vehicle_separation=setup.safety.uav_separation,
        corner_margin=corner_margin(cfg, setup.safety, step),
        fuel_weight=fuel_weight(cfg, step),
        formation=formation,
    )
    verify.check_problem(problem)
    return problem


def to_plan(scenario: Scenario, flight: Trajectory) -> verify.Plan:
    """ONE scenario's flight as a Plan of its active UAVs (discrete choices unknown)."""
    active = np.flatnonzero(np.asarray(scenario.uav_active))
    return verify.Plan(states=np.asarray(flight.states, float)[active],
                       controls=np.asarray(flight.controls, float)[active])

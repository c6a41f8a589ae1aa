"""How a relaxed plan's separation from an intruder answers the intruder's speed and the
ADS-B noise: differentiable end to end, through the report, the Kalman filter and
prediction (thesis 3.2.1, 3.34), the relaxation's descent and the rollout."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..sim.tracking import TrackerConfig, axis_models, track
from .convert import intruder_boxes
from .instance import Instance, RelaxConfig
from .relax import relax


def tracked_boxes(cfg: RelaxConfig, tracker: TrackerConfig, path: jax.Array, report_error: jax.Array, adsb_sigma,
                  vel_sigma, half_size: float):
    """The intruder's box per step as the planner sees it (the `planner=relax` pipeline for
    one intruder): one ADS-B report at step 0, the true position and velocity plus
    adsb_sigma·ε m and vel_sigma·ε m/s (ε = report_error (2, d)), Kalman-filtered (thesis
    3.2.1) with that report noise and predicted over the horizon; centres = the predicted
    positions (T+1, d), half-sizes = half_size + 2σ (T+1, d) (thesis 3.34). Differentiable
    in the path and both σ."""
    d = cfg.dim
    velocity = jnp.gradient(path, cfg.dt, axis=0)
    pos = path[:1] + adsb_sigma * report_error[:1]
    vel = velocity[:1] + vel_sigma * report_error[1:]
    model = axis_models(tracker, cfg.dt, jnp.full(d, adsb_sigma), jnp.full(d, vel_sigma))
    estimate = track(tracker, model, pos[:, None], vel[:, None], jnp.ones((1, 1), bool))  # one intruder
    centre, half = intruder_boxes(model, estimate, 0, cfg.horizon, half_size)
    return centre[0], half[0]


def encounter(cfg: RelaxConfig, inst: Instance, intruder: jax.Array, speed_scale, adsb_sigma, half_size: float,
              tracker: TrackerConfig | None = None, report_error=None, vel_sigma: float = 1.0,
              margin: float = 0.0) -> Instance:
    """`inst` with its first moving box replaced by one intruder: its true path (T+1, d)
    flown `speed_scale` times as fast about the middle step, seen through one noisy ADS-B
    report and the tracker (`tracked_boxes`; report_error defaults to a 1-σ error along
    every axis; tracker defaults to `TrackerConfig()`), inflated by `margin` (the corner
    margin)."""
    error = jnp.ones((2, cfg.dim)) if report_error is None else report_error
    path = true_path(intruder, speed_scale)
    centre, half = tracked_boxes(cfg, tracker or TrackerConfig(), path, error, adsb_sigma, vel_sigma, half_size)
    return Instance(**{**inst.__dict__, "moving_lo": inst.moving_lo.at[0].set(centre - half - margin),
                       "moving_hi": inst.moving_hi.at[0].set(centre + half + margin),
                       "moving_active": inst.moving_active.at[0].set(True)})


def true_path(intruder: jax.Array, speed_scale) -> jax.Array:
    """The intruder's path (T+1, d) flown `speed_scale` times as fast about its middle step."""
    T = intruder.shape[0] - 1
    mid = T // 2
    tt = mid + speed_scale * (jnp.arange(T + 1) - mid)
    lo = jnp.clip(jnp.floor(tt), 0, T - 1).astype(jnp.int32)
    frac = (tt - lo)[:, None]
    return (1 - frac) * intruder[lo] + frac * intruder[lo + 1]  # linear, extrapolated at the ends


def min_separation(cfg: RelaxConfig, inst: Instance, key, intruder: jax.Array, speed_scale, adsb_sigma,
                   half_size: float, **kw) -> jax.Array:
    """() the smallest horizontal distance (m) between any vehicle's relaxed plan and the
    intruder's TRUE path, for the encounter of `encounter` (kw: its tracker, report_error,
    vel_sigma, margin)."""
    plan = relax(cfg, encounter(cfg, inst, intruder, speed_scale, adsb_sigma, half_size, **kw), key)
    gap = plan.states[:, :, :2] - true_path(intruder, speed_scale)[None, :, :2]
    dist = jnp.sqrt(jnp.sum(gap**2, -1) + 1e-9)
    return jnp.min(jnp.where(inst.active[:, None], dist, jnp.inf))


def separation_sensitivity(cfg: RelaxConfig, inst: Instance, key, intruder, speed_scale, adsb_sigma,
                           half_size: float, **kw):
    """The minimum separation and its gradient with respect to (intruder speed scale, ADS-B
    position σ), through the ADS-B report, the Kalman filter and prediction, the
    relaxation's optimisation and the rollout: (value, (d/dspeed, d/dσ))."""
    f = lambda s, g: min_separation(cfg, inst, key, intruder, s, g, half_size, **kw)
    return jax.value_and_grad(f, argnums=(0, 1))(speed_scale, adsb_sigma)

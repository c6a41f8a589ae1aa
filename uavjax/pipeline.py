"""The evaluation pipeline for ONE scenario, batched at the edge:
sample -> ADS-B reports -> Kalman tracks -> plan -> roll out -> metrics."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp

from .adsb import AdsbConfig, Reports, sample_reports
from .evaluate import Metrics, SafetyConfig, evaluate
from .planners import PLANNERS, Trajectory
from .scenario import Scenario, ScenarioConfig, sample_one
from .tracking import Track, TrackerConfig, axis_models, track


@dataclass(frozen=True)
class Setup:
    """Everything static about one evaluation run (hashable: it keys the jit cache)."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    adsb: AdsbConfig = field(default_factory=AdsbConfig)
    tracking: TrackerConfig = field(default_factory=TrackerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    planner: str = "straight"

    def __post_init__(self):
        if self.planner not in PLANNERS:
            raise ValueError(f"planner.name: must be one of {sorted(PLANNERS)}, got {self.planner!r}")
        self.adsb.period_steps(self.scenario.dt)
        self.adsb.channel(self.scenario.dt)

    def axis_model(self):
        dim = self.scenario.dim
        return axis_models(self.tracking, self.scenario.dt, self.adsb.pos_sigma(dim), self.adsb.vel_sigma(dim))


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Outcome:
    """What one scenario's evaluation produced (leading batch axes when batched)."""

    scenario: Scenario
    reports: Reports
    track: Track
    flight: Trajectory
    metrics: Metrics


def run_one(setup: Setup, key, index) -> Outcome:
    """Evaluate scenario `index` of the run with root `key`."""
    k_scenario, k_adsb = jax.random.split(key)
    cfg = setup.scenario
    scenario = sample_one(k_scenario, cfg, index)
    n_intruders = cfg.max_intruders
    keys = jax.random.split(jax.random.fold_in(k_adsb, index), n_intruders)
    truth = jnp.swapaxes(scenario.intruder, 0, 1)  # (I, T+1, 2d)
    reports = jax.vmap(lambda k, x: sample_reports(k, setup.adsb, cfg.dt, x))(keys, truth)
    model = setup.axis_model()
    tracks = jax.vmap(lambda r: track(setup.tracking, model, r.pos, r.vel, r.received))(reports)
    flight = PLANNERS[setup.planner](cfg, scenario)
    metrics = evaluate(cfg, setup.safety, scenario, flight, tracks, model, setup.tracking.established_after)
    return Outcome(scenario, reports, tracks, flight, metrics)


@partial(jax.jit, static_argnames=("setup", "n"))
def run_batch(setup: Setup, key, start, n: int) -> Outcome:
    """Scenarios start .. start+n-1, batched on a leading axis."""
    return jax.vmap(lambda i: run_one(setup, key, i))(start + jnp.arange(n))


@partial(jax.jit, static_argnames=("setup", "n"))
def metrics_batch(setup: Setup, key, start, n: int) -> Metrics:
    """Only the metrics of scenarios start .. start+n-1 (the rest never leaves the device)."""
    return jax.vmap(lambda i: run_one(setup, key, i).metrics)(start + jnp.arange(n))

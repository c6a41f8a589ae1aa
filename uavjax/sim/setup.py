"""What one run is: the static configuration of every stage, hashable so that it keys the
jit cache. Every wing may import it; it imports only the world's own configs."""

from __future__ import annotations

from dataclasses import dataclass, field

from .adsb import AdsbConfig
from .safety import SafetyConfig
from .scenario import ScenarioConfig
from .tracking import TrackerConfig, axis_models

PLANNER_NAMES = ("straight", "relax")


@dataclass(frozen=True)
class PlannerConfig:
    """Static planner settings (`planner=` in `uavjax eval`).

    name: "straight" or "relax". For relax: step, the planning time step in scenario steps
    (the plan's forces are held for `step` steps; it must divide the horizon); lookahead s,
    how far ahead the intruders' predicted boxes count (beyond it their 2σ is too wide to
    plan against: re-planning, not a longer prediction, handles later encounters); the
    relaxation's schedule (see `uavjax.plan.relax.RelaxConfig`): iterations, restarts,
    learning_rate m, margin m, arrival_offsets.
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
        def bad(name, reason):
            raise ValueError(f"planner.{name}: {reason}, got {getattr(self, name)!r}")

        if self.name not in PLANNER_NAMES:
            bad("name", f"must be one of {PLANNER_NAMES}")
        if self.step < 1:
            bad("step", "must be >= 1")
        if not self.lookahead >= 0:
            bad("lookahead", "must be >= 0 s")
        if not self.arrival_offsets or any(k < 0 for k in self.arrival_offsets):
            bad("arrival_offsets", "must be non-negative steps")
        for name in ("iterations", "restarts"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        if not self.learning_rate > 0:
            bad("learning_rate", "must be > 0")
        if not self.margin >= 0:
            bad("margin", "must be >= 0")


def plan_horizon(cfg: ScenarioConfig, step: int) -> int:
    """Steps of the plan grid: the horizon in units of `step` scenario steps."""
    if step < 1 or cfg.horizon % step:
        raise ValueError(f"planner.step: must divide scenario.horizon = {cfg.horizon}, got {step}")
    return cfg.horizon // step


@dataclass(frozen=True)
class Setup:
    """Everything static about one evaluation run (hashable: it keys the jit cache)."""

    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    adsb: AdsbConfig = field(default_factory=AdsbConfig)
    tracking: TrackerConfig = field(default_factory=TrackerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self):
        self.adsb.period_steps(self.scenario.dt)
        self.adsb.channel(self.scenario.dt)
        if self.planner.name == "relax":
            plan_horizon(self.scenario, self.planner.step)

    def axis_model(self):
        """The tracker's per-axis model, its report noise taken from the ADS-B model."""
        dim = self.scenario.dim
        return axis_models(self.tracking, self.scenario.dt, self.adsb.pos_sigma(dim), self.adsb.vel_sigma(dim))

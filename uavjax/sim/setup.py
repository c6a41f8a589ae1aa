"""What one run is: the static configuration of every stage, hashable so that it keys the
jit cache. Every wing may import it; it imports only the world's own configs."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from .adsb import AdsbConfig
from .safety import SafetyConfig
from .scenario import ScenarioConfig
from .tracking import TrackerConfig, axis_models

PLANNER_NAMES = ("straight", "relax", "choice", "oracle")
PROTECTED = ("nmac", "well-clear")


@dataclass(frozen=True)
class PlannerConfig:
    """Static planner settings (`planner=` in `uavjax eval`).

    name: "straight", "relax" (the relaxation, `uavjax.plan.relax`), "choice" (the
    discrete-choice planner, `uavjax.plan.choice`: plans exactly feasible as they come out,
    its own schedule `ChoiceConfig`) or "oracle" (relax's closed loop with the true
    intruder paths). For relax, choice and oracle: step, the planning time step in
    scenario steps (the plan's forces are held for `step` steps; it must divide the
    horizon); lookahead s, how far ahead the intruders' predicted boxes count (beyond it
    their 2σ is too wide to plan against: re-planning, not a longer prediction, handles
    later encounters); prediction_growth s: the predicted boxes' 2σ grows this far ahead
    and holds its size beyond, so that a look-ahead longer than the tracker's useful
    prediction still counts where an intruder is heading (0: it grows over the whole
    look-ahead); replan s, how often the closed loop re-plans (a multiple of the
    plan step, at most the look-ahead; 0: plan once at step 0 and fly it open loop); the
    relaxation's schedule (see `uavjax.plan.relax.RelaxConfig`): iterations, restarts, learning_rate m, margin m,
    arrival_offsets of the first plan; replan_iterations and replan_learning_rate m of each
    re-plan (a warm start needs steps of metres, not the first plan's steps across the route),
    and its replan_restarts: the warm start and replan_restarts - 1 fresh guesses;
    first_restarts: the restarts of the closed loop's first plan (no previous plan to start
    from, and a UAV committed towards a box at step 0 may be too close to turn by the next);
    near_term s: the closed loop ranks its candidates by depth into a box, a step t s after
    the plan's first counting exp(-t/near_term) of itself (0: every step alike; see
    `RelaxConfig.near_term`); prediction_tolerance m: in that rank, a depth (so discounted)
    into an intruder's predicted box up to this counts as none (see
    `RelaxConfig.prediction_tolerance`).
    avoidable: also fly `oracle_of` this planner on every scenario, so that each NMAC is
    known avoidable (the oracle avoided it) or not (straight and relax).
    protect: what the plan keeps intruders out of, the box each predicted intruder gets
    before its 2σ: "nmac" (`safety.intruder_box`, `intruder_box_vertical`: the NMAC
    cylinder's) or "well-clear" (the well clear's radius and height, `safety.well_clear_*`:
    with `safety=small_uas`, ASTM F3442's 2,000 ft / 250 ft).
    truth: planner=choice's closed loop plans against the TRUE intruder paths (perfect
    surveillance; the oracle of `avoidable`).
    """

    name: str = "straight"
    step: int = 5
    lookahead: float = 30.0
    prediction_growth: float = 0.0
    iterations: int = 100
    restarts: int = 2
    learning_rate: float = 100.0
    margin: float = 0.5
    arrival_offsets: tuple[int, ...] = (0, 2)
    replan: float = 0.0
    replan_iterations: int = 50
    replan_learning_rate: float = 20.0
    replan_restarts: int = 3
    first_restarts: int = 6
    near_term: float = 10.0
    prediction_tolerance: float = 0.0
    avoidable: bool = False
    protect: str = "nmac"
    truth: bool = False

    def __post_init__(self):
        def bad(name, reason):
            raise ValueError(f"planner.{name}: {reason}, got {getattr(self, name)!r}")

        if self.name not in PLANNER_NAMES:
            bad("name", f"must be one of {PLANNER_NAMES}")
        if self.step < 1:
            bad("step", "must be >= 1")
        if not self.lookahead >= 0:
            bad("lookahead", "must be >= 0 s")
        if not self.prediction_growth >= 0:
            bad("prediction_growth", "must be >= 0 s")
        if not self.arrival_offsets or any(k < 0 for k in self.arrival_offsets):
            bad("arrival_offsets", "must be non-negative steps")
        if not self.replan >= 0:
            bad("replan", "must be >= 0 s")
        if self.truth and self.name != "choice":
            bad("truth", "the true intruder paths are planner=choice's closed loop (relax's: planner=oracle)")
        if self.truth and self.replan == 0:
            bad("replan", "planner.truth is a closed loop: must be > 0 s")
        if self.name == "oracle" and self.replan == 0:
            bad("replan", "planner=oracle is a closed loop: must be > 0 s")
        for name in ("iterations", "restarts", "replan_iterations", "replan_restarts", "first_restarts"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        for name in ("learning_rate", "replan_learning_rate"):
            if not getattr(self, name) > 0:
                bad(name, "must be > 0")
        if not self.margin >= 0:
            bad("margin", "must be >= 0")
        if not self.near_term >= 0:
            bad("near_term", "must be >= 0 s")
        if not self.prediction_tolerance >= 0:
            bad("prediction_tolerance", "must be >= 0 m")
        if self.protect not in PROTECTED:
            bad("protect", f"must be one of {PROTECTED}")
        if self.avoidable and self.oracle:
            bad("avoidable", "the oracle is what avoidable is measured against: planner=relax or straight")

    @property
    def oracle(self) -> bool:
        """Whether it plans against the TRUE intruder paths (`planner=oracle`, `truth`)."""
        return self.name == "oracle" or self.truth


def oracle_of(planner: PlannerConfig, dt: float) -> PlannerConfig:
    """The oracle that says whether `planner`'s NMACs were avoidable: the same settings, the
    true intruder paths, re-planning every `replan` s (every plan step for an open loop):
    `planner.truth` for choice, relax's `planner=oracle` for the others."""
    replan = planner.replan or planner.step * dt
    if planner.name == "choice":
        return dataclasses.replace(planner, truth=True, replan=replan, avoidable=False)
    return dataclasses.replace(planner, name="oracle", replan=replan, avoidable=False)


def replan_steps(setup: "Setup") -> int:
    """Plan steps between re-plans (`planner.replan` on the plan grid); the plan horizon
    for `replan = 0` (one plan, flown open loop)."""
    cfg, pl = setup.scenario, setup.planner
    T, plan_dt = plan_horizon(cfg, pl.step), cfg.dt * pl.step
    if pl.replan == 0:
        return T
    r = round(pl.replan / plan_dt)
    if r < 1 or abs(r * plan_dt - pl.replan) > 1e-9 * max(1.0, pl.replan):
        raise ValueError(f"planner.replan: must be a multiple of the plan step {plan_dt:g} s, got {pl.replan!r}")
    if pl.replan > pl.lookahead + 1e-9:
        raise ValueError(f"planner.replan: must be at most planner.lookahead = {pl.lookahead:g} s (the loop would "
                         f"fly steps it never looked at), got {pl.replan!r}")
    return min(r, T)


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
        if self.adsb.source == "recorded" and self.scenario.family != "replay":
            raise ValueError(f"adsb.source: recorded reports come from a recording: they need scenario=replay, "
                             f"got scenario.family={self.scenario.family!r}")
        if self.planner.name != "straight":
            replan_steps(self)

    def intruder_half(self) -> tuple[float, ...]:
        """(d,) m: the half-sizes of a predicted intruder's box before its 2σ inflation,
        the volume `planner.protect` names."""
        s, dim = self.safety, self.scenario.dim
        if self.planner.protect == "well-clear":
            return (s.well_clear_horizontal,) * 2 + (s.well_clear_vertical,) * (dim - 2)
        return s.intruder_half(dim)

    def axis_model(self):
        """The tracker's per-axis model, its report noise taken from the ADS-B model."""
        dim = self.scenario.dim
        return axis_models(self.tracking, self.scenario.dt, self.adsb.pos_sigma(dim), self.adsb.vel_sigma(dim))

"""Falsification: search the encounter family for the encounters that break a planner
(docs/models.md, "Falsification").

A search starts from a context scenario drawn from the family (its routes, boxes, counts,
the UAV each intruder is aimed at and its motion class stay as drawn) and moves the
continuous draws of its intruders (`scenario.IntruderDraws`: anchor time, miss offset,
speed, heading, turn rate, acceleration, climb) and the ADS-B noise draws, each in an
unconstrained coordinate: the Gaussians (miss, noise) as standard normals, the uniforms
as lo + (hi − lo)·sigmoid(z), the heading as an angle. The objective, minimised by
optax's Polyak step towards `target` (or Adam), is the smooth minimum over steps and (UAV, intruder) pairs of the separation in
units of the failure cylinder, max(h / H, v / V) (< 1: inside it), of the FLOWN plan
(planner in the loop) against the intruders' TRUE paths, plus `likelihood_weight` times
the encounter's negative log-prior (the most likely failure, as adaptive stress testing
defines it).

Gradients: `gradient="full"` differentiates the whole pipeline (reports, Kalman filter,
predicted boxes, the relaxation's descent, the rollout); `"frozen"` holds the planner's
response fixed for the step (the gradient of the separation along the intruder's own
path only), so that a step costs one ordinary evaluation, which is also the confirmation
of the current candidate. Every candidate is scored by the ordinary, non-smooth pipeline
(`pipeline.fly_scenario`); a failure counts once it confirms there, and its chain then
starts afresh from the next context scenario, so failures are distinct encounters.
`iterations=1` is Monte Carlo sampling of the family through the same code.

`method="cem"` is the cross-entropy method instead (Rubinstein & Kroese, 2004): every
round evaluates each chain once, at a context scenario chosen by its UAV and intruder
counts (`importance.select`) with its intruders' geometry drawn from a proposal
(`importance.boosted`: one intruder from a product of Student-t's in the draws' normal
coordinates), each a defensive mixture with the family (its share `defensive`), and refits
both to the round's elite (the `elite` share nearest to failing, or the failures once they
are more). Each candidate is still a scenario of the family with its discrete draws, so
its failures are distinct and replay as the others do.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import optax

from ..plan.baseline import straight
from ..plan.pipeline import adsb_keys, fly_scenario
from ..sim.adsb import report_noise
from ..sim.scenario import IntruderDraws, Scenario, ScenarioConfig, sample_encounter, with_draws
from ..sim.setup import Setup

FAILURES = ("nmac", "well_clear", "separation")
METHODS = ("gradient", "cem", "mc")
GRADIENTS = ("frozen", "full")
STEPS = ("polyak", "adam")
SEARCHED = ("anchor_time", "miss", "speed", "heading", "turn_rate", "accel", "climb", "noise")
FAR = 1.0e3  # separation (cylinder units) of a pair that does not exist


@dataclass(frozen=True)
class FalsifyConfig:
    """`falsify.*` of `uavjax falsify` (static).

    failure: what counts as one: "nmac" (500 ft / 100 ft), "well_clear" (DO-365 loss of
    well clear, its distance cylinder as the objective) or "separation" (closer than
    `horizontal` m and, in 3-D, `vertical` m at once); search: the parameters moved (of
    `SEARCHED`; the others stay as drawn); gradient: "frozen" or "full" (module doc);
    step: "polyak" (optax.polyak_sgd: as far along the gradient as would bring the
    objective to `target`, were it linear; its multiplier capped at `learning_rate`) or
    "adam" (Adam's step `learning_rate` in the search coordinates: standard normals,
    logits, radians); aim_steps: steps against the UAVs' straight-line flight before a
    chain's first evaluation (free: that flight does not depend on the intruders);
    starts: chains searched at once (one vmap); iterations: evaluations of a chain before
    it starts afresh (1: Monte Carlo); temperature: of the smooth min and max, in
    cylinder units; likelihood_weight: of the negative log-prior (per nat, in cylinder
    units); budget_s: wall-clock of each search, compile excluded (0: `rounds` only);
    rounds: steps of the whole batch (0: until the budget); monte_carlo: also sample the
    family for the same wall-clock, the baseline; explain: how many failures, the worst
    first, SCIP decides the cause of when the plan violated its own MILP (planner or
    unavoidable), within `explain_time_limit` s each. method: "gradient" (the search
    above), "cem" (the cross-entropy method, module doc: elite its elite's share, smoothing
    how far a round moves its proposal and selection, defensive the family's share of each) or "mc" (Monte
    Carlo alone). aimed: the gradient search's and the cross-entropy method's candidates start
    with every intruder's miss offset at 0, the mode of its density: each aimed at its target
    UAV's nominal position at its anchor time, its other draws as drawn (Monte Carlo's never).
    """

    method: str = "gradient"
    aimed: bool = False
    elite: float = 0.1
    smoothing: float = 0.7
    defensive: float = 0.1
    failure: str = "nmac"
    horizontal: float = 152.4
    vertical: float = 30.48
    search: tuple[str, ...] = SEARCHED
    gradient: str = "frozen"
    step: str = "polyak"
    target: float = 0.5
    aim_steps: int = 3
    starts: int = 32
    iterations: int = 3
    learning_rate: float = 100.0
    temperature: float = 0.05
    likelihood_weight: float = 0.0
    budget_s: float = 60.0
    rounds: int = 0
    monte_carlo: bool = True
    explain: int = 16
    explain_time_limit: float = 20.0

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"falsify.{name}: {why}, got {getattr(self, name)!r}")

        if self.method not in METHODS:
            bad("method", f"must be one of {METHODS}")
        for name in ("elite", "defensive"):
            if not 0 < getattr(self, name) < 1:
                bad(name, "must be in (0, 1)")
        if not 0 < self.smoothing <= 1:
            bad("smoothing", "must be in (0, 1]")
        if self.failure not in FAILURES:
            bad("failure", f"must be one of {FAILURES}")
        if self.gradient not in GRADIENTS:
            bad("gradient", f"must be one of {GRADIENTS}")
        if self.step not in STEPS:
            bad("step", f"must be one of {STEPS}")
        if not self.search or any(s not in SEARCHED for s in self.search):
            bad("search", f"must name some of {SEARCHED}")
        for name in ("starts", "iterations"):
            if getattr(self, name) < 1:
                bad(name, "must be >= 1")
        for name in ("horizontal", "vertical", "learning_rate", "temperature", "explain_time_limit"):
            if not getattr(self, name) > 0:
                bad(name, "must be > 0")
        for name in ("likelihood_weight", "budget_s", "rounds", "explain", "aim_steps", "target"):
            if not getattr(self, name) >= 0:
                bad(name, "must be >= 0")
        if self.budget_s == 0 and self.rounds == 0:
            bad("rounds", "with budget_s = 0 the search needs a number of rounds")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Search:
    """A candidate encounter in the search coordinates (leading axes `...` when batched):
    anchor_time, speed, turn_rate, accel, climb: (..., I) logits of their uniform ranges;
    heading: (..., I) rad; miss: (..., I, d) standard normals (units of the family's miss
    σ); noise: (..., T+1, I, 2, d) the ADS-B position and velocity noise, standard normals."""

    anchor_time: jax.Array
    miss: jax.Array
    speed: jax.Array
    heading: jax.Array
    turn_rate: jax.Array
    accel: jax.Array
    climb: jax.Array
    noise: jax.Array


def _ranges(cfg: ScenarioConfig) -> dict[str, tuple[float, float]]:
    """The family's uniform ranges of the intruder draws (turn rate and acceleration for
    their motion class only; the anchor time is the step window as a time)."""
    lo = int(cfg.encounter_window[0] * cfg.horizon)
    hi = max(int(cfg.encounter_window[1] * cfg.horizon), lo + 1) - 1
    omega = math.radians(cfg.intruder_turn_rate_deg)
    return {"anchor_time": (lo * cfg.dt, hi * cfg.dt), "speed": tuple(cfg.intruder_speed),
            "turn_rate": (-omega, omega), "accel": (-cfg.intruder_accel, cfg.intruder_accel),
            "climb": (-cfg.intruder_vertical_speed, cfg.intruder_vertical_speed) if cfg.dim == 3 else (0.0, 0.0)}


def _miss_sigma(cfg: ScenarioConfig) -> jax.Array:
    return jnp.asarray([cfg.miss_distance] * 2 + [cfg.miss_vertical] * (cfg.dim - 2))


def to_search(cfg: ScenarioConfig, draws: IntruderDraws, noise) -> Search:
    """The search coordinates of ONE scenario's draws (inverse of `to_draws`)."""
    def logit(name, x):
        lo, hi = _ranges(cfg)[name]
        if hi <= lo:
            return jnp.zeros_like(x)
        u = jnp.clip((x - lo) / (hi - lo), 1e-6, 1 - 1e-6)
        return jnp.log(u) - jnp.log1p(-u)

    return Search(logit("anchor_time", draws.anchor_time), draws.miss / _miss_sigma(cfg), logit("speed", draws.speed),
                  draws.heading, logit("turn_rate", draws.turn_rate), logit("accel", draws.accel),
                  logit("climb", draws.climb), noise)


def to_draws(cfg: ScenarioConfig, context: IntruderDraws, z: Search) -> IntruderDraws:
    """The draws of candidate `z` (ONE scenario): `context`'s discrete draws (target,
    motion class) and z's continuous ones, mapped into the family's ranges."""
    def uniform(name, zz):
        lo, hi = _ranges(cfg)[name]
        return lo + (hi - lo) * jax.nn.sigmoid(zz)

    m = context.motion
    return IntruderDraws(
        target=context.target, motion=m, anchor_time=uniform("anchor_time", z.anchor_time),
        miss=z.miss * _miss_sigma(cfg), speed=uniform("speed", z.speed), heading=z.heading,
        turn_rate=jnp.where(m == 1, uniform("turn_rate", z.turn_rate), 0.0),
        accel=jnp.where(m == 2, uniform("accel", z.accel), 0.0), climb=uniform("climb", z.climb))


def log_prior(cfg: ScenarioConfig, draws: IntruderDraws, noise, active) -> jax.Array:
    """(I,) the log-density of each intruder's continuous draws and its ADS-B noise draws
    under the family, plus the log-probability of its motion class (0 for inactive ones):
    the same for a sampled and a searched encounter, so their likelihoods compare. Uniform
    draws add −log(range) inside the range (the search never leaves it); the heading
    −log 2π; the miss and the noise their Gaussian log-densities. A failure's likelihood
    is that of the intruder in its closest approach: an encounter with more intruders is
    a density over more draws, not a less likely failure."""
    half_log_2pi = 0.5 * math.log(2 * math.pi)
    r = _ranges(cfg)
    width = lambda name: r[name][1] - r[name][0]
    flat = lambda name: -math.log(width(name)) if width(name) > 0 else 0.0
    sigma = _miss_sigma(cfg)
    miss = jnp.sum(-0.5 * (draws.miss / sigma) ** 2 - jnp.log(sigma) - half_log_2pi, -1)
    m = draws.motion
    each = (miss + flat("anchor_time") + flat("speed") + flat("climb") - math.log(2 * math.pi)
            + jnp.where(m == 1, flat("turn_rate"), 0.0) + jnp.where(m == 2, flat("accel"), 0.0)
            + jnp.log(jnp.asarray(cfg.motion_probs) / sum(cfg.motion_probs))[m])
    noise_each = jnp.sum(-0.5 * noise**2 - half_log_2pi, axis=(0, 2, 3))  # (I,)
    return jnp.where(active, each + noise_each, 0.0)


def context(setup: Setup, key, index) -> tuple[Scenario, IntruderDraws, jax.Array]:
    """Scenario `index` of the run with root `key`, its intruders' draws and the ADS-B
    noise draws (T+1, I, 2, d) its evaluation would make: the chain's starting point."""
    cfg = setup.scenario
    k_scenario, _ = jax.random.split(key)
    scenario, draws = sample_encounter(k_scenario, cfg, index)
    keys = adsb_keys(setup, key, index)
    noise = jax.vmap(lambda k: report_noise(k, cfg.horizon + 1, cfg.dim), out_axes=1)(keys)
    return scenario, draws, noise


def candidate(cfg: ScenarioConfig, scenario: Scenario, draws: IntruderDraws, z: Search) -> Scenario:
    """The context `scenario` with the intruders and ADS-B noise of candidate `z`."""
    return with_draws(cfg, scenario, to_draws(cfg, draws, z), z.noise)


def cylinder(fcfg: FalsifyConfig, safety) -> tuple[float, float]:
    """The failure's (horizontal, vertical) cylinder, m."""
    if fcfg.failure == "nmac":
        return safety.nmac_horizontal, safety.nmac_vertical
    if fcfg.failure == "well_clear":
        return safety.well_clear_horizontal, safety.well_clear_vertical
    return fcfg.horizontal, fcfg.vertical


def separation(cfg: ScenarioConfig, scale, scenario: Scenario, states, tau=None) -> jax.Array:
    """(T+1, C, I) separation of ONE scenario's flight `states` (C, T+1, 2d) from its TRUE
    intruders in cylinder units, max(h / H, v / V) (< 1: inside); FAR where a pair does not
    exist. With `tau` the max is smooth (τ log(e^{a/τ} + e^{b/τ}) ≥ the max)."""
    d = cfg.dim
    rel = jnp.swapaxes(states[..., :d], 0, 1)[:, :, None] - scenario.intruder[:, None, :, :d]  # (T+1, C, I, d)
    h = jnp.sqrt(jnp.sum(rel[..., :2] ** 2, -1) + 1e-6) / scale[0]
    if d == 3:
        v = jnp.sqrt(rel[..., 2] ** 2 + 1e-6) / scale[1]
        r = jnp.maximum(h, v) if tau is None else tau * jnp.logaddexp(h / tau, v / tau)
    else:
        r = h
    pair = scenario.uav_active[:, None] & scenario.intruder_active[None, :]
    return jnp.where(pair[None], r, FAR)


def smooth_min(r, tau) -> jax.Array:
    return -tau * jax.scipy.special.logsumexp(-r / tau)


def _searched(fcfg: FalsifyConfig, grads: Search) -> Search:
    """The gradient with the parameters not searched zeroed (and any non-finite entry)."""
    return Search(**{k: jnp.where((k in fcfg.search) & jnp.isfinite(g), g, 0.0) for k, g in vars(grads).items()})


def moves_noise(fcfg: FalsifyConfig) -> bool:
    """Whether a search can move the ADS-B noise off the run's own draws (only a full
    gradient, or the likelihood term, has a gradient in it)."""
    return "noise" in fcfg.search and fcfg.iterations > 1 and (fcfg.gradient == "full" or fcfg.likelihood_weight > 0)


def _optimizer(fcfg: FalsifyConfig):
    if fcfg.step == "adam":
        return optax.adam(fcfg.learning_rate)
    # Polyak's step: as far along the gradient as reaches the target, were it linear
    return optax.polyak_sgd(max_learning_rate=fcfg.learning_rate, f_min=fcfg.target, eps=1e-12)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Evaluated:
    """One candidate per chain as the ordinary pipeline scored it (leading axis: chains).

    objective: () the objective; smooth: () its smooth minimum separation alone; closest:
    () the exact separation in cylinder units; horizontal, vertical: () m apart then; min_horizontal: () m the eval's smallest
    horizontal separation of any pair at any step (`scenarios.csv` min_horizontal_m); failed: () bool, confirmed by the ordinary pipeline (NMAC or well-clear event
    counts, or the cylinder for failure=separation); at_step, uav, intruder: () int where
    the closest approach is; log_prior: () of that intruder's draws (`log_prior`); outside: () bool, the true intruder was then
    outside the box the plan avoided at that plan step, or not yet tracked; beyond: () bool,
    that plan step was past the boxes' last counted step (`Planned.until`); violation: ()
    the plan's largest MILP violation (relax and oracle; 0 for straight); draws: the
    candidate's intruder draws (I,) each; scenario,
    flight, planned: the candidate and what the pipeline made of it."""

    objective: jax.Array
    smooth: jax.Array
    closest: jax.Array
    horizontal: jax.Array
    vertical: jax.Array
    min_horizontal: jax.Array
    failed: jax.Array
    at_step: jax.Array
    uav: jax.Array
    intruder: jax.Array
    log_prior: jax.Array
    outside: jax.Array
    beyond: jax.Array
    violation: jax.Array
    draws: IntruderDraws
    scenario: Scenario
    flight: object
    planned: object


def objective(setup: Setup, fcfg: FalsifyConfig, key, index, z: Search, flight_states=None):
    """The objective of candidate `z` of context `index` (ONE chain): the smooth minimum
    separation of the flight (flown through the whole pipeline, or `flight_states` (C, T+1,
    2d) held fixed) less likelihood_weight × its log-prior; aux: (the candidate, the
    pipeline's Outcome or None, the log-prior of each intruder (I,), the smooth minimum
    separation alone)."""
    cfg = setup.scenario
    scale = jnp.asarray(cylinder(fcfg, setup.safety))
    base, draws, _ = context(setup, key, index)
    enc = candidate(cfg, base, draws, z)
    out = fly_scenario(setup, enc, key, index) if flight_states is None else None
    states = out.flight.states if out is not None else flight_states
    value = smooth_min(separation(cfg, scale, enc, states, fcfg.temperature), fcfg.temperature)
    prior = log_prior(cfg, to_draws(cfg, draws, z), z.noise, enc.intruder_active)  # (I,)
    return value - fcfg.likelihood_weight * jnp.sum(prior), (enc, out, prior, value)


def _evaluate_one(setup: Setup, fcfg: FalsifyConfig, key, index, z: Search, want_grad: bool):
    """Score candidate `z` of context `index` (ONE chain) and the objective's gradient."""
    f = partial(objective, setup, fcfg, key, index)
    if fcfg.gradient == "full" and want_grad:
        (value, (enc, out, prior, smooth)), grads = jax.value_and_grad(f, has_aux=True)(z)
    else:
        (_, (enc, out, _, _)) = f(z)
        frozen = jax.lax.stop_gradient(out.flight.states)
        if want_grad:
            (value, (_, _, prior, smooth)), grads = jax.value_and_grad(f, has_aux=True)(z, frozen)
        else:
            value, (_, _, prior, smooth) = f(z, frozen)
            grads = jax.tree_util.tree_map(jnp.zeros_like, z)

    d = setup.scenario.dim
    r = separation(setup.scenario, jnp.asarray(cylinder(fcfg, setup.safety)), enc, out.flight.states)
    t, c, i = jnp.unravel_index(jnp.argmin(r), r.shape)
    apart = out.flight.states[c, t, :d] - enc.intruder[t, i, :d]
    horizontal, vertical = jnp.linalg.norm(apart[:2]), jnp.abs(apart[2]) if d == 3 else jnp.zeros(())
    if fcfg.failure == "nmac":
        failed = out.metrics.nmac > 0
    elif fcfg.failure == "well_clear":
        failed = out.metrics.well_clear_loss > 0
    else:
        failed = jnp.min(r) < 1.0
    outside, beyond, violation = _against_plan(setup, enc, out.planned, t, i)
    draws = to_draws(setup.scenario, context(setup, key, index)[1], z)
    ev = Evaluated(value, smooth, jnp.min(r), horizontal, vertical, jnp.min(out.metrics.min_horizontal), failed, t, c, i, prior[i], outside, beyond, violation, draws, enc, out.flight,
                   out.planned)
    return ev, _searched(fcfg, grads)


def _against_plan(setup: Setup, scenario: Scenario, planned, t, i):
    """Was intruder i at step t outside the box the plan avoided at the nearest plan step
    (or unknown to it), past the boxes' last counted step, and the plan's violation."""
    if planned is None:  # straight: no plan, no boxes
        return jnp.asarray(True), jnp.asarray(False), jnp.asarray(0.0)
    d, step = setup.scenario.dim, setup.planner.step
    k = jnp.clip(jnp.round(t / step).astype(jnp.int32), 0, planned.intruder_centre.shape[1] - 1)
    gap = jnp.abs(scenario.intruder[t, i, :d] - planned.intruder_centre[i, k]) - planned.intruder_half[i, k]
    return jnp.any(gap > 0) | ~planned.known[i], k > planned.until, planned.plan.violation


def _update(fcfg: FalsifyConfig, grads: Search, opt_state, z: Search, smooth):
    """One optimiser step from z along the (masked) gradient of the objective; Polyak's
    step aims the smooth separation `smooth` at the target, and none once below it (a
    negative step would climb away from the failure)."""
    value = jnp.maximum(smooth, fcfg.target)
    updates, opt_state = _optimizer(fcfg).update(grads, opt_state, z, value=value)
    return optax.apply_updates(z, updates), opt_state


@partial(jax.jit, static_argnames=("setup", "fcfg"))
def start_chains(setup: Setup, fcfg: FalsifyConfig, key, index, draws: IntruderDraws | None = None):
    """Chains starting at context scenarios `index` (S,): their coordinates and optimiser
    state. With `aim_steps` the draws first take that many steps against the UAVs'
    straight-line flight (a flight that does not depend on the intruders, so the steps
    cost no evaluation): the encounter the planner then meets is aimed at its UAVs.
    draws: (S, I) intruder draws to start from instead of the contexts' own (the
    cross-entropy method's, `importance.boosted`)."""
    cfg = setup.scenario

    def one(i, given):
        base, own, noise = context(setup, key, i)
        z = to_search(cfg, own if given is None else given, noise)
        if fcfg.aimed:
            z = dataclasses.replace(z, miss=jnp.zeros_like(z.miss))
        if fcfg.aim_steps:
            line = straight(cfg, base).states
            f = jax.value_and_grad(lambda zz: objective(setup, fcfg, key, i, zz, line), has_aux=True)

            def step(carry, _):
                zz, state = carry
                (_, aux), grads = f(zz)
                return _update(fcfg, _searched(fcfg, grads), state, zz, aux[-1]), None

            z = jax.lax.scan(step, (z, _optimizer(fcfg).init(z)), None, length=fcfg.aim_steps)[0][0]
        return z

    z = jax.vmap(one)(index, draws)
    z = jax.tree_util.tree_map(lambda a: jax.lax.convert_element_type(a, a.dtype), z)  # strong types: one compile
    return z, jax.vmap(_optimizer(fcfg).init)(z)


@partial(jax.jit, static_argnames=("setup", "fcfg"))
def search_step(setup: Setup, fcfg: FalsifyConfig, key, index, z: Search, opt_state):
    """Score every chain's candidate (S chains) and take one optimiser step on each:
    (Evaluated, the next z, the next optimiser state). With iterations = 1 (Monte Carlo)
    no gradient is taken."""
    want = fcfg.iterations > 1
    ev, grads = jax.vmap(lambda i, zz: _evaluate_one(setup, fcfg, key, i, zz, want))(index, z)
    if not want:
        return ev, z, opt_state
    z, opt_state = jax.vmap(partial(_update, fcfg))(grads, opt_state, z, ev.smooth)  # grads: already masked
    return ev, z, opt_state


def objective_of(setup: Setup, fcfg: FalsifyConfig, key, index):
    """The objective of context `index` through the whole pipeline as a function of its
    search coordinates (for gradients and finite differences): (z -> (), the context's z)."""
    _, draws, noise = context(setup, key, index)
    return (lambda z: objective(setup, fcfg, key, index, z)[0]), to_search(setup.scenario, draws, noise)

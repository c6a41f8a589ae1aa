"""Rare failures counted: a planner's P(NMAC) on an encounter family by adaptive importance
sampling over the intruders' count and geometry draws (docs/models.md, "Importance sampling").

Each intruder's continuous geometry draws (`scenario.IntruderDraws`: miss offset, speed,
heading, turn rate, acceleration, climb) are mapped to NORMAL coordinates, where the
family's prior is N(0, I): a Gaussian draw divided by its σ, a uniform one through the
inverse normal CDF of its place in its range, so that every point of a proposal in these
coordinates maps back inside the prior's bounded support. The rest of a scenario (routes,
boxes, targets, motion classes, the anchor step, the ADS-B noise) stays as the family
draws it: its weight is 1 (per-step noise weights would degenerate).

The proposal of ONE scenario is a defensive mixture in two independent parts. The count
of intruders is the family's with probability α (`defensive`), else drawn from the fit r
over the family's counts: q(n) = α·p(n) + (1 − α)·r(n). The geometry is the family's with
probability α; else one active intruder, picked uniformly, is drawn from g, a product of
Student-t's (ν = 4) of location `mean` and scale `scale`, and the others stay as drawn.
The likelihood ratio to the prior,

    w = p(n)/q(n) · 1 / (α + (1 − α) · mean_j g(z_j) / φ(z_j))

over the active intruders j, each on the coordinates that shape its path (a turn rate
only for a turning intruder, ...), lies in (0, 1/α²] whatever r and g: never infinite or
NaN. A failure is usually one intruder's doing, so boosting one at a time keeps a failure's
ratio to that one intruder's, where boosting all would multiply their ratios; and g's
tails are heavier than the prior's, so a failure g does not aim at weighs little more than
one it does (a normal g's narrowed tails let a few such failures weigh up to 1/α).

`refit` is one round of the cross-entropy method (Rubinstein & Kroese, "The Cross-Entropy
Method", 2004): the level is the ρ-quantile of the scores (the closest approach in units
of the failure cylinder: < 1 is a failure), or the failure's own level once below it; r is
refit to the counts and g to the closest intruder's coordinates of the samples at or below
the level, weighted by w (the CE step towards p·1[score ≤ level]), each smoothed with the
last fit. However well they fit, `estimate`'s mean of w·failure is unbiased for
P(failure) under the prior.

The cross-entropy method of `uavjax falsify` (`falsify.method=cem`) uses `boost` for the
geometry, and chooses its contexts by their UAV and intruder counts (`select`: rejection
sampling of the family's scenarios in order, refit by `refit_selection`) rather than
changing a context's count, so that every candidate stays a scenario of the family.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp, ndtr, ndtri

from verify import write_atomic

from ..plan import pipeline
from ..records import fingerprint
from ..sim.scenario import IntruderDraws, ScenarioConfig, sample_encounter, with_draws
from ..sim.setup import Setup
from .falsify import FAR, _miss_sigma, _ranges, context, separation

UNIFORMS = ("speed", "turn_rate", "accel", "climb")  # after the miss (d) and before the heading
Z95 = 1.959963984540054  # the normal 97.5 % quantile
DF = 4.0  # ν of g's Student-t's: heavier tails than the prior's normal (module docstring)
LOG_T_CONSTANT = (math.lgamma((DF + 1) / 2) - math.lgamma(DF / 2) - 0.5 * math.log(DF * math.pi)
                  + 0.5 * math.log(2 * math.pi))
EDGE = 1e-6  # a uniform draw's place in its range is kept this far inside (0, 1)


def n_coordinates(cfg: ScenarioConfig) -> int:
    """k: an intruder's normal coordinates, [miss (d), speed, turn rate, accel, climb, heading]."""
    return cfg.dim + len(UNIFORMS) + 1


def to_normal(cfg: ScenarioConfig, draws: IntruderDraws) -> jax.Array:
    """(..., I, k) the normal coordinates of the draws (..., I) (inverse of `from_normal`;
    a coordinate of no width, such as a 2-D climb, is 0)."""
    r = _ranges(cfg)

    def uniform(name, x):
        lo, hi = r[name]
        if hi <= lo:
            return jnp.zeros_like(x)
        return ndtri(jnp.clip((x - lo) / (hi - lo), EDGE, 1 - EDGE))

    heading = ndtri(jnp.clip(jnp.mod(draws.heading, 2 * math.pi) / (2 * math.pi), EDGE, 1 - EDGE))
    rest = [uniform(name, getattr(draws, name)) for name in UNIFORMS] + [heading]
    return jnp.concatenate([draws.miss / _miss_sigma(cfg), jnp.stack(rest, -1)], -1)


def from_normal(cfg: ScenarioConfig, context: IntruderDraws, z: jax.Array) -> IntruderDraws:
    """The draws of normal coordinates z (..., I, k): `context`'s discrete draws (target,
    motion class) and anchor time, z's geometry mapped into the family's ranges (a turn
    rate only for a turning intruder, an acceleration only for an accelerating one)."""
    d, r, m = cfg.dim, _ranges(cfg), context.motion
    at = {name: z[..., d + i] for i, name in enumerate(UNIFORMS)}
    uniform = lambda name: r[name][0] + (r[name][1] - r[name][0]) * ndtr(at[name])
    return IntruderDraws(
        target=context.target, motion=m, anchor_time=context.anchor_time, miss=z[..., :d] * _miss_sigma(cfg),
        speed=uniform("speed"), heading=2 * math.pi * ndtr(z[..., -1]),
        turn_rate=jnp.where(m == 1, uniform("turn_rate"), 0.0), accel=jnp.where(m == 2, uniform("accel"), 0.0),
        climb=uniform("climb"))


def shaping(cfg: ScenarioConfig, draws: IntruderDraws) -> jax.Array:
    """(..., I, k) bool: the coordinates that shape each intruder's path (its density
    counts on these only): the miss, speed and heading always, the turn rate of a turning
    intruder, the acceleration of an accelerating one, the climb where it has a range."""
    r = _ranges(cfg)
    m = draws.motion
    always = jnp.ones(m.shape + (cfg.dim,), bool)
    width = lambda name: r[name][1] > r[name][0]
    cols = [jnp.full(m.shape, width("speed")), (m == 1) & width("turn_rate"), (m == 2) & width("accel"),
            jnp.full(m.shape, width("climb")), jnp.ones(m.shape, bool)]
    return jnp.concatenate([always, jnp.stack(cols, -1)], -1)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Proposal:
    """The boosted intruder's density in normal coordinates, the intruder count's, and the
    prior's share: mean, scale: (k,) the location and scale of g's Student-t's; count: (K,) probabilities of the
    counts the family draws (`scenario.n_intruders` lo..hi), the fit r; defensive: () α in
    (0, 1), the probability that a scenario's geometry is drawn as the family draws it, and
    the prior's share of the count's mixture α·p + (1 − α)·r (bounding each of the two
    factors of a weight by 1/α)."""

    mean: jax.Array
    scale: jax.Array
    count: jax.Array
    defensive: jax.Array


def _counts(cfg: ScenarioConfig) -> tuple[int, int]:
    """The family's intruder counts: (the lowest, how many)."""
    lo, hi = cfg.n_intruders
    return lo, hi - lo + 1


def prior(cfg: ScenarioConfig, defensive: float = 0.1) -> Proposal:
    """The first round's proposal: r the family's uniform counts, g standard t's (location 0,
    scale 1: the prior's place, heavier tails)."""
    if not 0 < defensive < 1:
        raise ValueError(f"defensive: the prior's share must be in (0, 1), got {defensive}")
    k, (_, K) = n_coordinates(cfg), _counts(cfg)
    return Proposal(jnp.zeros(k), jnp.ones(k), jnp.full(K, 1.0 / K), jnp.asarray(defensive))


def family(cfg: ScenarioConfig) -> Proposal:
    """The family itself (α = 1: every scenario as the family draws it, every weight 1):
    Monte Carlo through the same code."""
    k, (_, K) = n_coordinates(cfg), _counts(cfg)
    return Proposal(jnp.zeros(k), jnp.ones(k), jnp.full(K, 1.0 / K), jnp.asarray(1.0))


def _log_count_ratio(cfg: ScenarioConfig, proposal: Proposal, n) -> jax.Array:
    """() log p(n)/q(n) of an intruder count n: the family's uniform p over its counts,
    q = α·p + (1 − α)·r."""
    lo, K = _counts(cfg)
    alpha = proposal.defensive
    return -jnp.log(alpha + (1 - alpha) * K * proposal.count[n - lo])


def log_weight(cfg: ScenarioConfig, proposal: Proposal, z: jax.Array, shapes: jax.Array,
               active: jax.Array) -> jax.Array:
    """() log p/q of ONE scenario's intruder count and normal coordinates z (I, k) (module
    docstring); shapes (I, k) `shaping`; active (I,): the first `count` intruders."""
    u = (z - proposal.mean) / proposal.scale
    # log t_ν(z; mean, scale) - log φ(z), the t's constant against the normal's
    per = (-(DF + 1) / 2 * jnp.log1p(u**2 / DF) - jnp.log(proposal.scale) + 0.5 * z**2 + LOG_T_CONSTANT)
    ratio = jnp.sum(jnp.where(shapes, per, 0.0), -1)  # (I,) log g/φ
    n = jnp.sum(active)
    mean = logsumexp(jnp.where(active, ratio, -jnp.inf)) - jnp.log(jnp.maximum(n, 1))
    alpha = proposal.defensive
    geometry = jnp.where(n > 0, -jnp.logaddexp(jnp.log(alpha), jnp.log1p(-alpha) + mean), 0.0)
    return geometry + _log_count_ratio(cfg, proposal, n)


def boost(cfg: ScenarioConfig, proposal: Proposal, key, draws: IntruderDraws, active):
    """The geometry half of the proposal for ONE scenario whose active intruders (I,) are
    given: with probability 1 − α one of them, picked uniformly, drawn from g, the others
    (and every one, with probability α) as the family drew them `draws` (I,). Returns (the
    draws, their normal coordinates (I, k))."""
    k_mix, k_pick, k_g = jax.random.split(key, 3)
    z0 = to_normal(cfg, draws)
    on = (jax.random.uniform(k_mix) >= proposal.defensive) & jnp.any(active)
    pick = jax.random.categorical(k_pick, jnp.where(active, 0.0, -jnp.inf))
    g = proposal.mean + proposal.scale * jax.random.t(k_g, DF, proposal.mean.shape, z0.dtype)
    boosted = on & (jnp.arange(active.shape[0]) == pick)  # (I,)
    z = jnp.where(boosted[:, None], g, z0)
    keep = lambda new, old: jnp.where(boosted.reshape(boosted.shape + (1,) * (old.ndim - 1)), new, old)
    return jax.tree_util.tree_map(keep, from_normal(cfg, draws, z), draws), z


def propose(cfg: ScenarioConfig, proposal: Proposal, key, draws: IntruderDraws, active):
    """ONE scenario's intruders drawn from the proposal, given the family's own draws of
    every intruder slot (I,) and which of them it made active (I,): (the draws, which are
    active now (I,), their normal coordinates (I, k), the log-weight ()). The count is the
    family's with probability α, else drawn from r; then `boost`. An intruder not boosted
    keeps the family's draws exactly, so a scenario the proposal leaves alone is the family's."""
    k_prior, k_count, k_geometry = jax.random.split(key, 3)
    lo, _ = _counts(cfg)
    fitted = lo + jax.random.categorical(k_count, jnp.log(proposal.count))
    count = jnp.where(jax.random.uniform(k_prior) < proposal.defensive, jnp.sum(active), fitted)
    active = jnp.arange(active.shape[0]) < count
    drawn, z = boost(cfg, proposal, k_geometry, draws, active)
    return drawn, active, z, log_weight(cfg, proposal, z, shaping(cfg, draws), active)


def refit(cfg: ScenarioConfig, proposal: Proposal, z, shapes, closest, count, score, log_w, threshold: float = 1.0,
          rho: float = 0.1, smoothing: float = 0.7, floor: float = 0.05):
    """One cross-entropy round from n samples of the last proposal: z (n, I, k) their
    normal coordinates, shapes (n, I, k) `shaping`, closest (n,) int the intruder of each
    one's closest approach, count (n,) int their intruder counts, score (n,) that approach
    in failure-cylinder units, log_w (n,). Returns (the refit proposal, the level). g's
    mean and scale, and the counts' r, move `smoothing` of the way to the weighted elite's
    (a coordinate no elite sample has keeps its fit), g's scale at least `floor`; numpy,
    float64."""
    z, shapes, score, log_w = (np.asarray(a, np.float64) for a in (z, shapes, score, log_w))
    level = max(float(np.quantile(score, rho)), threshold)
    lo, K = _counts(cfg)
    elite = np.where(score <= level, np.exp(log_w - np.max(log_w)), 0.0)
    histogram = np.bincount(np.asarray(count) - lo, weights=elite, minlength=K)[:K]
    r = np.asarray(proposal.count, np.float64)
    if histogram.sum() > 0:
        r = smoothing * histogram / histogram.sum() + (1 - smoothing) * r
    rows = np.arange(len(score))
    zc, sc = z[rows, np.asarray(closest)], shapes[rows, np.asarray(closest)]  # (n, k)
    w = elite[:, None] * sc
    total = w.sum(0)
    seen = total > 0
    safe = np.where(seen, total, 1.0)
    mean = (w * zc).sum(0) / safe
    scale = np.sqrt((w * (zc - mean) ** 2).sum(0) / safe * (DF - 2) / DF)  # a t_ν of the elite's variance
    old_mean, old_scale = np.asarray(proposal.mean, np.float64), np.asarray(proposal.scale, np.float64)
    mean = np.where(seen, smoothing * mean + (1 - smoothing) * old_mean, old_mean)
    scale = np.where(seen, np.maximum(smoothing * scale + (1 - smoothing) * old_scale, floor), old_scale)
    dtype = np.asarray(proposal.mean).dtype
    fitted = Proposal(jnp.asarray(mean, dtype), jnp.asarray(scale, dtype), jnp.asarray(r, dtype), proposal.defensive)
    return fitted, level


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Selection:
    """The cross-entropy method's choice of context scenarios by their counts (falsification
    only: a chosen context stays a scenario of the family, its counts as drawn): uavs: (U,),
    intruders: (K,) the fit r over the family's UAV and intruder counts (`scenario.n_uavs`,
    `scenario.n_intruders` lo..hi); defensive: () α, the family's share of the mixture
    q = α·p + (1 − α)·r_uavs·r_intruders over the count pairs (p the family's, uniform)."""

    uavs: jax.Array
    intruders: jax.Array
    defensive: jax.Array


def select_prior(cfg: ScenarioConfig, defensive: float = 0.1) -> Selection:
    """The family's own counts (r = p: every context taken)."""
    U, K = cfg.n_uavs[1] - cfg.n_uavs[0] + 1, _counts(cfg)[1]
    return Selection(jnp.full(U, 1.0 / U), jnp.full(K, 1.0 / K), jnp.asarray(defensive))


def selection_log_ratio(cfg: ScenarioConfig, sel: Selection, uavs, intruders) -> np.ndarray:
    """log q/p of count pairs (uavs, intruders) (...,) int."""
    U, K = len(sel.uavs), len(sel.intruders)
    r = (U * np.asarray(sel.uavs)[np.asarray(uavs) - cfg.n_uavs[0]]
         * K * np.asarray(sel.intruders)[np.asarray(intruders) - cfg.n_intruders[0]])
    alpha = float(sel.defensive)
    return np.log(alpha + (1 - alpha) * r)


SELECTION_STREAM = 0x5E  # the selection's acceptance draws: a stream of their own


@partial(jax.jit, static_argnames="setup")
def _candidates(setup: Setup, key, index):
    """(uavs (N,), intruders (N,)) int the counts of context scenarios `index` (N,) of the
    run with root `key` (`falsify.context`'s, neither flown nor reported) and (N,) each
    one's acceptance draw, uniform on [0, 1)."""
    def one(i):
        scenario, _ = sample_encounter(jax.random.split(key)[0], setup.scenario, i)
        u = jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, SELECTION_STREAM), i))
        return jnp.sum(scenario.uav_active), jnp.sum(scenario.intruder_active), u

    return jax.vmap(one)(index)


def select(setup: Setup, sel: Selection, key, start: int, n: int, block: int = 256):
    """n context scenarios chosen from start, start+1, ... in order by rejection sampling
    (a context of counts c is taken with probability (q/p)(c) / max q/p, so the chosen ones
    are draws of q(c)·p(rest | c)): (their indices (n,), the next index to look at, their
    log p/q (n,)). Reproducible: each context's acceptance draw is its own."""
    cfg = setup.scenario
    best = float(sel.defensive) + (1 - float(sel.defensive)) * (
        len(sel.uavs) * float(np.max(sel.uavs)) * len(sel.intruders) * float(np.max(sel.intruders)))
    chosen, ratios = [], []
    while len(chosen) < n:
        index = np.arange(start, start + block)
        uavs, intruders, u = (np.asarray(a) for a in _candidates(setup, key, jnp.asarray(index)))
        ratio = selection_log_ratio(cfg, sel, uavs, intruders)
        taken = np.flatnonzero(u < np.exp(ratio) / best)[: n - len(chosen)]
        chosen += index[taken].tolist()
        ratios += (-ratio[taken]).tolist()
        start = int(index[taken[-1]]) + 1 if len(chosen) == n else start + block
    return np.asarray(chosen), start, np.asarray(ratios)


def refit_selection(cfg: ScenarioConfig, sel: Selection, uavs, intruders, elite, smoothing: float = 0.7) -> Selection:
    """One cross-entropy step of the counts' r: the elite's weighted histograms (elite (n,)
    ≥ 0, the weights of the samples at or below the level), smoothed with the last fit."""
    def fit(r, values, lo):
        r = np.asarray(r, np.float64)
        h = np.bincount(np.asarray(values) - lo, weights=elite, minlength=len(r))[: len(r)]
        return r if h.sum() <= 0 else smoothing * h / h.sum() + (1 - smoothing) * r

    dtype = np.asarray(sel.uavs).dtype
    return Selection(jnp.asarray(fit(sel.uavs, uavs, cfg.n_uavs[0]), dtype),
                     jnp.asarray(fit(sel.intruders, intruders, cfg.n_intruders[0]), dtype), sel.defensive)


def estimate(failed, log_w) -> dict:
    """The importance-sampling estimate of P(failure) from n samples: failed (n,) bool,
    log_w (n,) (all 0: Monte Carlo). value: mean of w·failed (unbiased); sd: the standard
    deviation of w·failed per sample; low, high: the normal 95 % interval (clipped at 0);
    ess: (Σw)²/Σw², the weights' effective samples; failures: how many samples failed.
    JSON-ready."""
    y = np.exp(np.asarray(log_w, np.float64)) * np.asarray(failed, bool)
    w = np.exp(np.asarray(log_w, np.float64))
    n = y.size
    if n < 2:
        raise ValueError(f"estimate: needs at least 2 samples, got {n}")
    value, sd = float(y.mean()), float(y.std(ddof=1))
    half = Z95 * sd / math.sqrt(n)
    return {"value": value, "sd": sd, "low": max(value - half, 0.0), "high": value + half,
            "ess": float(w.sum() ** 2 / (w**2).sum()), "failures": int(np.sum(np.asarray(failed, bool))), "n": n}


def needed(est: dict, relative: float = 0.2) -> float:
    """The samples an estimator of `est`'s per-sample spread needs for a 95 % interval of
    ± `relative` × its value: (1.96 sd / (relative · value))² (inf without a failure)."""
    if est["value"] <= 0:
        return math.inf
    return (Z95 * est["sd"] / (relative * est["value"])) ** 2


PROPOSAL_STREAM = 0x15  # the proposal's draws: a stream of their own, apart from the family's


@partial(jax.jit, static_argnames="setup")
def boosted(setup: Setup, proposal: Proposal, key, index) -> IntruderDraws:
    """(S, I) the intruder draws of context scenarios `index` (S,) of the run with root
    `key`, their geometry drawn from the proposal and their count as drawn (`boost`): the
    cross-entropy method's chains (`falsify.method=cem`: a failure's context stays a
    scenario of the family, so that it replays as one)."""
    def one(i):
        base, draws, _ = context(setup, key, i)
        k = jax.random.fold_in(jax.random.fold_in(key, PROPOSAL_STREAM), i)
        return boost(setup.scenario, proposal, k, draws, base.intruder_active)[0]

    return jax.vmap(one)(index)


@partial(jax.jit, static_argnames="cfg")
def scored(cfg: ScenarioConfig, proposal: Proposal, draws: IntruderDraws, active):
    """What `refit` needs of scenarios whose intruder draws (S, I) (`active` (S, I)) the
    proposal drew: their normal coordinates (S, I, k), `shaping` (S, I, k) and log-weights (S,)."""
    z, shapes = to_normal(cfg, draws), shaping(cfg, draws)
    return z, shapes, jax.vmap(lambda a, b, c: log_weight(cfg, proposal, a, b, c))(z, shapes, active)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Sampled:
    """Scenarios drawn from a proposal and flown (leading axis n): nmac, well_clear_loss:
    (n,) bool, whether the flight had one; score: (n,) its closest approach to a TRUE
    intruder in units of the failure cylinder (FAR without intruders); closest: (n,) int
    that intruder; count: (n,) int the intruders; z, shapes: (n, I, k) the intruders'
    normal coordinates and `shaping`; log_weight: (n,) log p/q."""

    nmac: jax.Array
    well_clear_loss: jax.Array
    score: jax.Array
    closest: jax.Array
    count: jax.Array
    z: jax.Array
    shapes: jax.Array
    log_weight: jax.Array


def _drawn(setup: Setup, proposal: Proposal, key, index):
    """Scenario `index` of the run with root `key`, its intruders drawn from the proposal:
    (the scenario, z, shapes, log-weight). Its ADS-B noise and planner streams are the
    family's scenario `index`'s, so a draw the proposal leaves as the family drew it is
    that scenario."""
    cfg = setup.scenario
    base, draws, noise = context(setup, key, index)
    k = jax.random.fold_in(jax.random.fold_in(key, PROPOSAL_STREAM), index)
    drawn, active, z, log_w = propose(cfg, proposal, k, draws, base.intruder_active)
    scenario = dataclasses.replace(with_draws(cfg, base, drawn, noise), intruder_active=active)
    return scenario, z, shaping(cfg, draws), log_w


@partial(jax.jit, static_argnames=("setup", "n", "cylinder"))
def sample(setup: Setup, proposal: Proposal, key, start, n: int, cylinder: tuple[float, float]) -> Sampled:
    """Scenarios start .. start+n-1 of the run with root `key`, their intruders drawn from
    the proposal, flown by the setup's planner in groups as the eval flies them
    (`pipeline.each`); the score in units of `cylinder` (horizontal, vertical) m."""
    if setup.scenario.family != "encounter":
        raise ValueError(f"scenario.family: importance sampling needs the encounter family's draws, "
                         f"got {setup.scenario.family!r}")
    scale = jnp.asarray(cylinder)

    def group(indices, live):
        scenarios, z, shapes, log_w = jax.vmap(lambda i: _drawn(setup, proposal, key, i))(indices)
        scenarios = pipeline._alive(scenarios, live)
        out = jax.vmap(lambda s: pipeline.fly_scenario(setup, s, key, s.index))(scenarios)
        r = jax.vmap(lambda s, states: jnp.min(separation(setup.scenario, scale, s, states), (0, 1)))(
            scenarios, out.flight.states)  # (n, I)
        score = jnp.min(r, -1) if r.shape[-1] else jnp.full(r.shape[:1], FAR)
        closest = jnp.argmin(r, -1) if r.shape[-1] else jnp.zeros(r.shape[:1], jnp.int32)
        count = jnp.sum(scenarios.intruder_active, -1)
        return Sampled(out.metrics.nmac > 0, out.metrics.well_clear_loss > 0, score, closest, count, z, shapes, log_w)

    return pipeline.each(setup, group, start + jnp.arange(n))


FAILURE_KINDS = ("nmac", "well_clear")


@dataclass(frozen=True)
class ImportanceConfig:
    """How P(failure) is estimated (`run_importance`).

    failure: "nmac" (500 ft / 100 ft) or "well_clear" (the setup's well-clear cylinder);
    rounds: cross-entropy rounds fitting the proposal, per_round scenarios each (0: no
    proposal, the estimate is Monte Carlo's); samples: the scenarios of the final estimate; rho: the elite's share of a round; defensive: α,
    the prior's share of the proposal; smoothing: how far each round moves the fit;
    monte_carlo: scenarios of a plain Monte Carlo estimate beside it (0: none); chunk:
    scenarios flown at a time (per_round, samples and monte_carlo are multiples of it:
    one compile)."""

    failure: str = "nmac"
    rounds: int = 3
    per_round: int = 512
    samples: int = 1024
    rho: float = 0.1
    defensive: float = 0.1
    smoothing: float = 0.7
    monte_carlo: int = 0
    chunk: int = 256

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"importance.{name}: {why}, got {getattr(self, name)!r}")

        if self.failure not in FAILURE_KINDS:
            bad("failure", f"must be one of {FAILURE_KINDS}")
        if self.chunk < 1:
            bad("chunk", "must be >= 1")
        if self.rounds < 0:
            bad("rounds", "must be >= 0")
        for name in ("per_round", "samples", "monte_carlo"):
            n = getattr(self, name)
            if n < 0 or n % self.chunk:
                bad(name, f"must be a multiple of importance.chunk = {self.chunk}")
        if self.samples < 2:
            bad("samples", "must be >= 2")
        if self.rounds and self.per_round == 0:
            bad("per_round", "must be > 0 with rounds > 0")
        for name in ("rho", "defensive"):
            if not 0 < getattr(self, name) < 1:
                bad(name, "must be in (0, 1)")
        if not 0 < self.smoothing <= 1:
            bad("smoothing", "must be in (0, 1]")


def cylinder_of(rcfg: ImportanceConfig, safety) -> tuple[float, float]:
    """The failure's (horizontal, vertical) cylinder, m."""
    if rcfg.failure == "nmac":
        return safety.nmac_horizontal, safety.nmac_vertical
    return safety.well_clear_horizontal, safety.well_clear_vertical


def run_importance(setup: Setup, rcfg: ImportanceConfig, key, advance=lambda n: None, folder=None) -> dict:
    """P(failure) of the setup's planner on its encounter family: `rounds` cross-entropy
    rounds from `prior`, then `samples` scenarios of the fitted proposal (module
    docstring; without rounds, of the `family`: Monte Carlo), and with `monte_carlo` a
    plain Monte Carlo estimate on scenarios of its own. Each phase draws the family's next scenarios (the contexts never repeat).
    advance(n): called after every chunk of n scenarios flown. folder: where each chunk's
    `Sampled` is written (atomically) and, on a rerun of the same settings, read back
    instead of flown again (a round's fit follows from its chunks, so an interrupted run
    resumes where it stopped). JSON-ready: the estimate (`estimate`), each round's level,
    failures and fit, the evaluations it took (the rounds' included) and the Monte Carlo
    estimate."""
    cfg, cyl = setup.scenario, cylinder_of(rcfg, setup.safety)
    tag = fingerprint(setup, rcfg, np.asarray(jax.random.key_data(key)).tolist())
    start = 0

    def one_chunk(proposal, s):
        path = None if folder is None else Path(folder) / f"sampled-{tag}-{s:08d}.npz"
        if path is not None and path.exists():
            with np.load(path) as f:
                return Sampled(**{name: f[name] for name in f.files})
        got = jax.device_get(sample(setup, proposal, key, s, rcfg.chunk, cyl))
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(path, lambda f: np.savez(f, **vars(got)))
        return got

    def fly(proposal, n):
        nonlocal start
        parts = []
        for s in range(start, start + n, rcfg.chunk):
            parts.append(one_chunk(proposal, s))
            advance(rcfg.chunk)
        start += n
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts)

    failed = lambda got: got.nmac if rcfg.failure == "nmac" else got.well_clear_loss
    fit = lambda p: {name: np.asarray(getattr(p, name)).round(4).tolist() for name in ("mean", "scale", "count")}
    proposal, rounds = (prior(cfg, rcfg.defensive) if rcfg.rounds else family(cfg)), []
    for _ in range(rcfg.rounds):
        got = fly(proposal, rcfg.per_round)
        # the cylinder's own level: a flight that failed without entering it (an NMAC is
        # the same cylinder; a loss of well clear also counts its time to it) is elite too
        score = np.where(failed(got), np.minimum(got.score, 1.0), got.score)
        proposal, level = refit(cfg, proposal, got.z, got.shapes, got.closest, got.count, score, got.log_weight, 1.0,
                                rcfg.rho, rcfg.smoothing)
        rounds.append({"level": level, "failures": int(np.sum(failed(got))), **fit(proposal)})
    got = fly(proposal, rcfg.samples)
    out = {"estimate": estimate(failed(got), got.log_weight), "evaluations": start, "rounds": rounds,
           "failure": rcfg.failure}
    if rcfg.monte_carlo:
        mc = fly(family(cfg), rcfg.monte_carlo)
        out["monte_carlo"] = estimate(failed(mc), mc.log_weight)
    return out

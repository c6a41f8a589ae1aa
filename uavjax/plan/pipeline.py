"""The evaluation pipeline for ONE scenario, batched at the edge:
sample -> ADS-B reports -> Kalman tracks -> plan -> roll out -> metrics."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from ..sim.adsb import Reports, recorded_reports, sample_reports
from ..sim.dynamics import Trajectory
from ..sim.safety import Metrics, evaluate
from ..sim.scenario import Scenario, sample_at, sample_one
from ..sim.setup import PlannerConfig, Setup, oracle_of
from ..sim.tracking import Track, track
from . import choice, closed_loop, open_loop
from .baseline import straight


def _choice(cfg, inst, key):
    return choice.plan(cfg, choice.ChoiceConfig(), inst, key).plan


PLANNERS = {
    # ONE scenario, its tracks, the report mask and a key -> (flight, what the planner decided)
    "straight": lambda setup, scenario, track_, received, key: (straight(setup.scenario, scenario), None),
    "relax": lambda setup, *a: (closed_loop.plan if setup.planner.replan else open_loop.plan)(setup, *a),
    "choice": lambda setup, *a: (closed_loop.plan(setup, *a) if setup.planner.replan
                                 else open_loop.plan(setup, *a, solve=_choice)),
    "oracle": closed_loop.plan,
}
PLAN_STREAM = 2  # the planner's random stream: key -> fold_in(PLAN_STREAM) -> fold_in(index)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Outcome:
    """What one scenario's evaluation produced (leading batch axes when batched);
    reports and track are time-major per scenario, (T+1, I, ...), like Scenario.intruder;
    planned: what the planner decided (`open_loop.Planned` for relax and choice, None for straight)."""

    scenario: Scenario
    reports: Reports
    track: Track
    flight: Trajectory
    metrics: Metrics
    planned: open_loop.Planned | None = None


def run_one(setup: Setup, key, index) -> Outcome:
    """Evaluate scenario `index` of the run with root `key`."""
    k_scenario, _ = jax.random.split(key)
    scenario = sample_one(k_scenario, setup.scenario, index)
    return fly_scenario(setup, scenario, key, scenario.index)  # a bundle's scenario keeps its own index


def adsb_keys(setup: Setup, key, index):
    """The ADS-B report streams of scenario `index` of the run with root `key`: (I,) keys."""
    _, k_adsb = jax.random.split(key)
    return jax.random.split(jax.random.fold_in(k_adsb, index), setup.scenario.max_intruders)


def reports_of(setup: Setup, scenario: Scenario, key, index) -> Reports:
    """The ADS-B reports of ONE scenario, time-major (T+1, I, ...): the recording's own
    (`adsb.source=recorded`) or drawn from the run's streams of scenario `index`."""
    if setup.adsb.source == "recorded":
        return recorded_reports(scenario.intruder, scenario.intruder_reported)
    noise = scenario.report_noise  # (T+1, I, 2, d) when the scenario carries its own draws
    one = lambda k, x, e: sample_reports(k, setup.adsb, setup.scenario.dt, x, e)
    keys = adsb_keys(setup, key, index)
    return jax.vmap(one, in_axes=(0, 1, None if noise is None else 1), out_axes=1)(keys, scenario.intruder, noise)


def fly_scenario(setup: Setup, scenario: Scenario, key, index) -> Outcome:
    """Evaluate ONE given scenario (e.g. a hand-built encounter) as scenario `index` of
    the run with root `key`: its ADS-B reports, tracks and plan draw on the run's streams."""
    cfg = setup.scenario
    reports = reports_of(setup, scenario, key, index)
    model = setup.axis_model()
    tracks = track(setup.tracking, model, reports.pos, reports.vel, reports.received)
    fused = reports.received & ~tracks.rejected  # what the innovation gate let in
    k_plan = jax.random.fold_in(jax.random.fold_in(key, PLAN_STREAM), index)
    flight, planned = PLANNERS[setup.planner.name](setup, scenario, tracks, fused, k_plan)
    truth_at = reports.received if setup.adsb.source == "recorded" else None  # the reports that came
    metrics = evaluate(cfg, setup.safety, scenario, flight, tracks, model, reports,
                       setup.tracking.established_after, truth_at, setup.tracking.turn_steps(cfg.dt))
    return Outcome(scenario, reports, tracks, flight, metrics, planned)


GROUP = 16  # a closed loop's scenarios vmapped as one (see `each`)
OPEN_GROUP = 256  # an open loop's or straight flight's


def each(setup: Setup, fn, batch):
    """fn(one group of items, live) over a batch of them (a pytree, leading axis), in
    groups of one width (`jax.lax.map`); live: (width,) bool, False on the copies of the batch's
    last item that fill up the last group, whose UAVs fn makes inactive (`_alive`: no LP
    is solved for them). The width is `GROUP` for a closed loop, whose interior-point
    iterates then stay in the CPU's cache where those of a whole chunk stream from memory
    at every Newton step, and `OPEN_GROUP` otherwise, where the vehicles' LPs of more
    scenarios fill the compacted chunks (`compaction`; an open loop in groups of 16 plans
    ~20 % slower).

    Every group runs one program, behind an optimization barrier on either side (else XLA
    computes on the copies once, and on the kept lanes only, at other widths): a vmap of
    another width rounds differently in float32, and a plan's discrete choices amplify it
    (of the 45 scenarios with an NMAC in encounters 512-4,095 of the default family, 8 had
    none when run alone). A scenario is then sampled and flown the same, bit for bit, in
    any chunk and at any place in it, by a closed loop and by `straight`; an open loop's
    plan still differs in the 7th digit between a group where it flies alone and one where
    others fly beside it (not traced)."""
    width = GROUP if setup.planner.replan else OPEN_GROUP  # an oracle always re-plans
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    k = -(-n // width)
    grown = jax.tree_util.tree_map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], k * width - n, 0)]), batch)
    live = jnp.arange(k * width) < n
    # shapes spelled out, not -1: a family without pop-ups has leaves of no size
    groups = jax.tree_util.tree_map(lambda a: a.reshape((k, width) + a.shape[1:]), (grown, live))
    out = jax.lax.optimization_barrier(jax.lax.map(lambda g: fn(*g), jax.lax.optimization_barrier(groups)))
    return jax.tree_util.tree_map(lambda a: a.reshape((k * width,) + a.shape[2:])[:n], out)


def _alive(scenarios: Scenario, live) -> Scenario:
    """The scenarios (leading axis), their UAVs inactive where live (n,) is False."""
    return dataclasses.replace(scenarios, uav_active=scenarios.uav_active & live[:, None])


def _fly_batch(setup: Setup, key, start, n: int) -> Outcome:
    """`run_one` of scenarios start .. start+n-1, each group sampled as one batch (`each`)."""
    k_scenario, _ = jax.random.split(key)

    def group(indices, live):
        scenarios = _alive(sample_at(k_scenario, setup.scenario, indices), live)
        # a bundle's scenario keeps its own index
        return jax.vmap(lambda s: fly_scenario(setup, s, key, s.index))(scenarios)

    return each(setup, group, start + jnp.arange(n))


@partial(jax.jit, static_argnames=("setup", "n"))
def run_batch(setup: Setup, key, start, n: int) -> Outcome:
    """Scenarios start .. start+n-1, batched on a leading axis."""
    return _fly_batch(setup, key, start, n)


def sizes(scenario: Scenario) -> dict:
    """How many UAVs, intruders, boxes and pop-ups a scenario really has: (...,) int each."""
    count = lambda mask: jnp.sum(mask, axis=-1)
    return {
        "uavs": count(scenario.uav_active),
        "intruders": count(scenario.intruder_active),
        "boxes": count(scenario.box_active),
        "popups": count(scenario.popup_active),
    }


def plan_summary(planned: open_loop.Planned | None) -> dict:
    """Per scenario figures of what the planner decided: for relax and oracle, the MILP
    cost and largest constraint violation (m or m/s, on the plan grid) of the plan it
    committed to, and the number of plans made; none for straight."""
    if planned is None:
        return {}
    return {"cost": planned.plan.cost, "violation": planned.plan.violation, "replans": planned.replans}


@partial(jax.jit, static_argnames=("setup", "n", "n_keep"))
def eval_chunk(setup: Setup, key, start, n: int, n_keep: int = 0):
    """Metrics, sizes and plan summaries of scenarios start .. start+n-1, and the
    scenarios, flights and plans of the first `n_keep` of them (for plots and
    certificates); nothing else leaves the device. With `planner.avoidable` the summaries
    also hold `oracle_nmac`: the NMACs of `oracle_of` the planner on the same scenarios
    (the same reports and streams: only the planner differs). A weighted family's
    summaries hold each encounter's `weight` and the NMACs and losses of well clear of
    `straight` on the same encounters (`straight_nmac`, `straight_well_clear_loss`): the
    reference of the risk ratio; the uncor family's, how each was paired (`tca_step`,
    `hmd`, `vmd` m, `pairing_attempts`)."""
    out = _fly_batch(setup, key, start, n)
    keep = jax.tree_util.tree_map(lambda a: a[:n_keep], (out.scenario, out.flight, out.planned))
    summary = plan_summary(out.planned)
    def again(planner):
        other = dataclasses.replace(setup, planner=planner)
        fly = jax.vmap(lambda s: fly_scenario(other, s, key, s.index).metrics)
        return each(other, lambda s, live: fly(_alive(s, live)), out.scenario)

    if setup.planner.avoidable:
        summary["oracle_nmac"] = again(oracle_of(setup.planner, setup.scenario.dt)).nmac
    if out.scenario.weight is not None:
        reference = again(PlannerConfig(name="straight"))
        summary.update(weight=out.scenario.weight, straight_nmac=reference.nmac,
                       straight_well_clear_loss=reference.well_clear_loss)
    if out.scenario.pairing is not None:
        d = out.scenario.pairing
        summary.update(tca_step=d.tca_step, hmd=d.hmd, vmd=d.vmd, pairing_attempts=d.attempts)
    return out.metrics, sizes(out.scenario), summary, keep

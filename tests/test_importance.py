"""Importance sampling of rare failures (`studies.importance`) against closed forms: the
weights against the sampler they come from, and P(NMAC) of a family whose miss distance
alone decides it."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import norm

from uavjax.sim.scenario import ScenarioConfig, aim_point, sample_encounter
from uavjax.studies import importance as imp

# one UAV, one straight level intruder: the closest approach is the miss offset across the
# relative velocity, horizontally, and the vertical miss (continuous time, straight lines)
DECIDED = ScenarioConfig(dim=3, horizon=60, n_uavs=(1, 1), n_intruders=(1, 1), n_boxes=(0, 0), n_popups=(0, 0),
                         motion_probs=(1.0, 0.0, 0.0), intruder_vertical_speed=0.0, miss_distance=1500.0,
                         miss_vertical=150.0)
NMAC = (152.4, 30.48)
# P(|N(0, σh²)| < 152.4) · P(|N(0, σv²)| < 30.48): the isotropic miss across any direction
P_NMAC = (2 * norm.cdf(NMAC[0] / 1500.0) - 1) * (2 * norm.cdf(NMAC[1] / 150.0) - 1)


def closest_approach(cfg, scenario, draws):
    """ONE scenario's closest approach in NMAC-cylinder units, from its draws alone."""
    _, v_uav = aim_point(cfg, scenario.uav_start, scenario.uav_goal, draws.target[0], draws.anchor_time[0])
    h = draws.heading[0]
    v = draws.speed[0] * jnp.stack([jnp.sin(h), jnp.cos(h)]) - v_uav[:2]
    miss = draws.miss[0]
    across = jnp.abs(miss[0] * v[1] - miss[1] * v[0]) / jnp.linalg.norm(v)
    return jnp.maximum(across / NMAC[0], jnp.abs(miss[2]) / NMAC[1])


@jax.jit
def draw(proposal, key, start):
    """500 scenarios from `start` of the proposal: scores, z, shaping, log-weights."""
    k_family, k_proposal = jax.random.split(key)

    def one(i):
        scenario, draws = sample_encounter(k_family, DECIDED, i)
        drawn, _, z, log_w = imp.propose(DECIDED, proposal, jax.random.fold_in(k_proposal, i), draws,
                                         scenario.intruder_active)
        return closest_approach(DECIDED, scenario, drawn), z, imp.shaping(DECIDED, draws), log_w

    return jax.vmap(one)(start + jnp.arange(500))


MIXED = ScenarioConfig(n_intruders=(0, 3))  # the default family, up to 3 intruders of mixed motion classes


@jax.jit
def weights(proposal):
    """The log-weights of 20,000 scenarios of MIXED drawn from the proposal."""
    def one(i):
        scenario, draws = sample_encounter(jax.random.key(3), MIXED, i)
        k = jax.random.fold_in(jax.random.key(4), i)
        return imp.propose(MIXED, proposal, k, draws, scenario.intruder_active)[3]

    return jax.vmap(one)(jnp.arange(20_000))


def test_the_normal_coordinates_map_back_to_the_draws_inside_the_familys_ranges():
    cfg = MIXED
    _, draws = jax.vmap(lambda i: sample_encounter(jax.random.key(1), cfg, i))(jnp.arange(64))
    back = imp.from_normal(cfg, draws, imp.to_normal(cfg, draws))
    for name in ("miss", "speed", "heading", "turn_rate", "accel", "climb"):
        np.testing.assert_allclose(getattr(back, name), getattr(draws, name), rtol=1e-4, atol=1e-3, err_msg=name)
    far = 40.0 * jax.random.normal(jax.random.key(2), draws.miss.shape[:2] + (imp.n_coordinates(cfg),))
    wild = imp.from_normal(cfg, draws, far)
    assert np.all((wild.speed >= 40.0) & (wild.speed <= 90.0)) and np.all(np.abs(wild.climb) <= 3.0)
    assert np.all((wild.heading >= 0) & (wild.heading <= 2 * math.pi))
    assert np.all(np.abs(wild.turn_rate) <= math.radians(cfg.intruder_turn_rate_deg) + 1e-6)


@pytest.mark.parametrize("mean, scale, count", [(0.7, 0.5, (0.1, 0.2, 0.3, 0.4)), (60.0, 1e-3, (0.0, 0.0, 0.0, 1.0))],
                         ids=["near", "far off"])
def test_the_weights_are_the_density_ratio_of_the_sampler_and_bounded(mean, scale, count):
    """E_q[p/q] = 1 for the sampler itself (the count of 0-3 intruders drawn, up to 1 of
    them boosted, the motion classes mixed, some coordinates counted for some intruders
    only), every log-weight finite and every weight at most 1/α²; with g far from the prior
    and every count but 3 left to the prior's share, the weights are the closed form's."""
    k, alpha = imp.n_coordinates(MIXED), 0.2
    proposal = imp.Proposal(jnp.full(k, mean), jnp.full(k, scale), jnp.asarray(count), jnp.asarray(alpha))
    log_w = np.asarray(weights(proposal), np.float64)
    assert np.all(np.isfinite(log_w)) and np.all(log_w <= -2 * math.log(alpha) + 1e-5)
    w = np.exp(log_w)
    assert abs(w.mean() - 1.0) < 0.05, w.mean()
    assert np.all(np.asarray(weights(imp.family(MIXED))) == 0.0)  # Monte Carlo: the family itself
    if mean == 60.0:
        # counts 0-2 have q = α/4, 3 has α/4 + 1 - α; a geometry of the family weighs 1/α, g's ~0
        count_ratio = np.array([1 / alpha, 1 / alpha, 1 / alpha, 0.25 / (alpha / 4 + 1 - alpha)])
        values = np.concatenate([count_ratio[:1], count_ratio[1:] / alpha])
        assert np.all(np.isclose(w, 0.0, atol=1e-12) | np.any(np.isclose(w[:, None], values, rtol=1e-4), 1))


def test_importance_sampling_of_a_closed_form_failure_probability_is_calibrated_and_beats_monte_carlo():
    """100 seeds: 3 cross-entropy rounds of 500, then 2,000 samples. The 95 % interval holds
    the closed form in >= 90 (a calibrated one fails that with probability 0.01), and is
    narrower than Monte Carlo's of the same 2,000 samples."""
    assert 0.01 < P_NMAC < 0.02
    inside, half = 0, []
    for seed in range(100):
        key = jax.random.key(seed)
        proposal = imp.prior(DECIDED, defensive=0.1)
        for r in range(3):
            score, z, shapes, log_w = draw(proposal, jax.random.fold_in(key, r), r * 500)
            proposal, _ = imp.refit(DECIDED, proposal, z, shapes, np.zeros(500, int), np.ones(500, int), score, log_w)
        parts = [draw(proposal, jax.random.fold_in(key, 3 + b), 1500 + 500 * b) for b in range(4)]
        score, log_w = (np.concatenate([np.asarray(p[i]) for p in parts]) for i in (0, 3))
        est = imp.estimate(score < 1.0, log_w)
        inside += est["low"] <= P_NMAC <= est["high"]
        half.append((est["high"] - est["low"]) / 2)
    monte_carlo = 1.959964 * math.sqrt(P_NMAC * (1 - P_NMAC) / 2000)
    assert inside >= 90, inside
    # the failures are a strip across the miss plane, its direction the relative velocity's:
    # g narrows the vertical miss, not the strip (measured: ~0.6 x Monte Carlo's)
    assert np.median(half) < 0.75 * monte_carlo, (np.median(half), monte_carlo)


def test_the_selection_chooses_the_familys_contexts_at_the_rate_of_its_counts_mixture():
    """Rejection sampling of the family's contexts by their counts (the cross-entropy
    method's selection): the chosen contexts' count pairs have the frequencies of
    q = α·p + (1 − α)·r_uavs·r_intruders (4,000 of them, within 4 binomial σ each), each
    chosen one's log p/q is that of its counts, and choosing in two calls is choosing in
    one. The refit is the weighted histogram of the elite's counts, smoothed."""
    from uavjax.sim.setup import PlannerConfig, Setup

    cfg = ScenarioConfig(dim=2, horizon=20, airspace=(2500.0, 2500.0), n_uavs=(1, 3), n_intruders=(0, 3), n_boxes=(0, 0),
                         n_popups=(0, 0))
    setup, key = Setup(scenario=cfg, planner=PlannerConfig(name="straight")), jax.random.key(5)
    sel = imp.Selection(jnp.asarray([0.7, 0.2, 0.1]), jnp.asarray([0.0, 0.1, 0.3, 0.6]), jnp.asarray(0.2))
    index, after, log_ratio = imp.select(setup, sel, key, 0, 4000)
    assert len(set(index.tolist())) == 4000 and after == index[-1] + 1
    uavs, intruders, _ = (np.asarray(a) for a in imp._candidates(setup, key, jnp.asarray(index)))
    q = 0.2 / 12 + 0.8 * np.outer(sel.uavs, sel.intruders)
    seen = np.zeros((3, 4))
    np.add.at(seen, (uavs - 1, intruders), 1)
    sigma = np.sqrt(4000 * q * (1 - q))
    assert np.all(np.abs(seen - 4000 * q) <= 4 * sigma + 1), (seen, 4000 * q)
    np.testing.assert_allclose(log_ratio, np.log((1 / 12) / q[uavs - 1, intruders]), rtol=1e-6)
    first, middle, _ = imp.select(setup, sel, key, 0, 1500)
    rest, _, _ = imp.select(setup, sel, key, middle, 2500)
    np.testing.assert_array_equal(np.concatenate([first, rest]), index)
    elite = np.zeros(4000)
    elite[:10] = 1.0
    fit = imp.refit_selection(cfg, sel, uavs, intruders, elite, smoothing=0.5)
    np.testing.assert_allclose(fit.uavs, 0.5 * np.bincount(uavs[:10] - 1, minlength=3) / 10 + 0.5 * np.asarray(sel.uavs))
    np.testing.assert_allclose(fit.intruders,
                               0.5 * np.bincount(intruders[:10], minlength=4) / 10 + 0.5 * np.asarray(sel.intruders))


def test_bad_proposal_settings_name_the_field():
    with pytest.raises(ValueError, match="defensive: the prior's share must be in"):
        imp.prior(DECIDED, defensive=0.0)
    with pytest.raises(ValueError, match="estimate: needs at least 2 samples"):
        imp.estimate(np.zeros(1, bool), np.zeros(1))


def test_run_flies_the_proposal_through_the_pipeline_agrees_with_monte_carlo_and_resumes(tmp_path):
    """`run_importance` end to end with the straight planner on the decided family: the rounds move
    the level down and the fit onto small misses, the IS estimate agrees with a Monte Carlo
    estimate of the same pipeline on scenarios of its own, and a rerun that lost chunks flies
    them again to the same answer."""
    from uavjax.sim.setup import PlannerConfig, Setup

    setup = Setup(scenario=DECIDED, planner=PlannerConfig(name="straight"))
    rcfg = imp.ImportanceConfig(rounds=3, per_round=256, samples=512, monte_carlo=4096, chunk=256)
    flown = []
    out = imp.run_importance(setup, rcfg, jax.random.key(0), advance=flown.append, folder=tmp_path)
    assert sum(flown) == out["evaluations"] + 4096 == 3 * 256 + 512 + 4096
    chunks = sorted(tmp_path.glob("sampled-*.npz"))
    assert len(chunks) == 3 + 2 + 16
    for lost in (chunks[1], chunks[4]):  # as if the run had stopped in a round and in the estimate
        lost.unlink()
    assert imp.run_importance(setup, rcfg, jax.random.key(0), folder=tmp_path) == out
    with np.load(chunks[3]) as f:  # the estimate's first chunk, read back, not flown again
        kept = dict(f)
    np.savez(chunks[3], **{**kept, "nmac": np.ones_like(kept["nmac"])})
    tampered = imp.run_importance(setup, rcfg, jax.random.key(0), folder=tmp_path)["estimate"]["failures"]
    assert tampered == out["estimate"]["failures"] - int(kept["nmac"].sum()) + 256
    levels = [r["level"] for r in out["rounds"]]
    assert levels == sorted(levels, reverse=True) and levels[-1] < levels[0]
    assert out["rounds"][-1]["scale"][2] < 0.5  # the vertical miss, in units of its σ
    est, mc = out["estimate"], out["monte_carlo"]
    assert est["failures"] > 4 * mc["failures"] * 512 / 4096  # the proposal fails far more often
    se = lambda e: (e["high"] - e["low"]) / (2 * 1.96)
    assert abs(est["value"] - mc["value"]) < 2.5 * math.hypot(se(est), se(mc)), (est, mc)
    with pytest.raises(ValueError, match="importance.samples: must be a multiple of importance.chunk = 256"):
        imp.ImportanceConfig(samples=100)
    with pytest.raises(ValueError, match="scenario.family: importance sampling needs the encounter family"):
        uncor = Setup(scenario=ScenarioConfig(family="uncor", n_intruders=(1, 1)),
                      planner=PlannerConfig(name="straight"))
        imp.run_importance(uncor, imp.ImportanceConfig(rounds=0, samples=256), jax.random.key(0))


def test_uavjax_risk_writes_its_summary_figure_and_chunks(tmp_path):
    import json
    import os
    import subprocess
    import sys

    args = [sys.executable, "-m", "uavjax", "risk", "planner=straight", "scenario.horizon=40", "scenario.n_uavs=[1,2]",
            "scenario.n_intruders=[1,2]", "importance.rounds=1", "importance.per_round=16", "importance.samples=16",
            "importance.monte_carlo=16", "importance.chunk=16", "progress=false", "hydra.run.dir=run"]
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "importance sampling" in proc.stdout and "Monte Carlo" in proc.stdout
    run = tmp_path / "run"
    summary = json.loads((run / "summary.json").read_text())
    assert summary["evaluations"] == 32 and summary["monte_carlo"]["n"] == 16 and len(summary["rounds"]) == 1
    assert (run / "risk.png").stat().st_size > 10_000
    assert len(list((run / "chunks").glob("sampled-*.npz"))) == 3  # resumed as `run_importance` is


@pytest.mark.parametrize("override, message", [
    ("importance.defensive=1.5", "importance.defensive: must be in (0, 1), got 1.5"),
    ("importance.samples=100", "importance.samples: must be a multiple of importance.chunk = 256, got 100"),
    ("scenario=uncor", "scenario.family: importance sampling needs the encounter family's draws, got 'uncor'"),
])
def test_bad_risk_settings_are_one_line_of_error(override, message, capsys):
    from uavjax.app.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(["risk", override])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and message in err and len(err.strip().splitlines()) == 1, err

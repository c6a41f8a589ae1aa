"""The batched IMM filter against filterpy's IMMEstimator on the full state."""

import numpy as np
import jax
import jax.numpy as jnp
import pytest

from uavjax.sim import imm
from uavjax.sim.kalman import imm_estimator, imm_step
from uavjax.sim.tracking import TrackerConfig, axis_models, lookahead_position, prior_cov, track

POS_SIGMA = np.array([12.0, 12.0, 23.0])
VEL_SIGMA = np.array([1.2, 1.2, 2.3])


def reference(cfg, model, pos, vel, received):
    """filterpy's IMM with the same prior; predict every step, update when a report came,
    predict-only where none did."""
    T, dim = pos.shape
    first = pos[np.argmax(received)] if received.any() else np.zeros(dim)
    est = imm_estimator(model, prior_cov(cfg), first, cfg.use_velocity)
    out = {"mu": [], "x": [], "P": []}
    for t in range(T):
        h = [pos[t, :2]] + ([vel[t, :2]] if cfg.use_velocity else [])
        v = ([pos[t, 2:]] + ([vel[t, 2:]] if cfg.use_velocity else [])) if dim == 3 else []
        imm_step(est, np.concatenate(h + v) if received[t] else None)
        out["mu"].append(est.mu.copy())
        out["x"].append(est.x.copy())
        out["P"].append(est.P.copy())
    return {k: np.array(v) for k, v in out.items()}


def turning_reports(rng, T, dim, drop):
    """Noisy reports of a track that turns at a random rate for a random while."""
    heading, speed = rng.uniform(0, 2 * np.pi), rng.uniform(40, 90)
    rate = np.where((np.arange(T) > rng.integers(0, T)) & (np.arange(T) < rng.integers(0, 2 * T)),
                    rng.uniform(-0.06, 0.06), 0.0)
    psi = heading + np.cumsum(rate)
    v = np.stack([speed * np.cos(psi), speed * np.sin(psi), np.full(T, rng.uniform(-3, 3))], -1)[:, :dim]
    truth = rng.uniform(-2000, 2000, dim) + np.cumsum(v, 0)
    pos = truth + rng.normal(size=(T, dim)) * POS_SIGMA[:dim]
    vel = v + rng.normal(size=(T, dim)) * VEL_SIGMA[:dim]
    return pos, vel, rng.random(T) >= drop


def _blocks(P, dim):
    """A full-state covariance (..., n, n) on [px, py, vx, vy(, pz, vz)] as the track's
    per-axis blocks (..., d, 2, 2) of [p, v]."""
    idx = [[0, 2], [1, 3], [4, 5]][:dim]
    return np.stack([P[..., i, :][..., :, i] for i in map(np.array, idx)], -3)


@pytest.mark.parametrize("dim, use_velocity, drop, n", [(3, True, 0.3, 1000), (2, False, 0.1, 40)])
def test_imm_equals_filterpy(dim, use_velocity, drop, n, monkeypatch):
    """Mode probabilities, fused mean and covariance, and every mode's estimate, to 1e-6
    (float64), over n report sequences with dropouts; filtered in blocks, the same."""
    modes = {"turn_rates_deg": (0.0, 3.0, -3.0), "mode_stay": 0.95} if n > 100 else {}  # fewer modes: faster filterpy
    cfg = TrackerConfig(model="imm", use_velocity=use_velocity, gate=0.0, **modes)
    model = axis_models(cfg, 1.0, POS_SIGMA[:dim], VEL_SIGMA[:dim])
    rng = np.random.default_rng(dim)
    T = 12
    data = [turning_reports(rng, T, dim, drop) for _ in range(n)]
    pos, vel, rec = (jnp.asarray(np.stack([d[i] for d in data], 1)) for i in range(3))
    got = jax.tree_util.tree_map(np.asarray, track(cfg, model, pos, vel, rec))
    refs = [reference(cfg, model, *d) for d in data]
    mu, x, P = (np.stack([r[k] for r in refs], 1) for k in ("mu", "x", "P"))
    np.testing.assert_allclose(got.mode_probability, mu, atol=1e-6)
    state = np.concatenate([got.position[..., :2], got.velocity[..., :2]], -1)
    np.testing.assert_allclose(state, x[..., :4], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(got.cov, _blocks(P, dim), rtol=1e-9, atol=1e-6)
    if dim == 3:
        np.testing.assert_allclose(got.position[..., 2], x[..., 4], rtol=1e-9, atol=1e-6)
    # the fused horizontal covariance, cross terms included, is the mixture of the modes
    spread = got.mode_mean - state[..., None, :]
    fused = np.einsum("...m,...mij->...ij", got.mode_probability,
                      got.mode_cov + spread[..., :, None] * spread[..., None, :])
    np.testing.assert_allclose(fused, P[..., :4, :4], rtol=1e-9, atol=1e-6)
    # the modes took sides: a test where they stayed uniform could not fail on the mixing
    assert np.mean(np.abs(got.mode_probability[5:] - 1 / model.n_modes)) > 0.1
    if n < 100:  # the same tracks in blocks of 16, the last one padded
        monkeypatch.setattr(imm, "BLOCK", 16)
        blocked = track(cfg, model, pos, vel, rec)
        for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(blocked)):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)


def test_imm_gate_rejects_an_outlier_and_restarts_a_jump():
    cfg = TrackerConfig(model="imm")
    model = axis_models(cfg, 1.0, POS_SIGMA, VEL_SIGMA)
    pos, vel, rec = turning_reports(np.random.default_rng(5), 40, 3, 0.0)
    pos[20] += 2000.0  # one outlier
    pos[30:] += 5000.0  # the track jumps for good
    got = track(cfg, model, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(rec))
    rejected = np.flatnonzero(np.asarray(got.rejected))
    assert list(rejected) == [20, 30]  # the outlier, and the jump's first report; its second restarts
    assert np.linalg.norm(np.asarray(got.position[21]) - pos[21]) < 100
    assert np.linalg.norm(np.asarray(got.position[35]) - pos[35]) < 100


def test_turn_mode_transition_flies_the_familys_turn():
    """A coordinated-turn mode's transition from the true state follows the encounter
    family's turning intruder (its trapezoid rule differs by centimetres over 30 s)."""
    from uavjax.sim.scenario import ScenarioConfig, intruder_track

    cfg = ScenarioConfig(horizon=30)
    truth = np.asarray(intruder_track(cfg, 0, jnp.zeros(3), 60.0, 0.7, np.radians(3.0), 0.0, 0.0))
    F = imm.turn_transition(-np.radians(3.0), 1.0)  # the family turns clockwise
    state = truth[0, [0, 1, 3, 4]]
    for t in range(1, 31):
        state = F @ state
    np.testing.assert_allclose(state[:2], truth[30, :2], atol=0.5)
    np.testing.assert_allclose(imm.turn_transition(0.0, 2.0), [[1, 0, 2, 0], [0, 1, 0, 2], [0, 0, 1, 0], [0, 0, 0, 1]])


def _turn_then_straight(T=150):
    """60 m/s, straight until step 30, a 3 °/s turn until step 90, straight again."""
    rate = np.where((np.arange(T + 1) >= 30) & (np.arange(T + 1) < 90), np.radians(3.0), 0.0)
    psi = 0.7 + np.concatenate([[0], np.cumsum(rate[:-1])])
    v = np.stack([60 * np.sin(psi), 60 * np.cos(psi), np.full(T + 1, 1.0)], -1)
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v[1:] + v[:-1]), 0)]) + [100, -200, 80]
    return jnp.asarray(np.concatenate([pos, v], -1))


def test_a_turn_shows_in_the_modes_and_the_imm_predicts_it_and_its_end():
    from uavjax.sim.adsb import AdsbConfig, sample_reports

    truth, adsb = _turn_then_straight(), AdsbConfig()
    trackers = {"cv": TrackerConfig(turn_window=0), "turn": TrackerConfig(), "imm": TrackerConfig(model="imm")}
    reps = [sample_reports(jax.random.key(seed), adsb, 1.0, truth) for seed in range(3)]
    pos, vel, rec = (jnp.stack([getattr(r, k) for r in reps], 1) for k in ("pos", "vel", "received"))
    errors = {}
    for name, cfg in trackers.items():  # three report draws as one batch of tracks
        model = axis_models(cfg, 1.0, adsb.pos_sigma(3), adsb.vel_sigma(3))
        est = track(cfg, model, pos, vel, rec)
        ahead = np.asarray(lookahead_position(model, est, 30, cfg.turn_steps(1.0))[:-30])
        errors[name] = np.linalg.norm(ahead - np.asarray(truth[30:, None, :3]), axis=-1).T
        if name == "imm":
            p_turn = 1 - np.asarray(est.mode_probability[..., 0]).T
    p_turn = np.mean(p_turn, 0)
    e = {k: np.mean(v, 0) for k, v in errors.items()}
    assert p_turn[10:30].max() < 0.2 and p_turn[36:90].min() > 0.8 and p_turn[100:].max() < 0.2
    assert p_turn[30 + 8] > 0.5 and p_turn[90 + 10] < 0.5  # within a few reports each way
    assert e["imm"][35:60].mean() < 0.2 * e["cv"][35:60].mean()  # in the turn: CV misses it
    assert e["imm"][90:120].mean() < 0.8 * e["turn"][90:120].mean()  # after it: the window still turns


def test_imm_2sigma_boxes_are_calibrated_on_the_default_family():
    """The fraction of true positions inside the predicted 2σ box (every axis), 10 s and
    30 s ahead, from every established estimate of 32 default encounters."""
    from uavjax.bench.prediction import score_chunk
    from uavjax.sim.setup import Setup

    setup = Setup()
    got = jax.jit(lambda: score_chunk(setup, {"imm": TrackerConfig(model="imm")}, jax.random.key(0), 0, 32))()
    for horizon in setup.safety.lookahead:
        _, count, inside, width = (np.asarray(a) for a in got[("imm", horizon)])
        assert count.sum() > 5000
        assert 0.90 <= inside.sum() / count.sum() <= 0.99, (horizon, inside.sum() / count.sum())
        assert np.nanmedian(width) < 2000.0  # not kilometres: a box the planner can use


def test_bad_imm_settings_are_clear_errors():
    for kwargs, field in [({"switching": (0.5, 0.5)}, "switching"), ({"mode_accel_psd": (1.0,)}, "mode_accel_psd"),
                          ({"turn_rates_deg": ()}, "turn_rates_deg"), ({"mode_stay": 0.0}, "mode_stay"),
                          ({"initial_modes": (0.5, 0.1, 0.1, 0.1, 0.1)}, "initial_modes"),
                          ({"turn_rates_deg": (0.0, 3.0), "switching": (0.9, 0.2, 0.1, 0.9)}, "switching")]:
        with pytest.raises(ValueError, match=f"tracking.{field}"):
            TrackerConfig(model="imm", **kwargs)


def test_imm_boxes_hold_a_turning_intruder_and_stay_narrow_for_a_straight_one():
    """The planner's boxes from an IMM track (`intruder_boxes`): the mixture's mean path and
    2σ, equal to the look-ahead of every estimate (`imm.ahead`) at its step."""
    from uavjax.plan.convert import intruder_boxes
    from uavjax.sim.adsb import AdsbConfig, sample_reports
    from uavjax.sim.scenario import ScenarioConfig, intruder_track

    cfg, adsb, tracker = ScenarioConfig(horizon=100), AdsbConfig(), TrackerConfig(model="imm")
    truths = [intruder_track(cfg, 0, jnp.asarray([100.0, -200.0, 80.0]), 60.0, 0.7, np.radians(w), 0.0, 2.0)
              for w in (3.0, 0.0)]
    reps = [sample_reports(jax.random.key(i), adsb, cfg.dt, t) for i, t in enumerate(truths)]
    pos, vel, rec = (jnp.stack([getattr(r, k) for r in reps], 1) for k in ("pos", "vel", "received"))
    model = axis_models(tracker, cfg.dt, adsb.pos_sigma(3), adsb.vel_sigma(3))
    est = track(tracker, model, pos, vel, rec)
    now, ahead, half = 40, 30, 76.2
    centre, size = intruder_boxes(model, est, now, ahead, half)  # (2, 31, 3) each
    for i, truth in enumerate(truths):
        assert np.all(np.abs(np.asarray(truth[now + ahead, :3]) - centre[i, -1]) <= size[i, -1])
    cv = TrackerConfig(turn_window=0)
    cv_model = axis_models(cv, cfg.dt, adsb.pos_sigma(3), adsb.vel_sigma(3))
    cv_centre, cv_size = intruder_boxes(cv_model, track(cv, cv_model, pos, vel, rec), now, ahead, half)
    assert not np.all(np.abs(np.asarray(truths[0][now + ahead, :3]) - cv_centre[0, -1]) <= cv_size[0, -1])
    assert np.all(size[1, -1] <= 1.2 * cv_size[1, -1])  # the straight one's box stays as narrow as CV's
    mean, sigma = imm.ahead(model, est, ahead)
    np.testing.assert_allclose(centre[:, -1], mean[now], rtol=1e-9)
    np.testing.assert_allclose(size[:, -1], half + 2 * sigma[now], rtol=1e-9)
    # held beyond 10 steps (`planner.prediction_growth`): the mixture's spread stops there too
    held = intruder_boxes(model, est, now, ahead, half, growth_steps=10)[1]
    np.testing.assert_allclose(held[:, 10:], np.broadcast_to(size[:, 10:11], held[:, 10:].shape), rtol=1e-12)
    assert np.all(size[:, -1] > held[:, -1])


def test_eval_with_the_imm_shows_turning_intruders_in_their_turn_probability():
    from uavjax.plan.pipeline import run_batch
    from uavjax.sim.scenario import ScenarioConfig
    from uavjax.sim.setup import PlannerConfig, Setup

    setup = Setup(scenario=ScenarioConfig(horizon=40, n_intruders=(4, 4), motion_probs=(0.5, 0.5, 0.0)),
                  tracking=TrackerConfig(model="imm"), planner=PlannerConfig(name="straight"))
    out = jax.device_get(run_batch(setup, jax.random.key(0), 0, 8))
    truth = out.scenario.intruder  # (n, T+1, I, 6)
    heading = np.unwrap(np.arctan2(truth[..., 3], truth[..., 4]), axis=1)
    turning = np.abs(heading[:, -1] - heading[:, 0]) / 40 > np.radians(1.0)  # (n, I)
    p = out.metrics.turn_probability
    assert p.shape == turning.shape and np.all((p >= 0) & (p <= 1))
    assert p[turning].mean() > 0.6 and p[~turning].mean() < 0.3
    assert np.all(np.isfinite(out.metrics.track_rmse))


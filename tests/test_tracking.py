"""The batched Kalman filter against filterpy's full-state filter."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st

from uavjax.sim.tracking import (
    Track,
    TrackerConfig,
    axis_models,
    chi2_quantile,
    lookahead_position,
    predict,
    prior_cov,
    track,
    track_batch,
    turn_ahead,
    turn_path,
    turn_rates,
)

POS_SIGMA = np.array([12.0, 12.0, 23.0])
VEL_SIGMA = np.array([1.2, 1.2, 2.3])


def full_state_filter(cfg, model, dim):
    """filterpy's filter over the whole state, ordered axis by axis: [x, vx, (ax), y, ...]."""
    k, m = cfg.order, model.R.shape[-1]
    n = dim * k
    kf = KalmanFilter(dim_x=n, dim_z=dim * m)
    F, Q, H, R, P = (np.zeros(s) for s in [(n, n), (n, n), (dim * m, n), (dim * m, dim * m), (n, n)])
    for a in range(dim):
        s, r = slice(a * k, (a + 1) * k), slice(a * m, (a + 1) * m)
        F[s, s], Q[s, s], P[s, s] = model.F, np.asarray(model.Q[a]), np.asarray(prior_cov(cfg))
        H[r, s], R[r, r] = model.H, np.asarray(model.R[a])
    kf.F, kf.Q, kf.H, kf.R, kf.P = F, Q, H, R, P
    return kf


def reference(cfg, model, pos, vel, received):
    """Run filterpy with the same prior convention: centred on the first received report,
    one step before step 0; predict every step, update when a report was received."""
    T, dim = pos.shape
    kf = full_state_filter(cfg, model, dim)
    x = np.zeros(dim * cfg.order)
    x[0 :: cfg.order] = pos[np.argmax(received)] if received.any() else 0.0
    kf.x = x
    means, covs = [], []
    for t in range(T):
        kf.predict()
        if received[t]:
            z = np.stack([pos[t], vel[t]], -1).ravel() if cfg.use_velocity else pos[t]
            kf.update(z)
        means.append(kf.x.reshape(dim, cfg.order).copy())
        covs.append(np.stack([kf.P[a * cfg.order:(a + 1) * cfg.order, a * cfg.order:(a + 1) * cfg.order]
                              for a in range(dim)]))
    return np.array(means), np.array(covs)


def reports(seed, T, dim, drop):
    rng = np.random.default_rng(seed)
    vel = np.array([80.0, -30.0, 2.0][:dim])
    truth = 3000.0 + np.arange(T)[:, None] * vel + np.cumsum(rng.normal(size=(T, dim)), 0)
    pos = truth + rng.normal(size=(T, dim)) * POS_SIGMA[:dim]
    v = vel + rng.normal(size=(T, dim)) * VEL_SIGMA[:dim]
    received = rng.random(T) >= drop
    return pos, v, received


@pytest.mark.parametrize("model_name, use_velocity", [("cv", True), ("cv", False), ("ca", True), ("ca", False)])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("drop", [0.0, 0.4])
def test_filter_equals_filterpy(model_name, use_velocity, dim, drop):
    cfg = TrackerConfig(model=model_name, use_velocity=use_velocity)
    model = axis_models(cfg, 1.0, POS_SIGMA[:dim], VEL_SIGMA[:dim])
    pos, vel, received = reports(dim + int(10 * drop), 40, dim, drop)
    got = track(cfg, model, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(received))
    want_mean, want_cov = reference(cfg, model, pos, vel, received)
    np.testing.assert_allclose(got.mean, want_mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.cov, want_cov, rtol=1e-9, atol=1e-9)
    assert (got.acceleration is None) == (model_name == "cv")


def test_batched_track_and_track_batch_equal_one_at_a_time():
    cfg = TrackerConfig()
    model = axis_models(cfg, 1.0, POS_SIGMA, VEL_SIGMA)
    data = [reports(s, 30, 3, 0.2) for s in range(6)]
    one = [track(cfg, model, *(jnp.asarray(a) for a in d)) for d in data]
    # time-major batch (T, 2, 3, ...)
    pos, vel, rec = (jnp.asarray(np.stack([d[i] for d in data], 1)).reshape((30, 2, 3) + data[0][i].shape[1:])
                     for i in range(3))
    want_mean = np.stack([o.mean for o in one], 1).reshape(30, 2, 3, 3, 2)
    want_cov = np.stack([o.cov for o in one], 1).reshape(30, 2, 3, 3, 2, 2)
    for got in (track(cfg, model, pos, vel, rec), track_batch(cfg, model, pos, vel, rec)):
        np.testing.assert_allclose(got.mean, want_mean, atol=1e-9)
        np.testing.assert_allclose(got.cov, want_cov, atol=1e-9)
    no_cov = track_batch(cfg, model, pos, vel, rec, keep_cov=False)
    assert no_cov.cov is None
    np.testing.assert_allclose(no_cov.mean, want_mean, atol=1e-9)


def test_a_track_without_reports_stays_at_its_prior():
    cfg = TrackerConfig()
    model = axis_models(cfg, 1.0, POS_SIGMA, VEL_SIGMA)
    pos, vel, _ = reports(0, 10, 3, 0.0)
    got = track(cfg, model, jnp.asarray(pos), jnp.asarray(vel), jnp.zeros(10, bool))
    np.testing.assert_array_equal(got.mean, 0.0)
    assert np.all(np.diff(got.cov[:, 0, 0, 0]) > 0)  # uncertainty only grows


def test_prediction_and_lookahead_equal_the_transition_powers():
    cfg = TrackerConfig(model="ca")
    model = axis_models(cfg, 0.5, POS_SIGMA, VEL_SIGMA)
    rng = np.random.default_rng(3)
    mean = rng.normal(size=(3, 3))
    a = rng.normal(size=(3, 3, 3))
    cov = a @ np.swapaxes(a, -1, -2) + np.eye(3)
    means, covs = predict(model, jnp.asarray(mean), jnp.asarray(cov), 5)
    F = model.F
    for n in range(6):
        Fn = np.linalg.matrix_power(F, n)
        want_cov = Fn @ cov @ Fn.T + sum(
            np.linalg.matrix_power(F, j) @ np.asarray(model.Q) @ np.linalg.matrix_power(F, j).T for j in range(n)
        )
        np.testing.assert_allclose(means[n], mean @ Fn.T, atol=1e-12)
        np.testing.assert_allclose(covs[n], want_cov, rtol=1e-10, atol=1e-10)
    pos, vel, rec = reports(1, 12, 3, 0.0)
    tr = track(cfg, model, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(rec))
    ahead = lookahead_position(model, tr, 4)
    np.testing.assert_allclose(ahead, (np.asarray(tr.mean) @ np.linalg.matrix_power(F, 4).T)[..., 0], atol=1e-9)


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    model_name=st.sampled_from(["cv", "ca"]),
    use_velocity=st.booleans(),
    psd=st.floats(1e-3, 1e2),
    nacp_sigma=st.floats(1.0, 3000.0),
    drop=st.floats(0.0, 0.9),
    prior=st.floats(10.0, 1e4),
)
def test_covariances_stay_symmetric_positive_definite(seed, model_name, use_velocity, psd, nacp_sigma, drop, prior):
    cfg = TrackerConfig(model=model_name, use_velocity=use_velocity, accel_psd_h=psd, accel_psd_v=psd / 10,
                        init_pos_sigma=prior)
    sigma = np.array([nacp_sigma, nacp_sigma, nacp_sigma / 2])
    pos, vel, received = reports(seed, 50, 3, drop)
    for dtype in (jnp.float64, jnp.float32):
        with jax.enable_x64(dtype == jnp.float64):
            model = axis_models(cfg, 1.0, sigma, sigma / 10)
            got = track(cfg, model, jnp.asarray(pos, dtype), jnp.asarray(vel, dtype), jnp.asarray(received))
            cov = np.asarray(got.cov, np.float64)
        np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
        assert np.all(np.linalg.eigvalsh(cov) > 0), "covariance lost positive definiteness"


def gated_reference(cfg, model, pos, vel, received, threshold):
    """filterpy with the innovation gate written out: a report whose positions' normalised
    innovation squared y' S⁻¹ y exceeds `threshold` is skipped, and after `gate_reset`
    skipped in a row a further one restarts the filter at it (prior covariance, zero
    velocity)."""
    T, dim = pos.shape
    kf = full_state_filter(cfg, model, dim)
    P0 = kf.P.copy()
    x = np.zeros(dim * cfg.order)
    x[0 :: cfg.order] = pos[np.argmax(received)]
    kf.x = x
    means, rejected, misses = [], [], 0
    for t in range(T):
        kf.predict()
        bad = False
        if received[t]:
            z = np.stack([pos[t], vel[t]], -1).ravel() if cfg.use_velocity else pos[t]
            at = np.arange(dim) * (2 if cfg.use_velocity else 1)  # the positions' innovations only
            y = (z - kf.H @ kf.x)[at]
            bad = y @ np.linalg.solve((kf.H @ kf.P @ kf.H.T + kf.R)[np.ix_(at, at)], y) > threshold
            if bad and misses >= cfg.gate_reset:  # restart here
                kf.x = np.zeros(dim * cfg.order)
                kf.x[0 :: cfg.order] = pos[t]
                kf.P = P0.copy()
                bad, misses = False, 0
            if not bad:
                kf.update(z)
            misses = misses + 1 if bad else 0
        means.append(kf.x.reshape(dim, cfg.order).copy())
        rejected.append(bad)
    return np.array(means), np.array(rejected)


def test_gate_threshold_is_the_chi2_quantile():
    from scipy.stats import chi2

    for p in (0.9, 0.99, 0.9999):
        for dof in (1, 2, 3, 4, 6):
            assert chi2_quantile(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-8)
    assert TrackerConfig(gate=0.99).gate_threshold(3) == pytest.approx(chi2.ppf(0.99, 3))
    assert TrackerConfig(gate=0.0).gate_threshold(3) == np.inf
    with pytest.raises(ValueError, match="tracking.gate"):
        TrackerConfig(gate=1.0)


@pytest.mark.parametrize("model_name, use_velocity", [("cv", True), ("ca", False)])
def test_gate_rejects_outliers_and_restarts_after_a_jump_like_filterpy(model_name, use_velocity):
    cfg = TrackerConfig(model=model_name, use_velocity=use_velocity, gate=0.9999, gate_reset=4)
    model = axis_models(cfg, 1.0, POS_SIGMA, VEL_SIGMA)
    pos, vel, received = reports(7, 120, 3, 0.1)
    outliers = np.array([15, 40, 41, 70])
    pos[outliers] += 60 * POS_SIGMA  # gross position errors
    pos[95:] += [4000.0, -3000.0, 0.0]  # the track jumps for good: restarted after gate_reset reports
    got = track(cfg, model, jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(received))
    want_mean, want_rejected = gated_reference(cfg, model, pos, vel, received, cfg.gate_threshold(3))
    np.testing.assert_array_equal(got.rejected, want_rejected)
    np.testing.assert_allclose(got.mean, want_mean, rtol=0, atol=1e-6)
    rejected = np.flatnonzero(got.rejected)
    assert set(outliers[received[outliers]]) <= set(rejected)
    after_jump = rejected[rejected >= 95]
    assert len(after_jump) == cfg.gate_reset  # then the track restarts at the new position
    assert np.abs(np.asarray(got.position[-1]) - pos[-1]).max() < 5 * POS_SIGMA.max()
    ungated = track(TrackerConfig(model=model_name, use_velocity=use_velocity, gate=0.0), model,
                    jnp.asarray(pos), jnp.asarray(vel), jnp.asarray(received))
    assert not np.any(ungated.rejected)


# ---------------------------------------------------------------- turn-aware prediction


def _turning_intruder(turn_deg=3.0, horizon=120, dim=3):
    """A scenario family and one TRUE intruder turning at `turn_deg` °/s (clockwise, as the
    family draws it), climbing 2 m/s, 60 m/s."""
    from uavjax.sim.scenario import ScenarioConfig, intruder_track

    cfg = ScenarioConfig(horizon=horizon, dim=dim)
    state = jnp.asarray([100.0, -200.0, 80.0][:dim])
    truth = intruder_track(cfg, 0, state, 60.0, 0.7, np.radians(turn_deg), 0.0, 2.0)
    return cfg, truth


@pytest.mark.parametrize("turn_deg", [0.0, 3.0, -6.0])
def test_turn_path_from_the_true_state_is_the_familys_own_path(turn_deg):
    cfg, truth = _turning_intruder(turn_deg)
    d = cfg.dim
    # the family's heading runs clockwise from north; turn rates here are counter-clockwise
    path = turn_path(truth[0, :d], truth[0, d:], -np.radians(turn_deg), cfg.horizon, cfg.dt)
    np.testing.assert_allclose(path, truth[:, :d], atol=1e-8)
    batched = turn_path(jnp.stack([truth[0, :d]] * 2), jnp.stack([truth[0, d:]] * 2),
                        jnp.full(2, -np.radians(turn_deg)), 30, cfg.dt)  # (31, 2, d)
    np.testing.assert_allclose(batched[:, 1], truth[:31, :d], atol=1e-8)
    for n in (0, 1, 7, 30, 120):  # the closed form of one look-ahead
        np.testing.assert_allclose(turn_ahead(truth[0, :d], truth[0, d:], -np.radians(turn_deg), n, cfg.dt),
                                   truth[n, :d], atol=1e-8)


def test_turn_rates_of_a_noiseless_track_are_the_true_rate_once_the_heading_was_known():
    cfg, truth = _turning_intruder(3.0, horizon=60)
    d, window, T = cfg.dim, 10, 61
    known_from = 5  # before step 5 the velocity σ is the prior's: the track had not started
    sigma_v = jnp.where(jnp.arange(T) < known_from, 150.0, 0.5)
    cov = jnp.zeros((T, d, 2, 2)).at[:, :, 1, 1].set(sigma_v[:, None] ** 2)
    track_ = Track(truth[:, :d], truth[:, d:], cov=cov)
    rates = np.asarray(turn_rates(track_, window, cfg.dt))
    np.testing.assert_allclose(rates[known_from + window:], -np.radians(3.0), rtol=1e-9)
    np.testing.assert_array_equal(rates[: known_from + window], 0.0)
    with pytest.raises(ValueError, match="covariance"):
        turn_rates(Track(truth[:, :d], truth[:, d:]), window, cfg.dt)


def test_turn_window_halves_the_30s_prediction_error_of_a_turning_intruder():
    """The Kalman track of noisy ADS-B reports of a 3 °/s turn, 30 s ahead: along the turn
    the filter's heading shows, against the constant-velocity prediction."""
    from uavjax.sim.adsb import AdsbConfig, sample_reports

    cfg, truth = _turning_intruder(3.0)
    adsb = AdsbConfig()
    errors = {0: [], 10: []}
    for seed in range(4):
        rep = sample_reports(jax.random.key(seed), adsb, cfg.dt, truth)
        model = axis_models(TrackerConfig(), cfg.dt, adsb.pos_sigma(3), adsb.vel_sigma(3))
        est = track(TrackerConfig(), model, rep.pos[:, None], rep.vel[:, None], rep.received[:, None])
        for window in errors:
            ahead = lookahead_position(model, est, 30, window)[30:-30, 0]
            errors[window].append(np.sqrt(np.mean(np.sum((ahead - truth[60:, :3]) ** 2, -1))))
    # the constant-velocity prediction misses a quarter turn at 30 s by hundreds of metres
    assert np.mean(errors[0]) > 400.0
    assert np.mean(errors[10]) < 0.5 * np.mean(errors[0])


def test_intruder_boxes_follow_the_turn_and_hold_the_turning_intruder():
    from uavjax.plan.convert import intruder_boxes
    from uavjax.sim.adsb import AdsbConfig, sample_reports

    cfg, truth = _turning_intruder(3.0)
    adsb = AdsbConfig()
    rep = sample_reports(jax.random.key(0), adsb, cfg.dt, truth)
    model = axis_models(TrackerConfig(), cfg.dt, adsb.pos_sigma(3), adsb.vel_sigma(3))
    est = track(TrackerConfig(), model, rep.pos[:, None], rep.vel[:, None], rep.received[:, None])
    now, ahead, half = 40, 30, 76.2
    inside = {}
    for window in (0, 10):
        centre, size = intruder_boxes(model, est, now, ahead, half, turn_steps=window)
        if window:
            omega = turn_rates(est, window, cfg.dt)[now]
            np.testing.assert_allclose(centre[0], turn_path(est.position[now], est.velocity[now], omega, ahead,
                                                            cfg.dt)[:, 0], rtol=1e-12)
        inside[window] = bool(np.all(np.abs(truth[now + ahead, :3] - centre[0, -1]) <= size[0, -1]))
    assert inside == {0: False, 10: True}


def test_predicted_boxes_hold_their_size_beyond_the_growth_steps():
    """`planner.prediction_growth`: the same centres, the same sizes up to the growth step,
    and that step's size from there on, where the σ alone keeps growing."""
    from uavjax.plan.convert import intruder_boxes
    from uavjax.sim.adsb import AdsbConfig, sample_reports

    cfg, truth = _turning_intruder(0.0)
    adsb = AdsbConfig()
    rep = sample_reports(jax.random.key(1), adsb, cfg.dt, truth)
    model = axis_models(TrackerConfig(), cfg.dt, adsb.pos_sigma(3), adsb.vel_sigma(3))
    est = track(TrackerConfig(), model, rep.pos[:, None], rep.vel[:, None], rep.received[:, None])
    centre, size = intruder_boxes(model, est, 40, 60, 76.2)
    held_centre, held_size = intruder_boxes(model, est, 40, 60, 76.2, growth_steps=20)
    np.testing.assert_allclose(held_centre, centre, rtol=1e-12)  # (lo + hi) / 2 of the sweep: to rounding
    np.testing.assert_allclose(held_size[:, :21], size[:, :21], rtol=1e-12)
    np.testing.assert_allclose(held_size[:, 21:], np.broadcast_to(size[:, 20:21], held_size[:, 21:].shape), rtol=1e-12)
    assert np.all(size[:, -1] > size[:, 20] + 10.0)


def test_a_negative_turn_window_is_one_clear_error():
    with pytest.raises(ValueError, match="tracking.turn_window"):
        TrackerConfig(turn_window=-1.0)


def test_a_track_shorter_than_the_turn_window_predicts_straight():
    cfg, truth = _turning_intruder(3.0, horizon=6)
    d = cfg.dim
    track_ = Track(truth[:, :d], truth[:, d:], cov=jnp.full((7, d, 2, 2), 0.01))
    np.testing.assert_array_equal(turn_rates(track_, 10, cfg.dt), 0.0)

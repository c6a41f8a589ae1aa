"""Safety metrics on hand-built encounters with known answers, and against brute force."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.sim.adsb import Reports
from uavjax.sim.dynamics import Trajectory
from uavjax.sim.safety import FT, SafetyConfig, evaluate, well_clear_violation
from uavjax.sim.scenario import Scenario, ScenarioConfig
from uavjax.sim.tracking import TrackerConfig, axis_models, track

T = 120
CFG = ScenarioConfig(horizon=T, n_uavs=(1, 2), n_intruders=(0, 2), n_boxes=(0, 1), n_popups=(0, 1))
SAFETY = SafetyConfig()
TRACKER = TrackerConfig()
MODEL = axis_models(TRACKER, 1.0, np.array([10.0, 10, 20]), np.array([1.0, 1, 2]))


def line(start, vel, n=T + 1):
    t = np.arange(n)[:, None]
    return np.concatenate([np.asarray(start) + t * np.asarray(vel), np.broadcast_to(vel, (n, 3))], -1)


def encounter(uavs, intruders, box=None, popup=None, popup_reveal=0):
    """A Scenario with the given UAV state paths (C, T+1, 6) and intruder paths (I, T+1, 6)."""
    uavs, intruders = np.asarray(uavs, float), np.asarray(intruders, float)
    C, I = len(uavs), len(intruders)
    pad = lambda a, n, shape: np.concatenate([a, np.zeros((n - len(a),) + shape)]) if len(a) < n else a
    box_lo, box_hi = (np.array([box[0]]), np.array([box[1]])) if box else (np.zeros((1, 3)), np.ones((1, 3)))
    pop_lo, pop_hi = (np.array([popup[0]]), np.array([popup[1]])) if popup else (np.zeros((1, 3)), np.ones((1, 3)))
    scenario = Scenario(
        uav_start=jnp.asarray(pad(uavs[:, 0], 2, (6,))),
        uav_goal=jnp.asarray(pad(uavs[:, -1, :3], 2, (3,))),
        uav_cruise=jnp.full(2, 20.0),
        uav_active=jnp.arange(2) < C,
        intruder=jnp.asarray(np.swapaxes(pad(intruders, 2, (T + 1, 6)), 0, 1)),
        intruder_active=jnp.arange(2) < I,
        box_lo=jnp.asarray(box_lo), box_hi=jnp.asarray(box_hi), box_active=jnp.array([box is not None]),
        popup_lo=jnp.asarray(pop_lo), popup_hi=jnp.asarray(pop_hi), popup_active=jnp.array([popup is not None]),
        popup_reveal=jnp.array([popup_reveal]), index=jnp.array(0),
    )
    states = pad(uavs, 2, (T + 1, 6))
    flight = Trajectory(states=jnp.asarray(states), controls=jnp.zeros((2, T, 3)))
    return scenario, flight


def metrics(scenario, flight, received=None, truth_at=None):
    truth = np.asarray(scenario.intruder)  # (T+1, I, 6)
    rec = jnp.asarray(np.ones(truth.shape[:2], bool) if received is None else received)
    reports = Reports(pos=jnp.asarray(truth[..., :3]), vel=jnp.asarray(truth[..., 3:]), received=rec)
    tracks = track(TRACKER, MODEL, reports.pos, reports.vel, rec)
    at = None if truth_at is None else jnp.asarray(truth_at)
    return evaluate(CFG, SAFETY, scenario, flight, tracks, MODEL, reports, TRACKER.established_after, at), tracks


def test_head_on_at_the_same_altitude_is_one_nmac_and_one_loss_of_well_clear():
    uav = line([-1000, 0, 100], [20, 0, 0])
    intruder = line([5000, 0, 100], [-80, 0, 0])  # they meet at t = 60 s, closing at 100 m/s
    m, _ = metrics(*encounter([uav], [intruder]))
    assert int(m.nmac) == 1 and int(m.well_clear_loss) == 1
    assert float(m.min_horizontal[0, 0]) == pytest.approx(0.0, abs=1e-9)
    assert float(m.min_vertical[0, 0]) == pytest.approx(0.0, abs=1e-9)
    assert np.isinf(m.min_horizontal[0, 1]) and np.isinf(m.min_horizontal[1, 0])  # pairs that do not exist


def test_vertical_separation_decides_nmac_but_not_well_clear():
    uav = line([-1000, 0, 100], [20, 0, 0])
    above = line([5000, 0, 100 + 200 * FT], [-80, 0, 0])  # 200 ft above: no NMAC, but within 450 ft
    high = line([5000, 0, 100 + 500 * FT], [-80, 0, 0])  # 500 ft above: clear of both
    m, _ = metrics(*encounter([uav], [above, high]))
    assert int(m.nmac) == 0 and int(m.well_clear_loss) == 1
    np.testing.assert_allclose(m.min_vertical[0], [200 * FT, 500 * FT], rtol=1e-9)
    assert m.well_clear_lost[0, :2].tolist() == [True, False] and not m.well_clear_lost[1:].any()


def test_well_clear_onset_follows_modified_tau():
    # closing head-on at 100 m/s: tau_mod = (r² - DMOD²) / (100 r) <= 35 s from
    # r <= (3500 + sqrt(3500² + 4 DMOD²)) / 2 = 3882.8 m on, i.e. from t = 61.17 s
    d = 4000 * FT
    r = 10000.0 - 100.0 * np.arange(120)
    rel = np.stack([r, np.zeros_like(r)], -1)
    vel = np.broadcast_to([-100.0, 0.0], rel.shape)
    wcv = np.asarray(well_clear_violation(jnp.asarray(rel), jnp.asarray(vel), jnp.zeros(120), SAFETY))
    onset = (3500 + np.sqrt(3500**2 + 4 * d**2)) / 2
    assert np.flatnonzero(wcv)[0] == np.ceil((10000 - onset) / 100) == 62
    # diverging, or passing wide (HMD > 4,000 ft), is never a loss of well clear beyond DMOD
    assert not np.any(well_clear_violation(jnp.asarray(rel), -jnp.asarray(vel), jnp.zeros(120), SAFETY)[:80])
    wide = rel + np.array([0.0, 1.1 * d])
    assert not np.any(well_clear_violation(jnp.asarray(wide), jnp.asarray(vel), jnp.zeros(120), SAFETY))


def test_small_uas_well_clear_is_the_cylinder():
    small = SafetyConfig(well_clear_horizontal=2000 * FT, well_clear_vertical=250 * FT, well_clear_tau=0.0)
    rng = np.random.default_rng(0)
    rel, vel = rng.uniform(-1500, 1500, (500, 2)), rng.uniform(-80, 80, (500, 2))
    dz = rng.uniform(0, 150, 500)
    got = np.asarray(well_clear_violation(jnp.asarray(rel), jnp.asarray(vel), jnp.asarray(dz), small))
    np.testing.assert_array_equal(got, (np.hypot(*rel.T) <= 2000 * FT) & (dz <= 250 * FT))
    with pytest.raises(ValueError, match="safety.well_clear_tau: must be >= 0 s"):
        SafetyConfig(well_clear_tau=-1.0)


def test_the_planner_protects_the_volume_it_is_asked_to():
    from uavjax.sim.setup import PlannerConfig, Setup

    small = SafetyConfig(well_clear_horizontal=2000 * FT, well_clear_vertical=250 * FT, well_clear_tau=0.0)
    assert Setup(safety=small).intruder_half() == (500 * FT, 500 * FT, 100 * FT)
    protect = Setup(safety=small, planner=PlannerConfig(name="relax", protect="well-clear"))
    assert protect.intruder_half() == (2000 * FT, 2000 * FT, 250 * FT)
    with pytest.raises(ValueError, match="planner.protect: must be one of"):
        PlannerConfig(protect="everything")


def test_parallel_flight_outside_dmod_stays_well_clear_and_events_count_entries():
    uav = line([0, 0, 100], [20, 0, 0])
    parallel = line([0, 1300, 100], [20, 0, 0])  # 1,300 m abeam, same velocity
    # an intruder that crosses the UAV's position twice: in NMAC, out, in again
    t = np.arange(T + 1)
    weave = np.stack([20.0 * t, 400 * np.cos(2 * np.pi * t / 60), np.full(T + 1, 100.0)], -1)
    weave = np.concatenate([weave, np.gradient(weave, axis=0)], -1)
    m, _ = metrics(*encounter([uav], [parallel, weave]))
    entries = np.abs(400 * np.cos(2 * np.pi * t / 60)) < 500 * FT
    expected = np.sum(entries & ~np.concatenate([[False], entries[:-1]]))
    assert expected >= 4 and int(m.nmac) == expected
    assert float(m.min_horizontal[0, 0]) == pytest.approx(1300.0)


def test_separations_boxes_arrival_path_and_fuel_against_numpy():
    rng = np.random.default_rng(0)
    uavs = np.cumsum(rng.normal(size=(2, T + 1, 6)) * [30, 30, 3, 1, 1, 1], axis=1)
    uavs[1, -5:, :3] = uavs[1, -1, :3]  # the second UAV ends resting at its goal: arrival at T-4
    intruders = np.cumsum(rng.normal(size=(2, T + 1, 6)) * [50, 50, 5, 1, 1, 1], axis=1)
    box = (np.array([-100.0, -100.0, 0.0]), np.array([100.0, 100.0, 300.0]))
    popup = (np.array([0.0, 0.0, 0.0]), np.array([300.0, 300.0, 300.0]))
    scenario, flight = encounter(uavs, intruders, box, popup, popup_reveal=50)
    controls = rng.normal(size=(2, T, 3))
    flight = dataclasses.replace(flight, controls=jnp.asarray(controls))
    m, _ = metrics(scenario, flight)
    rel = uavs[:, None, :, :3] - intruders[None, :, :, :3]
    np.testing.assert_allclose(m.min_horizontal, np.linalg.norm(rel[..., :2], axis=-1).min(-1), rtol=1e-9)
    np.testing.assert_allclose(m.min_vertical, np.abs(rel[..., 2]).min(-1), rtol=1e-9)
    h, v = np.linalg.norm(rel[..., :2], axis=-1), np.abs(rel[..., 2])  # (C, I, T+1)
    at = np.argmin(np.maximum(h / (500 * FT), v / (100 * FT)), -1)[..., None]  # nearest the NMAC cylinder
    np.testing.assert_allclose(m.closest_horizontal, np.take_along_axis(h, at, -1)[..., 0], rtol=1e-9)
    np.testing.assert_allclose(m.closest_vertical, np.take_along_axis(v, at, -1)[..., 0], rtol=1e-9)
    uu = np.linalg.norm(uavs[0, :, :2] - uavs[1, :, :2], axis=-1).min()
    np.testing.assert_allclose(m.min_horizontal_uav, [[np.inf, uu], [uu, np.inf]], rtol=1e-9)

    def signed(p, lo, hi):
        inside = np.all((p > lo) & (p < hi), -1)
        outside = np.linalg.norm(p - np.clip(p, lo, hi), axis=-1)
        return np.where(inside, -np.min(np.minimum(p - lo, hi - p), -1), outside)

    np.testing.assert_allclose(m.box_distance[:, 0], [signed(u[:, :3], *box).min() for u in uavs], rtol=1e-9)
    np.testing.assert_allclose(m.popup_distance[:, 0], [signed(u[50:, :3], *popup).min() for u in uavs],
                               rtol=1e-9)
    near = np.linalg.norm(uavs[..., :3] - uavs[:, -1:, :3], axis=-1) <= CFG.vehicle.goal_tolerance
    np.testing.assert_array_equal(m.reached_goal_step, np.argmax(near, axis=1))
    assert int(m.reached_goal_step[1]) <= T - 4
    np.testing.assert_allclose(m.path_length, np.linalg.norm(np.diff(uavs[..., :3], axis=1), axis=-1).sum(-1))
    np.testing.assert_allclose(m.fuel, np.abs(controls).sum((1, 2)) * CFG.dt)


def test_popup_warning_is_the_distance_at_reveal_less_the_braking_distance():
    """Two UAVs at 30 m/s head for a pop-up revealed at step 40, one 30 m short of it
    then (braking from 30 to v_min at f_max/m takes (30² − v_min²) / 2a m: too late), one
    200 m short of it; a second scenario never reveals it."""
    lim = CFG.vehicle
    braking = (30.0**2 - lim.v_min**2) / (2 * lim.f_max / lim.mass)
    popup = (np.array([1230.0, -50.0, 0.0]), np.array([1400.0, 50.0, 300.0]))
    late, early = line([0, 0, 100], [30, 0, 0]), line([-170, 0, 100], [30, 0, 0])
    far = [line([0, 5000, 100], [0, 0, 0])]
    m, _ = metrics(*encounter([late, early], far, popup=popup, popup_reveal=40))
    np.testing.assert_allclose(m.popup_warning[:, 0], [30.0 - braking, 200.0 - braking], rtol=1e-9)
    assert m.popup_warning[0, 0] < 0 < m.popup_warning[1, 0] and m.popup_distance[0, 0] < 0
    never, _ = metrics(*encounter([late, early], far, popup=popup, popup_reveal=T + 1))
    assert np.all(np.isinf(never.popup_warning)) and np.all(np.isinf(never.popup_distance))
    # the eval's summary and rows count the late one apart (both UAVs fly through it)
    from uavjax.app.eval_job import scenario_rows, summarise
    from uavjax.plan.pipeline import sizes
    from uavjax.sim.setup import Setup

    scenario, _ = encounter([late, early], far, popup=popup, popup_reveal=40)
    r = {**{f"m_{k}": np.asarray(v)[None] for k, v in vars(m).items()},
         **{f"n_{k}": np.asarray(v)[None] for k, v in sizes(scenario).items()}}
    s = summarise(r, Setup(), 1, 0)
    assert (s["popup_incursions"], s["late_popup_incursions"]) == (2, 1)
    assert scenario_rows(r)[0]["late_popup_incursions"] == 1


def test_tracking_rmse_is_the_lookahead_error_of_established_tracks():
    uav = line([-1000, 0, 100], [20, 0, 0])
    t = np.arange(T + 1)
    turning = np.stack([3000 * np.sin(t / 60), 3000 * np.cos(t / 60), np.full(T + 1, 500.0)], -1)
    turning = np.concatenate([turning, np.gradient(turning, axis=0)], -1)
    received = np.ones((T + 1, 2), bool)
    received[:20, 0] = False
    scenario, flight = encounter([uav], [turning])
    m, tracks = metrics(scenario, flight, received)
    F = MODEL.F
    for i, look in enumerate(SAFETY.lookahead):
        n = int(look)
        pred = (np.asarray(tracks.mean[:, 0]) @ np.linalg.matrix_power(F, n).T)[:-n, :, 0]
        ok = np.cumsum(received[:, 0])[:-n] >= TRACKER.established_after
        err = np.linalg.norm(pred - turning[n:, :3], axis=-1)[ok]
        assert float(m.track_rmse[i]) == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-9)
    assert float(m.track_rmse[1]) > float(m.track_rmse[0]) > 1.0  # a CV model lags a turn



def test_tracking_rmse_along_the_turn_is_the_turning_prediction_by_a_plain_loop():
    """With a turn window the metric predicts along the arc the filtered heading shows over
    the window (rotate the velocity step by step, trapezoid positions, linear vertical)."""
    uav = line([-1000, 0, 100], [20, 0, 0])
    t = np.arange(T + 1)
    turning = np.stack([3000 * np.sin(t / 60), 3000 * np.cos(t / 60), 500.0 + 2.0 * t], -1)
    turning = np.concatenate([turning, np.gradient(turning, axis=0)], -1)
    received = np.ones((T + 1, 2), bool)
    received[:20, 0] = False
    scenario, flight = encounter([uav], [turning])
    plain, tracks = metrics(scenario, flight, received)
    reports = Reports(pos=scenario.intruder[..., :3], vel=scenario.intruder[..., 3:], received=jnp.asarray(received))
    window = 10
    m = evaluate(CFG, SAFETY, scenario, flight, tracks, MODEL, reports, TRACKER.established_after, None, window)
    pos, vel = np.asarray(tracks.position[:, 0]), np.asarray(tracks.velocity[:, 0])
    sigma_v = np.sqrt(np.asarray(tracks.cov[:, 0, 0, 1, 1]))
    for i, look in enumerate(SAFETY.lookahead):
        n = int(look)
        errors = []
        for s in range(T + 1 - n):
            if np.sum(received[: s + 1, 0]) < TRACKER.established_after:
                continue
            rate = 0.0
            if s >= window and sigma_v[s - window] < 0.1 * np.linalg.norm(vel[s - window, :2]):
                a, b = vel[s - window, :2], vel[s, :2]
                rate = np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b) / window
            p, v = pos[s].copy(), vel[s, :2].copy()
            for k in range(1, n + 1):
                c, sn = np.cos(rate * k), np.sin(rate * k)
                turned = np.array([c * vel[s, 0] - sn * vel[s, 1], sn * vel[s, 0] + c * vel[s, 1]])
                p[:2] += 0.5 * (v + turned)
                v = turned
            p[2] = pos[s, 2] + n * vel[s, 2]
            errors.append(np.linalg.norm(p - turning[s + n, :3]))
        assert float(m.track_rmse[i]) == pytest.approx(np.sqrt(np.mean(np.square(errors))), rel=1e-9)
        assert float(m.track_rmse[i]) < float(plain.track_rmse[i])  # the arc beats the straight line


def test_extrapolation_baseline_and_scoring_only_where_reports_came():
    """The last report extrapolated with its own velocity, by a plain loop; with truth_at
    only the instants that had a report are scored (as for the recording's own reports)."""
    uav = line([-1000, 0, 100], [20, 0, 0])
    t = np.arange(T + 1)
    turning = np.stack([3000 * np.sin(t / 60), 3000 * np.cos(t / 60), np.full(T + 1, 500.0)], -1)
    turning = np.concatenate([turning, np.gradient(turning, axis=0)], -1)
    received = np.random.default_rng(3).random((T + 1, 2)) < 0.6
    scenario, flight = encounter([uav], [turning])
    for truth_at in (None, received):
        m, _ = metrics(scenario, flight, received, truth_at)
        scored = np.ones_like(received) if truth_at is None else truth_at
        for i, look in enumerate(SAFETY.lookahead):
            n, errs = int(look), []
            for k in range(T + 1 - n):
                seen = np.flatnonzero(received[: k + 1, 0])
                if len(seen) < TRACKER.established_after or not scored[k + n, 0]:
                    continue
                j = seen[-1]
                guess = turning[j, :3] + (k + n - j) * CFG.dt * turning[j, 3:]
                errs.append(np.linalg.norm(guess - turning[k + n, :3]))
            assert float(m.extrapolation_rmse[i]) == pytest.approx(np.sqrt(np.mean(np.square(errs))), rel=1e-9)

"""The randomised scenario sampler and the straight baseline planner."""

import dataclasses

import jax
import numpy as np
import pytest

from uavjax.plan.baseline import straight
from uavjax.sim.dynamics import discretize, rollout
from uavjax.sim.scenario import ScenarioConfig, formation_offsets, sample

CFG = ScenarioConfig(horizon=60)


@pytest.fixture(scope="module")
def batch():
    # `start` passed, not defaulted: jit compiles a call that passes it apart from one that does not
    return jax.device_get(sample(jax.random.key(7), CFG, 64, 0))


def test_shapes_and_counts(batch):
    T, C, I = CFG.horizon, CFG.max_uavs, CFG.max_intruders
    assert batch.uav_start.shape == (64, C, 6) and batch.intruder.shape == (64, T + 1, I, 6)
    for mask, (lo, hi) in ((batch.uav_active, CFG.n_uavs), (batch.intruder_active, CFG.n_intruders)):
        n = mask.sum(-1)
        assert n.min() >= lo and n.max() <= hi and len(np.unique(n)) > 2
    assert np.all(batch.uav_active[:, 0])  # active entries come first
    np.testing.assert_array_equal(batch.index, np.arange(64))


def test_each_scenario_is_reproducible_from_seed_and_index(batch):
    # the same compiled batch size (a new one would recompile), started 30 scenarios later
    again = jax.device_get(sample(jax.random.key(7), CFG, 64, 30))
    for a, b in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(batch)):
        np.testing.assert_allclose(a[:34], b[30:], rtol=1e-9, atol=1e-6)
    other = jax.device_get(sample(jax.random.key(8), CFG, 64, 30))
    assert not np.allclose(other.uav_start[:1], batch.uav_start[30:31])


def test_no_active_box_covers_an_active_start_or_goal(batch):
    m = CFG.box_clearance
    for lo_all, hi_all, on_all in ((batch.box_lo, batch.box_hi, batch.box_active),
                                  (batch.popup_lo, batch.popup_hi, batch.popup_active)):
        for s in range(64):
            pts = np.concatenate([batch.uav_start[s, :, :2], batch.uav_goal[s, :, :2]])[
                np.concatenate([batch.uav_active[s]] * 2)]
            for lo, hi in zip(lo_all[s][on_all[s]], hi_all[s][on_all[s]]):
                assert not np.any(np.all((pts > lo[:2] - m) & (pts < hi[:2] + m), -1))
    assert batch.box_active.sum() > 10  # and the test saw boxes at all


def test_intruder_tracks_are_consistent_and_within_limits(batch):
    x = batch.intruder[batch.intruder_active.any(-1)]
    pos, vel = x[..., :3], x[..., 3:]
    trapezoid = np.diff(pos, axis=1) - 0.5 * CFG.dt * (vel[:, 1:] + vel[:, :-1])
    np.testing.assert_allclose(trapezoid, 0.0, atol=1e-6)
    speed = np.linalg.norm(vel[..., :2], axis=-1)
    assert speed.min() >= CFG.intruder_speed[0] - 1e-6 and speed.max() <= CFG.intruder_speed[1] + 1e-6
    assert np.abs(vel[..., 2]).max() <= CFG.intruder_vertical_speed + 1e-9
    heading_rate = np.diff(np.unwrap(np.arctan2(vel[..., 0], vel[..., 1]), axis=1), axis=1)
    assert np.abs(heading_rate).max() <= np.radians(CFG.intruder_turn_rate_deg) + 1e-9
    assert np.sum(np.abs(heading_rate).max(1) > 1e-3) > 5  # some really turn


def test_formation_flies_the_offsets():
    cfg = ScenarioConfig(horizon=20, n_uavs=(3, 3), formation="linear", formation_spacing=40.0)
    s = jax.device_get(sample(jax.random.key(0), cfg, 4))
    d = s.uav_start[:, :, :2] - s.uav_start[:, :1, :2]
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), [[0, 40, 80]] * 4, atol=1e-6)
    np.testing.assert_allclose(s.uav_goal[:, :, :2] - s.uav_goal[:, :1, :2], d, atol=1e-6)
    np.testing.assert_array_equal(formation_offsets("triangle", 3, 1.0), [[0, 0], [-1, 1], [-1, -1]])


@pytest.mark.parametrize(
    "change, message",
    [
        ({"dim": 4}, "scenario.dim: must be 2 or 3"),
        ({"n_uavs": (0, 2)}, "scenario.n_uavs"),
        ({"uav_cruise": (20.0, 50.0)}, "scenario.uav_cruise: must lie within"),
        ({"airspace": (100.0, 100.0)}, "scenario.airspace"),
        ({"family": "replay"}, "scenario.recording"),
        ({"formation": "diamond"}, "scenario.formation"),
    ],
)
def test_bad_configuration_names_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(CFG, **change)


def test_straight_plan_flies_the_line_within_limits_and_arrives():
    cfg = dataclasses.replace(CFG, airspace=(800.0, 800.0, 300.0))  # short enough to arrive in 60 s
    one = jax.tree_util.tree_map(lambda a: a[0], sample(jax.random.key(3), cfg, 1))
    flight = jax.device_get(straight(cfg, one))
    lim = cfg.vehicle
    ad, bd = discretize(3, cfg.dt, lim.mass, lim.damping)
    for c in range(cfg.max_uavs):
        np.testing.assert_allclose(rollout(ad, bd, one.uav_start[c], flight.controls[c]), flight.states[c],
                                   atol=1e-8)
        p = flight.states[c, :, :3]
        start, goal = np.asarray(one.uav_start[c, :3]), np.asarray(one.uav_goal[c])
        u = (goal - start) / np.linalg.norm(goal - start)
        off_line = (p - start) - ((p - start) @ u)[:, None] * u
        assert np.abs(off_line).max() < 1e-6
        assert np.linalg.norm(p[-1] - goal) < lim.goal_tolerance
    assert np.linalg.norm(flight.controls[..., :2], axis=-1).max() <= lim.f_max + 1e-9
    assert np.abs(flight.controls[..., 2]).max() <= lim.fz_max + 1e-9
    speed = np.linalg.norm(flight.states[..., 3:5], axis=-1)
    assert speed.max() <= np.max(np.asarray(one.uav_cruise)) + 1e-6


def test_replay_family_takes_intruders_from_the_recording(tmp_path):
    header = "timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"
    rows = []
    for t in range(200):
        rows.append(f"{t},aaaaaa,{39.1 + t * 1e-4:.6f},-84.40,2000,100,0,0")
        if t % 2 == 0:  # a second aircraft reported every other second
            rows.append(f"{t},bbbbbb,39.10,{-84.40 + t * 1e-4:.6f},3000,100,90,0")
    path = tmp_path / "rec.csv"
    path.write_text(header + "\n".join(rows) + "\n")
    cfg = ScenarioConfig(family="replay", recording=str(path), reference=(39.1, -84.4, 0.0), horizon=50,
                         n_intruders=(0, 3), airspace=(6000.0, 6000.0, 1500.0))  # both pass through it
    s = jax.device_get(sample(jax.random.key(0), cfg, 6))
    np.testing.assert_array_equal(s.intruder_active.sum(-1), 2)  # two aircraft, the third slot unused
    north = s.intruder[:, :, :, 1]
    a = np.argmax(np.ptp(north, axis=1), axis=-1)  # the aircraft flying north
    for i in range(6):
        dn = np.diff(north[i, :, a[i]])
        np.testing.assert_allclose(dn, 1e-4 * 111_000, rtol=0.01)  # 1e-4 deg of latitude per second

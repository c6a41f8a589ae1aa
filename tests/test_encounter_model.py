"""The MIT LL uncorrelated encounter model: sampled frequencies against the file's counts,
the pairing's weights against closed forms, the weighted estimates against a hand sum."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, special, stats

from uavjax.app.risk import weighted_estimates
from uavjax.sim import uncor
from uavjax.sim.encounter_model import (FT, DYNAMIC, ModelFileError, read_model, resolve_model_file,
                                        sample_initial_bins, sample_tracks)
from uavjax.sim.scenario import ScenarioConfig, _context, _paired, aim_point

MODEL = read_model(resolve_model_file("uncor_1200only_fwse_v1p2.txt"))
# UAVs higher than the family's default, where more of this model's traffic flies: more
# attempts are accepted, the pairing is the same
CFG = ScenarioConfig(family="uncor", horizon=90, encounter_window=(0.5, 0.75), n_uavs=(1, 1), n_intruders=(1, 1),
                     n_boxes=(0, 0), n_popups=(0, 0), airspace=(2500.0, 2500.0, 600.0), uav_altitude=(200.0, 300.0))


def chi2_pvalue(configs, children, counts) -> float:
    """χ² of the children's bins per parents' configuration against the table rows
    (configurations drawn >= 50 times; the bins expected < 5 times pooled, and the pool
    with the smallest other bin while it is still expected < 5 times)."""
    stat, dof = 0.0, 0
    for j in np.unique(configs):
        seen = children[configs == j]
        row = counts[j]
        if len(seen) < 50 or row.sum() == 0:
            continue
        expected = len(seen) * row / row.sum()
        observed = np.bincount(seen, minlength=len(row)).astype(float)
        assert observed[expected == 0].sum() == 0, "a bin the table never saw was drawn"
        small = expected < 5
        e, o = list(expected[~small]), list(observed[~small])
        pool_e, pool_o = expected[small].sum(), observed[small].sum()
        while pool_e < 5 and e:
            k = int(np.argmin(e))
            pool_e, pool_o = pool_e + e.pop(k), pool_o + o.pop(k)
        e, o = np.r_[e, pool_e], np.r_[o, pool_o]
        stat += np.sum((o - e) ** 2 / e)
        dof += len(e) - 1
    assert dof > 0
    return float(stats.chi2.sf(stat, dof))


def configs_of(net, i, values):
    """The parents' configuration index of variable i per row of `values` (n, variables)."""
    return sum((values[:, p] * s for p, s in zip(net.parents[i], net.strides(i))), np.zeros(len(values), int))


def test_initial_variables_follow_the_files_counts():
    bins = np.asarray(jax.jit(jax.vmap(lambda k: sample_initial_bins(k, MODEL)))(
        jax.random.split(jax.random.key(0), 100_000)))
    net = MODEL.initial
    for i in net.order:
        p = chi2_pvalue(configs_of(net, i, bins), bins[:, i], net.counts[i])
        assert p > 1e-3, (net.labels[i], p)


@pytest.fixture(scope="module")
def tracks():
    return jax.device_get(jax.jit(lambda k: sample_tracks(k, MODEL, 60, 2000))(jax.random.key(1)))


def test_transitions_follow_the_transition_table(tracks):
    n, S = tracks.bins.shape[:2]
    now = np.repeat(np.asarray(tracks.initial_bins)[:, None, :], S - 1, 1).copy()  # (n, S-1, 7) bins at t
    dyn = [MODEL.index[d] for d in DYNAMIC]
    now[..., dyn] = tracks.bins[:, :-1]
    net = MODEL.transition
    full = np.concatenate([now, tracks.bins[:, 1:]], -1).reshape(-1, len(net.labels))
    for t, t1 in MODEL.temporal:
        p = chi2_pvalue(configs_of(net, t1, full), full[:, t1], net.counts[t1])
        assert p > 1e-3, (net.labels[t1], p)


def test_values_are_uniform_in_their_bins_and_resampled_at_the_files_rate(tracks):
    climb = tracks.vel[..., 2].ravel() / (FT / 60)  # ft/min
    b = tracks.bins[..., 1].ravel()
    edges = MODEL.boundaries[MODEL.index[r"\dot h"]]
    zero = (edges[b] < 0) & (edges[b + 1] > 0)
    assert np.all(climb[zero] == 0)
    where = (climb[~zero] - edges[b[~zero]]) / np.diff(edges)[b[~zero]]
    assert stats.kstest(where[::7], "uniform").pvalue > 1e-3  # every 7th: values held between seconds repeat
    held = (tracks.bins[:, 1:, 1] == tracks.bins[:, :-1, 1]) & ~zero.reshape(tracks.bins.shape[:2])[:, 1:]
    changed = tracks.vel[:, 1:, 2] != tracks.vel[:, :-1, 2]
    rate = MODEL.resample_rates[MODEL.index[r"\dot h"]]
    assert stats.binomtest(int(changed[held].sum()), int(held.sum()), rate).pvalue > 1e-3


def test_tracks_integrate_their_speed_heading_and_climb(tracks):
    # each second: airspeed and heading change linearly, the climb rate holds; the 10-Hz
    # midpoint sum against the integral by quadrature
    climb = tracks.vel[..., 2]
    airspeed = np.hypot(np.linalg.norm(tracks.vel[..., :2], axis=-1), climb)
    for n, t in [(0, 5), (1, 30), (7, 59), (11, 12), (20, 40)]:
        v, a = airspeed[n, t], airspeed[n, t + 1] - airspeed[n, t]
        psi, w = tracks.heading[n, t], tracks.heading[n, t + 1] - tracks.heading[n, t]
        speed = lambda tau: math.sqrt(max((v + a * tau) ** 2 - climb[n, t] ** 2, 0.0))
        east = integrate.quad(lambda tau: speed(tau) * math.sin(psi + w * tau), 0, 1)[0]
        north = integrate.quad(lambda tau: speed(tau) * math.cos(psi + w * tau), 0, 1)[0]
        step = tracks.pos[n, t + 1] - tracks.pos[n, t]
        np.testing.assert_allclose(step, [east, north, climb[n, t]], atol=2e-3)
    assert 0.5 < tracks.valid.mean() < 1


def test_relative_speed_integral_against_quadrature():
    m = np.linspace(0, 1, 21)
    assert np.allclose(uncor.ellipe(jnp.asarray(m)), special.ellipe(m), rtol=1e-9, atol=1e-5)
    rng = np.random.default_rng(0)
    cases = [(20.0, 20.0, 0.0), (0.0, 50.0, 2.0), (25.0, 0.0, 0.0)] + [tuple(x) for x in rng.uniform(0, 80, (8, 3))]
    for s0, s1, dz in cases:
        ref, _ = integrate.quad(lambda p: math.sqrt(s0**2 + s1**2 - 2 * s0 * s1 * math.cos(p) + dz**2), 0, 2 * math.pi,
                                limit=200, epsabs=1e-10)
        assert float(uncor.relative_speed_integral(s0, s1, dz)) == pytest.approx(ref, rel=1e-5)


def test_headings_are_drawn_in_proportion_to_the_relative_speed():
    s0, s1, dz = 20.0, 35.0, 3.0
    psi = np.asarray(jax.jit(jax.vmap(lambda k: uncor.draw_heading(k, s0, s1, dz)))(
        jax.random.split(jax.random.key(2), 20_000)))
    grid = np.linspace(-math.pi, math.pi, 20_001)
    density = np.asarray(uncor.relative_speed(s0, s1, dz, jnp.asarray(grid)))
    cdf = np.r_[0, np.cumsum((density[1:] + density[:-1]) / 2)]
    assert stats.kstest(psi, lambda x: np.interp(x, grid, cdf / cdf[-1])).pvalue > 1e-3


def pair_batch(key, indices):
    """The scenarios of `indices` and their pairing (`uncor.pair`: states, active, draws)."""
    scenarios, keys = jax.vmap(lambda i: _context(key, CFG, i))(indices)
    paired = _paired(CFG, scenarios, keys)
    return scenarios, (paired.intruder, paired.intruder_active, paired.pairing)


PAIR = jax.jit(pair_batch)


@pytest.fixture(scope="module")
def paired():
    """384 encounters of CFG: their scenarios and their pairing."""
    return jax.device_get(PAIR(jax.random.key(3), jnp.arange(384)))


def test_weighted_hmd_is_uniform_over_its_range(paired):
    _, (_, _, d) = paired
    assert d.paired.mean() > 0.99 and np.all(d.weight[~d.paired] == 0)
    top = CFG.hmd_edges_ft[-1] * FT
    order = np.argsort(d.hmd)
    ecdf = np.cumsum(d.weight[order]) / d.weight.sum()
    gap = np.max(np.abs(ecdf - (d.hmd[order] + top) / (2 * top)))
    ess = d.weight.sum() ** 2 / np.sum(d.weight**2)
    assert gap < 1.63 / math.sqrt(ess)  # KS at 1 % with the effective sample size
    # the unweighted draws follow the proposal, 5 : 1 : 1 per side, not the uniform
    inner = np.mean(np.abs(d.hmd) < 500 * FT)
    assert abs(inner - 5 / 7) < 4 * math.sqrt(5 / 7 * 2 / 7 / len(d.hmd))


def test_encounters_meet_their_draws_at_the_closest_approach(paired):
    scenarios, (intruder, active, d) = paired
    for b in np.flatnonzero(d.paired)[::40]:
        nominal, v = aim_point(CFG, scenarios.uav_start[b], scenarios.uav_goal[b], d.target[b], d.tca_step[b] * CFG.dt)
        x = intruder[b, d.tca_step[b], 0]
        offset = x[:2] - np.asarray(nominal[:2])
        rel = x[3:5] - np.asarray(v[:2])
        assert np.linalg.norm(offset) == pytest.approx(abs(d.hmd[b]), abs=1e-6)
        assert abs(offset @ rel) < 1e-6 * np.linalg.norm(rel) * max(abs(d.hmd[b]), 1.0)
        assert x[2] - nominal[2] == pytest.approx(d.vmd[b], abs=1e-9)
        start = scenarios.uav_start[b, d.target[b], :3]
        first = intruder[b, 0, 0, :3]
        assert np.linalg.norm(first[:2] - start[:2]) >= 9114 * FT or abs(first[2] - start[2]) >= 800 * FT
    d = jax.tree_util.tree_map(lambda a: a[d.paired], d)
    assert np.all(np.abs(d.vmd) < 300 * FT)
    # the weight's factors: the relative-speed integral, u/q of the HMD, 1/acceptance of the VMD
    width = np.where(np.abs(d.hmd) < 500 * FT, 500, np.where(np.abs(d.hmd) < 1000 * FT, 500, 1000)) * FT
    q = np.where(np.abs(d.hmd) < 500 * FT, 5 / 7, 1 / 7) / width / 2  # the proposal's density, both sides
    a = np.where(np.abs(d.vmd) < 100 * FT, 1.0, 0.2)
    assert np.allclose(d.weight, d.rate * (1 / (4000 * FT)) / q / a, rtol=1e-9)


def test_encounters_are_the_same_whatever_the_batch(paired):
    # a scenario's encounter is its first accepted attempt, whichever scenarios share
    # the batch and however the rounds share out the attempts
    shifted = jax.device_get(PAIR(jax.random.key(3), jnp.arange(192, 576)))
    for a, b in zip(jax.tree_util.tree_leaves(paired), jax.tree_util.tree_leaves(shifted)):
        np.testing.assert_array_equal(a[192:], b[:192])


def test_weighted_estimates_against_a_hand_sum():
    rng = np.random.default_rng(5)
    w = rng.exponential(size=400)
    ref = rng.random(400) < 0.3
    sys = ref & (rng.random(400) < 0.5) | (rng.random(400) < 0.05)
    lowc = ref | sys
    est = weighted_estimates(w, sys, ref, lowc, lowc, seed=0)
    assert est["risk_ratio"]["value"] == pytest.approx(np.sum(w * sys) / np.sum(w * ref))
    assert est["p_nmac"]["value"] == pytest.approx(np.sum(w * sys) / np.sum(w))
    assert est["p_induced_nmac"]["value"] == pytest.approx(np.sum(w * (sys & ~ref)) / np.sum(w))
    assert est["well_clear_loss_ratio"] == {"value": 1.0, "low": 1.0, "high": 1.0}
    lo, hi = est["risk_ratio"]["low"], est["risk_ratio"]["high"]
    assert lo < est["risk_ratio"]["value"] < hi and hi - lo < 0.5
    none = weighted_estimates(w, sys, np.zeros(400, bool), lowc, lowc)
    assert none["risk_ratio"]["value"] is None


@pytest.mark.parametrize("edit, section", [
    (lambda t: t.replace("# resample_rates", "# resample_ratez"), "resample_rates"),
    (lambda t: t.replace("# N_initial\n", "# N_initial\n7 "), "N_initial"),
    (lambda t: t.replace("# N_transition\n0 ", "# N_transition\n-5 "), "N_transition"),
    (lambda t: t.replace("# G_initial\n0 1 1 1 1 1 1", "# G_initial\n0 1 1 1 1 1 2"), "G_initial"),
])
def test_a_bad_model_file_is_one_error_naming_its_section(tmp_path, edit, section):
    text = edit(open(resolve_model_file("uncor_1200only_fwse_v1p2.txt")).read())
    path = tmp_path / "model.txt"
    path.write_text(text)
    with pytest.raises(ModelFileError, match=f"section {section}:") as e:
        read_model(str(path))
    assert "\n" not in str(e.value)


def write_set(folder, speeds, weights=None, mat=False):
    """A set in MIT LL's trajectory format: encounter k, ownship east at speeds[k] m/s
    from -20 v to 40 v m, intruder north at 40 m/s crossing its path at 30 s, 50 ft above."""
    folder.mkdir()
    for k, v in enumerate(speeds, start=1):
        lines = ["NAME,          east,   north,   alt,   hdg,    speed,    dh,    time",
                 "unitless,      [ft],   [ft],   [ft],  [rad],  [ftps],  [ftps], [s]"]
        t = np.arange(601) / 10
        for name, e, n, alt, hdg, speed in (("OWNSHIP", v * (t - 20), 0 * t, 200.0 * FT, math.pi / 2, v),
                                            ("INTRUDER", 100 + 0 * t, 40 * (t - 30), 250.0 * FT, 0.0, 40.0)):
            lines += [f"{name}, {ei / FT:.3f}, {ni / FT:.3f}, {alt / FT:.3f}, {hdg:.2f}, {speed / FT:.2f}, 0.00, "
                      f"{ti:.1f}" for ei, ni, ti in zip(e, n, t)]
        (folder / f"{k}.txt").write_text("\n".join(lines) + "\n")
    if weights is not None and mat:
        from scipy import io

        meta = np.array([(k, w) for k, w in enumerate(weights, start=1)], dtype=[("id", "O"), ("w", "O")])
        io.savemat(folder / "metaData.mat", {"enc_metadata": meta})
    elif weights is not None:
        (folder / "metadata.csv").write_text("id,w\n" + "".join(f"{k},{w}\n" for k, w in enumerate(weights, 1)))


@pytest.mark.parametrize("mat", [False, True])
def test_an_encounter_set_is_flown_as_another_tool_wrote_it(tmp_path, mat):
    from uavjax.sim.encounter_set import check
    from uavjax.sim.scenario import sample_one

    write_set(tmp_path / "set", [20.0, 25.0], weights=[0.5, 2.0], mat=mat)
    cfg = ScenarioConfig(family="encounter_set", encounter_set=str(tmp_path / "set"), horizon=60, n_uavs=(1, 1),
                         n_intruders=(1, 1), n_boxes=(0, 0), n_popups=(0, 0))
    assert check(cfg).weights == ("metaData.mat" if mat else "metadata.csv")
    for index, v, w in ((0, 20.0, 0.5), (3, 25.0, 2.0)):  # index 3: the second encounter again
        s = jax.device_get(sample_one(jax.random.key(0), cfg, index))
        np.testing.assert_allclose(s.uav_start[0], [-30 * v, 0, 200 * FT, v, 0, 0], atol=5e-3)  # ft/s to 2 decimals
        np.testing.assert_allclose(s.uav_goal[0], [30 * v, 0, 200 * FT], atol=1e-3)
        assert float(s.uav_cruise[0]) == pytest.approx(v, rel=1e-4) and float(s.weight) == w
        # both moved by the shift that centres the route: 10 v west
        np.testing.assert_allclose(s.intruder[30, 0], [100 - 10 * v, 0, 250 * FT, 0, 40, 0], atol=5e-3)


def test_an_encounter_set_whose_weights_cannot_be_read_is_one_error(tmp_path):
    from scipy import io

    from uavjax.sim.encounter_set import EncounterSetError, read_encounter_set

    write_set(tmp_path / "set", [20.0])
    io.savemat(tmp_path / "set" / "metaData.mat", {"something_else": np.zeros(3)})
    with pytest.raises(EncounterSetError, match="not MIT LL's metadata"):
        read_encounter_set(str(tmp_path / "set"), 60)
    (tmp_path / "set" / "metaData.mat").unlink()
    (tmp_path / "set" / "metadata.csv").write_text("id,weight\n1,2\n")
    with pytest.raises(EncounterSetError, match="needs the columns id and w"):
        read_encounter_set(str(tmp_path / "set"), 59)  # another horizon: not the cached read


def test_an_encounter_set_a_uav_cannot_fly_is_one_error(tmp_path):
    from uavjax.sim.encounter_set import EncounterSetError, check

    write_set(tmp_path / "set", [20.0, 48.0])
    cfg = ScenarioConfig(family="encounter_set", encounter_set=str(tmp_path / "set"), horizon=60, n_uavs=(1, 1),
                         n_intruders=(1, 1), n_boxes=(0, 0), n_popups=(0, 0))
    with pytest.raises(EncounterSetError, match="encounter 2's ownship flies at 48.0 m/s, outside the UAV's speed"):
        check(cfg)
    with pytest.raises(EncounterSetError, match="the horizon needs 0-90 s"):
        check(ScenarioConfig(**{**vars(cfg), "horizon": 90}))


def test_a_model_ownship_is_a_route_a_uav_can_fly():
    from uavjax.sim.scenario import sample

    cfg = ScenarioConfig(**{**vars(CFG), "ownship": "model"})
    s = jax.device_get(sample(jax.random.key(6), cfg, 8))
    assert s.uav_active.all() and np.all(s.weight > 0)
    lo, hi = cfg.uav_cruise
    assert np.all((s.uav_cruise >= lo) & (s.uav_cruise <= hi))
    np.testing.assert_allclose(s.uav_start[:, 0, :2], -s.uav_goal[:, 0, :2], atol=1e-6)  # centred chords
    ends = np.concatenate([s.uav_start[:, 0, 2], s.uav_goal[:, 0, 2]])
    assert np.all((ends >= cfg.uav_altitude[0]) & (ends <= cfg.uav_altitude[1]))
    np.testing.assert_allclose(np.linalg.norm(s.uav_start[:, 0, 3:], axis=-1), s.uav_cruise[:, 0])
    with pytest.raises(ValueError, match="scenario.n_uavs: ownship=model: the UAV's route is the model ownship's"):
        ScenarioConfig(**{**vars(cfg), "n_uavs": (1, 3)})

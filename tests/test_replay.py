"""The replay family on synthetic recordings: placement in place and transplanted, the
usable-track report, flyable UAV routes, and the recording's own reports."""

import dataclasses

import jax
import numpy as np
import pymap3d
import pytest
from scipy.stats import kstest

from uavjax.plan.pipeline import run_batch
from uavjax.sim.adsb import FT, KT, AdsbConfig
from uavjax.sim.replay import replay_traffic
from uavjax.sim.scenario import ScenarioConfig, sample
from uavjax.sim.setup import PlannerConfig, Setup

HEADER = "timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"
BASE = (48.0, 2.0, 0.0)


def straight_track(icao, through, heading_deg, speed, alt_m, times, t_through):
    """CSV rows of an aircraft flying straight and level through `through` (east, north m
    about BASE) at time t_through."""
    psi = np.radians(heading_deg)
    d = np.array([np.sin(psi), np.cos(psi)])
    en = np.asarray(through, float) + (np.asarray(times, float) - t_through)[:, None] * speed * d
    lat, lon, _ = pymap3d.enu2geodetic(en[:, 0], en[:, 1], alt_m, *BASE)
    return [(t, f"{t:.0f},{icao},{la:.7f},{lo:.7f},{alt_m / FT:.0f},{speed / KT:.2f},{heading_deg % 360:.2f},0")
            for t, la, lo in zip(times, lat, lon)]


def write(path, tracks):
    rows = sorted((r for t in tracks for r in t), key=lambda r: r[0])
    path.write_text(HEADER + "\n".join(r[1] for r in rows) + "\n")
    return str(path)


def replay(path, **kw):
    base = dict(family="replay", recording=path, airspace=(6000.0, 6000.0, 1500.0), uav_altitude=(100.0, 600.0),
                n_intruders=(0, 4), horizon=100, n_boxes=(0, 0), n_popups=(0, 0))
    return ScenarioConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def busy_corner(tmp_path_factory):
    """Six low aircraft crossing a corner 20 km east, 15 km north of the first report; two
    low ones elsewhere; three high ones over a third place; the first row at BASE."""
    t = np.arange(0.0, 400.0)
    corner, quiet, high = (20000.0, 15000.0), (-15000.0, 20000.0), (-20000.0, -10000.0)
    tracks = [straight_track("a00000", (0.0, 0.0), 90, 60, 9000, t, 0)]  # the first row: BASE, high
    tracks += [straight_track(f"c{k:05d}", corner, 60 * k + 10, 70, 500 + 100 * k, t, 100 + 30 * k) for k in range(6)]
    tracks += [straight_track(f"q{k:05d}", quiet, 90 * k, 70, 800, t, 200) for k in range(2)]
    tracks += [straight_track(f"h{k:05d}", high, 120 * k, 200, 10000, t, 200) for k in range(3)]
    return write(tmp_path_factory.mktemp("rec") / "busy.csv", tracks), corner


def test_in_place_finds_the_busy_corner_and_takes_the_aircraft_passing_through(busy_corner):
    path, corner = busy_corner
    cfg = replay(path)
    traffic = replay_traffic(cfg)
    lat, lon, _ = traffic.reference
    east, north, _ = pymap3d.geodetic2enu(lat, lon, 0.0, *BASE)
    assert np.hypot(east - corner[0], north - corner[1]) <= 6000.0 / 4  # within one search cell
    assert traffic.report["centre_found"] and traffic.report["usable"] == 6
    assert traffic.report["not_through_airspace"] == 2 + 4  # the quiet pair, the high ones and the first
    s = jax.device_get(sample(jax.random.key(0), cfg, 32))
    assert s.intruder_active.any(-1).all()
    p = s.intruder[..., :2]  # (n, T+1, I, 2) about the found centre
    inside = np.all(np.abs(p) <= 3000.0, -1).any(1)  # (n, I): passes through the airspace
    np.testing.assert_array_equal(inside[s.intruder_active], True)
    z = s.intruder[..., 2][np.broadcast_to(s.intruder_active[:, None], s.intruder.shape[:3])]
    assert set(np.round(np.unique(z) / 100)) <= {5, 6, 7, 8, 9, 10}  # the corner's altitudes, in m / 100


def test_usable_report_says_why_tracks_are_left_out(tmp_path):
    t = np.arange(0.0, 300.0)
    gap = np.r_[np.arange(0.0, 80.0), np.arange(120.0, 200.0)]  # a 40-s gap: no window of 101 s without one
    tracks = [straight_track("aaaaaa", (0, 0), 0, 60, 500, t, 150),
              straight_track("bbbbbb", (100, 0), 90, 60, 600, t[:50], 25),  # 49 s: too short
              straight_track("cccccc", (0, 100), 180, 60, 700, gap, 100),
              straight_track("dddddd", (200, 0), 270, 60, 5000, t, 150)]  # above the band
    path = write(tmp_path / "why.csv", tracks)
    report = replay_traffic(replay(path, placement="transplant")).report
    assert {k: report[k] for k in ("tracks", "usable", "too_short", "gaps", "outside_band")} == \
        {"tracks": 4, "usable": 1, "too_short": 1, "gaps": 1, "outside_band": 1}
    with pytest.raises(ValueError, match="scenario.recording: no flight .* 1 too short, 1 gaps, 2 outside band"):
        replay_traffic(replay(path, placement="transplant", band=(6000.0, 9000.0)))


def test_transplanted_closest_approaches_follow_the_miss_distribution(busy_corner):
    """Straight recorded tracks moved onto straight UAV routes: the horizontal closest
    approach to the UAV's nominal path is |N(0, miss_distance)| (a KS test at p > 0.001)."""
    path, _ = busy_corner
    miss = 300.0
    cfg = replay(path, placement="transplant", n_uavs=(1, 1), n_intruders=(1, 1), miss_distance=miss, band=(0, 12000))
    n = 300
    s = jax.device_get(sample(jax.random.key(1), cfg, n))
    start, goal = s.uav_start[:, 0, :3], s.uav_goal[:, 0]
    cruise = s.uav_cruise[:, 0]
    length = np.linalg.norm(goal - start, axis=-1)
    t = np.arange(cfg.horizon + 1) * cfg.dt
    along = np.minimum(cruise[:, None] * t, length[:, None])  # (n, T+1)
    nominal = start[:, None] + along[..., None] * ((goal - start) / length[:, None])[:, None]
    cpa = np.linalg.norm(s.intruder[:, :, 0, :2] - nominal[..., :2], axis=-1).min(1)
    assert kstest(cpa, "halfnorm", args=(0, miss)).pvalue > 1e-3
    np.testing.assert_allclose(np.median(cpa), 0.674 * miss, rtol=0.15)
    speeds = np.linalg.norm(s.intruder[:, :, 0, 3:5], axis=-1)
    assert set(np.round(np.unique(speeds))) <= {70.0, 200.0, 60.0}  # the recorded speeds, turned


@pytest.mark.parametrize("placement", ["in_place", "transplant"])
def test_uavs_arrive_flying_straight(busy_corner, placement):
    path, _ = busy_corner
    setup = Setup(scenario=replay(path, placement=placement, band=(0, 12000)), planner=PlannerConfig(name="straight"))
    out = jax.device_get(run_batch(setup, jax.random.key(2), 0, 24))
    arrived = out.metrics.reached_goal_step[out.scenario.uav_active] >= 0
    assert arrived.mean() >= 0.95, arrived.mean()


def test_recorded_reports_are_the_recordings_own_with_its_gap(tmp_path):
    """adsb.source=recorded: the tracker's input is the recording's report times (a 20-s
    gap shows as 20 steps without a report) and values (ENU about the reference from
    pymap3d, the altitude in m)."""
    t = np.arange(0.0, 300.0)
    gapped = np.r_[np.arange(0.0, 100.0), np.arange(120.0, 300.0)]
    rows = straight_track("aaaaaa", (0, 0), 45, 60, 500, gapped, 150)
    stale = {41.0, 42.0}  # a receiver repeating the position of t = 40: not reports
    at_40 = next(r for t_, r in rows if t_ == 40.0).split(",")
    rows = [(t_, ",".join([r.split(",")[0], *at_40[1:4], *r.split(",")[4:]]) if t_ in stale else r) for t_, r in rows]
    tracks = [rows, straight_track("bbbbbb", (500, 0), 300, 80, 900, t, 150)]
    path = write(tmp_path / "gap.csv", tracks)
    cfg = replay(path, reference=BASE, horizon=250, n_intruders=(0, 2))
    setup = Setup(scenario=cfg, adsb=AdsbConfig(source="recorded", nacp=8, nacv=1),
                  planner=PlannerConfig(name="straight"))
    out = jax.device_get(run_batch(setup, jax.random.key(3), 0, 4))
    for i in range(4):
        gaps = ~out.reports.received[i]  # (T+1, I): aaaaaa is the slot with steps without a report
        slot = int(np.argmax(gaps.sum(0)))
        assert not gaps[:, 1 - slot].any()
        missing = np.flatnonzero(gaps[:, slot])
        start = 119 - missing[-1]  # the window's first step in recording time
        expected = {k for k in [*stale, *range(100, 120)] if start <= k <= start + 250}
        assert set(missing + start) == expected
        kept = [(t_, r) for t_, r in rows if start <= t_ <= start + 250 and t_ not in stale]
        got = out.reports.pos[i][out.reports.received[i][:, slot], slot]
        lat, lon = (np.array([float(r.split(",")[c]) for _, r in kept]) for c in (2, 3))
        e, n, _ = pymap3d.geodetic2enu(lat, lon, 500.0, *BASE)
        assert len(kept) == len(got)
        np.testing.assert_allclose(got[:, :2], np.stack([e, n], -1), atol=0.05)
        np.testing.assert_allclose(got[:, 2], round(500 / FT) * FT, atol=1e-3)
    assert np.isfinite(out.metrics.track_rmse).all() and np.isfinite(out.metrics.extrapolation_rmse).all()
    with pytest.raises(ValueError, match="adsb.source: recorded reports .* scenario=replay"):
        Setup(scenario=dataclasses.replace(cfg, family="encounter"), adsb=AdsbConfig(source="recorded"))


def test_flyable_routes_in_every_family():
    """Every UAV route, its climb included, takes at most 90 % of the horizon at cruise."""
    for cfg in (ScenarioConfig(), ScenarioConfig(horizon=60, uav_cruise=(15.0, 16.0))):
        s = jax.device_get(sample(jax.random.key(4), cfg, 64))
        length = np.linalg.norm(s.uav_goal - s.uav_start[..., :3], axis=-1)
        assert np.all(length <= 0.9 * s.uav_cruise * cfg.horizon * cfg.dt + 1e-3)


def test_a_recording_too_big_for_the_grid_is_one_clear_error(busy_corner, monkeypatch):
    from uavjax.sim import replay as replay_module

    monkeypatch.setattr(replay_module, "MAX_GRID_BYTES", 400 * 25 + 1)  # one flight's grid
    replay_module.prepare.cache_clear()
    with pytest.raises(ValueError, match=r"scenario.recording: its 12 flights span 4800 steps of 1 s, .* GiB on the "
                                         r"grid, over the limit of .* crop the recording"):
        replay_traffic(replay(busy_corner[0], horizon=101))


def test_scenarios_are_the_ones_sampled_before_the_flights_were_ragged(busy_corner):
    """tests/data/replay_before.npz: 8 scenarios of each placement sampled from this
    recording (key 7) when every track lay on one dense grid over the whole recording, at
    the tests' XLA optimisation level. Counts, indices and masks must be equal; positions
    and speeds to 1e-12 relative: another optimisation level, or another CPU's vector
    instructions (measured: a machine without the one that made the file), rounds the
    compiled sampler's arithmetic differently in the last bit or two."""
    before = np.load("tests/data/replay_before.npz")
    for placement, kw in (("in_place", {}), ("transplant", dict(band=(0, 12000)))):
        s = jax.device_get(sample(jax.random.key(7), replay(busy_corner[0], placement=placement, **kw), 8))
        for f in dataclasses.fields(s):
            got, want = getattr(s, f.name), before.get(f"{placement}/{f.name}")
            if got is None:
                continue  # e.g. weight: the uncor family's only
            if np.issubdtype(np.asarray(want).dtype, np.floating):
                np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9, err_msg=f.name)
            else:
                np.testing.assert_array_equal(got, want, err_msg=f.name)


def _as_formats(csv_path, out):
    """The rows of a recording in today's CSV columns written as CSV.gz, OpenSky state
    vectors (plus a row on the ground and a repeated position, both dropped), the traffic
    library's JSON and parquet."""
    import csv
    import gzip
    import json

    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    paths = {"csv.gz": out / "rec.csv.gz"}
    paths["csv.gz"].write_bytes(gzip.compress(open(csv_path, "rb").read()))
    cols = "time,icao24,lat,lon,velocity,heading,vertrate,callsign,onground,alert,spi,squawk,baroaltitude," \
           "geoaltitude,lastposupdate,lastcontact"
    lines = []
    for r in rows + rows[:1]:  # the first row again: its position not updated, dropped
        si = [repr(float(r["altitude"]) * FT), repr(float(r["groundspeed"]) * KT),
              repr(float(r["vertical_rate"]) * FT / 60.0)]
        t = float(r["timestamp"])
        lines.append(f"{t + 4.5},{r['icao24']},{r['latitude']},{r['longitude']},{si[1]},{r['track']},{si[2]},TEST,"
                     f"False,False,False,1200,{si[0]},{si[0]},{t},{t + 4.0}")
    lines.append(lines[0].replace("False,False,False", "True,False,False").replace(",TEST,", ",GROUND,"))
    paths["opensky"] = out / "states.csv"
    paths["opensky"].write_text(cols + "\n" + "\n".join(lines) + "\n")
    records = [{"timestamp": int(float(r["timestamp"]) * 1000), "icao24": r["icao24"],
                **{k: float(r[k]) for k in ("latitude", "longitude", "groundspeed", "track", "vertical_rate",
                                             "altitude")}, "callsign": "TEST"} for r in rows]
    paths["traffic_json"] = out / "sample.json"
    paths["traffic_json"].write_text(json.dumps(records))
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    table = {"timestamp": pa.array([int(float(r["timestamp"])) for r in rows], pa.timestamp("s", tz="UTC")),
             "icao24": pa.array([r["icao24"] for r in rows])}
    table.update({k: pa.array([float(r[k]) for r in rows]) for k in ("latitude", "longitude", "altitude",
                                                                       "groundspeed", "track", "vertical_rate")})
    paths["parquet"] = out / "rec.parquet"
    pq.write_table(pa.table(table), paths["parquet"])
    return {k: str(v) for k, v in paths.items()}


def test_each_format_gives_the_recording_and_the_placement_of_the_csv(busy_corner, tmp_path):
    from uavjax.sim.recording import read_recording

    path = busy_corner[0]
    csv_rec = read_recording(path)
    placed = replay_traffic(replay(path, placement="transplant", band=(0, 12000)))
    expected = {"csv.gz": "csv.gz", "opensky": "opensky", "traffic_json": "traffic_json", "parquet": "parquet (csv)"}
    for name, other in _as_formats(path, tmp_path).items():
        rec = read_recording(other)
        assert rec.format == expected[name]
        for field in ("time", "lat", "lon", "altitude", "vel", "flight", "aircraft"):
            np.testing.assert_array_equal(getattr(rec, field), getattr(csv_rec, field), err_msg=f"{name}: {field}")
        assert (rec.names, rec.reference, rec.t0) == (csv_rec.names, csv_rec.reference, csv_rec.t0)
        if name == "opensky":
            assert rec.dropped == {"on_ground": 1, "non_monotonic_time": 1}
        theirs = replay_traffic(replay(other, placement="transplant", band=(0, 12000)))
        for field in ("truth", "reported", "offset", "member_lo", "member_hi", "window_lo", "window_count"):
            np.testing.assert_array_equal(getattr(theirs, field), getattr(placed, field), err_msg=f"{name}: {field}")
        assert theirs.report["format"] == expected[name]


def test_two_flights_a_year_apart_replay_in_memory_of_their_rows(tmp_path):
    t = np.arange(0.0, 400.0)
    year = 365 * 86400.0
    rows = straight_track("aaaaaa", (0, 0), 90, 60, 500, t, 200)
    later = [(t_ + year, r.replace(f"{t_:.0f},", f"{t_ + year:.0f},", 1))
             for t_, r in straight_track("aaaaaa", (0, 0), 0, 70, 600, t, 200)]
    path = write(tmp_path / "year.csv", [rows, later])
    traffic = replay_traffic(replay(path, placement="transplant", n_uavs=(1, 1), n_intruders=(1, 1)))
    assert traffic.report["aircraft"] == 1 and traffic.report["tracks"] == 2 and traffic.report["usable"] == 2
    assert traffic.report["span_s"] > year and traffic.truth.shape == (800, 6)  # 2 x 400 steps, not a year's
    s = jax.device_get(sample(jax.random.key(5), replay(path, placement="transplant", n_uavs=(1, 1),
                                                        n_intruders=(1, 1)), 16))
    speeds = np.round(np.linalg.norm(s.intruder[:, :, 0, 3:5], axis=-1))
    assert set(np.unique(speeds)) == {60.0, 70.0}  # windows of either flight


def test_reading_is_cached_and_a_changed_file_is_read_again(tmp_path, monkeypatch):
    import os

    from uavjax.sim import csvscan, recording
    from uavjax.sim.recording import read_recording

    monkeypatch.setenv("UAVJAX_CACHE", str(tmp_path / "cache"))
    t = np.arange(0.0, 50.0)
    path = write(tmp_path / "c.csv", [straight_track("aaaaaa", (0, 0), 90, 60, 500, t, 0)])
    first = read_recording(path)
    monkeypatch.setattr(csvscan, "scan", lambda *a, **k: pytest.fail("parsed again"))
    recording._RECENT.clear()  # as a new process: only the cache on disk
    again = read_recording(path)
    np.testing.assert_array_equal(again.time, first.time)
    np.testing.assert_array_equal(again.lat, first.lat)
    assert again.names == first.names and again.format == first.format
    monkeypatch.undo()
    monkeypatch.setenv("UAVJAX_CACHE", str(tmp_path / "cache"))
    write(tmp_path / "c.csv", [straight_track("aaaaaa", (0, 0), 90, 60, 500, t[:30], 0)])
    os.utime(path, ns=(os.stat(path).st_atime_ns, os.stat(path).st_mtime_ns + 10**9))
    assert len(read_recording(path).time) == 30
    assert len(list((tmp_path / "cache" / "recordings").iterdir())) == 1  # the old entry replaced

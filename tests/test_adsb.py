"""ADS-B report model statistics and the recorded-track CSV reader."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pymap3d
import pytest

from uavjax.sim.adsb import AdsbConfig, sample_reports
from uavjax.sim.recording import RecordingError, read_recording, resample

HEADER = "timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"


def test_nacp_bounds_become_per_axis_sigma():
    # NACp 8 / 9 / 10: 95 % horizontal radius 92.6 / 30 / 10 m; a circular Gaussian puts
    # 95 % of its mass within sqrt(-2 ln 0.05) σ.
    for nacp, epu in ((8, 92.6), (9, 30.0), (10, 10.0)):
        sigma = AdsbConfig(nacp=nacp).pos_sigma(3)[0]
        assert sigma * math.sqrt(-2 * math.log(0.05)) == pytest.approx(epu)
    assert AdsbConfig(nacp=10).pos_sigma(3)[2] == pytest.approx(15.0 / 1.959964)


def straight_truth(n, dim=3):
    t = np.arange(n)[:, None]
    vel = np.array([60.0, -20.0, 1.0][:dim])
    return jnp.asarray(np.concatenate([t * vel, np.broadcast_to(vel, (n, dim))], -1))


def test_report_noise_dropouts_and_bursts_match_the_configuration():
    cfg = AdsbConfig(nacp=8, nacv=1, dropout_rate=0.2, burst_length_s=5.0)
    truth = straight_truth(4000)
    keys = jax.random.split(jax.random.key(0), 8)
    r = jax.vmap(lambda k: sample_reports(k, cfg, 1.0, truth))(keys)
    err = np.asarray(r.pos - truth[:, :3])[np.asarray(r.received)]
    np.testing.assert_allclose(err.std(0), cfg.pos_sigma(3), rtol=0.05)
    verr = np.asarray(r.vel - truth[:, 3:])[np.asarray(r.received)]
    np.testing.assert_allclose(verr.std(0), cfg.vel_sigma(3), rtol=0.05)
    lost = ~np.asarray(r.received)
    assert lost.mean() == pytest.approx(0.2, abs=0.02)
    runs = [len(s) for row in lost for s in "".join("x" if v else "." for v in row).split(".") if s]
    assert np.mean(runs) == pytest.approx(5.0, rel=0.15)  # bursty, not i.i.d. (that would be 1.25)


def test_rate_latency_and_outliers():
    truth = straight_truth(100)
    r = sample_reports(jax.random.key(1), AdsbConfig(rate_hz=0.5, dropout_rate=0.0), 1.0, truth)
    assert np.asarray(r.received).sum() == 50 and np.all(np.diff(np.flatnonzero(r.received)) == 2)
    late = sample_reports(jax.random.key(2), AdsbConfig(latency_s=2.0, dropout_rate=0.0, nacp=11), 1.0, truth)
    bias = np.mean(np.asarray(late.pos - truth[:, :3]), 0)
    np.testing.assert_allclose(bias, -2.0 * np.asarray(truth[0, 3:]), atol=0.6)
    gross = sample_reports(jax.random.key(3), AdsbConfig(outlier_prob=1.0, dropout_rate=0.0), 1.0, truth)
    assert np.std(np.asarray(gross.pos - truth[:, :3])[:, 0]) > 5 * AdsbConfig().pos_sigma(3)[0]
    with pytest.raises(ValueError, match="adsb.rate_hz"):
        AdsbConfig(rate_hz=0.3).period_steps(1.0)
    with pytest.raises(ValueError, match="adsb.burst_length_s"):
        AdsbConfig(dropout_rate=0.5, burst_length_s=1.0).channel(1.0)


def test_geodetic_to_enu_known_pair_and_round_trip(tmp_path):
    # one minute of latitude due north is one nautical mile, within 0.5 % on WGS-84
    lat0, lon0 = 39.1035, -84.4186
    path = tmp_path / "two.csv"
    path.write_text(
        HEADER
        + f"100,abc123,{lat0},{lon0},1000,100,0,0\n"
        + f"101,abc123,{lat0 + 1 / 60},{lon0},1000,100,90,600\n"
    )
    rec = read_recording(path, (lat0, lon0, 0.0))
    (trk,) = rec.tracks
    assert trk.enu[0] == pytest.approx([0.0, 0.0, 304.8], abs=1e-3)
    assert trk.enu[1][1] == pytest.approx(1852.0, rel=0.005)
    assert trk.vel[0] == pytest.approx([0.0, 100 * 1852 / 3600, 0.0], abs=1e-9)
    assert trk.vel[1] == pytest.approx([100 * 1852 / 3600, 0.0, 600 * 0.3048 / 60], abs=1e-9)
    lat, lon, h = pymap3d.enu2geodetic(*trk.enu[1], lat0, lon0, 0.0)
    assert (lat, lon, h / 0.3048) == pytest.approx((lat0 + 1 / 60, lon0, 1000.0), abs=1e-8)
    np.testing.assert_array_equal(trk.time, [0.0, 1.0])


def test_bad_rows_are_dropped_and_counted(tmp_path):
    rows = [
        "0,aaaaaa,39.1,-84.4,1000,100,0,0",
        "1,aaaaaa,39.1,-84.4,nan,100,0,0",  # NaN
        "2,aaaaaa,95.0,-84.4,1000,100,0,0",  # impossible latitude
        "3,aaaaaa,39.1,-84.4,1000,-5,0,0",  # negative speed
        "0,aaaaaa,39.1,-84.4,1000,100,0,0",  # time does not increase
        "4,aaaaaa,39.1,-84.4,,100,0,0",  # empty field
        "5,,39.1,-84.4,1000,100,0,0",  # no aircraft address
        "2023-01-01 00:00:06+00:00,bbbbbb,39.1,-84.4,1000,100,0,0",  # ISO time is fine
        "6,aaaaaa,39.1,-84.4,90000,100,0,0",  # impossible altitude
    ]
    path = tmp_path / "bad.csv"
    path.write_text(HEADER + "\n".join(rows) + "\n")
    rec = read_recording(path)
    assert rec.rows_read == 9
    assert rec.dropped == {"nan": 1, "impossible_position": 1, "impossible_velocity": 1, "non_monotonic_time": 1,
                           "unparsable": 1, "no_icao24": 1, "impossible_altitude": 1}
    assert sorted(t.icao24 for t in rec.tracks) == ["aaaaaa", "bbbbbb"]


@pytest.mark.parametrize(
    "text, message",
    [("", "is empty"), ("timestamp,icao24\n1,abc\n", "lacks latitude, longitude, altitude, groundspeed, track, vertical_rate of the csv"), (HEADER, "no usable rows"),
     (HEADER + "x,a,1,1,1,1,1,1\n", "no usable rows")],
)
def test_unusable_files_raise_one_clear_error(tmp_path, text, message):
    path = tmp_path / "f.csv"
    path.write_text(text)
    with pytest.raises(RecordingError, match=message.replace("(", r"\(").replace(")", r"\)")):
        read_recording(path)
    with pytest.raises(RecordingError, match="cannot be read"):
        read_recording(tmp_path / "absent.csv")


def test_resample_interpolates_and_marks_gaps(tmp_path):
    rows = ["0,cccccc,39.1,-84.4,1000,100,90,0", "10,cccccc,39.1,-84.39,1000,100,90,0",
            "100,cccccc,39.1,-84.38,1000,100,90,0"]
    path = tmp_path / "g.csv"
    path.write_text(HEADER + "\n".join(rows) + "\n")
    (trk,) = read_recording(path).tracks
    states, valid = resample(trk, np.array([-1.0, 0.0, 5.0, 10.0, 50.0, 100.0, 101.0]))
    np.testing.assert_array_equal(valid, [False, True, True, True, False, True, False])
    np.testing.assert_allclose(states[2, :3], (trk.enu[0] + trk.enu[1]) / 2)

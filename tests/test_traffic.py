"""Conflict detection over a recording: loss of separation against a brute-force loop over
every pair, the state-based conflict test against sampling the straight-line motion, the
same answer whatever the block size, and bad recordings as one line."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from uavjax.sim.recording import read_recording
from uavjax.sim.traffic import TrafficConfig, detect, pair_step, states

EXAMPLE = "conf/data/adsb_example.csv"


def brute_force_los(s, cfg):
    """{(a, b): seconds in LoS} by a plain loop over pairs and steps."""
    out = {}
    n = s.pos.shape[1]
    for a in range(n):
        for b in range(a + 1, n):
            seconds = 0.0
            for t in range(len(s.times)):
                if s.valid[t, a] and s.valid[t, b]:
                    d = s.pos[t, b] - s.pos[t, a]
                    if np.hypot(d[0], d[1]) < cfg.horizontal and abs(d[2]) < cfg.vertical:
                        seconds += cfg.dt
            if seconds:
                out[(s.icao24[a], s.icao24[b])] = seconds
    return out


def test_loss_of_separation_equals_brute_force_whatever_the_blocks():
    recording = read_recording(EXAMPLE)
    cfg = TrafficConfig(horizontal=3000.0, vertical=300.0)
    reference = brute_force_los(states(recording), cfg)
    assert reference  # the example has losses at these minima: the test can fail
    whole = None
    # 8 aircraft: blocks of 3, padded, or all in one; blocks of time far shorter than the recording's 1,200 s
    for block, time_block in ((3, 1800.0), (256, 97.0)):
        rows, per_step = detect(recording, TrafficConfig(horizontal=3000.0, vertical=300.0, block=block,
                                                         time_block=time_block))
        got = {(r["aircraft_a"], r["aircraft_b"]): r["los_s"] for r in rows if r["los_s"] > 0}
        assert got == reference, block
        assert per_step.sum() == sum(reference.values())
        whole = whole or rows
        assert rows == whole, (block, time_block)  # every column: the same first, last and closest steps
    first = next(r for r in rows if r["los_s"] > 0)
    assert first["los_start_s"] <= first["closest_at_s"] <= first["los_end_s"]
    assert first["min_horizontal_m"] < cfg.horizontal


def test_state_based_conflicts_agree_with_sampling_the_motion():
    rng = np.random.default_rng(0)
    n = 3000
    cfg = TrafficConfig(horizontal=9260.0, vertical=304.8, lookahead=300.0)
    pa = np.zeros((n, 3))
    pb = np.concatenate([rng.uniform(-30e3, 30e3, (n, 2)), rng.uniform(-500, 500, (n, 1))], 1)
    va = np.concatenate([rng.uniform(-250, 250, (n, 2)), rng.uniform(-10, 10, (n, 1))], 1)
    vb = np.concatenate([rng.uniform(-250, 250, (n, 2)), rng.uniform(-10, 10, (n, 1))], 1)
    *_, conflict = pair_step(cfg, pa, va, pb, vb)
    t = np.linspace(0.0, cfg.lookahead, 3001)[:, None, None]
    d = (pb - pa)[None] + t * (vb - va)[None]  # (t, n, 3)
    inside = (np.hypot(d[..., 0], d[..., 1]) < cfg.horizontal) & (np.abs(d[..., 2]) < cfg.vertical)
    sampled = inside.any(0)
    agree = np.mean(np.asarray(conflict) == sampled)
    assert 0.05 < sampled.mean() < 0.95 and agree >= 0.998, (sampled.mean(), agree)


def traffic(*args, cwd):
    return subprocess.run([sys.executable, "-m", "uavjax", "traffic", *args, "--quiet"], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_the_command_writes_its_files(tmp_path):
    import os

    proc = traffic(os.path.abspath(EXAMPLE), "--out", "out", "--horizontal-nm", "1.6", "--vertical-ft", "1000",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "out" / "conflicts.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and {"aircraft_a", "los_start_s", "min_horizontal_m"} <= set(rows[0])
    assert (tmp_path / "out" / "traffic.png").stat().st_size > 10_000
    assert "lost separation" in proc.stdout


@pytest.mark.parametrize("text, message", [
    ("timestamp,icao24,latitude\n1,abc,40\n", "not a recording in a known format: it lacks longitude"),
    ("timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"
     "1,abc,40,-80,1000,100,90,0\n2,abc,40.001,-80,1000,100,90,0\n", "1 aircraft: conflict detection needs two"),
])
def test_bad_recordings_are_one_line_and_exit_3(tmp_path, text, message):
    (tmp_path / "rec.csv").write_text(text)
    proc = traffic("rec.csv", cwd=tmp_path)
    assert proc.returncode == 3 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.filterwarnings("ignore::PendingDeprecationWarning")  # BlueSky builds np.matrix
def test_conflict_pairs_agree_with_bluesky():
    pytest.importorskip("bluesky")
    from bluesky.traffic.asas.statebased import StateBased

    from uavjax.bench.traffic import bluesky_pairs, ours, synthetic

    times, pos, vel = synthetic(120, 60, seed=3)
    mine, _ = ours(times, pos, vel, block=64)
    theirs, _ = bluesky_pairs(pos, vel, lambda *a: StateBased.detect(None, *a))
    assert len(theirs) > 10  # the traffic has conflicts: the comparison can fail
    assert mine == theirs, (mine ^ theirs)  # on the same plane (`flat_earth_latlon`): the same pairs

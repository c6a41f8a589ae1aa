"""Certifying every plan of a batch: the pool and Ray give the verdicts of `verify.certify`
run here, plan by plan; a batch killed half-way resumes without certifying a plan twice;
a corrupt bundle is one failed row and a non-zero exit."""

import csv
import re
import signal
import subprocess
import sys

import numpy as np
import pytest

import verify
from uavjax.app.certified import certify_bundles, certify_plan, result_tag, summarise
from uavjax.app.workers import Backend
from verify.instances import crossing

LIMITS = verify.Limits(time_limit=30.0, gap=1e-4)


def cruise(p):
    """Zero controls: a plan that flies straight on, through whatever is in the way."""
    controls = np.zeros((len(p.vehicles), p.horizon, p.dim))
    return verify.Plan(verify.simulate(p, controls).astype(float), controls)


def out_of_reach():
    """A problem no plan can solve: the goal is 190 m away, 8 steps at 20 m/s reach 160 m."""
    v = verify.Vehicle(initial_state=np.array([-95.0, 0, 10, 0]), goal=np.array([95.0, 0]), mass=1.0, v_max=20.0,
                       f_max=10.0, goal_tolerance=2.0, waypoints=np.zeros((0, 2)))
    return verify.Problem(dim=2, dt=1.0, horizon=8, position_min=np.array([-100.0, -100]),
                          position_max=np.array([100.0, 100]), vehicles=(v,), fuel_weight=1e-3,
                          vehicle_separation=10.0)


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    """Six bundles: SCIP's optimal plans (exactly feasible, certified), straight-on plans through the boxes
    (repaired or not), an infeasible problem; plus the plans' reference certificates,
    computed here by `certify_plan` itself, one after another."""
    folder = tmp_path_factory.mktemp("bundles")
    cases = []
    for seed in range(2):
        p = crossing(seed, n_vehicles=2, horizon=14, n_boxes=2)
        solved = verify.solve(verify.build(p), verify.Limits(time_limit=30.0)).plan
        # SCIP meets its rows to its 1e-6 tolerances, not exactly: its plan, repaired, passes the check
        solved = verify.repair(p, solved, free_arrival=True)[0]
        cases += [(p, solved), (p, cruise(p))]
    p = crossing(5, n_vehicles=1, horizon=14, n_boxes=3)
    cases += [(p, cruise(p)), (out_of_reach(), cruise(out_of_reach()))]
    paths = []
    for i, (p, plan) in enumerate(cases):
        paths.append(folder / f"plan-{i}.bundle.json")
        verify.save_bundle(paths[-1], p, plan)
    reference = [certify_plan(p, plan, LIMITS)["verdict"] for p, plan in cases]
    return paths, reference


def test_every_backend_gives_the_verdicts_of_certify(bundles, tmp_path):
    paths, reference = bundles
    assert {"certified", "infeasible"} <= set(reference)  # the cases are not all alike
    for backend in (Backend("serial"), Backend("pool", 2), Backend("ray", 2)):
        if backend.name == "ray":
            pytest.importorskip("ray")
        records, run = certify_bundles(paths, LIMITS, "warm", backend, f"t{backend.name}", resume=False)
        assert [r["verdict"] for r in records] == reference, backend
        assert run["computed"] == len(paths) and run["failed"] == 0
    # SCIP's plans pass the exact check and are certified as they came; the cruise plans are repaired first
    assert [r["repaired"] for r in records[:4]] == [False, True, False, True]
    assert records[0]["repaired_cost"] == records[0]["relax_cost"]
    for r in records:
        if r["verdict"] == "certified":
            assert r["repaired_feasible"] and r["gap"] <= LIMITS.gap
        if r["repaired_cost"] is not None and r["bound"] is not None:
            assert r["repaired_cost"] >= r["bound"] - 1e-6
    s = summarise(records)
    assert s["n"] == len(paths) and sum(s["verdicts"].values()) == len(paths)
    assert s["verdicts"]["certified"] == reference.count("certified")


def certify_batch(*args, code="import runpy; runpy.run_module('uavjax', run_name='__main__')", **kw):
    return subprocess.Popen([sys.executable, "-c", code, "certify-batch", *args, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


# kill -9 of the parent and its workers as soon as the parent hears of the first finished
# plan, whatever the machine's speed (the batch runs in a session of its own)
KILLED_AFTER_THE_FIRST = """
import os, runpy, signal
import uavjax.app.certified as certified
certify_bundles = certified.certify_bundles
def killed_after_the_first(*a, **k):
    def progress(counts):
        if sum(counts.values()):
            os.killpg(os.getpgid(0), signal.SIGKILL)
    return certify_bundles(*a[:5], progress, *a[6:], **k)
certified.certify_bundles = killed_after_the_first
runpy.run_module('uavjax', run_name='__main__')
"""


def test_a_batch_killed_half_way_resumes_without_certifying_twice(tmp_path):
    for seed in range(8):
        p = crossing(seed, n_vehicles=3, horizon=16, n_boxes=3)
        verify.save_bundle(tmp_path / f"c{seed}.bundle.json", p, cruise(p))
    args = [str(tmp_path), "--path", "cold", "--workers", "2", "--time-limit", "30"]
    results = lambda: sorted(tmp_path.glob("*.result.json"))
    proc = certify_batch(*args, code=KILLED_AFTER_THE_FIRST)
    proc.communicate(timeout=300)
    assert proc.returncode == -signal.SIGKILL
    finished = {p: p.stat().st_mtime_ns for p in results()}
    assert 0 < len(finished) < 8
    again = certify_batch(*args)
    out, err = again.communicate(timeout=300)
    assert again.returncode in (0, 1, 2), err
    assert len(results()) == 8
    assert all(p.stat().st_mtime_ns == t for p, t in finished.items())  # not certified twice
    reused = re.search(r"reused / computed\W+(\d+) / (\d+)", out)
    assert reused and reused.groups() == (str(len(finished)), str(8 - len(finished))), out
    with open(tmp_path / "certificates.csv") as f:
        assert len(list(csv.DictReader(f))) == 8


def test_a_corrupt_bundle_is_one_failed_row_and_a_non_zero_exit(bundles, tmp_path):
    paths, reference = bundles
    for p in paths[:2]:
        (tmp_path / p.name).write_bytes(p.read_bytes())
    (tmp_path / "broken.bundle.json").write_text('{"schema_version": 1, "kind": "bundle", "problem": {}}')
    proc = certify_batch(str(tmp_path), "--workers", "2")
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 3 and "Traceback" not in err
    assert "broken.bundle.json: failed (ContractError: problem." in out.replace("\n", "")
    with open(tmp_path / "certificates.csv") as f:
        rows = {r["bundle"]: r for r in csv.DictReader(f)}
    assert rows["broken.bundle.json"]["verdict"] == "failed"
    assert [rows[p.name]["verdict"] for p in paths[:2]] == reference[:2]
    assert len(list(tmp_path.glob(f"*.{result_tag(LIMITS, 'warm')}.result.json"))) == 0  # other limits: own files
    assert len(list(tmp_path.glob("*.result.json"))) == 2  # nothing for the broken one: a rerun tries it again


def test_bad_arguments_are_one_line_and_exit_3(tmp_path):
    for args, message in [((str(tmp_path / "nowhere"),), "no such file or folder"),
                          ((str(tmp_path),), "no *.bundle.json files"),
                          ((str(tmp_path), "--workers", "-2"), "workers: must be >= 0")]:
        if message.startswith("workers"):
            verify.save_bundle(tmp_path / "x.bundle.json", out_of_reach(), cruise(out_of_reach()))
        proc = certify_batch(*args)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 3 and message in err and "Traceback" not in err, (args, err)

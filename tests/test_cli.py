"""`uavjax eval` end to end: files, resume, sweeps, and one-line errors on bad input."""

import csv
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

# the eval machinery is tested with the straight planner (no relaxation to compile)
SMALL = ["planner=straight", "n_scenarios=40", "chunk_size=16", "scenario.horizon=40", "plot_scenarios=2",
         "progress=false"]


def uavjax_eval(*args, cwd):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    return subprocess.run([sys.executable, "-m", "uavjax", "eval", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def in_process(capsys, *argv):
    """`uavjax ARGV` in this process (a new Python's imports cost seconds): its exit code
    and what it printed."""
    from types import SimpleNamespace

    from uavjax.app.cli import main

    capsys.readouterr()
    try:
        main(list(argv))
        code = 0
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    out = root / "run"
    proc = uavjax_eval(*SMALL, f"hydra.run.dir={out}", cwd=root)
    assert proc.returncode == 0, proc.stderr
    return out


def test_eval_writes_rows_summary_plot_and_chunks(run_dir):
    rows = list(csv.DictReader(open(run_dir / "scenarios.csv")))
    assert [int(r["index"]) for r in rows] == list(range(40))
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["n_scenarios"] == 40 and summary["planner"] == "straight"
    assert summary["nmac_events"] == sum(int(r["nmac"]) for r in rows)
    assert summary["uavs"] == sum(int(r["uavs"]) for r in rows)
    assert summary["timing"]["scenarios_computed"] == 48  # three chunks of 16, the last padded
    assert (run_dir / "eval.png").stat().st_size > 10_000
    assert len(list((run_dir / "chunks").glob("chunk-*.npz"))) == 3


def test_interrupted_run_resumes_from_its_chunks(run_dir):
    before = (run_dir / "scenarios.csv").read_text()
    chunks = sorted((run_dir / "chunks").glob("chunk-*.npz"))
    chunks[-1].unlink()  # as if the run had been stopped during the last chunk
    proc = uavjax_eval(*SMALL, f"hydra.run.dir={run_dir}", cwd=run_dir.parent)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["timing"]["scenarios_computed"] == 16
    assert (run_dir / "scenarios.csv").read_text() == before  # the same scenarios, the same results


@pytest.mark.parametrize(
    "override, message",
    [
        ("n_scenarioss=3", "Could not override 'n_scenarioss'"),
        ("scenario.vehicle.v_max=-3", "scenario.vehicle.v_max: must be > 0, got -3"),
        ("scenario=nope", "Could not find 'scenario/nope' (choose one of: encounter"),
        ("adsb.nacp=12", "adsb.nacp: must be an integer 1..11"),
        ("n_scenarios=0", "n_scenarios: must be >= 1"),
        ("study=nope", "study: must be one of ('ch2', 'ch3_formations', 'ch4'), got 'nope'"),
        ("planner.iterations=0", "planner.iterations: must be >= 1, got 0"),
        ("verify.sample=some", "verify.sample: must be 'all' or an integer >= 0, got 'some'"),
        ("verify.sample=-1", "verify.sample: must be 'all' or an integer >= 0, got -1"),
        ("verify.backend=slurm", "verify.backend: must be one of ('serial', 'pool', 'ray'), got 'slurm'"),
        ("verify.path=hot", "verify.path: must be one of ('warm', 'cold'), got 'hot'"),
        ("adsb=recorded", "adsb.source: recorded reports come from a recording: they need scenario=replay"),
        ("tracking.gate=1", "tracking.gate: must be a probability in [0, 1) (0: no gate), got 1"),
        ("scenario.placement=there", "scenario.placement: must be one of ('in_place', 'transplant')"),
    ],
)
def test_bad_input_is_one_line_of_error_and_exit_2(override, message, capsys):
    # in this process: `uavjax eval` checks its config before Hydra runs the job (the
    # whole command, as a process, in the next test)
    proc = in_process(capsys, "eval", override)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr


def test_bad_input_of_the_command_is_one_line_and_no_traceback(tmp_path):
    proc = uavjax_eval("scenario.vehicle.v_max=-3", cwd=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == "uavjax eval: error: scenario.vehicle.v_max: must be > 0, got -3.0", proc.stderr


@pytest.mark.parametrize("overrides, message", [
    ("scenario=uncor scenario.model_file=nope.txt", "scenario.model_file: no such file 'nope.txt'"),
    ("scenario=uncor scenario.n_intruders=[1,2]", "scenario.n_intruders: an uncorrelated encounter is one intruder"),
    ("scenario=encounter_set scenario.encounter_set=", "scenario.encounter_set: the encounter_set family needs"),
    ("scenario=encounter_set scenario.encounter_set=nowhere", "scenario.encounter_set: 'nowhere' is not a folder"),
])
def test_bad_encounter_model_input_is_one_line_of_error(overrides, message, capsys):
    proc = in_process(capsys, "eval", *overrides.split())
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr, proc.stderr


def test_encounter_model_family_reports_the_risk_ratio(tmp_path, capsys):
    # straight against itself: the reference flies the same encounters, ratio exactly 1
    proc = uavjax_eval("scenario=uncor", "planner=straight", "n_scenarios=16", "scenario.horizon=60",
                       "scenario.initial_separation_ft=[4000,800]", "plot=false", "progress=false",
                       "hydra.run.dir=run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "risk ratio" in proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["risk_ratio"] == {"value": 1.0, "low": 1.0, "high": 1.0}
    w = summary["weighted"]
    assert w["paired"] == 16 and 0 < w["p_nmac"]["value"] < 1 and w["p_induced_nmac"]["value"] == 0
    rows = list(csv.DictReader(open(tmp_path / "run/scenarios.csv")))
    assert all(float(r["weight"]) > 0 and r["straight_nmac"] == r["nmac"] for r in rows)
    assert all(abs(float(r["hmd_m"])) <= 2000 * 0.3048 and abs(float(r["vmd_m"])) <= 300 * 0.3048
               and 30 <= int(r["tca_step"]) <= 45 for r in rows)
    weights = np.array([float(r["weight"]) for r in rows])
    nmac = np.array([int(r["nmac"]) > 0 for r in rows])
    assert w["p_nmac"]["value"] == pytest.approx(weights @ nmac / weights.sum(), rel=1e-5)
    report = in_process(capsys, "report", str(tmp_path / "run"), "--no-plot")
    assert report.returncode == 0 and "1 [1, 1]" in report.stdout, report.stdout


ONE_SHORT_TRACK = ("timestamp,icao24,latitude,longitude,altitude,groundspeed,track,vertical_rate\n"
                   + "".join(f"{t},abc123,39.1,{-84.4 + t * 1e-4},1000,100,90,0\n" for t in range(30)))


@pytest.mark.parametrize("text", ["", "timestamp,icao24\n1,abc\n", ONE_SHORT_TRACK])
def test_unusable_recording_is_one_line_of_error(tmp_path, text, capsys):
    path = tmp_path / "rec.csv"
    path.write_text(text)
    # the straight planner: the default's compile (26 s) is not what is tested
    proc = in_process(capsys, "eval", "scenario=replay", "planner=straight", f"scenario.recording={path}")
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert str(path) in proc.stderr


def test_multirun_sweeps(tmp_path):
    # Hydra's basic launcher; the joblib one (README) runs the same jobs in worker
    # processes, and each worker compiles anew: 50-70 s here, too slow for the suite
    sweep = tmp_path / "sweep"
    args = ["-m", *SMALL, "seed=0,1", f"hydra.sweep.dir={sweep}"]  # SMALL's compile, from the session's cache
    proc = uavjax_eval(*args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summaries = [json.loads((sweep / str(i) / "summary.json").read_text()) for i in (0, 1)]
    assert [s["seed"] for s in summaries] == [0, 1]
    assert summaries[0]["uavs"] != summaries[1]["uavs"] or summaries[0]["nmac_events"] != summaries[1]["nmac_events"]
    assert json.loads((sweep / "0" / "status.json").read_text())["state"] == "done"
    check_report(sweep, summaries)


def test_report_figures_draw_the_risk_ratio_where_runs_have_one(tmp_path):
    import struct

    from uavjax.app.sweeps import METRICS, _figures

    nan = float("nan")
    rows = []
    for replan, ratio in (("0", 0.95), ("5", 0.09)):
        row = {"planner.replan": replan, "state": "done", "separation_p50_m": 200.0, "certified_fraction": nan}
        row.update({f"{n}_{k}": nan for n, _ in METRICS for k in ("rate", "low", "high")})
        row.update({"risk_ratio": ratio, "risk_ratio_low": ratio / 2, "risk_ratio_high": ratio * 1.5})
        row.update({f"well_clear_loss_ratio{k}": nan for k in ("", "_low", "_high")})
        rows.append(row)
    assert _figures(tmp_path, rows, ["planner.replan"]) == ["report-planner.replan.png"]
    width = struct.unpack(">I", (tmp_path / "report-planner.replan.png").read_bytes()[16:20])[0]
    assert width == 2 * 420  # two panels: the risk ratio and the separation (no rate has a value here)


def test_wilson_interval_by_hand():
    from uavjax.app.sweeps import wilson

    # 2 of 10: p = 0.2, z = 1.96: (p + z²/2n) / (1 + z²/n) = 0.28326, half-width 0.22658
    assert wilson(2, 10) == pytest.approx((0.05668, 0.50984), abs=5e-5)
    assert wilson(0, 50)[0] == 0 and wilson(0, 50)[1] == pytest.approx(3.8415 / 53.8415, abs=1e-4)  # z²/(n+z²)
    assert all(math.isnan(x) for x in wilson(0, 0))


def check_report(sweep, summaries):
    """`uavjax report` on a two-run sweep over seed, and a third run that died."""
    from uavjax.app.sweeps import wilson

    dead = sweep / "9"
    (dead / ".hydra").mkdir(parents=True)
    (dead / ".hydra" / "overrides.yaml").write_text((sweep / "0" / ".hydra" / "overrides.yaml").read_text())
    (dead / "status.json").write_text(json.dumps({"state": "running", "pid": 2**22 + 12345, "host": os.uname().nodename,
                                                  "started": 0}))
    proc = subprocess.run([sys.executable, "-m", "uavjax", "report", str(sweep)], capture_output=True, text=True,
                          timeout=300, env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    with open(sweep / "report.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["seed"], r["state"]) for r in rows] == [("0", "done"), ("1", "done"), ("0", "failed")]
    for row, s in zip(rows, summaries):
        n, k = s["n_scenarios"], s["scenarios_with_nmac"]
        assert int(row["scenarios"]) == n and float(row["nmac_rate"]) == pytest.approx(k / n, abs=1e-6)
        assert (float(row["nmac_low"]), float(row["nmac_high"])) == pytest.approx(wilson(k, n), abs=1e-6)
        assert float(row["separation_p50_m"]) == pytest.approx(s["min_horizontal_separation_m"]["median"], rel=1e-4)
        k = s["box_incursions"] + s["popup_incursions"] - s["late_popup_incursions"]
        pairs = s["uav_box_pairs"] + s["uav_popup_pairs"]
        assert pairs > 0 and float(row["box_incursion_rate"]) == pytest.approx(k / pairs, abs=1e-6)
        assert row["avoidable_nmac_rate"] == ""  # no run flew the oracle
    assert "is gone" in rows[2]["reason"]
    assert (sweep / "report-seed.png").stat().st_size > 10_000
    md = (sweep / "report.md").read_text()
    assert "![report-seed.png](report-seed.png)" in md and "failed" in md


def test_multirun_on_a_local_ray(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    sweep = tmp_path / "sweep"
    args = ["-m", "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
            "+hydra.launcher.ray.init.include_dashboard=false", *SMALL, "seed=3", f"hydra.sweep.dir={sweep}"]
    proc = uavjax_eval(*args, cwd=tmp_path)  # one job: a second is the same path, and each costs a Ray worker's start
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((sweep / "0" / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["n_scenarios"] == 40


def test_validate_names_the_bad_field_and_exits_3(tmp_path, capsys, monkeypatch):
    from test_problem import base_problem

    good = base_problem()
    bad = base_problem()
    bad["vehicles"][0]["initial_state"] = [0.0, 0.0, 50.0, 20.0, 0.0, 0.0]  # inside the no-fly box
    for name, data in (("good.json", good), ("bad.json", bad)):
        (tmp_path / name).write_text(json.dumps(data))
    monkeypatch.chdir(tmp_path)
    run = lambda *a: in_process(capsys, "validate", *a)
    ok = run("good.json")
    assert ok.returncode == 0 and "problem is valid: 2 vehicles" in ok.stdout
    proc = run("bad.json")
    assert proc.returncode == 3
    assert proc.stderr.strip() == "uavjax validate: vehicles[0].initial_state: starts inside static_boxes[0]"


def test_ctrl_c_keeps_the_finished_chunks_and_the_rerun_resumes(tmp_path):
    import glob

    # SMALL's compile, loaded from the session's cache; four chunks of 16 (each flown as one
    # group of `pipeline.OPEN_GROUP` lanes): two saved, then the interrupt, then two more
    n = 64
    args = ["eval", *SMALL, f"n_scenarios={n}", "hydra.run.dir=run"]
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    # Ctrl-C lands right after the second chunk is saved, whatever the machine's speed: the
    # run's own chunk writer sends it. A shell that starts the suite in the background hands
    # it SIGINT ignored, so the default handler is put back first.
    with_ctrl_c = ("import os, runpy, signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n"
                   "import uavjax.app.eval_job as job\n"
                   "write, saved = job.write_atomic, []\n"
                   "def write_then_interrupt(path, *a, **k):\n"
                   "    write(path, *a, **k)\n"
                   "    saved.append('chunk-' in str(path))\n"
                   "    if sum(saved) == 2: os.kill(os.getpid(), signal.SIGINT)\n"
                   "job.write_atomic = write_then_interrupt\n"
                   "runpy.run_module('uavjax', run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", with_ctrl_c, *args], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=300)
    saved = len(glob.glob(str(tmp_path / "run/chunks/chunk-*.npz")))
    assert saved == 2 and proc.returncode == 130 and "rerun with hydra.run.dir=" in " ".join(proc.stderr.split()), \
        proc.stderr
    again = subprocess.run([sys.executable, "-m", "uavjax", *args], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["timing"]["scenarios_computed"] == n - 16 * saved


def test_scenarios_without_intruders_boxes_or_popups(tmp_path):
    proc = uavjax_eval("planner=straight", "n_scenarios=8", "scenario.horizon=20", "scenario.n_intruders=[0,0]",
                       "scenario.n_boxes=[0,0]", "scenario.n_popups=[0,0]", "progress=false",
                       "hydra.run.dir=run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run/summary.json").read_text())
    assert summary["intruders"] == 0 and summary["nmac_events"] == 0
    assert summary["min_horizontal_separation_m"] is None and (tmp_path / "run/eval.png").exists()


def test_certify_exit_codes_and_certificate(tmp_path, capsys, monkeypatch):

    from test_verify import FAST, SMALL, cruise

    import verify

    plan, _ = verify.repair(SMALL, verify.solve(verify.build(SMALL), FAST).plan)
    verify.save_problem(tmp_path / "problem.json", SMALL)
    verify.save_plan(tmp_path / "plan.json", plan)
    verify.save_plan(tmp_path / "bad.json", cruise(SMALL))
    verify.save_bundle(tmp_path / "bundle.json", SMALL, plan)

    monkeypatch.chdir(tmp_path)
    certify = lambda *a: in_process(capsys, "certify", *a)

    ok = certify("plan.json", "--problem", "problem.json", "--out", "cert.json", "--write-model", "m.mps")
    assert ok.returncode == 0, ok.stderr
    assert "verdict: certified" in ok.stdout
    cert = json.loads((tmp_path / "cert.json").read_text())
    assert cert["kind"] == "certificate" and cert["verdict"] == "certified" and cert["gap"] <= 1e-4
    assert (tmp_path / "m.mps").stat().st_size > 0
    proved = certify("plan.json", "--problem", "problem.json", "--proof", "proof")
    assert proved.returncode == 0 and "proof: proof (no plan costs less than" in proved.stdout, proved.stderr

    check_proof = lambda *a: in_process(capsys, "check-proof", *a)

    valid = check_proof("proof", "--problem", "problem.json")
    assert valid.returncode == 0 and valid.stdout.startswith("VALID"), valid.stdout + valid.stderr
    manifest = json.loads((tmp_path / "proof/proof.json").read_text())
    (tmp_path / "proof/proof.json").write_text(json.dumps({**manifest, "lower_bound": manifest["upper_bound"]}))
    invalid = check_proof("proof", "--problem", "bundle.json")
    assert invalid.returncode == 1 and invalid.stdout.startswith("INVALID: proof.json.lower_bound: claims")
    assert check_proof("nowhere", "--problem", "problem.json").returncode == 3
    bundled = certify("bundle.json", "--json")
    assert bundled.returncode == 0 and json.loads(bundled.stdout)["verdict"] == "certified"
    bad = certify("bad.json", "--problem", "problem.json")
    assert bad.returncode == 1 and "static_box: vehicles[0] static_boxes[0] at step" in bad.stdout
    for args, message in [(("plan.json",), "kind: must be 'bundle'"),
                          (("plan.json", "--problem", "missing.json"), "missing.json: cannot be read"),
                          (("plan.json", "--problem", "problem.json", "--gap", "-1"), "Limits.gap"),
                          (("plan.json", "--problem", "problem.json", "--time-limit", "x"), "invalid float")]:
        r = certify(*args)
        assert r.returncode == 3 and message in r.stderr, (args, r.stderr)
        assert "Traceback" not in r.stderr


def test_relax_planner_certifies_its_plans_across_chunks_and_resumes(tmp_path):
    import verify
    from uavjax.app.certified import certify_plan

    args = ["planner=relax", "planner.step=3", "planner.lookahead=15", "planner.iterations=30", "planner.restarts=1",
            "n_scenarios=6", "chunk_size=4", "scenario.horizon=30", "scenario.airspace=[900,900,300]",
            "scenario.n_uavs=[1,2]", "scenario.n_intruders=[0,2]", "scenario.box_size=[60,150]", "verify.sample=5",
            "verify.time_limit=20", "verify.workers=2", "plot=false", "progress=false", "hydra.run.dir=run"]
    proc = uavjax_eval(*args, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    run = tmp_path / "run"
    with open(run / "scenarios.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(r["relax_cost"] and r["relax_violation"] for r in rows)
    assert [bool(r["certificate"]) for r in rows] == [True] * 5 + [False]  # 5 plans, from both chunks
    summary = json.loads((run / "summary.json").read_text())
    assert summary["planner"] == "relax" and summary["planner_settings"]["step"] == 3
    cert = summary["certification"]
    assert cert["n"] == 5 and cert["path"] == "warm" and cert["run"]["workers"] == 2
    assert sum(cert["verdicts"].values()) == 5 and cert["verdicts"]["failed"] == 0
    results = sorted((run / "certify").glob("*.result.json"))
    assert len(results) == 5 and len(list((run / "certify").glob("*.bundle.json"))) == 5
    limits = verify.Limits(time_limit=20.0, gap=1e-4)
    for path in results[:2]:  # the worker's record is what certify_plan gives here, and `uavjax certify` reads the bundle
        record = json.loads(path.read_text())
        problem, plan = verify.load_bundle(path.parent / record["bundle"])
        here = certify_plan(problem, plan, limits)
        assert record["verdict"] == here["verdict"] == rows[record["index"]]["certificate"]
        assert verify.check(problem, plan).feasible == record["relax_exact_feasible"]
        if record["repaired_feasible"]:
            assert record["repaired_cost"] >= record["bound"] - 1e-6
    stamps = [p.stat().st_mtime_ns for p in results]
    again = uavjax_eval(*args, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert [p.stat().st_mtime_ns for p in results] == stamps  # finished certificates are reused
    cert_again = json.loads((run / "summary.json").read_text())["certification"]
    assert cert_again["run"]["reused"] == 5 and cert_again["verdicts"] == cert["verdicts"]

"""The README as a newcomer meets it: short, its links and its picture exist, and every
`uavjax` line of its shell blocks is accepted as written (an eval or falsify line composes
into the typed config; any other command's arguments parse), and runs, with small sizes,
where it needs no cluster and no file the reader brings."""

import argparse
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def readme_commands() -> list[list[str]]:
    """The arguments of every `uavjax ...` line of the README's sh/bash blocks, in order
    (continuation lines joined, comments dropped)."""
    commands = []
    for block in re.findall(r"```(?:sh|bash)\n(.*?)```", README.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s#.*$", "", line).strip()
            if line.startswith("uavjax "):
                commands.append(shlex.split(line)[1:])
    return commands


COMMANDS = readme_commands()
HYDRA = ("eval", "falsify", "risk")


def test_the_readme_is_short_and_its_links_and_picture_exist():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    links = [link.split("#")[0] for link in re.findall(r"\]\(([^)\s]+)\)", text) if "://" not in link]
    assert "docs/eval.png" in links and (ROOT / "docs/eval.png").stat().st_size > 10_000
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, missing
    assert len(COMMANDS) >= 20 and {c[0] for c in COMMANDS} >= {"eval", "falsify", "certify", "certify-batch",
                                                                 "check-proof", "validate", "report", "traffic", "grid"}


def one_job(args: list[str]) -> tuple[list[str], list[str]]:
    """A sweep's first job: (its overrides, the Hydra ones apart), `-m` dropped and every
    swept value list cut to its first value."""
    job, hydra = [], []
    for a in args:
        if a in ("-m", "--multirun"):
            continue
        key, _, value = a.partition("=")
        if "," in value and not value.startswith("["):
            value = value.split(",")[0]
        a = f"{key}={value}"
        (hydra if a.lstrip("+~").startswith(("hydra.", "hydra/")) else job).append(a)
    return job, hydra


class Parsed(Exception):
    pass


@pytest.mark.parametrize("args", COMMANDS, ids=[" ".join(c) for c in COMMANDS])
def test_every_readme_line_is_accepted_as_written(args, workspace, monkeypatch):
    from uavjax.app import cli

    monkeypatch.chdir(workspace)

    if args[0] in HYDRA:
        from hydra import compose, initialize_config_dir

        from uavjax.app.config import conf_dir

        job, hydra = one_job(args[1:])
        cli._precheck(job, args[0])  # typed config: exit 2 on a bad value
        if hydra:  # the launcher and its keys exist (its plugin is installed)
            with initialize_config_dir(config_dir=conf_dir(), version_base=None):
                compose(config_name=args[0], overrides=job + hydra, return_hydra_config=True)
        return
    parse = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, *a, **k):
        parse(self, *a, **k)
        raise Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    try:
        cli.main(args)  # a command without options (validate) runs: it is quick
    except Parsed:
        pass


# What a run of the README's lines needs that is not here: a cluster, an eval run's
# folder (DATE/TIME); the studies are run by their own tests. Those lines are accepted
# above and not run here.
NEEDS = ("DATE/TIME", "ray", "submitit_slurm", "+experiment=")
# The eval and falsify lines of other planners each compile their own program (20-40 s
# here); each is run end to end by its own test (test_cli, test_closed_loop,
# test_falsify), so they are accepted above and not run again.
RUN_IN_FULL = ("planner=straight",)
# test_cli's shapes: the straight planner's compile is shared through the session's cache
SMALL = ["n_scenarios=16", "chunk_size=16", "scenario.horizon=40", "plot_scenarios=2", "progress=false"]


def runnable(args: list[str]) -> bool:
    if any(word in a for a in args for word in NEEDS):
        return False
    return args[0] not in HYDRA or any(a in RUN_IN_FULL for a in args)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A folder with the files the README's lines name: problem.json and plan.json (a
    1-UAV crossing and its plan), bundles/ and my_bundles/ (two crossings as bundles),
    map.map / map.scen (an open Moving AI map and its octile optima), and the bundled
    recording as conf/data/adsb_example.csv and my_opensky.csv."""
    import shutil

    import verify
    from verify.instances import crossing

    from uavjax.grids import maps

    tmp = tmp_path_factory.mktemp("readme")
    (tmp / "bundles").mkdir()
    for seed in (0, 1):
        problem = crossing(seed, n_vehicles=1, horizon=16, n_boxes=1)
        plan, _ = verify.repair(problem, verify.solve(verify.build(problem), verify.Limits(gap=0.0)).plan)
        verify.save_bundle(tmp / f"bundles/crossing{seed}.bundle.json", problem, plan)
    shutil.copytree(tmp / "bundles", tmp / "my_bundles")
    verify.save_problem(tmp / "problem.json", problem)
    verify.save_plan(tmp / "plan.json", plan)
    free = np.ones((12, 20), bool)
    maps.write_map(tmp / "map.map", free)
    octile = lambda dr, dc: max(dr, dc) + (np.sqrt(2) - 1) * min(dr, dc)
    maps.write_scen(tmp / "map.scen", "map.map", free, [((0, 0), (11, 19), octile(11, 19)), ((6, 2), (6, 15), 13.0)])
    (tmp / "conf/data").mkdir(parents=True)
    shutil.copyfile(ROOT / "conf/data/adsb_example.csv", tmp / "conf/data/adsb_example.csv")
    shutil.copyfile(ROOT / "conf/data/adsb_example.csv", tmp / "my_opensky.csv")
    return tmp


# Runs the lines one after another in ONE process, as `uavjax` would run each: a line
# that compiles what an earlier one did (the sweep's jobs, the first eval's) reuses it.
DRIVER = """
import json, sys, traceback
from uavjax.app.cli import main
lines, out = json.loads(sys.argv[1]), sys.argv[2]  # `uavjax eval` sets sys.argv
codes = []
for args in lines:
    try:
        main(args)
        codes.append(0)
    except SystemExit as e:
        codes.append(e.code if isinstance(e.code, int) else int(e.code is not None))
    except BaseException:
        codes.append(traceback.format_exc()[-3000:])
open(out, "w").write(json.dumps(codes))
"""


def test_the_readme_lines_run_in_order(workspace):
    import json

    lines = [args + SMALL if args[0] in HYDRA else args for args in filter(runnable, COMMANDS)]
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    proc = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(lines), "codes.json"], cwd=workspace, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    codes = json.loads((workspace / "codes.json").read_text())
    for args, code in zip(lines, codes):
        # certify's and certify-batch's 1 and 2 are verdicts (suboptimal, undecided), not errors
        assert code in ((0, 1, 2) if args[0].startswith("certify") else (0,)), (args, code, proc.stderr[-2000:])
    assert {"eval", "certify", "check-proof", "validate", "certify-batch", "report", "traffic", "grid"} <= \
        {args[0] for args in lines}
    assert (workspace / "sweep/1/summary.json").exists() and (workspace / "proof/proof.json").exists()

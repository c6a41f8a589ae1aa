"""The `uavjax` command: `uavjax eval [overrides]` (a Hydra app; `-m` sweeps),
`uavjax validate PROBLEM.json [PLAN.json]`, `uavjax certify PLAN.json --problem PROBLEM.json [--proof DIR]`,
`uavjax certify-batch DIR`, `uavjax report DIR...`, `uavjax traffic RECORDING.csv`,
`uavjax check-proof DIR --problem PROBLEM.json` and `uavjax grid plan|certify MAP`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

USAGE = """usage: uavjax COMMAND [ARGS]

commands:
  eval [OVERRIDES]   sample encounters, track intruders, plan, fly and score them
                     (Hydra overrides, e.g. n_scenarios=1024 scenario=encounter_2d;
                     -m for a sweep, --help for Hydra's help, --cfg job to print the config)
  falsify [OVERRIDES] search the encounter family for the encounters that break the
                     planner (gradients through the whole pipeline) and sample it
                     by Monte Carlo for the same time; failures.csv, a replayable
                     bundle of them, falsify.png (the eval's groups; falsify.*)
  risk [OVERRIDES]   P(NMAC) of the planner on the encounter family by adaptive
                     importance sampling, its 95 % interval and effective samples,
                     Monte Carlo beside it with importance.monte_carlo=N; summary.json,
                     risk.png; resumes (the eval's groups; importance.*)
  validate PROBLEM.json [PLAN.json]
                     check a problem (and a plan for it) against the contract; exit 0
                     when valid, 3 with one line naming the field when not
  certify PLAN.json --problem PROBLEM.json   (or certify BUNDLE.json)
                     exact feasibility and the optimality gap of a plan; exit 0
                     certified, 1 violated / infeasible / suboptimal, 2 undecided
                     within the limits, 3 bad input (certify --help for options);
                     --proof DIR also writes a VIPR proof of the bound
  certify-batch DIR|BUNDLE...
                     certify every bundle (a folder's *.bundle.json): serially, on
                     a local process pool (default) or on Ray; one result file per
                     plan as it comes, a rerun resumes; exit 0 only when every plan
                     is certified (certify-batch --help for options)
  report RUN_DIR|MULTIRUN_DIR...
                     one table of a whole sweep: a row per combination of the swept
                     overrides, rates with 95 % Wilson intervals; report.csv,
                     report.md and its figures in the first directory
  traffic RECORDING.csv [--out DIR]
                     conflict detection over a whole ADS-B recording: every pair at
                     every step, loss of separation (5 NM / 1,000 ft by default),
                     DO-365 well clear, predicted conflicts; conflicts.csv,
                     traffic.json, traffic.png (traffic --help for options)
  check-proof DIR --problem PROBLEM.json
                     re-check a proof in exact rational arithmetic, no solver:
                     VALID and the proven bounds (exit 0), or the first reason it
                     is not (exit 1); 3 bad input
  grid plan|certify MAP.map [SCEN.scen] [--start R,C --goal R,C] [--json]
                     optimal octile paths on a Moving AI map for every scenario
                     line: length, the .scen optimum, the exact certificate, time
"""


def validate(args: list[str]) -> None:
    """`uavjax validate PROBLEM.json [PLAN.json]`."""
    import verify

    if len(args) not in (1, 2):
        print("usage: uavjax validate PROBLEM.json [PLAN.json]", file=sys.stderr)
        raise SystemExit(2)
    try:
        problem = verify.load_problem(args[0])
        if len(args) == 2:
            verify.load_plan(args[1], problem)
    except verify.ContractError as e:
        print(f"uavjax validate: {e}", file=sys.stderr)
        raise SystemExit(3)
    what = "problem and plan are" if len(args) == 2 else "problem is"
    print(f"{what} valid: {len(problem.vehicles)} vehicles, {problem.horizon} steps, {problem.n_boxes} boxes")


class _Parser(argparse.ArgumentParser):
    """Usage errors exit 3 (bad input): exit 2 means "undecided" for `certify`."""

    def error(self, message):
        self.print_usage(sys.stderr)
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(3)


def certify(args: list[str]) -> None:
    """`uavjax certify PLAN.json --problem PROBLEM.json [options]` (or one bundle file)."""
    parser = _Parser(prog="uavjax certify", description="Certify a plan: exact feasibility and optimality gap.")
    parser.add_argument("plan", help="plan JSON, or a bundle JSON holding problem and plan")
    parser.add_argument("--problem", help="problem JSON (omit for a bundle)")
    parser.add_argument("--time-limit", type=float, default=60.0, help="seconds for SCIP (default 60)")
    parser.add_argument("--gap", type=float, default=1e-4, help="relative gap that counts as optimal (default 1e-4)")
    parser.add_argument("--node-limit", type=int, default=None, help="branch-and-bound nodes per SCIP run")
    parser.add_argument("--threads", type=int, default=1, help="SCIP concurrent solvers (default 1)")
    parser.add_argument("--write-model", metavar="PATH", help="also write the MILP (.mps, .lp or .cip)")
    parser.add_argument("--out", metavar="PATH", help="write the certificate JSON here")
    parser.add_argument("--json", action="store_true", help="print the certificate JSON instead of a summary")
    parser.add_argument("--verbose", action="store_true", help="show SCIP's log while it solves")
    parser.add_argument("--proof", metavar="DIR", help="also write a VIPR proof that no plan is cheaper than the "
                        "proven bound (uavjax check-proof re-checks it)")
    parser.add_argument("--proof-gap", type=float, default=1e-3, help="relative gap the proof aims for (default 1e-3)")
    a = parser.parse_args(args)
    import verify

    def bad(message):
        print(f"uavjax certify: {message}", file=sys.stderr)
        raise SystemExit(3)

    try:
        limits = verify.Limits(time_limit=a.time_limit, gap=a.gap, node_limit=a.node_limit, threads=a.threads,
                               verbose=a.verbose)
        proof_limits = verify.ProofLimits(gap=a.proof_gap, time_limit=a.time_limit)
        if a.problem is None:
            problem, plan = verify.load_bundle(a.plan)
        else:
            problem = verify.load_problem(a.problem)
            plan = verify.load_plan(a.plan, problem)
    except (verify.ContractError, ValueError) as e:
        bad(e)
    if a.write_model:
        if Path(a.write_model).suffix not in (".mps", ".lp", ".cip"):
            bad(f"--write-model: the file must end in .mps, .lp or .cip, got {a.write_model!r}")
        verify.write_model(verify.build(problem), a.write_model)
    cert = verify.certify(problem, plan, limits)
    if a.out:
        verify.write_atomic(a.out, lambda f: f.write(cert.to_json(problem).encode()))
    print(cert.to_json(problem) if a.json else cert.summary())
    if a.proof:
        best = cert.better if cert.better is not None else plan if cert.feasibility.feasible else None
        if best is None:
            print("proof: not written, no exactly feasible plan to bound", file=sys.stderr)
        else:
            proof = verify.prove(problem, best, a.proof, proof_limits)
            print(f"proof: {a.proof} (no plan costs less than {float(proof.lower_bound):.9g}; the "
                  f"{'better ' if best is not plan else ''}plan costs {float(proof.upper_bound):.9g}; proven gap "
                  f"{proof.gap:.3g}; {len(proof.parts)} part(s), {proof.nodes} nodes, {proof.seconds:.1f} s)",
                  file=sys.stderr if a.json else sys.stdout)
    raise SystemExit(cert.exit_code)


def certify_batch(args: list[str]) -> None:
    """`uavjax certify-batch DIR|BUNDLE...`: exit 0 every plan certified, else the worst
    of 1 (violated / infeasible / suboptimal), 2 (undecided), 3 (a bundle that could not
    be certified: unreadable, or its worker died twice)."""
    from .certified import PATHS
    from .workers import BACKENDS

    parser = _Parser(prog="uavjax certify-batch",
                     description="Certify every plan of a folder of bundles, serially, on a process pool or on Ray.")
    parser.add_argument("bundles", nargs="+", help="folders (their *.bundle.json files) or bundle files")
    parser.add_argument("--time-limit", type=float, default=60.0, help="seconds for SCIP per plan (default 60)")
    parser.add_argument("--gap", type=float, default=1e-4, help="relative gap that counts as optimal (default 1e-4)")
    parser.add_argument("--path", choices=PATHS, default="warm",
                        help="SCIP warm-started from the repaired plan (default) or cold")
    parser.add_argument("--backend", choices=BACKENDS, default="pool", help="where the jobs run (default pool)")
    parser.add_argument("--workers", type=int, default=0, help="processes or Ray CPUs (default 0: every CPU)")
    parser.add_argument("--ray-address", default="", help="'auto': the running Ray cluster; default: a local one")
    parser.add_argument("--no-resume", action="store_true", help="certify again even where a result file exists")
    parser.add_argument("--out", metavar="CSV", help="the table of every plan (default: certificates.csv in the "
                        "first folder)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    a = parser.parse_args(args)
    import verify

    from .certified import certify_bundles, counts_line, result_tag, summarise
    from .workers import Backend

    bundles = []
    for name in a.bundles:
        p = Path(name)
        if p.is_dir():
            bundles += sorted(p.glob("*.bundle.json"))
        elif p.is_file():
            bundles.append(p)
        else:
            parser.error(f"{name}: no such file or folder")
    if not bundles:
        parser.error(f"{' '.join(a.bundles)}: no *.bundle.json files")
    try:
        limits = verify.Limits(time_limit=a.time_limit, gap=a.gap)
        backend = Backend(a.backend, a.workers, a.ray_address)
    except ValueError as e:
        parser.error(str(e))
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    console = Console(stderr=True)
    with Progress(TextColumn("certify"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[note]}"),
                  TimeRemainingColumn(), console=console, disable=a.quiet) as bar:
        task = bar.add_task("certify", total=len(bundles), note="")
        try:
            records, run = certify_bundles(bundles, limits, a.path, backend, result_tag(limits, a.path),
                                           lambda c: bar.update(task, completed=sum(c.values()), note=counts_line(c)),
                                           resume=not a.no_resume)
        except ValueError as e:  # the backend could not start (Ray missing)
            print(f"uavjax certify-batch: {e}", file=sys.stderr)
            raise SystemExit(3)
    console = Console()  # the result on stdout; the progress was on stderr
    _print_batch(records, run, summarise(records, run), console)
    out = Path(a.out) if a.out else (bundles[0].parent / "certificates.csv")
    from ..records import write_csv

    columns = ("bundle", "verdict", "reason", "repaired_cost", "bound", "gap", "better_cost", "scip_status",
               "repair_s", "scip_s", "time_s")
    write_csv(out, [{k: r.get(k, "") for k in columns} for r in records])
    console.print(f"table: {out}")
    codes = [3 if r["verdict"] == "failed" else verify.VERDICTS[r["verdict"]] for r in records]
    raise SystemExit(max(codes))


def _print_batch(records, run, summary, console, listed: int = 20) -> None:
    from rich.table import Table

    v = summary["verdicts"]
    t = Table(title=f"uavjax certify-batch: {summary['n']} plans, {summary['path'] or '-'} SCIP on {run['backend']} "
                    f"({run['workers']} worker{'s' if run['workers'] > 1 else ''})")
    t.add_column("")
    t.add_column("plans", justify="right")
    for name, n in v.items():
        if n:
            t.add_row(name, str(n))
    t.add_row("reused / computed", f"{run['reused']} / {run['computed']}")
    if summary["median_gap"] is not None:
        t.add_row("gap median / max", f"{summary['median_gap']:.2%} / {summary['max_gap']:.2%}")
    t.add_row("wall time", f"{run['wall_s']:.1f} s")
    console.print(t)
    odd = [r for r in records if r["verdict"] != "certified"]
    for r in odd[:listed]:
        console.print(f"  {r['bundle']}: {r['verdict']}" + (f" ({r['reason']})" if r.get("reason") else ""))
    if len(odd) > listed:
        console.print(f"  ... and {len(odd) - listed} more (see the table)")


def report(args: list[str]) -> None:
    """`uavjax report RUN_DIR|MULTIRUN_DIR...`: exit 0, 3 when nothing is a run."""
    parser = _Parser(prog="uavjax report", description="One table of a whole sweep of uavjax eval runs.")
    parser.add_argument("dirs", nargs="+", help="run directories, or multirun directories holding them")
    parser.add_argument("--out", metavar="DIR", help="where report.csv, report.md and the figures go (default: the "
                        "first directory)")
    parser.add_argument("--no-plot", action="store_true", help="no figures")
    a = parser.parse_args(args)
    from .sweeps import SweepError, report_sweep

    try:
        report_sweep([Path(d) for d in a.dirs], Path(a.out) if a.out else None, plot=not a.no_plot)
    except SweepError as e:
        print(f"uavjax report: {e}", file=sys.stderr)
        raise SystemExit(3)


def traffic(args: list[str]) -> None:
    """`uavjax traffic RECORDING`: exit 0, 3 for a recording that cannot be used."""
    parser = _Parser(prog="uavjax traffic", description="Conflict detection over a whole ADS-B recording.")
    parser.add_argument("recording", help="ADS-B recording in any format of scenario=replay (docs/models.md)")
    parser.add_argument("--out", default="traffic", help="output folder (default ./traffic)")
    parser.add_argument("--horizontal-nm", type=float, default=5.0, help="horizontal minimum, NM (default 5)")
    parser.add_argument("--vertical-ft", type=float, default=1000.0, help="vertical minimum, ft (default 1000)")
    parser.add_argument("--lookahead", type=float, default=300.0, help="s ahead for predicted conflicts (300)")
    parser.add_argument("--dt", type=float, default=1.0, help="s between steps (default 1)")
    parser.add_argument("--block", type=int, default=256, help="flights per block of pairs (memory)")
    parser.add_argument("--time-block", type=float, default=1800.0, help="s of the recording at once (memory; 1800)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--no-plot", action="store_true")
    a = parser.parse_args(args)
    from ..sim.adsb import FT
    from ..sim.recording import RecordingError
    from ..sim.traffic import NM, TrafficConfig
    from .recorded import run_traffic

    try:
        cfg = TrafficConfig(a.dt, a.horizontal_nm * NM, a.vertical_ft * FT, a.lookahead, a.block, a.time_block)
        run_traffic(a.recording, Path(a.out), cfg, progress=not a.quiet, plot=not a.no_plot)
    except (RecordingError, ValueError) as e:
        print(f"uavjax traffic: {str(e).splitlines()[0]}", file=sys.stderr)
        raise SystemExit(3)


def check_proof(args: list[str]) -> None:
    """`uavjax check-proof DIR --problem PROBLEM.json`: exit 0 VALID, 1 not, 3 bad input."""
    parser = _Parser(prog="uavjax check-proof", description="Re-check a proof in exact arithmetic, with no solver.")
    parser.add_argument("directory", help="the proof directory (uavjax certify --proof DIR)")
    parser.add_argument("--problem", required=True, help="problem JSON, or a bundle JSON holding it")
    a = parser.parse_args(args)
    import verify

    if not Path(a.directory, "proof.json").is_file():
        print(f"uavjax check-proof: {a.directory}: no proof.json in this directory", file=sys.stderr)
        raise SystemExit(3)
    try:
        problem = verify.load_problem(a.problem)
    except verify.ContractError as e:
        try:
            problem, _ = verify.load_bundle(a.problem)
        except verify.ContractError:
            print(f"uavjax check-proof: {e}", file=sys.stderr)
            raise SystemExit(3) from None
    result = verify.check_proof(a.directory, problem)
    print(result.describe())
    raise SystemExit(0 if result.valid else 1)


def grid(args: list[str]) -> None:
    """`uavjax grid plan|certify MAP [SCEN]`: exit 0, 1 when a certificate fails, 3 bad input."""
    parser = _Parser(prog="uavjax grid", description="Optimal paths on a Moving AI grid map, certified exactly.")
    parser.add_argument("action", choices=("plan", "certify"))
    parser.add_argument("map", help="a Moving AI .map file")
    parser.add_argument("scen", nargs="?", help="a Moving AI .scen file (else --start and --goal)")
    parser.add_argument("--start", help="row,col")
    parser.add_argument("--goal", help="row,col")
    parser.add_argument("--moves", choices=("octile", "king"), default="octile")
    parser.add_argument("--json", action="store_true", help="print a JSON list, one record per line")
    a = parser.parse_args(args)
    import json

    from verify.grid import GridProblem

    from ..grids.maps import MapError, plan, read_map, read_scen

    def cell(text, name):
        try:
            r, c = (int(x) for x in text.split(","))
            return r, c
        except (AttributeError, ValueError):
            parser.error(f"--{name}: expected row,col, got {text!r}")

    try:
        free = read_map(a.map)
        if a.scen:
            lines = [(ln.start, ln.goal, ln.optimal) for ln in read_scen(a.scen)]
        elif a.start and a.goal:
            lines = [(cell(a.start, "start"), cell(a.goal, "goal"), None)]
        else:
            parser.error("give a .scen file, or --start and --goal")
        problems = [GridProblem(free, s, g, a.moves) for s, g, _ in lines]
    except (MapError, ValueError, OSError) as e:
        print(f"uavjax grid: {e}", file=sys.stderr)
        raise SystemExit(3)
    records, failed = [], 0
    if not a.json:
        print(f"{'line':>5} {'start':>11} {'goal':>11} {'length':>12} {'scen optimum':>13} {'certificate':>12} {'ms':>8}")
    for n, (problem, (s, g, optimum)) in enumerate(zip(problems, lines)):
        out = plan(problem, certify=a.action == "certify")
        cert = out.certificate
        verdict = "-" if cert is None else "optimal" if cert.optimal else "FAILED"
        failed += cert is not None and not cert.optimal
        record = {"line": n, "start": list(s), "goal": list(g), "length": out.length if out.path is not None else None,
                  "scen_optimal": optimum, "certificate": verdict if cert is not None else None,
                  "reason": cert.reason if cert is not None and not cert.optimal else None,
                  "plan_ms": round(1e3 * out.plan_s, 3), "certify_ms": round(1e3 * out.certify_s, 3)}
        records.append(record)
        if not a.json:
            length = f"{out.length:.6f}" if out.path is not None else "unreachable"
            scen = "" if optimum is None else f"{optimum:.6f}"
            print(f"{n:>5} {str(s):>11} {str(g):>11} {length:>12} {scen:>13} {verdict:>12} "
                  f"{1e3 * (out.plan_s + out.certify_s):>8.1f}")
    if a.json:
        print(json.dumps(records, indent=1))
    raise SystemExit(1 if failed else 0)


def _one_line(e: BaseException) -> str:
    """Hydra's and OmegaConf's multi-line errors as one line: the message, its cause, and
    the options of a config group that was not found."""
    lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
    message = lines[0]
    if e.__cause__ is not None and str(e.__cause__).strip():
        message += " " + str(e.__cause__).strip().splitlines()[0]
    if len(lines) > 1 and lines[1].startswith("Available options"):
        options = []
        for line in lines[2:]:
            if line.startswith("Config search path"):
                break
            if not line.endswith("_schema"):
                options.append(line)
        message += " (choose one of: " + ", ".join(options) + ")"
    return message


def _precheck(args: list[str], name: str = "eval") -> None:
    """Compose the config once before Hydra runs the job, so that a bad override or a
    bad value is one line of error and exit 2, not Hydra's report of a failed job."""
    if any(a in ("-m", "--multirun") or a.startswith("-") for a in args):
        return
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from .config import conf_dir, fail, register

    register()
    overrides = [a for a in args if not a.startswith(("hydra.", "hydra/", "+hydra", "~hydra"))]
    try:
        with initialize_config_dir(config_dir=conf_dir(), version_base=None):
            cfg = compose(config_name=name, overrides=overrides)
    except (HydraException, OmegaConfBaseException) as e:
        fail(_one_line(e))
    from .eval_job import build_setup

    build_setup(cfg)
    if name == "falsify":
        from .falsify_job import falsify_settings

        falsify_settings(cfg)
    if name == "risk":
        from .importance_job import importance_settings

        importance_settings(cfg)


COMMANDS = {"validate": validate, "certify": certify, "certify-batch": certify_batch, "report": report,
            "traffic": traffic, "check-proof": check_proof, "grid": grid}  # eval is Hydra's: main handles it


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        raise SystemExit(0 if argv else 2)
    command, args = argv[0], argv[1:]
    if command == "eval":
        _precheck(args)
        from .config import conf_dir
        from .eval_job import run_hydra

        run_hydra(args, conf_dir())
    elif command == "falsify":
        _precheck(args, "falsify")
        from .config import conf_dir
        from .eval_job import run_hydra
        from .falsify_job import run

        run_hydra(args, conf_dir(), "falsify", run)
    elif command == "risk":
        _precheck(args, "risk")
        from .config import conf_dir
        from .eval_job import run_hydra
        from .importance_job import run

        run_hydra(args, conf_dir(), "risk", run)
    elif command in COMMANDS:
        COMMANDS[command](args)
    else:
        print(f"uavjax: unknown command {command!r}\n\n{USAGE}", file=sys.stderr)
        raise SystemExit(2)


if __name__ == "__main__":
    main()

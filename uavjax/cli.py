"""The `uavjax` command: `uavjax eval [overrides]` (a Hydra app; `-m` sweeps) and
`uavjax validate PROBLEM.json [PLAN.json]`."""

from __future__ import annotations

import sys
from pathlib import Path

USAGE = """usage: uavjax COMMAND [ARGS]

commands:
  eval [OVERRIDES]   sample encounters, track intruders, plan, fly and score them
                     (Hydra overrides, e.g. n_scenarios=1024 scenario=encounter_2d;
                     -m for a sweep, --help for Hydra's help, --cfg job to print the config)
  validate PROBLEM.json [PLAN.json]
                     check a problem (and a plan for it) against the contract; exit 0
                     when valid, 3 with one line naming the field when not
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


def conf_dir() -> str:
    """The configuration folder: the installed package `uavjax.conf`, or conf/ beside the
    source tree when run from a checkout without installing."""
    try:
        import uavjax.conf as conf

        return str(Path(conf.__file__).parent)
    except ImportError:
        return str(Path(__file__).resolve().parents[1] / "conf")


def fail(message: str, code: int = 2):
    """One line of error and a non-zero exit: how `uavjax eval` reports bad input."""
    print(f"uavjax eval: error: {message}", file=sys.stderr)
    raise SystemExit(code)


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


def _precheck(args: list[str]) -> None:
    """Compose the config once before Hydra runs the job, so that a bad override or a
    bad value is one line of error and exit 2, not Hydra's report of a failed job."""
    if any(a in ("-m", "--multirun") or a.startswith("-") for a in args):
        return
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from .config import register

    register()
    overrides = [a for a in args if not a.startswith(("hydra.", "hydra/", "+hydra", "~hydra"))]
    try:
        with initialize_config_dir(config_dir=conf_dir(), version_base=None):
            cfg = compose(config_name="eval", overrides=overrides)
    except (HydraException, OmegaConfBaseException) as e:
        fail(_one_line(e))
    from .evaluate_job import build_setup

    build_setup(cfg)


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        raise SystemExit(0 if argv else 2)
    command, args = argv[0], argv[1:]
    if command == "eval":
        _precheck(args)
        from .evaluate_job import run_hydra

        run_hydra(args, conf_dir())
    elif command == "validate":
        validate(args)
    else:
        print(f"uavjax: unknown command {command!r}\n\n{USAGE}", file=sys.stderr)
        raise SystemExit(2)


if __name__ == "__main__":
    main()

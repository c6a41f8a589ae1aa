"""The `uavjax risk` job: P(NMAC) (or P(LoWC), `importance.failure=well_clear`) of the
planner on the encounter family by adaptive importance sampling
(`uavjax.studies.importance`), with a Monte Carlo estimate beside it when asked
(`importance.monte_carlo` scenarios). Every chunk of flown scenarios is written under
`chunks/` as it comes, so an interrupted run resumes where it stopped. At the end:
`summary.json`, `risk.png` (each cross-entropy round's level and failures; the estimate
with its 95 % interval, and Monte Carlo's) and a table.
"""

from __future__ import annotations

from pathlib import Path

from ..records import job_status, write_json_atomic


def importance_settings(cfg):
    """The frozen ImportanceConfig of a composed config; a bad value exits with one line."""
    from ..studies.importance import ImportanceConfig
    from .config import encounter_settings

    return encounter_settings(cfg, ImportanceConfig, "importance", "importance sampling needs")


def estimate_run(setup, icfg, seed: int, out_dir: Path, progress: bool = True, plot: bool = True,
                 resume: bool = True) -> dict:
    """Estimate into `out_dir` (its chunks reused where `resume`); returns the summary."""
    import jax
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..studies.importance import run_importance

    out_dir = Path(out_dir)
    chunks = out_dir / "chunks"
    if not resume:
        for old in chunks.glob("sampled-*.npz"):
            old.unlink()
    console = Console(stderr=True)
    total = icfg.rounds * icfg.per_round + icfg.samples + icfg.monte_carlo
    with Progress(TextColumn("scenarios flown"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console, disable=not progress) as bar:
        task = bar.add_task("", total=total)
        out = run_importance(setup, icfg, jax.random.key(seed), lambda n: bar.advance(task, n), chunks)
    pl = setup.planner
    summary = {"seed": seed, "planner": pl.name, "replan_s": pl.replan, **out}
    write_json_atomic(out_dir / "summary.json", summary)
    print_summary(summary, Console())
    if plot:
        risk_figure(out_dir / "risk.png", summary)
    return summary


def print_summary(s: dict, console) -> None:
    from rich.table import Table

    loop = f" (re-plan every {s['replan_s']:g} s)" if s["replan_s"] else ""
    t = Table(title=f"uavjax risk: P({s['failure']}) of planner {s['planner']}{loop}")
    t.add_column("", no_wrap=True)
    for name in ("P [95 % interval]", "failed / n", "ESS", "flown"):
        t.add_column(name, justify="right", no_wrap=True)
    row = lambda label, e, flown: t.add_row(label, f"{e['value']:.3g} [{e['low']:.3g}, {e['high']:.3g}]",
                                            f"{e['failures']} / {e['n']}", f"{e['ess']:.0f}", str(flown))
    row("importance sampling", s["estimate"], s["evaluations"])
    if "monte_carlo" in s:
        row("Monte Carlo", s["monte_carlo"], s["monte_carlo"]["n"])
    console.print(t)


def risk_figure(path: Path, s: dict) -> None:
    """Each round's level and failures, then the estimates with their 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    rounds = s["rounds"]
    if rounds:
        k = range(1, len(rounds) + 1)
        left.plot(k, [r["level"] for r in rounds], "o-", color="tab:blue")
        left.axhline(1.0, color="k", lw=0.8, ls="--")
        left.set(xlabel="cross-entropy round", ylabel="level (closest approach, cylinder units)",
                 title="the proposal's fit", xticks=list(k))
        twin = left.twinx()
        twin.bar(k, [r["failures"] for r in rounds], alpha=0.3, color="tab:red")
        twin.set_ylabel("failures in the round", color="tab:red")
        left.set_zorder(twin.get_zorder() + 1)  # the levels over the bars
        left.patch.set_visible(False)
    else:
        left.text(0.5, 0.5, "no cross-entropy round", ha="center", transform=left.transAxes)
    estimates = {"importance sampling": s["estimate"]}
    if "monte_carlo" in s:
        estimates["Monte Carlo"] = s["monte_carlo"]
    for y, (name, e) in enumerate(estimates.items()):
        right.errorbar(e["value"], y, xerr=[[e["value"] - e["low"]], [e["high"] - e["value"]]], fmt="o", capsize=4)
    right.set(yticks=range(len(estimates)), yticklabels=list(estimates), xlabel=f"P({s['failure']})",
              title="estimate and 95 % interval", ylim=(-0.5, len(estimates) - 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(cfg) -> dict:
    """The Hydra task of `uavjax risk`."""
    import logging

    from hydra.core.hydra_config import HydraConfig

    from .eval_job import build_setup

    for noisy in ("jax", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    setup = build_setup(cfg)
    icfg = importance_settings(cfg)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    with job_status(out_dir):
        return estimate_run(setup, icfg, cfg.seed, out_dir, cfg.progress, cfg.plot, cfg.resume)

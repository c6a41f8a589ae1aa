"""Thesis chapter 4: the Bayesian online grid planner on the easy / medium / hard scenarios
and their randomised variants, each window solver side by side (`uavjax eval
+experiment=ch4`): `ch4.csv`, `ch4.json`, `ch4-<scenario>.png`, `flights/`."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from verify import write_json_atomic

from ..grids.online import METHODS, GridScenario, OnlineConfig, OnlineFlight, fly_online
from ..records import computed_once, write_csv

SCENARIOS = ("easy", "medium", "hard")


def grid_scenario(name: str, seed: int | None = None) -> GridScenario:
    """easy: 5 obstacles, one known at (8, 8), four pop-ups; medium: one intruder and a pop-up
    at (13, 13); hard: two intruders and three pop-ups (thesis §4.4; the thesis's 1-based
    (x, y) = (col, row) become 0-based (row, col) here). With `seed`, every box and
    intruder moves by up to 2 cells (the randomised variants)."""
    rng = np.random.default_rng(seed)

    def jitter(*cells):
        return tuple(int(x + (rng.integers(-2, 3) if seed is not None else 0)) for x in cells)

    def box(r, c, h=2, w=2):
        r, c = jitter(r, c)
        return (r, c, r + h - 1, c + w - 1)

    def intruder(r, c, dr, dc):
        r, c = jitter(r, c)
        return ((float(r), float(c)), (float(dr), float(dc)))

    if name == "easy":
        return GridScenario("easy", obstacles=(box(7, 7),),
                            popups=(box(14, 11), box(20, 6), box(27, 15), box(33, 10)))
    if name == "medium":
        return GridScenario("medium", obstacles=(box(7, 7),), popups=(box(12, 12),),
                            intruders=(intruder(22, 19, 0.0, -1.0),))
    if name == "hard":
        return GridScenario("hard", obstacles=(box(7, 7),), popups=(box(12, 12), box(22, 5), box(30, 14)),
                            intruders=(intruder(18, 19, 0.0, -1.0), intruder(39, 2, -1.0, 0.5)))
    raise ValueError(f"grid.scenarios: each one of {SCENARIOS}, got {name!r}")


@dataclass(frozen=True)
class Chapter4Config:
    """`grid.*` of `uavjax eval +experiment=ch4`: the scenarios, how many randomised
    variants of each (variant 0 is the scenario itself), the window solvers to compare,
    and the online planner's settings."""

    scenarios: tuple[str, ...] = ("easy", "medium", "hard")
    variants: int = 3
    methods: tuple[str, ...] = ("milp", "dp", "floyd")
    online: OnlineConfig = field(default_factory=OnlineConfig)

    def __post_init__(self):
        for name in self.scenarios:
            grid_scenario(name)
        for m in self.methods:
            if m not in METHODS:
                raise ValueError(f"grid.methods: each one of {METHODS}, got {m!r}")
        if self.variants < 0:
            raise ValueError(f"grid.variants: must be >= 0, got {self.variants}")


def flight_row(f: OnlineFlight, variant: int) -> dict:
    """One flight's row of `ch4.csv`."""
    steps = len(f.path) - 1
    return {"scenario": f.scenario, "variant": variant, "method": f.method, "steps": steps, "reached": f.reached,
            "planning_s": float(np.sum(f.plan_s)), "per_step_ms": 1e3 * float(np.mean(f.plan_s)) if f.plan_s else 0.0,
            "refined_steps": int(np.sum(f.refined)), "uncertified": f.uncertified,
            "min_separation_cells": None if not math.isfinite(f.min_separation) else f.min_separation,
            "incursions": f.incursions}


def run_chapter4(study: Chapter4Config, out_dir, seed: int = 0, progress: bool = True, plot: bool = True) -> dict:
    """Fly every scenario x variant x method; one JSON per flight in flights/ (a rerun
    reuses them), `ch4.csv`, `ch4.json` (the side-by-side table), a figure per scenario."""
    out_dir = Path(out_dir)
    (out_dir / "flights").mkdir(parents=True, exist_ok=True)
    jobs = [(name, v, m) for name in study.scenarios for v in range(study.variants + 1) for m in study.methods]

    def flown(name, v, m):
        scenario = grid_scenario(name, None if v == 0 else seed * 1000 + v)
        return flight_row(fly_online(scenario, dataclasses.replace(study.online, method=m), seed + v), v)

    rows = []
    with Progress(disable=not progress, transient=True) as bar:
        task = bar.add_task("chapter-4 flights", total=len(jobs))
        for name, v, m in jobs:
            rows.append(computed_once(out_dir / "flights" / f"{name}-{v}-{m}.json", lambda: flown(name, v, m)))
            bar.advance(task)
    table = _table(study, rows)
    write_csv(out_dir / "ch4.csv", rows)
    summary = {"study": dataclasses.asdict(study), "seed": seed, "table": table}
    write_json_atomic(out_dir / "ch4.json", summary)
    _print(table)
    if plot:
        for name in study.scenarios:
            method = "dp" if "dp" in study.methods else study.methods[0]
            f = fly_online(grid_scenario(name), dataclasses.replace(study.online, method=method, certify=False), seed)
            grid_figure(out_dir / f"ch4-{name}.png", grid_scenario(name), f)
    return summary


def _table(study: Chapter4Config, rows: list[dict]) -> list[dict]:
    """Per scenario and method: variant 0's figures and the means over all variants."""
    table = []
    for name in study.scenarios:
        for m in study.methods:
            mine = [r for r in rows if r["scenario"] == name and r["method"] == m]
            base = next(r for r in mine if r["variant"] == 0)
            table.append({"scenario": name, "method": m, "steps": base["steps"],
                          "planning_s": base["planning_s"], "per_step_ms": base["per_step_ms"],
                          "variants_mean_steps": float(np.mean([r["steps"] for r in mine])),
                          "variants_mean_planning_s": float(np.mean([r["planning_s"] for r in mine])),
                          "reached": all(r["reached"] for r in mine),
                          "uncertified": sum(r["uncertified"] for r in mine),
                          "incursions": sum(r["incursions"] for r in mine),
                          "min_separation_cells": min((r["min_separation_cells"] for r in mine
                                                       if r["min_separation_cells"] is not None), default=None)})
    return table


def _print(table: list[dict]) -> None:
    t = Table(title="chapter 4: the Bayesian online grid planner (variant 0; mean over variants)")
    for col in ("scenario", "method", "steps", "planning s", "per step ms", "mean steps", "mean planning s",
                "uncertified", "min sep cells"):
        t.add_column(col, justify="right")
    for r in table:
        t.add_row(r["scenario"], r["method"], str(r["steps"]), f"{r['planning_s']:.3f}", f"{r['per_step_ms']:.2f}",
                  f"{r['variants_mean_steps']:.1f}", f"{r['variants_mean_planning_s']:.3f}", str(r["uncertified"]),
                  "-" if r["min_separation_cells"] is None else f"{r['min_separation_cells']:.0f}")
    Console().print(t)


def grid_figure(path: Path, scenario, flight) -> None:
    """One online grid flight at four instants (like the thesis's Figs 4-5 to 4-7): the
    weight map W (log colour) with its risk part W1 + W2 + W3 in red, known obstacles,
    pop-ups (dashed outlines), the true intruders, the path flown so far and the UAV."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    frames = flight.snapshots
    fig, axes = plt.subplots(1, len(frames), figsize=(3.2 * len(frames), 5.6), squeeze=False)
    for ax, fr in zip(axes[0], frames):
        w = np.where(np.isfinite(fr["weights"]), fr["weights"], np.nan)
        im = ax.imshow(np.log1p(w), origin="lower", cmap="viridis")
        risk = np.ma.masked_where(fr["risk"] <= 0, fr["risk"])  # W1 + W2 + W3, on top of the DBVF
        ax.imshow(risk, origin="lower", cmap="Reds", alpha=0.85, vmin=0, vmax=max(float(fr["risk"].max()), 1e-9))
        known = np.ma.masked_where(~fr["known"], fr["known"])
        ax.imshow(known, origin="lower", cmap="gray_r", vmin=0, vmax=1.5, alpha=0.9)
        for r0, c0, r1, c1 in scenario.popups:
            ax.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), c1 - c0 + 1, r1 - r0 + 1, fill=False, ls="--", ec="C3"))
        p = fr["path"]
        ax.plot(p[:, 1], p[:, 0], "-", color="w", lw=1.5)
        ax.plot(fr["uav"][1], fr["uav"][0], "o", color="C1", ms=6)
        for x in fr["intruders"]:
            ax.plot(x[1], x[0], "^", color="C3", ms=7)
        ax.plot(scenario.goal[1], scenario.goal[0], "*", color="w", ms=10)
        ax.set_title(f"{scenario.name}: step {fr['step']}")
        ax.set_xlim(-0.5, scenario.shape[1] - 0.5)  # intruders off the map must not move the frame
        ax.set_ylim(-0.5, scenario.shape[0] - 0.5)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.6, label="log(1 + W)")
    fig.savefig(path, dpi=110)
    plt.close(fig)

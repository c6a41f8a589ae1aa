"""`uavjax report`: one table of a whole sweep of `uavjax eval` runs.

A run is a directory Hydra made (it holds `.hydra/overrides.yaml`); a multirun directory
holds many. The swept overrides are those whose value differs between the runs; the runs
that share every swept value are pooled into one row: their scenarios added up, rates
with 95 % Wilson score intervals (Wilson 1927: it keeps its coverage at rates near 0,
where the normal approximation's interval collapses to a point), percentiles over every
scenario of the row. Runs without a summary (still running, interrupted, failed) are
listed with their state, never pooled and never dropped.
"""

from __future__ import annotations

import csv
import json
import math
import os
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..records import write_csv

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile
IGNORED = ("hydra.", "hydra/", "+hydra", "~hydra", "progress=", "plot=", "plot_scenarios=", "resume=")


class SweepError(ValueError):
    """Nothing to report: the message says what was looked at."""


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval (low, high) of a rate of k successes in n trials."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(centre - half, 0.0), min(centre + half, 1.0))


@dataclass
class Run:
    """One run directory: its overrides (key -> value, as typed), its state, and for a
    finished batch its summary and per-scenario rows."""

    path: Path
    overrides: dict
    state: str
    reason: str = ""
    summary: dict | None = None
    rows: list[dict] = field(default_factory=list)


def _overrides(path: Path) -> dict:
    from omegaconf import OmegaConf

    listed = OmegaConf.to_container(OmegaConf.load(path / ".hydra" / "overrides.yaml"))
    out = {}
    for item in listed:
        if item.startswith(IGNORED) or "=" not in item:
            continue
        key, value = item.split("=", 1)
        out[key.lstrip("+~")] = value
    return out


def _state(path: Path) -> tuple[str, str]:
    """(done | running | interrupted | failed | unknown, why)."""
    status = path / "status.json"
    if not status.exists():
        return "unknown", "no status.json (a run of an older uavjax, or it never started)"
    s = json.loads(status.read_text())
    if s["state"] == "running":
        if s.get("host") == os.uname().nodename and not _alive(s["pid"]):
            return "failed", f"its process ({s['pid']}) is gone without a word (killed?)"
        return "running", f"since {time.strftime('%Y-%m-%d %H:%M', time.localtime(s['started']))} on {s.get('host')}"
    return s["state"], s.get("reason", "")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def load_run(path: Path) -> Run:
    state, reason = _state(path)
    run = Run(path, _overrides(path), state, reason)
    summary = path / "summary.json"
    if summary.exists() and state in ("done", "unknown"):
        s = json.loads(summary.read_text())
        if "scenarios_with_nmac" not in s:
            run.state, run.reason = "other", "not an encounter batch (a study); its own files report it"
            return run
        run.state, run.summary = "done", s
        with open(path / "scenarios.csv") as f:
            run.rows = list(csv.DictReader(f))
    elif state == "done":
        run.state, run.reason = "failed", "status done but no summary.json"
    return run


def find_runs(dirs: list[Path]) -> list[Run]:
    """Every run under `dirs` (a run directory, or one that holds runs), in path order."""
    found = []
    for d in dirs:
        if not d.is_dir():
            raise SweepError(f"{d}: no such directory")
        found += sorted({p.parent for p in d.rglob(".hydra") if (p / "overrides.yaml").exists()})
    if not found:
        raise SweepError(f"{', '.join(map(str, dirs))}: no runs of uavjax eval (no .hydra/overrides.yaml)")
    return [load_run(p) for p in dict.fromkeys(found)]


def swept_keys(runs: list[Run]) -> list[str]:
    """The overrides whose values differ between runs (a key some runs lack counts)."""
    keys = sorted({k for r in runs for k in r.overrides})
    return [k for k in keys if len({r.overrides.get(k) for r in runs}) > 1]


def _floats(rows: list[dict], column: str) -> np.ndarray:
    return np.array([float(r[column]) for r in rows if r.get(column, "") != ""], dtype=float)


def pooled_row(runs: list[Run]) -> dict:
    """The figures of finished runs pooled (JSON-ready; NaN where there is nothing)."""
    s = [r.summary for r in runs]
    rows = [row for r in runs for row in r.rows]
    n = sum(x["n_scenarios"] for x in s)
    out = {"runs": len(runs), "scenarios": n}
    def rate(name, k, trials):
        low, high = wilson(k, trials)
        out.update({f"{name}_rate": k / trials if trials else math.nan, f"{name}_low": low, f"{name}_high": high})

    for name, key in (("nmac", "scenarios_with_nmac"), ("well_clear_loss", "scenarios_with_well_clear_loss")):
        rate(name, sum(x[key] for x in s), n)
    # of the UAV-box pairs (static boxes and pop-ups), less the pop-ups revealed too late
    rate("box_incursion", sum(x["box_incursions"] + x["popup_incursions"] - x.get("late_popup_incursions", 0)
                              for x in s), sum(x["uav_box_pairs"] + x["uav_popup_pairs"] for x in s))
    out["late_popup_incursions"] = sum(x.get("late_popup_incursions", 0) for x in s)
    judged = [x for x in s if "scenarios_with_avoidable_nmac" in x]  # planner.avoidable runs
    rate("avoidable_nmac", sum(x["scenarios_with_avoidable_nmac"] for x in judged),
         sum(x["n_scenarios"] for x in judged))
    sep = _floats(rows, "min_horizontal_m")
    sep = sep[np.isfinite(sep)]
    for q in (5, 50, 95):
        out[f"separation_p{q}_m"] = float(np.percentile(sep, q)) if sep.size else math.nan
    uavs = sum(x["uavs"] for x in s)
    out["arrived"] = sum(x["arrived_fraction"] * x["uavs"] for x in s) / uavs if uavs else math.nan
    run_s = sum(x.get("timing", {}).get("run_s", 0.0) for x in s)
    computed = sum(x.get("timing", {}).get("scenarios_computed", 0) for x in s)
    out["eval_ms_per_scenario"] = 1e3 * run_s / computed if computed else math.nan
    certs = [x["certification"] for x in s if x.get("certification")]
    planned = sum(c["n"] for c in certs)
    certified = sum(c["verdicts"]["certified"] for c in certs)
    low, high = wilson(certified, planned)
    out.update({"certified_plans": planned, "certified_fraction": certified / planned if planned else math.nan,
                "certified_low": low, "certified_high": high})
    gaps = _floats(rows, "certified_gap")
    out["median_gap"] = float(np.median(gaps)) if gaps.size else math.nan
    times = _floats(rows, "certify_s")
    out["median_certify_s"] = float(statistics.median(times)) if times.size else math.nan
    weighted = [row for row in rows if row.get("weight", "") != ""]  # an importance-weighted family's rows
    for name in ("risk_ratio", "well_clear_loss_ratio"):
        out.update({name: math.nan, f"{name}_low": math.nan, f"{name}_high": math.nan})
    if weighted:
        from .risk import weighted_estimates

        column = lambda k: _floats(weighted, k)
        est = weighted_estimates(column("weight"), column("nmac"), column("straight_nmac"), column("well_clear_loss"),
                                 column("straight_well_clear_loss"))
        for name in ("risk_ratio", "well_clear_loss_ratio"):
            e = est[name]
            out.update({name: _nan(e["value"]), f"{name}_low": _nan(e["low"]), f"{name}_high": _nan(e["high"])})
    return out


def _nan(x):
    return math.nan if x is None else x


RATIOS = (("risk_ratio", "risk ratio (weighted NMAC)"), ("well_clear_loss_ratio", "loss-of-well-clear ratio"))
METRICS = (("nmac", "scenarios with an NMAC"), ("avoidable_nmac", "scenarios with an NMAC the oracle avoided"),
           ("well_clear_loss", "scenarios with a loss of well clear"),
           ("box_incursion", "UAV-box pairs with an incursion"), ("certified", "plans certified"))


def report_sweep(dirs: list[Path], out: Path | None = None, plot: bool = True, console=None) -> list[dict]:
    """report.csv, report.md (and its figures) in `out` (default: the first of `dirs`), a
    table on the terminal; returns the rows (finished combinations, then the others)."""
    from rich.console import Console

    console = console or Console()
    runs = find_runs(dirs)
    out = out or dirs[0]
    out.mkdir(parents=True, exist_ok=True)
    keys = swept_keys(runs)
    groups: dict[tuple, list[Run]] = {}
    for r in runs:
        if r.state == "done":
            groups.setdefault(tuple(r.overrides.get(k, "(default)") for k in keys), []).append(r)
    rows = [{**dict(zip(keys, combo)), "state": "done", **pooled_row(members)} for combo, members in groups.items()]
    rows.sort(key=lambda row: tuple(_sort_key(row[k]) for k in keys))
    rows += [{**{k: r.overrides.get(k, "(default)") for k in keys}, "state": r.state, "reason": r.reason,
              "path": str(r.path)} for r in runs if r.state != "done"]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    write_csv(out / "report.csv", [{k: _cell(row.get(k, "")) for k in columns} for row in rows])
    figures = _figures(out, rows, keys) if plot and keys else []
    _markdown(out / "report.md", rows, keys, runs, figures)
    _print(rows, keys, console)
    console.print(f"report: {out / 'report.md'}")
    return rows


def _sort_key(value: str):
    try:
        return (0, float(value), "")
    except ValueError:
        return (1, 0.0, value)


def _cell(v):
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.6g}"
    return v


def _interval(row: dict, name: str) -> str:
    rate = row.get(f"{name}_rate" if name != "certified" else "certified_fraction", math.nan)
    if rate is None or math.isnan(rate):
        return "-"
    return f"{100 * rate:.1f} % [{100 * row[f'{name}_low']:.1f}, {100 * row[f'{name}_high']:.1f}]"


def _table_rows(rows, keys):
    """The cells of HEADER per row (a run that is not done: its state and why)."""
    for row in rows:
        if row["state"] != "done":
            yield [*(str(row[k]) for k in keys), row["state"], *["-"] * (len(HEADER) - 2), row["reason"]]
            continue
        sep = "-" if math.isnan(row["separation_p5_m"]) else \
            f"{row['separation_p5_m']:.0f} / {row['separation_p50_m']:.0f}"
        gap = "-" if math.isnan(row["median_gap"]) else f"{100 * row['median_gap']:.2f} %"
        cert_s = "-" if math.isnan(row["median_certify_s"]) else f"{row['median_certify_s']:.2f}"
        ratio = "-" if math.isnan(row["risk_ratio"]) else \
            f"{row['risk_ratio']:.3g} [{row['risk_ratio_low']:.3g}, {row['risk_ratio_high']:.3g}]"
        yield [*(str(row[k]) for k in keys), "done", str(row["scenarios"]), _interval(row, "nmac"),
               _interval(row, "avoidable_nmac"), _interval(row, "well_clear_loss"), ratio, sep,
               _interval(row, "box_incursion"), _interval(row, "certified"), gap,
               f"{row['eval_ms_per_scenario']:.2f} ms/scenario, SCIP {cert_s} s/plan"]


HEADER = ["state", "scenarios", "NMAC (95 % CI)", "avoidable NMAC (95 % CI)", "loss of well clear (95 % CI)",
          "risk ratio vs straight (95 % bootstrap)", "separation p5 / median m", "box incursions (95 % CI)",
          "certified (95 % CI)", "median gap", "time"]


def _print(rows, keys, console) -> None:
    """The table, less the columns that say nothing here (no certified plans)."""
    from rich.table import Table

    cells = list(_table_rows(rows, keys))
    shown = [i for i in range(len(keys) + len(HEADER)) if any(c[i] != "-" for c in cells)]
    t = Table(title=f"uavjax report: {len(rows)} row(s), swept: {', '.join(keys) or 'nothing'}")
    for i in shown:
        t.add_column([*keys, *HEADER][i], overflow="fold")
    for c in cells:
        t.add_row(*(c[i] for i in shown))
    console.print(t)


def _markdown(path: Path, rows, keys, runs, figures) -> None:
    lines = ["# uavjax report", "",
             f"{len(runs)} run(s); swept: {', '.join(f'`{k}`' for k in keys) or 'nothing'}. Rates are the share of "
             "scenarios (of plans, for certified; of UAV-box pairs, for box incursions, less the pop-ups revealed "
             "inside the braking distance) with 95 % Wilson score intervals; runs that share every swept "
             "value are pooled. The risk ratio (an importance-weighted family: scenario=uncor) is the weighted "
             "P(NMAC) of the planner over that of straight on the same encounters, with a 95 % percentile "
             "bootstrap interval over the pooled encounters.", "",
             "| " + " | ".join([*keys, *HEADER[:-1], "reason / time"]) + " |",
             "|" + "---|" * (len(keys) + len(HEADER))]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |" for cells in _table_rows(rows, keys)]
    lines += ["", "Runs:", ""] + [f"- `{r.path}`: {r.state}" + (f" ({r.reason})" if r.reason else "") for r in runs]
    for fig in figures:
        lines += ["", f"![{fig}]({fig})"]
    from verify import write_atomic

    write_atomic(path, lambda f: f.write(("\n".join(lines) + "\n").encode()))


def _figures(out: Path, rows, keys) -> list[str]:
    """report-KEY.png per swept key: each metric against it, one line per combination
    of the other swept keys, the intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if r["state"] == "done"]
    names = []
    for key in keys:
        others = [k for k in keys if k != key]
        values = sorted({r[key] for r in done}, key=_sort_key)
        numeric = all(_sort_key(v)[0] == 0 for v in values)
        metrics = [(name, title) for name, title in METRICS if any(not math.isnan(r[f"{name}_low"]) for r in done)]
        ratios = [(name, title) for name, title in RATIOS if any(not math.isnan(r[f"{name}_low"]) for r in done)]
        panels = len(metrics) + len(ratios) + 1
        fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.8))
        series: dict[tuple, list[dict]] = {}
        for r in done:
            series.setdefault(tuple(r[k] for k in others), []).append(r)
        for combo, members in series.items():
            members.sort(key=lambda r: _sort_key(r[key]))
            x = [float(r[key]) if numeric else values.index(r[key]) for r in members]
            label = ", ".join(f"{k}={v}" for k, v in zip(others, combo)) or None
            for ax, (name, title) in zip(axes, metrics):
                rate = np.array([r["certified_fraction" if name == "certified" else f"{name}_rate"] for r in members])
                low = np.array([r[f"{name}_low"] for r in members])
                high = np.array([r[f"{name}_high"] for r in members])
                ax.errorbar(x, 100 * rate, yerr=100 * np.array([rate - low, high - rate]), marker="o", capsize=3,
                            label=label)
                ax.set(title=title, ylabel="% (95 % Wilson interval)")
            for ax, (name, title) in zip(axes[len(metrics):], ratios):
                ratio = np.array([r[name] for r in members])
                spread = np.array([ratio - [r[f"{name}_low"] for r in members],
                                   np.array([r[f"{name}_high"] for r in members]) - ratio])
                ax.errorbar(x, ratio, yerr=spread, marker="o", capsize=3, label=label)
                ax.axhline(1.0, color="0.6", lw=0.8)
                ax.set(title=title, ylabel="planner / straight (95 % bootstrap)")
            axes[-1].plot(x, [r["separation_p50_m"] for r in members], "o-", label=label)
            axes[-1].set(title="minimum horizontal separation", ylabel="median over scenarios (m)")
        for ax in axes:
            ax.set_xlabel(key)
            if not numeric:
                ax.set_xticks(range(len(values)), values, rotation=20, fontsize=8)
        if others:
            axes[0].legend(fontsize=7)
        fig.tight_layout()
        name = f"report-{key.replace('/', '_')}.png"
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        names.append(name)
    return names

"""The `uavjax falsify` job: search the encounter family for the encounters that break the
planner (`uavjax.studies.falsify`: `falsify.method` gradient or cem), and sample it by
Monte Carlo for the same wall-clock.

Each search runs rounds of `falsify.starts` chains; after every round its confirmed
failures (context index, intruder draws, the ADS-B noise draws where the search moved
them, and for a planner with a plan a certify bundle each, for `uavjax certify`) are
written atomically under `search-<method>/` and `search-monte_carlo/`, and the chains'
state (the cross-entropy proposal's too) every `CHECKPOINT_S` s, so an interrupted run
resumes where it stopped. At the end:
`failures.csv` (one row per confirmed failure: its parameters, minimum separation,
log-prior and cause), `failures.npz` (the failures as the bundle scenario family:
`uavjax eval scenario.family=bundle scenario.bundle=…/failures.npz seed=…` replays them
exactly), `falsify.png`, `summary.json` and a table.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

import verify
from verify import write_atomic

from ..records import fingerprint, job_status, write_csv, write_json_atomic
from . import certified

CAUSES = ("tracking", "lookahead", "planner", "unavoidable", "plan_violated", "between_steps", "no_avoidance")
VIOLATED = 1e-3  # m (or m/s): a relaxed plan's violation above which it broke its own MILP


def searched(fcfg) -> str:
    """The method `falsify.method` names, as its folder and summary call it."""
    return {"gradient": "gradient", "cem": "cem", "mc": "monte_carlo"}[fcfg.method]


def _method_config(fcfg, method: str):
    """Monte Carlo and the cross-entropy method are the same loop with one evaluation per
    chain, no gradient (the cross-entropy method draws each chain from its proposal)."""
    if method == "gradient":
        return fcfg
    # one static config for both: they run one compiled program (`aimed` is the chains'
    # starts', not the program's)
    return dataclasses.replace(fcfg, method="mc", iterations=1, gradient="frozen", likelihood_weight=0.0, aim_steps=0,
                               aimed=fcfg.aimed and method == "cem")


def _leaves(tree) -> list[np.ndarray]:
    import jax

    return [np.asarray(a) for a in jax.tree_util.tree_leaves(tree)]


def _restore(template, leaves):
    import jax
    import jax.numpy as jnp

    treedef = jax.tree_util.tree_structure(template)
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(a, t.dtype) for a, t in
                                                  zip(leaves, jax.tree_util.tree_leaves(template))])


def search(setup, fcfg, method: str, seed: int, folder: Path, progress=None, resume: bool = True,
           n_worst: int = 3) -> dict:
    """Run one search (`method`: gradient, cem or monte_carlo) into `folder`; returns its record:
    the failures (flat numpy arrays, one entry per failure), the `n_worst` closest ones
    whole (scenario and flight, for the figure), the history (elapsed s, evaluations,
    failures, closest separation so far) and the timing. Chains start at context
    scenarios 0, 1, 2, ... of `seed`. Failures are saved every round; the chains' state
    at most every `CHECKPOINT_S` seconds (a resumed search redoes the rounds after it,
    with the same results). The search's time counts the evaluations, the fresh chains'
    starts and the cross-entropy refit, not the writing of the failures."""
    import jax
    import jax.numpy as jnp

    from ..studies import importance
    from ..studies.falsify import moves_noise, start_chains

    cfg = _method_config(fcfg, method)
    S, keep_noise = cfg.starts, moves_noise(cfg)
    folder.mkdir(parents=True, exist_ok=True)
    # when to stop is not what is computed: a rerun with a larger budget resumes
    identity = dataclasses.replace(cfg, budget_s=0.0, rounds=1, explain=0, explain_time_limit=1.0, monte_carlo=True)
    tag = fingerprint(setup, identity, seed, method)
    state_path = folder / f"state-{tag}.npz"
    key = jax.random.key(seed)
    cem = method == "cem"
    proposal = importance.prior(setup.scenario, cfg.defensive) if cem else None
    selection = importance.select_prior(setup.scenario, cfg.defensive) if cem else None
    t0 = time.perf_counter()
    start = lambda index: start_chains(setup, cfg, key, index,
                                       None if proposal is None else importance.boosted(setup, proposal, key, index))
    index, next_index = importance.select(setup, selection, key, 0, S)[:2] if cem else (np.arange(S), S)
    z, opt = start(jnp.asarray(index))
    if cem:  # the refit's program, compiled before the search's time starts
        draws = importance.boosted(setup, proposal, key, jnp.asarray(index))
        importance.scored(setup.scenario, proposal, draws, jnp.ones(draws.target.shape, bool))
    compile_s = time.perf_counter() - t0
    iteration, rounds, elapsed, evaluations = np.zeros(S, int), 0, 0.0, 0
    history = {"elapsed_s": [], "evaluations": [], "failures": [], "closest": []}
    worst: list[dict] = []
    if resume and state_path.exists():
        with np.load(state_path) as f:
            leaves = [f[f"leaf_{k}"] for k in range(len(f.files)) if f"leaf_{k}" in f.files]
            parts = []
            for template in (z, opt, proposal, selection):
                n = len(jax.tree_util.tree_leaves(template))
                parts.append(_restore(template, leaves[:n]))
                leaves = leaves[n:]
            z, opt, proposal, selection = parts
            index, iteration = f["index"], f["iteration"]
            next_index, rounds, elapsed, evaluations = (int(f["next_index"]), int(f["rounds"]), float(f["elapsed"]),
                                                        int(f["evaluations"]))
            history = {k: list(f[f"history_{k}"]) for k in history}
            n_worst_saved = int(f["n_worst"])
            worst = [{k[len(f"worst{j}_"):]: f[k] for k in f.files if k.startswith(f"worst{j}_")}
                     for j in range(n_worst_saved)]
    failures = [dict(np.load(p)) for p in sorted(folder.glob(f"round-{tag}-*.npz"))]
    failures = [r for r in failures if int(r["round"][0]) < rounds]  # written after the last state: redone
    n_failures = sum(len(r["index"]) for r in failures)
    saved_at = time.perf_counter()

    def done() -> bool:
        return bool((cfg.rounds and rounds >= cfg.rounds) or (cfg.budget_s and elapsed >= cfg.budget_s))

    def save_state():
        state = {"index": index, "iteration": iteration, "next_index": next_index, "rounds": rounds,
                 "elapsed": elapsed, "evaluations": evaluations, "n_worst": len(worst),
                 **{f"leaf_{k}": a for k, a in enumerate(_leaves(z) + _leaves(opt) + _leaves(proposal)
                                                         + _leaves(selection))},
                 **{f"history_{k}": np.asarray(v) for k, v in history.items()},
                 **{f"worst{j}_{k}": v for j, w in enumerate(worst) for k, v in w.items()}}
        write_atomic(state_path, lambda f: np.savez(f, **state))

    t = time.perf_counter()
    compiled = _compiled(setup, dataclasses.replace(cfg, aimed=False), S)
    compile_s += time.perf_counter() - t
    while not done():
        t = time.perf_counter()
        ev, z_next, opt_next = compiled(key, jnp.asarray(index), z, opt)
        ev = jax.device_get(ev)
        elapsed += time.perf_counter() - t
        evaluations += S
        failed = np.asarray(ev.failed)
        rows = np.flatnonzero(failed)
        if rows.size:
            record = _failure_rows(ev, rows, method, rounds, elapsed, iteration, keep_noise)
            if setup.planner.name != "straight":
                bundles = [folder / f"{method}-{tag}-{int(i):07d}.bundle.json" for i in index[rows]]
                certified.write_bundles(setup, _take(ev, rows), bundles)
                record["bundle"] = np.asarray([str(b) for b in bundles])
            write_atomic(folder / f"round-{tag}-{rounds:06d}.npz", lambda f, r=record: np.savez(f, **r))
            failures.append(record)
            n_failures += rows.size
            worst = _closest(worst + _whole(ev, rows, method), n_worst)
        t = time.perf_counter()  # writing the failures above is not the search's time; what follows is
        if cem:
            proposal, selection = _refit(setup.scenario, cfg, proposal, selection, ev)
        # a chain that failed, or spent its iterations, starts afresh at the next context
        iteration = iteration + 1
        fresh = failed | (iteration >= cfg.iterations)
        n_fresh = int(fresh.sum())
        if n_fresh:
            index = index.copy()
            if cem:
                index[fresh], next_index, _ = importance.select(setup, selection, key, next_index, n_fresh)
            else:
                index[fresh] = np.arange(next_index, next_index + n_fresh)
                next_index += n_fresh
            iteration[fresh] = 0
            z_new, opt_new = start(jnp.asarray(index))
            pick = lambda a, b: jnp.where(jnp.asarray(fresh).reshape((-1,) + (1,) * (a.ndim - 1)), b, a)
            z_next = jax.tree_util.tree_map(pick, z_next, z_new)
            opt_next = jax.tree_util.tree_map(pick, opt_next, opt_new)
        z, opt = jax.block_until_ready((z_next, opt_next))
        elapsed += time.perf_counter() - t
        rounds += 1
        best = min(float(np.min(ev.closest)), history["closest"][-1] if history["closest"] else math.inf)
        for k, v in (("elapsed_s", elapsed), ("evaluations", evaluations), ("failures", n_failures),
                     ("closest", best)):
            history[k].append(v)
        if done() or time.perf_counter() - saved_at >= CHECKPOINT_S:
            save_state()
            saved_at = time.perf_counter()
        if progress:
            progress(method, elapsed, rounds, n_failures, best)
    merged = {k: np.concatenate([r[k] for r in failures]) for k in failures[0]} if failures else {}
    return {"method": method, "failures": merged, "worst": worst, "history": history, "elapsed_s": elapsed,
            "rounds": rounds, "evaluations": evaluations, "compile_s": compile_s, "tag": tag}


CHECKPOINT_S = 10.0  # s between saves of the chains' state (failures are saved every round)


def _refit(cfg, fcfg, proposal, selection, ev):
    """The cross-entropy method's geometry proposal and context selection refit to one
    round's candidates `ev` (each chosen by `selection`, its geometry drawn from
    `proposal`), weighted by their p/q. The proposal's own intruder count is not used: a
    candidate is a context of the family with its counts as drawn (it replays as a bundle)."""
    from ..studies import importance

    active = ev.scenario.intruder_active
    uavs, intruders = np.sum(ev.scenario.uav_active, -1), np.sum(active, -1)
    # aimed candidates' misses are not the proposal's draws: their weights then only rank
    # the elite, which is all a search needs (an estimate of P would need them exact)
    z, shapes, log_w = importance.scored(cfg, proposal, ev.draws, active)
    log_w = np.asarray(log_w, np.float64) - importance.selection_log_ratio(cfg, selection, uavs, intruders)
    score = np.where(ev.failed, np.minimum(ev.closest, 1.0), ev.closest)
    fitted, level = importance.refit(cfg, proposal, z, shapes, ev.intruder, intruders, score, log_w, 1.0, fcfg.elite,
                                     fcfg.smoothing)
    elite = np.where(score <= level, np.exp(log_w - np.max(log_w)), 0.0)
    return (dataclasses.replace(fitted, count=proposal.count),
            importance.refit_selection(cfg, selection, uavs, intruders, elite, fcfg.smoothing))


@lru_cache(maxsize=8)
def _compiled(setup, cfg, n: int):
    """`search_step` for n chains, compiled ahead of time (so that its compile is timed
    apart from the search) once per process."""
    import jax
    import jax.numpy as jnp

    from ..studies.falsify import search_step, start_chains

    key, index = jax.random.key(0), jnp.arange(n)
    z, opt = jax.eval_shape(lambda: start_chains(setup, cfg, key, index))
    return search_step.lower(setup, cfg, key, index, z, opt).compile()


def _take(ev, rows):
    """(scenario, flight, planned) of the given chains, numpy, batched."""
    import jax

    return jax.tree_util.tree_map(lambda a: np.asarray(a)[rows], (ev.scenario, ev.flight, ev.planned))


SCALARS = ("closest", "horizontal", "vertical", "min_horizontal", "at_step", "uav", "intruder", "log_prior",
           "outside", "beyond", "violation", "objective")


def _failure_rows(ev, rows, method: str, round_: int, elapsed: float, iteration, keep_noise: bool) -> dict:
    """The failing chains of one round as flat arrays: what failures.csv and failures.npz
    hold (draw_: the intruders' draws; report_noise when the search moved it)."""
    out = {k: np.asarray(getattr(ev, k))[rows] for k in SCALARS}
    out.update({f"draw_{k}": np.asarray(v)[rows] for k, v in vars(ev.draws).items()})
    if keep_noise:
        out["report_noise"] = np.asarray(ev.scenario.report_noise)[rows]
    out["index"] = np.asarray(ev.scenario.index)[rows]
    out["iteration"] = np.asarray(iteration)[rows]
    out["round"] = np.full(len(rows), round_)
    out["found_s"] = np.full(len(rows), elapsed)
    out["method"] = np.asarray([method] * len(rows))
    return out


def _whole(ev, rows, method: str) -> list[dict]:
    """The failing chains whole, for the figure: s_ the scenario's fields, f_states the flight."""
    scenario, flight, _ = _take(ev, rows)
    fields = {k: v for k, v in vars(scenario).items() if v is not None and k != "report_noise"}
    return [{**{f"s_{k}": v[j] for k, v in fields.items()}, "f_states": flight.states[j],
             **{k: np.asarray(getattr(ev, k))[rows[j]] for k in SCALARS}, "method": np.asarray(method)}
            for j in range(len(rows))]


def _closest(records: list[dict], n: int) -> list[dict]:
    return sorted(records, key=lambda r: float(r["closest"]))[:n]


def cause_of(row: dict, setup) -> tuple[str, str]:
    """The cause of one failure from what the pipeline knew (SCIP not asked): tracking,
    lookahead, plan_violated (SCIP decides: planner or unavoidable), between_steps, or
    no_avoidance (planner=straight); and a sentence."""
    pl, dt = setup.planner, setup.scenario.dt
    when = f"at {int(row['at_step']) * dt:g} s, intruder {int(row['intruder'])}"
    if pl.name == "straight":
        return "no_avoidance", f"{when}: planner=straight flies the straight line and avoids nothing"
    if row["beyond"]:
        return "lookahead", f"{when}: the approach came past the plan's {pl.lookahead:g}-s look-ahead"
    if row["outside"]:
        return "tracking", f"{when}: the true intruder was outside the predicted box the plan avoided (or untracked)"
    if row["violation"] > VIOLATED:
        return "plan_violated", f"{when}: the plan broke its own MILP by {float(row['violation']):.3g} m"
    return "between_steps", (f"{when}: the intruder was inside its box and the plan kept out of every box at every "
                             f"plan step ({pl.step * dt:g} s): the approach fell between plan steps")


def decide(bundle: Path, time_limit: float) -> tuple[str, str]:
    """Whether the MILP of a failure's bundle (the boxes its plan avoided) is infeasible
    (unavoidable) or has a plan (planner), by SCIP within `time_limit` s; written beside
    the bundle, so a rerun asks SCIP once. `verify.check` says where the plan broke it."""
    path = bundle.with_suffix(".cause.json")
    if path.exists():
        r = json.loads(path.read_text())
        return r["cause"], r["detail"]
    problem, plan = verify.load_bundle(bundle)
    where = "; ".join(v.describe() for v in verify.check(problem, plan).violations[:3])
    solution = verify.solve(verify.build(problem), verify.Limits(time_limit=time_limit, gap=0.5))  # any plan will do
    if solution.status == "infeasible":
        cause, detail = "unavoidable", f"no plan avoids the boxes the planner had ({solution.reason}); plan: {where}"
    elif solution.plan is not None:
        cause, detail = "planner", f"a plan that avoids every box exists (SCIP); the planner's broke {where}"
    else:
        cause, detail = "plan_violated", f"SCIP undecided in {time_limit:g} s ({solution.status}); plan: {where}"
    write_json_atomic(path, {"cause": cause, "detail": detail})
    return cause, detail


def explain(setup, rows: list[dict], fcfg) -> None:
    """Set each failure's `cause` and `detail`; SCIP decides the `explain` worst (smallest
    separation) whose plan broke its own MILP."""
    for r in rows:
        r["cause"], r["detail"] = cause_of(r, setup)
    asked = [r for r in sorted(rows, key=lambda r: r["closest"]) if r["cause"] == "plan_violated"][: fcfg.explain]
    for r in asked:
        r["cause"], r["detail"] = decide(Path(r["bundle"]), fcfg.explain_time_limit)


def _rows(found: dict) -> list[dict]:
    """A search's failures as one dict per failure (numpy scalars and arrays)."""
    n = len(found.get("index", ()))
    return [{k: v[j] for k, v in found.items()} for j in range(n)]


def _csv_row(r: dict, setup, n: int) -> dict:
    """One line of failures.csv: the failure, its row in failures.npz, and the draws of the
    intruder of its closest approach."""
    i, t = int(r["intruder"]), int(r["at_step"])
    return {"bundle_row": n, "method": str(r["method"]), "scenario": int(r["index"]),
            "found_s": round(float(r["found_s"]), 3), "iteration": int(r["iteration"]),
            "closest": round(float(r["closest"]), 4), "horizontal_m": round(float(r["horizontal"]), 2),
            "vertical_m": round(float(r["vertical"]), 2), "min_horizontal_m": float(r["min_horizontal"]), "time_s": t * setup.scenario.dt, "uav": int(r["uav"]),
            "intruder": i, "log_prior": round(float(r["log_prior"]), 3), "cause": r["cause"], "detail": r["detail"],
            "motion": ("straight", "turning", "accelerating")[int(r["draw_motion"][i])],
            "anchor_time_s": round(float(r["draw_anchor_time"][i]), 3),
            **{f"miss_{a}_m": round(float(m), 2) for a, m in zip("xyz", r["draw_miss"][i])},
            "speed_ms": round(float(r["draw_speed"][i]), 3),
            "heading_deg": round(float(np.degrees(r["draw_heading"][i]) % 360), 3),
            "turn_rate_deg_s": round(float(np.degrees(r["draw_turn_rate"][i])), 4),
            "accel_ms2": round(float(r["draw_accel"][i]), 4), "climb_ms": round(float(r["draw_climb"][i]), 3),
            "certify_bundle": str(r.get("bundle", ""))}


def write_bundle(path: Path, rows: list[dict], seed: int) -> None:
    """The failures as a bundle scenario family (`scenario.read_bundle`), in `rows` order."""
    data = {"seed": np.asarray(seed), "index": np.asarray([r["index"] for r in rows])}
    for k in rows[0]:
        if k.startswith("draw_") or k == "report_noise":
            data[k] = np.stack([r[k] for r in rows])
    if "report_noise" in data and len({"report_noise" in r for r in rows}) > 1:
        raise ValueError("write_bundle: some failures carry their ADS-B noise and some do not")
    write_atomic(path, lambda f: np.savez(f, **data))


def _fill_noise(setup, seed: int, rows: list[dict]) -> None:
    """Give every row without its own ADS-B noise draws the run's (those it was flown with)."""
    import jax

    from ..studies.falsify import context

    key = jax.random.key(seed)
    noise_of = jax.jit(lambda i: context(setup, key, i)[2])
    for r in rows:
        if "report_noise" not in r:
            r["report_noise"] = np.asarray(noise_of(int(r["index"])))


def falsify(setup, fcfg, seed: int, out_dir: Path, progress: bool = True, plot: bool = True,
            resume: bool = True, replay: str = "") -> dict:
    """The search `falsify.method` names and (falsify.monte_carlo) Monte Carlo for the same
    wall-clock, into `out_dir`; returns the summary. `replay`: the overrides that select
    this run's scenario, planner and models, for the replay command the summary prints."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    methods = [searched(fcfg)] + (["monte_carlo"] if fcfg.monte_carlo and fcfg.method != "mc" else [])
    results = {}
    total = fcfg.budget_s or fcfg.rounds
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[note]}"),
                      TimeElapsedColumn(), console=console, disable=not progress) as bar:
            tasks = {m: bar.add_task(m.replace("_", " "), total=total, note="") for m in methods}

            def show(method, elapsed, rounds, failures, best):
                bar.update(tasks[method], completed=elapsed if fcfg.budget_s else rounds,
                           note=f"{failures} failures, closest {best:.3f} of the cylinder, {rounds} rounds")

            for m in methods:
                results[m] = search(setup, fcfg, m, seed, out_dir / f"search-{m}", show, resume)
    except KeyboardInterrupt:
        console.print(f"interrupted: every finished round is saved under {out_dir}; rerun with "
                      f"hydra.run.dir={out_dir} to resume")
        raise SystemExit(130)
    rows = [r for m in methods for r in _rows(results[m]["failures"])]
    explain(setup, rows, fcfg)
    if any("report_noise" in r for r in rows):  # Monte Carlo's rows: the run's own draws, made explicit
        _fill_noise(setup, seed, rows)
    if rows:
        write_bundle(out_dir / "failures.npz", rows, seed)
        write_csv(out_dir / "failures.csv", [_csv_row(r, setup, n) for n, r in enumerate(rows)])
    summary = summarise(setup, fcfg, seed, results, rows, out_dir, replay)
    write_json_atomic(out_dir / "summary.json", summary)
    if plot:
        from .plots import falsify_figure

        causes = {(str(r["method"]), int(r["index"])): r["cause"] for r in rows}
        distinct = {}  # one panel per encounter: both methods find a context that fails at its own draws
        for w in _closest([w for res in results.values() for w in res["worst"]], 6):
            distinct.setdefault(int(w["s_index"]), w)
        worst = list(distinct.values())[:3]
        for w in worst:
            w["cause"] = causes.get((str(w["method"]), int(w["s_index"])), "")
        falsify_figure(out_dir / "falsify.png", setup, worst, results)
    print_summary(summary, Console())
    return summary


def summarise(setup, fcfg, seed, results: dict, rows: list[dict], out_dir: Path, replay: str) -> dict:
    """Per method: failures, failures per minute, evaluations, the best log-prior and the
    closest separation, the causes; the ratio of the searched method's rate to Monte
    Carlo's; the replay command."""
    per = {}
    for m, res in results.items():
        mine = [r for r in rows if str(r["method"]) == m]
        minutes = res["elapsed_s"] / 60
        per[m] = {"failures": len(mine), "per_min": len(mine) / minutes if minutes > 0 else None,
                  "evaluations": res["evaluations"], "rounds": res["rounds"], "elapsed_s": res["elapsed_s"],
                  "compile_s": res["compile_s"],
                  "best_log_prior": max((float(r["log_prior"]) for r in mine), default=None),
                  "closest": min(res["history"]["closest"], default=None),
                  "causes": {c: sum(r["cause"] == c for r in mine) for c in CAUSES if any(r["cause"] == c for r in mine)}}
    ours, mc = per.get(searched(fcfg)) if fcfg.method != "mc" else None, per.get("monte_carlo")
    ratio = None
    if ours and mc and ours["per_min"] is not None and mc["per_min"]:
        ratio = ours["per_min"] / mc["per_min"]
    command = (f"uavjax eval scenario.family=bundle scenario.bundle={out_dir / 'failures.npz'} "
               f"n_scenarios={len(rows)} seed={seed} {replay}".strip()) if rows else None
    return {"planner": setup.planner.name, "replan_s": setup.planner.replan, "failure": fcfg.failure,
            "method": searched(fcfg), "gradient": fcfg.gradient, "seed": seed, "starts": fcfg.starts,
            "iterations": fcfg.iterations, "budget_s": fcfg.budget_s, "methods": per, "ratio": ratio, "replay": command,
            "settings": dataclasses.asdict(fcfg)}


def print_summary(s: dict, console) -> None:
    from rich.table import Table

    t = Table(title=f"uavjax falsify: {s['failure']} against planner {s['planner']}"
                    + (f" (re-plan every {s['replan_s']:g} s)" if s["replan_s"] else " (open loop)"))
    t.add_column("")
    for m in s["methods"]:
        t.add_column(m.replace("_", " "), justify="right")
    cols = list(s["methods"].values())
    fmt = lambda x, f: "-" if x is None else format(x, f)
    t.add_row("confirmed failures (distinct encounters)", *[str(c["failures"]) for c in cols])
    t.add_row("  per minute", *[fmt(c["per_min"], ".1f") for c in cols])
    t.add_row("encounters evaluated", *[str(c["evaluations"]) for c in cols])
    t.add_row("search time / compile (s)", *[f"{c['elapsed_s']:.0f} / {c['compile_s']:.0f}" for c in cols])
    t.add_row("closest (cylinder units)", *[fmt(c["closest"], ".3f") for c in cols])
    t.add_row("most likely failure: log-prior", *[fmt(c["best_log_prior"], ".1f") for c in cols])
    for cause in CAUSES:
        if any(cause in c["causes"] for c in cols):
            t.add_row(f"  cause: {cause}", *[str(c["causes"].get(cause, 0)) for c in cols])
    console.print(t)
    if s["ratio"] is not None:
        name = {"gradient": "the gradient search", "cem": "the cross-entropy method"}[s["method"]]
        name += ", its candidates aimed," if s["settings"]["aimed"] else ""
        console.print(f"{name} finds {s['ratio']:.2f}x the failures per minute of Monte Carlo")
    if s["replay"]:
        console.print(f"replay: {s['replay']}")


def run(cfg) -> dict:
    """The Hydra task of `uavjax falsify`."""
    import logging

    from hydra.core.hydra_config import HydraConfig

    from .eval_job import build_setup

    for noisy in ("jax", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    setup = build_setup(cfg)
    fcfg = falsify_settings(cfg)
    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    groups = ("scenario", "planner", "adsb", "tracking", "safety")
    replay = " ".join(o for o in hc.overrides.task if o.lstrip("+~").split("=")[0].split(".")[0] in groups)
    if setup.planner.replan and not any(o.startswith("planner.replan") for o in hc.overrides.task):
        replay = f"planner.replan={setup.planner.replan:g} {replay}".strip()  # falsify.yaml's default, not eval's
    with job_status(out_dir):
        return falsify(setup, fcfg, cfg.seed, out_dir, cfg.progress, cfg.plot, cfg.resume, replay)


def falsify_settings(cfg):
    """The frozen FalsifyConfig of a composed config; a bad value exits with one line."""
    from ..studies.falsify import FalsifyConfig
    from .config import encounter_settings, fail

    fcfg = encounter_settings(cfg, FalsifyConfig, "falsify", "falsify searches")
    if fcfg.gradient == "full" and cfg.planner.name == "choice":
        fail("falsify.gradient: 'full' cannot differentiate planner=choice (its LPs are solved only where "
             "needed, in a while_loop, which has no reverse-mode derivative); use falsify.gradient=frozen")
    return fcfg

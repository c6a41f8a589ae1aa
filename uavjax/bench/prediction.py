"""Intruder prediction 10 s and 30 s ahead: constant velocity, the turn-window forecast,
the last report extrapolated and the IMM, on the same reports.

Per family (the default encounter family with the default ADS-B model, the same with
`adsb=degraded`, and with `--recording` a recording in place and transplanted, with
model and recorded reports), the scenarios of `uavjax eval` (seed 0, the same streams)
are tracked by each tracker and scored as the eval scores them (`safety.predictions`:
from every step of an established track, against the truth the look-ahead later); the
RMSE here pools every scored point of the run. For the IMM and CV it also gives the
fraction of true positions inside the predicted 2σ box (every axis) and the box's
median width (horizontal, 4σ). Last line: ratio=<the smallest over the synthetic cells
of (best other RMSE / IMM's)> cells=… imm_10s=… imm_30s=… (the default family's).

    python -m uavjax.bench.prediction [--n 1024] [--chunk 256] [--recording FILE.csv] [--plot FILE.png]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

PREDICTORS = ("cv", "turn", "last", "imm")


def family_setups(recording: str | None):
    """(name, Setup, synthetic) for every family the bench scores."""
    from omegaconf import OmegaConf

    from uavjax.app.config import conf_dir, to_static
    from uavjax.sim.adsb import AdsbConfig
    from uavjax.sim.scenario import ScenarioConfig
    from uavjax.sim.setup import Setup

    def load(group, name, cls):
        node = OmegaConf.load(f"{conf_dir()}/{group}/{name}.yaml")
        node.pop("defaults", None)
        return to_static(cls, node)

    out = [("encounter", Setup(), True), ("degraded", Setup(adsb=load("adsb", "degraded", AdsbConfig)), True)]
    if recording:
        replay = dataclasses.replace(load("scenario", "replay", ScenarioConfig), recording=recording)
        for placement in ("in_place", "transplant"):
            scen = dataclasses.replace(replay, placement=placement)
            out.append((f"{placement}_model", Setup(scenario=scen), False))
            out.append((f"{placement}_recorded", Setup(scenario=scen, adsb=load("adsb", "recorded", AdsbConfig)), False))
    return out


def score_chunk(setup, trackers, key, start, n: int):
    """Per predictor and look-ahead: (Σ squared error, points, inside 2σ, 4σ widths)."""
    import jax
    import jax.numpy as jnp

    from uavjax.plan.pipeline import reports_of
    from uavjax.sim import imm
    from uavjax.sim.scenario import sample_one
    from uavjax.sim.safety import predictions
    from uavjax.sim.tracking import track

    cfg = setup.scenario

    def one(index):
        k_scenario, _ = jax.random.split(key)
        scenario = sample_one(k_scenario, cfg, index)
        reports = reports_of(setup, scenario, key, scenario.index)
        truth_at = reports.received if setup.adsb.source == "recorded" else jnp.ones(reports.received.shape, bool)
        out = {}
        for name, tracker in trackers.items():
            model = dataclasses.replace(setup, tracking=tracker).axis_model()
            est = track(tracker, model, reports.pos, reports.vel, reports.received)
            for horizon in setup.safety.lookahead:
                args = (model, est, scenario, reports, truth_at, cfg.dim, cfg.dt, horizon, tracker.established_after)
                steps = int(round(horizon / cfg.dt))
                got = predictions(*args, tracker.turn_steps(cfg.dt))
                if got is None:
                    continue
                ok, predicted, extrapolated, truth = got
                sigma = (imm.ahead(model, est, steps)[1] if tracker.model == "imm" else cv_sigma(model, est, steps))
                sigma = sigma[: ok.shape[0]]
                width = 4 * jnp.max(sigma[..., :2], -1)
                kinds = {name: predicted}
                if name == "cv":
                    kinds = {"cv": predictions(*args, 0)[1], "turn": predicted, "last": extrapolated}
                for kind, p in kinds.items():
                    err2 = jnp.sum((p - truth) ** 2, -1)
                    boxed = kind in ("cv", "imm")  # the predictions whose own σ is the box
                    inside = jnp.all(jnp.abs(p - truth) <= 2 * sigma, -1)
                    out[(kind, horizon)] = (jnp.sum(jnp.where(ok, err2, 0.0)), jnp.sum(ok),
                                            jnp.sum(ok & inside) if boxed else 0,
                                            jnp.where(ok, width, jnp.nan) if boxed else 0.0)
        return out

    return jax.vmap(one)(start + jnp.arange(n))


def cv_sigma(model, est, steps: int):
    """The constant-velocity prediction's position σ `steps` ahead, per axis (T, ..., d) m:
    row 0 of F^n P F^nᵀ + Q(n) for white acceleration, in closed form."""
    import jax.numpy as jnp

    tau = steps * model.dt
    c = est.cov
    q = model.Q[:, 1, 1] / model.dt  # the density q: Q[1, 1] = q dt
    return jnp.sqrt(c[..., 0, 0] + 2 * tau * c[..., 0, 1] + tau**2 * c[..., 1, 1] + q * tau**3 / 3)


def plot(path: str, table: dict) -> None:
    """Bars of RMSE per predictor, one group per (family, look-ahead), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cells = list(table)
    fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(cells)), 4))
    x, width = np.arange(len(cells)), 0.8 / len(PREDICTORS)
    labels = {"cv": "constant velocity", "turn": "turn window", "last": "last report", "imm": "IMM"}
    for k, name in enumerate(PREDICTORS):
        ax.bar(x + (k - 1.5) * width, [table[c][name] for c in cells], width, label=labels[name])
    ax.set_xticks(x, [f"{f}\n{h:.0f} s" for f, h in cells], fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("prediction RMSE (m)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1024, help="scenarios per family")
    parser.add_argument("--chunk", type=int, default=256)
    parser.add_argument("--recording", default=None, help="a recorded track file (CSV) for the replay cells")
    parser.add_argument("--plot", default=None, help="write the RMSE per family and look-ahead as a bar chart")
    args = parser.parse_args(argv)

    import jax
    import numpy as np
    from rich.progress import Progress

    from uavjax.sim.tracking import TrackerConfig

    trackers = {"cv": TrackerConfig(), "imm": TrackerConfig(model="imm")}
    key, chunk = jax.random.key(0), min(args.chunk, args.n)
    families = family_setups(args.recording)
    rows, t0 = {}, time.perf_counter()
    with Progress(transient=True) as bar:
        task = bar.add_task("prediction", total=len(families) * args.n)
        for family, setup, synthetic in families:
            fn = jax.jit(lambda start, setup=setup: score_chunk(setup, trackers, key, start, chunk))
            acc = {}
            for start in range(0, args.n, chunk):
                got = jax.tree_util.tree_map(np.asarray, fn(start))
                take = min(chunk, args.n - start)
                for cell, (err2, count, inside, width) in got.items():
                    a = acc.setdefault(cell, [0.0, 0, 0, []])
                    a[0] += float(err2[:take].sum())
                    a[1] += int(count[:take].sum())
                    a[2] += int(np.sum(inside[:take]))
                    if np.ndim(width) > 1:
                        a[3].append(width[:take][np.isfinite(width[:take])])
                bar.advance(task, take)
            rows[family] = (synthetic, acc)
    elapsed = time.perf_counter() - t0

    table = {}
    print(f"backend={jax.default_backend()} n={args.n} per family; RMSE m pooled over every scored point "
          f"(2σ box coverage, median 4σ width m)")
    worst, cells = np.inf, 0
    for family, (synthetic, acc) in rows.items():
        for horizon in (10.0, 30.0):
            if ("imm", horizon) not in acc:
                continue
            rmse = {k: np.sqrt(acc[(k, horizon)][0] / max(acc[(k, horizon)][1], 1)) for k in PREDICTORS}
            table[(family, horizon)] = rmse
            cover = {k: (acc[(k, horizon)][2] / max(acc[(k, horizon)][1], 1),
                         float(np.median(np.concatenate(acc[(k, horizon)][3])))) for k in ("cv", "imm")}
            line = " ".join(f"{k}={rmse[k]:.1f}" for k in PREDICTORS)
            print(f"{family:>20s} {horizon:>4.0f} s: {line}  coverage cv={cover['cv'][0]:.3f} "
                  f"(width {cover['cv'][1]:.0f}) imm={cover['imm'][0]:.3f} (width {cover['imm'][1]:.0f}) "
                  f"points={acc[('imm', horizon)][1]}")
            if synthetic:
                best_other = min(rmse[k] for k in PREDICTORS if k != "imm")
                worst, cells = min(worst, best_other / rmse["imm"]), cells + 1
    enc = rows["encounter"][1]
    imm = {h: np.sqrt(enc[("imm", h)][0] / max(enc[("imm", h)][1], 1)) for h in (10.0, 30.0)}
    print(f"({elapsed:.0f} s)")
    if args.plot:
        plot(args.plot, table)
    print(f"ratio={worst:.3f} cells={cells} imm_10s={imm[10.0]:.1f} imm_30s={imm[30.0]:.1f} "
          f"imm_coverage_10s={enc[('imm', 10.0)][2] / enc[('imm', 10.0)][1]:.3f} "
          f"imm_coverage_30s={enc[('imm', 30.0)][2] / enc[('imm', 30.0)][1]:.3f} n={args.n}")


if __name__ == "__main__":
    main()

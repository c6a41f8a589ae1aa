"""Figures: a few scenarios seen from above, and the distribution of minimum separation;
the certified plans; the failures `uavjax falsify` found."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def eval_figure(path: Path, sample: dict, results: dict, setup) -> None:
    """Top views of the kept scenarios (UAV paths, true intruder tracks, no-fly boxes,
    pop-ups) and a histogram of each scenario's minimum horizontal separation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_keep = sample["f_states"].shape[0]
    n_panels = n_keep + 1
    cols = min(n_panels, 3)
    rows = -(-n_panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4.6 * rows), squeeze=False)
    axes = axes.ravel()
    for i in range(n_keep):
        _top_view(axes[i], {k[2:]: v[i] for k, v in sample.items() if k.startswith("s_")}, sample["f_states"][i],
                  setup.scenario.airspace)
        axes[i].set_title(f"scenario {sample['s_index'][i]} (blue: UAVs, red: intruders)", fontsize=9)
    ax = axes[n_keep]
    minimum = np.min(results["m_min_horizontal"], axis=(1, 2), initial=np.inf)
    minimum = minimum[np.isfinite(minimum)]
    if minimum.size:
        bins = np.logspace(np.log10(max(minimum.min(), 1.0)), np.log10(minimum.max() + 1), 40)
        ax.hist(minimum, bins=bins, color="tab:blue")
        ax.set_xscale("log")
    ax.axvline(setup.safety.nmac_horizontal, color="tab:red", ls="--", label="NMAC 500 ft")
    ax.axvline(setup.safety.well_clear_horizontal, color="tab:orange", ls="--", label="well clear 4,000 ft")
    ax.set_xlabel("minimum horizontal separation UAV-intruder per scenario (m)")
    ax.set_ylabel("scenarios")
    ax.legend(fontsize=8)
    for ax in axes[n_panels:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _top_view(ax, s: dict, states, airspace) -> None:
    """ONE scenario from above: static boxes (grey), pop-ups (dashed, with their reveal
    step), the true intruder tracks (red), the UAVs' flown paths (blue) and goals (x).
    s: the Scenario's fields (numpy, no batch axis); states: (C, T+1, 2d) the flight."""
    from matplotlib.patches import Rectangle

    half = np.asarray(airspace[:2]) / 2
    for lo, hi, on in zip(s["box_lo"], s["box_hi"], s["box_active"]):
        if on:
            ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), color="0.6", alpha=0.6))
    for lo, hi, on, t in zip(s["popup_lo"], s["popup_hi"], s["popup_active"], s["popup_reveal"]):
        if on:
            ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), fill=False, ls="--", color="tab:orange"))
            ax.annotate(f"t={t}", lo[:2], color="tab:orange", fontsize=7)
    for j, on in enumerate(s["intruder_active"]):
        if on:
            track = s["intruder"][:, j, :2]
            ax.plot(track[:, 0], track[:, 1], color="tab:red", lw=1)
            ax.plot(*track[0], "o", color="tab:red", ms=3)
    for c, on in enumerate(s["uav_active"]):
        if on:
            p = states[c, :, :2]
            ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.5)
            ax.plot(*p[0], "o", color="tab:blue", ms=4)
            ax.plot(*s["uav_goal"][c, :2], "x", color="tab:blue")
    ax.set_xlim(-1.3 * half[0], 1.3 * half[0])
    ax.set_ylim(-1.3 * half[1], 1.3 * half[1])
    ax.add_patch(Rectangle(-half, *(2 * half), fill=False, color="k", lw=0.5))
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")


def falsify_figure(path: Path, setup, rows: list[dict], results: dict, n_worst: int = 3) -> None:
    """`uavjax falsify`: the worst confirmed failures from above (`rows`: s_ their scenario
    fields, f_states their flights; the closest approach marked), and the closest separation found so far against search time, gradient
    search and Monte Carlo, with the confirmed failures found so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worst = sorted(rows, key=lambda r: float(r["closest"]))[:n_worst]
    fig, axes = plt.subplots(1, len(worst) + 1, figsize=(5 * (len(worst) + 1), 4.6), squeeze=False)
    axes = axes.ravel()
    d = setup.scenario.dim
    for ax, r in zip(axes, worst):
        _top_view(ax, {k[2:]: v for k, v in r.items() if k.startswith("s_")}, r["f_states"], setup.scenario.airspace)
        t, c, i = int(r["at_step"]), int(r["uav"]), int(r["intruder"])
        ax.plot(*r["f_states"][c, t, :2], "*", color="k", ms=10)
        ax.plot(*r["s_intruder"][t, i, :2], "*", color="tab:red", ms=10)
        ax.set_title(f"{str(r['method']).replace('_', ' ')}: scenario {int(r['s_index'])}, {r['cause']}\n"
                     f"closest {float(r['closest']):.2f} of the cylinder at {t * setup.scenario.dt:g} s", fontsize=9)
    ax = axes[-1]
    colours = {"gradient": "tab:blue", "monte_carlo": "tab:gray"}
    twin = ax.twinx()
    for m, res in results.items():
        h = res["history"]
        if h["elapsed_s"]:
            label = m.replace("_", " ")
            ax.step(h["elapsed_s"], h["closest"], where="post", color=colours[m], label=f"{label}: closest")
            twin.step(h["elapsed_s"], h["failures"], where="post", color=colours[m], ls="--")
    twin.set_ylabel("confirmed failures so far (dashed)")
    ax.axhline(1.0, color="tab:red", lw=0.8, ls=":")
    ax.set(xlabel="search time (s, compile excluded)", ylabel="closest separation found (cylinder units; < 1: inside)",
           title=f"{d}-D, planner {setup.planner.name}")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def certified_figure(path: Path, records: list[dict], gap: float) -> None:
    """The certified plans: per plan the gap of its repaired plan to SCIP's proven bound
    (sorted, log scale, the requested `gap` as a line; violated and failed plans have
    none), and the time each plan took, by verdict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .certified import OUTCOMES

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.4))
    floor = max(gap, 1e-6) / 10  # a gap of 0 still gets a point on the log axis
    gaps = np.sort([max(r["gap"], floor) for r in records if r.get("gap") is not None])
    left.semilogy(np.arange(1, len(gaps) + 1), gaps, ".", ms=4)
    left.axhline(max(gap, floor), color="tab:green", ls="--", label=f"requested gap {gap:g} (below: certified)")
    left.set(xlabel="plan (sorted by gap)", ylabel="gap of the repaired plan to SCIP's bound",
             title=f"{len(gaps)} of {len(records)} plans with a proven gap")
    left.legend(fontsize=8)
    times = {v: [r["time_s"] for r in records if r["verdict"] == v] for v in OUTCOMES if v != "failed"}
    times = {v: t for v, t in times.items() if t}
    if times:
        every = np.concatenate(list(times.values()))
        bins = np.geomspace(max(every.min(), 1e-3), max(every.max(), 1e-3) * 1.01, 25)
        right.hist(list(times.values()), bins=bins, stacked=True, label=[f"{v} ({len(t)})" for v, t in times.items()])
        right.set_xscale("log")
    failed = sum(r["verdict"] == "failed" for r in records)
    right.set(xlabel="time per plan: repair + SCIP (s)", ylabel="plans",
              title="time to the certificate" + (f" ({failed} failed)" if failed else ""))
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

"""Figures: a few scenarios seen from above, and the distribution of minimum separation."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def eval_figure(path: Path, sample: dict, results: dict, setup) -> None:
    """Top views of the kept scenarios (UAV paths, true intruder tracks, no-fly boxes,
    pop-ups) and a histogram of each scenario's minimum horizontal separation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    n_keep = sample["f_states"].shape[0]
    n_panels = n_keep + 1
    cols = min(n_panels, 3)
    rows = -(-n_panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 4.6 * rows), squeeze=False)
    axes = axes.ravel()
    half = np.asarray(setup.scenario.airspace[:2]) / 2
    for i in range(n_keep):
        ax = axes[i]
        for lo, hi, on in zip(sample["s_box_lo"][i], sample["s_box_hi"][i], sample["s_box_active"][i]):
            if on:
                ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), color="0.6", alpha=0.6))
        for lo, hi, on, t in zip(sample["s_popup_lo"][i], sample["s_popup_hi"][i], sample["s_popup_active"][i],
                                 sample["s_popup_reveal"][i]):
            if on:
                ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), fill=False, ls="--", color="tab:orange"))
                ax.annotate(f"t={t}", lo[:2], color="tab:orange", fontsize=7)
        for j, on in enumerate(sample["s_intruder_active"][i]):
            if on:
                track = sample["s_intruder"][i][:, j, :2]
                ax.plot(track[:, 0], track[:, 1], color="tab:red", lw=1)
                ax.plot(*track[0], "o", color="tab:red", ms=3)
        for c, on in enumerate(sample["s_uav_active"][i]):
            if on:
                p = sample["f_states"][i, c, :, :2]
                ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.5)
                ax.plot(*p[0], "o", color="tab:blue", ms=4)
                ax.plot(*sample["s_uav_goal"][i, c, :2], "x", color="tab:blue")
        ax.set_xlim(-1.3 * half[0], 1.3 * half[0])
        ax.set_ylim(-1.3 * half[1], 1.3 * half[1])
        ax.add_patch(Rectangle(-half, *(2 * half), fill=False, color="k", lw=0.5))
        ax.set_aspect("equal")
        ax.set_title(f"scenario {sample['s_index'][i]} (blue: UAVs, red: intruders)", fontsize=9)
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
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


def certified_figure(path: Path, records: list[dict]) -> None:
    """The certified sample: SCIP's time to its result cold vs warm-started (log-log, one
    point per plan), and per plan the relaxation's cost, the repaired plan's cost and
    SCIP's proven bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from verify.solving import DECIDED

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.4))
    cold = np.array([r["cold"]["time_s"] for r in records])
    warm = np.array([r["warm"]["time_s"] for r in records])
    solved = np.array([r["cold"]["status"] in DECIDED for r in records])
    left.loglog(cold[solved], warm[solved], "o", label="solved")
    left.loglog(cold[~solved], warm[~solved], "x", color="C3", label="cold: not solved within the limit / infeasible")
    span = [min(cold.min(), warm.min()) / 1.5, max(cold.max(), warm.max()) * 1.5]
    left.plot(span, span, "k--", lw=0.8, label="no speed-up")
    left.set(xlabel="SCIP cold (s)", ylabel="SCIP warm-started (s)", title="time to SCIP's result")
    left.legend(fontsize=8)
    x = np.arange(len(records))
    nan = lambda v: np.nan if v is None else v
    right.plot(x, [nan(r["relax_cost"]) for r in records], "s", mfc="none", label="relaxation (raw)")
    right.plot(x, [nan(r["repaired_cost"]) for r in records], "o", label="repaired (exactly feasible)")
    right.plot(x, [nan(r["bound"]) for r in records], "_", ms=14, color="k", label="SCIP's proven bound")
    right.set(xlabel="sampled scenario", ylabel="cost (Σ arrival steps + ε fuel)", title="plan cost")
    right.set_xticks(x, [str(r["index"]) for r in records], fontsize=7)
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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


def horizon_figures(out_dir: Path, study, flights: dict) -> None:
    """The chapter-3 figures: per mission, the smoothed paths of Method 2 (a) and Method 1
    (b) with the fixed boxes and the TRUE intruder paths, positions marked every 10 s (like
    Figs 3-4, 3-5, 3-7, 3-8, 3-10, 3-11); per formation, the planning time per step of both
    methods (like Figs 3-6, 3-9, 3-12)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from .chapter3 import PER_STEP, flown

    titles = {"dynamic": "(a) Method 2: fast-dynamic finite horizon", "fixed": "(b) Method 1: fixed horizon"}
    for f in study.formations:
        for k in study.scenarios:
            name = f"{f}-s{k}"
            runs = [(m, flights[name, m]) for m in study.methods if (name, m) in flights]
            fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 4.6), squeeze=False)
            for ax, (m, (mission, flight)) in zip(axes[0], runs):
                p = mission.problem
                for b in p.static_boxes:
                    ax.add_patch(Rectangle(b.lo[:2], *(b.hi[:2] - b.lo[:2]), color="0.6", alpha=0.7))
                for track in mission.intruders:
                    ax.plot(track[:, 0], track[:, 1], "--", color="tab:red", lw=1)
                    ax.plot(track[::10, 0], track[::10, 1], "^", color="tab:red", ms=4)
                path, _ = flown(mission, flight)
                for c, v in enumerate(p.vehicles):
                    ax.plot(path[c, :, 0], path[c, :, 1], color=f"C{c}", lw=1.4)
                    ax.plot(path[c, :: 10 * PER_STEP, 0], path[c, :: 10 * PER_STEP, 1], "o", color=f"C{c}", ms=3)
                    ax.plot(*v.goal[:2], "x", color=f"C{c}")
                active = [t for t, h in enumerate(flight.horizon) if h]
                if active:
                    lead = flight.states[0, active, :2]
                    ax.plot(lead[:, 0], lead[:, 1], "s", mfc="none", color="k", ms=6, label="finite horizon formed")
                    ax.legend(fontsize=7, loc="lower right")
                ax.set_xlim(p.position_min[0], p.position_max[0])
                ax.set_ylim(p.position_min[1], p.position_max[1])
                ax.set_aspect("equal")
                ax.set_title(f"{name}: {titles[m]}", fontsize=9)
                ax.set_xlabel("east (m)")
                ax.set_ylabel("north (m)")
            fig.tight_layout()
            fig.savefig(Path(out_dir) / f"ch3-{name}.png", dpi=110)
            plt.close(fig)
        fig, ax = plt.subplots(figsize=(7, 3.6))
        for k in study.scenarios:
            for m in study.methods:
                if (f"{f}-s{k}", m) in flights:
                    flight = flights[f"{f}-s{k}", m][1]
                    ax.plot(np.arange(len(flight.plan_s)), flight.plan_s, "-o" if m == "dynamic" else "-", ms=3,
                            label=f"{'Method 2' if m == 'dynamic' else 'Method 1'}, scenario {k}")
        ax.set_xlabel("step")
        ax.set_ylabel("planning time (s)")
        ax.set_title(f"{f} formation: planning time per step")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(Path(out_dir) / f"ch3-time-{f}.png", dpi=110)
        plt.close(fig)

"""Figures: a few scenarios seen from above, and every pair's separation at its closest;
the certified plans; the failures `uavjax falsify` found."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def eval_figure(path: Path, sample: dict, results: dict, setup) -> None:
    """Top views of the kept scenarios (UAV paths, true intruder tracks, no-fly boxes,
    pop-ups) and every UAV-intruder pair's horizontal against vertical separation at the
    step it came nearest the NMAC cylinder, NMACs and losses of well clear marked."""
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
                  setup.scenario.airspace, setup.scenario.dt)
        axes[i].set_title(f"scenario {sample['s_index'][i]}", fontsize=9)
    if n_keep:
        axes[0].legend(handles=_top_view_legend(), fontsize=7, loc="upper left", framealpha=0.8)
    _separation_panel(axes[n_keep], results, setup.safety, setup.scenario.dim)
    for ax in axes[n_panels:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _separation_panel(ax, results: dict, safety, dim: int) -> None:
    """Per UAV-intruder pair: (horizontal, vertical) separation at the pair's step nearest
    the NMAC cylinder (`Metrics.closest_horizontal`), on symlog axes that show 0, the
    cylinder drawn; NMAC pairs red, pairs that lost well clear (it has a time term, so it is
    a mark per pair, not a region) orange."""
    from matplotlib.patches import Rectangle

    from ..sim.safety import FT

    h, v = results["m_closest_horizontal"].ravel(), results["m_closest_vertical"].ravel()
    lost = results["m_well_clear_lost"].ravel()
    ok = np.isfinite(h)
    h, v, lost = h[ok], v[ok], lost[ok]
    nmac = (h < safety.nmac_horizontal) & (v < safety.nmac_vertical)
    ax.add_patch(Rectangle((0, 0), safety.nmac_horizontal, safety.nmac_vertical, color="tab:red", alpha=0.12, lw=0))
    ax.plot([0, safety.nmac_horizontal, safety.nmac_horizontal], [safety.nmac_vertical] * 2 + [0], color="tab:red",
            lw=1, label=f"NMAC cylinder ({safety.nmac_horizontal / FT:,.0f} ft, {safety.nmac_vertical / FT:,.0f} ft)")
    for mask, colour, label in ((~lost & ~nmac, "tab:blue", "well clear"), (lost & ~nmac, "tab:orange",
                                 "lost well clear"), (nmac, "tab:red", "NMAC")):
        ax.plot(h[mask], v[mask], ".", ms=3, color=colour, alpha=0.6, label=f"{label} ({mask.sum()} pairs)")
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_yscale("symlog", linthresh=10.0)
    ax.set_xlim(left=0, right=max(h.max(initial=0.0), safety.well_clear_horizontal) * 1.5)
    ax.set_ylim(bottom=0, top=max(v.max(initial=0.0), safety.well_clear_vertical) * 1.5)
    ax.set_xlabel("horizontal separation (m, symlog)")
    ax.set_ylabel("vertical separation (m, symlog)" + ("" if dim == 3 else ": 0 in 2-D"))
    ax.set_title("each UAV-intruder pair at its closest to the NMAC cylinder", fontsize=9)
    ax.legend(fontsize=7, loc="upper left")


def _top_view_legend():
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [Line2D([], [], color="tab:blue", marker="o", ms=4, label="UAV: start and flown path"),
            Line2D([], [], color="tab:blue", marker="x", ls="", label="UAV goal"),
            Line2D([], [], color="tab:red", marker="o", ms=3, label="intruder: start and true track"),
            Patch(color="0.6", alpha=0.6, label="no-fly box"),
            Patch(fill=False, ls="--", edgecolor="tab:orange", label="pop-up (revealed at t s)")]


def _top_view(ax, s: dict, states, airspace, dt: float = 1.0) -> None:
    """ONE scenario from above: static boxes (grey), pop-ups (dashed, with their reveal
    time), the true intruder tracks (red), the UAVs' flown paths (blue) and goals (x).
    s: the Scenario's fields (numpy, no batch axis); states: (C, T+1, 2d) the flight."""
    from matplotlib.patches import Rectangle

    half = np.asarray(airspace[:2]) / 2
    for lo, hi, on in zip(s["box_lo"], s["box_hi"], s["box_active"]):
        if on:
            ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), color="0.6", alpha=0.6))
    for lo, hi, on, t in zip(s["popup_lo"], s["popup_hi"], s["popup_active"], s["popup_reveal"]):
        if on:
            ax.add_patch(Rectangle(lo[:2], *(hi[:2] - lo[:2]), fill=False, ls="--", color="tab:orange"))
            ax.annotate(f"t={t * dt:g} s", lo[:2], color="tab:orange", fontsize=7)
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
    fields, f_states their flights; the closest approach marked), and the closest separation found so far against search time, each
    method's (gradient search, cross-entropy, Monte Carlo), with the confirmed failures so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    worst = sorted(rows, key=lambda r: float(r["closest"]))[:n_worst]
    fig, axes = plt.subplots(1, len(worst) + 1, figsize=(5 * (len(worst) + 1), 4.6), squeeze=False)
    axes = axes.ravel()
    d = setup.scenario.dim
    for ax, r in zip(axes, worst):
        _top_view(ax, {k[2:]: v for k, v in r.items() if k.startswith("s_")}, r["f_states"], setup.scenario.airspace,
                  setup.scenario.dt)
        t, c, i = int(r["at_step"]), int(r["uav"]), int(r["intruder"])
        ax.plot(*r["f_states"][c, t, :2], "*", color="k", ms=10)
        ax.plot(*r["s_intruder"][t, i, :2], "*", color="tab:red", ms=10)
        ax.set_title(f"{str(r['method']).replace('_', ' ')}: scenario {int(r['s_index'])}, {r['cause']}\n"
                     f"closest {float(r['closest']):.2f} of the cylinder at {t * setup.scenario.dt:g} s", fontsize=9)
    ax = axes[-1]
    colours = {"gradient": "tab:blue", "cem": "tab:green", "monte_carlo": "tab:gray"}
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

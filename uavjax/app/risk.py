"""Weighted estimates over an importance-weighted encounter family (the uncor family):
P(NMAC) and P(LoWC) with the planner and with `straight` on the same encounters, the
risk ratio, the loss-of-well-clear ratio and the induced NMACs (docs/models.md,
"Encounter model").

Every estimate is a self-normalised ratio Σ w·event / Σ w (the risk ratio: Σ w·NMAC with
the planner over Σ w·NMAC with straight), so its interval is a percentile bootstrap over
encounters: resample the encounters with replacement, recompute the ratio.
"""

from __future__ import annotations

import numpy as np

BOOTSTRAPS = 1000
BLOCK = 50  # bootstraps drawn at once: memory (BLOCK, n)


def _interval(value: float, samples: np.ndarray) -> dict:
    samples = samples[np.isfinite(samples)]
    if not np.isfinite(value) or not samples.size:
        return {"value": None, "low": None, "high": None}
    low, high = np.percentile(samples, [2.5, 97.5])
    return {"value": float(value), "low": float(low), "high": float(high)}


def weighted_estimates(weight, nmac, straight_nmac, lowc, straight_lowc, seed: int = 0,
                       bootstraps: int = BOOTSTRAPS) -> dict:
    """The weighted figures of one set of encounters (per encounter: its weight, and
    whether each flight had an NMAC / a loss of well clear), JSON-ready; a ratio whose
    reference is zero is None."""
    w = np.asarray(weight, float)
    events = {
        "p_nmac": np.asarray(nmac) > 0,
        "p_nmac_straight": np.asarray(straight_nmac) > 0,
        "p_well_clear_loss": np.asarray(lowc) > 0,
        "p_well_clear_loss_straight": np.asarray(straight_lowc) > 0,
    }
    events["p_induced_nmac"] = events["p_nmac"] & ~events["p_nmac_straight"]
    ratios = {"risk_ratio": ("p_nmac", "p_nmac_straight"),
              "well_clear_loss_ratio": ("p_well_clear_loss", "p_well_clear_loss_straight")}
    names = list(events)
    table = np.stack([events[k] for k in names] + [np.ones_like(w, bool)], 1).astype(float)  # (n, k+1)
    n = len(w)
    with np.errstate(invalid="ignore", divide="ignore"):
        point = (w @ table)
        draws = []
        rng = np.random.default_rng(seed)
        for start in range(0, bootstraps, BLOCK):
            counts = rng.multinomial(n, np.full(n, 1.0 / n), size=min(BLOCK, bootstraps - start))
            draws.append((counts * w) @ table)
        sums = np.concatenate(draws)  # (bootstraps, k+1) weighted sums per resample
        out = {"encounters": int(n), "paired": int(np.sum(w > 0)),
               "effective_sample_size": float(w.sum() ** 2 / np.sum(w**2)) if np.any(w > 0) else 0.0,
               "bootstraps": int(bootstraps)}
        for i, k in enumerate(names):
            out[k] = _interval(point[i] / point[-1], sums[:, i] / sums[:, -1])
        for k, (a, b) in ratios.items():
            ia, ib = names.index(a), names.index(b)
            out[k] = _interval(point[ia] / point[ib] if point[ib] > 0 else np.nan,
                               np.where(sums[:, ib] > 0, sums[:, ia] / np.where(sums[:, ib] > 0, sums[:, ib], 1),
                                        np.nan))
    return out

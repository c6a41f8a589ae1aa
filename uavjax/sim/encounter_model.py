"""The MIT Lincoln Laboratory uncorrelated encounter model: its parameter file, and
aircraft tracks sampled from it in JAX (docs/models.md, "Encounter model").

A file holds two Bayesian networks over discretised variables: the INITIAL network
(geographic region G, airspace class A, altitude layer L, airspeed v, acceleration v̇,
vertical rate ḣ, turn rate ψ̇) and the TRANSITION network (v̇, ḣ, ψ̇ one second later,
given parents at t). A track draws the initial variables in topological order, then each
second the dynamic variables' bins; a value is uniform within its bin (exactly 0 in a
bin that spans zero), held while its bin holds and re-drawn within the bin at the
variable's resample rate. The track integrates at 10 Hz and is kept on a 1-s grid; one
that leaves the speed range or goes below ground is flagged, for the caller to reject.
Units in the file: altitude ft (AGL), airspeed kt, acceleration kt/s, vertical rate
ft/min, turn rate deg/s; everything here is SI.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

FT = 0.3048
KT = 1852.0 / 3600.0
SECTIONS = ("labels_initial", "G_initial", "r_initial", "N_initial", "labels_transition", "G_transition",
            "r_transition", "N_transition", "boundaries", "resample_rates")
# The initial variables a track needs, by their labels in the file, and the unit of each.
VARIABLES = {"L": FT, "v": KT, r"\dot v": KT, r"\dot h": FT / 60.0, r"\dot \psi": math.pi / 180.0}
DYNAMIC = (r"\dot v", r"\dot h", r"\dot \psi")
SUBSTEPS = 10  # integration steps per second (MIT LL's tools integrate at 10 Hz)
SHIPPED = ("uncor_1200only_fwse_v1p2.txt", "uncor_1200only_fwme_v1p2.txt", "uncor_1200only_rotorcraft_v1p2.txt",
           "uncor_1200code_v2p1.txt")


class ModelFileError(ValueError):
    """An encounter model file that cannot be used: the message names the section."""


@dataclass(frozen=True, eq=False)
class Network:
    """One Bayesian network of a model file. parents: per variable, its parents in
    ascending order; bins: (n,) bins per variable (r); counts: per variable its counts
    (q_i, r_i), row j the parents' configuration j (the first parent varying fastest,
    as the file's column-major r_i × q_i), None for a variable with no table (the
    transition network's variables at t); order: a topological order of the variables
    that have a table."""

    labels: tuple[str, ...]
    parents: tuple[tuple[int, ...], ...]
    bins: np.ndarray
    counts: tuple[np.ndarray | None, ...]
    order: tuple[int, ...]

    def strides(self, i: int) -> np.ndarray:
        """(len(parents[i]),) the step of each parent's bin in a configuration index."""
        return np.cumprod(np.r_[1, self.bins[list(self.parents[i])][:-1]]).astype(np.int64)


@dataclass(frozen=True, eq=False)
class EncounterModel:
    """A parsed model file. boundaries: per initial variable its bin edges in the file's
    units (None: categorical); resample_rates: (n,) per second; temporal: per dynamic
    variable (its index at t, at t+1) in the transition network; index: the initial
    variables by label (`VARIABLES`)."""

    path: str
    initial: Network
    transition: Network
    boundaries: tuple[np.ndarray | None, ...]
    resample_rates: np.ndarray
    temporal: tuple[tuple[int, int], ...]
    index: dict

    def edges(self, label: str) -> np.ndarray:
        """The bin edges of an initial variable in SI units."""
        return self.boundaries[self.index[label]] * VARIABLES[label]

    @property
    def speed_range(self) -> tuple[float, float]:
        """(lo, hi) m/s: a track whose airspeed reaches either is rejected."""
        e = self.edges("v")
        return float(e[0]), float(e[-1])


def _bad(section: str, path: str, why: str):
    return ModelFileError(f"scenario.model_file: {os.path.basename(path)}: section {section}: {why}")


def _sections(path: str) -> dict[str, list[str]]:
    try:
        with open(path, encoding="utf-8") as f:
            lines = [ln.strip() for ln in f]
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"scenario.model_file: cannot read {path} ({e.__class__.__name__}: {e})") from None
    found, name = {}, None
    for ln in lines:
        if ln.startswith("#"):
            name = ln.lstrip("#").strip()
            found[name] = []
        elif ln and name is not None:
            found[name].append(ln)
    for s in SECTIONS:
        if s not in found or not found[s]:
            raise _bad(s, path, "missing or empty")
    return found


def _numbers(section: str, path: str, text: str, kind=float) -> np.ndarray:
    try:
        return np.array([kind(x) for x in text.split()])
    except ValueError:
        raise _bad(section, path, f"not numbers: {text[:40]!r}") from None


def _network(found: dict, path: str, suffix: str, tables: range | None) -> Network:
    labels = tuple(s.strip().strip('"') for s in found[f"labels_{suffix}"][0].split(","))
    n = len(labels)
    rows = found[f"G_{suffix}"]
    if len(rows) < n:
        raise _bad(f"G_{suffix}", path, f"has {len(rows)} rows for {n} labels")
    graph = np.stack([_numbers(f"G_{suffix}", path, r, int) for r in rows[:n]])
    if graph.shape != (n, n) or not np.isin(graph, (0, 1)).all():
        raise _bad(f"G_{suffix}", path, f"must be a {n} x {n} matrix of 0 and 1")
    bins = _numbers(f"r_{suffix}", path, found[f"r_{suffix}"][0], int)
    if bins.shape != (n,) or (bins < 1).any():
        raise _bad(f"r_{suffix}", path, f"must be {n} positive bin counts, got {bins.tolist()}")
    parents = tuple(tuple(np.flatnonzero(graph[:, j]).tolist()) for j in range(n))
    flat = _numbers(f"N_{suffix}", path, " ".join(found[f"N_{suffix}"]))
    tables = range(n) if tables is None else tables
    sizes = [int(bins[i] * np.prod(bins[list(parents[i])])) for i in tables]
    if flat.size != sum(sizes):
        raise _bad(f"N_{suffix}", path, f"has {flat.size} counts, the graph and bins need {sum(sizes)}")
    if (flat < 0).any() or not np.isfinite(flat).all():
        raise _bad(f"N_{suffix}", path, "counts must be finite and >= 0")
    counts: list[np.ndarray | None] = [None] * n
    for i, a, b in zip(tables, np.cumsum([0] + sizes[:-1]), np.cumsum(sizes)):
        q = int(np.prod(bins[list(parents[i])]))
        counts[i] = flat[a:b].reshape(q, bins[i])  # the file is r_i x q_i column-major: row j is config j
        if not (counts[i].sum(1) > 0).any():
            raise _bad(f"N_{suffix}", path, f"variable {labels[i]} has no counts")
    order, placed = [], set(i for i in range(n) if counts[i] is None)
    while len(order) < len(tables):
        ready = [i for i in tables if i not in placed and set(parents[i]) <= placed]
        if not ready:
            raise _bad(f"G_{suffix}", path, "the graph has a cycle")
        order += ready
        placed |= set(ready)
    return Network(labels, parents, bins, tuple(counts), tuple(order))


@lru_cache(maxsize=8)
def read_model(path: str) -> EncounterModel:
    """Parse and check an encounter model file (every error names its section)."""
    found = _sections(path)
    initial = _network(found, path, "initial", None)
    n = len(initial.labels)
    transition = _network(found, path, "transition", range(n, len(found["labels_transition"][0].split(","))))
    same = all(t in (i, f"{i}(t)") for t, i in zip(transition.labels, initial.labels))
    if not same or len(transition.labels) != n + len(DYNAMIC):
        raise _bad("labels_transition", path, f"must be the {n} initial labels then {len(DYNAMIC)} at t+1")
    if not np.array_equal(transition.bins[:n], initial.bins):
        raise _bad("r_transition", path, "the bins of the initial variables must be those of r_initial")
    index = {}
    for label in VARIABLES:
        if label not in initial.labels:
            raise _bad("labels_initial", path, f"lacks the variable {label!r}")
        index[label] = initial.labels.index(label)
    temporal = []
    for label in DYNAMIC:
        now, nxt = f"{label}(t)", f"{label}(t+1)"
        if now not in transition.labels or nxt not in transition.labels:
            raise _bad("labels_transition", path, f"lacks {now!r} or {nxt!r}")
        if transition.labels.index(now) != index[label]:
            raise _bad("labels_transition", path, f"{now!r} must stand where {label!r} stands in labels_initial")
        temporal.append((index[label], transition.labels.index(nxt)))
    rows = found["boundaries"]
    if len(rows) < n:
        raise _bad("boundaries", path, f"has {len(rows)} rows for {n} variables")
    boundaries = []
    for i, row in enumerate(rows[:n]):
        if row.strip() == "*":
            boundaries.append(None)
            continue
        edges = _numbers("boundaries", path, row)
        if edges.size != initial.bins[i] + 1 or (np.diff(edges) <= 0).any():
            raise _bad("boundaries", path, f"{initial.labels[i]} needs {initial.bins[i] + 1} increasing edges")
        boundaries.append(edges)
    for label in VARIABLES:
        if boundaries[index[label]] is None:
            raise _bad("boundaries", path, f"{label!r} must have numeric bin edges, not '*'")
    rates = _numbers("resample_rates", path, found["resample_rates"][0])
    if rates.shape != (n,) or not ((rates >= 0) & (rates <= 1)).all():
        raise _bad("resample_rates", path, f"must be {n} probabilities per second")
    return EncounterModel(os.path.abspath(path), initial, transition, tuple(boundaries), rates, tuple(temporal), index)


def resolve_model_file(path: str) -> str:
    """`path` when it exists, else the shipped model file of that name (`SHIPPED`)."""
    if os.path.exists(path):
        return path
    try:
        conf = resources.files("uavjax.conf")
    except ModuleNotFoundError:  # a checkout run without installing: conf/ beside the sources
        conf = Path(__file__).resolve().parents[2] / "conf"
    shipped = conf / "data" / "encounter_model" / os.path.basename(path)
    if os.path.basename(path) == path and shipped.is_file():
        return str(shipped)
    raise ModelFileError(f"scenario.model_file: no such file {path!r} (shipped: {', '.join(SHIPPED)})")


# ------------------------------------------------------------------ sampling, in JAX


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class ModelTrack:
    """ONE sampled track on the 1-s grid (leading axes when batched), S seconds.

    initial_bins: (..., n) int the initial network's bins (0-based); bins: (..., S, 3)
    int the bins of v̇, ḣ, ψ̇ each second; pos: (..., S, 3) m [east, north, altitude AGL],
    starting at the origin horizontally; vel: (..., S, 3) m/s [east, north, up];
    heading: (..., S) rad from north, clockwise; valid: (...,) bool, within the speed
    range and above ground throughout.
    """

    initial_bins: jax.Array
    bins: jax.Array
    pos: jax.Array
    vel: jax.Array
    heading: jax.Array
    valid: jax.Array


def _draw(key, table: np.ndarray, config, fallback=None):
    """A bin from the counts row of a parents' configuration; a configuration with no
    counts (never seen in the data) keeps `fallback`."""
    row = jnp.asarray(table)[config]
    total = jnp.sum(row)
    drawn = jax.random.categorical(key, jnp.log(jnp.where(total > 0, row, 1.0)))
    return drawn if fallback is None else jnp.where(total > 0, drawn, fallback)


def _value(key, edges: np.ndarray, b):
    """A value uniform within bin b of `edges`; exactly 0 in the bin that spans zero."""
    e = jnp.asarray(edges)
    lo, hi = e[b], e[b + 1]
    return jnp.where((lo < 0) & (hi > 0), 0.0, lo + (hi - lo) * jax.random.uniform(key))


def sample_initial_bins(key, model: EncounterModel):
    """(n,) int the initial network's bins of ONE track, drawn in topological order."""
    net = model.initial
    x = [jnp.zeros((), jnp.int32)] * len(net.labels)
    for i, k in zip(net.order, jax.random.split(key, len(net.order))):
        config = sum((x[p] * s for p, s in zip(net.parents[i], net.strides(i))), jnp.zeros((), jnp.int32))
        x[i] = _draw(k, net.counts[i], config).astype(jnp.int32)
    return jnp.stack(x)


def transition_bins(key, model: EncounterModel, x):
    """(n,) the initial variables' bins one second later: the dynamic ones drawn from the
    transition tables given their parents now; a configuration the data never saw
    keeps its bin."""
    net = model.transition
    full = list(x) + [None] * len(model.temporal)
    keys = dict(zip(net.order, jax.random.split(key, len(net.order))))
    for i in net.order:
        config = sum((full[p] * s for p, s in zip(net.parents[i], net.strides(i))), jnp.zeros((), jnp.int32))
        now = next(t for t, t1 in model.temporal if t1 == i)
        full[i] = _draw(keys[i], net.counts[i], config, x[now]).astype(jnp.int32)
    out = list(x)
    for now, nxt in model.temporal:
        out[now] = full[nxt]
    return jnp.stack(out)


def sample_track(key, model: EncounterModel, seconds: int) -> ModelTrack:
    """ONE track of `seconds` + 1 samples on the 1-s grid (module docstring)."""
    idx = model.index
    dyn = [idx[d] for d in DYNAMIC]
    edges = {d: model.edges(d) for d in DYNAMIC}
    rates = jnp.asarray(model.resample_rates[dyn])
    k_init, k_val, k_z, k_v, k_steps = jax.random.split(key, 5)
    x0 = sample_initial_bins(k_init, model)
    values0 = jnp.stack([_value(k, edges[d], x0[idx[d]]) for k, d in zip(jax.random.split(k_val, 3), DYNAMIC)])
    z0 = _value(k_z, model.edges("L"), x0[idx["L"]])
    v0 = _value(k_v, model.edges("v"), x0[idx["v"]])
    tau = (jnp.arange(SUBSTEPS) + 0.5) / SUBSTEPS  # midpoints of the 10-Hz steps

    def second(carry, k):
        x, values, pos, speed, heading = carry
        accel, climb, turn = values
        # this second, at 10 Hz: speed and heading change linearly, the climb rate holds
        v_sub = speed + accel * tau
        psi_sub = heading + turn * tau
        horizontal = jnp.sqrt(jnp.maximum(v_sub**2 - climb**2, 0.0))
        step = jnp.stack([jnp.sum(horizontal * jnp.sin(psi_sub)), jnp.sum(horizontal * jnp.cos(psi_sub)),
                          SUBSTEPS * climb]) / SUBSTEPS
        k_bins, k_keep, k_new = jax.random.split(k, 3)
        x1 = transition_bins(k_bins, model, x)
        redraw = (x1[jnp.asarray(dyn)] != x[jnp.asarray(dyn)]) | (jax.random.uniform(k_keep, (3,)) < rates)
        fresh = jnp.stack([_value(kk, edges[d], x1[idx[d]]) for kk, d in zip(jax.random.split(k_new, 3), DYNAMIC)])
        climb_now = values[1]
        horizontal_now = jnp.sqrt(jnp.maximum(speed**2 - climb_now**2, 0.0))
        vel = jnp.stack([horizontal_now * jnp.sin(heading), horizontal_now * jnp.cos(heading), climb_now])
        now = (pos, vel, speed, heading, x[jnp.asarray(dyn)])
        nxt = (x1, jnp.where(redraw, fresh, values), pos + step, speed + accel, heading + turn)
        return nxt, now

    init = (x0, values0, jnp.array([0.0, 0.0, z0]), v0, jnp.zeros(()))
    _, (pos, vel, speed, heading, bins) = jax.lax.scan(second, init, jax.random.split(k_steps, seconds + 1))
    lo, hi = model.speed_range
    valid = jnp.all((speed > lo) & (speed < hi)) & jnp.all(pos[:, 2] >= 0)
    return ModelTrack(x0, bins, pos, vel, heading, valid)


def sample_tracks(key, model: EncounterModel, seconds: int, n: int) -> ModelTrack:
    """n tracks, track i from fold_in(key, i): batched on a leading axis."""
    return jax.vmap(lambda i: sample_track(jax.random.fold_in(key, i), model, seconds))(jnp.arange(n))

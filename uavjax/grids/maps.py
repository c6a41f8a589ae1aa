"""Grid maps in the field's standard (Moving AI `.map` / `.scen`), optimal paths on one
large grid with a compiled shortest-path routine (scipy.sparse.csgraph.dijkstra), and
their exact certificates (`verify.grid`).

Moving AI's rule: 8-connected, octile costs (√2 diagonals), a diagonal move only where
both orthogonal neighbours are free; '.', 'G' and 'S' are passable, '@', 'O', 'T' and 'W'
are not. `.scen` coordinates are (x, y) = (column, row). Many small grids at once, and
gradients, are `uavjax.grids.risk`'s job (JAX); one huge grid is this module's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from verify.grid import SQRT2, STEPS, GridCertificate, GridProblem, allowed, certify_path, potentials_from_tree

PASSABLE = frozenset(".GS")
BLOCKED = frozenset("@OTW")


class MapError(ValueError):
    """A map or scenario file that does not follow the Moving AI format."""


def read_map(path) -> np.ndarray:
    """(rows, cols) bool free cells of a Moving AI `.map` file."""
    lines = Path(path).read_text().splitlines()
    header = {}
    i = 0
    while i < len(lines) and lines[i].strip() != "map":
        parts = lines[i].split()
        if len(parts) == 2:
            header[parts[0]] = parts[1]
        elif lines[i].strip():
            raise MapError(f"{path}: line {i + 1}: expected 'type', 'height', 'width' or 'map', got {lines[i]!r}")
        i += 1
    try:
        rows, cols = int(header["height"]), int(header["width"])
    except (KeyError, ValueError):
        raise MapError(f"{path}: the header needs 'height N' and 'width N' before 'map'") from None
    grid = lines[i + 1 : i + 1 + rows]
    if i >= len(lines) or len(grid) != rows:
        raise MapError(f"{path}: expected {rows} map rows after 'map', found {len(grid)}")
    free = np.zeros((rows, cols), bool)
    for r, row in enumerate(grid):
        if len(row) != cols:
            raise MapError(f"{path}: map row {r} has {len(row)} cells, the header says width {cols}")
        bad = set(row) - PASSABLE - BLOCKED
        if bad:
            raise MapError(f"{path}: map row {r}: unknown cell characters {sorted(bad)}")
        free[r] = [ch in PASSABLE for ch in row]
    return free


@dataclass(frozen=True)
class ScenarioLine:
    """One `.scen` line: bucket, map name, size, start and goal (row, col), optimal length."""

    bucket: int
    map: str
    width: int
    height: int
    start: tuple
    goal: tuple
    optimal: float


def read_scen(path) -> list[ScenarioLine]:
    lines = Path(path).read_text().splitlines()
    if not lines or not lines[0].startswith("version"):
        raise MapError(f"{path}: the first line must be 'version 1' (or 1.0)")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) != 9:
            raise MapError(f"{path}: line {n}: expected 9 fields (bucket map width height sx sy gx gy length)")
        try:
            b, w, h, sx, sy, gx, gy = (int(parts[k]) for k in (0, 2, 3, 4, 5, 6, 7))
            length = float(parts[8])
        except ValueError:
            raise MapError(f"{path}: line {n}: fields 1, 3-8 must be integers and 9 a number") from None
        out.append(ScenarioLine(b, parts[1], w, h, (sy, sx), (gy, gx), length))
    return out


def write_map(path, free: np.ndarray) -> None:
    rows, cols = free.shape
    body = "\n".join("".join("." if f else "@" for f in row) for row in free)
    Path(path).write_text(f"type octile\nheight {rows}\nwidth {cols}\nmap\n{body}\n")


def write_scen(path, map_name: str, free: np.ndarray, lines) -> None:
    """lines: [(start (row, col), goal (row, col), optimal length)]."""
    rows, cols = free.shape
    text = ["version 1"]
    for k, ((sr, sc), (gr, gc), length) in enumerate(lines):
        text.append(f"{k // 10}\t{map_name}\t{cols}\t{rows}\t{sc}\t{sr}\t{gc}\t{gr}\t{length:.8f}")
    Path(path).write_text("\n".join(text) + "\n")


def graph_to_goal(problem: GridProblem) -> csr_matrix:
    """The reversed move graph (j -> i for every allowed move i -> j, cost W_j + length), so
    one Dijkstra from the goal gives every cell's cost to the goal. Built row by row in
    CSR order directly (cell j's row lists the cells that move into it): no sort."""
    free, (rows, cols) = problem.free, problem.free.shape
    n = rows * cols
    idx = np.arange(n, dtype=np.int32).reshape(rows, cols)
    nb = np.full((rows, cols, len(STEPS)), -1, np.int32)
    lengths = np.array([SQRT2 if (problem.moves == "octile" and dr and dc) else 1.0 for dr, dc in STEPS])
    for k, step in enumerate(STEPS):
        # cell j = (r, c) is entered from i = (r - dr, c - dc) by the move `step`
        ok = allowed(free, (-step[0], -step[1]), problem.moves)  # j -> i is allowed iff i -> j is
        nb[..., k] = np.where(ok, np.roll(idx, step, axis=(0, 1)), -1)
    mask = nb >= 0
    indptr = np.concatenate([[0], np.cumsum(mask.reshape(n, -1).sum(axis=1))])
    cost = np.broadcast_to(lengths, nb.shape)  # a view: no (rows, cols, 8) array of lengths
    if problem.weights is not None:
        cost = cost + problem.weights[..., None]
    return csr_matrix((cost[mask], nb[mask], indptr), shape=(n, n))


@dataclass(frozen=True)
class GridPlan:
    """path (K, 2) cells from start to goal (None: unreachable); length float; the
    certificate when asked for; seconds to plan and to certify."""

    path: np.ndarray | None
    length: float
    certificate: GridCertificate | None
    plan_s: float
    certify_s: float


def to_goal(problem: GridProblem) -> tuple[np.ndarray, np.ndarray]:
    """(distance, successor), each (rows*cols,): every cell's cost to the goal and the next
    cell on its way there (-1 at the goal and where unreachable), by one Dijkstra from the
    goal on the reversed graph (float64)."""
    cols = problem.free.shape[1]
    goal = problem.goal[0] * cols + problem.goal[1]
    dist, pred = dijkstra(graph_to_goal(problem), indices=goal, return_predecessors=True)
    return dist, np.where(pred < 0, -1, pred)  # a predecessor in the reversed graph is the next cell forward


def follow(successor: np.ndarray, start: tuple, goal: tuple, cols: int) -> np.ndarray:
    """(K, 2) the cells from `start` along `successor` to `goal`."""
    cells, cell, end = [start[0] * cols + start[1]], start[0] * cols + start[1], goal[0] * cols + goal[1]
    while cell != end:
        cell = int(successor[cell])
        cells.append(cell)
    cells = np.array(cells)
    return np.stack([cells // cols, cells % cols], axis=1)


def plan(problem: GridProblem, certify: bool = True) -> GridPlan:
    """The optimal path by Dijkstra from the goal (float64), and its exact certificate."""
    t0 = time.perf_counter()
    cols = problem.free.shape[1]
    dist, successor = to_goal(problem)
    start = problem.start[0] * cols + problem.start[1]
    if not np.isfinite(dist[start]):
        return GridPlan(None, float("inf"), None, time.perf_counter() - t0, 0.0)
    path = follow(successor, problem.start, problem.goal, cols)
    plan_s = time.perf_counter() - t0
    if not certify:
        return GridPlan(path, float(dist[start]), None, plan_s, 0.0)
    t1 = time.perf_counter()
    a, b, reached = potentials_from_tree(problem, successor, dist)
    cert = certify_path(problem, path, a, b, reached)
    return GridPlan(path, float(dist[start]), cert, plan_s, time.perf_counter() - t1)

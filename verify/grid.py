"""Shortest grid paths, certified exactly: the grid MILP (thesis 4.25-4.30 with the arc
cost fixed, thesis chapter 4) and an optimality certificate that needs no MILP solve.

A grid is (rows, cols) of free cells; moves are "king" (8 neighbours, unit steps) or
"octile" (√2 diagonals, only where both orthogonal neighbours are free: the Moving AI
rule). The cost of a move i -> j is its length plus the weight of the cell entered,
w_ij = W_j + length(i -> j) (the thesis's W_i - W_j telescopes to a constant on every
path). Lengths live in Q(√2): a number is a pair (a, b) meaning a + b√2, a rational
(integers for unweighted grids, exact dyadic rationals from float weights), b integer.

Certificate (`certify_path`): node potentials π (cost to the goal) with π(goal) = 0 and
every reduced cost w_ij + π_j - π_i >= 0, checked exactly in Q(√2); then every path from
start to goal costs at least π(start), and a path whose exact cost equals π(start) is
optimal. The potentials come from any shortest-path run (`potentials_from_tree` sums the
exact step costs along its tree); a wrong tree gives potentials that fail the check.
numpy and fractions only; `solve_milp` alone uses pyscipopt.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

MOVES = ("king", "octile")
STEPS = tuple((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0))
SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class GridProblem:
    """free: (rows, cols) bool; start, goal: (row, col); moves; weights: (rows, cols) cost of
    entering each cell (None: 0), finite and >= 0."""

    free: np.ndarray
    start: tuple
    goal: tuple
    moves: str = "octile"
    weights: np.ndarray | None = None

    def __post_init__(self):
        free = np.asarray(self.free, bool)
        object.__setattr__(self, "free", free)
        if free.ndim != 2 or free.size == 0:
            raise ValueError(f"grid.free: a nonempty (rows, cols) grid, got shape {free.shape}")
        if self.moves not in MOVES:
            raise ValueError(f"grid.moves: must be one of {MOVES}, got {self.moves!r}")
        for name in ("start", "goal"):
            cell = tuple(int(x) for x in getattr(self, name))
            object.__setattr__(self, name, cell)
            if len(cell) != 2 or not (0 <= cell[0] < free.shape[0] and 0 <= cell[1] < free.shape[1]):
                raise ValueError(f"grid.{name}: a (row, col) inside the {free.shape} grid, got {cell}")
            if not free[cell]:
                raise ValueError(f"grid.{name}: cell {cell} is blocked")
        if self.weights is not None:
            w = np.asarray(self.weights, float)
            if w.shape != free.shape or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError(f"grid.weights: finite, >= 0, shape {free.shape}")
            object.__setattr__(self, "weights", w)


def allowed(free: np.ndarray, step, moves: str) -> np.ndarray:
    """(rows, cols) bool: the move `step` (dr, dc) from each cell is allowed."""
    rows, cols = free.shape
    dr, dc = step
    pad = np.pad(free, 1)

    def at(r, c):
        return pad[1 + r : 1 + r + rows, 1 + c : 1 + c + cols]

    ok = free & at(dr, dc)
    if moves == "octile" and dr and dc:
        ok &= at(dr, 0) & at(0, dc)
    return ok


def step_length(step, moves: str) -> tuple[int, int]:
    """(a, b): the step's length a + b√2."""
    return (0, 1) if (moves == "octile" and step[0] and step[1]) else (1, 0)


def _exact(x: float) -> Fraction:
    return Fraction(float(x))


def potentials_from_tree(problem: GridProblem, successor: np.ndarray,
                         distance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact potentials (a, b, reached) from a shortest-path tree toward the goal.

    successor: (rows*cols,) the next cell (flat index) on the way to the goal, -1 at the
    goal and where unreached. Returns a (rational parts: int64, or Fractions in an object
    array for weighted grids), b (int64), reached (bool), all (rows, cols): the exact cost
    of following the tree, by pointer doubling (log of the longest path rounds), or, given
    the run's float `distance` (rows*cols,) on an unweighted grid, band by band: every step
    costs >= 1, so a cell's successor lies in an earlier band floor(distance) (checked
    afterwards; a mismatch falls back to doubling)."""
    free, (rows, cols) = problem.free, problem.free.shape
    n = rows * cols
    succ = np.asarray(successor, np.int64).copy()
    goal = problem.goal[0] * cols + problem.goal[1]
    cells = np.arange(n)
    on_tree = (succ >= 0) | (cells == goal)
    if np.any(succ[on_tree & (cells != goal)] >= n):
        raise ValueError("grid.successor: index out of the grid")
    # the step into succ: its length and the weight of the cell entered
    dr = np.where(succ >= 0, succ // cols - cells // cols, 0)
    dc = np.where(succ >= 0, succ % cols - cells % cols, 0)
    diagonal = (dr != 0) & (dc != 0) & (problem.moves == "octile")
    b = np.where(succ >= 0, diagonal.astype(np.int64), 0)
    if problem.weights is None:
        a = np.where(succ >= 0, (~diagonal).astype(np.int64), 0)
    else:
        w = np.array([_exact(x) for x in problem.weights.ravel()], dtype=object)
        a = np.where(succ >= 0, np.where(diagonal, 0, 1) + w[np.maximum(succ, 0)], 0).astype(object)
    if distance is not None and problem.weights is None:
        banded = _by_bands(succ, a, b, np.asarray(distance, float), on_tree, goal)
        if banded is not None:
            a, b, reached = banded
            return a.reshape(rows, cols), b.reshape(rows, cols), reached.reshape(rows, cols) & free
    reach = np.where(succ >= 0, succ, cells).astype(np.int32)  # the goal, unreached cells: themselves, cost 0
    packed = problem.weights is None  # a and b (both < 2^31) as one int64: one gather per round, not two
    ab = (a << 32) | b if packed else None
    for _ in range(math.ceil(math.log2(n + 1)) + 1):
        nxt = reach[reach]
        if packed:
            ab = ab + ab[reach]  # the cost to reach[i], doubled up to reach[reach[i]]
        else:
            a, b = a + a[reach], b + b[reach]
        if np.array_equal(nxt, reach):
            break
        reach = nxt
    if packed:
        a, b = ab >> 32, ab & 0xFFFFFFFF
    reached = on_tree & (reach == goal)
    return a.reshape(rows, cols), b.reshape(rows, cols), reached.reshape(rows, cols) & free


def _by_bands(succ, a, b, distance, on_tree, goal):
    """(a, b, reached) summed along the tree in order of floor(distance); None if the
    bands do not order the tree (then the caller doubles pointers)."""
    ok = on_tree & np.isfinite(distance)
    band = np.where(ok, np.floor(distance), -1).astype(np.int64)
    small = np.int16 if band.max() < 2**15 else np.int32  # 16-bit keys: numpy's stable sort is a radix sort
    order = np.argsort(band.astype(small), kind="stable")
    counts = np.bincount(band[ok])
    start = int(np.sum(~ok))
    step_a, step_b, a, b = a, b, a.copy(), b.copy()  # the caller's arrays stay the step costs
    for k in range(len(counts)):
        idx = order[start : start + counts[k]]
        start += counts[k]
        nxt = succ[idx]
        inner = nxt >= 0
        a[idx[inner]] = a[nxt[inner]] + step_a[idx[inner]]
        b[idx[inner]] = b[nxt[inner]] + step_b[idx[inner]]
    has = ok & (succ >= 0)
    if not (np.all(a[has] == a[succ[has]] + step_a[has]) and np.all(b[has] == b[succ[has]] + step_b[has])):
        return None
    reached = ok.copy()
    reached[goal] = True
    return a, b, reached


_FLOAT_EXACT = 2**20


def _nonnegative(A, B) -> np.ndarray:
    """A + B√2 >= 0, exactly (A rational or integer, B integer; elementwise).

    Integers up to 2^20 take a float shortcut that is still exact: for integers (A, B) !=
    (0, 0), |A² - 2B²| >= 1, so |A + B√2| >= 1/(|A| + |B|√2) > 3e-7, while evaluating
    A + B·fl(√2) in float64 errs by less than 1e-9; the sign of the float is the sign of the
    number, and A = B = 0 is zero. Anything else (rationals, larger integers) is decided by
    comparing A² with 2B² exactly."""
    A, B = np.asarray(A), np.asarray(B)
    if A.dtype.kind in "iu" and (A.size == 0 or (np.abs(A).max() <= _FLOAT_EXACT and np.abs(B).max() <= _FLOAT_EXACT)):
        value = A.astype(np.float64) + B.astype(np.float64) * SQRT2
        return (value > 0) | ((A == 0) & (B == 0))
    A2, B2 = A * A, 2 * (B * B)
    return ((A >= 0) & (B >= 0)) | ((A >= 0) & (B < 0) & (A2 >= B2)) | ((A < 0) & (B > 0) & (B2 >= A2))


@dataclass(frozen=True)
class GridCertificate:
    """optimal: the path is proven optimal (else `reason`); cost = cost_rational + cost_sqrt2·√2
    exactly (the path's, equal to π(start) when optimal); arcs: reduced costs checked."""

    optimal: bool
    reason: str
    cost_rational: Fraction | int | None
    cost_sqrt2: int | None
    arcs: int
    seconds: float

    @property
    def cost(self) -> float | None:
        return None if self.cost_rational is None else float(self.cost_rational) + self.cost_sqrt2 * SQRT2


def path_cost(problem: GridProblem, path) -> tuple:
    """(a, b) exact cost of `path` ((K, 2) cells); raises ValueError naming the bad move."""
    path = np.asarray(path, np.int64)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 1:
        raise ValueError(f"grid.path: (K, 2) cells, got shape {path.shape}")
    a, b = (Fraction(0) if problem.weights is not None else 0), 0
    free, (rows, cols) = problem.free, problem.free.shape

    def is_free(r, c):
        return 0 <= r < rows and 0 <= c < cols and bool(free[r, c])

    for k in range(1, len(path)):
        step = tuple(int(x) for x in path[k] - path[k - 1])
        r, c = (int(x) for x in path[k - 1])
        if step not in STEPS:
            raise ValueError(f"grid.path[{k}]: {tuple(path[k])} is not a neighbour of {tuple(path[k - 1])}")
        corner = problem.moves == "octile" and step[0] and step[1]
        if not (is_free(r, c) and is_free(r + step[0], c + step[1])
                and (not corner or (is_free(r + step[0], c) and is_free(r, c + step[1])))):
            raise ValueError(f"grid.path[{k}]: the move {tuple(path[k - 1])} -> {tuple(path[k])} is not allowed")
        da, db = step_length(step, problem.moves)
        a, b = a + da, b + db
        if problem.weights is not None:
            a += _exact(problem.weights[tuple(path[k])])
    return a, b


def certify_path(problem: GridProblem, path, potential_a, potential_b, reached) -> GridCertificate:
    """Check the path's optimality from potentials (module docstring), exactly."""
    t0 = time.perf_counter()

    def fail(why):
        return GridCertificate(False, why, None, None, 0, time.perf_counter() - t0)

    path = np.asarray(path, np.int64)
    try:
        cost_a, cost_b = path_cost(problem, path)
    except ValueError as e:
        return fail(str(e))
    if tuple(path[0]) != problem.start or tuple(path[-1]) != problem.goal:
        return fail(f"grid.path: runs {tuple(path[0])} -> {tuple(path[-1])}, not start -> goal")
    pa, pb, reached = np.asarray(potential_a), np.asarray(potential_b, np.int64), np.asarray(reached, bool)
    if not reached[problem.goal] or pa[problem.goal] != 0 or pb[problem.goal] != 0:
        return fail("potentials: the goal's potential must be 0")
    if not reached[problem.start]:
        return fail("potentials: the start has none")
    free, (rows, cols) = problem.free, problem.free.shape
    weights = None
    if problem.weights is not None:
        weights = np.array([_exact(x) for x in problem.weights.ravel()], dtype=object).reshape(rows, cols)
    fast = weights is None and pa.dtype.kind in "iu" and (
        max(np.abs(pa[reached]).max(), np.abs(pb[reached]).max()) <= _FLOAT_EXACT // 2)
    # (fast) reduced costs A + B√2 of integer potentials below 2^19 have |A|, |B| <= 2^20:
    # each is 0 or at least 3e-7 away from it, and the float value errs by < 1e-9
    # (`_nonnegative`), so "float value > -1e-7" is exactly "A + B√2 >= 0"
    pf = np.where(reached, pa.astype(np.float64) + pb.astype(np.float64) * SQRT2, 0.0) if fast else None
    arcs = 0
    for step in STEPS:
        ok = allowed(free, step, problem.moves)
        dr, dc = step
        # the move from cells [r0:r1, c0:c1] to [r0+dr:r1+dr, c0+dc:c1+dc]
        r0, r1, c0, c1 = max(0, -dr), rows - max(0, dr), max(0, -dc), cols - max(0, dc)
        src = (slice(r0, r1), slice(c0, c1))
        dst = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        move = ok[src]
        open_ = move & reached[src] & ~reached[dst]
        if np.any(open_):
            r, c = np.argwhere(open_)[0]
            return fail(f"potentials: cell {(int(r + r0), int(c + c0))} has one, its neighbour "
                        f"{(int(r + r0 + dr), int(c + c0 + dc))} none")
        both = move & reached[src]
        la, lb = step_length(step, problem.moves)
        if fast:
            good = ((la + lb * SQRT2) + pf[dst] - pf[src] > -1e-7) | ~both
        else:
            A = la + pa[dst] - pa[src] + (0 if weights is None else weights[dst])
            B = lb + pb[dst] - pb[src]
            good = _nonnegative(A, B) | ~both
        if not np.all(good):
            r, c = np.argwhere(~good)[0]
            return fail(f"potentials: reduced cost < 0 on the move {(int(r + r0), int(c + c0))} -> "
                        f"{(int(r + r0 + dr), int(c + c0 + dc))}")
        arcs += int(both.sum())
    if (cost_a, cost_b) != (pa[problem.start], pb[problem.start]):
        if _nonnegative(np.asarray(cost_a - pa[problem.start]), np.asarray(cost_b - pb[problem.start])):
            why = "the path costs more than the start's potential: a shorter path exists"
        else:
            why = "the path costs less than the start's potential: the potentials are not a lower bound"
        return GridCertificate(False, why, cost_a, cost_b, arcs, time.perf_counter() - t0)
    return GridCertificate(True, "", cost_a, cost_b, arcs, time.perf_counter() - t0)


def solve_milp(problem: GridProblem, time_limit: float = 60.0):
    """The grid MILP (thesis 4.25-4.30, arc cost W_j + length): one binary per allowed move,
    one unit of flow from start to goal. Returns (cost, path) or (None, None)."""
    from pyscipopt import Model, quicksum

    free, (rows, cols) = problem.free, problem.free.shape
    m = Model("grid")
    m.hideOutput()
    m.setParam("limits/time", time_limit)
    out = {i: [] for i in range(rows * cols)}
    into = {i: [] for i in range(rows * cols)}
    cost = []
    for step in STEPS:
        ok = allowed(free, step, problem.moves)
        la, lb = step_length(step, problem.moves)
        for r, c in np.argwhere(ok):
            i, j = r * cols + c, (r + step[0]) * cols + c + step[1]
            x = m.addVar(f"e({r},{c})->({r + step[0]},{c + step[1]})", vtype="B")
            w = la + lb * SQRT2 + (0.0 if problem.weights is None else float(problem.weights[r + step[0], c + step[1]]))
            out[i].append(x)
            into[j].append(x)
            cost.append((w, x))
    s, g = problem.start[0] * cols + problem.start[1], problem.goal[0] * cols + problem.goal[1]
    for i in range(rows * cols):
        m.addCons(quicksum(out[i]) - quicksum(into[i]) == (1 if i == s else -1 if i == g else 0))
        m.addCons(quicksum(into[i]) <= 1)  # each cell entered at most once (no cycles)
    m.setObjective(quicksum(w * x for w, x in cost), "minimize")
    m.optimize()
    if m.getNSols() == 0 or m.getStatus() not in ("optimal", "gaplimit"):
        return None, None
    nxt = {}
    sol = m.getBestSol()
    for v in m.getVars():
        if sol[v] > 0.5:
            a, b = v.name[2:].split("->")
            nxt[tuple(int(x) for x in a.strip("()").split(","))] = tuple(int(x) for x in b.strip("()").split(","))
    path, cell = [problem.start], problem.start
    while cell != problem.goal and len(path) <= rows * cols:
        cell = nxt[cell]
        path.append(cell)
    return m.getObjVal(), np.array(path)

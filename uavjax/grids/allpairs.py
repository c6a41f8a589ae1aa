"""Floyd-Warshall (thesis 2.1-2.2) as a real all-pairs run in JAX, and dynamic programming
(value iteration, thesis §2.7: V(goal) = 0, V(i) = min over moves of length + V(j)).

Floyd-Warshall relaxes L(i, j) <- min(L(i, j), L(i, k) + L(k, j)) for every k: the
(Q, Q) matrix of Q cells is the memory it needs (Q² float32), so it runs up to
`FloydConfig.max_cells` and above that the row says "not run" with the memory it would
take: 25.6 GB at 80,000 cells, 256 TB at 8,000,000 (the thesis's 8 M-cell time cannot
have been all-pairs). The k loop goes by blocks of `block` pivots: each block is first
closed among itself, then applied to the whole matrix as one min-plus product, the
form a vector machine runs well.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from verify.grid import GridProblem

from .paths import GridPath, descend, moves_of
from .risk import dbvf


@dataclass(frozen=True)
class FloydConfig:
    """max_cells: the largest grid run (its (Q, Q) float32 matrix must fit); block: pivots per step."""

    max_cells: int = 12_000
    block: int = 64


def weights(problem: GridProblem) -> np.ndarray:
    """(Q, Q) float32 move lengths (inf: no move, 0 on the diagonal): thesis 2.2's w(i, j)."""
    rows, cols = problem.free.shape
    q = rows * cols
    w = np.full((q, q), np.inf, np.float32)
    np.fill_diagonal(w, 0.0)
    index = np.arange(q).reshape(rows, cols)
    for (dr, dc), length, ok in moves_of(problem):
        src = index[ok]
        r, c = np.nonzero(ok)
        w[src, (r + dr) * cols + c + dc] = length
    return w


@partial(jax.jit, static_argnames=("block",))
def floyd_warshall(w: jax.Array, block: int = 64) -> jax.Array:
    """All-pairs shortest distances of the (Q, Q) matrix `w` (thesis 2.1), Q padded to blocks."""
    q = w.shape[0]
    n = -(-q // block)
    d = jnp.full((n * block, n * block), jnp.inf, w.dtype).at[:q, :q].set(w)
    d = d.at[jnp.arange(n * block), jnp.arange(n * block)].set(0.0)

    def one_block(b, d):
        k0 = b * block
        # close the pivot block among itself (plain Floyd-Warshall on block x block)
        kk = jax.lax.dynamic_slice(d, (k0, k0), (block, block))
        kk = jax.lax.fori_loop(0, block, lambda k, m: jnp.minimum(m, m[:, k, None] + m[None, k, :]), kk)
        d = jax.lax.dynamic_update_slice(d, kk, (k0, k0))
        # then every pair through the block: one min-plus product (columns, rows, the rest)
        col = jax.lax.dynamic_slice(d, (0, k0), (n * block, block))  # L(i, k) for k in the block
        col = jnp.min(col[:, :, None] + kk[None], axis=1)
        row = jax.lax.dynamic_slice(d, (k0, 0), (block, n * block))
        row = jnp.min(kk[:, :, None] + row[None], axis=1)
        return jnp.minimum(d, jnp.min(col[:, :, None] + row[None], axis=1))

    return jax.lax.fori_loop(0, n, one_block, d)[:q, :q]


def floyd(problem: GridProblem, cfg: FloydConfig = FloydConfig()) -> GridPath:
    """The all-pairs matrix, then the path from start that follows it to the goal."""
    rows, cols = problem.free.shape
    q = rows * cols
    if q > cfg.max_cells:
        return GridPath.not_run(f"all pairs of {q:,} cells need a {q:,}² float32 matrix, "
                                f"{_bytes(4 * q * q)} (runs up to {cfg.max_cells:,} cells)")
    t0 = time.perf_counter()
    d = np.asarray(floyd_warshall(jnp.asarray(weights(problem)), cfg.block))
    goal = problem.goal[0] * cols + problem.goal[1]
    out = descend(problem, d[:, goal].astype(np.float64).reshape(rows, cols))
    return GridPath(out.cells, out.status, out.reason, {"all_pairs_s": time.perf_counter() - t0})


def _bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000:
            return f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} EB"


@dataclass(frozen=True)
class ValueConfig:
    """max_cells: the largest grid run. Value iteration sweeps the whole grid once per cell
    of the longest shortest path, about rows + cols sweeps: Q^1.5 work, where a heap
    search does Q log Q."""

    max_cells: int = 1_000_000


def value_iteration(problem: GridProblem, cfg: ValueConfig = ValueConfig()) -> GridPath:
    """V by value iteration in JAX (`risk.dbvf`, float64 sweeps until nothing changes), then
    the greedy path on it."""
    rows, cols = problem.free.shape
    if rows * cols > cfg.max_cells:
        return GridPath.not_run(f"{rows * cols:,} cells: about {rows + cols:,} sweeps of all of them "
                                f"(max_cells {cfg.max_cells:,})")
    t0 = time.perf_counter()
    # float64: two paths' lengths a + b√2 can differ by 1e-4 at 8 M cells, below float32's step there
    with jax.enable_x64(True):
        value = np.asarray(dbvf(problem.free, problem.goal, problem.moves), np.float64)
    out = descend(problem, value)
    return GridPath(out.cells, out.status, out.reason, {"sweep_s": time.perf_counter() - t0})

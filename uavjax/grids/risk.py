"""Risk grids (thesis chapter 4): the distance-to-goal field DBVF (4.3) and the Bayesian
cell weights W = W1 + W2 + W3 + DBVF (thesis 4.4-4.24), for ONE grid; `jax.vmap`
batches them over grids.

Grids are (rows, cols) arrays; a cell is (row, col); `free` is True where a UAV may be.
Two move rules: `"king"`, the thesis's DBVF, 8 neighbours at unit cost (a breadth-first
distance, computed bit-parallel: a row of cells is one machine word, so 4,096 grids of
800 cells take one `vmap`ped call of about a tenth of a second); `"octile"`, the Moving AI
rule, √2 diagonals allowed only where both orthogonal neighbours are free (min-plus
relaxation until nothing changes, float32, or float64 under `jax_enable_x64`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

MOVES = ("king", "octile")
_WORD = 32


@dataclass(frozen=True)
class RiskConfig:
    """The cell-weight model (thesis chapter 4; every probability is defined in docs/models.md).

    window: cells, the half-width of the observation window φ (Chebyshev); separation:
    cells, the collision area T around the UAV's reachable cells R; intruder_reach: cells
    the IA may move in one step (uniform H); kappa, beta: the scales of W2 and W3 (β > κ > 1);
    p_accurate: P(E), the report is accurate; sigma_min: the observation factor σ(φ) above
    which the window is refined (Alg. 10); rho: the share of a refined cell's weight its
    child nearest the local goal gets (> 0.5); distribution: H, "uniform" over the IA's
    reachable cells (the thesis) or "gaussian", the Kalman prediction integrated per cell.
    """

    window: int = 6
    separation: int = 1
    intruder_reach: int = 1
    kappa: float = 2.0
    beta: float = 4.0
    p_accurate: float = 0.9
    sigma_min: float = 0.5
    rho: float = 0.75
    distribution: str = "uniform"

    def __post_init__(self):
        def bad(name, why):
            raise ValueError(f"risk.{name}: {why}")

        for name in ("window", "separation", "intruder_reach"):
            if getattr(self, name) < 0:
                bad(name, f"must be >= 0 cells, got {getattr(self, name)}")
        if not (self.beta > self.kappa > 1):
            bad("kappa", f"need beta > kappa > 1, got kappa={self.kappa}, beta={self.beta}")
        if not 0 <= self.p_accurate <= 1:
            bad("p_accurate", f"must be a probability, got {self.p_accurate}")
        if not 0.5 < self.rho <= 1:
            bad("rho", f"must be in (0.5, 1], got {self.rho}")
        if self.sigma_min < 0:
            bad("sigma_min", f"must be >= 0, got {self.sigma_min}")
        if self.distribution not in ("uniform", "gaussian"):
            bad("distribution", f"must be 'uniform' or 'gaussian', got {self.distribution!r}")


# ---------------------------------------------------------------- distance fields


def inflate(obstacle: jax.Array, margin: int = 1) -> jax.Array:
    """(rows, cols) bool: the obstacles grown by `margin` cells in all 8 directions (the
    thesis's one-cell safety margin)."""
    out = obstacle
    for _ in range(margin):
        p = jnp.pad(out, 1)
        out = jnp.any(jnp.stack([p[1 + dy : 1 + dy + obstacle.shape[0], 1 + dx : 1 + dx + obstacle.shape[1]]
                                 for dy in (-1, 0, 1) for dx in (-1, 0, 1)]), axis=0)
    return out


def _pack(cells: jax.Array) -> jax.Array:
    """(rows, cols) bool -> (rows, words) uint32, column c in bit c % 32 of word c // 32."""
    rows, cols = cells.shape
    words = -(-cols // _WORD)
    padded = jnp.pad(cells, ((0, 0), (0, words * _WORD - cols))).reshape(rows, words, _WORD)
    bits = jnp.left_shift(jnp.uint32(1), jnp.arange(_WORD, dtype=jnp.uint32))
    return jnp.sum(jnp.where(padded, bits, jnp.uint32(0)), axis=-1, dtype=jnp.uint32)


def _unpack(words: jax.Array, cols: int) -> jax.Array:
    bits = (words[..., None] >> jnp.arange(_WORD, dtype=jnp.uint32)) & 1
    return bits.reshape(*words.shape[:-1], -1)[..., :cols]


def _bfs(free: jax.Array, goal: jax.Array) -> jax.Array:
    """Unit-cost 8-neighbour distances to `goal`, bit-parallel: each step dilates the
    reached set by one cell (shifts and ORs of whole rows) and adds one, in a bit-sliced
    counter, to every free cell not reached yet."""
    rows, cols = free.shape
    n_bits = (rows * cols).bit_length()
    F = _pack(free)
    start = jnp.zeros((rows, cols), bool).at[goal[0], goal[1]].set(True)
    R = _pack(start) & F
    zero_row = jnp.zeros((1, F.shape[1]), jnp.uint32)
    zero_col = jnp.zeros((rows, 1), jnp.uint32)

    def dilate(x):
        left = (x << 1) | jnp.concatenate([zero_col, x[:, :-1] >> (_WORD - 1)], axis=1)  # column c -> c + 1
        right = (x >> 1) | jnp.concatenate([x[:, 1:] << (_WORD - 1), zero_col], axis=1)
        h = x | left | right
        return h | jnp.concatenate([h[1:], zero_row]) | jnp.concatenate([zero_row, h[:-1]])

    def step(R, planes):
        carry, out = F & ~R, []
        for p in planes:  # ripple-carry increment of the unreached cells
            out.append(p ^ carry)
            carry = p & carry
        return dilate(R) & F, tuple(out)

    def body(state):
        R, planes, _ = state
        R1, planes = step(R, planes)
        R2, planes = step(R1, planes)  # two steps per test: the test costs as much as a step
        return R2, planes, jnp.any(R2 != R)

    planes = tuple(jnp.zeros_like(F) for _ in range(n_bits))
    R, planes, _ = jax.lax.while_loop(lambda s: s[2], body, (R, planes, jnp.bool_(True)))
    count = sum(_unpack(p, cols).astype(jnp.int32) << k for k, p in enumerate(planes))
    reached = _unpack(R, cols).astype(bool)
    return jnp.where(reached, count.astype(jnp.result_type(float)), jnp.inf)


def _relax_octile(free: jax.Array, goal: jax.Array) -> jax.Array:
    rows, cols = free.shape
    dtype = jnp.result_type(float)
    d0 = jnp.full((rows, cols), jnp.inf, dtype).at[goal[0], goal[1]].set(0.0)
    d0 = jnp.where(free, d0, jnp.inf)
    fp = jnp.pad(free, 1)
    diag = jnp.asarray(math.sqrt(2.0), dtype)

    def shifted(a, dy, dx, fill):
        p = jnp.pad(a, 1, constant_values=fill)
        return p[1 + dy : 1 + dy + rows, 1 + dx : 1 + dx + cols]

    def body(state):
        d, _ = state
        best = d
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == dx == 0:
                    continue
                if dy and dx:  # a diagonal only where both orthogonal neighbours are free
                    ok = shifted(fp[1:-1, 1:-1], dy, 0, False) & shifted(fp[1:-1, 1:-1], 0, dx, False)
                    best = jnp.minimum(best, jnp.where(ok, shifted(d, dy, dx, jnp.inf) + diag, jnp.inf))
                else:
                    best = jnp.minimum(best, shifted(d, dy, dx, jnp.inf) + 1)
        new = jnp.where(free, best, jnp.inf)
        return new, jnp.any(new != d)

    d, _ = jax.lax.while_loop(lambda s: s[1], body, (d0, jnp.bool_(True)))
    return d


def dbvf(free: jax.Array, goal, moves: str = "king") -> jax.Array:
    """(rows, cols) distance of every cell to `goal` (row, col) (thesis 4.3: Rank(goal) = 0,
    Rank(i) = min over the neighbours j of Rank(j) + step); inf on obstacles and on cells
    that cannot reach the goal. `moves`: "king" (unit steps) or "octile" (module docstring)."""
    if moves not in MOVES:
        raise ValueError(f"dbvf.moves: must be one of {MOVES}, got {moves!r}")
    free = jnp.asarray(free, bool)
    if free.ndim != 2:
        raise ValueError(f"dbvf.free: must be a (rows, cols) grid, got shape {free.shape}")
    goal = jnp.asarray(goal, jnp.int32)
    return _bfs(free, goal) if moves == "king" else _relax_octile(free, goal)


# ---------------------------------------------------------------- Bayesian cell weights


def _chebyshev(shape, centre) -> jax.Array:
    r = jnp.arange(shape[0])[:, None]
    c = jnp.arange(shape[1])[None, :]
    return jnp.maximum(jnp.abs(r - centre[0]), jnp.abs(c - centre[1]))


def next_cell_uniform(shape, intruder_cell, reach: int = 1) -> jax.Array:
    """H uniform: (rows, cols) the IA's next-cell probabilities, equal over the cells within
    `reach` (Chebyshev) of its cell, clipped to the grid (the thesis's model)."""
    near = _chebyshev(shape, jnp.asarray(intruder_cell)) <= reach
    return near / jnp.sum(near)


def next_cell_gaussian(shape, mean, std) -> jax.Array:
    """H Gaussian: (rows, cols) the predicted N(mean, diag(std²)) position (in cell units,
    cell (r, c) spans [r, r+1) × [c, c+1)) integrated over each cell, renormalised to the
    grid; differentiable in mean and std."""
    mean, std = jnp.asarray(mean, jnp.result_type(float)), jnp.asarray(std, jnp.result_type(float))

    def axis(n, m, s):
        edges = jax.scipy.special.ndtr((jnp.arange(n + 1) - m) / s)
        return jnp.diff(edges)

    p = axis(shape[0], mean[0], std[0])[:, None] * axis(shape[1], mean[1], std[1])[None, :]
    return p / jnp.maximum(jnp.sum(p), 1e-30)


@dataclass(frozen=True)
class CellWeights:
    """The weights of one step (thesis 4.24), each (rows, cols).

    w1 = P(F | H, E) on φ1 (4.17); w2 = κ P(T | H, E) on φ2 = T ∩ φ1 (4.21); w3 =
    β P(R | H, E) on φ3 = R ∩ φ1 (4.23); sigma: the observation factor σ(φ) (4.8);
    total = w1 + w2 + w3 + DBVF."""

    w1: jax.Array
    w2: jax.Array
    w3: jax.Array
    sigma: jax.Array
    total: jax.Array


jax.tree_util.register_dataclass(CellWeights, data_fields=["w1", "w2", "w3", "sigma", "total"], meta_fields=[])


def cell_weights(cfg: RiskConfig, distance: jax.Array, uav_cell, next_cells: jax.Array,
                 cell_area: float = 1.0) -> CellWeights:
    """The Bayesian weights around a UAV at `uav_cell` for intruders whose next-cell
    distributions H are `next_cells` (I, rows, cols); `distance` is the DBVF field.
    Probabilities (docs/models.md): φ = the window around the UAV; φ1 = cells of φ an IA
    may enter (H > 0); P(F | H, E) at a cell = H there; P(T | H, E) = H's mass on the
    collision area T; P(R | H, E) = H's mass on the UAV's reachable cells R; σ(φ) =
    Σ_IA Σ_x∈φ H(x) P(E) C_x with C_x the cell area."""
    shape = distance.shape
    uav_cell = jnp.asarray(uav_cell)
    from_uav = _chebyshev(shape, uav_cell)
    window = from_uav <= cfg.window
    reach = from_uav <= 1
    collision = from_uav <= 1 + cfg.separation

    def one(h):
        phi1 = window & (h > 0)
        w1 = jnp.where(phi1, h, 0.0)
        w2 = jnp.where(phi1 & collision, cfg.kappa * jnp.sum(jnp.where(collision, h, 0.0)), 0.0)
        w3 = jnp.where(phi1 & reach, cfg.beta * jnp.sum(jnp.where(reach, h, 0.0)), 0.0)
        sigma = jnp.sum(jnp.where(window, h, 0.0)) * cfg.p_accurate * cell_area
        return w1, w2, w3, sigma

    w1, w2, w3, sigma = jax.vmap(one)(next_cells)
    w1, w2, w3 = w1.sum(0), w2.sum(0), w3.sum(0)
    return CellWeights(w1, w2, w3, sigma.sum(), w1 + w2 + w3 + distance)


def refine(weights: jax.Array, local_goal, rho: float) -> jax.Array:
    """Adaptive cell refinement (thesis 4.7, Alg. 10): (rows, cols) -> (2 rows, 2 cols).
    Each cell splits into four; the child nearest `local_goal` (row, col, in parent cells)
    gets ρ·W and the other three (1 - ρ)·W each (ρ > 0.5: the split leans to the goal)."""
    rows, cols = weights.shape
    goal = jnp.asarray(local_goal, jnp.result_type(float)) + 0.5
    r = (jnp.arange(2 * rows) + 0.5) / 2
    c = (jnp.arange(2 * cols) + 0.5) / 2
    dist = (r[:, None] - goal[0]) ** 2 + (c[None, :] - goal[1]) ** 2  # child centres, parent units
    blocks = dist.reshape(rows, 2, cols, 2).transpose(0, 2, 1, 3).reshape(rows, cols, 4)
    nearest = jax.nn.one_hot(jnp.argmin(blocks, axis=-1), 4, dtype=bool)
    share = jnp.where(nearest, rho, 1 - rho) * weights[..., None]
    return share.reshape(rows, cols, 2, 2).transpose(0, 2, 1, 3).reshape(2 * rows, 2 * cols)

"""The two planners that learn: the genetic algorithm (thesis §2.4 and 2.15-2.18) and
Q-learning, the thesis's approximate reinforcement learning (2.4-2.5, Alg. 6-7), both in
JAX: a whole population, or a whole batch of episodes, per step.

Genetic algorithm. A chromosome is a variable-length string of moves (genes 0..7, the 8
neighbours) from the start, between `min_genes` (the thesis: the mean of rows and columns)
and `max_genes` genes (the thesis: every cell, 2.15; we cap it at twice rows + columns,
enough for any layout here and a population that fits in memory at 8 M cells). Its
fitness (2.16) is Σ d_j (1 + w_j) over its moves up to the goal, d_j = 1 or √2 (2.17),
damping w_j = 300 entering an obstacle (or leaving the map, or cutting a corner), 0 a
free cell, -0.9 the goal; the thesis eliminates strings that miss the goal, we make them
pay (1 + 300) per octile cell still to go, which eliminates them as soon as any string
arrives and grades them before. Roulette selection on 1 / fitness, one-point crossover
of two parents (a's head, b's tail: lengths vary), mutation of each gene with
probability 1 / (M √L) (2.18), the best string kept; at most `max_generations`
(15,000) generations, fewer when the best has not improved for `patience` or after
`time_limit` s. The whole population is decoded and scored in one `vmap`.

Q-learning. Q(s, a) for every cell and move, 0 at first (above every true value: the
rewards are -length, so 0 is optimistic and drives exploration); `agents` episodes run
side by side, each picking a move epsilon-greedily (epsilon decays linearly from 1 to
`epsilon_end`), and every visit sets Q(s, a) <- r + γ max Q(s', ·) (2.5: the learning
rate 1 of a deterministic world). An episode ends at the goal or after `max_steps`; a new
one starts at the start (Alg. 7), or anywhere (`starts="anywhere"`, exploring starts).
The greedy path on Q is the answer.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from verify.grid import GridProblem

from .paths import GridPath

_DR = jnp.array([-1, -1, -1, 0, 0, 1, 1, 1])
_DC = jnp.array([-1, 0, 1, -1, 1, -1, 0, 1])
OBSTACLE, FREE, GOAL = 300.0, 0.0, -0.9  # the thesis's damping coefficients


@dataclass(frozen=True)
class GeneticConfig:
    population: int = 200
    max_generations: int = 15_000
    patience: int = 1_000
    crossover: float = 0.9
    time_limit: float = 120.0
    seed: int = 0

    def __post_init__(self):
        if self.population < 2:
            raise ValueError(f"ga.population: must be >= 2, got {self.population}")
        if self.max_generations < 1:
            raise ValueError(f"ga.max_generations: must be >= 1, got {self.max_generations}")


def _moves(free, start, goal, genes, length, octile: bool):
    """ONE chromosome: (cells (L+1, 2), fitness, reached, bad moves before the goal)."""
    n = genes.shape[0]
    dr, dc = _DR[genes], _DC[genes]
    rows, cols = free.shape
    r = start[0] + jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(dr)])
    c = start[1] + jnp.concatenate([jnp.zeros(1, int), jnp.cumsum(dc)])
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    rc, cc = jnp.clip(r, 0, rows - 1), jnp.clip(c, 0, cols - 1)
    ok = inside & free[rc, cc]
    corner = (dr != 0) & (dc != 0)
    if octile:  # the two orthogonal neighbours of a diagonal move must be free
        side1 = free[jnp.clip(r[:-1] + dr, 0, rows - 1), cc[:-1]]
        side2 = free[rc[:-1], jnp.clip(c[:-1] + dc, 0, cols - 1)]
        move_ok = ok[1:] & ~(corner & ~(side1 & side2))
    else:
        move_ok = ok[1:]
    at_goal = (r[1:] == goal[0]) & (c[1:] == goal[1])
    used = jnp.arange(n) < length
    first = jnp.argmax(at_goal & used)
    reached = jnp.any(at_goal & used)
    last = jnp.where(reached, first, length - 1)
    active = jnp.arange(n) <= last
    d = jnp.where(corner & octile, math.sqrt(2.0), 1.0)
    w = jnp.where(move_ok, jnp.where(at_goal, GOAL, FREE), OBSTACLE)
    fitness = jnp.sum(jnp.where(active, d * (1 + w), 0.0))
    er, ec = r[last + 1], c[last + 1]
    lo, hi = jnp.minimum(abs(er - goal[0]), abs(ec - goal[1])), jnp.maximum(abs(er - goal[0]), abs(ec - goal[1]))
    fitness += jnp.where(reached, 0.0, (1 + OBSTACLE) * ((hi - lo) + math.sqrt(2.0) * lo))
    bad = jnp.sum(active & ~move_ok)
    return jnp.stack([r, c], -1), fitness, reached, bad


def _score(free, start, goal, octile: bool):
    return jax.vmap(lambda g, n: _moves(free, start, goal, g, n, octile)[1])


@partial(jax.jit, static_argnames=("cfg", "octile", "min_genes", "max_genes"))
def _first_generation(cfg: GeneticConfig, free, start, goal, key, octile: bool, min_genes: int, max_genes: int):
    """(genes, lengths, fitness, best, stall, generation, key): half the genes toward the goal."""
    m = cfg.population
    toward = (jnp.sign(goal[0] - start[0]) + 1) * 3 + jnp.sign(goal[1] - start[1]) + 1  # the 3x3 index
    toward = jnp.array([0, 1, 2, 3, -1, 4, 5, 6, 7])[toward]
    k1, k2, k3, key = jax.random.split(key, 4)
    genes = jnp.where(jax.random.bernoulli(k1, 0.5, (m, max_genes)), toward,
                      jax.random.randint(k2, (m, max_genes), 0, 8))
    lengths = jax.random.randint(k3, (m,), min_genes, max_genes + 1)
    fit = _score(free, start, goal, octile)(genes, lengths)
    return genes, lengths, fit, jnp.min(fit), 0, 0, key


@partial(jax.jit, static_argnames=("cfg", "octile", "min_genes", "max_genes", "generations"))
def _evolve(cfg: GeneticConfig, free, start, goal, state, octile: bool, min_genes: int, max_genes: int,
            generations: int):
    """`state` after up to `generations` more generations (fewer at the cap or the patience)."""
    m = cfg.population
    score = _score(free, start, goal, octile)

    def generation(state):
        genes, lengths, fit, best, stall, gen, key = state
        key, ks, kc, kx, km, kv = jax.random.split(key, 6)
        parents = jax.random.choice(ks, m, (m, 2), p=(1 / fit) / jnp.sum(1 / fit))  # roulette
        a, b = parents[:, 0], parents[:, 1]
        cut_a = jax.random.randint(kc, (m,), 1, jnp.maximum(lengths[a], 2))
        cut_b = jax.random.randint(kx, (m,), 0, jnp.maximum(lengths[b], 1))
        t = jnp.arange(max_genes)
        from_b = jnp.clip(t[None] - cut_a[:, None] + cut_b[:, None], 0, max_genes - 1)
        child = jnp.where(t[None] < cut_a[:, None], genes[a], jnp.take_along_axis(genes[b], from_b, 1))
        crossed = jax.random.bernoulli(kv, cfg.crossover, (m,))
        child = jnp.where(crossed[:, None], child, genes[a])
        length = jnp.where(crossed, jnp.clip(cut_a + lengths[b] - cut_b, min_genes, max_genes), lengths[a])
        rate = 1.0 / (m * jnp.sqrt(length.astype(float)))  # (2.18)
        km1, km2 = jax.random.split(km)
        flip = jax.random.uniform(km1, child.shape) < rate[:, None]
        child = jnp.where(flip, jax.random.randint(km2, child.shape, 0, 8), child)
        elite = jnp.argmin(fit)
        child, length = child.at[0].set(genes[elite]), length.at[0].set(lengths[elite])  # the best survives
        fit = score(child, length)
        improved = jnp.min(fit) < best - 1e-9
        return child, length, fit, jnp.minimum(best, jnp.min(fit)), jnp.where(improved, 0, stall + 1), gen + 1, key

    stop = state[5] + generations
    return jax.lax.while_loop(lambda s: (s[5] < jnp.minimum(stop, cfg.max_generations)) & (s[4] < cfg.patience),
                              generation, state)


def genetic(problem: GridProblem, cfg: GeneticConfig = GeneticConfig()) -> GridPath:
    """The GA's best chromosome as a path, when it reaches the goal through free cells.
    Generations run in compiled blocks of 100; between blocks the time limit is checked."""
    rows, cols = problem.free.shape
    octile = problem.moves == "octile"
    min_genes, max_genes = (rows + cols) // 2, 2 * (rows + cols)
    free, start, goal = jnp.asarray(problem.free), jnp.asarray(problem.start), jnp.asarray(problem.goal)
    t0 = time.perf_counter()
    state = _first_generation(cfg, free, start, goal, jax.random.key(cfg.seed), octile, min_genes, max_genes)
    timed_out = False
    while True:
        state = jax.block_until_ready(_evolve(cfg, free, start, goal, state, octile, min_genes, max_genes, 100))
        gen, stall = int(state[5]), int(state[4])
        if gen >= cfg.max_generations or stall >= cfg.patience:
            break
        if time.perf_counter() - t0 > cfg.time_limit:
            timed_out = True
            break
    genes, lengths, fit = state[0], state[1], state[2]
    best = int(jnp.argmin(fit))
    cells, _, reached, bad = jax.device_get(_moves(free, start, goal, genes[best], lengths[best], octile))
    info = {"generations": gen, "fitness": float(fit[best]), "evolve_s": time.perf_counter() - t0,
            "stopped_by": "time limit" if timed_out else "patience" if stall >= cfg.patience else "generations"}
    if not reached:
        return GridPath.failed(f"no chromosome reaches the goal after {gen:,} generations", **info)
    if bad:
        return GridPath.failed(f"the best chromosome crosses {int(bad)} obstacle cell(s) after {gen:,} generations",
                               **info)
    hit = np.flatnonzero((cells[1:, 0] == problem.goal[0]) & (cells[1:, 1] == problem.goal[1]))[0]
    return GridPath(np.asarray(cells[: hit + 2]), info=info)


@dataclass(frozen=True)
class QConfig:
    episodes: int = 2_000
    agents: int = 64
    max_steps: int = 0  # per episode; 0: 4 x (rows + cols)
    gamma: float = 1.0
    epsilon_end: float = 0.05
    starts: str = "start"
    seed: int = 0

    def __post_init__(self):
        if self.starts not in ("start", "anywhere"):
            raise ValueError(f"rl.starts: must be 'start' or 'anywhere', got {self.starts!r}")
        if self.episodes < 1 or self.agents < 1:
            raise ValueError(f"rl.episodes, rl.agents: must be >= 1, got {self.episodes}, {self.agents}")


def allowed_moves(free: np.ndarray, octile: bool) -> np.ndarray:
    """(rows, cols, 8) bool: move k allowed from each cell (verify.grid's rule)."""
    from verify.grid import allowed

    return np.stack([allowed(free, (int(dr), int(dc)), "octile" if octile else "king")
                     for dr, dc in zip(np.asarray(_DR), np.asarray(_DC))], -1)


@partial(jax.jit, static_argnames=("cfg", "steps", "octile"))
def _learn(cfg: QConfig, allowed, start, goal, key, steps: int, octile: bool):
    rows, cols, _ = allowed.shape
    n = rows * cols
    ok = allowed.reshape(n, 8)
    length = jnp.where((_DR != 0) & (_DC != 0) & octile, math.sqrt(2.0), 1.0)
    step_of = _DR * cols + _DC
    cells_free = jnp.flatnonzero(jnp.any(ok, -1), size=n, fill_value=start)
    n_free = jnp.sum(jnp.any(ok, -1))
    max_steps = cfg.max_steps or 4 * (rows + cols)
    total = steps

    def fresh(key, e):
        anywhere = cells_free[jax.random.randint(key, (e,), 0, n_free)]
        return anywhere if cfg.starts == "anywhere" else jnp.full(e, start)

    def step(state, t):
        q, s, age, key = state
        key, ke, ka, kr = jax.random.split(key, 4)
        epsilon = jnp.maximum(1.0 - t / (0.8 * total), cfg.epsilon_end)
        qs = jnp.where(ok[s], q[s], -jnp.inf)
        random = jax.random.categorical(ka, jnp.where(ok[s], 0.0, -jnp.inf))
        a = jnp.where(jax.random.uniform(ke, s.shape) < epsilon, random, jnp.argmax(qs, -1))
        s2 = s + step_of[a]
        best_next = jnp.max(jnp.where(ok[s2], q[s2], -jnp.inf), -1)
        target = -length[a] + jnp.where(s2 == goal, 0.0, cfg.gamma * best_next)  # (2.5)
        q = q.at[s, a].set(target)
        done = (s2 == goal) | (age + 1 >= max_steps)
        s = jnp.where(done, fresh(kr, s.shape[0]), s2)
        return (q, s, jnp.where(done, 0, age + 1), key), jnp.sum(s2 == goal)

    k0, key = jax.random.split(key)
    q = jnp.zeros((n, 8), jnp.float32)
    state = (q, fresh(k0, cfg.agents), jnp.zeros(cfg.agents, jnp.int32), key)
    (q, *_), arrivals = jax.lax.scan(step, state, jnp.arange(steps))
    return q, jnp.sum(arrivals)


def q_learning(problem: GridProblem, cfg: QConfig = QConfig()) -> GridPath:
    """Train Q on batched episodes, then follow it greedily from the start."""
    rows, cols = problem.free.shape
    octile = problem.moves == "octile"
    ok = allowed_moves(problem.free, octile)
    max_steps = cfg.max_steps or 4 * (rows + cols)
    steps = -(-cfg.episodes * max_steps // cfg.agents)  # the step budget of `episodes` full-length episodes
    start, goal = problem.start[0] * cols + problem.start[1], problem.goal[0] * cols + problem.goal[1]
    t0 = time.perf_counter()
    q, arrivals = jax.device_get(_learn(cfg, jnp.asarray(ok), start, goal, jax.random.key(cfg.seed), steps, octile))
    info = {"steps": int(steps * cfg.agents), "arrivals": int(arrivals), "learn_s": time.perf_counter() - t0}
    q = np.where(ok.reshape(-1, 8), q, -np.inf)
    cell, cells, seen = start, [start], {start}
    while cell != goal:
        a = int(np.argmax(q[cell]))
        if not np.isfinite(q[cell, a]):
            return GridPath.failed(f"no move learned out of {(cell // cols, cell % cols)}", **info)
        cell = cell + int(_DR[a]) * cols + int(_DC[a])
        if cell in seen:
            return GridPath.failed(f"the greedy path on Q loops (after {len(cells)} moves): not learned yet", **info)
        seen.add(cell)
        cells.append(cell)
    cells = np.array(cells)
    return GridPath(np.stack([cells // cols, cells % cols], axis=1), info=info)

"""Risk grids against independent references: DBVF vs scipy.sparse.csgraph shortest paths
(BFS and octile, unreachable cells included), inflation vs scipy.ndimage, and every cell
weight a probability before κ and β scale it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from uavjax.grids import risk


def reference_distance(free, goal, octile):
    """Dijkstra from the goal on a graph written out cell by cell (no shared code)."""
    rows, cols = free.shape
    src, dst, w = [], [], []
    for r in range(rows):
        for c in range(cols):
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    a, b = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= a < rows and 0 <= b < cols) or not (free[r, c] and free[a, b]):
                        continue
                    if octile and dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                        continue
                    src.append(r * cols + c)
                    dst.append(a * cols + b)
                    w.append(np.sqrt(2) if (octile and dr and dc) else 1.0)
    g = csr_matrix((w, (src, dst)), shape=(rows * cols, rows * cols))
    d = dijkstra(g, indices=goal[0] * cols + goal[1]).reshape(rows, cols)
    d[~free] = np.inf
    return d


@pytest.mark.parametrize("shape", [(9, 7), (6, 45)], ids=["one_word", "two_words"])
def test_dbvf_equals_scipy_shortest_paths_with_unreachable_cells(shape):
    rng = np.random.default_rng(sum(shape))
    free = rng.random(shape) > 0.3
    free[:, shape[1] // 2] = False  # a wall with one gap ...
    free[1, shape[1] // 2] = True
    free[-2:, -2:] = False  # ... and a walled-off corner: unreachable cells
    free[-1, -1] = True
    goal = (0, 0)
    free[goal] = True
    for moves in ("king", "octile"):
        want = reference_distance(free, goal, moves == "octile")
        got = np.asarray(risk.dbvf(free, goal, moves))
        assert np.isinf(want[-1, -1]) and np.array_equal(np.isinf(got), np.isinf(want))
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-6, atol=1e-5)


def test_batched_dbvf_equals_one_grid_at_a_time():
    rng = np.random.default_rng(0)
    free = rng.random((5, 8, 10)) > 0.25
    goals = np.array([[0, 0], [7, 9], [3, 4], [1, 8], [6, 2]])
    free[np.arange(5), goals[:, 0], goals[:, 1]] = True
    batched = jax.vmap(risk.dbvf)(jnp.asarray(free), jnp.asarray(goals))
    for i in range(5):
        np.testing.assert_array_equal(batched[i], reference_distance(free[i], tuple(goals[i]), False))


def test_inflate_is_the_eight_neighbour_dilation():
    rng = np.random.default_rng(1)
    obstacle = rng.random((12, 15)) > 0.85
    for margin in (1, 2):
        want = binary_dilation(obstacle, structure=np.ones((3, 3)), iterations=margin)
        np.testing.assert_array_equal(risk.inflate(jnp.asarray(obstacle), margin), want)


weights = jax.jit(risk.cell_weights, static_argnums=0)


@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_every_weight_is_a_probability_before_kappa_and_beta(distribution):
    cfg = risk.RiskConfig(distribution=distribution)
    shape = (20, 40)
    distance = risk.dbvf(np.ones(shape, bool), (19, 39))
    if distribution == "uniform":
        h = jnp.stack([risk.next_cell_uniform(shape, (9, 12), 1), risk.next_cell_uniform(shape, (3, 9), 2)])
    else:
        h = jnp.stack([risk.next_cell_gaussian(shape, (9.5, 12.5), (1.0, 2.0)),
                       risk.next_cell_gaussian(shape, (3.0, 9.0), (0.5, 0.5))])
    assert np.allclose(h.sum(axis=(1, 2)), 1)
    w = weights(cfg, distance, jnp.array([8, 10]), h)
    per = [w.w1, w.w2 / cfg.kappa, w.w3 / cfg.beta]
    for x in per:
        assert np.all(x >= 0)
    for k in range(2):  # per intruder, each term is a probability
        one = weights(cfg, distance, jnp.array([8, 10]), h[k : k + 1])
        for x in (one.w1, one.w2 / cfg.kappa, one.w3 / cfg.beta):
            assert np.all((x >= 0) & (x <= 1 + 1e-6))
        assert 0 <= float(one.sigma) <= cfg.p_accurate + 1e-6
    assert float(w.w3.max()) > 0 and float(w.w2.max()) > 0  # the intruders are near: the terms matter
    np.testing.assert_allclose(w.total, w.w1 + w.w2 + w.w3 + distance)


def test_gaussian_weights_are_differentiable_in_the_intruder_state():
    shape = (12, 12)

    def exposure(mean):
        h = risk.next_cell_gaussian(shape, mean, jnp.array([1.5, 1.5]))[None]
        return risk.cell_weights(risk.RiskConfig(), jnp.zeros(shape), (6, 6), h).w3.sum()

    mean = jnp.array([5.2, 7.1])
    g = jax.grad(exposure)(mean)
    eps = 1e-3
    fd = [(exposure(mean.at[i].add(eps)) - exposure(mean.at[i].add(-eps))) / (2 * eps) for i in range(2)]
    np.testing.assert_allclose(g, fd, rtol=2e-2, atol=1e-4)


def test_config_enforces_beta_above_kappa_above_one():
    for kw, field in [(dict(kappa=0.5), "risk.kappa"), (dict(kappa=3.0, beta=2.0), "risk.kappa"),
                      (dict(rho=0.4), "risk.rho"), (dict(distribution="x"), "risk.distribution")]:
        with pytest.raises(ValueError, match=field):
            risk.RiskConfig(**kw)


def test_refinement_gives_the_child_nearest_the_goal_rho():
    w = jnp.arange(1.0, 7.0).reshape(2, 3)
    out = risk.refine(w, (0, 2), 0.75)  # local goal: parent cell (0, 2), centre (0.5, 2.5)
    assert out.shape == (4, 6)
    np.testing.assert_allclose(out[2, 1], 0.75 * 4)  # parent (1, 0): its upper-right child is nearest
    np.testing.assert_allclose(out[3, 0], 0.25 * 4)
    np.testing.assert_allclose(out[0, 1], 0.75 * 1)  # parent (0, 0): upper-right again
    blocks = np.asarray(out).reshape(2, 2, 3, 2).sum(axis=(1, 3))
    np.testing.assert_allclose(blocks, (0.75 + 3 * 0.25) * np.asarray(w))

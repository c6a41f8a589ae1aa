"""`compaction.map_where` against the plain vmap it stands for, alone and under vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavjax.plan.compaction import map_where


def slot(x, y):
    """A slot's work with a pytree in and out (what an LP slot looks like)."""
    return {"sum": jnp.sum(jnp.sin(x) * y["w"]), "scaled": x * y["s"]}


def reference(needed, fallback, x, y):
    out = jax.vmap(slot)(x, y)
    pick = lambda s, f: jnp.where(needed.reshape(needed.shape + (1,) * (s.ndim - 1)), s, f)
    return jax.tree_util.tree_map(pick, out, fallback)


def draws(rng, K):
    x = rng.normal(size=(K, 3))
    y = {"w": rng.normal(size=(K, 3)), "s": rng.normal(size=(K,))[:, None] + 0 * x}
    fallback = {"sum": np.full(K, -7.0), "scaled": np.full((K, 3), 9.0)}
    return x, y, fallback


def whiles(jaxpr):
    """The while_loops of a jaxpr, nested ones included."""
    for e in jaxpr.eqns:
        if e.primitive.name == "while":
            yield e
        for p in e.params.values():
            inner = getattr(p, "jaxpr", p)
            if hasattr(inner, "eqns"):
                yield from whiles(inner)


@pytest.mark.parametrize("chunk", [1, 4, 7, 16])
def test_map_where_solves_the_needed_slots_and_keeps_the_fallback_elsewhere(chunk):
    rng = np.random.default_rng(chunk)
    x, y, fallback = draws(rng, 11)
    needed = rng.random(11) < 0.4
    got = jax.jit(lambda n, f, x, y: map_where(slot, n, f, (x, y), chunk))(needed, fallback, x, y)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12), got,
                           reference(needed, fallback, x, y))
    none = map_where(slot, np.zeros(11, bool), fallback, (x, y), chunk)
    jax.tree_util.tree_map(np.testing.assert_array_equal, none, fallback)


def test_under_vmap_the_batch_shares_the_chunks_and_unbatched_arguments_broadcast():
    rng = np.random.default_rng(0)
    B, K = 5, 6
    x, y, fallback = draws(rng, K)
    xb = rng.normal(size=(B, K, 3))
    needed = rng.random((B, K)) < 0.5
    run = jax.vmap(lambda n, x: map_where(slot, n, fallback, (x, y), 4))
    got = jax.jit(run)(needed, xb)
    want = jax.vmap(lambda n, x: reference(n, fallback, x, y))(needed, xb)
    jax.tree_util.tree_map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12), got, want)
    # one while_loop over the batch's B·K = 30 slots, 4 at a time (a plain vmap of the
    # loop would carry (5, 6, 3) and run as long as the busiest instance)
    loops = list(whiles(jax.make_jaxpr(run)(needed, xb).jaxpr))
    assert [sorted({v.aval.shape for v in e.outvars}) for e in loops] == [[(), (30,), (30, 3)]]
    # a slot's answer does not depend on its batch
    alone = map_where(slot, needed[2], fallback, (xb[2], y), 4)
    jax.tree_util.tree_map(np.testing.assert_array_equal, alone, jax.tree_util.tree_map(lambda a: a[2], got))


def test_a_bad_chunk_is_named():
    with pytest.raises(ValueError, match="chunk: must be >= 1"):
        map_where(slot, np.ones(2, bool), None, (), 0)

"""Solve only the slots that need it: `map_where`, a map over the slots of a batch that
skips the ones whose answer is already known, even under vmap (docs/models.md, "The
closed loop").

A vmapped solve costs the same for every slot, needed or not: a closed loop's re-plan
solves an LP for every vehicle slot, whether the vehicle is padding, has arrived and holds,
or is still flying. `map_where` gathers the needed slots first and solves them `chunk` at
a time in a `while_loop`, so that the cost is that of the needed slots, rounded up to a
chunk. Under `jax.vmap` (the batch of scenarios) its rule folds the batch axis into the
slots, so that the whole batch's needed slots share the chunks: a while_loop under vmap
would otherwise run as long as its busiest instance. Each slot is solved by the same
vmap of `chunk` slots whatever its neighbours, so a slot's answer does not depend on the
batch it is in. Forward-mode only: a while_loop has no reverse-mode derivative.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp


def map_where(fn: Callable, needed: jax.Array, fallback: Any, args: tuple, chunk: int) -> Any:
    """`jax.vmap(fn)(*args)` where needed (K,) bool, fallback's slots (pytree of (K, ...))
    elsewhere. args: a tuple of pytrees with leading axis K (fn takes one slot of each);
    fn's output has fallback's structure, each leaf one slot of fallback's. chunk: the
    slots solved at a time (static)."""
    if chunk < 1:
        raise ValueError(f"chunk: must be >= 1, got {chunk}")

    @jax.custom_batching.custom_vmap
    def run(needed, fallback, args):
        return _compacted(fn, chunk, needed, fallback, args)

    @run.def_vmap
    def rule(axis_size, in_batched, needed, fallback, args):
        # the batch's slots become one list of slots: (B, K, ...) -> (B·K, ...)
        def fold(a, batched):
            a = a if batched else jnp.broadcast_to(a, (axis_size,) + a.shape)
            return a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:])  # not -1: a slot may have no size

        flat = jax.tree_util.tree_map(fold, (needed, fallback, args), tuple(in_batched))
        out = run(*flat)
        K = needed.shape[-1]
        unfold = lambda a: a.reshape((axis_size, K) + a.shape[1:])
        out = jax.tree_util.tree_map(unfold, out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return run(needed, fallback, args)


def _compacted(fn, chunk, needed, fallback, args):
    needed, fallback, args = jax.tree_util.tree_map(jnp.asarray, (needed, fallback, args))
    K = needed.shape[0]
    chunk = max(1, min(chunk, K))  # a chunk wider than the slots would solve padding only
    n_chunks = -(-K // chunk)
    # the needed slots first, in their order; the tail padded with K (out of range: dropped)
    order = jnp.argsort(~needed, stable=True)
    order = jnp.concatenate([order, jnp.full(n_chunks * chunk - K, K, order.dtype)])
    count = jnp.sum(needed)

    def body(state):
        i, out = state
        slots = jax.lax.dynamic_slice(order, (i * chunk,), (chunk,))
        take = jnp.minimum(slots, K - 1)
        keep = (slots < K) & needed[take]
        solved = jax.vmap(fn)(*jax.tree_util.tree_map(lambda a: a[take], args))

        def put(o, s):
            mask = keep.reshape((chunk,) + (1,) * (s.ndim - 1))
            return o.at[slots].set(jnp.where(mask, s, o[take]), mode="drop")

        return i + 1, jax.tree_util.tree_map(put, out, solved)

    _, out = jax.lax.while_loop(lambda s: s[0] * chunk < count, body, (jnp.asarray(0), fallback))
    return out

"""Branch decisions shared by the members of a ``vmap``-ped batch.

Under ``vmap`` a ``lax.cond`` (or ``lax.switch``) whose predicate differs between the members
becomes a select: every branch runs for every member at every step. The engine's branches are
costly and rare -- a neighbour-list rebuild every ~10 steps, the history remap with it, the feed's
cell census while a body is due -- so a batch (``jaxdem.batch``) would rebuild every member's list
at every step.

The functions here are the identity on one run. Under ``vmap`` they reduce their argument over
the batch axis and return it *unbatched* (``jax.custom_batching.custom_vmap``), so a ``lax.cond``
on the result stays a branch: it runs when some member needs it. Inside the branch each member
then selects its own result (``select``), so every member's values are exactly those of its own
run: a member that did not need the branch keeps its old values bit for bit.

    need = jnp.any(moved > threshold)                       # per member
    nbrs = lax.cond(any_member(need), lambda a: select(need, rebuild(a), nbrs), lambda a: nbrs, arg)

``max_member`` does the same for an integer branch index (a ``lax.switch`` level): every member
takes the largest level any member needs, for branches that all give the same result.

The arguments are booleans or integers (no tangents), so ``jvp``, ``grad`` and ``jax.checkpoint``
pass through them unchanged, batched or not (tested).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

__all__ = ["any_member", "max_member", "select"]


def _shared(reduce, doc: str):
    """The identity on one run; under ``vmap``, ``reduce`` over the batch axis, unbatched."""
    @custom_vmap
    def shared(x):
        return x

    @shared.def_vmap
    def _rule(axis_size, in_batched, x):
        (batched,) = in_batched
        return (reduce(x) if batched else x), False

    shared.__doc__ = doc
    return shared


any_member = _shared(jnp.any, "() bool -> () bool: ``pred`` on one run; under ``vmap``, whether any member's "
                              "is true (unbatched).")
max_member = _shared(jnp.max, "() int -> () int: ``index`` on one run; under ``vmap``, the largest over the "
                              "members (unbatched).")


def select(pred, on_true, on_false):
    """``on_true`` where ``pred`` (() bool) else ``on_false``, leaf by leaf over equal pytrees."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)

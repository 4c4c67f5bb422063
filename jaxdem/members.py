"""Branch decisions shared by the members of a ``vmap``-ped batch.

Under ``vmap`` a ``lax.cond`` (or ``lax.switch``) whose predicate differs between the members
becomes a select: every branch runs for every member at every step. The engine's branches are
costly and rare -- a neighbour-list rebuild every ~10 steps, the history remap with it, the feed's
cell census while a body is due -- so a batch (``jaxdem.batch``) would rebuild every member's list
at every step.

The functions here are the identity on one run. Under ``vmap`` they reduce their argument over
the batch axis and return it *unbatched* (``jax.custom_batching.custom_vmap``), so a ``lax.cond``
on the result stays a branch: it runs when some member needs it. Inside the branch each member
then takes its own result (``taken``), so every member's values are exactly those of its own
run: a member that did not need the branch keeps its old values bit for bit.

    need = jnp.any(moved > threshold)                       # per member
    nbrs = lax.cond(any_member(need), lambda a: taken(need, rebuild(a), nbrs), lambda a: nbrs, arg)

A branch whose result equals its input for a member that did not need it (the history remap onto
an unchanged list is the identity) needs no ``taken`` at all.

``max_member`` does the same for an integer branch index (a ``lax.switch`` level): every member
takes the largest level any member needs, for branches that all give the same result.

The arguments are booleans or integers (no tangents), so ``jvp``, ``grad`` and ``jax.checkpoint``
pass through them unchanged, batched or not (tested).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

__all__ = ["any_member", "max_member", "taken"]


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


@custom_vmap
def _kept(pred, new, old):
    return new


@_kept.def_vmap
def _kept_rule(axis_size, in_batched, pred, new, old):
    bp, bn, bo = in_batched
    new = new if bn else jnp.broadcast_to(new, (axis_size,) + new.shape)
    old = old if bo else jnp.broadcast_to(old, (axis_size,) + old.shape)
    pred = pred if bp else jnp.broadcast_to(pred, (axis_size,))
    return jnp.where(pred.reshape((axis_size,) + (1,) * (new.ndim - 1)), new, old), True


def taken(pred, new, old):
    """Inside a branch taken on ``any_member(pred)``: ``new`` on one run (the branch runs only when
    ``pred`` holds); under ``vmap`` each member's ``new`` where its ``pred`` holds, else its ``old``,
    leaf by leaf over equal pytrees. On one run ``old`` is not read: a select there keeps the old
    buffers alive beside the new ones and costs the scan its in-place carry (measured: the drum at
    2 000 spheres ran 1.7x slower). The leaves pass with their gradients stopped (the batching rule
    has no derivative): for integer data and for values that only decide branches, such as a
    neighbour list's reference positions."""
    stop = jax.lax.stop_gradient
    return jax.tree_util.tree_map(lambda a, b: _kept(pred, stop(a), stop(b)), new, old)

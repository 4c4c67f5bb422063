"""Many independent runs advanced together, the batch sharded across devices with JAX's sharding.

A user's unit of scale is many runs of one case: Box-Behnken points, mixture plans, optimiser
windows. They have the same static sizes (slots N, walls, modules), so they stack into one pytree
with a leading batch axis B and advance as one program: ``vmap`` over the batch inside
``jax.shard_map`` over a one-axis device mesh (``"batch"``), each device advancing B / D members
with no communication.

    systems = batch.stack([set_design(sep.system, d) for d in designs])
    states = batch.stack([sep.state] * len(designs))
    final = batch.drive(systems, states, n_steps, step_fn=sep.step)

Devices: ``jax.devices()``, the largest count that divides B. On one CPU,
``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (set before JAX starts) gives two; on a
machine with several GPUs the same call shards over them; over several hosts, call
``jax.distributed.initialize()`` in every process first: ``jax.devices()`` then lists every
host's devices and the same mesh spans them (each process must pass the same global batch).

The driver is ``engine.run``'s loop for a batch: after each segment every member's error bits
are read; a member whose neighbour list overflowed gets room for what overflowed (``engine.grow_neighbours``), all
members are padded to the widest list (sentinel slots, zero history: no pair is added or lost,
tested against the members' own sequential runs) and the segment is re-run from its start;
``engine.check`` (non-finite values, escaped particles) raises naming the member.

Cost under ``vmap``. A ``lax.cond`` whose predicate differs between members would become a
select that runs both branches for every member at every step (a neighbour-list rebuild every
step). The engine's branches decide on ``jaxdem.members``' shared predicates instead: the list
rebuild, the history remap and the feed's cell census run when some member needs them, each member
keeping its own values otherwise, and the pair stage takes the largest buffer any member needs
(its levels agree bit for bit). So every member's run is its own, and the extra work of a batch
is a branch taken for all when one member needs it. Measured by ``experiments/bench_batch.py``
(``experiments/results/bench/batch_*.json``).
"""
from __future__ import annotations

import functools
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from . import errors
from .engine import State, System, _segment, check, grow_neighbours, overflow_kind, step
from .errors import SimulationError
from .pytree import replace


def stack(members: Sequence):
    """One pytree with a leading batch axis from ``members`` of equal structure (static fields
    equal: same slots, walls, modules, neighbour spec). States of different list widths are
    padded to the widest first (``common_width``)."""
    members = list(members)
    if not members:
        raise ValueError("members: need at least one pytree to stack, got none")
    if isinstance(members[0], State):
        members = common_width(members)
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *members)


def unstack(batch, size: int | None = None) -> list:
    """The members of a stacked pytree (inverse of ``stack``)."""
    size = size if size is not None else jax.tree_util.tree_leaves(batch)[0].shape[0]
    return [jax.tree_util.tree_map(lambda a: a[b], batch) for b in range(size)]


def common_width(states: Sequence[State]) -> list[State]:
    """The states with their neighbour lists padded to the widest list and largest cell capacity.

    Padding appends sentinel slots (index N, zero history): the pair stage skips them and a
    rebuild fills the first slots of a row in the same order at any width, so each member's
    dynamics is unchanged."""
    k = max(int(s.nbrs.idx.shape[1]) for s in states)
    cells = max(int(s.nbrs.cell_list_capacity) for s in states)
    out = []
    for s in states:
        n, w = s.nbrs.idx.shape
        pad = k - w
        idx = jnp.pad(s.nbrs.idx, ((0, 0), (0, pad)), constant_values=n)
        hist = jax.tree_util.tree_map(lambda a: jnp.pad(a, ((0, 0), (0, pad)) + ((0, 0),) * (a.ndim - 2)),
                                      s.pair_hist)
        out.append(replace(s, nbrs=s.nbrs.set(idx=idx, max_occupancy=k, cell_list_capacity=cells), pair_hist=hist))
    return out


def devices_for(size: int, devices: Sequence | None = None) -> list:
    """The first D of ``devices`` (default ``jax.devices()``), D the largest count dividing ``size``."""
    devices = list(devices if devices is not None else jax.devices())
    d = max(k for k in range(1, len(devices) + 1) if size % k == 0)
    return devices[:d]


@functools.lru_cache(maxsize=64)  # one program per (segment, step, mesh): a later drive() reuses it
def _sharded_segment(n: int, step_fn: Callable, mesh: Mesh):
    spec = PartitionSpec("batch")

    def local(systems, states):  # the members on one device
        return jax.vmap(lambda sy, st: _segment(sy, st, n, step_fn)[0])(systems, states)

    # check_vma off: the members never communicate, and the engine's conds (list rebuilt or kept)
    # mix per-member and constant values, which the varying-axis checker would make us annotate
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False))


def drive(systems: System, states: State, n_steps: int, segment: int = 200, step_fn: Callable = step,
          max_retries: int = 8, devices: Sequence | None = None, callback: Callable | None = None) -> State:
    """Advance every member of ``states`` (stacked, batch axis first) ``n_steps`` with its own
    member of ``systems`` (stacked the same way), ``segment`` steps per compiled call, the batch
    sharded over ``devices_for(B)``. Overflowed lists are enlarged and the segment re-run (module
    docstring); ``callback(states, steps_done)`` after each accepted segment. Returns the states."""
    if n_steps < 0 or segment <= 0:
        raise ValueError(f"n_steps: must be >= 0 and segment > 0, got n_steps={n_steps}, segment={segment}")
    size = int(states.step.shape[0])
    mesh = Mesh(np.array(devices_for(size, devices)), ("batch",))
    members_sys = unstack(systems, size)
    done = 0
    while done < n_steps:
        n = min(segment, n_steps - done)
        for attempt in range(max_retries + 1):
            # jit retraces on a new list width or cell capacity (shapes and static fields)
            new = _sharded_segment(n, step_fn, mesh)(systems, states)
            overflow = (np.asarray(new.error) & errors.NEIGHBOUR_OVERFLOW) != 0
            if not overflow.any():
                break
            members, tried = unstack(states, size), unstack(new, size)
            grown = [grow_neighbours(members_sys[b], m, overflow_kind(tried[b].nbrs), 8 * 2 ** attempt)
                     if overflow[b] else m for b, m in enumerate(members)]
            states = stack(grown)
        else:
            raise SimulationError(f"neighbour list still overflows after {max_retries} reallocations "
                                  f"(members {np.flatnonzero(overflow).tolist()})")
        for b, m in enumerate(unstack(new, size)):
            try:
                check(m)
            except SimulationError as e:
                raise SimulationError(f"batch member {b}: {e}") from e
        states = new
        done += n
        if callback is not None:
            callback(states, done)
    return states

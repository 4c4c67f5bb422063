"""Neighbour search with jax-md's cell-list neighbour list (Dense format) and pair-history remapping.

* ``allocate`` runs on the host (it sizes the buffers: capacity = occupancy x multiplier);
  ``update`` is jitted and sets jax-md's overflow bit when a buffer is too small. The driver
  (``engine.run``) checks the bit after each segment, reallocates with more capacity and
  re-runs the segment from its start, so no contact is ever dropped silently.
* The list holds, for particle i, the indices j of all particles within cutoff + skin, padded
  with the sentinel N. jax-md rebuilds when a particle has moved more than skin / 2.
* Inactive slots are parked on a lattice outside the domain whose cells fold (jax-md hashes cells
  modulo the grid) onto distinct cells, so they never crowd one cell.
* Periodic along x (``period`` > 0, the box's x length): positions are not wrapped; jax-md's
  cell hashing folds them into the box and the metric takes the nearest x image, so a pair
  across the seam is listed like any other. Parking then shifts along y (a free axis).
* Spheres of one rigid body (``Particles.body`` >= 0, fixed per slot for the whole run) never
  touch each other, so ``groups`` (the body of every slot, static) masks them out of the list
  (jax-md's ``custom_mask_function``): a seed's 13 clump members would otherwise fill up to 12
  slots of each member's row, every one of them skipped by the pair stage.
* When a rebuild changes the list, the per-slot contact history (tangential spring etc.) is
  moved to the new slot of the same partner (``remap_history``): it survives rebuilds.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space


@dataclasses.dataclass(frozen=True)
class NeighbourSpec:
    """Static description of the search: domain box, cutoff (max contact distance), skin."""

    lo: tuple  # domain lower corner (m)
    hi: tuple  # domain upper corner (m)
    cutoff: float  # largest centre distance at which two particles can interact
    skin: float  # extra distance; the list is valid until a particle moves skin/2
    capacity_multiplier: float = 1.5
    period: float = 0.0  # x period (m): 0 free space, else equal to the box's x length
    groups: tuple = ()  # (N,) rigid body of each slot (-1: none); () lists every pair

    @property
    def box(self) -> np.ndarray:
        return np.asarray(self.hi, float) - np.asarray(self.lo, float)

    def allocator(self):
        """``allocate(positions, extra_capacity=0) -> NeighborList`` (host side).

        Memoised per spec, and the cell-list functions that jax-md creates afresh at every
        allocation are swapped for one memoised copy (their behaviour depends on the spec only):
        the list's static fields are then identical across builds of the same case, so a second
        build, or a calibration loop that rebuilds, reuses the compiled step instead of retracing.
        """
        return _allocator(self)

    def displacement(self):
        """jax-md displacement: free, or the nearest image along x when periodic."""
        free, _ = space.free()
        if not self.period:
            return free
        period = self.period

        def displacement(ra, rb, **kw):
            d = free(ra, rb, **kw)
            return d.at[0].set(d[0] - period * jnp.round(d[0] / period))

        return displacement

    def same_body_mask(self):
        """``mask(idx) -> idx`` for jax-md: candidates of the same rigid body as the row's sphere
        replaced by the sentinel N (None without ``groups``). Shapes: idx (N, C) int32."""
        if not self.groups:
            return None
        g = np.asarray(self.groups + (-1,), np.int32)  # the sentinel slot N belongs to no body

        def mask(idx):
            n = idx.shape[0]
            table = jnp.asarray(g)
            own = table[:n, None]
            same = (own >= 0) & (table[idx] == own)
            return jnp.where(same, n, idx)

        return mask

    def make(self):
        displacement = self.displacement()
        return partition.neighbor_list(displacement, jnp.asarray(self.box), self.cutoff, dr_threshold=self.skin,
                                       capacity_multiplier=self.capacity_multiplier,
                                       custom_mask_function=self.same_body_mask(),
                                       format=partition.NeighborListFormat.Dense)

    def park_positions(self, n: int) -> np.ndarray:
        """(n, 3) parking spots, relative to ``lo``, one per folded cell, outside the box."""
        box = self.box
        cell = self.cutoff + self.skin
        per = np.maximum(np.floor(box / cell), 1).astype(int)
        size = box / per
        k = np.arange(n)
        ix = k % per[0]
        iy = (k // per[0]) % per[1]
        iz = (k // (per[0] * per[1])) % per[2]
        layer = k // (per[0] * per[1] * per[2])
        grid = np.stack([ix, iy, iz], 1) * size + 0.5 * size
        # Shift by whole box lengths (so cells fold onto distinct cells) and far away, along a
        # free axis (a periodic axis would fold the spots back next to real particles).
        axis = 1 if self.period else 0
        grid[:, axis] += box[axis] * (3 + 2 * layer)
        return grid


@functools.lru_cache(maxsize=64)
def _allocator(spec: NeighbourSpec):
    fns = spec.make()
    cell_fns = partition.cell_list(jnp.asarray(spec.box), spec.cutoff + spec.skin, spec.capacity_multiplier)

    def allocate(positions, extra_capacity: int = 0):
        nbrs = fns.allocate(positions, extra_capacity=extra_capacity)
        if nbrs.cell_list_fn is not None:
            # jax-md adds the same extra to the cell list's capacity as to the list width; every
            # rebuild costs N x 27 x cell capacity, so the cell list grows by a quarter of it only
            # (it is sized from the same positions, so it holds them; an overflow reallocates again)
            cells = cell_fns.allocate(positions, extra_capacity=int(extra_capacity) // 4)
            nbrs = nbrs.set(cell_list_fn=cell_fns, cell_list_capacity=cells.cell_capacity)
        return nbrs

    return allocate


def search_positions(pos, active, lo, park):
    """Positions handed to the neighbour list: shifted by ``lo``; inactive slots parked."""
    return jnp.where(active[:, None], pos - lo, park)


def remap_history(old_idx, new_idx, hist):
    """Move per-slot history (leaves of shape (N, K_old, ...)) to the new list (N, K_new).

    A new slot (i, k) takes the history of the old slot of i with the same partner j; new
    partners start from zero. O(N K_old K_new), done only when the list changed.
    """
    n = old_idx.shape[0]
    if old_idx.shape[1] == 0 or new_idx.shape[1] == 0:  # an empty list: nothing to carry over
        return jax.tree_util.tree_map(lambda leaf: jnp.zeros(new_idx.shape + leaf.shape[2:], leaf.dtype), hist)
    match = (old_idx[:, None, :] == new_idx[:, :, None]) & (new_idx[:, :, None] < n)  # (N, Kn, Ko)
    # a partner sits in at most one old slot, so a gather of that slot (integer work) replaces a
    # one-hot matrix product (float work per history channel); 2-3x cheaper on CPU
    found = jnp.any(match, axis=-1)
    src = jnp.argmax(match, axis=-1)

    def move(leaf):
        picked = jnp.take_along_axis(leaf, src.reshape(src.shape + (1,) * (leaf.ndim - 2)), axis=1)
        return jnp.where(found.reshape(found.shape + (1,) * (leaf.ndim - 2)), picked, 0.0).astype(leaf.dtype)

    return jax.tree_util.tree_map(move, hist)

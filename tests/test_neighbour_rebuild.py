"""``neighbours.rebuild_dense`` against jax-md's own Dense cell-list rebuild, row by row as sets of
partners (full rows; half rows against jax-md's rows filtered to their owned pairs by a per-row
loop), its overflow bits (a cell, a column of three cells, a row), the ownership rule, the
parked-slot trigger rule of ``neighbours._update_dense``, and ``remap_history`` against a
per-row dictionary.

Cases: free and x-periodic boxes, with and without rigid-body groups, float32 and float64,
inactive slots parked, and capacities too small (the overflow bits must be jax-md's).
"""
import jax

jax.config.update("jax_enable_x64", True)  # as the other engine tests; float32 cases pass their dtype

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from jax_md import partition

from jaxdem.contact import ContactHistory
from jaxdem.neighbours import (HALF_SHARE, NeighbourSpec, column_capacity, owns, rebuild_dense, remap_history,
                               search_positions, sized_cell_capacity)


def _case(n, periodic, grouped, dtype, seed=0, parked=0):
    rng = np.random.default_rng(seed)
    box = np.array([0.0314, 0.12, 0.12]) if periodic else np.array([0.06, 0.06, 0.06])
    groups = tuple(int(g) for g in (np.arange(n) // 7 - 1)) if grouped else ()
    spec = NeighbourSpec(lo=(0.0, 0.0, 0.0), hi=tuple(box), cutoff=0.0048, skin=0.0012,
                         period=float(box[0]) if periodic else 0.0, groups=groups)
    pos = rng.random((n, 3)) * box
    pos[:, 1:] = 0.5 * box[1:] + (rng.random((n, 2)) - 0.5) * 0.04  # a dense band: full cells
    if periodic:
        pos[:, 0] += rng.integers(-2, 3, n) * box[0]  # unwrapped x, as the engine keeps it
    active = np.ones(n, bool)
    active[:parked] = False
    park = jnp.asarray(spec.park_positions(n), dtype)
    return spec, jnp.asarray(pos, dtype), jnp.asarray(active), park, rng


def _jaxmd_update(spec, nbrs, pos):
    """The same list state rebuilt by jax-md's own update (its closure, our capacities)."""
    jm = spec.make().allocate(pos)
    return jax.jit(lambda p, nb: nb.update(p))(pos, nbrs.set(update_fn=jm.update_fn))


def _owned_rows(full, width):
    """Reference half rows: each of jax-md's full rows with its owned partners only, in order
    (the rule spelled out: row i keeps j when j > i and i + j is even, or j < i and i + j odd)."""
    n = full.shape[0]
    out = np.full((n, width), n, np.int64)
    for i in range(n):
        kept = [j for j in full[i] if j < n and ((j > i and (i + j) % 2 == 0) or (j < i and (i + j) % 2 == 1))]
        out[i, :min(width, len(kept))] = kept[:width]
    return out


def _rows(idx):
    """Each row's partners as a sorted tuple (sentinel dropped); rows hold no repeats."""
    idx = np.asarray(idx)
    n = idx.shape[0]
    out = [tuple(sorted(int(j) for j in r if j < n)) for r in idx]
    assert all(len(set(r)) == len(r) for r in out)
    return out


def test_owns_takes_one_slot_of_each_pair_and_half_of_each_row():
    i, j = np.meshgrid(np.arange(300), np.arange(300), indexing="ij")
    o = np.asarray(owns(jnp.asarray(i), jnp.asarray(j)))
    off = i != j
    assert np.all((o ^ o.T)[off])  # exactly one of (i, j), (j, i)
    share = o.sum(1, where=off) / 299.0
    assert share.min() > 0.49 and share.max() < 0.51  # row 0 as much as row 299


@pytest.mark.parametrize("periodic,grouped,x64", [(False, False, False), (True, False, False),
                                                  (True, True, False), (True, True, True)])
def test_rebuild_has_jaxmds_partners(periodic, grouped, x64):
    dtype = jnp.float64 if x64 else jnp.float32
    spec, pos, active, park, rng = _case(1200, periodic, grouped, dtype, parked=40)
    full = dataclasses.replace(spec, half=False)
    q = search_positions(pos, active, jnp.zeros(3, dtype), park)
    nbrs = full.allocator()(q)
    moved = q + jnp.asarray(rng.normal(size=q.shape) * 1e-3, dtype) * active[:, None]
    update = jax.jit(lambda p, nb: nb.update(p))
    ours = update(moved, nbrs)
    theirs = _jaxmd_update(full, nbrs, moved)
    assert int(ours.error.code) == int(theirs.error.code) == 0
    assert ours.idx.shape == theirs.idx.shape
    assert _rows(ours.idx) == _rows(theirs.idx)
    assert (np.asarray(ours.idx) < 1200).sum() > 5 * 1200  # the rows are not empty
    if periodic:  # pairs across the x seam (the wrapped column) are among them
        x = np.asarray(moved)[:, 0] % spec.period
        seam = [(i, j) for i, r in enumerate(_rows(ours.idx)) for j in r if abs(x[i] - x[j]) > 0.5 * spec.period]
        assert len(seam) > 100
    # the half list: allocated from the same positions (jax-md's rows filtered, slot for slot),
    # rebuilt at the moved ones (the same sets)
    half = spec.allocator()(q)
    assert half.idx.shape[1] == max(int(np.ceil(HALF_SHARE * nbrs.idx.shape[1])),
                                    int(np.max(np.sum(_owned_rows(np.asarray(nbrs.idx), 999) < 1200, 1))))
    np.testing.assert_array_equal(np.asarray(half.idx), _owned_rows(np.asarray(nbrs.idx), half.idx.shape[1]))
    got = update(moved, half)
    assert int(got.error.code) == 0
    assert _rows(got.idx) == _rows(_owned_rows(np.asarray(theirs.idx), half.idx.shape[1]))
    # each pair of the full rows sits in exactly one half row
    n_half, n_full = (np.asarray(got.idx) < 1200).sum(), (np.asarray(theirs.idx) < 1200).sum()
    assert 2 * n_half == n_full


@pytest.mark.parametrize("which", ["cell", "row"])
def test_overflow_bits_are_jaxmds(which):
    spec, pos, active, park, rng = _case(1200, True, False, jnp.float32)
    spec = dataclasses.replace(spec, half=False)
    nbrs = spec.allocator()(pos)
    if which == "cell":
        small = nbrs.set(cell_list_capacity=nbrs.cell_list_capacity // 3)
    else:
        k = nbrs.max_occupancy // 3
        small = nbrs.set(max_occupancy=k, idx=nbrs.idx[:, :k])
    moved = pos + 2e-3
    ours = jax.jit(lambda p, nb: nb.update(p))(moved, small)
    theirs = _jaxmd_update(spec, small, moved)
    assert int(ours.error.code) == int(theirs.error.code) != 0
    assert bool(ours.did_buffer_overflow)
    if which == "row":  # a full row keeps K of its partners
        complete = _rows(jax.jit(lambda p, nb: nb.update(p))(moved, nbrs).idx)
        got = _rows(ours.idx)
        assert all(set(g) <= set(c) and len(g) == min(k, len(c)) for g, c in zip(got, complete))


def test_a_column_past_its_run_capacity_flags_the_cell_list():
    """Every cell within its capacity C, but three cells along x together past floor(1.5 C): the
    column cannot be read whole, so the rebuild sets jax-md's cell-list bit (the driver then grows
    C); with C one larger the same column fits and the rows are jax-md's."""
    spec = NeighbourSpec(lo=(0.0, 0.0, 0.0), hi=(0.06, 0.06, 0.06), cutoff=0.0048, skin=0.0012, half=False)
    rng = np.random.default_rng(3)
    g = (np.arange(10) + 0.5) * 0.006
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    d = np.abs(lattice - 0.027)
    lattice = lattice[~((d[:, 0] < 0.007) & (d[:, 1] < 0.001) & (d[:, 2] < 0.001))]  # cells (3..5, 4, 4) cleared
    column = np.concatenate([np.array([x, 0.027, 0.027]) + (rng.random((4, 3)) - 0.5) * 0.004
                             for x in (0.021, 0.027, 0.033)])  # 4 spheres in each of 3 cells along x
    pos = jnp.asarray(np.concatenate([column, lattice]))
    moved = pos + 0.7 * spec.skin  # past skin / 2: the update rebuilds, every sphere in its cell
    nbrs = spec.allocator()(pos)
    update = jax.jit(lambda p, nb: nb.update(p))
    fits = update(moved, nbrs.set(cell_list_capacity=8))  # floor(1.5 x 8) = 12 = the column
    assert int(fits.error.code) == 0
    np.testing.assert_array_equal(np.asarray(fits.reference_position), np.asarray(moved))
    assert _rows(fits.idx) == _rows(_jaxmd_update(spec, nbrs, moved).idx)
    small = update(moved, nbrs.set(cell_list_capacity=7))  # every cell fits, the column does not
    assert int(small.error.code) & int(partition.PEC.CELL_LIST_OVERFLOW) and bool(small.did_buffer_overflow)
    # the allocation sizes C for its positions' columns with jax-md's margin (its own 1.5 x 4 = 6
    # would not hold 12): 1.5 x 8
    assert column_capacity(spec, pos) == 8 and sized_cell_capacity(spec, pos) == nbrs.cell_list_capacity == 12
    assert int(update(moved, nbrs).error.code) == 0


@pytest.mark.parametrize("which", ["cell", "row"])
def test_half_list_overflow_sets_the_bits(which):
    """The half list's own buffers too small: jax-md's bit for the one that overflowed; a full
    half row keeps its first K owned partners."""
    spec, pos, active, park, rng = _case(1200, True, False, jnp.float32)
    nbrs = spec.allocator()(pos)
    moved = pos + 2e-3
    update = jax.jit(lambda p, nb: nb.update(p))
    wide = update(moved, nbrs)
    assert int(wide.error.code) == 0
    if which == "cell":
        small = nbrs.set(cell_list_capacity=nbrs.cell_list_capacity // 3)
        bit = int(partition.PEC.CELL_LIST_OVERFLOW)
    else:
        k = nbrs.max_occupancy // 3
        small = nbrs.set(max_occupancy=k, idx=nbrs.idx[:, :k])
        bit = int(partition.PEC.NEIGHBOR_LIST_OVERFLOW)
    got = update(moved, small)
    assert int(got.error.code) & bit and bool(got.did_buffer_overflow)
    if which == "row":
        assert all(set(g) <= set(w) and len(g) == min(k, len(w)) for g, w in zip(_rows(got.idx), _rows(wide.idx)))


def test_parked_slots_do_not_trigger_and_new_ones_do():
    spec, pos, active, park, rng = _case(600, True, True, jnp.float32)
    zero = jnp.zeros(3, jnp.float32)
    nbrs = spec.allocator()(search_positions(pos, active, zero, park))
    update = jax.jit(lambda p, nb: nb.update(p))
    # slot 5 leaves (sieved): it jumps to its park, nothing else moves -> no rebuild
    gone = active.at[5].set(False)
    after = update(search_positions(pos, gone, zero, park), nbrs)
    np.testing.assert_array_equal(np.asarray(after.reference_position), np.asarray(nbrs.reference_position))
    # ... and the pairs it still sits in are harmless only because the pair stage drops them:
    assert (np.asarray(after.idx) == 5).any()
    # slot 5 returns (a feed inserting into a slot): it jumps out of its park -> rebuild
    back = update(search_positions(pos, active, zero, park), after)
    np.testing.assert_array_equal(np.asarray(back.reference_position), np.asarray(pos))
    # a real particle moving past skin / 2 rebuilds as in jax-md
    step = pos.at[7, 2].add(0.51 * spec.skin)
    np.testing.assert_array_equal(np.asarray(update(step, nbrs).reference_position), np.asarray(step))
    small = pos.at[7, 2].add(0.49 * spec.skin)
    np.testing.assert_array_equal(np.asarray(update(small, nbrs).reference_position), np.asarray(pos))


@pytest.mark.parametrize("k_old,k_new", [(9, 12), (12, 7), (10, 10)])
def test_remap_history_follows_each_partner(k_old, k_new):
    """Each new slot (i, t) holds the history the old list kept for the same pair (i, j), new
    pairs and sentinel slots hold zeros: checked entry by entry against a dictionary per row,
    with the lists' widths changing either way (a reallocation) and partners reordered."""
    n, rng = 300, np.random.default_rng(4)

    def rows(k):
        idx = np.full((n, k), n, np.int32)
        for i in range(n):
            m = rng.integers(0, k + 1)
            idx[i, :m] = rng.choice(np.delete(np.arange(40), i % 40), m, replace=False) + 40 * (i // 40 > 3)
        return idx

    old, new = rows(k_old), rows(k_new)
    new[:50, :3] = old[:50, :3][:, ::-1]  # guaranteed survivors, in a new order
    hist = ContactHistory(shear=jnp.asarray(rng.normal(size=(n, k_old, 3))), touching=jnp.asarray(rng.random((n, k_old))),
                          impact_speed=jnp.asarray(rng.random((n, k_old))), max_overlap=jnp.asarray(rng.random((n, k_old))))
    got = jax.jit(remap_history)(jnp.asarray(old), jnp.asarray(new), hist)
    survivors = 0
    for leaf_old, leaf_new in zip(hist, got):
        want = np.zeros(leaf_new.shape)
        for i in range(n):
            slot = {int(j): t for t, j in enumerate(old[i]) if j < n}
            for t, j in enumerate(new[i]):
                if j < n and int(j) in slot:
                    want[i, t] = np.asarray(leaf_old)[i, slot[int(j)]]
                    survivors += 1
        np.testing.assert_array_equal(np.asarray(leaf_new), want)
    assert survivors >= 4 * 150


def test_cell_occupancy_counts_the_fullest_cell():
    """Seven spheres placed inside one cell (cell side cutoff + skin = 6 mm), the rest of a
    sparse lattice one per cell, parked slots spread one per folded cell: the count is 7; jax-md's
    allocation (capacity = multiplier x fullest cell) agrees."""
    from jaxdem.neighbours import cell_occupancy
    box = (0.06, 0.06, 0.06)
    spec = NeighbourSpec(lo=(0.0, 0.0, 0.0), hi=box, cutoff=0.0048, skin=0.0012)
    g = (np.arange(10) + 0.5) * 0.006
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)[:500]
    pos[:7] = 0.0553 + 0.0004 * np.arange(7)[:, None]  # all in cell (9, 9, 9), which no lattice point holds
    active = np.ones(len(pos), bool)
    active[-20:] = False
    park = jnp.asarray(spec.park_positions(len(pos)))
    got = int(cell_occupancy(spec, jnp.asarray(pos), jnp.asarray(active), jnp.zeros(3), park))
    assert got == 7
    nbrs = spec.allocator()(search_positions(jnp.asarray(pos), jnp.asarray(active), jnp.zeros(3), park))
    assert nbrs.cell_list_capacity == int(7 * spec.capacity_multiplier)

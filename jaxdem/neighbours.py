"""Neighbour search with jax-md's cell-list neighbour list (Dense format) and pair-history remapping.

* ``allocate`` runs on the host (it sizes the buffers: capacity = occupancy x multiplier);
  ``update`` is jitted and sets jax-md's overflow bit when a buffer is too small. The driver
  (``engine.run``) checks the bit after each segment, reallocates with more capacity and
  re-runs the segment from its start, so no contact is ever dropped silently.
* The list is a half list (``NeighbourSpec.half``, the default): each pair within cutoff + skin
  sits in one row only, the row of its owner (``owns``), as partner indices padded with the
  sentinel N (jax-md's Dense layout; ``half=False`` keeps jax-md's full rows, each pair twice).
  Why: every per-step pass of the pair stage and the history remap runs over N x width slots,
  and half rows need about 0.6 of the width (``HALF_SHARE``). A box too small for jax-md's cell
  list keeps jax-md's own (full) rows; the pair stage takes the owned slot of either kind.
  The list is rebuilt when a particle that is not parked has moved more than skin / 2
  (``_update_dense``; jax-md's trigger counts parked slots too). The rebuild is ``rebuild_dense``:
  the partners of jax-md's Dense cell-list rows (its owned ones; tested against it), read from
  columns of three cells, in another order. jax-md still allocates (host side: the capacities).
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
from jax import lax
from jax_md import partition, space

from .members import any_member, taken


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
    half: bool = True  # each pair in its owner's row only (``owns``); False: jax-md's full rows

    @property
    def box(self) -> np.ndarray:
        return np.asarray(self.hi, float) - np.asarray(self.lo, float)

    def allocator(self):
        """``allocate(positions, extra_capacity=0, min_width=0, min_cell_capacity=0) -> NeighborList``
        (host side): sized from ``positions`` (jax-md: occupancy x ``capacity_multiplier`` +
        extra; a half list ``half_width`` of that), then widened to at least ``min_width`` slots
        per row and ``min_cell_capacity`` per cell (a reallocation after an overflow keeps what
        the list already had).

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


#: width of a half list as a share of the full list's (jax-md's sizing, occupancy x multiplier):
#: a row owns about half its partners, binomially (the spinning 5 000-sphere drum: fullest row
#: 19 partners, fullest half row 12, where 0.6 of the full width 1.5 x 19 is 18)
HALF_SHARE = 0.6


def owns(i, j):
    """Whether row i holds the pair (i, j) in a half list (i != j; integer arrays, broadcast):
    (j > i) == (i + j even). Exactly one of (i, j) and (j, i) is owned, and every row owns
    about half of its partners whatever its index. Why not the lower index: row 0 would own all
    of its partners and the last row none, so the width (the fullest row) would not shrink."""
    return (j > i) == (((i ^ j) & 1) == 0)


def half_width(full_width: int, owned_max: int) -> int:
    """Width of a half list sized where jax-md's full list is ``full_width`` wide and the fullest
    row owns ``owned_max`` partners: ``HALF_SHARE`` of the full width, at least the fullest row."""
    return max(int(np.ceil(HALF_SHARE * full_width)), int(owned_max))


def half_rows(idx: np.ndarray) -> np.ndarray:
    """(N, K) host array: jax-md's full rows ``idx`` (sentinel N) with each pair kept in its
    owner's row only (``owns``), the kept partners in their order, padded with N. The rows
    ``rebuild_dense`` gives with ``half=True`` (tested)."""
    n = idx.shape[0]
    i = np.arange(n)[:, None]
    keep = (idx < n) & owns(i, idx)
    order = np.argsort(~keep, axis=1, kind="stable")
    return np.where(np.take_along_axis(keep, order, 1), np.take_along_axis(idx, order, 1), n).astype(np.int32)


@functools.lru_cache(maxsize=64)
def _allocator(spec: NeighbourSpec):
    fns = spec.make()
    cell_fns = partition.cell_list(jnp.asarray(spec.box), spec.cutoff + spec.skin, spec.capacity_multiplier)

    update = functools.partial(_update_dense, spec)

    def allocate(positions, extra_capacity: int = 0, min_width: int = 0, min_cell_capacity: int = 0):
        nbrs = fns.allocate(positions, extra_capacity=extra_capacity)
        if not spec.half and nbrs.idx.shape[1] < min_width:
            nbrs = fns.allocate(positions, extra_capacity=extra_capacity + min_width - nbrs.idx.shape[1])
        if nbrs.cell_list_fn is not None:
            # jax-md adds the same extra to the cell list's capacity as to the list width; every
            # rebuild costs N x 13.5 x cell capacity (rebuild_dense), so the cell list grows by a
            # quarter of it only (it is sized from the same positions, so its cells hold them, and
            # at least to the capacity whose columns hold them; an overflow reallocates again)
            extra_cells = int(extra_capacity) // 4
            cells = cell_fns.allocate(positions, extra_capacity=extra_cells)
            floor = max(int(min_cell_capacity), sized_cell_capacity(spec, positions))
            if cells.cell_capacity < floor:
                cells = cell_fns.allocate(positions, extra_capacity=extra_cells + floor - cells.cell_capacity)
            nbrs = nbrs.set(cell_list_fn=cell_fns, cell_list_capacity=cells.cell_capacity, update_fn=update)
            if spec.half:
                # jax-md's rows filtered to their owned pairs (what the rebuild gives), on the host
                full = np.asarray(nbrs.idx)
                rows = half_rows(full)
                owned = int(np.max(np.sum(rows < full.shape[0], axis=1), initial=0))
                width = max(half_width(full.shape[1], owned), int(min_width))
                rows = np.pad(rows[:, :width], ((0, 0), (0, max(0, width - rows.shape[1]))),
                              constant_values=full.shape[0])
                nbrs = nbrs.set(idx=jnp.asarray(rows), max_occupancy=width)
        return nbrs

    return allocate


@functools.lru_cache(maxsize=64)
def _grid(spec: NeighbourSpec):
    """jax-md's cell grid for ``spec`` (its own helpers, so the cells are bit for bit its cells):
    ``(cell_size (3,), cells_per_side (3,) int32, cell_count, hash_multipliers (3,), shifts (27, 3))``."""
    with jax.ensure_compile_time_eval():  # host constants, as jax-md's cell_list computes them
        box = np.reshape(np.array(jnp.asarray(spec.box)), (1, -1))
        _, cell_size, per_side, count = partition._cell_dimensions(3, box, spec.cutoff + spec.skin)
        return (cell_size, per_side, int(count), partition._compute_hash_constants(3, per_side),
                partition._neighboring_cells_arr(3))


def row_prefix_counts(mask, inclusive: bool = False):
    """(..., K) int32: per row (last axis) the number of True (or integer counts) of ``mask``
    before each entry (``inclusive``: up to and including it) -- ``jnp.cumsum(mask, -1)`` (minus
    ``mask`` when exclusive) as one matmul with a (K, K) triangular ones matrix.

    Why: XLA:CPU lowers a cumulative sum to a reduce-window whose cost grows with the window and
    runs it outside the fast kernels; the matmul runs at full speed (the rebuild's two cumulative
    sums were ~6 ms of its 14 ms on the loaded device slice). Exact while every row sum stays
    below 2^24 (float32 integers); callers' rows hold at most a few thousand."""
    k = mask.shape[-1]
    a = jnp.arange(k)
    tri = ((a[:, None] <= a[None, :]) if inclusive else (a[:, None] < a[None, :])).astype(jnp.float32)
    return jnp.matmul(mask.astype(jnp.float32), tri, precision=lax.Precision.HIGHEST).astype(jnp.int32)


def run_capacity(cell_capacity: int) -> int:
    """Spheres per neighbour column the rebuild reads: floor(1.5 C) for cell capacity C. Why 1.5:
    the fullest column of the loaded device slice held 16 spheres where its fullest cell held 9 and
    C was 12 (the turning 5 000-sphere drum: 12, 8 and 12); a column past it flags the cell list's
    overflow and the driver grows C."""
    return int(cell_capacity) * 3 // 2


def _cells_for_column(spheres):
    """The smallest cell capacity whose ``run_capacity`` holds a column of ``spheres`` (an int or
    an int array, traced or not): ceil(2 spheres / 3), the inverse of floor(1.5 C)."""
    return -(-2 * spheres // 3)


def column_capacity(spec: NeighbourSpec, position) -> int:
    """Host int: the smallest cell capacity C whose ``run_capacity(C)`` holds the fullest column
    of three cells along x (wrapping as the grid does) at ``position`` (N, 3) search positions."""
    _, per_side, count, _, _ = _grid(spec)
    nx, ny, nz = (int(v) for v in np.asarray(per_side).reshape(-1))
    occ = np.asarray(_occupancy(spec, _cells(spec, jnp.asarray(position))[1])).reshape(nz, ny, nx)
    column = occ + np.roll(occ, 1, axis=2) + np.roll(occ, -1, axis=2)
    return int(_cells_for_column(int(column.max(initial=0))))


def sized_cell_capacity(spec: NeighbourSpec, position) -> int:
    """Host int: the cell capacity the rebuild's columns are sized for at ``position``:
    ``capacity_multiplier`` x ``column_capacity`` (the columns get the margin jax-md gives the
    cells, occupancy x multiplier). Why a margin: a column past its run capacity re-runs the
    segment and recompiles the step (the loaded device slice overflowed within 1 000 steps with
    columns sized exactly, 63 s of compilation on one core)."""
    return int(np.ceil(spec.capacity_multiplier * column_capacity(spec, position)))


def rebuild_dense(spec: NeighbourSpec, position, cell_capacity: int, width: int, rows=None):
    """The Dense list of jax-md's cell-list rebuild -- every pair (i, j), j != i, within
    cutoff + skin, not of one rigid body (``spec.groups``) -- in structure-of-arrays form
    (``spec.half``: each pair in its owner's row only, ``owns``).

    Shapes: position (N, 3) (search positions, ``search_positions``); returns ``idx`` (N, width)
    int32 (sentinel N), the cell capacity the rebuild needed and the largest row occupancy (both
    () int32; above ``cell_capacity`` / ``width`` the list is incomplete and the caller flags an
    overflow). ``rows`` (R,) int: build the rows of these particles only, ``idx`` (R, width) (a
    shard of a row-split list, ``jaxdem.parallel``; the cells are still those of all N positions).

    The cells are jax-md's (``_grid``: size at least cutoff + skin, hashed x fastest, at least 3
    per side), the particles sorted by cell hash (stable). A row's candidates are its cell's 27
    neighbours taken as 9 columns of three cells along x (dy, dz in jax-md's order): a column is
    one range of the sorted order, or two where it wraps at the grid's x ends, read into
    ``run_capacity(cell_capacity)`` lanes; the row keeps its first ``width`` kept candidates in
    column order, by sorted position within a column. The same set of partners as jax-md's rows
    (tested), in another order. Needed capacity: the largest cell occupancy, and the smallest C
    whose run capacity holds the fullest column.

    Why columns and not jax-md's 27 cells of C slots each: C is sized for the fullest cell and
    most cells hold far fewer (loaded device slice: mean 2.2 spheres per occupied cell, C = 12;
    14 % of the 27 C lanes held a sphere), while a column of three is padded once: 13.5 C lanes
    per row instead of 27 C, half the distance tests, running counts and scatter (the rebuild of
    the turning 5 000-sphere drum 18.9 -> 10.3 ms, same rows). The distances are taken per
    component on 1-D gathers of the cell-sorted positions, and the compaction scatters each kept
    candidate to its rank in the row (column ``width`` collects the overflow and is dropped).
    """
    n = position.shape[0]
    _, per_side, _, mult, _ = _grid(spec)
    per_side, mult = np.asarray(per_side).reshape(-1), np.asarray(mult).reshape(-1)
    nx = int(per_side[0])
    lanes = run_capacity(cell_capacity)
    cutoff_sq = (spec.cutoff + spec.skin) ** 2
    cells, hashes = _cells(spec, position)  # (N, 3), (N,)
    order = jnp.argsort(hashes)  # stable, as jax-md's
    occupancy = _occupancy(spec, hashes)  # (cells,)
    start = jnp.cumsum(occupancy) - occupancy
    me = jnp.arange(n, dtype=order.dtype) if rows is None else rows.astype(order.dtype)  # (R,) the rows built
    nr = me.shape[0]
    c = cells[me]
    dyz = np.array([(dy, dz) for dz in (-1, 0, 1) for dy in (-1, 0, 1)], np.int32)  # (9, 2)
    col = (jnp.mod(c[:, 1:2] + dyz[None, :, 0], per_side[1]) * mult[1]
           + jnp.mod(c[:, 2:3] + dyz[None, :, 1], per_side[2]) * mult[2])  # (R, 9) hash at x = 0
    cx = c[:, 0:1]
    # cells x - 1 .. x + 1 are hashes h - 1 .. h + 1 (contiguous in the sorted order) except at
    # the grid's x ends, where the wrapped cell is a second range
    first = start[col + jnp.maximum(cx - 1, 0)]
    last = col + jnp.minimum(cx + 1, nx - 1)
    len1 = start[last] + occupancy[last] - first
    wrap = col + jnp.where(cx == 0, nx - 1, 0)
    len2 = jnp.where((cx == 0) | (cx == nx - 1), occupancy[wrap], 0)
    run = len1 + len2  # (R, 9) spheres in each column
    t = jnp.arange(lanes, dtype=order.dtype)
    len1 = len1[..., None]
    k = jnp.where(t < len1, first[..., None] + t, start[wrap][..., None] + t - len1)  # (R, 9, lanes)
    valid = t < run[..., None]
    k = jnp.clip(k, 0, n - 1)
    # candidates are read from the cell-sorted copies (neighbouring cells are near in memory);
    # the particle index order[k] is looked up for the kept ones only: the self test compares
    # sorted positions (i sits at sorted position rank_i) and the body test sorted bodies
    sorted_pos = position[order]
    rank_i = jnp.zeros((n,), order.dtype).at[order].set(jnp.arange(n, dtype=order.dtype))
    d = [position[me, a][:, None, None] - sorted_pos[:, a][k] for a in range(3)]
    if spec.period:
        d[0] = d[0] - spec.period * jnp.round(d[0] / spec.period)
    keep = valid & (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < cutoff_sq)
    keep &= k != rank_i[me][:, None, None]
    if spec.half:
        keep &= owns(me[:, None, None], order[k])
    if spec.groups:
        g = jnp.asarray(np.asarray(spec.groups, np.int32))
        gi = g[me][:, None, None]
        keep &= ~((gi >= 0) & (g[order][k] == gi))
    # rank of each kept candidate in its row, in candidate order: a running count within each
    # column plus the kept count of the row's earlier columns. Why not one running count over
    # the row's candidates (and a binary search of it per slot): two short counts plus one
    # scatter cost about a fifth (measured on the loaded device slice)
    inner = row_prefix_counts(keep, inclusive=True)  # (R, 9, lanes)
    per_col = inner[:, :, -1]
    before = row_prefix_counts(per_col)  # (R, 9)
    total = jnp.sum(per_col, axis=1)
    rank = jnp.where(keep, inner - 1 + before[:, :, None], width)
    dest = (jnp.arange(nr, dtype=jnp.int32)[:, None, None] * (width + 1) + jnp.minimum(rank, width)).reshape(-1)
    sorted_idx = jnp.full((nr * (width + 1),), n, jnp.int32).at[dest].set(k.reshape(-1).astype(jnp.int32))
    sorted_idx = sorted_idx.reshape(nr, width + 1)[:, :width]
    want = jnp.arange(width, dtype=jnp.int32)[None, :]
    idx = jnp.where(want < total[:, None], order[jnp.minimum(sorted_idx, n - 1)], n)
    needed = jnp.maximum(jnp.max(occupancy), _cells_for_column(jnp.max(run))).astype(jnp.int32)
    return idx.astype(jnp.int32), needed, jnp.max(total)


def _update_dense(spec: NeighbourSpec, position, nbrs, rows=None, **kwargs):
    """jax-md's ``update`` (the same error bits) with :func:`rebuild_dense` as the rebuild, and
    one change to its trigger: the list is rebuilt once a particle that is *not parked* has moved
    skin / 2 since the last build. A slot parked by ``search_positions`` (an inactive one: at least
    three box lengths out along the parking axis, ``park_positions``) never triggers: the pair
    stage drops every pair with an inactive partner (``forces.pair_valid_mask``), so its stale
    entries cost one masked lane each until the next rebuild. Why: a device sieves, and a feed
    inserts, a sphere every few steps, and each jump to or from the park rebuilt the whole list
    (every 7 steps in the slice, where a rebuild costs five force evaluations). A slot that
    becomes active jumps from its park into the box and so still triggers: the list's rows are
    complete for every pair of active particles at every step. ``rows``: a rebuild builds the
    rows of these particles only (``rebuild_dense``; a row-split list's shard)."""
    displacement = spec.displacement()
    threshold_sq = (spec.skin / jnp.float32(2)) ** 2
    axis = 1 if spec.period else 0
    park_from = 2.0 * float(spec.box[axis])

    def rebuild(arg):
        pos, err = arg
        idx, cells_needed, row_max = rebuild_dense(spec, pos, nbrs.cell_list_capacity, nbrs.max_occupancy, rows)
        err = err.update(partition.PEC.CELL_LIST_OVERFLOW, cells_needed > nbrs.cell_list_capacity)
        err = err.update(partition.PEC.NEIGHBOR_LIST_OVERFLOW, row_max > nbrs.max_occupancy)
        return nbrs.set(idx=idx, reference_position=pos, error=err)

    moved = jax.vmap(lambda a, b: space.square_distance(displacement(a, b)))(position, nbrs.reference_position)
    moved = jnp.where(position[:, axis] < park_from, moved, 0.0)
    need = jnp.any(moved > threshold_sq)
    # in a vmapped batch the rebuild runs when some member needs it, each member keeping its own list
    # otherwise (jaxdem.members); on one run the branch's list is the rebuilt one
    return lax.cond(any_member(need), lambda a: taken(need, rebuild(a), nbrs), lambda _: nbrs,
                    (position, nbrs.error))


def cell_occupancy(spec: NeighbourSpec, pos, active, lo, park):
    """() int32: the most spheres in one cell of ``spec``'s cell grid (the rebuild's cells,
    ``_grid``), parked slots included as the rebuild sees them. Shapes: pos (N, 3), active (N,)."""
    return jnp.max(_occupancy(spec, _cells(spec, search_positions(pos, active, lo, park))[1]))


def _occupancy(spec: NeighbourSpec, hashes):
    """(cells,) int32 spheres per cell of ``spec``'s grid, from the (N,) cell hashes."""
    return jax.ops.segment_sum(jnp.ones_like(hashes), hashes, _grid(spec)[2])


def _cells(spec: NeighbourSpec, position):
    """(N, 3) int32 cell of each search position and (N,) its hash, as jax-md's cell list."""
    cell_size, per_side, _, mult, _ = _grid(spec)
    cells = jnp.mod(jnp.array(position / cell_size, dtype=jnp.int32), per_side)
    return cells, jnp.sum(cells * mult, axis=1)


def search_positions(pos, active, lo, park):
    """Positions handed to the neighbour list: shifted by ``lo``; inactive slots parked."""
    return jnp.where(active[:, None], pos - lo, park)


def remap_history(old_idx, new_idx, hist, sentinel=None):
    """Move per-slot history (leaves of shape (N, K_old, ...)) to the new list (N, K_new).

    A new slot (i, k) takes the history of the old slot of i with the same partner j; new
    partners start from zero. O(N K_old K_new), done only when the list changed. ``sentinel``:
    the padding index (None: the row count N; a shard of a row-split list, ``jaxdem.parallel``,
    holds R < N rows padded with N).
    """
    n = old_idx.shape[0]
    pad = n if sentinel is None else sentinel
    if old_idx.shape[1] == 0 or new_idx.shape[1] == 0:  # an empty list: nothing to carry over
        return jax.tree_util.tree_map(lambda leaf: jnp.zeros(new_idx.shape + leaf.shape[2:], leaf.dtype), hist)
    k_old = old_idx.shape[1]
    match = (old_idx[:, None, :] == new_idx[:, :, None]) & (new_idx[:, :, None] < pad)  # (N, Kn, Ko)
    # a partner sits in at most one old slot, so the largest (slot + 1) over the matches names it
    # (0: no match): one fused integer reduction, half the cost of any + argmax on CPU
    src1 = jnp.max(jnp.where(match, jnp.arange(1, k_old + 1, dtype=jnp.int32), 0), axis=-1)  # (N, Kn)
    found = src1 > 0
    flat = (jnp.arange(n, dtype=jnp.int32)[:, None] * k_old + jnp.maximum(src1 - 1, 0)).reshape(-1)

    def move(leaf):
        picked = leaf.reshape((n * k_old,) + leaf.shape[2:])[flat].reshape(found.shape + leaf.shape[2:])
        return jnp.where(found.reshape(found.shape + (1,) * (leaf.ndim - 2)), picked, 0.0).astype(leaf.dtype)

    return jax.tree_util.tree_map(move, hist)

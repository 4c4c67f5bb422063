"""Contact force assembly: particle pairs from the neighbour list, particles against walls.

Pairs: each pair is evaluated ONCE, in the row of its owner (the "owner" slot (i, k) with
idx[i, k] = j and ``neighbours.owns(i, j)``); i receives (F, tau_i) and j receives (-F, tau_j) by
a segment sum, so momentum is conserved exactly and the contact law runs once per pair. The
engine's half lists hold owner slots only; a full list (jax-md's own rows, each pair twice) is
evaluated the same way, its mirror slots skipped and holding zeros. The pair history
(tangential spring ...) lives in the owner slot.

Only candidate slots are evaluated: owner slots whose spheres are within reach (overlap >=
-margin, where the margin covers smoothed onsets and ranged terms, see ``law_margin``) or that
were touching at the last step (JKR keeps a contact past delta = 0). The candidates are
compacted into a buffer of static size ``budget x N K / 2``; when they do not fit, the same
evaluation runs over all N K slots instead (``lax.cond``), so no contact is ever dropped. Slots
left out would give zero force and zero history anyway (the law is inactive there).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from .contact.base import ContactHistory, ContactInput, safe_norm
from .geometry.walls import wall_contact_frame
from .materials import effective_shear, effective_youngs
from .members import max_member
from .neighbours import owns, row_prefix_counts
from .state import Particles


def _lookup(table, mi, mj):
    return table[mi, mj]


def min_image(dx, period: float = 0.0):
    """``dx`` (..., 3) with its x component taken to the nearest periodic image when the domain
    is periodic along x with length ``period`` (static; 0: free space, ``dx`` unchanged).

    Positions are never wrapped (a body keeps its unwrapped axial distance); only separations
    between different bodies go through this, so bonded and clumped spheres, which stay within
    a body's size of each other, need no image."""
    if not period:
        return dx
    x = dx[..., 0]
    return dx.at[..., 0].set(x - period * jnp.round(x / period))


def pair_valid_mask(p: Particles, idx, exclude, rows=None):
    """(R, K) bool: slot holds a real partner, both active, not the same rigid body, not excluded.

    ``idx`` (R, K) holds the list rows of the particles ``rows`` (R,) (None: every particle, R = N;
    a shard of a row-split list, ``jaxdem.parallel``); partner indices are global (sentinel N)."""
    n = p.capacity
    valid = idx < n
    j = jnp.where(valid, idx, 0)
    act, body = (p.active, p.body) if rows is None else (p.active[rows], p.body[rows])
    valid = valid & act[:, None] & p.active[j]
    valid = valid & ~((body[:, None] == p.body[j]) & (body[:, None] >= 0))
    if exclude.shape[1] > 0:
        valid = valid & ~jnp.any(exclude[:, None, :] == idx[:, :, None], axis=-1)
    return valid, j


def pair_inputs(p: Particles, materials, j, dt) -> ContactInput:
    """ContactInput for every slot (shapes (N, K, ...))."""
    xi, xj = p.pos[:, None, :], p.pos[j]
    dx = xi - xj
    dist = safe_norm(dx)
    n = jnp.where(dist[..., None] > 0, dx / jnp.where(dist > 0, dist, 1.0)[..., None], 0.0)
    ri, rj = p.radius[:, None], p.radius[j]
    overlap = ri + rj - dist
    arm_i, arm_j = ri - 0.5 * overlap, rj - 0.5 * overlap
    wi, wj = p.angvel[:, None, :], p.angvel[j]
    vc = (p.vel[:, None, :] + jnp.cross(wi, -arm_i[..., None] * n)) - (p.vel[j] + jnp.cross(wj, arm_j[..., None] * n))
    mi, mj = p.material[:, None], p.material[j]
    E, nu = materials.youngs, materials.poisson
    shape = overlap.shape
    bc = lambda a: jnp.broadcast_to(a, shape)
    return ContactInput(
        normal=n, overlap=overlap, velocity=vc, omega_rel=wi - wj, arm_i=bc(arm_i), arm_j=arm_j,
        radius_i=bc(ri), radius_j=rj, r_eff=ri * rj / (ri + rj),
        m_eff=p.mass[:, None] * p.mass[j] / (p.mass[:, None] + p.mass[j]),
        e_eff=effective_youngs(E[mi], nu[mi], E[mj], nu[mj]), g_eff=effective_shear(E[mi], nu[mi], E[mj], nu[mj]),
        restitution=_lookup(materials.restitution, mi, mj), friction=_lookup(materials.friction, mi, mj),
        rolling_friction=_lookup(materials.rolling_friction, mi, mj),
        surface_energy=_lookup(materials.surface_energy, mi, mj), dt=jnp.full(shape, dt, overlap.dtype))


def law_margin(law) -> float:
    """Largest gap (m) at which ``law`` can act between two spheres: 8 w for a softplus onset of
    width w (``smoothing``), plus any term's declared ``reach`` (m, static)."""
    return float(sum(8.0 * float(getattr(t, "smoothing", 0.0)) + float(getattr(t, "reach", 0.0))
                     for t in law.terms))


def _pair_tables(materials):
    """(M, M) E* and G* of every material pair (computed once per evaluation, not per contact)."""
    E, nu = materials.youngs, materials.poisson
    return (effective_youngs(E[:, None], nu[:, None], E[None, :], nu[None, :]),
            effective_shear(E[:, None], nu[:, None], E[None, :], nu[None, :]))


def contact_inputs(p: Particles, materials, i, j, dt, tables=None, period: float = 0.0) -> ContactInput:
    """ContactInput of the pairs (i[c], j[c]) for flat index arrays i, j of shape (C,);
    ``period``: x period of the domain (``min_image``)."""
    dx = min_image(p.pos[i] - p.pos[j], period)
    dist = safe_norm(dx)
    n = jnp.where(dist[..., None] > 0, dx / jnp.where(dist > 0, dist, 1.0)[..., None], 0.0)
    ri, rj = p.radius[i], p.radius[j]
    overlap = ri + rj - dist
    arm_i, arm_j = ri - 0.5 * overlap, rj - 0.5 * overlap
    wi, wj = p.angvel[i], p.angvel[j]
    vc = (p.vel[i] + jnp.cross(wi, -arm_i[..., None] * n)) - (p.vel[j] + jnp.cross(wj, arm_j[..., None] * n))
    mi, mj = p.material[i], p.material[j]
    e_tab, g_tab = _pair_tables(materials) if tables is None else tables
    m_i, m_j = p.mass[i], p.mass[j]
    return ContactInput(
        normal=n, overlap=overlap, velocity=vc, omega_rel=wi - wj, arm_i=arm_i, arm_j=arm_j,
        radius_i=ri, radius_j=rj, r_eff=ri * rj / (ri + rj), m_eff=m_i * m_j / (m_i + m_j),
        e_eff=e_tab[mi, mj], g_eff=g_tab[mi, mj],
        restitution=materials.restitution[mi, mj], friction=materials.friction[mi, mj],
        rolling_friction=materials.rolling_friction[mi, mj],
        surface_energy=materials.surface_energy[mi, mj], dt=jnp.full(overlap.shape, dt, overlap.dtype))


def pair_candidates(p: Particles, idx, hist: ContactHistory, exclude, margin: float = 0.0, period: float = 0.0,
                    rows=None):
    """(R, K) bool: owner slots (valid, ``neighbours.owns``) within reach or touching, of the list
    rows ``idx`` (R, K) of the particles ``rows`` (R,) (None: all N)."""
    n = p.capacity
    valid, j = pair_valid_mask(p, idx, exclude, rows)
    me = jnp.arange(n, dtype=idx.dtype) if rows is None else rows.astype(idx.dtype)
    pos_i = p.pos if rows is None else p.pos[rows]
    rad_i = p.radius if rows is None else p.radius[rows]
    owner = valid & owns(me[:, None], j)
    # component by component: XLA:CPU fuses a gather into a size-3 minor-axis sum badly
    sep = [pos_i[:, None, c] - p.pos[j, c] for c in range(3)]
    if period:
        sep[0] = sep[0] - period * jnp.round(sep[0] / period)
    d2 = sum(s * s for s in sep)
    # slightly generous reach: a slot let in needlessly costs one inactive law call, one left out
    # at round-off would lose a contact of overlap ~ 1e-7 R
    reach = (rad_i[:, None] + p.radius[j]) * (1.0 + 1e-5) + margin
    return owner & ((d2 <= reach * reach) | (hist.touching > 0)), j


_SMALL = 16384  # slots
_BLOCK = 64  # rows per block of the two-level row offsets in ``compact_slots``


def compact_slots(mask, size: int):
    """(size,) int32: the flat indices (row-major) of the first ``size`` True entries of ``mask``
    (N, K) bool, in ascending order, padded with 0 -- ``jnp.nonzero(mask.ravel(), size=size,
    fill_value=0)[0]`` without its N K-long cumulative sum (~1 ms of a 9 ms production step on
    XLA:CPU, see ``neighbours.row_prefix_counts``).

    A slot's destination is its row's offset plus its rank within the row; the row offsets are
    ranks within blocks of ``_BLOCK`` rows plus an int32 cumulative sum over the N / 64 blocks."""
    n, k = mask.shape
    rank = row_prefix_counts(mask)                                                 # (N, K) exclusive
    counts = jnp.sum(mask, axis=1, dtype=jnp.int32)                                # (N,)
    nb = -(-n // _BLOCK)
    blocks = jnp.pad(counts, (0, nb * _BLOCK - n)).reshape(nb, _BLOCK)
    totals = jnp.sum(blocks, axis=1)
    offsets = (row_prefix_counts(blocks) + (jnp.cumsum(totals) - totals)[:, None]).reshape(-1)[:n]
    dest = jnp.where(mask, offsets[:, None] + rank, size).reshape(-1)
    return jnp.zeros(size, jnp.int32).at[dest].set(jnp.arange(n * k, dtype=jnp.int32), mode="drop")


def pair_forces(law, p: Particles, materials, idx, hist: ContactHistory, exclude, dt,
                levels: tuple = (0.25, 0.5, 1.0, 2.0, 4.0), period: float = 0.0, rows=None):
    """Force (N, 3) and torque (N, 3) on each particle from its partners; new history; contact count.

    ``rows`` (R,) int: ``idx``, ``hist`` and ``exclude`` hold the list rows of these particles
    only (a shard of a row-split list, ``jaxdem.parallel``; None: all N); the forces still cover
    all N particles (a partner's reaction included), the history and the count the R rows.

    The law is evaluated on a compacted buffer of candidate slots (owner slots within reach or
    still touching), not on all N K slots. ``levels`` (static) are the buffer sizes in candidates
    per particle slot; each step takes the smallest buffer that holds its candidates (``lax.switch``:
    one branch runs per step in a scan; under ``vmap`` every branch runs), and more candidates than
    the largest level fall back to the full evaluation of all slots (systems of at most 16384
    slots always take it). Every branch gives the same result; a fixed buffer sized for a full
    bed would cost that bed's price while a device is still filling (a feed-limited run has most
    slots inactive for most of its time). Levels a factor 2 apart waste at most half the buffer:
    on the turning drum of ``experiments/bench_drum`` (N = 5000, 1.7 candidates per particle) the
    pair stage took 1.8 ms with them against 2.3 ms with the ladder (0.25, 1, 4), for 2.4 s more
    compilation.
    """
    nr, k = idx.shape
    n = p.capacity
    cand, j = pair_candidates(p, idx, hist, exclude, law_margin(law), period, rows)
    tables = _pair_tables(materials)
    j_flat, cand_flat = j.reshape(-1), cand.reshape(-1)
    flat_hist = jax.tree_util.tree_map(lambda a: a.reshape((nr * k,) + a.shape[2:]), hist)

    def evaluate(slots, ok):
        ii = (slots // k).astype(idx.dtype)
        if rows is not None:
            ii = rows.astype(idx.dtype)[ii]
        jj = j_flat[slots]
        ci = contact_inputs(p, materials, ii, jj, dt, tables, period)
        out = jax.vmap(law)(ci, jax.tree_util.tree_map(lambda a: a[slots], flat_hist))
        okv = ok[:, None]
        f = jnp.where(okv, out.force, 0.0)
        ti = jnp.where(okv, out.torque[:, 0, :], 0.0)
        tj = jnp.where(okv, out.torque[:, 1, :], 0.0)
        # scatter-add onto both partners (inactive lanes go to row n, which is dropped), the i
        # side, then the j side. Why two scatters and not one segment_sum of [f, -f] over the
        # concatenated indices: under jacfwd's vmap the concatenated tangents (T, 2C, 3) were
        # copied into the scatter's layout, 0.59 ms of a 2.8 ms step (N = 1 000, float32,
        # experiments.profile_step --case gradient)
        si, sj = jnp.where(ok, ii, n), jnp.where(ok, jj, n)
        zero = jnp.zeros((n, 3), f.dtype)
        force = zero.at[si].add(f, mode="drop").at[sj].add(-f, mode="drop")
        torque = zero.at[si].add(ti, mode="drop").at[sj].add(tj, mode="drop")
        dest = jnp.where(ok, slots, nr * k)
        new = jax.tree_util.tree_map(
            lambda old, a: jnp.zeros_like(old).at[dest].set(a, mode="drop").reshape((nr, k) + old.shape[1:]),
            flat_hist, out.history)
        return force, torque, new

    # small systems evaluate every slot: compaction would not pay for its compile time
    caps = [] if nr * k <= _SMALL else sorted({max(1, int(f * nr)) for f in levels if max(1, int(f * nr)) < nr * k})
    count = jnp.sum(cand_flat)

    def compact(cap):
        def branch(_):
            slots = compact_slots(cand, cap)
            return evaluate(slots, jnp.arange(cap) < count)
        return branch

    branches = [compact(c) for c in caps] + [lambda _: evaluate(jnp.arange(nr * k), cand_flat)]
    if len(branches) == 1:
        force, torque, new_hist = branches[0](None)
    else:
        # in a vmapped batch every member takes the largest buffer any member needs (jaxdem.members):
        # the branches agree bit for bit (tested), and one branch runs instead of all of them
        which = max_member(jnp.sum(count > jnp.asarray(caps, count.dtype)))
        force, torque, new_hist = jax.lax.switch(which, branches, None)
    n_contacts = jnp.sum(new_hist.touching > 0)
    return force, torque, new_hist, n_contacts


def wall_frames(walls: tuple, pos, time):
    """Every wall's contact frame at every point: ``(d, n, v_w)`` of shapes (W, N), (W, N, 3),
    (W, N, 3), the signed distance, unit normal and the wall's surface velocity at the closest point
    (``geometry.walls.wall_contact_frame``) of wall k at ``pos`` (N, 3) at ``time``."""
    frames = [jax.vmap(lambda x, w=wall: wall_contact_frame(w, x, time))(pos) for wall in walls]
    return (jnp.stack([f[0] for f in frames]), jnp.stack([f[1] for f in frames]), jnp.stack([f[2] for f in frames]))


_WALL_SMALL = 2048  # (wall, sphere) lanes: fewer always take the full evaluation (compaction would
# not pay for its compile time: each buffer level compiles the law and the frames again)


def wall_candidates(law, p: Particles, hist: ContactHistory, d):
    """(W, N) bool: the (wall, sphere) lanes where ``law`` can act: active spheres within reach
    of the wall (overlap r - d >= -margin, ``law_margin``, with the pair stage's round-off
    allowance) or touching it at the last step (JKR keeps a contact past delta = 0). The law gives
    zero force and zero history on every other lane, so leaving them out changes nothing."""
    reach = p.radius[None] * (1.0 + 1e-5) + law_margin(law)
    return p.active[None] & ((d <= reach) | (jnp.swapaxes(hist.touching, 0, 1) > 0))


def lane_frames(walls: tuple, pos, time, k, i):
    """The contact frames ``(d, n, v_w)`` (C,), (C, 3), (C, 3) of wall ``k[c]`` at sphere
    ``i[c]`` (``geometry.walls.wall_contact_frame``). Every wall is evaluated on every lane and
    the lane's own is kept: W C frames instead of the W N of ``wall_frames``."""
    x = pos[i]
    frames = [jax.vmap(lambda y, w=wall: wall_contact_frame(w, y, time))(x) for wall in walls]
    if len(frames) == 1:
        return frames[0]
    lane = jnp.arange(k.shape[0])
    return tuple(jnp.stack([f[c] for f in frames])[k, lane] for c in range(3))


#: buffer sizes of the wall stage, in lanes per sphere (``wall_forces``)
WALL_LEVELS = (0.125, 0.25, 0.5, 1.0)


def wall_forces(law, walls: tuple, p: Particles, materials, hist: ContactHistory, time, dt,
                levels: tuple = WALL_LEVELS, with_frames: bool = False):
    """Forces (N, 3), torques (N, 3) from all walls; new history (N, W); total force on each wall (W, 3);
    with ``with_frames`` (static) a fifth output, the stage's contact frames (below).

    The contact law runs once over the (wall, sphere) lanes that can touch (``wall_candidates``,
    from every wall's signed distance to every sphere), stacked over the walls, so it is compiled
    once however many walls there are (one copy per wall cost ~1.3 s of XLA:CPU compile each).
    The lanes are compacted into a buffer of ``levels`` (static) x N lanes, the smallest that
    holds this step's candidates (``lax.switch``, as ``pair_forces`` does; under ``vmap`` every
    member takes the largest level any member needs); more candidates than the largest level, or
    at most ``_WALL_SMALL`` lanes in all, take the evaluation over all W N lanes. Each lane's
    contact frame (distance, normal, surface velocity) comes from the wall's own shape at
    ``p.pos`` and ``time``, on the buffer's lanes only (``lane_frames``).

    Every branch gives the same result to round-off (the buffer's frames are the same formulas in
    another XLA fusion; 1e-12 relative in float64, tested) and the same contacts: each sphere
    meets each wall once, so the per-wall forces are scattered into (W, N) without sums and added
    in wall order, as a loop over the walls would. Under ``jvp`` and ``grad`` the frames' and the
    law's tangents are carried on the buffer's lanes only (a drum of 1 000 spheres has ~300 of its
    3 000 lanes within reach): the distances that choose the lanes carry none.

    Contact frames (``with_frames``): ``(d, n, v_w)`` of shapes (W, N), (W, N, 3), (W, N, 3), each
    wall's frame (as ``wall_frames``) on the candidate lanes, where the law ran; elsewhere the
    signed distance (without tangents) and a zero normal and velocity. Exact, to the round-off of
    the buffer's fusion, wherever a sphere is within reach of a wall, which holds every lane where
    a contact quantity is not zero. Why: a device's scraper wear needs the scrapers' frames where
    spheres touch them, and all W N frames (the helical scrapers' SDF and its gradient) cost the
    loaded slice twice the distances and the buffer's frames together."""
    if not walls:
        z = jnp.zeros_like(p.pos)
        out = (z, z, hist, jnp.zeros((0, 3), p.pos.dtype))
        return out + ((jnp.zeros((0,) + z.shape[:1], z.dtype), jnp.zeros((0,) + z.shape, z.dtype),
                       jnp.zeros((0,) + z.shape, z.dtype)),) if with_frames else out
    E, nu = materials.youngs, materials.poisson
    dist = jnp.stack([jax.vmap(lambda x, w=wall: w.distance(x, time))(jax.lax.stop_gradient(p.pos))
                      for wall in walls])
    nw, ns = dist.shape
    cand = wall_candidates(law, p, hist, jax.lax.stop_gradient(dist))              # (W, N)
    w_wall = jnp.stack([wall.motion.omega * wall.motion.axis for wall in walls])   # (W, 3)
    mw = jnp.asarray([wall.material for wall in walls], jnp.int32)                 # (W,)
    flat = lambda a: a.reshape((nw * ns,) + a.shape[2:])
    h_lanes = jax.tree_util.tree_map(lambda a: flat(jnp.swapaxes(a, 0, 1)), hist)

    def law_on(lanes, lane_frame):
        """The law on the lanes ``lanes`` (C,) (flat wall-major indices k N + i) with their
        frames ``lane_frame`` ((C,), (C, 3), (C, 3)): ContactOutput (C, ...)."""
        k, i = lanes // ns, lanes % ns
        d, nl, vw = lane_frame
        mi, mk = p.material[i], mw[k]
        overlap = p.radius[i] - d
        arm = p.radius[i] - overlap
        vc = p.vel[i] + jnp.cross(p.angvel[i], -arm[:, None] * nl) - vw
        ci = ContactInput(
            normal=nl, overlap=overlap, velocity=vc, omega_rel=p.angvel[i] - w_wall[k], arm_i=arm,
            arm_j=jnp.zeros_like(overlap), radius_i=p.radius[i], radius_j=jnp.full_like(overlap, jnp.inf),
            r_eff=p.radius[i], m_eff=p.mass[i],
            e_eff=effective_youngs(E[mi], nu[mi], E[mk], nu[mk]), g_eff=effective_shear(E[mi], nu[mi], E[mk], nu[mk]),
            restitution=materials.restitution[mi, mk], friction=materials.friction[mi, mk],
            rolling_friction=materials.rolling_friction[mi, mk], surface_energy=materials.surface_energy[mi, mk],
            dt=jnp.full_like(overlap, dt))
        return jax.vmap(law)(ci, jax.tree_util.tree_map(lambda a: a[lanes], h_lanes))

    def assemble(f, t, history):
        """(W N, ...) lane results, zero off the candidates -> the stage's outputs."""
        f, t = f.reshape(nw, ns, 3), t.reshape(nw, ns, 3)
        new_hist = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a.reshape((nw, ns) + a.shape[1:]), 0, 1), history)
        force, torque = 0, 0
        for w in range(nw):  # the sum in wall order (bit-identical to summing per-wall results)
            force, torque = force + f[w], torque + t[w]
        return force, torque, new_hist, -jnp.sum(f, axis=1)

    def frames_of(d, nl, vw):
        """The contact frames from (W N, ...) lane values that hold on the candidates."""
        ok = cand.reshape(-1)
        d = jnp.where(ok, d, jax.lax.stop_gradient(dist).reshape(-1)).reshape(nw, ns)
        return (d,) + tuple(jnp.where(ok[:, None], a, 0.0).reshape(nw, ns, 3) for a in (nl, vw))

    def full(_):
        every = tuple(flat(a) for a in wall_frames(walls, p.pos, time))
        out = law_on(jnp.arange(nw * ns), every)
        ok = cand.reshape(-1)
        mask = lambda a: jnp.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, 0.0)
        stage = assemble(mask(out.force), mask(out.torque[:, 0, :]), jax.tree_util.tree_map(mask, out.history))
        return stage + (frames_of(*every),) if with_frames else stage

    def compact(cap):
        def branch(_):
            lanes = compact_slots(blocked, cap)
            ok = jnp.arange(cap) < count
            lane_frame = lane_frames(walls, p.pos, time, lanes // ns, lanes % ns)
            out = law_on(lanes, lane_frame)
            # unique, sorted destinations (the unused lanes each to their own slot past the end, dropped):
            # a scatter JAX knows to be unique differentiates as one scatter, not its id-scatter rule
            dest = jnp.where(ok, lanes, nw * ns + jnp.arange(cap))
            put = lambda a: jnp.zeros((nw * ns,) + a.shape[1:], a.dtype).at[dest].set(
                a, mode="drop", unique_indices=True, indices_are_sorted=True)
            stage = assemble(put(out.force), put(out.torque[:, 0, :]), jax.tree_util.tree_map(put, out.history))
            return stage + (frames_of(*(put(a) for a in lane_frame)),) if with_frames else stage
        return branch

    caps = [] if nw * ns <= _WALL_SMALL else sorted({max(1, int(f * ns)) for f in levels if int(f * ns) < nw * ns})
    if not caps:
        return full(None)
    count = jnp.sum(cand, dtype=jnp.int32)
    # rows of 64 lanes: compact_slots ranks within a row by a (K, K) matmul, so rows stay short
    blocked = jnp.pad(cand.reshape(-1), (0, -(nw * ns) % _BLOCK)).reshape(-1, _BLOCK)
    # in a vmapped batch every member takes the largest buffer any member needs (jaxdem.members)
    which = max_member(jnp.sum(count > jnp.asarray(caps, count.dtype)))
    # rematerialised: a reverse-mode tape then keeps the stage's inputs, not the union of every
    # branch's residuals that a differentiated switch stacks per step (no cost without a tape)
    return jax.checkpoint(lambda w: jax.lax.switch(w, [compact(c) for c in caps] + [full], None))(which)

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


def pair_valid_mask(p: Particles, idx, exclude):
    """(N, K) bool: slot holds a real partner, both active, not the same rigid body, not excluded."""
    n = p.capacity
    valid = idx < n
    j = jnp.where(valid, idx, 0)
    valid = valid & p.active[:, None] & p.active[j]
    valid = valid & ~((p.body[:, None] == p.body[j]) & (p.body[:, None] >= 0))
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


def pair_candidates(p: Particles, idx, hist: ContactHistory, exclude, margin: float = 0.0, period: float = 0.0):
    """(N, K) bool: owner slots (valid, ``neighbours.owns``) within reach or touching."""
    n = p.capacity
    valid, j = pair_valid_mask(p, idx, exclude)
    owner = valid & owns(jnp.arange(n, dtype=idx.dtype)[:, None], j)
    # component by component: XLA:CPU fuses a gather into a size-3 minor-axis sum badly
    sep = [p.pos[:, None, c] - p.pos[j, c] for c in range(3)]
    if period:
        sep[0] = sep[0] - period * jnp.round(sep[0] / period)
    d2 = sum(s * s for s in sep)
    # slightly generous reach: a slot let in needlessly costs one inactive law call, one left out
    # at round-off would lose a contact of overlap ~ 1e-7 R
    reach = (p.radius[:, None] + p.radius[j]) * (1.0 + 1e-5) + margin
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
                levels: tuple = (0.25, 0.5, 1.0, 2.0, 4.0), period: float = 0.0):
    """Force (N, 3) and torque (N, 3) on each particle from its partners; new history; contact count.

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
    n, k = idx.shape
    cand, j = pair_candidates(p, idx, hist, exclude, law_margin(law), period)
    tables = _pair_tables(materials)
    j_flat, cand_flat = j.reshape(-1), cand.reshape(-1)
    flat_hist = jax.tree_util.tree_map(lambda a: a.reshape((n * k,) + a.shape[2:]), hist)

    def evaluate(slots, ok):
        ii = (slots // k).astype(idx.dtype)
        jj = j_flat[slots]
        ci = contact_inputs(p, materials, ii, jj, dt, tables, period)
        out = jax.vmap(law)(ci, jax.tree_util.tree_map(lambda a: a[slots], flat_hist))
        okv = ok[:, None]
        f = jnp.where(okv, out.force, 0.0)
        ti = jnp.where(okv, out.torque[:, 0, :], 0.0)
        tj = jnp.where(okv, out.torque[:, 1, :], 0.0)
        # scatter-add onto both partners (inactive lanes go to segment n, which is dropped)
        seg = jnp.concatenate([jnp.where(ok, ii, n), jnp.where(ok, jj, n)])
        force = jax.ops.segment_sum(jnp.concatenate([f, -f]), seg, num_segments=n)
        torque = jax.ops.segment_sum(jnp.concatenate([ti, tj]), seg, num_segments=n)
        dest = jnp.where(ok, slots, n * k)
        new = jax.tree_util.tree_map(
            lambda old, a: jnp.zeros_like(old).at[dest].set(a, mode="drop").reshape((n, k) + old.shape[1:]),
            flat_hist, out.history)
        return force, torque, new

    # small systems evaluate every slot: compaction would not pay for its compile time
    caps = [] if n * k <= _SMALL else sorted({max(1, int(f * n)) for f in levels if max(1, int(f * n)) < n * k})
    count = jnp.sum(cand_flat)

    def compact(cap):
        def branch(_):
            slots = compact_slots(cand, cap)
            return evaluate(slots, jnp.arange(cap) < count)
        return branch

    branches = [compact(c) for c in caps] + [lambda _: evaluate(jnp.arange(n * k), cand_flat)]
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


def wall_forces(law, walls: tuple, p: Particles, materials, hist: ContactHistory, time, dt, frames=None):
    """Forces (N, 3), torques (N, 3) from all walls; new history (N, W); total force on each wall (W, 3).

    Each wall's contact frame (distance, normal, surface velocity) comes from its own shape
    (``wall_frames`` at ``p.pos`` and ``time``; ``frames``: those frames, computed once by a caller
    that needs them again, as a device's scraper wear does); the contact law then runs once over
    the stacked (W, N) inputs, so it is compiled once however many walls there are (one copy per
    wall cost ~1.3 s of XLA:CPU compile each). Per-wall forces are summed in wall order, as a loop
    over the walls would."""
    if not walls:
        z = jnp.zeros_like(p.pos)
        return z, z, hist, jnp.zeros((0, 3), p.pos.dtype)
    E, nu = materials.youngs, materials.poisson
    d, n, vw = wall_frames(walls, p.pos, time) if frames is None else frames  # (W, N), (W, N, 3), (W, N, 3)
    w_wall = jnp.stack([wall.motion.omega * wall.motion.axis for wall in walls])   # (W, 3)
    mw = jnp.asarray([wall.material for wall in walls], jnp.int32)[:, None]        # (W, 1)
    mi = p.material[None, :]                                              # (1, N)
    overlap = p.radius[None] - d
    arm = p.radius[None] - overlap
    vc = p.vel[None] + jnp.cross(p.angvel[None], -arm[..., None] * n) - vw
    shape = overlap.shape
    full = lambda a: jnp.broadcast_to(a, shape)
    ci = ContactInput(
        normal=n, overlap=overlap, velocity=vc, omega_rel=p.angvel[None] - w_wall[:, None, :], arm_i=arm,
        arm_j=jnp.zeros(shape, overlap.dtype), radius_i=full(p.radius[None]),
        radius_j=jnp.full(shape, jnp.inf, overlap.dtype), r_eff=full(p.radius[None]), m_eff=full(p.mass[None]),
        e_eff=effective_youngs(E[mi], nu[mi], E[mw], nu[mw]), g_eff=effective_shear(E[mi], nu[mi], E[mw], nu[mw]),
        restitution=materials.restitution[mi, mw], friction=materials.friction[mi, mw],
        rolling_friction=materials.rolling_friction[mi, mw], surface_energy=materials.surface_energy[mi, mw],
        dt=jnp.full(shape, dt, overlap.dtype))
    h = jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), hist)   # (W, N, ...)
    out = jax.vmap(jax.vmap(law))(ci, h)
    act = p.active[None, :, None]
    f = jnp.where(act, out.force, 0.0)                                    # (W, N, 3)
    t = jnp.where(act, out.torque[:, :, 0, :], 0.0)
    new_hist = jax.tree_util.tree_map(
        lambda a: jnp.swapaxes(jnp.where(p.active.reshape((1, -1) + (1,) * (a.ndim - 2)), a, 0.0), 0, 1),
        out.history)
    force, torque = 0, 0
    for k in range(len(walls)):  # the sum in wall order (bit-identical to summing per-wall results)
        force, torque = force + f[k], torque + t[k]
    return force, torque, new_hist, -jnp.sum(f, axis=1)

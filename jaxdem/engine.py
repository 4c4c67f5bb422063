"""The DEM engine: system (parameters), state, one step, differentiable rollouts, a safe driver.

``step(system, state)`` is a straight sequence of stages:
    1. first half kick and drift (velocity Verlet, as LIGGGHTS' nve/sphere);
    2. neighbour-list update (jax-md) and pair-history remap if the list changed;
    3. pair contact forces, wall contact forces, gravity;
    4. second half kick;
    5. error bits (non-finite values, escaped particles, neighbour overflow) with the first
       offending step and particle.
Sizes (capacity N, list width K, walls W) are static; parameters (materials, wall geometry and
speed, gravity, dt) are array leaves, so ``jax.grad`` of an outcome reaches them.

``rollout(system, state, n_steps, segment, checkpoint=True)`` is a pure ``lax.scan`` over
segments of ``segment`` steps; with ``checkpoint`` each segment is wrapped in ``jax.checkpoint``
so reverse-mode memory is O(n_steps / segment) saved states plus O(segment) states of the
segment being recomputed, instead of O(n_steps); the cost is one extra forward pass.

``run(system, state, n_steps, segment, hooks)`` is the one host driver for long forward runs: it
scans segment by segment, re-runs a segment with a larger neighbour list when jax-md reports an
overflow, and raises ``SimulationError`` naming the step and the particle when a value turns
non-finite or a particle leaves the domain. A composed model brings its own step, per-step
observations and host-side invariants as ``Hooks`` (the device: ``Separator.hooks``).
"""
from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax_md import partition

from . import errors
from .contact import ContactHistory, ContactLaw, hertz_mindlin, jkr_break_separation
from .errors import ConfigError, SimulationError
from .forces import pair_forces, wall_forces
from .materials import MaterialTable, effective_youngs, rayleigh_time_step
from .members import any_member
from .neighbours import NeighbourSpec, cell_occupancy, remap_history, search_positions, sized_cell_capacity
from .pytree import pytree_dataclass, replace, static_field
from .state import Particles

#: Time steps above this fraction of the Rayleigh time step are rejected.
RAYLEIGH_FRACTION = 0.4


@pytree_dataclass
class System:
    """Everything that stays fixed during a run (array leaves are differentiable parameters)."""

    materials: MaterialTable
    pair_law: ContactLaw
    wall_law: ContactLaw
    walls: tuple  # of geometry.Wall
    gravity: jnp.ndarray  # (3,) m/s^2
    dt: jnp.ndarray  # () s
    lo: jnp.ndarray  # (3,) domain lower corner
    hi: jnp.ndarray  # (3,) domain upper corner
    park: jnp.ndarray  # (N, 3) parking spots of inactive slots (neighbour search only)
    neighbour: NeighbourSpec = static_field()
    allocate: Callable = static_field()
    extra: object = None  # modules.Stack: the static module tuple and its parameters (array leaves); None: none


@pytree_dataclass
class State:
    particles: Particles
    force: jnp.ndarray  # (N, 3) force of the last evaluation (velocity Verlet)
    torque: jnp.ndarray  # (N, 3)
    nbrs: partition.NeighborList  # idx (N, K)
    pair_hist: ContactHistory  # leaves (N, K, ...)
    wall_hist: ContactHistory  # leaves (N, W, ...)
    exclude: jnp.ndarray  # (N, E) int32 partners that never touch (e.g. bonded), sentinel N
    wall_force: jnp.ndarray  # (W, 3) force the particles exert on each wall (last step)
    n_contacts: jnp.ndarray  # () particle-particle contacts (last step)
    time: jnp.ndarray  # () s
    step: jnp.ndarray  # () int32
    error: jnp.ndarray  # () int32 bitmask (errors.NONFINITE | ESCAPED | NEIGHBOUR_OVERFLOW)
    error_step: jnp.ndarray  # () int32, first step with an error (-1: none)
    error_particle: jnp.ndarray  # () int32, the particle that caused it (-1: none)
    extra: object = None  # tuple of module states aligned with System.extra.modules; None: none


# ---------------------------------------------------------------- validation and building

def max_time_step(particles: Particles, materials: MaterialTable) -> float:
    """0.4 x the smallest Rayleigh time step over the particles' sizes and materials."""
    r = np.asarray(particles.radius)
    m = np.asarray(particles.material)
    act = np.asarray(particles.active)
    if not act.any():
        act = np.ones_like(act)
    dt_r = rayleigh_time_step(r, np.asarray(materials.density)[m], np.asarray(materials.shear)[m],
                              np.asarray(materials.poisson)[m])
    return RAYLEIGH_FRACTION * float(dt_r[act].min())


def interaction_cutoff(particles: Particles, materials: MaterialTable, pair_law: ContactLaw) -> float:
    """Largest centre distance at which two particles can exert a force (2 R_max + |delta_c|)."""
    r_max = float(np.max(np.asarray(particles.radius)))
    cutoff = 2.0 * r_max
    gamma = np.asarray(materials.surface_energy)
    if gamma.max() > 0:
        E, nu = np.asarray(materials.youngs), np.asarray(materials.poisson)
        e_star = np.min(effective_youngs(E[:, None], nu[:, None], E[None, :], nu[None, :]))
        dc = float(jkr_break_separation(gamma.max(), r_max / 2.0, e_star))
        cutoff += abs(dc)
    for term in pair_law.terms:
        w = getattr(term, "smoothing", 0.0)
        cutoff += 8.0 * float(w) + float(getattr(term, "reach", 0.0))  # reach: a ranged term's gap (m)
    return cutoff


def build(particles: Particles, materials: MaterialTable, dt: float, walls: tuple = (),
          gravity=(0.0, 0.0, -9.81), pair_law: ContactLaw | None = None, wall_law: ContactLaw | None = None,
          domain: tuple | None = None, skin: float | None = None, capacity_multiplier: float = 1.5,
          exclusions: int = 0, check_dt: bool = True, period: float = 0.0, mask_bodies: bool = True,
          half_list: bool = True):
    """Validate the configuration and return ``(system, state)`` ready for ``step``/``run``.

    ``period`` > 0 makes the domain periodic along x with that length (= hi_x - lo_x; positions
    stay unwrapped, pairs take the nearest x image, see ``neighbours``).
    ``mask_bodies``: spheres of one rigid body (``Particles.body``, fixed per slot) are left out
    of each other's neighbour rows (they never interact; ``NeighbourSpec.groups``).
    ``half_list``: each pair in one row of the neighbour list (``NeighbourSpec.half``); False keeps
    jax-md's full rows (each pair twice; the same forces, a wider list).

    Raises ConfigError naming the field: dt <= 0 or dt > 0.4 dt_Rayleigh, non-finite gravity,
    an empty or inverted domain, an active particle outside the domain, a wall material that
    does not exist.
    """
    dtype = particles.pos.dtype
    dt = float(dt)
    if not (dt > 0 and np.isfinite(dt)):
        raise ConfigError(f"dt: must be finite and > 0, got {dt}")
    dt_max = max_time_step(particles, materials)
    if check_dt and dt > dt_max:
        raise ConfigError(f"dt: {dt:.3e} s is above {RAYLEIGH_FRACTION} x the Rayleigh time step; "
                          f"allowed range (0, {dt_max:.3e}] s for these particles")
    g = np.asarray(gravity, float)
    if g.shape != (3,) or not np.isfinite(g).all():
        raise ConfigError(f"gravity: must be 3 finite numbers, got {gravity}")
    for w in walls:
        if not (0 <= w.material < materials.count):
            raise ConfigError(f"walls[{w.name}].material: index {w.material} not in 0..{materials.count - 1}")
    pair_law = pair_law or hertz_mindlin()
    wall_law = wall_law or hertz_mindlin()
    pos = np.asarray(particles.pos)
    act = np.asarray(particles.active)
    r_max = float(np.max(np.asarray(particles.radius)))
    period = float(period)
    if domain is None:
        p = pos[act] if act.any() else np.zeros((1, 3))
        lo, hi = p.min(0) - 10 * r_max, p.max(0) + 10 * r_max
    else:
        lo, hi = (np.asarray(d, float) for d in domain)
    if lo.shape != (3,) or hi.shape != (3,) or not (hi > lo).all():
        raise ConfigError(f"domain: need lo < hi in every coordinate, got lo={lo}, hi={hi}")
    dims = slice(1, 3) if period else slice(0, 3)  # along a periodic x any position is inside
    outside = act & ((pos[:, dims] < lo[dims]).any(1) | (pos[:, dims] > hi[dims]).any(1))
    if outside.any():
        k = int(np.argmax(outside))
        raise ConfigError(f"pos: particle {k} at {pos[k]} is outside the domain {lo}..{hi}")
    cutoff = interaction_cutoff(particles, materials, pair_law)
    skin = 0.5 * r_max if skin is None else float(skin)
    if period:
        if not (period > 0 and abs(period - (hi[0] - lo[0])) <= 1e-9 * period):
            raise ConfigError(f"period: must be > 0 and equal the domain's x length {hi[0] - lo[0]} m, got {period}")
        if period < 3.0 * (cutoff + skin):
            raise ConfigError(f"period: {period} m is below 3 neighbour cells (3 x (cutoff + skin) = "
                              f"{3.0 * (cutoff + skin):.4g} m); allowed range [{3.0 * (cutoff + skin):.4g}, inf)")
    body = np.asarray(particles.body)
    groups = tuple(int(b) for b in body) if mask_bodies and (body >= 0).any() else ()
    spec = NeighbourSpec(lo=tuple(lo), hi=tuple(hi), cutoff=cutoff, skin=skin,
                         capacity_multiplier=capacity_multiplier, period=period, groups=groups,
                         half=bool(half_list))
    allocate = spec.allocator()
    n = particles.capacity
    park = jnp.asarray(spec.park_positions(n), dtype)
    system = System(materials=materials, pair_law=pair_law, wall_law=wall_law, walls=tuple(walls),
                    gravity=jnp.asarray(g, dtype), dt=jnp.asarray(dt, dtype), lo=jnp.asarray(lo, dtype),
                    hi=jnp.asarray(hi, dtype), park=park, neighbour=spec, allocate=allocate)
    nbrs = allocate(search_positions(particles.pos, particles.active, system.lo, park))
    k = nbrs.idx.shape[1]
    z3 = jnp.zeros((n, 3), dtype)
    state = State(particles=particles, force=z3, torque=z3, nbrs=nbrs,
                  pair_hist=ContactHistory.zeros((n, k), dtype),
                  wall_hist=ContactHistory.zeros((n, len(walls)), dtype),
                  exclude=jnp.full((n, exclusions), n, jnp.int32),
                  wall_force=jnp.zeros((len(walls), 3), dtype), n_contacts=jnp.zeros((), jnp.int32),
                  time=jnp.zeros((), dtype), step=jnp.zeros((), jnp.int32), error=jnp.zeros((), jnp.int32),
                  error_step=jnp.full((), -1, jnp.int32), error_particle=jnp.full((), -1, jnp.int32))
    return system, initial_forces(system, state)


# ---------------------------------------------------------------- stages

def contact_forces(system: System, state: State, p: Particles, nbrs, with_frames: bool = False):
    """Stage 3: pair + wall contact forces and gravity on the positions/velocities in ``p``.
    ``with_frames`` (static): a seventh output, the wall stage's contact frames
    (``forces.wall_forces``)."""
    fp, tp, pair_hist, n_contacts = pair_forces(system.pair_law, p, system.materials, nbrs.idx, state.pair_hist,
                                                state.exclude, system.dt, period=system.neighbour.period)
    fw, tw, wall_hist, wall_force, *frames = wall_forces(system.wall_law, system.walls, p, system.materials,
                                                         state.wall_hist, state.time, system.dt,
                                                         with_frames=with_frames)
    force = fp + fw + p.mass[:, None] * system.gravity
    force = jnp.where(p.active[:, None], force, 0.0)
    torque = jnp.where(p.active[:, None], tp + tw, 0.0)
    return (force, torque, pair_hist, wall_hist, wall_force, n_contacts) + tuple(frames)


@jax.jit  # compiled once per case structure: eager evaluation recompiled the pair stage on every build
def initial_forces(system: System, state: State) -> State:
    """Evaluate forces at the initial state (needed by the first half kick)."""
    f, t, ph, wh, wf, nc = contact_forces(system, state, state.particles, state.nbrs)
    return replace(state, force=f, torque=t, wall_force=wf, n_contacts=nc)


def half_kick(p: Particles, force, torque, dt):
    act = p.active[:, None]
    vel = p.vel + jnp.where(act, 0.5 * dt * force / p.mass[:, None], 0.0)
    angvel = p.angvel + jnp.where(act, 0.5 * dt * torque / p.inertia[:, None], 0.0)
    return replace(p, vel=vel, angvel=angvel)


def drift(p: Particles, dt):
    return replace(p, pos=p.pos + jnp.where(p.active[:, None], dt * p.vel, 0.0))


def update_neighbours(system: System, state: State, p: Particles, rows=None):
    """Stage 2: jax-md update; remap pair history to the new slots when the list was rebuilt.

    ``rows``: (R,) int32, the rows this list holds (a shard of a row-split list,
    ``jaxdem.parallel``: a rebuild builds only these rows, padded with the particle count N);
    None: all N rows."""
    search = search_positions(p.pos, p.active, system.lo, system.park)
    nbrs = state.nbrs.update(search) if rows is None else state.nbrs.update(search, rows=rows)
    # a rebuild, and only a rebuild, moves the reference positions (it runs once some sphere has
    # moved skin / 2); comparing them costs N x 3 per step where comparing the lists cost N x K,
    # and a rebuild that left the list as it was remaps the history onto itself (identity)
    rebuilt = jnp.any(nbrs.reference_position != state.nbrs.reference_position)
    # in a batch, a member whose list was kept remaps onto the same list: the identity (jaxdem.members)
    hist = lax.cond(any_member(rebuilt), lambda h: remap_history(state.nbrs.idx, nbrs.idx, h, sentinel=p.capacity),
                    lambda h: h, state.pair_hist)
    return nbrs, hist


def error_bits(system: System, state: State, p: Particles, nbrs):
    """Stage 5: OR the error bits of this step into the state, keep the first offender."""
    finite = (jnp.isfinite(p.pos).all(1) & jnp.isfinite(p.vel).all(1) & jnp.isfinite(p.angvel).all(1))
    bad = p.active & ~finite
    out_lo, out_hi = p.pos < system.lo, p.pos > system.hi
    if system.neighbour.period:  # periodic along x: only y and z can be left
        out_lo, out_hi = out_lo[:, 1:], out_hi[:, 1:]
    escaped = p.active & finite & (out_lo.any(1) | out_hi.any(1))
    overflow = nbrs.did_buffer_overflow != 0
    code = (jnp.where(bad.any(), errors.NONFINITE, 0) | jnp.where(escaped.any(), errors.ESCAPED, 0)
            | jnp.where(overflow, errors.NEIGHBOUR_OVERFLOW, 0)).astype(jnp.int32)
    first = (state.error == 0) & (code != 0)
    who = jnp.where(bad.any(), jnp.argmax(bad), jnp.where(escaped.any(), jnp.argmax(escaped), -1))
    return (state.error | code, jnp.where(first, state.step, state.error_step),
            jnp.where(first, who.astype(jnp.int32), state.error_particle))


def step(system: System, state: State) -> State:
    """Advance one time step (velocity Verlet). Pure; jit it or scan it."""
    dt = system.dt
    p = half_kick(state.particles, state.force, state.torque, dt)
    p = drift(p, dt)
    nbrs, pair_hist = update_neighbours(system, state, p)
    state = replace(state, nbrs=nbrs, pair_hist=pair_hist, time=state.time + dt)
    force, torque, pair_hist, wall_hist, wall_force, n_contacts = contact_forces(system, state, p, nbrs)
    p = half_kick(p, force, torque, dt)
    error, error_step, error_particle = error_bits(system, state, p, nbrs)
    return replace(state, particles=p, force=force, torque=torque, pair_hist=pair_hist, wall_hist=wall_hist,
                   wall_force=wall_force, n_contacts=n_contacts, step=state.step + 1, error=error,
                   error_step=error_step, error_particle=error_particle)


class Hooks(NamedTuple):
    """What a composed model brings to the host driver ``run``.

    step_fn:    (system, state) -> state, the step scanned (default the bare engine ``step``);
    observe:    (system, state) -> dict of arrays, recorded after every step (None: nothing);
    host_check: (state) -> None, the model's own invariants checked on the host after each
                segment, raising ``SimulationError`` (a device's integer mass balance; None: none);
    place:      (state) -> state, puts the state's arrays where ``step_fn`` runs, before every
                segment (after a host reallocation the new list lies on the default device; a
                run split over devices, ``jaxdem.parallel.RowSplitStep.place``; None: as they are).
    """
    step_fn: Callable = step
    observe: Callable | None = None
    host_check: Callable | None = None
    place: Callable | None = None


# ---------------------------------------------------------------- rollouts

def rollout(system: System, state: State, n_steps: int, segment: int = 100, checkpoint: bool = True,
            observe: Callable | None = None, step_fn: Callable = step):
    """Pure rollout of ``n_steps`` (a multiple of ``segment``); returns ``(state, observations)``.

    ``observe(state) -> pytree`` is recorded once per segment (shape (n_segments, ...)).
    ``checkpoint=True`` rematerialises each segment, and each step inside it, in the backward
    pass: the tape holds the n_steps / segment segment-start states, one segment's step states and
    one step's residuals, instead of every step's residuals; the price is the forward run three
    times (once, again per segment, again per step) before the transposed step. Without the
    per-step level a segment's residuals (hundreds of arrays per step) were stacked step by step:
    on the drum of ``experiments.bench_gradient`` (N = 1 000, float64, 100 steps in segments of
    50) the gradient took 1.9 s and 1 556 MB of XLA temporaries, with it 0.41 s and 91 MB.
    Without a tape (forward run, ``jvp``) checkpointing changes nothing.
    """
    if n_steps % segment:
        raise ConfigError(f"n_steps: {n_steps} must be a multiple of segment={segment}")
    inner = jax.checkpoint(step_fn) if checkpoint else step_fn

    def one_segment(s, _):
        s, _ = lax.scan(lambda c, _: (inner(system, c), None), s, None, length=segment)
        return s, (observe(s) if observe is not None else None)

    seg = jax.checkpoint(one_segment) if checkpoint else one_segment
    return lax.scan(seg, state, None, length=n_steps // segment)


@partial(jax.jit, static_argnames=("n", "step_fn", "observe"))
def _segment(system: System, state: State, n: int, step_fn=step, observe=None):
    """``n`` steps; with ``observe(system, state) -> pytree`` also every step's observation (n, ...)."""
    def body(c, _):
        c = step_fn(system, c)
        return c, (observe(system, c) if observe is not None else None)
    return lax.scan(body, state, None, length=n)


# on the host after an overflow: op by op, each of its ~60 ops was compiled on its own
_remap_history_jit = jax.jit(remap_history)
_cell_occupancy_jit = jax.jit(cell_occupancy, static_argnums=0)


def reallocate(system: System, state: State, extra_capacity: int = 0, grow_only: bool = False,
               min_width: int = 0, keep_cells: bool = False, min_cell_capacity: int = 0) -> State:
    """A new neighbour list for ``state`` sized from its positions (+ ``extra_capacity``, at
    least ``min_width`` wide), with the pair history moved onto it. ``grow_only``: neither the
    list width nor the cell capacity falls below the current list's (an overflow of one must not
    shrink the other: sized afresh from a loose moment, the other would overflow again later,
    each time a recompilation); ``keep_cells``: the cell capacity alone does not fall;
    ``min_cell_capacity``: the cell capacity at least this."""
    p = state.particles
    cells = max(int(state.nbrs.cell_list_capacity or 0) if (grow_only or keep_cells) else 0, int(min_cell_capacity))
    width = max(int(state.nbrs.idx.shape[1]), min_width) if grow_only else min_width
    nbrs = system.allocate(search_positions(p.pos, p.active, system.lo, system.park), extra_capacity=extra_capacity,
                           min_width=width, min_cell_capacity=cells)
    hist = _remap_history_jit(state.nbrs.idx, nbrs.idx, state.pair_hist)
    return replace(state, nbrs=nbrs, pair_hist=hist)


def check(state: State) -> None:
    """Raise SimulationError if the state carries an error bit (naming step and particle)."""
    code = int(state.error)
    if code & (errors.NONFINITE | errors.ESCAPED):
        p = int(state.error_particle)
        pos = np.asarray(state.particles.pos[p]) if p >= 0 else None
        raise SimulationError(f"{errors.describe(code & ~errors.NEIGHBOUR_OVERFLOW)} at step {int(state.error_step)}, "
                              f"particle {p} (position {pos})")
    if code & errors.NEIGHBOUR_OVERFLOW:
        raise SimulationError(f"neighbour-list overflow at step {int(state.error_step)}: reallocate "
                              f"(engine.reallocate) with more capacity and re-run")


def overflow_kind(nbrs) -> str:
    """Which buffer of a neighbour list overflowed: "row" (list width), "cell" (cell capacity),
    "row+cell", or "" for none (jax-md's error bits, set by ``neighbours.rebuild_dense``)."""
    code = int(nbrs.error.code)
    bits = ((partition.PEC.NEIGHBOR_LIST_OVERFLOW, "row"), (partition.PEC.CELL_LIST_OVERFLOW, "cell"))
    return "+".join(name for bit, name in bits if code & int(bit))


def grow_neighbours(system: System, state: State, kind: str, extra_capacity: int) -> State:
    """``state`` with room for what overflowed (``kind``, ``overflow_kind``). A cell-only
    overflow (a cell or a column of three, ``neighbours.rebuild_dense``) raises the cell capacity
    (to the fresh sizing from the current positions, at least a quarter more, at least one more)
    and keeps the list, its width and its history as they are: the list's rows did not overflow,
    and a wider list costs every step of the pair stage. A row overflow reallocates
    (``reallocate(grow_only=True)``), one slot wider at least, its cells grown the same way when
    they overflowed too."""
    nbrs = state.nbrs
    cap, width = int(nbrs.cell_list_capacity or 0), int(nbrs.idx.shape[1])
    cells = 0
    if "cell" in kind and cap:
        p = state.particles
        # the allocator's own cell sizing (occupancy x multiplier, and at least the columns' sizing,
        # + a quarter of the extra), without building a list
        spec = system.neighbour
        occ = int(_cell_occupancy_jit(spec, p.pos, p.active, system.lo, system.park))
        columns = sized_cell_capacity(spec, search_positions(p.pos, p.active, system.lo, system.park))
        fresh = max(int(occ * spec.capacity_multiplier), columns) + int(extra_capacity) // 4
        cells = max(fresh, -(-5 * cap // 4), cap + 1)
        if kind == "cell":
            return replace(state, nbrs=nbrs.set(cell_list_capacity=cells))
    # a row overflow (with or without the cells'): the list sized afresh, its cells grown as above
    return reallocate(system, state, extra_capacity=extra_capacity, grow_only=True, min_width=width + 1,
                      min_cell_capacity=cells)


SHRINK_BELOW = 0.6  # run(shrink_below=...): a list whose fullest row holds less than this share of its width is sized afresh
SHRINK_GAIN = 0.85  # ... and taken only if that makes it at most this share of its width
_fullest_row_jit = jax.jit(lambda idx: jnp.max(jnp.sum(idx < idx.shape[0], axis=1)))


def shrink_neighbours(system: System, state: State) -> State:
    """``state`` on a list sized afresh from its positions (the allocator's sizing, so it holds
    them), the cell capacity kept (a cell overflow would cost a recompilation of its own), the pair
    history moved onto it. Why: a list grown at a dense moment (a bed settling) keeps its width
    after the flow has loosened, and the pair stage and the rebuild cost grow with the width (the
    turning drum of ``experiments/bench_drum``, N = 5000: width 21 grown, 17 afresh, step 4.5 against
    3.6 ms)."""
    return reallocate(system, state, keep_cells=True)


def run(system: System, state: State, n_steps: int, segment: int = 200, hooks: Hooks = Hooks(),
        callback: Callable | None = None, on_reallocate: Callable | None = None, max_retries: int = 8,
        shrink_below: float = 0.0):
    """The host driver (the one loop every long forward run goes through): advance ``n_steps``
    with ``hooks.step_fn``, segment by segment, re-running any segment whose neighbour list
    overflowed with a larger one; ``check`` (non-finite values, escaped particles) and
    ``hooks.host_check(state)`` raise after each segment.

    Returns ``(state, series)``: ``series`` the ``hooks.observe`` observations concatenated per
    key (numpy, (n_steps, ...)), ``{}`` without ``observe``. ``callback(state, steps_done)`` runs
    after each accepted segment. An overflow grows only what overflowed and never shrinks the
    rest (``grow_neighbours``); ``on_reallocate(event)`` receives ``{"step", "kind"
    (``overflow_kind``), "width": [before, after], "cell_capacity": [before, after]}`` for each
    one (each costs a recompilation).

    A list outgrown by the flow narrows: in a run that has not overflowed, after two segments in a
    row that needed no reallocation and ended with as many active particles, a list whose fullest
    row holds less than ``shrink_below`` of its width is sized afresh (``shrink_neighbours``) and
    taken if that cuts its width to at most ``SHRINK_GAIN`` of it (an event of kind "shrink"; a
    width whose fresh sizing was not narrower is not sized again while it stands). A run that
    overflows, or whose particle count moves (a feed, an outlet), is filling or changing, and keeps
    its widths: a list sized for the loaded bed must not be narrowed at an empty start and regrown
    through the fill (a recompilation each time). Off by default (``shrink_below=0``: every width
    the run reaches is kept; a model that sizes its list for a state to come, as the device does
    for its loaded bed, keeps that size); ``SHRINK_BELOW`` for a run whose flow loosens (a bed
    settled, then turned)."""
    step_fn, observe, host_check, place = hooks
    done = 0
    series: dict = {}
    narrowing = shrink_below > 0
    overflowed, kept_width = False, -1  # a width sized afresh in vain is not sized again
    # active particles at the start and after each segment since the start or the last narrowing (the last three)
    counts = [int(jnp.sum(state.particles.active))] if narrowing else []
    while done < n_steps:
        n = min(segment, n_steps - done)
        extra = 0
        for attempt in range(max_retries + 1):
            if place is not None:
                state = place(state)
            new, obs = _segment(system, state, n, step_fn, observe)
            if not (int(new.error) & errors.NEIGHBOUR_OVERFLOW):
                break
            overflowed = True
            extra = max(8, 2 * extra)
            before = (int(state.nbrs.idx.shape[1]), int(state.nbrs.cell_list_capacity or 0))
            event = {"step": int(new.error_step), "kind": overflow_kind(new.nbrs)}
            state = grow_neighbours(system, state, event["kind"], extra)
            if on_reallocate is not None:
                on_reallocate({**event, "width": [before[0], int(state.nbrs.idx.shape[1])],
                               "cell_capacity": [before[1], int(state.nbrs.cell_list_capacity or 0)]})
        else:
            raise SimulationError(f"neighbour list still overflows after {max_retries} reallocations")
        check(new)
        if host_check is not None:
            host_check(new)
        state = new
        width = int(state.nbrs.idx.shape[1])
        if narrowing and not overflowed:
            counts = counts[-2:] + [int(jnp.sum(state.particles.active))]
        if (narrowing and not overflowed and len(counts) == 3 and len(set(counts)) == 1 and width != kept_width
                and state.nbrs.cell_list_fn is not None and int(_fullest_row_jit(state.nbrs.idx)) < shrink_below * width):
            narrow = shrink_neighbours(system, state)
            if int(narrow.nbrs.idx.shape[1]) <= SHRINK_GAIN * width:
                cap = int(state.nbrs.cell_list_capacity or 0)
                state, counts = narrow, counts[-1:]
                if on_reallocate is not None:
                    on_reallocate({"step": int(state.step), "kind": "shrink",
                                   "width": [width, int(state.nbrs.idx.shape[1])],
                                   "cell_capacity": [cap, int(state.nbrs.cell_list_capacity or 0)]})
            else:
                kept_width = width
        if obs is not None:
            for k, v in obs.items():
                series.setdefault(k, []).append(np.asarray(v))
        done += n
        if callback is not None:
            callback(state, done)
    return state, {k: np.concatenate(v) for k, v in series.items()}


def kinetic_energy(state: State) -> jnp.ndarray:
    """Translational + rotational kinetic energy of the active particles."""
    p = state.particles
    e = 0.5 * p.mass * jnp.sum(p.vel ** 2, 1) + 0.5 * p.inertia * jnp.sum(p.angvel ** 2, 1)
    return jnp.sum(jnp.where(p.active, e, 0.0))

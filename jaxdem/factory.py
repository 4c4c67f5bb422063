"""The mixture factory: a seed-flesh mixture of a given total mass and seed mass fraction, placed
into a region at once or fed at a mass rate over time (the seed paper's particle factory:
10 kg = 2 kg of seeds + 8 kg of flesh).

Planning (host side, reproducible from the mixture ``plan``, a numpy ``default_rng`` seed):
* numbers of bodies: n_seed = round(M f / m_seed), n_flesh = round(M (1 - f) / m_cube) with the
  bodies' exact masses (``bodies``), so each total is within half a body's mass of its target;
* the order of the bodies is a random permutation; each flesh cube draws its radii; each body
  draws a uniformly random orientation;
* the region (an axis-aligned box) is cut into cubic cells of edge 2 R_bound + clearance
  (R_bound the largest bounding radius of a body), one body per cell, offset at random inside its
  cell by what the cell leaves free: bodies in different cells cannot overlap, and a body never overlaps
  itself (flesh spheres sit on a non-overlapping lattice; clump members of one seed never
  interact). At once: the cells are filled from the bottom (lowest z first) and the region must
  hold every body (else ConfigError with the cells needed). By rate: body k goes to cell
  k mod S (S cells), round robin;
* sphere slots are laid out body by body in insertion order; seeds are clumps
  (``Particles.body`` = clump index, material 'seed'); flesh spheres have body -1 and are
  bonded (material 'flesh'; with ``flesh_rigid=True`` cubes are clumps too, so a seed is a
  sphere with body >= 0 AND material 'seed'). ``Mixture.piece`` gives the body (piece) index
  of every slot, ``Mixture.piece_kind`` / ``piece_mass`` each body's kind and mass.

Typical use (a device inlet fed at 20 kg/s with the paper's 10 kg, 2 kg of it seeds):
    mix = factory.mixture(mats, 10.0, 0.2, inlet_box, rate=20.0, velocity=(0, 0, -1), plan=0)
    system, state = mixture.build(mix, mats, dt, walls=device_walls, domain=box)
    state, _ = jaxdem.run(system, state, n, hooks=jaxdem.Hooks(mixture.mixture_step))

Feeding at a rate (jittable, ``insert``; in the composed step the module ``MODULE``, phase 0 of
``modules``, at the start of every step; the clumps module then switches the inserted seeds' bodies on):
body k is due at t_k = (mass of bodies 0..k-1) / rate; the next ``candidates`` due bodies are
inserted, in order, when their cell is clear (no active sphere within R_bound + clearance of its
centre), activating their slots with the feed velocity and no spin. A blocked cell delays the
body and all after it (the rate is a target that holds while the inlet clears; the inserted
mass is counted in ``InsertState.mass``).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import bodies as bodies_mod
from . import modules
from .bonds import BondParams, BondState, make_bonds
from .clumps import ClumpParams, ClumpState, activate, make_clumps, random_quaternions
from .errors import ConfigError
from .materials import MaterialTable
from .members import any_member
from .pytree import pytree_dataclass, replace, static_field
from .state import Particles, make_particles

SEED, FLESH = 0, 1


@pytree_dataclass
class InsertParams:
    """Feed schedule; ``mixture.factory_params(system)``. P bodies, N sphere slots."""

    piece: jnp.ndarray  # (N,) int32 body (piece) of each slot, P for spare slots
    pos0: jnp.ndarray  # (N, 3) position of each sphere when its body is inserted
    due: jnp.ndarray  # (P,) s, time the body is due
    site: jnp.ndarray  # (P, 3) centre of the body's cell
    clearance: jnp.ndarray  # (P,) its cell must be free of spheres within this distance of the centre
    mass: jnp.ndarray  # (P,) kg
    clump: jnp.ndarray  # (P,) int32 clump index of a seed, B for flesh
    velocity: jnp.ndarray  # (3,) feed velocity
    cells: jnp.ndarray = None  # (S, 3) cell centres (free_cells)
    cell_of: jnp.ndarray = None  # (P,) int32 the body's planned cell (free_cells)
    cell_clearance: jnp.ndarray = None  # () a cell takes any body when clear within this of its centre
    candidates: int = static_field(default=4)
    free_cells: bool = static_field(default=False)  # a due body takes the next clear cell, not only its own

    @property
    def count(self) -> int:
        return self.due.shape[0]


@pytree_dataclass
class InsertState:
    """Feed progress; ``mixture.factory_state(system, state)``."""

    next: jnp.ndarray  # () int32, bodies inserted so far (in order)
    mass: jnp.ndarray  # () kg inserted so far


@dataclasses.dataclass(frozen=True)
class Mixture:
    """A planned mixture: initial particles and module pytrees, and the plan's bookkeeping."""

    particles: Particles
    bonds: BondParams
    bond_state: BondState
    exclusion_width: int
    clumps: ClumpParams
    clump_state: ClumpState
    insert: InsertParams | None  # None when everything is placed at once
    insert_state: InsertState | None
    piece: np.ndarray  # (N,) body of each slot (-1: spare)
    piece_kind: np.ndarray  # (P,) SEED or FLESH
    piece_mass: np.ndarray  # (P,) kg
    seed_mass: float  # kg planned
    flesh_mass: float  # kg planned
    cell: np.ndarray  # (3,) m, cell edges
    n_cells: int = 0  # cells in the region (bodies k and k + n_cells share a cell when fed)

    @property
    def n_pieces(self) -> int:
        return len(self.piece_kind)

    @property
    def n_seeds(self) -> int:
        return int(np.sum(self.piece_kind == SEED))

    @property
    def n_flesh(self) -> int:
        return int(np.sum(self.piece_kind == FLESH))


def quat_matrix_np(q) -> np.ndarray:
    """Host-side (n, 3, 3) rotation matrices of unit quaternions (n, 4) (w, x, y, z)."""
    w, x, y, z = np.asarray(q, float).T
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).reshape(-1, 3, 3)


def _cells(lo, hi, cell):
    cell = np.broadcast_to(np.asarray(cell, float), (3,))
    n = np.floor((hi - lo) / cell + 1e-9).astype(int)
    if (n < 1).any():
        return np.zeros((0, 3))
    g = [lo[k] + (np.arange(n[k]) + 0.5) * cell[k] + 0.5 * ((hi[k] - lo[k]) - n[k] * cell[k]) for k in range(3)]
    gx, gy, gz = np.meshgrid(*g, indexing="ij")
    c = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)
    return c[np.lexsort((c[:, 0], c[:, 1], c[:, 2]))]  # bottom layer first


def _within_annulus(cells: np.ndarray, cell: np.ndarray, about_axis) -> np.ndarray:
    """(S,) bool: the cell (centre, edges ``cell``) lies within r_in <= |(y, z)| <= r_out."""
    r_in, r_out = (float(v) for v in about_axis)
    if not (0.0 <= r_in < r_out and np.isfinite(r_out)):
        raise ConfigError(f"about_axis: need 0 <= r_in < r_out (m), got {about_axis}")
    rho = np.hypot(cells[:, 1], cells[:, 2])
    half_diag = 0.5 * float(np.hypot(cell[1], cell[2]))
    return (rho - half_diag >= r_in) & (rho + half_diag <= r_out)


def _check(total_mass, seed_fraction, region, rate, orientation, candidates, clearance):
    """Validated ``(total_mass, lo, hi)``; ConfigError naming the field otherwise."""
    total_mass = float(total_mass)
    if not (total_mass > 0 and np.isfinite(total_mass)):
        raise ConfigError(f"total_mass: must be finite and > 0, got {total_mass}")
    if not (0.0 <= seed_fraction <= 1.0):
        raise ConfigError(f"seed_fraction: must be in [0, 1], got {seed_fraction}")
    if rate is not None and not (rate > 0 and np.isfinite(rate)):
        raise ConfigError(f"rate: must be finite and > 0 kg/s (or None for at once), got {rate}")
    if orientation not in ("random", "aligned"):
        raise ConfigError(f"orientation: 'random' or 'aligned', got {orientation!r}")
    if candidates < 1:
        raise ConfigError(f"candidates: must be >= 1, got {candidates}")
    if not (clearance >= 0):
        raise ConfigError(f"clearance: must be >= 0 m, got {clearance}")
    lo, hi = (np.asarray(v, float).reshape(3) for v in region)
    if not (hi > lo).all():
        raise ConfigError(f"region: need lo < hi in every coordinate, got lo={lo}, hi={hi}")
    return total_mass, lo, hi


def plan_bodies(rng: np.random.Generator, total_mass: float, seed_fraction: float, seed_t: bodies_mod.Template,
                flesh_options: dict, flesh_rigid: bool):
    """Kinds (P,) in a random order and one template per body (module docstring, first two items).

    Draws from ``rng``: the permutation, then each flesh cube's radii in body order.
    """
    probe = bodies_mod.flesh_template(np.random.default_rng(0), **flesh_options)
    n_seed = int(round(total_mass * seed_fraction / seed_t.mass))
    n_flesh = int(round(total_mass * (1.0 - seed_fraction) / probe.mass))
    kinds = rng.permutation(np.array([SEED] * n_seed + [FLESH] * n_flesh, int))
    as_body = bodies_mod.as_rigid if flesh_rigid else (lambda t: t)
    templates = [seed_t if k == SEED else as_body(bodies_mod.flesh_template(rng, **flesh_options)) for k in kinds]
    if not templates:
        raise ConfigError(f"total_mass: {total_mass} kg is less than half a body; nothing to insert")
    return kinds, templates


def plan_cells(rng: np.random.Generator, templates, orientation: str, clearance: float):
    """Orientations (P, 4), half extents (P, 3) of each body's box in the world axes and the cell
    edges (3,): a cube of 2 R_bound + clearance (random orientations, drawn from ``rng``) or the
    largest half extent per axis (aligned)."""
    n = len(templates)
    if orientation == "random":
        quats = random_quaternions(rng, n)
        r_bound = max(t.bounding_radius for t in templates)
        cell = np.full(3, 2.0 * r_bound + clearance)
        half = np.array([np.full(3, t.bounding_radius) for t in templates])
    else:
        quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        half = np.array([0.5 * t.extent + np.abs((t.offsets + t.radii[:, None]).max(0)
                                                 + (t.offsets - t.radii[:, None]).min(0)) / 2 for t in templates])
        cell = 2.0 * half.max(0) + clearance
    return quats, half, cell


def place_sites(rng: np.random.Generator, cells: np.ndarray, half: np.ndarray, cell: np.ndarray,
                clearance: float) -> np.ndarray:
    """(P, 3) body centres: body k in cell k mod S, offset uniformly inside what its cell leaves
    free (half the cell, less its half extent and half the clearance, per axis)."""
    n = len(half)
    sites = cells[np.arange(n) % len(cells)]
    slack = np.maximum(0.5 * cell[None, :] - half - 0.5 * clearance, 0.0)
    return sites + rng.uniform(-1.0, 1.0, (n, 3)) * slack


@dataclasses.dataclass(frozen=True)
class SphereLayout:
    """Host arrays of the N planned sphere slots (bodies laid out in insertion order) and of the
    bonds of the bonded bodies (global slot indices)."""

    pos: np.ndarray  # (N, 3) m
    radius: np.ndarray  # (N,)
    mass: np.ndarray  # (N,)
    inertia: np.ndarray  # (N,)
    material: np.ndarray  # (N,) int32
    piece: np.ndarray  # (N,) body of each slot
    body: np.ndarray  # (N,) clump index, -1 for bonded spheres
    offset: np.ndarray  # (N, 3) body-frame offset of a clump member
    clump_of_piece: np.ndarray  # (P,) clump index of each body, -1 if bonded
    bonds: tuple  # (i, j, radius, kn, ks, sigma_c, tau_c, damping), each (nb,)

    @property
    def n_clumps(self) -> int:
        return int(np.sum(self.clump_of_piece >= 0))


def lay_out_spheres(templates, sites: np.ndarray, quats: np.ndarray, materials: MaterialTable) -> SphereLayout:
    """Every body's spheres at ``sites`` turned by ``quats``; rigid bodies numbered as clumps in
    body order, bonded bodies' bonds shifted to global slots."""
    sizes = np.array([t.size for t in templates])
    start = np.concatenate([[0], np.cumsum(sizes)])
    n_spheres = int(start[-1])
    rot = quat_matrix_np(quats)
    pos = np.zeros((n_spheres, 3))
    radius = np.zeros(n_spheres)
    mass = np.zeros(n_spheres)
    inertia = np.zeros(n_spheres)
    mat = np.zeros(n_spheres, np.int32)
    piece = np.zeros(n_spheres, np.int64)
    body = np.full(n_spheres, -1, np.int64)
    offset = np.zeros((n_spheres, 3))
    clump_of_piece = np.full(len(templates), -1, np.int64)
    cols = tuple([] for _ in range(8))
    n_clumps = 0
    for k, t in enumerate(templates):
        s = slice(start[k], start[k + 1])
        pos[s] = sites[k] + t.offsets @ rot[k].T
        radius[s], mass[s], inertia[s] = t.radii, t.sphere_mass, t.sphere_inertia
        mat[s] = materials.index(t.material)
        piece[s] = k
        if t.rigid:
            body[s] = n_clumps
            offset[s] = t.offsets
            clump_of_piece[k] = n_clumps
            n_clumps += 1
        else:
            for col, v in zip(cols, (t.bonds[:, 0] + start[k], t.bonds[:, 1] + start[k], t.bond_radius, t.kn, t.ks,
                                     t.sigma_c, t.tau_c, t.damping)):
                col.append(v)
    bonds = tuple(np.concatenate(c) if c else np.zeros(0) for c in cols)
    return SphereLayout(pos=pos, radius=radius, mass=mass, inertia=inertia, material=mat, piece=piece, body=body,
                        offset=offset, clump_of_piece=clump_of_piece, bonds=bonds)


def _pad(a: np.ndarray, pad: int, fill) -> np.ndarray:
    """``a`` with ``pad`` spare rows of ``fill`` appended along axis 0."""
    return np.concatenate([a, np.full((pad,) + a.shape[1:], fill, dtype=a.dtype)])


def build_modules(lay: SphereLayout, templates, sites, quats, materials: MaterialTable, capacity: int, at_once: bool,
                  velocity, dtype):
    """``(particles, (bond params, bond state, exclusion width), (clump params, clump state))`` of
    the layout in ``capacity`` slots: active at once with the feed velocity, or all waiting for
    ``insert``. Spare slots carry the last slot's mass and inertia (never active)."""
    n_spheres = len(lay.radius)
    particles = make_particles(lay.pos, lay.radius, lay.material, materials, body=lay.body,
                               active=np.full(n_spheres, at_once), capacity=capacity, dtype=dtype)
    pad = capacity - n_spheres
    f = lambda a, fill: jnp.asarray(np.concatenate([a, np.full(pad, fill)]), dtype)
    particles = replace(particles, mass=f(lay.mass, float(particles.mass[-1]) if pad else 0.0),
                        inertia=f(lay.inertia, float(particles.inertia[-1]) if pad else 0.0))
    i, j, brad, kn, ks, sc, tc, zeta = lay.bonds
    bonds = make_bonds(i.astype(int), j.astype(int), brad, kn, ks, sc, tc, capacity, damping=zeta, dtype=dtype)
    rigid = np.flatnonzero(lay.clump_of_piece >= 0)  # bodies that are clumps (seeds, rigid cubes)
    n_clumps = len(rigid)
    clumps = make_clumps(_pad(lay.body, pad, -1), _pad(lay.offset, pad, 0.0), np.array([templates[k].mass for k in rigid]),
                         np.array([templates[k].inertia for k in rigid]).reshape(-1, 3), sites[rigid], quats[rigid],
                         vel=np.tile(np.asarray(velocity, float), (n_clumps, 1)) if at_once else None,
                         active=np.full(n_clumps, at_once), dtype=dtype)
    if at_once:
        particles = replace(particles, vel=jnp.broadcast_to(jnp.asarray(velocity, dtype), particles.pos.shape)
                            * particles.active[:, None])
    return particles, bonds, clumps


def feed_schedule(lay: SphereLayout, templates, sites, half, piece_mass, rate: float, orientation: str,
                  clearance: float, velocity, capacity: int, candidates: int, dtype, cells=None):
    """``(InsertParams, InsertState)``: body k due at (mass of bodies 0..k-1) / rate; its cell
    must be clear within its reach (bounding radius; aligned: at most the half diagonal of its
    box) plus ``clearance``. ``cells`` (S, 3): the cell centres, given for a free-cell feed
    (a due body goes to the next clear cell, ``insert``)."""
    n_pieces = len(templates)
    pad = capacity - len(lay.radius)
    due = np.concatenate([[0.0], np.cumsum(piece_mass)[:-1]]) / rate
    reach = np.array([t.bounding_radius for t in templates])
    keep_clear = (reach if orientation == "random" else np.minimum(reach, np.linalg.norm(half, axis=1))) + clearance
    ins = InsertParams(piece=jnp.asarray(_pad(lay.piece, pad, n_pieces), jnp.int32),
                       pos0=jnp.asarray(_pad(lay.pos, pad, 0.0), dtype), due=jnp.asarray(due, dtype),
                       site=jnp.asarray(sites, dtype), clearance=jnp.asarray(keep_clear, dtype),
                       mass=jnp.asarray(piece_mass, dtype),
                       clump=jnp.asarray(np.where(lay.clump_of_piece >= 0, lay.clump_of_piece, lay.n_clumps), jnp.int32),
                       velocity=jnp.asarray(velocity, dtype), candidates=int(candidates))
    if cells is not None:
        cell_of = np.arange(n_pieces) % len(cells)
        reach_from_centre = keep_clear + np.linalg.norm(sites - cells[cell_of], axis=1)
        ins = replace(ins, cells=jnp.asarray(cells, dtype), cell_of=jnp.asarray(cell_of, jnp.int32),
                      cell_clearance=jnp.asarray(reach_from_centre.max(), dtype), free_cells=True)
    return ins, InsertState(next=jnp.zeros((), jnp.int32), mass=jnp.zeros((), dtype))


def mixture(materials: MaterialTable, total_mass: float, seed_fraction: float, region, rate: float | None = None,
            plan: int = 0, velocity=(0.0, 0.0, 0.0), clearance: float = 0.5e-3, candidates: int = 4,
            seed_body: bodies_mod.Template | None = None, flesh_options: dict | None = None,
            extra_capacity: int = 0, orientation: str = "random", flesh_rigid: bool = False,
            about_axis: tuple | None = None, free_cells: bool = False, dtype=jnp.float32) -> Mixture:
    """Plan a mixture of ``total_mass`` kg with ``seed_fraction`` of it in seeds, in the box
    ``region = (lo, hi)``; at once (``rate=None``) or fed at ``rate`` kg/s (module docstring).

    ``plan``: the mixture plan, a numpy ``default_rng`` seed (the same plan gives bit-identical
    output). ``clearance`` (m): free space between neighbouring cells' bodies. ``orientation``:
    ``"random"`` (uniform random orientations, cubic cells of the largest bounding sphere) or
    ``"aligned"`` (body axes on the world axes, seeds lying flat, box cells of the largest extent
    per axis: several times denser for flat seeds). ``flesh_rigid``: flesh cubes as rigid clumps
    instead of bonded spheres (valid while no bond would break, e.g. in a heap; it lifts the
    bonds' time-step limit). ``about_axis = (r_in, r_out)`` (m): keep only the cells that lie
    wholly at distances r_in..r_out from the x axis (a feed inside a drum, between shaft and bed).
    ``free_cells`` (fed only): a due body goes to the next clear cell in turn instead of waiting
    for its own (``insert``): the rate holds where blades or the bed block cells for a while.

    ``seed_body``: the seed template (default ``bodies.seed_template()``); ``flesh_options``:
    keyword arguments of ``bodies.flesh_template``. Raises ConfigError naming the field for a
    non-positive mass or rate, a fraction outside [0, 1], a negative clearance, an inverted
    region, or a region too small for an at-once placement.

    Pieces, in order (the random draws happen in this order): ``plan_bodies`` (kinds, flesh
    radii), ``plan_cells`` (orientations, cell size), ``place_sites`` (offsets in the cells),
    ``lay_out_spheres``, ``build_modules`` and, when fed, ``feed_schedule``.
    """
    total_mass, lo, hi = _check(total_mass, seed_fraction, region, rate, orientation, candidates, clearance)
    rng = np.random.default_rng(plan)
    seed_t = seed_body if seed_body is not None else bodies_mod.seed_template()
    kinds, templates = plan_bodies(rng, total_mass, seed_fraction, seed_t, dict(flesh_options or {}), flesh_rigid)
    n_pieces = len(templates)
    quats, half, cell = plan_cells(rng, templates, orientation, clearance)
    cells = _cells(lo, hi, cell)
    if about_axis is not None:
        cells = cells[_within_annulus(cells, cell, about_axis)]
    if len(cells) == 0:
        raise ConfigError(f"region: {hi - lo} m holds no cell of {cell} m (the largest body plus clearance)")
    if rate is None and len(cells) < n_pieces:
        raise ConfigError(f"region: holds {len(cells)} cells of {np.round(cell, 5)} m but {n_pieces} bodies need a "
                          f"cell each; enlarge the region (volume >= {n_pieces * np.prod(cell):.3g} m^3) or feed "
                          f"at a rate")
    sites = place_sites(rng, cells, half, cell, clearance)
    lay = lay_out_spheres(templates, sites, quats, materials)
    capacity = len(lay.radius) + int(extra_capacity)
    at_once = rate is None
    particles, (bparams, bstate, width), (cparams, cstate) = build_modules(
        lay, templates, sites, quats, materials, capacity, at_once, velocity, dtype)
    piece_mass = np.array([t.mass for t in templates])
    ins, ins_state = (None, None) if at_once else feed_schedule(
        lay, templates, sites, half, piece_mass, rate, orientation, clearance, velocity, capacity,
        min(candidates, len(cells)), dtype, cells=cells if free_cells else None)
    return Mixture(particles=particles, bonds=bparams, bond_state=bstate, exclusion_width=width, clumps=cparams,
                   clump_state=cstate, insert=ins, insert_state=ins_state,
                   piece=_pad(lay.piece, capacity - len(lay.radius), -1), piece_kind=kinds, piece_mass=piece_mass,
                   seed_mass=float(piece_mass[kinds == SEED].sum()), flesh_mass=float(piece_mass[kinds == FLESH].sum()),
                   cell=cell, n_cells=len(cells))


def _clear(points, reach, p: Particles, time, walls, period):
    """(K,) bool: no active sphere's surface and no wall comes within ``reach`` (K,) or () of
    the point (K, 3) (inactive slots never block; ``period`` > 0: nearest x image)."""
    d = p.pos[None, :, :] - points[:, None, :]
    if period:
        d = d.at[..., 0].set(d[..., 0] - period * jnp.round(d[..., 0] / period))
    free = jnp.sqrt(jnp.sum(d ** 2, -1)) - p.radius[None, :]
    free = jnp.where(p.active[None, :], free, jnp.inf)
    clear = jnp.min(free, axis=1) >= reach
    for w in walls:
        clear = clear & (jax.vmap(lambda x, w=w: w.distance(x, time))(points) >= reach)
    return clear


def _free_cell_insert(ip: InsertParams, ist: InsertState, p: Particles, time, walls, period):
    """``(ok (C,), c (C,), shift (C, 3))``: the due candidates, in order, each moved from its
    planned cell to the next clear one (search from cell ``next mod S``, so the cells take
    turns); a cell is clear when no active sphere and no wall comes within
    ``cell_clearance`` (the largest reach of a body from its cell's centre plus the clearance)
    of its centre. Bodies never share a cell, so inserted bodies never overlap."""
    n_p, n_c = ip.count, ip.cells.shape[0]
    cand = ist.next + jnp.arange(ip.candidates)
    valid = cand < n_p
    c = jnp.where(valid, cand, 0)
    due = jnp.cumprod((valid & (ip.due[c] <= time)).astype(jnp.int32)).astype(bool)
    # the (S, N) cell census only while a body is due (the feed lasts a fraction of the run)
    # in a batch a member with nothing due gets the census too, unread: its ``ok`` below is all false
    clear = jax.lax.cond(any_member(due[0]), lambda: _clear(ip.cells, ip.cell_clearance, p, time, walls, period),
                         lambda: jnp.zeros((n_c,), bool))
    start = jnp.mod(ist.next, n_c)
    order = jnp.mod(start + jnp.arange(n_c), n_c)
    rank = jnp.cumsum(clear[order].astype(jnp.int32))
    k = jnp.searchsorted(rank, jnp.arange(1, ip.candidates + 1))  # the i-th clear cell in turn
    ok = due & (k < n_c)
    j = order[jnp.clip(k, 0, n_c - 1)]
    shift = jnp.where(ok[:, None], ip.cells[j] - ip.cells[ip.cell_of[c]], 0.0)
    return ok, c, shift


def insert(ip: InsertParams, ist: InsertState, particles: Particles, time, cparams: ClumpParams | None = None,
           cstate: ClumpState | None = None, walls: tuple = (), period: float = 0.0):
    """Insert the next due bodies whose cells are clear (module docstring); jittable.

    ``walls``: the system's walls (``geometry.Wall``) at ``time``; a cell is clear only where
    every wall's signed distance from its centre is at least the body's reach plus the
    clearance too (a feed inside a machine, between moving blades). ``period`` > 0: x is
    periodic with that length (unwrapped positions; distances to the nearest image).

    Returns ``(particles, insert_state, clump_state, inserted)`` with ``inserted`` (N,) bool the
    slots switched on in this call.
    """
    p = particles
    n_p = ip.count
    if ip.free_cells:
        ok, c, shift = _free_cell_insert(ip, ist, p, time, walls, period)
        return _switch_on(ip, ist, p, ok, c, shift, cparams, cstate)
    cand = ist.next + jnp.arange(ip.candidates)
    valid = cand < n_p
    c = jnp.where(valid, cand, 0)
    due = ip.due[c] <= time
    site = ip.site[c]
    clear = _clear(site, ip.clearance[c], p, time, walls, period)
    ok = jnp.cumprod((valid & due & clear).astype(jnp.int32)).astype(bool)
    return _switch_on(ip, ist, p, ok, c, None, cparams, cstate)


def _switch_on(ip: InsertParams, ist: InsertState, p: Particles, ok, c, shift, cparams, cstate):
    """Activate the slots of the candidates ``c`` (C,) where ``ok``, moved by ``shift`` (C, 3)
    (None: in their planned cells)."""
    n_p = ip.count
    new_piece = jnp.zeros((n_p + 1,), bool).at[jnp.where(ok, c, n_p)].set(True)[:n_p]
    slot_new = jnp.concatenate([new_piece, jnp.zeros((1,), bool)])[ip.piece]
    m = slot_new[:, None]
    pos0 = ip.pos0
    if shift is not None:
        by_piece = jnp.zeros((n_p + 1, 3), pos0.dtype).at[jnp.where(ok, c, n_p)].set(shift)
        pos0 = pos0 + by_piece[ip.piece]
    p = replace(p, active=p.active | slot_new, pos=jnp.where(m, pos0, p.pos),
                vel=jnp.where(m, ip.velocity, p.vel), angvel=jnp.where(m, 0.0, p.angvel))
    if cparams is not None and cparams.count > 0:
        nb = cparams.count
        body_new = jnp.zeros((nb + 1,), bool).at[jnp.where(new_piece, ip.clump, nb)].set(True)[:nb]
        pos = cstate.pos
        if shift is not None:
            pos = pos + jnp.zeros((nb + 1, 3), pos.dtype).at[jnp.where(ok, ip.clump[c], nb)].set(shift)[:nb]
        cstate = activate(cparams, cstate, body_new, pos, cstate.quat,
                          jnp.broadcast_to(ip.velocity, cstate.vel.shape))
    ist = InsertState(next=ist.next + jnp.sum(ok).astype(jnp.int32),
                      mass=ist.mass + jnp.sum(jnp.where(new_piece, ip.mass, 0.0)))
    return p, ist, cstate, slot_new


def _init(ip: InsertParams, particles) -> InsertState:
    return InsertState(next=jnp.zeros((), jnp.int32), mass=jnp.zeros((), ip.mass.dtype))


def _feed(ip: InsertParams, ist: InsertState, particles: Particles, ctx):
    p, ist, _, _ = insert(ip, ist, particles, ctx.state.time, walls=ctx.system.walls,
                          period=ctx.system.neighbour.period)
    return p, ist


#: The feed in the composed step (``modules``, phase 0): parameters ``InsertParams``, state ``InsertState``.
MODULE = modules.module(init=_init, feed=_feed)

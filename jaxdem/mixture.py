"""Seed-flesh mixtures on the engine: the bonds, clumps and factory modules composed into one
step (``modules``), building a run from a planned mixture, and typed access to the modules.

``build_parts`` composes, in this order (``modules``: every phase runs over the tuple in order)
    bonds.MODULE    BondParams / BondState       (bonds.py; when there are bonds)
    factory.MODULE  InsertParams / InsertState   (factory.py; when feeding at a rate)
    the caller's modules (a device, a body force), as given
    clumps.MODULE   ClumpParams / ClumpState     (clumps.py; last: members follow their bodies)
so ``mixture_step`` (= ``modules.step``) is, in order:
    0. feed: insert the due bodies whose cells are clear; switch their clumps on;
    1. half kick + drift of the free spheres (engine) and of the clumps (V, L kick; X, q drift),
       members placed from their bodies;
    2. neighbour update (engine); ``State.exclude`` rebuilt from the intact bonds;
    3. contact forces + gravity (engine), bond forces (breakage), the caller's modules' loads,
       then the loads summed onto the clumps;
    4. second half kick of the spheres and clumps, members' velocities from their bodies;
    5. error bits (engine); 6. the caller's modules' ``after`` (a device's outlets), then the
       clumps whose members all left are switched off.
Everything is pure with static shapes: jit it, scan it (``engine.rollout(..., step_fn=mixture_step)``)
or drive it with ``engine.run(..., hooks=engine.Hooks(mixture_step))``. Read the modules' parameters and states
with ``bonds_params`` / ``bonds_state``, ``clumps_params`` / ``clumps_state``, ``factory_params`` /
``factory_state`` (None where the module is absent), or ``modules.params_of`` / ``state_of``.
"""
from __future__ import annotations

from functools import cache
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import bonds as bonds_mod
from . import clumps as clumps_mod
from . import factory as factory_mod
from . import modules as modules_mod
from .contact import ContactHistory, hertz_mindlin, hertz_mindlin_jkr
from .engine import State, System, build as engine_build
from .engine import initial_forces as engine_initial_forces, reallocate
from .errors import ConfigError
from .materials import MaterialTable
from .neighbours import search_positions
from .pytree import replace

#: The composed step: the engine with every module of the system (``modules.step``).
mixture_step = modules_mod.step


# ---------------------------------------------------------------- typed access

def bonds_params(system: System) -> bonds_mod.BondParams | None:
    return modules_mod.params_of(system, bonds_mod.MODULE)


def bonds_state(system: System, state: State) -> bonds_mod.BondState | None:
    return modules_mod.state_of(system, state, bonds_mod.MODULE)


def clumps_params(system: System) -> clumps_mod.ClumpParams | None:
    return modules_mod.params_of(system, clumps_mod.MODULE)


def clumps_state(system: System, state: State) -> clumps_mod.ClumpState | None:
    return modules_mod.state_of(system, state, clumps_mod.MODULE)


def factory_params(system: System) -> factory_mod.InsertParams | None:
    return modules_mod.params_of(system, factory_mod.MODULE)


def factory_state(system: System, state: State) -> factory_mod.InsertState | None:
    return modules_mod.state_of(system, state, factory_mod.MODULE)


def force_module(f: Callable) -> modules_mod.Module:
    """A module adding ``f(system, state, particles) -> (force (N, 3), torque (N, 3))`` to the
    loads of the active spheres (external loads, actuators; no parameters or state of its
    own). The same ``f`` gives the same module, so jitted drivers compile once."""
    return _force_module(f)


@cache
def _force_module(f: Callable) -> modules_mod.Module:
    def update(params, state, p, ctx):
        fe, te = f(ctx.system, ctx.state, p)
        return jnp.where(p.active[:, None], fe, 0.0), jnp.where(p.active[:, None], te, 0.0), state
    return modules_mod.module(update=update)


def initial_loads(system: System, state: State) -> State:
    """Forces of the initial state (contacts with the bonded pairs excluded, gravity, the modules'
    loads with ``ctx.advance`` False: bond loads are not advanced) and the clumps' loads, as the
    first half kick needs them.

    The contact part goes through ``engine.initial_forces`` with the engine's own structure
    (``extra=None``), so it reuses the compilation ``engine.build`` already made."""
    state = modules_mod.with_exclusions(system, state)
    # engine.build starts from an int32 contact count (the evaluated one may be int64 under x64)
    base = engine_initial_forces(replace(system, extra=None),
                                 replace(state, extra=None, n_contacts=state.n_contacts.astype(jnp.int32)))
    return modules_mod.module_loads(system, state, base)


def build(mix: factory_mod.Mixture, materials: MaterialTable, dt: float, walls: tuple = (), gravity=(0.0, 0.0, -9.81),
          pair_law=None, wall_law=None, domain=None, skin=None, capacity_multiplier: float = 1.5,
          check_dt: bool = True, modules: tuple = (), neighbour_extra: int = 0, period: float = 0.0):
    """``(system, state)`` for a planned mixture, ready for ``mixture_step``.

    Defaults: particle pairs with EDEM's Hertz-Mindlin + JKR (the seed paper's Table 3 pairs),
    walls with Hertz-Mindlin (Table 4). ``domain`` defaults to the planned positions' box widened
    by ten bodies' cells. ``modules``: the caller's ``(Module, params[, state])`` entries
    (``build_parts``).
    When feeding at a rate, the neighbour list is sized for one body in each inlet cell;
    ``neighbour_extra`` adds slots per sphere (a clump member lists its own clump's members
    too, so a heap of seeds needs ~15 more than the loose start). A list that still overflows
    is reallocated by ``engine.run`` (a recompilation each time); a pure ``rollout`` needs it
    sized beforehand (``engine.reallocate``).
    """
    pair_law = pair_law or hertz_mindlin_jkr()
    wall_law = wall_law or hertz_mindlin()
    system, state = build_parts(mix.particles, materials, dt, bonds=(mix.bonds, mix.bond_state, mix.exclusion_width),
                       clumps=(mix.clumps, mix.clump_state) if mix.clumps.count else None,
                       insert=(mix.insert, mix.insert_state) if mix.insert is not None else None,
                       walls=walls, gravity=gravity, pair_law=pair_law, wall_law=wall_law,
                       domain=domain if domain is not None else _default_domain(mix),
                       skin=skin, capacity_multiplier=capacity_multiplier, check_dt=check_dt,
                       modules=modules, period=period)
    if mix.insert is not None:
        # Size the neighbour list for one body in every cell, not for the empty start: the list
        # would overflow as soon as the first bodies go in.
        planned = jnp.asarray((mix.piece >= 0) & (mix.piece < max(mix.n_cells, 1)))  # one body per cell
        nbrs = system.allocate(search_positions(mix.insert.pos0, planned, system.lo, system.park),
                               extra_capacity=int(neighbour_extra))
        state = replace(state, nbrs=nbrs, pair_hist=ContactHistory.zeros(nbrs.idx.shape, state.particles.pos.dtype))
    elif neighbour_extra:
        state = reallocate(system, state, extra_capacity=int(neighbour_extra))
    return system, state


def _default_domain(mix):
    pos = np.asarray(mix.insert.pos0 if mix.insert is not None else mix.particles.pos)
    real = mix.piece >= 0
    p = pos[real] if real.any() else np.zeros((1, 3))
    pad = 10.0 * np.max(mix.cell)
    return p.min(0) - pad, p.max(0) + pad


def build_parts(particles, materials: MaterialTable, dt: float, bonds=None, clumps=None, insert=None, walls=(),
                gravity=(0.0, 0.0, -9.81), pair_law=None, wall_law=None, domain=None, skin=None,
                capacity_multiplier: float = 1.5, check_dt: bool = True, modules: tuple = (), period: float = 0.0):
    """``(system, state)`` from parts: ``bonds = (BondParams, BondState, width)``,
    ``clumps = (ClumpParams, ClumpState)``, ``insert = (InsertParams, InsertState)`` (each may be
    None), and the caller's ``modules``, entries ``(Module, params)`` or ``(Module, params, state)``
    (a missing state is ``Module.init(params, particles)``), composed in the order of the module
    docstring.

    With ``check_dt``, dt must also be within the bonds' stability limit (ConfigError otherwise)."""
    own = (bonds_mod.MODULE, clumps_mod.MODULE, factory_mod.MODULE)
    for k, entry in enumerate(modules):
        if isinstance(entry, tuple) and entry and entry[0] in own:
            raise ConfigError(f"modules[{k}]: bonds, clumps and the factory are given as bonds=, clumps=, insert=")
    width = 0
    entries = []
    if bonds is not None:
        bp, bs, width = bonds
        if bp.count:
            entries.append((bonds_mod.MODULE, bp, bs))
    if insert is not None:
        entries.append((factory_mod.MODULE,) + tuple(insert))
    entries.extend(modules)
    if clumps is not None:
        cp, cs = clumps
        if cp.offset.shape[0] != particles.capacity:
            raise ConfigError(f"clumps: offsets for {cp.offset.shape[0]} slots, particles have {particles.capacity}")
        entries.append((clumps_mod.MODULE, cp, cs))
        particles = jax.jit(clumps_mod.place_members)(cp, cs, particles)
    stack = modules_mod.stack(entries)
    if check_dt and bonds is not None and bonds[0].count:
        dt_b = bonds_mod.critical_time_step(bonds[0], particles)
        if float(dt) > dt_b:
            raise ConfigError(f"dt: {float(dt):.3e} s is above the bonds' stability limit; allowed range "
                              f"(0, {dt_b:.3e}] s (bonds.critical_time_step)")
    system, state = engine_build(particles, materials, dt, walls=walls, gravity=gravity, pair_law=pair_law,
                                 wall_law=wall_law, domain=domain, skin=skin,
                                 capacity_multiplier=capacity_multiplier, exclusions=width, check_dt=check_dt,
                                 period=period)
    system = replace(system, extra=stack)
    state = replace(state, extra=modules_mod.initial_states(entries, particles))
    return system, initial_loads(system, state)


def kinetic_energy(system: System, state: State) -> jnp.ndarray:
    """Kinetic energy of the free spheres plus that of the clumps as rigid bodies."""
    p = state.particles
    free = p.active
    cp = clumps_params(system)
    e = 0.0
    if cp is not None:
        free = free & ~clumps_mod.member_mask(cp)
        e = clumps_mod.kinetic_energy(cp, clumps_state(system, state))
    es = 0.5 * p.mass * jnp.sum(p.vel ** 2, 1) + 0.5 * p.inertia * jnp.sum(p.angvel ** 2, 1)
    return e + jnp.sum(jnp.where(free, es, 0.0))


def diagnostics(system: System, state: State) -> dict:
    """Per-step scalars for records and the seed paper's Figure 12: bond counts and normal-force
    statistics, active sphere count, inserted mass, contacts."""
    out = {"n_active": jnp.sum(state.particles.active), "n_contacts": state.n_contacts, "time": state.time}
    bs, fs = bonds_state(system, state), factory_state(system, state)
    if bs is not None:
        out.update(bonds_mod.diagnostics(bs))
    if fs is not None:
        out["inserted_mass"] = fs.mass
        out["inserted_bodies"] = fs.next
    return out


def intact_bond_count(system: System, state: State) -> jnp.ndarray:
    """(N,) intact bonds per sphere (zeros when the system has no bonds)."""
    n = state.particles.capacity
    bp = bonds_params(system)
    if bp is None:
        return jnp.zeros((n,), jnp.int32)
    return bonds_mod.intact_bond_count(bp, bonds_state(system, state), n)

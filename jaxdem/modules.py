"""One protocol for everything the step composes on top of the engine (bonds, clumps, the
factory, the device, a user's body force), optax-style: a module is a NamedTuple of pure
functions, every module has every field (``module(...)`` fills the ones it does not need with
identity defaults), and the step is built from a static tuple of modules.

Fields (``p`` the module's parameters, ``s`` its state, ``x`` the particles, ``ctx`` a
``Context``; shapes: N sphere slots, E exclusion columns)
    init(p, x)                    -> s                            the state of a fresh run
    feed(p, s, x, ctx)            -> (x, s)                       0. before the first half kick
    drift(p, s, x, ctx)           -> (x, s)                       1. after the engine's kick + drift
    exclude(p, s, exclude, ctx)   -> exclude (N, E) int32         2. pairs the contacts skip
    update(p, s, x, ctx)          -> (force (N, 3), torque (N, 3), s)   3. loads added to the contacts'
    loads(p, s, x, force, torque, ctx) -> s                       3b. sees the summed loads (N, 3)
    kick(p, s, x, ctx)            -> (x, s)                       4. after the second half kick
    after(p, s, x, ctx)           -> (x, s, Flag)                 6. after the step (observe, remove)

The composed step (``step(system, state)``), a straight line:
    0. feed;  1. engine half kick + drift, then drift;  neighbour update (engine);  2. exclude;
    3. engine contact forces + gravity, then update (summed in module order), then loads;
    4. engine half kick, then kick;  5. engine error bits;  6. after (a ``Flag`` is OR-ed into the
    error bits with its particle, as the engine's own).
Every phase runs over the modules in tuple order, each seeing the particles as the previous
one left them; a module that makes the particles follow others' changes (the clumps: members
follow their bodies, bodies follow their inserted or removed members) comes last.

``ctx.state`` is the engine state as it stands: in phase 0 at the start of the step (time t,
step n), in phases 1-4 with time t + dt and step n, in phase 6 the new state (t + dt, n + 1).
Its ``extra`` is the tuple of module states at the start of the phase; a module reads another
one's parameters or state through the accessors (``params_of``, ``state_of``), writes only its
own. ``ctx.advance`` is False for the initial load evaluation (``mixture.initial_loads``, no
time passes): a module must not advance its state then; the bonds add nothing (their loads are
built incrementally from an unloaded start).

Storage: ``System.extra`` is a ``Stack`` (the static module tuple + a tuple of parameters, array
leaves, so ``jax.grad`` reaches them), ``State.extra`` the tuple of states aligned with it.
Adding a module edits neither the engine nor this file: build it with ``module(...)`` and pass
``(module, params)`` to ``mixture.build_parts(modules=...)``.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from .engine import State, System, contact_forces, drift as engine_drift, error_bits, half_kick, update_neighbours
from .errors import ConfigError
from .pytree import pytree_dataclass, replace, static_field


class Flag(NamedTuple):
    """An error a module raises in ``after``: ``code`` () int32 bits of ``errors`` (0: none) and
    the offending ``particle`` () int32."""

    code: Any
    particle: Any


NO_FLAG = Flag(0, -1)


@pytree_dataclass
class Context:
    """What a phase sees besides its own parameters and state (module docstring)."""

    system: System
    state: State
    advance: bool = static_field(default=True)
    # the walls' contact frames of this step's contact stage ((W, N), (W, N, 3), (W, N, 3); exact
    # on the lanes within reach of a wall, ``forces.wall_forces(with_frames=True)``) in ``after``,
    # whose positions and time are the contact stage's; None elsewhere (a phase that needs them
    # then computes them)
    wall_frames: tuple | None = None

    @property
    def dt(self):
        return self.system.dt


class Module(NamedTuple):
    """An add-on of the step: the phases of the module docstring, as pure functions."""

    init: Callable
    feed: Callable
    drift: Callable
    exclude: Callable
    update: Callable
    loads: Callable
    kick: Callable
    after: Callable


def _no_state(params, particles):
    return ()


def _same(params, state, particles, ctx):
    return particles, state


def _same_exclude(params, state, exclude, ctx):
    return exclude


def _no_loads(params, state, particles, ctx):
    z = jnp.zeros_like(particles.pos)
    return z, z, state


def _same_loads(params, state, particles, force, torque, ctx):
    return state


def _no_flag(params, state, particles, ctx):
    return particles, state, NO_FLAG


def module(init: Callable = _no_state, feed: Callable = _same, drift: Callable = _same,
           exclude: Callable = _same_exclude, update: Callable = _no_loads, loads: Callable = _same_loads,
           kick: Callable = _same, after: Callable = _no_flag) -> Module:
    """A ``Module`` with identity defaults: no state, particles and exclusions passed through,
    no loads, no flag."""
    return Module(init=init, feed=feed, drift=drift, exclude=exclude, update=update, loads=loads, kick=kick,
                  after=after)


@pytree_dataclass
class Stack:
    """``System.extra``: the static tuple of modules and their parameters (aligned)."""

    params: tuple
    modules: tuple = static_field(default=())


def stack(pairs) -> tuple[Stack, tuple]:
    """``(Stack, states)`` from ``(module, params)`` or ``(module, params, state)`` entries; a
    missing state is ``module.init(params, particles)`` -- see ``initial_states``."""
    mods, params = [], []
    for entry in pairs:
        if not (isinstance(entry, tuple) and len(entry) in (2, 3) and isinstance(entry[0], Module)):
            raise ConfigError(f"modules: each entry must be (Module, params) or (Module, params, state), got {entry!r}")
        if entry[0] in mods:
            raise ConfigError(f"modules: a module appears twice ({len(mods)} and {mods.index(entry[0])})")
        mods.append(entry[0])
        params.append(entry[1])
    return Stack(params=tuple(params), modules=tuple(mods))


def initial_states(pairs, particles) -> tuple:
    """The states aligned with ``stack(pairs)``: the given one, else ``module.init``."""
    return tuple(e[2] if len(e) == 3 else e[0].init(e[1], particles) for e in pairs)


def _stack(system: System) -> Stack:
    return system.extra if isinstance(system.extra, Stack) else Stack(params=())


def index(system: System, mod: Module) -> int | None:
    """Position of ``mod`` in the system's module tuple (static), None when it is not there."""
    mods = _stack(system).modules
    return mods.index(mod) if mod in mods else None


def params_of(system: System, mod: Module):
    """The parameters of ``mod`` in ``system`` (None when the system has no such module)."""
    k = index(system, mod)
    return None if k is None else system.extra.params[k]


def state_of(system: System, state: State, mod: Module):
    """The state of ``mod`` in ``state`` (None when the system has no such module)."""
    k = index(system, mod)
    return None if k is None else state.extra[k]


def with_params(system: System, mod: Module, params) -> System:
    """``system`` with the parameters of ``mod`` replaced (differentiable)."""
    k = _require(system, mod)
    st = system.extra
    return replace(system, extra=replace(st, params=st.params[:k] + (params,) + st.params[k + 1:]))


def with_state(system: System, state: State, mod: Module, new) -> State:
    """``state`` with the state of ``mod`` replaced."""
    k = _require(system, mod)
    return replace(state, extra=state.extra[:k] + (new,) + state.extra[k + 1:])


def _require(system, mod):
    k = index(system, mod)
    if k is None:
        raise ConfigError("module: the system has no such module (modules.index)")
    return k


# ---------------------------------------------------------------- the phases over the tuple

def _moving(phase: Callable, system: System, state: State, p, ctx: Context):
    """Phases 0, 1, 4: ``(particles, states)`` after ``phase(module)(params, state, particles, ctx)``
    of every module."""
    st = _stack(system)
    states = list(state.extra or ())
    for k, (m, prm) in enumerate(zip(st.modules, st.params)):
        p, states[k] = phase(m)(prm, states[k], p, ctx)
    return p, tuple(states)


def exclusions(system: System, state: State, ctx: Context):
    """Phase 2: ``State.exclude`` (N, E) after every module's ``exclude``."""
    st = _stack(system)
    exclude = state.exclude
    for m, prm, s in zip(st.modules, st.params, state.extra or ()):
        exclude = m.exclude(prm, s, exclude, ctx)
    return exclude


def loads(system: System, state: State, p, force, torque, ctx: Context):
    """Phase 3 after the contacts: every module's ``update`` loads added in order to ``force``,
    ``torque`` (N, 3), then every ``loads``. Returns ``(force, torque, states)``; the step and
    ``initial_loads`` both go through here."""
    st = _stack(system)
    states = list(state.extra or ())
    for k, (m, prm) in enumerate(zip(st.modules, st.params)):
        if m.update is _no_loads:  # nothing to add: keep the sum (and its rounding) as without the module
            continue
        f, t, states[k] = m.update(prm, states[k], p, ctx)
        force, torque = force + f, torque + t
    for k, (m, prm) in enumerate(zip(st.modules, st.params)):
        states[k] = m.loads(prm, states[k], p, force, torque, ctx)
    return force, torque, tuple(states)


def after(system: System, state: State, advance: bool = True, wall_frames=None) -> State:
    """Phase 6 on a state: every module's ``after`` in order, flags OR-ed into the error bits
    (the first error keeps its step and particle). ``advance`` False (static) registers a state
    without a step behind it (``ctx.advance``: nothing that integrates over time may advance).
    ``wall_frames``: the walls' frames at the state's positions and time, exact at least on the
    lanes within reach of each wall (``Context``)."""
    st = _stack(system)
    states = list(state.extra or ())
    p = state.particles
    for k, (m, prm) in enumerate(zip(st.modules, st.params)):
        ctx = Context(system=system, state=replace(state, particles=p, extra=tuple(states)), advance=advance,
                      wall_frames=wall_frames)
        p, states[k], flag = m.after(prm, states[k], p, ctx)
        if flag is NO_FLAG:
            continue
        code = jnp.asarray(flag.code, jnp.int32)
        first = (state.error == 0) & (code != 0)
        state = replace(state, error=state.error | code, error_step=jnp.where(first, state.step, state.error_step),
                        error_particle=jnp.where(first, jnp.asarray(flag.particle, jnp.int32), state.error_particle))
    return replace(state, particles=p, extra=tuple(states))


def step(system: System, state: State) -> State:
    """One step of the engine with every module of ``system`` (module docstring). Pure; jit it,
    scan it (``engine.rollout(..., step_fn=step)``) or drive it (``engine.run``)."""
    if not isinstance(system.extra, Stack):
        raise ConfigError("system.extra: the composed step needs a modules.Stack (mixture.build_parts)")
    dt = system.dt
    ctx = Context(system=system, state=state)
    p, states = _moving(lambda m: m.feed, system, state, state.particles, ctx)
    state = replace(state, extra=states)
    p = engine_drift(half_kick(p, state.force, state.torque, dt), dt)
    state = replace(state, time=state.time + dt)
    p, states = _moving(lambda m: m.drift, system, state, p, Context(system=system, state=state))
    state = replace(state, extra=states)
    nbrs, pair_hist = update_neighbours(system, state, p)
    state = replace(state, nbrs=nbrs, pair_hist=pair_hist)
    state = replace(state, exclude=exclusions(system, state, Context(system=system, state=state)))
    # the wall stage's contact frames serve ``after`` too: the kick moves no sphere (members are
    # placed again from bodies the kick did not move) and the time is this step's
    force, torque, pair_hist, wall_hist, wall_force, n_contacts, frames = contact_forces(system, state, p, nbrs,
                                                                                         with_frames=True)
    force, torque, states = loads(system, state, p, force, torque, Context(system=system, state=state))
    state = replace(state, extra=states)
    p = half_kick(p, force, torque, dt)
    p, states = _moving(lambda m: m.kick, system, state, p, Context(system=system, state=state))
    error, error_step, error_particle = error_bits(system, state, p, nbrs)
    state = replace(state, particles=p, force=force, torque=torque, pair_hist=pair_hist, wall_hist=wall_hist,
                    wall_force=wall_force, n_contacts=n_contacts, step=state.step + 1, error=error,
                    error_step=error_step, error_particle=error_particle, extra=states)
    return after(system, state, wall_frames=frames)


@jax.jit
def with_exclusions(system: System, state: State) -> State:
    """``state`` with ``exclude`` from every module's ``exclude`` (phase 2 of the initial state)."""
    return replace(state, exclude=exclusions(system, state, Context(system=system, state=state, advance=False)))


@jax.jit
@jax.jit  # once per case structure: evaluated eagerly, every op compiled on its own (~0.1 s each)
def module_loads(system: System, state: State, base: State) -> State:
    """``base`` (the engine's contact + gravity evaluation of ``state``) with every module's loads
    added (``loads`` with ``ctx.advance`` False): the forces the first half kick needs."""
    force, torque, states = loads(system, state, state.particles, base.force, base.torque,
                                  Context(system=system, state=state, advance=False))
    return replace(state, force=force, torque=torque, wall_force=base.wall_force, n_contacts=base.n_contacts,
                   extra=states)

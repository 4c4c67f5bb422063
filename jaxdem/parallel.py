"""One run on several devices: the neighbour list split by rows (``RowSplitStep``).

A single DEM run is one state advanced step by step, so the batch axis of ``jaxdem.batch`` does
not help it. Here each of D devices (``row_mesh``: the CPU's cores as XLA host devices, or D
GPUs) owns N / D consecutive particles: their rows of the half neighbour list, their pair and wall
histories and their exclusions. Every step each device

    1. integrates every particle (the kick and drift are replicated: cheaper than gathering
       positions, and the positions stay bit-identical on every device);
    2. updates the list: the rebuild trigger is the same on every device (it reads the replicated
       positions), a rebuild builds the device's own rows (``neighbours.rebuild_dense(rows=)``),
       and the history is remapped row by row;
    3. evaluates the pair law on its own rows (``forces.pair_forces(rows=)``: each pair once, in its
       owner's row, the reaction onto a partner of any device) and the walls on its own particles;
    4. sums the forces, torques, wall loads, contact counts and list overflow bits over the devices
       (one ``psum`` of an (N, 6) array and a few scalars: each collective is a rendezvous of the
       devices), then half-kicks every particle.

The result is the engine's ``step`` up to the order of the force sums (round-off; tested against
the one-device step to 1e-12 in float64). Why rows and not space: rows need no halo exchange, no
migration and no load model; the replicated integration costs O(N) per device against the pair
stage's O(N K). The price: a device's pair work is its own particles' contacts, so a run whose
contacts crowd into one half of the slots waits at the ``psum`` for that half (the slots are not
re-balanced), and XLA:CPU already runs a one-device step's largest loops on every core, so the
split gains only where the stages it halves are not such loops (measured on the drum:
``experiments.bench_drum --row-split 2``, BENCHMARKS.md).

Limits: the bare engine step only (a composed model's modules, ``System.extra``, are refused);
the capacity N must be a multiple of D. Several hosts: the same code runs over a mesh spanning
processes after ``jax.distributed.initialize()`` (one process per host; ``row_mesh(jax.devices())``),
the psum then crossing the network every step, which only pays for large N per device.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
from jax_md import partition

from .engine import State, System, drift, error_bits, half_kick, update_neighbours
from .errors import ConfigError
from .forces import pair_forces, wall_forces
from .pytree import replace

AXIS = "rows"


def row_mesh(devices=None) -> Mesh:
    """A one-axis mesh (axis ``AXIS``) over ``devices`` (default: every device of the backend).
    On CPU, set ``XLA_FLAGS=--xla_force_host_platform_device_count=D`` before JAX starts to get D
    host devices (one per core)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (AXIS,))


def state_specs(state: State):
    """The ``PartitionSpec`` of every leaf of ``state``: the list rows, pair and wall histories and
    exclusions split by particle over ``AXIS``, everything else replicated."""
    rep = jax.tree_util.tree_map(lambda _: P(), state)
    split = lambda tree: jax.tree_util.tree_map(lambda _: P(AXIS), tree)
    return replace(rep, nbrs=replace(rep.nbrs, idx=P(AXIS)), pair_hist=split(state.pair_hist), wall_hist=split(state.wall_hist),
                   exclude=P(AXIS))


_LIST_BITS = (int(partition.PEC.NEIGHBOR_LIST_OVERFLOW), int(partition.PEC.CELL_LIST_OVERFLOW))


def _local_step(system: System, state: State) -> State:
    """One step on one device's shard (inside ``shard_map``); see the module docstring."""
    n = state.particles.capacity
    nr = state.nbrs.idx.shape[0]
    rows = lax.axis_index(AXIS) * nr + jnp.arange(nr, dtype=jnp.int32)
    dt = system.dt
    p = drift(half_kick(state.particles, state.force, state.torque, dt), dt)

    nbrs, pair_hist = update_neighbours(system, state, p, rows=rows)  # the trigger reads replicated positions
    time = state.time + dt

    fp, tp, pair_hist, n_contacts = pair_forces(system.pair_law, p, system.materials, nbrs.idx, pair_hist,
                                                state.exclude, dt, period=system.neighbour.period, rows=rows)
    mine = jax.tree_util.tree_map(lambda a: a[rows], p)
    fw, tw, wall_hist, wall_force = wall_forces(system.wall_law, system.walls, mine, system.materials,
                                                state.wall_hist, time, dt)
    local = jnp.concatenate([fw + mine.mass[:, None] * system.gravity, tw], axis=1)
    # one collective per step: forces and torques (N, 6), wall loads, the contact count and the
    # rows' overflow bits (counts below 2^24, exact in float32) summed in one psum
    code = nbrs.error.code
    flags = jnp.stack([n_contacts] + [(code & b) > 0 for b in _LIST_BITS]).astype(fp.dtype)
    packed = jnp.concatenate([jnp.concatenate([fp, tp], axis=1).at[rows].add(local).reshape(-1),
                              wall_force.reshape(-1), flags])
    packed = lax.psum(packed, AXIS)
    total = packed[:6 * n].reshape(n, 6)
    wall_force = packed[6 * n:6 * n + wall_force.size].reshape(wall_force.shape)
    sums = packed[6 * n + wall_force.size:]
    n_contacts = jnp.round(sums[0]).astype(n_contacts.dtype)
    for b, count in zip(_LIST_BITS, sums[1:]):
        code = code | jnp.where(count > 0, b, 0).astype(code.dtype)
    nbrs = nbrs.set(error=partition.PartitionError(code))
    state = replace(state, nbrs=nbrs, pair_hist=pair_hist, time=time)
    force = jnp.where(p.active[:, None], total[:, :3], 0.0)
    torque = jnp.where(p.active[:, None], total[:, 3:], 0.0)

    p = half_kick(p, force, torque, dt)
    error, error_step, error_particle = error_bits(system, state, p, nbrs)
    return replace(state, particles=p, force=force, torque=torque, pair_hist=pair_hist, wall_hist=wall_hist,
                   wall_force=wall_force, n_contacts=n_contacts, step=state.step + 1, error=error,
                   error_step=error_step, error_particle=error_particle)


@dataclasses.dataclass(frozen=True)
class RowSplitStep:
    """``step(system, state)`` of the engine with the neighbour list split by rows over ``mesh``
    (module docstring). Hashable, so ``engine.run`` compiles its segment once; give it to the
    driver as ``split = RowSplitStep(mesh); engine.Hooks(step_fn=split, place=split.place)``: the
    driver then also places a reallocated state's shards before each segment. A case it cannot
    split raises ConfigError when the step is traced (``check``)."""

    mesh: Mesh

    @property
    def devices(self) -> int:
        return int(self.mesh.devices.size)

    def check(self, system: System, state: State) -> None:
        """ConfigError unless the run can be split: no modules, N a multiple of the device count."""
        if system.extra is not None:
            raise ConfigError("system.extra: RowSplitStep runs the bare engine step (no modules); got a module stack")
        n = state.particles.capacity
        if n % self.devices:
            raise ConfigError(f"particles.capacity: {n} must be a multiple of the mesh's {self.devices} devices")

    def place(self, state: State) -> State:
        """``state`` with each leaf on the mesh as ``state_specs`` says (rows split, rest replicated)."""
        shardings = jax.tree_util.tree_map(lambda s: NamedSharding(self.mesh, s), state_specs(state),
                                           is_leaf=lambda x: isinstance(x, P))
        return jax.device_put(state, shardings)

    def __call__(self, system: System, state: State) -> State:
        self.check(system, state)  # static facts: raised while tracing, before shard_map sees the shapes
        specs = state_specs(state)
        sys_specs = jax.tree_util.tree_map(lambda _: P(), system)
        return jax.shard_map(_local_step, mesh=self.mesh, in_specs=(sys_specs, specs), out_specs=specs,
                             check_vma=False)(system, state)

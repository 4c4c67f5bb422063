"""``jaxdem.batch``: a stacked batch of runs, sharded over devices, gives each member's own run.

Case: the collapsing lattice of test_engine_neighbours (64 spheres whose first neighbour list has
no room, so lists overflow and are enlarged during the run), members differing in their initial
velocities (a state leaf) and in friction (a system leaf). Reference: each member run alone by
``engine.run``. Two host devices are made in a subprocess (the XLA flag must precede JAX's start).
"""
import os
import subprocess
import sys
import textwrap

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem
from jaxdem import batch
from jaxdem.pytree import replace

F64 = jnp.float64
R, DT, STEPS = 5e-3, 2e-5, 400


def member(seed, friction):
    mats = jaxdem.make_material_table({"ball": {"youngs": 1e7, "poisson": 0.3, "density": 1000.0}},
                                      {("ball", "ball"): {"restitution": 0.5, "friction": friction,
                                                          "rolling_friction": 0.05}}, dtype=F64)
    g = (np.arange(4) - 1.5) * 2.6 * R
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    vel = -pos / np.abs(pos).max() * 0.5 + rng.normal(0, 0.02, pos.shape)
    p = jaxdem.make_particles(pos, R, "ball", mats, vel=vel, angvel=rng.normal(0, 20.0, pos.shape), dtype=F64)
    return jaxdem.build(p, mats, DT, gravity=(0, 0, 0), skin=0.5 * R,
                        domain=((-0.03, -0.03, -0.03), (0.03, 0.03, 0.03)))


CASES = [(2, 0.5), (3, 0.2)]


def _compare(final, alone):
    for b, ref in enumerate(alone):
        got = batch.unstack(final)[b]
        np.testing.assert_allclose(np.asarray(got.particles.pos), np.asarray(ref.particles.pos), rtol=0, atol=1e-12 * R)
        np.testing.assert_allclose(np.asarray(got.particles.vel), np.asarray(ref.particles.vel), rtol=0, atol=1e-10)
        assert int(got.n_contacts) == int(ref.n_contacts) > 4  # the pile has started to form


@pytest.mark.slow  # 50 s; the two-device test below makes the same comparison
def test_batch_equals_each_members_own_run_through_overflow():
    built = [member(*c) for c in CASES]
    k0 = built[0][1].nbrs.idx.shape[1]
    alone = [jaxdem.run(sy, st, STEPS, segment=100)[0] for sy, st in built]
    assert all(a.nbrs.idx.shape[1] > k0 for a in alone)  # the members' own runs reallocated
    final = batch.drive(batch.stack([sy for sy, _ in built]), batch.stack([st for _, st in built]), STEPS, segment=100)
    assert final.nbrs.idx.shape[-1] > k0
    _compare(final, alone)


def test_padding_a_list_changes_no_dynamics():
    system, state = member(2, 0.5)
    state, _ = jaxdem.run(system, state, 200, segment=100)  # dense: a list with partners
    wide = batch.common_width([state, replace(state, nbrs=state.nbrs.set(
        idx=jnp.pad(state.nbrs.idx, ((0, 0), (0, 9)), constant_values=64), max_occupancy=state.nbrs.idx.shape[1] + 9),
        pair_hist=jax.tree_util.tree_map(lambda a: jnp.pad(a, ((0, 0), (0, 9)) + ((0, 0),) * (a.ndim - 2)),
                                         state.pair_hist))])[0]
    assert wide.nbrs.idx.shape[1] == state.nbrs.idx.shape[1] + 9
    a, _ = jaxdem.run(system, state, 100, segment=100)
    b, _ = jaxdem.run(system, wide, 100, segment=100)
    np.testing.assert_array_equal(np.asarray(a.particles.pos), np.asarray(b.particles.pos))
    np.testing.assert_array_equal(np.asarray(a.pair_hist.shear[:, :a.nbrs.idx.shape[1]]),
                                  np.asarray(b.pair_hist.shear[:, :a.nbrs.idx.shape[1]]))


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="members"):
        batch.stack([])
    system, state = member(2, 0.5)
    with pytest.raises(ValueError, match="segment"):
        batch.drive(batch.stack([system]), batch.stack([state]), 10, segment=0)


def test_two_devices_shard_the_batch_and_match_the_members_own_runs(tmp_path):
    script = textwrap.dedent(f"""
        import jax, numpy as np, sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import test_batch as t
        from jaxdem import batch
        import jaxdem
        assert len(jax.devices()) == 2, jax.devices()
        built = [t.member(*c) for c in t.CASES]
        alone = [jaxdem.run(sy, st, t.STEPS, segment=100)[0] for sy, st in built]
        assert len(batch.devices_for(2)) == 2
        final = batch.drive(batch.stack([sy for sy, _ in built]), batch.stack([st for _, st in built]), t.STEPS,
                            segment=100)
        assert len(final.particles.pos.sharding.device_set) == 2, final.particles.pos.sharding
        t._compare(final, alone)
        print("ok")
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_a_second_drive_compiles_nothing():
    """``drive`` called again with the same batch reuses the compiled segments: neither the program
    cache nor the jitted program's trace cache gains an entry (each call used to build and compile
    its own program; this case's lists grow during the call, each width one trace)."""
    built = [member(*c) for c in CASES]
    systems, states = batch.stack([sy for sy, _ in built]), batch.stack([st for _, st in built])
    first = batch.drive(systems, states, 40, segment=20)
    before = batch._sharded_segment.cache_info()
    fn = batch._sharded_segment(20, jaxdem.step, jax.sharding.Mesh(np.array(batch.devices_for(2)), ("batch",)))
    traced = fn._cache_size()
    again = batch.drive(systems, states, 40, segment=20)
    after = batch._sharded_segment.cache_info()
    assert after.misses == before.misses and after.hits >= before.hits + 2
    assert fn._cache_size() == traced
    np.testing.assert_array_equal(np.asarray(first.particles.pos), np.asarray(again.particles.pos))

"""One run split by neighbour-list rows over two host devices (``jaxdem.parallel``) is the engine's
step: the same list slot for slot, the same contacts, and forces, torques, wall loads and both
histories to 1e-12 of each array's largest value in float64 (only the order of the force sums
differs). The case is ``test_half_list``'s 800-sphere polydisperse turning drum, whose small skin
rebuilds the list several times in the 60 steps; a second run starts from a list two slots narrower than its fullest row, so
the driver must see an overflow that only some rows had, grow the list on the host and place the
new list's rows on the devices again (with the pair and wall stages on their compacted buffers). Each check runs in a subprocess (XLA reads the host device
count when it starts)."""
import os
import subprocess
import sys
import textwrap

import pytest

from jaxdem import engine, parallel
from jaxdem.errors import ConfigError
from jaxdem.pytree import replace

SCRIPT = textwrap.dedent(f"""
    import sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    sys.path.insert(0, {os.path.dirname(__file__)!r})
    import jaxdem
    from jaxdem import engine, parallel
    from jaxdem.errors import ConfigError
    from jaxdem.pytree import replace
    from test_half_list import _case

    assert len(jax.devices()) == 2, jax.devices()
    split = parallel.RowSplitStep(parallel.row_mesh())
    hooks = engine.Hooks(step_fn=split, place=split.place)

    def close(a, b, what):
        a, b = np.asarray(a), np.asarray(b)
        err = np.abs(a - b).max(initial=0.0) / max(np.abs(a).max(initial=0.0), 1e-300)
        assert err <= 1e-12, (what, err)

    def compare(a, b):
        np.testing.assert_array_equal(np.asarray(a.nbrs.idx), np.asarray(b.nbrs.idx))
        assert int(a.n_contacts) == int(b.n_contacts) > 0
        assert int(a.error) == int(b.error) == 0
        for name in ("force", "torque", "wall_force"):
            close(getattr(a, name), getattr(b, name), name)
        close(a.particles.pos, b.particles.pos, "pos")
        for which in ("pair_hist", "wall_hist"):
            for k, (x, y) in enumerate(zip(jax.tree_util.tree_leaves(getattr(a, which)),
                                           jax.tree_util.tree_leaves(getattr(b, which)))):
                close(x, y, (which, k))
        assert len(b.nbrs.idx.sharding.device_set) == 2

    system, state = _case(True)
    split.check(system, state)
    ref = np.asarray(state.nbrs.reference_position)
    one, two = state, state
    rebuilds = 0
    for _ in range(6):
        one, _ = jaxdem.run(system, one, 10, segment=10)
        two, _ = jaxdem.run(system, two, 10, segment=10, hooks=hooks)
        rebuilds += int(np.any(np.asarray(one.nbrs.reference_position) != ref))
        ref = np.asarray(one.nbrs.reference_position)
    assert rebuilds >= 3, rebuilds
    compare(one, two)

    # a list two slots narrower than its fullest row: the first rebuild overflows some rows only;
    # both drivers grow it alike. Above, a shard's 400 rows were few enough for the all-slot pair
    # and wall evaluations; here every stage takes its compacted buffers (thresholds 0)
    from jaxdem import forces
    forces._SMALL, forces._WALL_SMALL = 0, 0
    w = int(np.max(np.sum(np.asarray(state.nbrs.idx) < state.particles.capacity, axis=1))) - 2
    narrow = replace(state, nbrs=state.nbrs.set(idx=state.nbrs.idx[:, :w], max_occupancy=w),
                           pair_hist=jax.tree_util.tree_map(lambda a: a[:, :w], state.pair_hist))
    events = [[], []]
    one, _ = jaxdem.run(system, narrow, 60, segment=20, on_reallocate=events[0].append)
    two, _ = jaxdem.run(system, narrow, 60, segment=20, hooks=hooks, on_reallocate=events[1].append)
    assert events[0] and events[0] == events[1], events
    compare(one, two)

    odd = replace(state, particles=jax.tree_util.tree_map(lambda a: a[:-1], state.particles))
    try:
        split.check(system, odd)
    except ConfigError as e:
        assert "particles.capacity" in str(e) and "multiple" in str(e), e
    else:
        raise AssertionError("an odd capacity was accepted")
    print("ok")
""")


def test_row_split_run_is_the_engine_step_on_two_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def test_row_split_refuses_a_module_stack():
    import numpy as np
    import jaxdem
    mats = jaxdem.paper_materials()
    p = jaxdem.make_particles(np.array([[0.0, 0, 0], [0.01, 0, 0]]), np.array([2e-3, 2e-3]), "seed", mats)
    system, state = jaxdem.build(p, mats, 1e-6, domain=((-0.05,) * 3, (0.05,) * 3))
    with pytest.raises(ConfigError, match="system.extra"):
        parallel.RowSplitStep(parallel.row_mesh()).check(replace(system, extra=object()), state)
    assert engine.Hooks().place is None


@pytest.mark.parametrize("value", ["1", "-2", "99"])
def test_bench_drum_refuses_a_row_split_it_cannot_run(value):
    from experiments import bench_drum
    with pytest.raises(SystemExit, match="--row-split"):
        bench_drum.main(["--quick", "--row-split", value])

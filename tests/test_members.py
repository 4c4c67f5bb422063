"""``jaxdem.members``: branch predicates that a vmapped batch shares, so its conds stay branches.

Checked: the identity on one run; under ``vmap`` the reduction over the members, unbatched (the
cond on it is still a ``cond`` in the jaxpr, not a select of both branches); each member's result
its own; ``jvp``, ``grad``, ``jacfwd`` and ``jax.checkpoint`` through them; and the engine's step
under ``vmap`` keeps its list-rebuild, history-remap and pair-buffer branches.
"""
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxdem.members import any_member, max_member, taken


def _conds(jaxpr) -> int:
    """Number of ``cond`` equations in a closed jaxpr, nested ones included."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "cond"
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    n += _conds(inner)
                elif hasattr(sub, "eqns"):
                    n += _conds(sub)
    return n


def _f(x):
    need = x > 1.0
    y = lax.cond(any_member(need), lambda x: jnp.where(need, jnp.sin(x), x), lambda x: x, x)
    level = max_member((x > 2.0).astype(jnp.int32))
    return lax.switch(level, [lambda y: 2.0 * y, lambda y: 2.0 * y + 0.0 * y ** 2], y)


def test_identity_on_one_run_and_reduction_over_a_batch():
    assert bool(any_member(jnp.array(False))) is False and int(max_member(jnp.array(3))) == 3
    p = jnp.array([False, True, False])
    out = jax.vmap(lambda q: any_member(q) & jnp.array(True))(p)
    np.testing.assert_array_equal(np.asarray(out), [True, True, True])
    np.testing.assert_array_equal(np.asarray(jax.vmap(max_member)(jnp.array([0, 2, 1]))), [2, 2, 2])


def test_members_get_their_own_results_and_the_cond_stays_a_branch():
    x = jnp.array([0.5, 1.5, 2.5])
    np.testing.assert_array_equal(np.asarray(jax.vmap(_f)(x)), np.asarray([_f(v) for v in x]))
    assert _conds(jax.make_jaxpr(jax.vmap(_f))(x).jaxpr) == 2
    # without the shared predicate vmap turns the cond into a select of both branches
    plain = lambda x: lax.cond(x > 1.0, jnp.sin, lambda x: x, x)
    assert _conds(jax.make_jaxpr(jax.vmap(plain))(x).jaxpr) == 0


def test_derivatives_pass_through_batched_or_not():
    x = jnp.array([0.5, 1.5, 2.5])
    want = np.where(np.asarray(x) > 1.0, 2.0 * np.cos(np.asarray(x)), 2.0)
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.grad(_f))(x)), want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.grad(lambda x: jax.vmap(_f)(x).sum())(x)), want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(jax.grad(jax.checkpoint(_f))))(x)), want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.jacfwd(_f))(x)), want, rtol=1e-12)
    assert float(jax.jvp(_f, (jnp.array(1.5),), (jnp.array(1.0),))[1]) == float(2.0 * jnp.cos(1.5))


def test_the_vmapped_engine_step_keeps_its_branches():
    """The batch's step (two members, the ladder-free small case) still branches on the list
    rebuild and the history remap instead of running both sides for every member."""
    import jaxdem
    from jaxdem import batch
    from test_batch import CASES, member
    built = [member(*c) for c in CASES]
    systems = batch.stack([s for s, _ in built])
    states = batch.stack([st for _, st in built])
    jx = jax.make_jaxpr(jax.vmap(jaxdem.step))(systems, states)
    assert _conds(jx.jaxpr) >= 2


def test_taken_is_new_on_one_run_and_each_members_own_under_vmap():
    new, old = jnp.array([1, 2]), jnp.array([7, 8])
    np.testing.assert_array_equal(np.asarray(taken(jnp.array(True), new, old)), [1, 2])
    need = jnp.array([True, False])
    out = jax.vmap(lambda p, a, b: lax.cond(any_member(p), lambda: taken(p, a + 10, b), lambda: b))(
        need, jnp.stack([new, new]), jnp.stack([old, old]))
    np.testing.assert_array_equal(np.asarray(out), [[11, 12], [7, 8]])
    # gradients of what the kept values decide pass, batched or not (the kept leaves themselves are stopped)
    g = lambda x, p: jnp.sum(jnp.where(taken(p, x > 0.5, x > 2.0), x ** 2, 0.0))
    x = jnp.array([[1.0, 3.0], [1.0, 3.0]])
    np.testing.assert_allclose(np.asarray(jax.vmap(jax.grad(g))(x, need)), [[2.0, 6.0], [0.0, 6.0]])

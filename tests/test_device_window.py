"""Device windows (jaxdem.device.window): the surrogate's formulas exactly, the smooth pieces on
constructed inputs, validation; on a small case of the production slice (float64): AD against
central finite differences with common random numbers, forward against reverse mode, the sign of
the free flesh's sieving rate in the speed, no recompilation across design changes and
re-warming, the re-warming rule, the clock rule, and a non-finite gradient stopping the
optimiser with the window named."""
import json
import jax

jax.config.update("jax_enable_x64", True)

import math  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from design import optimise as op  # noqa: E402
from design.gradcheck import gradcheck  # noqa: E402
from jaxdem import bonds as bonds_mod, modules  # noqa: E402
from jaxdem.bonds import make_bonds  # noqa: E402
from jaxdem.device import window as W  # noqa: E402
from jaxdem.device.separator import set_design  # noqa: E402
from jaxdem.errors import ConfigError, SimulationError  # noqa: E402
from jaxdem.pytree import replace  # noqa: E402

F64 = jnp.float64
PROTO = W.Protocol(machine_time=1.0, feed_time=0.3, seed_mass=0.2, flesh_mass=0.8)
H_TEST = 50
X0 = jnp.zeros(3, F64)
KEY = jax.random.PRNGKey(0)


# ---------------------------------------------------------------- formulas (no simulation)

def test_survival_is_the_uniform_feed_average_of_exp_decay():
    """S(r) = (1/T_f) int_0^T_f exp(-r (T - t0)) dt0 (Gauss-Legendre, 40 nodes, exact here to
    1e-14); T_f = 0 gives exp(-r T); the series branch near r = 0 joins the closed form; the
    slope at 0 is -(T - T_f / 2)."""
    nodes, weights = np.polynomial.legendre.leggauss(40)
    T, Tf = PROTO.machine_time, PROTO.feed_time
    t0 = 0.5 * Tf * (nodes + 1.0)
    for r in (0.0, 0.01, 0.7, 3.0, 25.0):
        quad = 0.5 * np.sum(weights * np.exp(-r * (T - t0)))
        assert float(W.survival(jnp.asarray(r, F64), PROTO)) == pytest.approx(quad, rel=1e-12, abs=1e-300)
    at_once = W.Protocol(1.0, 0.0, 0.2, 0.8)
    assert float(W.survival(jnp.asarray(2.5, F64), at_once)) == pytest.approx(math.exp(-2.5), rel=1e-14)
    lo, hi = W.survival(jnp.asarray(0.99e-4 / Tf, F64), PROTO), W.survival(jnp.asarray(1.01e-4 / Tf, F64), PROTO)
    direct = lambda r: math.exp(-r * (T - Tf)) * (-math.expm1(-r * Tf)) / (r * Tf)
    assert float(lo) == pytest.approx(direct(0.99e-4 / Tf), rel=1e-13)
    assert float(hi) == pytest.approx(direct(1.01e-4 / Tf), rel=1e-13)
    slope = float(jax.grad(lambda r: W.survival(r, PROTO))(jnp.asarray(0.0, F64)))
    assert slope == pytest.approx(-(T - 0.5 * Tf), rel=1e-12)


def test_surrogate_responses_formula():
    """G1 = 100 M_f S(k) / (M_s + M_f S(k)); G2 = 100 sum m_b (1 - S(h_b)) / sum m_b (1e-12);
    no seed in the sample gives G2 = 0."""
    S = lambda r: math.exp(-r * 0.7) * (-math.expm1(-r * 0.3)) / (r * 0.3) if r else 1.0
    y = W.surrogate_responses(jnp.asarray(2.0, F64), jnp.asarray([0.0, 1.0, 4.0], F64),
                              jnp.asarray([1e-3, 3e-3, 0.0], F64), PROTO)
    left = 0.8 * S(2.0)
    assert float(y[0]) == pytest.approx(100 * left / (0.2 + left), rel=1e-12)
    assert float(y[1]) == pytest.approx(100 * (3e-3 * (1 - S(1.0))) / 4e-3, rel=1e-12)
    y0 = W.surrogate_responses(jnp.asarray(0.0, F64), jnp.zeros(2, F64), jnp.zeros(2, F64), PROTO)
    assert float(y0[0]) == pytest.approx(80.0, rel=1e-14) and float(y0[1]) == 0.0


def test_mean_responses_and_delta_method():
    """ybar is the model at the K-mean rates; the delta-method pseudo-values average to ybar
    exactly and each differs from it by dy/dk (k_k - kbar) when only k varies."""
    rates = {"k": jnp.asarray([0.5, 2.0, 3.5], F64), "hazard_rate": jnp.asarray([[0.1, 0.0]] * 3, F64),
             "seed_weight": jnp.asarray([[1e-3, 2e-3]] * 3, F64)}
    ybar = W.mean_responses(rates, PROTO)
    ref = W.surrogate_responses(jnp.asarray(2.0, F64), jnp.asarray([0.1, 0.0], F64), jnp.asarray([1e-3, 2e-3], F64),
                                PROTO)
    np.testing.assert_allclose(np.asarray(ybar), np.asarray(ref), rtol=1e-14)
    pv = np.asarray(W.delta_pseudo_values(rates, PROTO))
    np.testing.assert_allclose(pv.mean(0), np.asarray(ybar), rtol=1e-13)
    dg1 = float(jax.grad(lambda k: W.surrogate_responses(k, jnp.asarray([0.1, 0.0], F64),
                                                         jnp.asarray([1e-3, 2e-3], F64), PROTO)[0])(jnp.asarray(2.0)))
    np.testing.assert_allclose(pv[:, 0] - float(ybar[0]), dg1 * np.array([-1.5, 0.0, 1.5]), rtol=1e-12)
    np.testing.assert_allclose(pv[:, 1], float(ybar[1]), rtol=1e-14)


def test_design_from_coded_is_the_paper_box():
    for x, nat in (([0, 0, 0], (110.0, 3.0, 5.0)), ([-1, -1, -1], (70.0, 1.0, 0.0)), ([1, 1, 1], (150.0, 5.0, 10.0)),
                   ([0.25, -0.5, 0.2], (120.0, 2.0, 6.0))):
        d = W.design_from_coded(jnp.asarray(x, F64))
        assert (float(d.speed), float(d.gap), float(d.angle)) == pytest.approx(nat, abs=1e-12)


def test_free_factor_on_constructed_bonds():
    """Bonds 0-1 (h = 1), 0-2 (h = 0.75) and 2-3 (h = 0.3, broken): hold = clip(2h - 1, 0, 1) =
    1, 0.5, 0, so f = (0, 0, 0.5, 1); with sphere 1 inactive its bond is not live: f_0 = 0.5."""
    n = 4
    bp, bs, width = make_bonds([0, 0, 2], [1, 2, 3], [1e-3] * 3, [1e9] * 3, [1e9] * 3, [1e5] * 3, [1e5] * 3, n,
                               dtype=F64)
    from jaxdem.pytree import replace
    bs = replace(bs, health=jnp.asarray([1.0, 0.75, 0.3], F64))

    def f(active):
        p = SimpleNamespace(capacity=n, pos=jnp.zeros((n, 3), F64), active=jnp.asarray(active))
        st = SimpleNamespace(particles=p, extra=(bs,), exclude=jnp.zeros((n, width), jnp.int32))
        system = SimpleNamespace(extra=modules.Stack(params=(bp,), modules=(bonds_mod.MODULE,)))
        return np.asarray(W.free_factor(system, st))

    np.testing.assert_allclose(f([True] * 4), [0.0, 0.0, 0.5, 1.0], atol=1e-15)
    np.testing.assert_allclose(f([True, False, True, True])[[0, 2, 3]], [0.5, 0.5, 1.0], atol=1e-15)
    p = SimpleNamespace(capacity=n, pos=jnp.zeros((n, 3), F64), active=jnp.ones(n, bool))
    no_bonds = W.free_factor(SimpleNamespace(extra=modules.Stack(params=())), SimpleNamespace(particles=p, extra=()))
    np.testing.assert_array_equal(np.asarray(no_bonds), np.ones(n))


def test_sliding_speed_and_screen_band():
    """At the bottom (e_rho = -z) the sliding speed is |(v_x, v_y)|; elsewhere |v - (v.e)e| as
    numpy computes it; the band is 1/2 exactly at rho + r = R_s - tol."""
    pos = jnp.asarray([[0.01, 0.0, -0.14], [0.0, 0.09, 0.1]], F64)
    vel = jnp.asarray([[0.3, 0.4, 2.0], [1.0, -0.5, 0.25]], F64)
    p = SimpleNamespace(pos=pos, vel=vel, radius=jnp.asarray([2e-3, 2e-3], F64))
    v = np.asarray(W.sliding_speed(p))
    e = np.array([0.0, 0.09, 0.1]) / math.hypot(0.09, 0.1)
    vt = np.array([1.0, -0.5, 0.25]) - np.dot([1.0, -0.5, 0.25], e) * e
    np.testing.assert_allclose(v, [0.5, np.linalg.norm(vt)], rtol=1e-14)
    dp = SimpleNamespace(screen_radius=0.15, sieve_tolerance=2e-4, pulp_material=-1, pulp_drain=None)
    q = SimpleNamespace(pos=jnp.asarray([[0.0, 0.0, -(0.15 - 2e-4 - 2e-3)]], F64), radius=jnp.asarray([2e-3], F64),
                        material=jnp.asarray([1]))
    assert float(W.screen_band(dp, q, 5e-5)[0]) == pytest.approx(0.5, abs=1e-9)


def test_configuration_errors_name_the_field():
    for kw, field in (({"horizon": 0}, "horizon"), ({"horizon": 100, "segment": 7}, "segment"),
                      ({"rewarm_steps": -1}, "rewarm_steps"), ({"anchor": "first"}, "anchor"),
                      ({"band_width": 0.0}, "band_width"), ({"bond_smooth": -0.1}, "bond_smooth"),
                      ({"mode": "both"}, "mode")):
        with pytest.raises(ConfigError, match=field):
            W.WindowConfig(**kw).check()
    assert W.WindowConfig(horizon=100).checkpoint_segment == 10
    assert W.WindowConfig(horizon=60).checkpoint_segment == 6
    with pytest.raises(ConfigError, match="protocol.feed_time"):
        W.Protocol(1.0, 1.5, 0.2, 0.8).check()
    with pytest.raises(ConfigError, match="protocol.seed_mass"):
        W.Protocol(1.0, 0.3, 0.0, 0.8).check()
    for kw, field in (({"start": (60.0, 3.0, 5.0)}, "start: A"), ({"start": (110.0, 3.0, 11.0)}, "start: C"),
                      ({"horizon": 0}, "horizon"), ({"plans": 0}, "plans"), ({"case": "drum"}, "case")):
        with pytest.raises(ConfigError, match=field):
            W.make_objective(**{"start": (110.0, 3.0, 5.0), **kw})
    with pytest.raises(ConfigError, match="feed_mass"):
        W.bottom_case(feed_mass=1.0)


def test_buffer_overflow_or_a_lost_sphere_in_a_window_is_named():
    """The compiled window cannot reallocate: an overflow or an escaped sphere raises naming the
    window; a non-finite value is left to the optimiser (which names iteration and window)."""
    W._check_errors(np.array([0, 1], np.int32), "w7")
    with pytest.raises(SimulationError, match=r"w7: neighbour-list overflow .*headroom"):
        W._check_errors(np.array([0, 2], np.int32), "w7")
    with pytest.raises(SimulationError, match=r"w7: particle escaped the domain"):
        W._check_errors(np.array([4, 0], np.int32), "w7")


def _rates(k, h, w):
    return {"k": jnp.asarray(k, F64), "hazard_rate": jnp.asarray(h, F64), "seed_weight": jnp.asarray(w, F64),
            "hbar": jnp.asarray([0.0] * len(k), F64)}


def test_solve_scales_brings_the_surrogate_to_the_targets():
    """The anchor (module docstring): (c_k, c_h) solved by bisection make the model at the scaled
    K-mean rates equal the targets to 1e-9 %; a lower G1 target needs a faster sieve (c_k > 1)
    and the G1 scale does not depend on the G2 target; scale_rates applies them and keeps the
    window's own values."""
    r = _rates([9.0, 10.0, 11.0], [[0.01, 0.02, 0.0], [0.03, 0.0, 0.0], [0.02, 0.01, 0.0]],
               [[1e-3, 2e-3, 1.5e-3]] * 3)
    raw = np.asarray(W.mean_responses(r, PROTO))
    for targets in ((4.04, 4.98), (0.05, 0.5), (30.0, 12.0)):
        ck, ch = W.solve_scales(r, PROTO, targets)
        sr = W.scale_rates(r, (ck, ch))
        y = np.asarray(W.mean_responses(sr, PROTO))
        np.testing.assert_allclose(y, targets, rtol=0, atol=1e-9)
        assert (ck > 1) == (targets[0] < raw[0]) and (ch > 1) == (targets[1] > raw[1])
        np.testing.assert_array_equal(np.asarray(sr["k_window"]), np.asarray(r["k"]))
        np.testing.assert_allclose(np.asarray(sr["hazard_rate"]), ch * np.asarray(r["hazard_rate"]), rtol=1e-15)
    assert W.solve_scales(r, PROTO, (4.04, 1.0))[0] == W.solve_scales(r, PROTO, (4.04, 9.0))[0]


def test_solve_scales_errors_name_the_anchor():
    no_hazard = _rates([9.0, 10.0], [[0.0, 0.0], [0.0, 0.0]], [[1e-3, 2e-3]] * 2)
    with pytest.raises(ConfigError, match="anchor: no scale .* G2"):
        W.solve_scales(no_hazard, PROTO, (4.0, 4.0))
    with pytest.raises(ConfigError, match="anchor: target G1 must lie in"):
        W.solve_scales(no_hazard, PROTO, (0.0, 4.0))


def test_hard_outcomes_and_scales_files(tmp_path, monkeypatch):
    """The anchor's targets are the committed full runs of the adopted model (report_data.json,
    the reference surface's table and checks, the rows rsm_optimum.json was fitted on): the centre
    has 3 plans; a design without runs and a malformed anchor file are errors naming the field;
    a missing default anchor means no anchor (1, 1), said so."""
    from jaxdem.device.report import reference_rsm
    data = json.loads(W.REPORT_DATA_PATH.read_text())
    rs = reference_rsm(data)
    ref = json.loads((W.REPORT_DATA_PATH.parent / "rsm_optimum.json").read_text())
    assert rs["runs"] == ref["runs"] and rs["optimum"]["A"] == ref["optimum"]["A"]
    c = W.hard_outcomes((110, 3, 5))
    assert c["n"] == 3 and sorted(c["plans"]) == [0, 1, 2]
    centre = sorted(r["G1"] for r in rs["table"] if r["design"] == [110.0, 3.0, 5.0])
    assert sorted(c["G1"]) == centre
    assert c["G1_mean"] == pytest.approx(np.mean(c["G1"]), rel=1e-15) and c["G1_sd"] > 0
    assert W.hard_outcomes((150, 3, 10))["G2_sd"] is None
    # the expected G2 of the same runs: the hard count's mean given the loads, so the two agree on
    # average within the draw's noise (binomial sd about 1.7 points per run at 4 % of ~130 seeds)
    rows = [r for r in rs["table"] if r["design"] == [110.0, 3.0, 5.0]]
    assert sorted(c["G2_expected"]) == sorted(r["G2_expected"] for r in rows)
    assert abs(c["G2_expected_mean"] - c["G2_mean"]) < 2 * 1.7 / np.sqrt(3)
    # an earlier model's surface on request (the studies made with it), its own rows
    old = W.hard_outcomes((110, 3, 5), surface="rsm")
    assert sorted(old["G1"]) == sorted(r["G1"] for r in data["rsm"]["table"] if r["design"] == [110.0, 3.0, 5.0])
    assert sorted(old["G1"]) != centre
    with pytest.raises(ConfigError, match="surface: must be one of"):
        W.hard_outcomes((110, 3, 5), surface="table8")
    with pytest.raises(ConfigError, match="design: no full run"):
        W.hard_outcomes((111, 3, 5))
    monkeypatch.setattr(W, "ANCHOR_PATH", tmp_path / "absent.json")
    sc, src = W.load_scales()
    assert sc == (1.0, 1.0) and "missing" in src
    bad = tmp_path / "bad.json"
    for text in ("{", '{"scales": [1.0]}', '{"scales": [1.0, -2.0]}', '{"s": 1}'):
        bad.write_text(text)
        with pytest.raises(ConfigError, match="anchor: cannot read scales"):
            W.load_scales(bad)
    bad.write_text('{"scales": [0.5, 20.0]}')
    assert W.load_scales(bad)[0] == (0.5, 20.0)


# ---------------------------------------------------------------- a small case (float64)

@pytest.fixture(scope="module")
def small():
    """The small case: 0.01 kg of mixture (5 seeds, 8 flesh cubes of weak 2e4 Pa bonds) on the
    bottom of the production slice at 110 r/min, 3 gap mm, 5 deg; 3 snapshots while the first
    blade sweeps the landed bed; H = 100 steps; weighted-sum objective (never flat)."""
    obj = W.make_objective((110.0, 3.0, 5.0), horizon=H_TEST, plans=3, seed=0, case="small", flesh_strength=2e4,
                           scalarisation=op.weighted_sum_scalarisation(), config=W.WindowConfig(rewarm_steps=100))
    return obj, obj.value_and_grad.__self__


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_window_gradient_matches_central_differences(small):
    """AD (the default mode) against central FD (h = 1e-4 coded) on the same window and snapshots
    (common random numbers): within 10 % in every coordinate, float64; aux as the optimiser reads it."""
    obj, win = small
    gc = gradcheck(obj, X0, KEY, step=1e-4)
    print("ad", gc.ad, "fd", gc.fd, "rel_err", gc.rel_err)
    assert gc.ok and np.all(gc.rel_err <= 0.1), gc
    assert abs(gc.ad[0]) > 1e-4                      # the speed reaches the objective
    v, g, aux = obj.value_and_grad(X0, KEY)
    assert g.dtype == F64
    assert set(aux["responses"]) == {"G1", "G2"} and all(0 <= aux["responses"][k] <= 100 for k in ("G1", "G2"))
    assert aux["forward_steps"] == 3 * H_TEST and f"H={H_TEST}" in aux["window"]
    assert aux["value_se"] is not None and math.isfinite(aux["value_se"])
    assert obj.grad_cost == win.timings[f"{win.config.mode}_ratio"] > 1.0     # measured, not assumed
    assert obj.full_run_steps == math.ceil(1.0 / float(win.sep.system.dt))


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_reverse_mode_equals_forward_mode(small):
    """Checkpointed reverse mode (engine.rollout(checkpoint=True)) gives the forward-mode gradient."""
    obj, win = small
    v_f, g_f, _ = win.value_and_grad(X0, KEY, mode="forward")
    v_r, g_r, _ = win.value_and_grad(X0, KEY, mode="reverse")
    assert float(v_r) == pytest.approx(float(v_f), rel=1e-12)
    np.testing.assert_allclose(np.asarray(g_r), np.asarray(g_f), rtol=1e-6, atol=1e-12 * np.abs(g_f).max())


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_sieve_rate_of_free_flesh_rises_with_speed(small):
    """The constructed case: weakly bonded flesh broken free on the bottom of the drum, swept by a
    blade. The flesh sieving rate k (mean over the snapshots) rises with the speed: AD dk/dA > 0
    and the central difference of k over A +- 10 r/min > 0 (same snapshots)."""
    obj, win = small
    q, J, _ = win.sample_jacobians(X0, KEY)
    ad = float(np.asarray(J)[:, 0, 0].mean())
    step = 10.0 / 40.0                                   # 10 r/min in coded units
    k_up = np.mean(win.value(jnp.asarray([step, 0, 0], F64), KEY)[1]["rates"]["k"])
    k_dn = np.mean(win.value(jnp.asarray([-step, 0, 0], F64), KEY)[1]["rates"]["k"])
    print("k", np.asarray(q)[:, 0], "dk/dA AD", ad, "FD", (k_up - k_dn) / (2 * step))
    assert np.mean(np.asarray(q)[:, 0]) > 0.1            # free flesh is being sieved
    assert ad > 0 and k_up > k_dn


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_clock_rule_keeps_the_blade_phase(small):
    """t' = t A_s / A: omega t is unchanged by a new speed, and its derivative in A is 0."""
    _, win = small
    st = win.snapshots.take(0)
    a_s = st.speed
    omega = lambda a: 2 * jnp.pi * a / 60.0
    for a in (70.0, 149.0):
        t2 = W.reclock(st.states, a_s, jnp.asarray(a, F64)).time
        assert float(omega(a) * t2) == pytest.approx(float(omega(a_s) * st.states.time), rel=1e-14)
    d = jax.grad(lambda a: omega(a) * W.reclock(st.states, a_s, a).time)(jnp.asarray(123.0, F64))
    assert abs(float(d)) < 1e-14


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_no_recompilation_across_design_changes_and_rewarm(small):
    """Values and gradients at new designs and after re-warming reuse the compiled window
    (set_design swaps leaves; snapshots are arguments): no new trace, no new executable."""
    obj, win = small
    saved = win.snapshots, win.moves
    try:
        obj.value(X0, KEY)
        obj.value_and_grad(X0, KEY)
        before = dict(win.traces), sorted(win._compiled)
        for x in ([0.3, -0.2, 0.1], [-0.6, 0.9, -1.0]):
            obj.value(jnp.asarray(x, F64), KEY)
            obj.value_and_grad(jnp.asarray(x, F64), jax.random.PRNGKey(7))
        obj.rewarm(jnp.asarray([0.3, -0.2, 0.1], F64))
        traces_rw = win.traces["rewarm"]
        obj.rewarm(jnp.asarray([-0.6, 0.9, -1.0], F64))
        obj.value_and_grad(jnp.asarray([-0.6, 0.9, -1.0], F64), KEY)
        assert win.traces["window"] == before[0]["window"]
        assert win.traces["rewarm"] == traces_rw == 1
        assert sorted(win._compiled) == sorted(set(before[1]) | {"rewarm"})
    finally:
        win.snapshots, win.moves = saved


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_rewarm_rule(small):
    """rewarm(x) advances every snapshot W steps of the production step at x from its latest
    state, after the clock rule: equal (1e-9 m) to an independent scan; machine time + W dt;
    the clock's speed is A(x); forward_steps = S W."""
    obj, win = small
    saved = win.snapshots, win.moves
    try:
        x = jnp.asarray([0.5, -0.5, 0.4], F64)
        old = win.snapshots
        out = obj.rewarm(x)
        new = win.snapshots
        W_ = win.config.rewarm_steps
        assert out == {"forward_steps": old.count * W_}
        np.testing.assert_allclose(np.asarray(new.machine_time), np.asarray(old.machine_time) + W_ * float(win.sep.system.dt),
                                   rtol=1e-14)
        np.testing.assert_array_equal(np.asarray(new.speed), 130.0)
        design = W.design_from_coded(x)
        sys_d = set_design(win.sep.system, design)
        s0 = old.take(1)
        ref = jax.jit(lambda st: jax.lax.scan(lambda c, _: (win.sep.step(sys_d, c), None), st, None, length=W_)[0])(
            W.reclock(s0.states, s0.speed, design.speed))
        np.testing.assert_allclose(np.asarray(new.states.particles.pos[1]), np.asarray(ref.particles.pos),
                                   rtol=0, atol=1e-9)
        assert int(new.states.step[1]) == int(old.states.step[1]) + W_
    finally:
        win.snapshots, win.moves = saved


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_rewarm_drift_at_a_fixed_design(small):
    """rewarm_drift: row 0 is the window's value before any re-warm (same key: 1e-12), each row's
    machine time is W dt later than the one before (1e-12 s), each later row equals a re-warm then
    a value by hand, and with 3 rows the slope is (y2 - y0) / 2 (least squares on 0, 1, 2)."""
    obj, win = small
    saved = win.snapshots, win.moves
    key = jax.random.PRNGKey(3)
    x = jnp.asarray([0.2, -0.1, 0.3], F64)
    try:
        v0, _ = win.value(x, key)
        res = W.rewarm_drift(win, x, key, 2)
        rows = res["rows"]
        assert [r["move"] for r in rows] == [0, 1, 2] and res["anchor"] == win.config.anchor
        assert rows[0]["objective"] == pytest.approx(float(v0), rel=1e-12)
        step = win.config.rewarm_steps * float(win.sep.system.dt)
        for a, b in zip(rows, rows[1:]):
            assert b["machine_time_s"] - a["machine_time_s"] == pytest.approx(step, abs=1e-12)
        for q in ("objective", "G1", "G2"):
            assert res["slope"][q]["per_move"] == pytest.approx((rows[2][q] - rows[0][q]) / 2, rel=1e-9, abs=1e-12)
        assert res["design"] == pytest.approx([118.0, 2.8, 6.5], rel=1e-12)
        win.snapshots, win.moves = saved
        win.rewarm(x)
        v1, _ = win.value(x, key)
        assert rows[1]["objective"] == pytest.approx(float(v1), rel=1e-12)
        with pytest.raises(ConfigError, match="moves: must be a positive integer"):
            W.rewarm_drift(win, x, key, 0)
    finally:
        win.snapshots, win.moves = saved


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_relaxation_chains_rewarms_from_the_base_on_each_side(small):
    """relaxation: each side starts from the base snapshots (row 0 is the window's value at
    x +- step there, 1e-12), row 1 is one re-warm at the moved design then a value (by hand,
    1e-12), fd is the central difference per coded unit, and the window is left at the base."""
    obj, win = small
    saved = win.snapshots, win.moves
    key = jax.random.PRNGKey(3)
    h = 10.0 / 40.0                                       # 10 r/min in coded units
    try:
        res = W.relaxation(win, X0, key, 1, factors=[0])
        a = res["factors"]["A"]
        assert list(res["factors"]) == ["A"] and a["step_coded"] == pytest.approx(h, rel=1e-12)
        assert win.snapshots is win.base
        by_hand = {}
        for side, s in (("plus", 1), ("minus", -1)):
            xs = X0.at[0].add(s * h)
            _, aux0 = win.value(xs, key)
            win.rewarm(xs)
            _, aux1 = win.value(xs, key)
            win.snapshots = win.base
            by_hand[side] = (aux0["responses"], aux1["responses"])
            for m in (0, 1):
                for q in W.RESPONSES:
                    assert a[side][m][q] == pytest.approx(by_hand[side][m][q], rel=1e-12, abs=1e-12)
        for m in (0, 1):
            for q in W.RESPONSES:
                want = (by_hand["plus"][m][q] - by_hand["minus"][m][q]) / (2 * h)
                assert a["fd"][m][q] == pytest.approx(want, rel=1e-9, abs=1e-12)
        assert a["fd"][1]["rewarm_s"] == pytest.approx(win.config.rewarm_steps * float(win.sep.system.dt), rel=1e-12)
    finally:
        win.snapshots, win.moves = saved


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_a_rewarm_that_overflows_is_rerun_on_a_wider_layout(small):
    """Snapshots laid on a cell list of capacity 1 overflow in the re-warm's first rebuild; the
    re-warm is re-run on a wider layout (one relayout recorded, cell capacity grown, the row width
    8 wider) and its states carry no error; with no retries allowed the overflow is named."""
    obj, win = small
    saved = win.snapshots, win.base, win.moves, list(win.relayouts)
    try:
        st = win.base.states
        narrow = W.Snapshots(states=replace(st, nbrs=st.nbrs.set(cell_list_capacity=1)), speed=win.base.speed,
                             machine_time=win.base.machine_time)
        win.base = win.snapshots = narrow
        win._compiled.clear()
        with pytest.raises(SimulationError, match="neighbour-list overflow"):
            win.rewarm(X0, max_retries=0)
        win.base = win.snapshots = narrow
        win._compiled.clear()
        win.relayouts = []
        win.rewarm(X0)
        assert len(win.relayouts) == 1
        ev = win.relayouts[0]
        assert ev["cell_capacity"][0] == 1 and ev["cell_capacity"][1] > 1
        assert ev["width"][1] >= ev["width"][0] + 8
        assert not np.any(np.asarray(win.snapshots.states.error))
        assert int(win.base.states.nbrs.idx.shape[-1]) == ev["width"][1]
    finally:
        win.snapshots, win.base, win.moves, win.relayouts = saved
        win._compiled.clear()


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_nonfinite_gradient_names_iteration_and_window(small):
    """A non-finite gradient from the window stops the optimiser naming the iteration and the
    window (its snapshots' move count and machine times)."""
    obj, win = small
    saved = win.snapshots, win.moves
    calls = [0]

    def vg(x, key):
        v, g, aux = obj.value_and_grad(x, key)
        calls[0] += 1
        return v, (g.at[2].set(jnp.nan) if calls[0] == 2 else g), aux

    try:
        bad = obj._replace(value_and_grad=vg)
        with pytest.raises(SimulationError, match=r"gradient at iteration 1 \(window 'device-small plan 0 H=50 K=3/3 "
                                                  r"move 1 t="):
            op.minimise(bad, np.zeros(3), key=KEY, config=op.OptimiserConfig(max_iterations=3))
    finally:
        win.snapshots, win.moves = saved


def test_screen_band_of_pulp_reaches_the_drainage_depth():
    """The window's band uses the hard sieve's tolerance per sphere (``separator.sieve_tolerance``):
    with a drainage depth D = 10 mm a pulp sphere 5 mm off the screen is in the band (s > 0.99)
    where an intact flesh sphere at the same place is not (s < 0.01); without D both use the
    sieve's tolerance."""
    from jaxdem.device.separator import sieve_tolerance
    from jaxdem.device.window import screen_band
    R, tol, D, r = 0.15, 0.5e-3, 0.010, 2e-3
    pos = jnp.asarray([[0.0, 0.0, -(R - r - 5e-3)]] * 2)
    p = SimpleNamespace(pos=pos, radius=jnp.full(2, r), material=jnp.asarray([1, 3]))  # flesh, pulp
    # at the drain's reference speed D is D_c whatever the exponent (separator.drain_depth)
    dp = SimpleNamespace(screen_radius=R, sieve_tolerance=tol, pulp_material=3, pulp_drain=D,
                         pulp_drain_exponent=1.0, pulp_drain_speed=110.0, design=SimpleNamespace(speed=110.0))
    s = screen_band(dp, p, 2e-4)
    assert float(s[0]) < 0.01 and float(s[1]) > 0.99
    np.testing.assert_allclose(sieve_tolerance(dp, p.material), [tol, D])
    # at 70 r/min with beta 1 D shrinks to 6.0 mm (g + w^2 R: 17.87 against 29.71 m/s^2)
    slow = SimpleNamespace(**{**vars(dp), "design": SimpleNamespace(speed=70.0)})
    np.testing.assert_allclose(sieve_tolerance(slow, p.material)[1], D * (9.81 + (7 * math.pi / 3) ** 2 * R)
                               / (9.81 + (11 * math.pi / 3) ** 2 * R), rtol=1e-6)
    dry = SimpleNamespace(screen_radius=R, sieve_tolerance=tol, pulp_material=3, pulp_drain=None)
    assert float(jnp.max(screen_band(dry, p, 2e-4))) < 0.01


@pytest.mark.slow  # the small case's snapshots: ~2 min to set up, run with -m slow
def test_anchor_sets_the_level_without_recompiling(small):
    """DeviceWindow.anchor: afterwards the window's value at the anchoring design gives the target
    responses (1e-8 %), the unscaled rates stay in aux, and the value function is not retraced
    (the scales are an argument)."""
    obj, win = small
    saved = win.scales
    try:
        obj.value(X0, KEY)
        traces = dict(win.traces)
        info = win.anchor(X0, KEY, (4.0, 3.0))
        _, aux = obj.value(X0, KEY)
        assert aux["responses"]["G1"] == pytest.approx(4.0, abs=1e-8)
        assert aux["responses"]["G2"] == pytest.approx(3.0, abs=1e-8)
        assert aux["scales"] == info["scales"]
        np.testing.assert_allclose(aux["rates"]["k"], np.asarray(aux["rates"]["k_window"]) * info["scales"][0],
                                   rtol=1e-12)
        assert win.traces["window"] == traces["window"] + 1        # the rates function, once; value reused
    finally:
        win.scales = saved


def _rec(design, sur, se, hard, n=1):
    h = hard if isinstance(hard[0], list) else [[hard[0]], [hard[1]]]
    return {"design": list(design), "scales": [1.0, 1.0],
            "surrogate": {"responses": {"G1": sur[0], "G2": sur[1]}, "responses_se": {"G1": se, "G2": se}},
            "hard": {"G1_mean": float(np.mean(h[0])), "G2_mean": float(np.mean(h[1])), "n": len(h[0]),
                     "plans": list(range(len(h[0]))), "G1": h[0], "G2": h[1],
                     **{f"G{i + 1}_sd": (float(np.std(h[i], ddof=1)) if len(h[i]) > 1 else None) for i in (0, 1)}}}


def test_tracking_effects_and_verdicts():
    """A 2x2 in A and C at B = 3 plus a centre with 3 plans: the effects are the contrasts of the
    point values, the hard se is the centre sd times the contrast's factor (1 here: two points a
    side, one run each), and the verdicts follow the 2-se rule."""
    recs = [_rec((110, 3, 5), (5.0, 5.0), 0.1, [[3.0, 4.0, 5.0], [4.0, 5.0, 6.0]]),
            _rec((70, 3, 0), (8.0, 2.0), 0.1, (1.0, 3.0)), _rec((150, 3, 0), (2.0, 2.2), 0.1, (9.0, 3.5)),
            _rec((70, 3, 10), (8.0, 6.0), 0.1, (1.0, 9.0)), _rec((150, 3, 10), (2.0, 6.2), 0.1, (9.0, 9.5))]
    t = W.tracking(recs)
    e = t["effects"]
    assert set(e) == {"G1_A", "G1_C", "G2_A", "G2_C"}          # no B or AB contrast at B = 3 only
    assert e["G1_A"]["surrogate"] == pytest.approx(-6.0) and e["G1_A"]["hard"] == pytest.approx(8.0)
    assert e["G1_A"]["hard_se"] == pytest.approx(1.0) and e["G1_A"]["surrogate_se"] == pytest.approx(0.1)
    assert e["G1_A"]["verdict"] == "opposite"
    assert e["G2_C"]["verdict"] == "same sign"                  # +4 and +6 against se 0.1 and 1
    assert e["G2_A"]["verdict"] == "unresolved (full runs)"     # hard +0.5 against se 1
    assert e["G1_C"]["verdict"].startswith("unresolved")
    assert len(t["points"]) == 5 and t["hard_sd_centre"]["G1"] == pytest.approx(1.0)


def test_relaxation_summary_means_se_and_verdicts():
    """relaxation_summary over constructed records: per m the mean fd over the warm-ups with se
    = sd / sqrt(records), one record keeps its own se, G2 is judged against the full runs'
    G2_expected where they record it, and mismatched records or a bad call are refused."""
    def rec(seed, g1, g2, moves=1, steps=2500):
        fd = [{"move": m, "rewarm_s": m * steps * 2.5e-5, "G1": g1[m], "G2": g2[m], "G1_se": 0.5, "G2_se": 0.1,
               "ln_k": -g1[m] / 10, "ln_k_se": 0.05} for m in range(moves + 1)]
        return {"design": [110.0, 3.0, 5.0], "moves": moves, "rewarm_steps": steps, "dt_s": 2.5e-5, "seed": seed,
                "factors": {"B": {"fd": fd}}}
    recs = [rec(0, [-4.0, 1.0], [-10.0, 2.0]), rec(1, [-6.0, 2.0], [-12.0, 1.5]), rec(2, [-5.0, 3.0], [-11.0, 2.5])]
    sign = {"factors": {"B": {"G1": {"fd": -1.9, "fd_se": 2.0}, "G2": {"fd": 1.0, "fd_se": 2.0},
                              "G2_expected": {"fd": 1.6, "fd_se": 0.3}}}}
    s = W.relaxation_summary(recs, sign)
    assert s["records"] == 3 and s["seeds"] == [0, 1, 2] and s["rewarm_steps"] == 2500
    r0, r1 = s["factors"]["B"]
    assert r0["G1"] == pytest.approx(-5.0) and r0["G1_se"] == pytest.approx(1.0 / np.sqrt(3))
    assert r1["G2"] == pytest.approx(2.0) and r1["G2_se"] == pytest.approx(0.5 / np.sqrt(3))
    assert r0["G2_reference"] == "G2_expected" and r0["G2_verdict"] == "opposite"      # -11 +- 0.58 against +1.6
    assert r1["G2_verdict"] == "same sign"                                            # 2.0 +- 0.29 against +1.6
    assert r0["G1_verdict"] == "unresolved (full runs)"
    # ln k judged against minus G1's FD: +0.5 +- 0.058 against -(-4.0 +- 0.5) is the same sign
    sign["factors"]["B"]["G1"] = {"fd": -4.0, "fd_se": 0.5}
    s = W.relaxation_summary(recs, sign)
    r0 = s["factors"]["B"][0]
    assert r0["ln_k"] == pytest.approx(0.5) and r0["ln_k_reference"] == "-G1" and r0["ln_k_verdict"] == "same sign"
    assert r0["G1_verdict"] == "same sign" and "ln_hbar" not in r0                   # not recorded: left out
    # a fourth warm-up with B only and a factor C of its own: each factor pools the warm-ups that have it
    extra = rec(3, [-5.0, 2.0], [-11.0, 2.0])
    extra["factors"]["C"] = extra["factors"]["B"]
    s4 = W.relaxation_summary(recs + [extra])
    assert s4["seeds_by_factor"] == {"B": [0, 1, 2, 3], "C": [3]}
    assert s4["factors"]["B"][0]["G1_se"] == pytest.approx(np.std([-4, -6, -5, -5], ddof=1) / 2)
    assert s4["factors"]["C"][0]["G1_se"] == pytest.approx(0.5)
    one = W.relaxation_summary(recs[0])
    assert one["factors"]["B"][0]["G1_se"] == pytest.approx(0.5) and "G1_verdict" not in one["factors"]["B"][0]
    with pytest.raises(ConfigError, match="records: need one design, moves and rewarm_steps"):
        W.relaxation_summary([recs[0], rec(1, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], moves=2)])
    with pytest.raises(ConfigError, match="records: need at least one"):
        W.relaxation_summary([])
    base = SimpleNamespace(config=SimpleNamespace(anchor="base"))
    with pytest.raises(ConfigError, match="anchor: relaxation chains re-warms and needs 'latest'"):
        W.relaxation(base, X0, KEY, 1)
    with pytest.raises(ConfigError, match="moves: must be a positive integer"):
        W.relaxation(base, X0, KEY, 0)


def test_rsm_gradient_check_fits_each_outcome_and_judges_each_estimate():
    """rsm_gradient_check on a constructed Box-Behnken table (two plans a point, three centres):
    the fitted surfaces' gradient at the centre is their linear terms (known here to the noise's
    se), the AD, the local FD and the re-warmed rows are each judged against it at 2 se (ln k
    against minus G1's), an outcome a run lacks is left out, and too few runs are refused."""
    from design.doe import box_behnken
    x = np.concatenate([box_behnken(3, 3), box_behnken(3, 0)])            # 15 + 12 runs
    rng = np.random.default_rng(0)
    g1 = 5.0 - 4.0 * x[:, 0] + 1.5 * x[:, 0] ** 2 + 0.7 * x[:, 0] * x[:, 2] + rng.normal(0, 0.3, len(x))
    g2 = 5.0 + 2.5 * x[:, 0] + 0.4 * x[:, 1] + rng.normal(0, 0.1, len(x))
    table = [{"coded": r.tolist(), "G1": a, "G2": b, "G2_expected": b} for r, a, b in zip(x, g1, g2)]
    table[0]["G2_expected"] = None                                          # an older run: left out
    sign = {"design": [110.0, 3.0, 5.0], "factors": {
        "A": {"G1": {"ad": -80.0, "ad_se": 30.0, "fd": 8.0, "fd_se": 3.0}, "G2": {"ad": 2.0, "ad_se": 0.3, "fd": 1.0, "fd_se": 1.5}},
        "B": {"G1": {"ad": 0.0, "ad_se": 0.1, "fd": -1.9, "fd_se": 2.0}, "G2": {"ad": -10.0, "ad_se": 2.7, "fd": 1.6, "fd_se": 0.3}},
        "C": {"G1": {"ad": -0.1, "ad_se": 0.06}, "G2": {"ad": 0.5, "ad_se": 0.2}}}}
    relaxed = {"A": {"ln_k": 1.25, "ln_k_se": 0.4, "G2": 3.6, "G2_se": 1.2}, "B": {"ln_k": 0.4, "ln_k_se": 0.2, "G2": 2.2, "G2_se": 0.7}}
    out = W.rsm_gradient_check(table, sign, relaxed)
    assert out["coded"] == [0.0, 0.0, 0.0] and out["runs"] == 27 and out["df"] == 17
    a, b = out["factors"]["A"], out["factors"]["B"]
    assert "G2_expected" not in a                                            # one run lacks it
    assert a["G1"]["rsm"] == pytest.approx(-4.0, abs=3 * a["G1"]["rsm_se"]) and a["G1"]["rsm_se"] < 0.1
    assert b["G2"]["rsm"] == pytest.approx(0.4, abs=3 * b["G2"]["rsm_se"])
    assert a["G1"]["ad_verdict"] == "same sign" and a["G1"]["fd_verdict"] == "opposite"
    assert b["G2"]["ad_verdict"] == "opposite" and b["G2"]["fd_verdict"] == "same sign"
    assert a["G1"]["relaxed"] == -1.25 and a["G1"]["relaxed_quantity"] == "-ln_k"
    assert a["G1"]["relaxed_verdict"] == "same sign"                         # -1.25 +- 0.4 against -4
    assert b["G2"]["relaxed_verdict"] == "same sign" and b["G1"]["relaxed_verdict"].startswith("unresolved")
    assert out["factors"]["C"]["G1"]["fd_verdict"] == "no full runs"
    assert out["settings"] == 13 and out["lack_of_fit"]["G1"]["p"] > 0.01              # a true quadratic
    # natural designs instead of coded ones; a cubic term A B^2 that no quadratic follows on this
    # design (one of its three lack-of-fit directions)
    bumped = [{"design": (110.0 + 40.0 * r[0], 3.0 + 2.0 * r[1], 5.0 + 5.0 * r[2]), "G1": a + 6.0 * r[0] * r[1] ** 2,
               "G2": b} for r, a, b in zip(x, g1, g2)]
    nat = W.rsm_gradient_check(bumped, sign)
    assert nat["coded"] == [0.0, 0.0, 0.0] and nat["lack_of_fit"]["G1"]["p"] < 1e-3
    assert nat["factors"]["A"]["G2"]["rsm"] == pytest.approx(out["factors"]["A"]["G2"]["rsm"], rel=1e-9)
    with pytest.raises(ConfigError, match="table: a full quadratic"):
        W.rsm_gradient_check(table[:10], sign)


def test_remainder_difference_pairs_plans_and_finds_when_the_sign_settles():
    """remainder_difference on constructed runs whose remainder M(t) is known: the higher speed
    sieves 10 g faster until 0.7 s and leaves 3 g more after, with a plan-to-plan offset that
    pairing cancels; the rows carry the paired mean, its se and the count of positive plans, the
    sign settles at the first row after 0.7 s, and fewer than 3 common plans are refused."""
    t = np.arange(0.0, 1.0001, 0.005)
    fed = 0.2 * np.minimum(t / 0.3, 1.0)
    share = 0.8

    def run(speed, plan, shift):
        m = 0.1 * np.exp(-5.0 * np.maximum(t - 0.3, 0.0)) * np.minimum(t / 0.3, 1.0) + 1e-3 * plan
        m = m + 1e-3 * shift(t)
        return {"design": {"speed_rpm": speed, "gap_mm": 3.0, "angle_deg": 5.0, "plan": plan},
                "fed_kg": {"seed": 0.2 * (1 - share), "flesh": 0.2 * share},
                "series": {"time": t.tolist(), "fed_kg": fed.tolist(), "juice_flesh_kg": (fed * share - m).tolist()}}
    jitter = [0.0, 0.5, -0.5, 0.25]
    step = lambda j: (lambda tt: np.where(tt < 0.7, -10.0, 3.0) + j * (tt >= 0.7))
    runs = [run(100.0, p, lambda tt: 0.0 * tt) for p in range(4)] + [run(120.0, p, step(j)) for p, j in enumerate(jitter)]
    runs.append(run(120.0, 7, step(0.0)))                                   # no partner at 100: left out
    out = W.remainder_difference(runs, (120.0, 3.0, 5.0), (100.0, 3.0, 5.0))
    assert out["plans"] == [0, 1, 2, 3] and out["rows"][0]["t"] == pytest.approx(0.3)
    by_t = {round(r["t"], 3): r for r in out["rows"]}
    assert by_t[0.5]["mean"] == pytest.approx(-10.0, abs=1e-6) and by_t[0.5]["se"] == pytest.approx(0.0, abs=1e-6)
    assert by_t[0.5]["positive"] == 0 and by_t[1.0]["positive"] == 4
    assert by_t[1.0]["mean"] == pytest.approx(3.0 + np.mean(jitter), abs=1e-6)
    assert by_t[1.0]["se"] == pytest.approx(np.std(jitter, ddof=1) / 2, rel=1e-6)
    assert out["final_sign"] == 1.0 and out["settled_s"] == pytest.approx(0.7)
    with pytest.raises(ConfigError, match="need >= 3 common plans"):
        W.remainder_difference(runs[:2] + runs[4:6], (120.0, 3.0, 5.0), (100.0, 3.0, 5.0))


def test_log_rate_gradients_divide_by_the_rate_and_pool_warm_ups():
    """log_rate_gradients on constructed horizon rows: d ln q / dx = J_q / q per snapshot, the
    record means pooled over >= 3 warm-ups with se = sd / sqrt(records), over snapshots with fewer,
    and mismatched records are refused."""
    def rec(seed, k, dk):
        vals = [[kk, 2.0, 1.0, 1.0] for kk in k]
        jac = [[[d, 0.0, 0.0], [0.2, -4.0, 0.1], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]] for d in dk]
        return {"design": [110.0, 3.0, 5.0], "horizon": 50, "seed": seed, "snapshot_time_s": [0.8 + 0.01 * seed, 0.9],
                "horizons": [{"horizon": 50, "quantities": ["k", "hbar", "G1", "G2"], "values": vals, "jacobians": jac}]}
    recs = [rec(0, [4.0, 8.0], [-4.0, -8.0]), rec(1, [5.0, 5.0], [-10.0, -5.0]), rec(2, [2.0, 4.0], [-1.0, -2.0])]
    out = W.log_rate_gradients(recs)
    means = [-1.0, -1.5, -0.5]
    assert out["se_basis"] == "warm-ups" and out["snapshots"] == 6 and out["snapshot_time_s"] == [0.8, 0.9]
    assert out["factors"]["A"]["ln_k"] == pytest.approx(-1.0)
    assert out["factors"]["A"]["ln_k_se"] == pytest.approx(np.std(means, ddof=1) / np.sqrt(3))
    assert out["factors"]["B"]["ln_hbar"] == pytest.approx(-2.0) and out["factors"]["B"]["ln_hbar_se"] == pytest.approx(0.0)
    two = W.log_rate_gradients(recs[:2])
    per = [-1.0, -1.0, -2.0, -1.0]
    assert two["se_basis"] == "snapshots" and two["factors"]["A"]["ln_k"] == pytest.approx(np.mean(per))
    assert two["factors"]["A"]["ln_k_se"] == pytest.approx(np.std(per, ddof=1) / 2)
    bad = rec(3, [1.0], [1.0])
    bad["horizon"] = 100
    with pytest.raises(ConfigError, match="need one design and horizon"):
        W.log_rate_gradients(recs + [bad])
    with pytest.raises(ConfigError, match="need at least one"):
        W.log_rate_gradients([])


def test_tail_layer_averages_late_snapshots_per_run_then_over_runs():
    """tail_layer on a constructed screen_layer document: snapshots before t_min are left out,
    each run's late snapshots are averaged, then the runs of a design (mean, se over runs), a
    snapshot without flesh adds nothing to the flesh's shares, and a document written before
    the co-rotation share is refused."""
    def snap(t, n, within, co, seed_co, depth):
        lay = {"time_s": t, "flesh_within_10mm": within}
        bed = {"time_s": t, "flesh": {"count": n, "depth_p10_mm": depth - 2 if n else None, "depth_p50_mm": depth if n else None,
                                      "depth_p90_mm": depth + 2 if n else None, "co_rotating_share": co if n else None},
               "seed": {"count": 10, "co_rotating_share": seed_co}}
        return lay, bed
    def run(speed, plan, snaps):
        return {"design": {"speed_rpm": speed, "gap_mm": 3.0, "angle_deg": 5.0, "plan": plan},
                "snapshots": [a for a, _ in snaps], "bed": [b for _, b in snaps]}
    doc = {"a": run(120.0, 0, [snap(0.5, 90, 0, 0.0, 0.0, 5.0), snap(0.9, 40, 4, 0.8, 0.7, 16.0), snap(1.0, 20, 0, 1.0, 0.7, 18.0)]),
           "b": run(120.0, 1, [snap(0.9, 60, 6, 0.9, 0.8, 17.0), snap(1.0, 0, 0, None, 0.8, None)]),
           "c": run(100.0, 0, [snap(0.95, 10, 5, 0.5, 0.5, 12.0)])}
    out = W.tail_layer(doc, t_min=0.85)
    d100, d120 = out["designs"]
    assert d100["design"] == [100.0, 3.0, 5.0] and d100["runs"] == 1 and d100["flesh_left_se"] is None
    assert d120["plans"] == [0, 1] and d120["flesh_left"] == pytest.approx(np.mean([30.0, 30.0]))
    assert d120["flesh_co_rotating_share"] == pytest.approx(np.mean([0.9, 0.9]))        # run a: (0.8 + 1.0) / 2
    assert d120["flesh_within_10mm_share"] == pytest.approx(np.mean([0.05, 0.1]))       # run a: (0.1 + 0) / 2
    assert d120["flesh_depth_p50_mm"] == pytest.approx(np.mean([17.0, 17.0]))
    assert d120["seed_co_rotating_share_se"] == pytest.approx(np.std([0.7, 0.8], ddof=1) / np.sqrt(2))
    del doc["c"]["bed"][0]["flesh"]["co_rotating_share"]
    with pytest.raises(ConfigError, match="no co_rotating_share"):
        W.tail_layer(doc)


def test_sign_agreement_fd_scaling_se_and_verdicts():
    """Central FD of constructed full runs at the centre +- (10 r/min, 0.5 mm, 2 deg): per coded
    unit fd = (mean+ - mean-) / (2 step) * half range (A: 40/20 = 2, B: 2/1 = 2, C: 5/4 = 1.25),
    Welch se of the plan means, paired se over the common plans, and the verdict against the AD
    mean +- sd/sqrt(S) of the record's horizon row; missing runs are named, not guessed."""
    runs = {(100.0, 3.0, 5.0): ([1.0, 2.0, 3.0], [5.0, 5.0, 5.0]), (120.0, 3.0, 5.0): ([4.0, 5.0, 6.0], [5.1, 4.9, 5.3]),
            (110.0, 2.5, 5.0): ([2.0, 2.0, 2.0], [1.0, 2.0, 3.0]), (110.0, 3.5, 5.0): ([2.0, 2.5, 2.0], [1.5, 2.5, 3.5])}

    def hard_at(d):
        if tuple(d) not in runs:
            raise ConfigError(f"design: no full run at {d}")
        g1, g2 = runs[tuple(d)]
        out = {"plans": [0, 1, 2], "n": 3, "G1": g1, "G2": g2}
        if d[1] == 3.0 and d[2] == 5.0:                 # the A pair records the expected G2 as well
            out["G2_expected"] = [v - 0.1 * (d[0] - 110.0) for v in (5.0, 5.0, 5.0)]
        return out

    mean = np.array([[0, 0, 0], [0, 0, 0], [0.5, 1.0, 0.2], [-3.0, 0.1, 0.0]])    # rows k, hbar, G1, G2; cols A, B, C
    half = np.array([[0, 0, 0], [0, 0, 0], [0.1, 0.1, 0.1], [0.3, 1.0, 0.1]])
    jac = np.stack([mean + sg * half for sg in (1, -1, 1, -1)])         # 4 snapshots, sd = half * sqrt(4/3)

    def record(j, seed=0):
        return {"design": [110.0, 3.0, 5.0], "horizon": 50, "seed": seed,
                "horizons": [{"horizon": 50, "snapshots": len(j), "quantities": ["k", "hbar", "G1", "G2"],
                              "jacobians": j.tolist()}]}
    rec = record(jac)
    s = W.sign_agreement(rec, hard_at=hard_at)
    a = s["factors"]["A"]
    assert a["G1"]["fd"] == pytest.approx(3.0 * 2.0)                  # (5 - 2) / 20 * 40
    assert a["G1"]["fd_se"] == pytest.approx(np.sqrt(1 / 3 + 1 / 3) * 2.0)
    assert a["G1"]["fd_se_paired"] == pytest.approx(0.0, abs=1e-12)    # every plan shifted by 3
    assert a["G1"]["ad"] == pytest.approx(0.5) and s["ad_se_basis"] == "snapshots"
    assert a["G1"]["ad_se"] == pytest.approx(0.1 * np.sqrt(4 / 3) / 2)
    assert a["G1"]["verdict"] == "same sign"
    assert a["G2"]["fd"] == pytest.approx(0.1 * 2.0)
    assert a["G2"]["verdict"] == "unresolved (full runs)"             # AD -3 +- 0.15 resolved, FD not
    # the expected G2 without the draw's noise: (4 - 6) / 20 * 40 = -4, se 0, against the AD of G2
    assert a["G2_expected"]["fd"] == pytest.approx(-4.0) and a["G2_expected"]["ad"] == pytest.approx(-3.0)
    assert a["G2_expected"]["verdict"] == "same sign"
    assert "G2_expected" not in s["factors"]["B"]                    # not recorded there: not listed
    b = s["factors"]["B"]
    assert b["G1"]["fd"] == pytest.approx((13 / 6 - 2.0) * 2.0)
    assert b["G2"]["verdict"] == "unresolved (AD and full runs)"
    c = s["factors"]["C"]
    assert c["runs"] is None and c["G1"]["fd"] is None and c["G1"]["verdict"].startswith("not run")
    # an opposite sign is reported as such
    runs[(120.0, 3.0, 5.0)] = ([-4.0, -5.0, -6.0], [5.1, 4.9, 5.3])
    assert W.sign_agreement(rec, hard_at=hard_at)["factors"]["A"]["G1"]["verdict"] == "opposite"
    with pytest.raises(ConfigError, match="record"):
        W.sign_agreement({**rec, "horizon": 25}, hard_at=hard_at)
    with pytest.raises(ConfigError, match="records"):
        W.sign_agreement([rec, {**rec, "design": [100.0, 3.0, 5.0]}], hard_at=hard_at)
    # three warm-ups: the AD se comes from the spread of their means, not of the snapshots
    recs = [record(jac + off, seed) for seed, off in enumerate((-0.3, 0.0, 0.3))]
    s3 = W.sign_agreement(recs, hard_at=hard_at)
    assert s3["ad_se_basis"] == "warm-ups" and s3["records"] == 3 and s3["snapshots"] == 12
    assert s3["factors"]["A"]["G1"]["ad"] == pytest.approx(0.5)
    assert s3["factors"]["A"]["G1"]["ad_se"] == pytest.approx(0.3 / np.sqrt(3))


def _run(design, k, plan=0, seed=0.05, flesh=0.2):
    """A constructed full run: feed linear to 0.3 s, then the unsieved flesh decays at rate k."""
    t = np.linspace(0.0, 1.0, 201)
    fed = np.minimum(t / 0.3, 1.0) * (seed + flesh)
    left_end_feed = 0.04
    juice = np.where(t <= 0.3, (flesh - left_end_feed) * t / 0.3, flesh - left_end_feed * np.exp(-k * (t - 0.3)))
    return {"design": {"speed_rpm": design[0], "gap_mm": design[1], "angle_deg": design[2], "plan": plan},
            "fed_kg": {"seed": seed, "flesh": flesh},
            "series": {"time": t.tolist(), "fed_kg": fed.tolist(), "juice_flesh_kg": juice.tolist()}}


def test_late_sieving_rate_recovers_an_exponential_and_refuses_the_feed_phase():
    """k_late of a remainder decaying as exp(-k t) after the feed is k (1e-9); before the feed is
    in, or with nothing left, it is None."""
    r = _run((110, 3, 5), 6.5)
    assert W.late_sieving_rate(r, 0.42) == pytest.approx(6.5, rel=1e-9)
    assert W.late_sieving_rate(r, 0.2) is None                          # feed not in yet
    r0 = _run((110, 3, 5), 6.5)
    r0["series"]["juice_flesh_kg"][-1] = 0.2                            # all sieved by the end
    assert W.late_sieving_rate(r0, 0.42) is None


def test_sieving_rate_check_ranks_hard_g1_against_both_rates():
    """Three designs whose hard G1 falls as the full runs' k_late rises (rho_late = -1) while the
    window's k rises with G1 (rho_window = +1): the check reports both."""
    designs = [(70.0, 3.0, 0.0), (110.0, 3.0, 5.0), (150.0, 3.0, 0.0)]
    k_late, g1, k_win = (10.0, 6.0, 3.0), (0.5, 4.0, 15.0), (1.0, 2.0, 3.0)
    recs = [{"design": list(d), "snapshot_time_s": [0.45, 0.5], "hard": {"G1_mean": g},
             "surrogate": {"rates": {"k": [kw, kw], "hbar": [1.0, 100.0]}}} for d, g, kw in zip(designs, g1, k_win)]
    runs = [_run(d, k) for d, k in zip(designs, k_late)]
    out = W.sieving_rate_check(recs, runs)
    assert out["rho_late"] == pytest.approx(-1.0) and out["rho_window"] == pytest.approx(1.0)
    assert out["rows"][0]["k_late"][0] == pytest.approx(10.0, rel=1e-9)
    assert out["rows"][0]["hbar_decades"] == pytest.approx(2.0)
    assert out["rows"][0]["g2_top10_share"] is None                    # no scale, no seed loads


def test_g2_concentration_counts_the_heaviest_seeds():
    """Two of four fed seeds carry all the load: their share is 1; one of two equal ones 1/2; an
    unfed seed does not count; no load gives None."""
    from jaxdem.device.outcomes import g2_concentration
    loads = {"load_sum": [0.0, 16.0, 16.0, 0.0, 1e6], "mass": [1.0] * 5, "fed": [True, True, True, True, False]}
    assert g2_concentration(loads, 2.0, top=2, modulus=4.0) == pytest.approx(1.0)
    assert g2_concentration(loads, 2.0, top=1, modulus=4.0) == pytest.approx(0.5)
    assert g2_concentration({**loads, "load_sum": [0.0] * 5}, 2.0) is None


def test_window_production_names_a_missing_anchor_file(tmp_path):
    """--anchor-file pointing nowhere (without --anchor) stops before any build, naming the option."""
    from experiments import window_production
    with pytest.raises(ConfigError, match="--anchor-file"):
        window_production.main(["--anchor-file", str(tmp_path / "none.json"), "--out", str(tmp_path / "o.json")])
    for bad in ("1.5", "0", "-0.1"):
        with pytest.raises(ConfigError, match=r"--warmup-time: must lie in \(0, 1\) s"):
            window_production.main(["--warmup-time", bad, "--out", str(tmp_path / "o.json")])
    assert not (tmp_path / "o.json").exists()


def _bursty_run(design, k, g1, rng, period=0.05):
    """A constructed run whose flesh remainder after the feed falls at mean rate k, but only in
    one 5 ms step out of every ``period`` (random phase): sieving in bursts."""
    r = _run(design, k)
    t = np.asarray(r["series"]["time"])
    late = t > 0.3
    every = int(round(period / 0.005))
    phase = int(rng.integers(every))
    steps = np.zeros(len(t))
    on = late & (np.arange(len(t)) % every == phase)
    steps[on] = k * period  # ln M falls by k period at each burst: mean rate k
    lnm = np.log(0.04) - np.cumsum(steps)
    juice = np.asarray(r["series"]["juice_flesh_kg"])
    juice[late] = 0.2 - np.exp(lnm[late])
    r["series"]["juice_flesh_kg"] = juice.tolist()
    r["G1"] = g1
    return r


def test_window_length_check_orders_by_the_mean_rate_and_not_by_one_bursty_window():
    """Eight designs whose G1 falls as their mean sieving rate rises, sieving in bursts every
    50 ms: the mean rate over all late windows orders G1 exactly (rho = -1) at every window
    length; one 5 ms window per design at a common start sees a burst or nothing, so it cannot
    (|rho| well below 1); a 50 ms window always holds exactly one burst, so it orders them again;
    a 5 ms window's rate is zero in 9 windows out of 10 (share below a tenth 0.9)."""
    rng = np.random.default_rng(0)
    ks = np.linspace(2.0, 9.0, 8)
    runs = [_bursty_run((70 + 10 * i, 3, 5), k, 10.0 - k, rng) for i, k in enumerate(ks)]
    out = W.window_length_check(runs, lengths=(0.005, 0.05), t0=0.35, counts=(1, 48), draws=50)
    r5, r50 = out["rows"]
    assert r5["rho_many_windows"] == pytest.approx(-1.0) and r50["rho_many_windows"] == pytest.approx(-1.0)
    assert abs(r5["rho_one_window_median"]) < 0.6
    assert r50["rho_one_window_median"] == pytest.approx(-1.0)
    assert r5["share_below_tenth"] == pytest.approx(0.9, abs=0.03)
    assert r5["rho_n_windows"]["48"]["median"] < r5["rho_n_windows"]["1"]["median"]
    assert out["hard_G1"] == pytest.approx(sorted(10.0 - ks, reverse=True))


def test_factor_profiles_walk_each_factor_through_the_centre():
    """A constructed hard_at with runs at some levels only: each factor's rows are the levels that
    have runs, the other factors held at the centre, with the plans' mean and sd / sqrt(n)."""
    from jaxdem.device.window import factor_profiles
    from jaxdem.errors import ConfigError
    have = {(70.0, 3.0, 5.0): [10.0, 12.0], (110.0, 3.0, 5.0): [5.0, 6.0, 7.0], (110.0, 3.0, 7.0): [4.0]}

    def hard_at(d):
        v = have.get(tuple(d))
        if v is None:
            raise ConfigError(f"design: no full run at {d}")
        a = np.array(v)
        return {"n": len(a), "G1_mean": float(a.mean()), "G1_sd": float(a.std(ddof=1)) if len(a) > 1 else None,
                "G2_mean": 1.0, "G2_sd": None}

    prof = factor_profiles(hard_at)
    assert [r["design"] for r in prof["A"]] == [[70.0, 3.0, 5.0], [110.0, 3.0, 5.0]]
    assert [r["design"] for r in prof["B"]] == [[110.0, 3.0, 5.0]]
    assert [r["design"] for r in prof["C"]] == [[110.0, 3.0, 5.0], [110.0, 3.0, 7.0]]
    a70 = prof["A"][0]
    assert a70["plans"] == 2 and a70["G1"] == 11.0 and a70["G1_se"] == pytest.approx(np.sqrt(2.0) / np.sqrt(2.0))
    assert prof["C"][1]["G1_se"] is None and "G2_expected" not in a70

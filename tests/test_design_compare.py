"""design.compare: the reference RSM rebuilt from its committed coefficients reproduces the
reference's own predicted responses and desirability at its optimum; a run's distances and the
surface values are computed on the coded box."""
import json

import numpy as np
import pytest

from design import compare as C
from design import optimise as op
from design.rsm import fit_rsm
from jaxdem.errors import ConfigError


def test_surface_reproduces_the_reference_prediction():
    s = C.load_surface()
    data = json.loads(op.REFERENCE_PATH.read_text())
    x = C._coded(data["optimum"])
    y = s.predict(x)
    assert float(y["G1"][0]) == pytest.approx(data["predicted"]["G1"], abs=1e-9)
    assert float(y["G2"][0]) == pytest.approx(data["predicted"]["G2"], abs=1e-9)
    assert float(s.desirability(x)[0]) == pytest.approx(data["predicted"]["desirability"], abs=1e-9)


def test_surface_equals_design_rsm_on_a_known_quadratic():
    """Coefficients written out by design.rsm and read back predict what the fitted model does."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (30, 3))
    y = 2 + x[:, 0] - 0.5 * x[:, 1] * x[:, 2] + 0.3 * x[:, 0] ** 2 + 0.01 * rng.standard_normal(30)
    m = fit_rsm(x, y, C.FACTORS)
    coef = {k: v["estimate"] for k, v in m.coefficients().items()}
    s = C.RSMSurface({"G1": coef, "G2": coef}, op.table8_goals(),
                     {"A": 110, "B": 3, "C": 5}, "test")
    xt = rng.uniform(-1, 1, (7, 3))
    np.testing.assert_allclose(s.predict(xt)["G1"], m.predict(xt), rtol=1e-12)


def test_compare_run_distances_and_table():
    s = C.load_surface()
    ref = s.optimum
    run = {"trajectory": [{"A": 110.0, "B": 3.0, "C": 5.0}, {"A": 150.0, "B": 1.0, "C": 0.0}],
           "final": {"A": 150.0, "B": 1.0, "C": 0.0, "G1": 1.0, "G2": 2.0, "desirability": 0.5},
           "cost": {"forward_steps": 10, "full_run_equivalents": 0.1, "wall_s": 3.0}}
    r = C.compare_run(run, s, "x")
    xr = C._coded(ref)
    assert r["distance_coded"] == pytest.approx(np.linalg.norm(np.array([1, -1, -1]) - xr), rel=1e-12)
    assert r["distance_coded_start"] == pytest.approx(np.linalg.norm(xr), rel=1e-12)
    assert r["rsm_at_reference"]["desirability"] == pytest.approx(
        json.loads(op.REFERENCE_PATH.read_text())["predicted"]["desirability"], abs=1e-9)
    text = C.markdown(C.compare_runs({"x": run}, s))
    assert f"{r['distance_coded']:.2f}" in text and "150.0/1.00/0.00" in text


def test_load_surface_errors_name_the_reference(tmp_path):
    p = tmp_path / "r.json"
    p.write_text('{"optimum": {"A": 100, "B": 3, "C": 5}}')
    with pytest.raises(ConfigError, match="reference: cannot read the RSM"):
        C.load_surface(p)


def test_difference_is_welch_and_needs_three_plans():
    a = {"G1": [1.0, 2.0, 3.0]}
    b = {"G1": [4.0, 6.0, 8.0]}
    d = C.difference(a, b, "G1")
    assert d["difference"] == pytest.approx(-4.0)
    assert d["se"] == pytest.approx(np.sqrt(1.0 / 3 + 4.0 / 3), rel=1e-12) and d["resolved"]
    assert C.difference({"G1": [1.0, 2.0]}, b, "G1") is None


def test_verdict_on_constructed_full_runs():
    """verdict: a final whose full runs beat the RSM optimum's beyond 2 se is "better", one inside
    the scatter "not resolved", one with 2 plans "not compared"; the best final is the one with
    the largest full-run D; the paper point is compared the same way."""
    s = C.load_surface()
    g1 = s.goals["G1"]
    lo, hi = float(g1.low), float(g1.high)
    good = [lo + 0.05 * (hi - lo)] * 3                         # near the best bound of G1
    poor = [lo + 0.6 * (hi - lo), lo + 0.7 * (hi - lo), lo + 0.65 * (hi - lo)]
    g2 = s.goals["G2"]
    l2 = float(g2.low)
    mk = lambda a, g1v, n: {"design": [a, 3.0, 5.0], "plans": list(range(n)), "n": n, "G1": g1v[:n],
                            "G1_mean": float(np.mean(g1v[:n])), "G2": [l2] * n, "G2_mean": l2}
    at = {100.0: mk(100.0, good, 3), 120.0: mk(120.0, [v + 0.01 for v in poor], 3), 140.0: mk(140.0, good, 2),
          s.optimum["A"]: mk(s.optimum["A"], poor, 3), C.PAPER_POINT["A"]: mk(C.PAPER_POINT["A"], poor, 3)}
    run = lambda a: {"trajectory": [{"A": 110.0, "B": 3.0, "C": 5.0}],
                     "final": {"A": a, "B": 3.0, "C": 5.0, "G1": 1.0, "G2": 2.0, "desirability": 0.5},
                     "cost": {"forward_steps": 10, "full_run_equivalents": 1.0, "work_full_run_equivalents": 1.25,
                              "wall_s": 3.0}}
    summary = C.compare_runs({"a": run(100.0), "b": run(120.0), "c": run(140.0)}, s,
                             hard_at=lambda d: at.get(float(d["A"])))
    v = C.verdict(summary, rsm_runs=26)
    assert v["runs"]["a"]["against_reference"] == "better" and v["runs"]["a"]["against_paper"] == "better"
    assert v["runs"]["b"]["against_reference"] == "not resolved"
    assert v["runs"]["c"]["against_reference"].startswith("not compared")
    assert v["best"] in ("a", "c") and v["runs"]["a"]["full_run_D"] > v["runs"]["b"]["full_run_D"]
    # a and c have the same D (c on 2 plans): the runner-up is the other, and they are not compared
    assert v["runner_up"] in ("a", "c") and v["runner_up"] != v["best"] and v["best_minus_runner_up"] is None
    two = C.verdict(C.compare_runs({"a": run(100.0), "b": run(120.0)}, s, hard_at=lambda d: at.get(float(d["A"]))))
    assert two["best"] == "a" and two["runner_up"] == "b" and two["best_minus_runner_up"]["resolved"]
    assert v["cost_total"] == pytest.approx(3.75) and v["cost_max"] == pytest.approx(1.25)
    assert two["best_minus_runner_up_expected_G2"] is None               # no expected G2 recorded
    # with an expected G2 per plan: the D per plan on it, and best minus runner-up on those
    for a in (100.0, 120.0):
        at[a] = dict(at[a], G2_expected=[l2, l2, l2])
    s2 = C.compare_runs({"a": run(100.0), "b": run(120.0)}, s, hard_at=lambda d: at.get(float(d["A"])))
    h = s2["runs"]["a"]["hard_at_final"]
    np.testing.assert_allclose(h["desirability_per_plan_expected"], h["desirability_per_plan"], rtol=1e-15)
    ge = C.verdict(s2)["best_minus_runner_up_expected_G2"]
    assert ge["difference"] == pytest.approx(C.verdict(s2)["best_minus_runner_up"]["difference"], rel=1e-12)
    at[100.0] = dict(at[100.0], G2_expected=[float(g2.high)] * 3)     # the worst G2: D 0 on every plan
    s3 = C.compare_runs({"a": run(100.0), "b": run(120.0)}, s, hard_at=lambda d: at.get(float(d["A"])))
    assert s3["runs"]["a"]["hard_at_final"]["desirability_per_plan_expected"] == [0.0, 0.0, 0.0]
    assert "expected G2" in "\n".join(C.verdict_lines(C.verdict(s3), s3))
    text = "\n".join(C.verdict_lines(v, summary))
    assert "26 full runs" in text and "a: full-run D" in text


def test_scatter_share_counts_draws_at_least_as_far():
    """Draws at coded distances 0, 0.5, 1 and 2 from the reference (along A): a design 0.75 away
    has half of them at least as far, one 2 away a quarter, one 2.5 away none."""
    ref = {"A": 110.0, "B": 3.0, "C": 5.0}
    half = 40.0  # r/min per coded unit of A
    draws = [[110.0 + d * half, 3.0, 5.0] for d in (0.0, 0.5, 1.0, -2.0)]
    s = C.RSMSurface({}, {}, ref, "test", bootstrap=draws)
    assert s.scatter_share(np.array([0.75, 0.0, 0.0])) == 0.5
    assert s.scatter_share(np.array([0.0, 2.0, 0.0])) == 0.25
    assert s.scatter_share(np.array([0.0, 0.0, 2.5])) == 0.0
    assert C.RSMSurface({}, {}, ref, "test").scatter_share(np.zeros(3)) is None


def test_load_surface_reads_the_bootstrap_draws(tmp_path):
    data = json.loads(op.REFERENCE_PATH.read_text())
    data["bootstrap"] = {"optima": [[84.0, 5.0, 0.0], [150.0, 1.0, 10.0]]}
    p = tmp_path / "r.json"
    p.write_text(json.dumps(data))
    s = C.load_surface(p)
    assert s.bootstrap.shape == (2, 3)
    far = s.scatter_share(C._coded({"A": 150.0, "B": 1.0, "C": 10.0}))
    assert far == 0.5

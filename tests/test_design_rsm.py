"""Quadratic RSM: reproduction of the paper's Tables 9/10, Eq. 3/4 and optimum, and
the machinery on synthetic data with a known answer (design.rsm)."""
import csv
import json
import subprocess
import sys
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from design.desirability import Goal, optimize
from design.doe import box_behnken, coded_to_natural, natural_to_coded
from design.rsm import boxcox_choice, fit_rsm, load_design_csv, quadratic_terms, reduce_model, term_matrix

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "jaxdem" / "data"
RANGES = {"A": (70.0, 150.0), "B": (1.0, 5.0), "C": (0.0, 10.0)}
TERMS = ["A", "B", "C", "AB", "AC", "BC", "A2", "B2", "C2"]


def _table8():
    rows = list(csv.DictReader(open(DATA / "table8_box_behnken.csv")))
    x = np.array([[float(r[c]) for c in "ABC"] for r in rows])
    return (x, np.array([float(r["G1_impurity_pct"]) for r in rows]),
            np.array([float(r["G2_scratch_pct"]) for r in rows]))


def _paper_table(name):
    return {r["source"]: r for r in csv.DictReader(open(DATA / name))}


def _check(ours, printed, what):
    """Printed value vs ours within half a unit of the printed last digit."""
    if printed.startswith("<"):
        assert ours < float(printed[1:]), what
        return
    tol = 0.5 * 10.0 ** Decimal(printed).as_tuple().exponent
    assert abs(ours - float(printed)) <= tol * (1 + 1e-9), f"{what}: ours {ours:.6g} vs paper {printed}"


def _compare_anova(model, paper):
    names = {"model": "model", "residual": "residual", "lack_of_fit": "lack_of_fit",
             "pure_error": "pure_error", "total": "total", **{t: t for t in TERMS}}
    for src, row in paper.items():
        ours = model.anova[names[src]]
        _check(ours["ss"], row["sum_of_squares"], f"{src} SS")
        assert ours["df"] == int(row["df"]), src
        if row["F"]:
            _check(ours["F"], row["F"], f"{src} F")
            _check(ours["p"], row["p"], f"{src} p")


def test_table9_reproduced_by_ols_on_raw_G1():
    x, g1, _ = _table8()
    m = fit_rsm(x, g1, "ABC")
    _compare_anova(m, _paper_table("table9_anova_G1.csv"))
    assert m.r2 == pytest.approx(0.9942, abs=5e-5)


def test_table10_reproduced_by_inverse_sqrt_G2():
    x, _, g2 = _table8()
    m = fit_rsm(x, g2, "ABC", transform="inv_sqrt")
    _compare_anova(m, _paper_table("table10_anova_G2.csv"))
    assert m.r2 == pytest.approx(0.9760, abs=5e-5)


@pytest.mark.parametrize("tr", ["none", "sqrt", "log", "log10", "inverse", "power:-2"])
def test_other_transforms_do_not_reproduce_table10(tr):
    x, _, g2 = _table8()
    m = fit_rsm(x, g2, "ABC", transform=tr)
    assert abs(m.anova["total"]["ss"] - 0.24) > 0.005 or abs(m.r2 - 0.9760) > 5e-5


def test_eq3_is_the_reduced_G1_model():
    x, g1, _ = _table8()
    m = reduce_model(x, g1, "ABC", alpha=0.05, method="oneshot")
    assert m.terms == ["A", "B", "AB", "A2"]
    for t, v in zip(["Intercept", "A", "B", "AB", "A2"], ["4.97", "-2.97", "1.51", "-0.62", "1.51"]):
        _check(m.coefficients()[t]["estimate"], v, f"Eq.3 {t}")


def test_eq4_is_inverse_sqrt_scale_with_B_AB_signs_flipped():
    x, _, g2 = _table8()
    full = fit_rsm(x, g2, "ABC", transform="inv_sqrt").coefficients()
    # Eq. (4): 0.5 - 0.14A - 0.085B + 0.071AB + 0.033B^2 ; Table 8's coding gives +B, -AB
    for t, v, sign in [("Intercept", "0.5", 1), ("A", "-0.14", 1), ("B", "-0.085", -1),
                       ("AB", "0.071", -1), ("B2", "0.033", 1)]:
        _check(sign * full[t]["estimate"], v, f"Eq.4 {t}")
    red = reduce_model(x, g2, "ABC", "inv_sqrt", alpha=0.06, method="oneshot")
    assert red.terms == ["A", "B", "AB", "B2"]


def test_paper_optimum():
    x, g1, g2 = _table8()
    models = {"G1": fit_rsm(x, g1, "ABC"), "G2": fit_rsm(x, g2, "ABC", transform="inv_sqrt")}
    bounds = list(RANGES.values())
    preds = {r: (lambda m: lambda xn: m.predict(natural_to_coded(xn, bounds)))(m) for r, m in models.items()}
    goals = {"G1": Goal.parse("min", observed=g1), "G2": Goal.parse("min", observed=g2)}
    assert (goals["G1"].low, goals["G1"].high, goals["G2"].low, goals["G2"].high) == (2.63, 12.2, 1.28, 7.05)
    opt = optimize(preds, goals, bounds, names="ABC")
    assert opt["A"] == pytest.approx(117.5, abs=0.5)
    assert opt["B"] == pytest.approx(5.0, abs=1e-3) and opt["C"] == pytest.approx(10.0, abs=1e-3)
    assert opt["G1"] == pytest.approx(5.59, abs=0.03) and opt["G2"] == pytest.approx(2.85, abs=0.03)


# ----------------------------------------------------------------- synthetic, known answer
def _synthetic(seed=1, sigma=0.1, center=5):
    """k = 4 BBD (24 + 5 runs); D is inert."""
    x = box_behnken(4, center)
    names = ["A", "B", "C", "D"]
    terms = quadratic_terms(names)
    true = dict(zip(["Intercept"] + terms, np.zeros(len(terms) + 1)))
    true.update(Intercept=10.0, A=2.0, B=-1.5, C=0.8, AB=0.7, BC=-0.5, A2=1.2, C2=-0.9)
    beta = np.array([true[t] for t in ["Intercept"] + terms])
    y = term_matrix(x, names, terms) @ beta + np.random.default_rng(seed).normal(0, sigma, len(x))
    return x, y, names, true


def test_synthetic_coefficients_within_se_and_inert_factor():
    x, y, names, true = _synthetic(seed=1)
    m = fit_rsm(x, y, names)
    for t, c in m.coefficients().items():
        assert abs(c["estimate"] - true[t]) <= 3.5 * c["se"], t
    assert m.anova["D"]["p"] > 0.05
    assert m.anova["A"]["p"] < 1e-6 and m.anova["C2"]["p"] < 1e-6


def test_synthetic_calibration_over_many_noise_draws():
    """Over 100 noise draws: t-based 95% intervals cover ~95%, the inert D is 'significant'
    ~5% of the time, backward elimination always keeps the true terms and mostly drops D."""
    from scipy import stats
    tcrit = stats.t.ppf(0.975, 29 - 15)
    cover, false_d, no_d = [], [], []
    for seed in range(100):
        x, y, names, true = _synthetic(seed=seed)
        m = fit_rsm(x, y, names)
        cover += [abs(c["estimate"] - true[t]) <= tcrit * c["se"] for t, c in m.coefficients().items()]
        false_d.append(m.anova["D"]["p"] < 0.05)
        red = reduce_model(x, y, names, alpha=0.05).terms
        assert {"A", "B", "C", "AB", "BC", "A2", "C2"} <= set(red)
        no_d.append(not any("D" in t for t in red))
    assert 0.93 <= np.mean(cover) <= 0.97          # 1500 intervals, sd ~0.006
    assert np.mean(false_d) <= 0.12                # expected 0.05, sd ~0.022
    assert np.mean(no_d) >= 0.6                    # 5 D terms tested -> some false keeps


def test_gradient_is_the_analytic_one_and_its_se_the_shifted_fits():
    """RSMModel.gradient: at any point the fitted surface's derivative (the true one on noise-free
    data, to rounding); its se equals the linear coefficients' se of the same data refitted in
    coordinates centred at that point (OLS is equivariant: the full quadratic in x - x0 has the
    gradient at x0 as its linear terms), and at the centre it is the linear coefficients."""
    x, y, names, true = _synthetic(seed=1, sigma=0.0)
    m = fit_rsm(x, y, names)
    x0 = np.array([0.3, -0.6, 0.9, 0.1])
    g, _ = m.gradient(x0)
    i = {f: n for n, f in enumerate(names)}
    want = np.zeros(len(names))
    for t, b in true.items():
        if t == "Intercept" or b == 0:
            continue
        parts = [i[c] for c in t if c in i]
        if t.endswith("2"):
            want[parts[0]] += 2 * b * x0[parts[0]]
        elif len(parts) == 2:
            want[parts[0]] += b * x0[parts[1]]
            want[parts[1]] += b * x0[parts[0]]
        else:
            want[parts[0]] += b
    np.testing.assert_allclose(g, want, rtol=0, atol=1e-9)
    x, y, names, _ = _synthetic(seed=2)
    m = fit_rsm(x, y, names)
    g, se = m.gradient(x0)
    shifted = fit_rsm(x - x0, y, names).coefficients()
    np.testing.assert_allclose(g, [shifted[f]["estimate"] for f in names], rtol=1e-9)
    np.testing.assert_allclose(se, [shifted[f]["se"] for f in names], rtol=1e-9)
    g0, se0 = m.gradient(np.zeros(len(names)))
    np.testing.assert_allclose(g0, m.coef[1:1 + len(names)], rtol=1e-12)
    np.testing.assert_allclose(se0, m.se[1:1 + len(names)], rtol=1e-12)
    with pytest.raises(ValueError, match="coded"):
        m.gradient([0.0, 0.0])


def test_anova_identities_press_and_statsmodels_agree():
    sm = pytest.importorskip("statsmodels.api")
    x, y, names, _ = _synthetic(seed=3, sigma=0.3)
    m = fit_rsm(x, y, names)
    a = m.anova
    assert a["model"]["ss"] + a["residual"]["ss"] == pytest.approx(a["total"]["ss"])
    assert a["lack_of_fit"]["ss"] + a["pure_error"]["ss"] == pytest.approx(a["residual"]["ss"])
    assert a["pure_error"]["df"] == 4 and a["lack_of_fit"]["df"] == a["residual"]["df"] - 4
    X = term_matrix(x, names, m.terms)
    ols = sm.OLS(y, X).fit()
    assert np.allclose(ols.params, m.coef) and np.allclose(ols.bse, m.se)
    assert ols.rsquared == pytest.approx(m.r2) and ols.rsquared_adj == pytest.approx(m.adj_r2)
    press = sum((y[i] - X[i] @ np.linalg.lstsq(np.delete(X, i, 0), np.delete(y, i), rcond=None)[0]) ** 2
                for i in range(len(y)))
    assert m.pred_r2 == pytest.approx(1 - press / a["total"]["ss"])
    seq = fit_rsm(x, y, names, ss_type="sequential").anova
    assert sum(seq[t]["ss"] for t in m.terms) == pytest.approx(a["model"]["ss"])
    for t in m.terms[:10]:  # linear and interaction columns are orthogonal in a BBD
        assert seq[t]["ss"] == pytest.approx(a[t]["ss"])


def test_transforms_back_transform_and_boxcox():
    x = box_behnken(3, 5)
    eta = 0.5 - 0.14 * x[:, 0] + 0.08 * x[:, 1] - 0.07 * x[:, 0] * x[:, 1] + 0.03 * x[:, 1] ** 2
    y = eta ** -2.0
    m = fit_rsm(x, y, "ABC", transform="inv_sqrt")
    assert m.r2 == pytest.approx(1.0) and np.allclose(m.predict(x), y)
    assert m.coefficients()["AB"]["estimate"] == pytest.approx(-0.07)
    noise = np.random.default_rng(0).normal(0, 0.02, len(x))
    ylog = np.exp(1.0 + 0.8 * x[:, 0] - 0.5 * x[:, 1] + 0.3 * x[:, 0] ** 2 + noise)
    assert fit_rsm(x, ylog, "ABC", transform="auto").transform.name == "log"
    ylin = 20 + 3 * x[:, 0] - 2 * x[:, 1] + x[:, 2] ** 2 + noise * 10
    tr, info = boxcox_choice(ylin, term_matrix(x, "ABC", TERMS))
    assert tr.name == "none" and info["ci"][0] <= 1 <= info["ci"][1]


# ----------------------------------------------------------------- input and CLI
def _write_natural(path, rows=None):
    x, g1, g2 = _table8()
    nat = coded_to_natural(x, list(RANGES.values()))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "A", "B", "C", "G1", "G2"])
        for i, (r, a, b) in enumerate(zip(nat, g1, g2), start=1):
            w.writerow([i, *(f"{float(v):g}" for v in r), a, b])
    return path


def _mutate(path, row, col, value):
    lines = list(csv.reader(open(path)))
    lines[row][lines[0].index(col)] = value
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(lines)


@pytest.mark.parametrize("row,col,value,msg", [
    (3, "B", "abc", "row 3, column 'B'"),
    (5, "G2", "", "row 5, column 'G2'"),
    (7, "A", "160", "row 7, column 'A': 160 outside range"),
])
def test_malformed_csv_names_row_and_column(tmp_path, row, col, value, msg):
    p = _write_natural(tmp_path / "d.csv")
    _mutate(p, row, col, value)
    with pytest.raises(ValueError, match=msg):
        load_design_csv(p, "ABC", ["G1", "G2"], RANGES)


def test_missing_column_and_too_few_runs(tmp_path):
    p = _write_natural(tmp_path / "d.csv")
    with pytest.raises(ValueError, match="column 'G3' missing"):
        load_design_csv(p, "ABC", ["G1", "G3"], RANGES)
    x, g1, _ = _table8()
    with pytest.raises(ValueError, match="9 runs but the model has 10 coefficients"):
        fit_rsm(x[:9], g1[:9], "ABC")


CLI = [sys.executable, "-m", "design.rsm"]
ARGS = ["--factors", "A,B,C", "--responses", "G1,G2", "--ranges", "A=70:150,B=1:5,C=0:10",
        "--goal", "G1=min,G2=min", "--transform", "G2=inv_sqrt"]


def test_cli_json(tmp_path):
    p = _write_natural(tmp_path / "d.csv")
    out = subprocess.run(CLI + [str(p)] + ARGS + ["--json"], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    res = json.loads(out.stdout)
    g1, g2 = res["models"]["G1"], res["models"]["G2"]
    assert g1["transform"] == "none" and g2["transform"] == "inv_sqrt"
    assert g1["r2"] == pytest.approx(0.9942, abs=5e-5) and g2["r2"] == pytest.approx(0.9760, abs=5e-5)
    assert set(TERMS) <= set(g1["anova"]) and {"lack_of_fit", "pure_error", "residual", "total"} <= set(g1["anova"])
    assert g1["anova"]["A"]["ss"] == pytest.approx(70.39, abs=0.005)
    assert g1["coefficients"]["A"]["estimate"] == pytest.approx(-2.966, abs=1e-3)
    o = res["optimum"]
    assert o["A"] == pytest.approx(117.5, abs=0.5) and o["B"] == pytest.approx(5, abs=1e-3)
    assert o["G1"] == pytest.approx(5.59, abs=0.03) and o["G2"] == pytest.approx(2.85, abs=0.03)
    assert 0 < o["desirability"] <= 1


def test_cli_bad_input_exits_nonzero(tmp_path):
    p = _write_natural(tmp_path / "d.csv")
    _mutate(p, 4, "C", "x1")
    out = subprocess.run(CLI + [str(p)] + ARGS, capture_output=True, text=True, cwd=ROOT)
    assert out.returncode != 0 and "row 4, column 'C'" in out.stderr


# ---------------------------------------------------------------- bootstrap of the optimum
_BF = ["A", "B"]
_BB = [(-1.0, 1.0), (-1.0, 1.0)]


def _boot_design():
    g = np.linspace(-1, 1, 3)
    return np.array([[a, b] for a in g for b in g for _ in range(3)])  # 3^2 factorial, 3 replicates


def _boot_truth(x):
    # minimum where 4 (a - 0.2) + 0.5 b = 0 and 6 (b + 0.1) + 0.5 a = 0
    return 5 + 2 * (x[:, 0] - 0.2) ** 2 + 3 * (x[:, 1] + 0.1) ** 2 + 0.5 * x[:, 0] * x[:, 1]


def test_bootstrap_optimum_noise_free_is_the_fit_and_the_analytic_minimum():
    from design.rsm import bootstrap_optimum
    x = _boot_design()
    m = fit_rsm(x, _boot_truth(x), _BF)
    goals = {"y": Goal("min", 0.0, 20.0)}
    bo = bootstrap_optimum({"y": m}, x, goals, _BB, _BF, n_boot=5, seed=0, grid=11, starts=2)
    a, b = np.linalg.solve([[4.0, 0.5], [0.5, 6.0]], [0.8, -0.6])
    assert abs(bo["base"]["A"] - a) < 1e-4 and abs(bo["base"]["B"] - b) < 1e-4
    # zero residuals: every draw refits the same surface
    assert np.max(bo["distance"]) < 1e-6
    assert bo["optima"].shape == (5, 2) and bo["desirability"].shape == (5,)


def test_bootstrap_optimum_spread_matches_fresh_campaigns():
    """The bootstrap's spread of the optimum, averaged over 4 campaigns, is within 30 % of the
    spread over 80 campaigns re-run with fresh noise (sigma 0.5): a bootstrap that did not
    resample (spread 0) or doubled the residuals (spread x2) fails."""
    from design.rsm import bootstrap_optimum
    x = _boot_design()
    goals = {"y": Goal("min", 0.0, 20.0)}
    rng = np.random.default_rng(1)
    fresh = []
    for _ in range(80):
        m = fit_rsm(x, _boot_truth(x) + rng.normal(0, 0.5, len(x)), _BF)
        o = optimize({"y": lambda xn, m=m: m.predict(xn)}, goals, _BB, names=_BF, grid=11, starts=2)
        fresh.append([o["A"], o["B"]])
    sd_fresh = np.std(fresh, axis=0)
    sds = []
    for s in range(4):
        m = fit_rsm(x, _boot_truth(x) + rng.normal(0, 0.5, len(x)), _BF)
        bo = bootstrap_optimum({"y": m}, x, goals, _BB, _BF, n_boot=60, seed=s, grid=11, starts=2)
        sds.append(np.std(bo["optima"], axis=0))
    ratio = np.mean(sds, axis=0) / sd_fresh
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


def test_bootstrap_optimum_seeded_and_checked():
    from design.rsm import bootstrap_optimum
    x = _boot_design()
    y = _boot_truth(x) + np.random.default_rng(3).normal(0, 0.5, len(x))
    m = fit_rsm(x, y, _BF)
    goals = {"y": Goal("min", 0.0, 20.0)}
    one = bootstrap_optimum({"y": m}, x, goals, _BB, _BF, n_boot=4, seed=7, grid=7, starts=1)
    two = bootstrap_optimum({"y": m}, x, goals, _BB, _BF, n_boot=4, seed=7, grid=7, starts=1)
    np.testing.assert_array_equal(one["optima"], two["optima"])
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_optimum({"y": m}, x, goals, _BB, _BF, n_boot=0)
    with pytest.raises(ValueError, match="runs"):
        bootstrap_optimum({"y": m}, x[:-1], goals, _BB, _BF, n_boot=1)


def test_bootstrap_summary_quantiles_bounds_and_points():
    from design.rsm import bootstrap_summary
    bounds = [(0.0, 10.0), (1.0, 5.0)]
    opt = np.array([[0.0, 5.0], [5.0, 5.0], [10.0, 3.0], [5.0, 1.0]])
    base = {"A": 5.0, "B": 5.0, "desirability": 0.8}
    dist = np.linalg.norm(np.array([[-1, 1], [0, 1], [1, 0], [0, -1]]) - np.array([0, 1]), axis=1)
    bo = {"n_boot": 4, "seed": 0, "optima": opt, "desirability": np.array([0.7, 0.8, 0.9, 1.0]),
          "base": base, "distance": dist}
    s = bootstrap_summary(bo, bounds, ["A", "B"], {"corner": [10.0, 1.0]})
    assert s["factors"]["A"]["at_low"] == 0.25 and s["factors"]["A"]["at_high"] == 0.25
    assert s["factors"]["B"]["at_high"] == 0.5 and s["factors"]["B"]["at_low"] == 0.25
    assert s["factors"]["A"]["median"] == 5.0 and s["desirability"]["median"] == pytest.approx(0.85)
    # (10, 1) is (1, -1) coded, sqrt(5) from the base (0, 1); no draw is that far
    assert s["points"]["corner"]["distance"] == pytest.approx(np.sqrt(5.0))
    assert s["points"]["corner"]["share_as_far"] == 0.0
    json.dumps(s, allow_nan=False)

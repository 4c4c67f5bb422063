"""Stated measurement uncertainty (<output>_sd columns): parsing, the noise model, and the verdict.

A dataset without replicates, as papers publish them, with heteroscedastic stated standard
deviations. Drawn from the baseline itself with those deviations, the verdict must be ``none``;
with every stated deviation 10 x too small it must be ``unexplained``, and the report must say
that the misfit has no pattern and is about 10 x the stated noise.
"""
import json

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxdem.discrepancy import Baseline, baseline_law, discrepancy, format_csv, parse_rows, simulate, to_json  # noqa: E402
from jaxdem.discrepancy.analysis import lack_of_fit, measurement_noise  # noqa: E402
from jaxdem.discrepancy.data import DataError  # noqa: E402
from jaxdem.discrepancy.report import markdown  # noqa: E402

HEAD = "experiment,radius_m,density_kg_m3,youngs_Pa,poisson,target,speed_m_s,angle_deg,normal_restitution"
ROW = "impact,0.0045,1028,4.66e6,0.35,wall,{v},0,{e}"


@pytest.mark.parametrize("sd,line,col", [
    (["0.02", "-0.01"], 3, "normal_restitution_sd"),
    (["0.02", "0"], 3, "normal_restitution_sd"),
    (["abc", "0.02"], 2, "normal_restitution_sd"),
    (["0.02", "nan"], 3, "normal_restitution_sd"),
    (["0.02", ""], 3, "normal_restitution_sd"),  # stated for some values only
])
def test_malformed_uncertainty_cells_name_line_and_column(sd, line, col):
    text = HEAD + ",normal_restitution_sd\n" + "\n".join(
        ROW.format(v=v, e=0.6) + "," + s for v, s in zip((1, 2), sd)) + "\n"
    with pytest.raises(DataError) as err:
        parse_rows(text, "u.csv")
    assert f"line {line}" in str(err.value) and repr(col) in str(err.value), str(err.value)


def test_uncertainty_without_a_value_and_of_another_kind_are_rejected():
    text = HEAD + ",rebound_angle_deg,rebound_angle_deg_sd\n" + ROW.format(v=1, e=0.6) + ",,1.0\n"
    with pytest.raises(DataError, match=r"line 2, column 'rebound_angle_deg_sd': an uncertainty for an unmeasured"):
        parse_rows(text)
    text = HEAD + ",G1_pct_sd\n" + ROW.format(v=1, e=0.6) + ",1.0\n"
    with pytest.raises(DataError, match=r"line 2, column 'G1_pct_sd': not a column of experiment 'impact'"):
        parse_rows(text)


def test_stated_noise_weights_replicates_by_inverse_variance():
    # two replicates at condition 0 with sd 0.01 and 0.03, one value at condition 1
    text = HEAD + ",normal_restitution_sd\n" + "\n".join(
        [ROW.format(v=1, e=0.60) + ",0.01", ROW.format(v=1, e=0.70) + ",0.03", ROW.format(v=2, e=0.5) + ",0.02"]) + "\n"
    ds = parse_rows(text)["impact"]
    noise = measurement_noise(ds)
    assert noise.model == ("stated",) and noise.overall == "stated" and not noise.assumed
    w = np.array([1 / 0.01 ** 2, 1 / 0.03 ** 2])
    mean = (0.6 * w[0] + 0.7 * w[1]) / w.sum()
    assert noise.ybar[0, 0] == pytest.approx(mean, rel=1e-14)
    # sigma_go / sqrt(n_go) is the standard error of the weighted mean
    assert noise.cell_sigma[0, 0] / np.sqrt(2) == pytest.approx(w.sum() ** -0.5, rel=1e-14)
    assert noise.cell_sigma[1, 0] == pytest.approx(0.02, rel=1e-14)
    assert noise.within[0] == pytest.approx(((0.6 - mean) / 0.01) ** 2 + ((0.7 - mean) / 0.03) ** 2, rel=1e-12)
    assert noise.replicate_sigma[0] == pytest.approx(np.std([0.6, 0.7], ddof=1), rel=1e-12)
    # known noise: the lack of fit is a chi-square test (chi2 = 30 on 2 dof)
    assert lack_of_fit(30.0, 2, 0, noise)[1] == pytest.approx(np.exp(-15.0), rel=1e-9)
    # no _sd column and no replicates: assumed
    plain = parse_rows(HEAD + "\n" + ROW.format(v=1, e=0.6) + "\n" + ROW.format(v=2, e=0.5) + "\n")["impact"]
    assert measurement_noise(plain).overall == "assumed"


M = dict(radius_m=4.5e-3, density_kg_m3=1028.0, youngs_Pa=4.66e6, poisson=0.35, target="wall")
CONDS = [dict(experiment="impact", speed_m_s=float(v), angle_deg=float(a), **M)
         for v in np.geomspace(0.2, 4.0, 8) for a in (10.0, 40.0)]
OUT = ("normal_restitution", "tangential_restitution")
CANDIDATES = ["thornton_plastic", "kuwabara_kono", "microslip"]
_cache = {}


def analysed(scale, candidates=tuple(CANDIDATES)):
    """Baseline data (e = 0.7, mu = 0.3), one value per condition, stated sd x ``scale``; the
    workflow tries ``candidates``."""
    if (scale, candidates) not in _cache:
        design = parse_rows(format_csv([dict(c, normal_restitution=0.5) for c in CONDS]))["impact"]
        truth = simulate(design, baseline_law(), dict(restitution=0.7, friction=0.3, rolling_friction=0.0), OUT)
        g = np.arange(len(CONDS))
        sd = np.stack([np.where(g % 2, 0.01, 0.02), np.where(g % 3, 0.015, 0.03)], axis=1)
        y = truth + sd * np.random.default_rng(5).standard_normal(truth.shape)
        rows = [dict(c, normal_restitution=float(y[i, 0]), normal_restitution_sd=float(sd[i, 0] * scale),
                     tangential_restitution=float(y[i, 1]), tangential_restitution_sd=float(sd[i, 1] * scale))
                for i, c in enumerate(CONDS)]
        res = discrepancy(parse_rows(format_csv(rows))["impact"], Baseline(), candidates=list(candidates))
        _cache[scale, candidates] = (res, to_json(res))
    return _cache[scale, candidates]


@pytest.mark.slow  # 63 s
def test_honest_stated_uncertainties_give_none():
    res, js = analysed(1.0)
    assert js["noise_model"] == "stated" and js["noise_model_by_output"] == {o: "stated" for o in OUT}
    assert js["verdict"] == "none", [(c["name"], c["delta_ic_vs_baseline"], c["p_wilcoxon_vs_baseline"])
                                     for c in js["candidates"]]
    assert js["baseline"]["p_lack_of_fit"] >= 0.01 and 0.5 < js["baseline"]["residual_scatter"] < 1.5
    assert abs(js["params"]["restitution"] / 0.7 - 1) < 0.02
    assert "within the stated uncertainties" in js["reason"]
    json.dumps(js, allow_nan=False)  # strict JSON


@pytest.mark.parametrize("candidates", [(), pytest.param(tuple(CANDIDATES), marks=pytest.mark.slow)])
def test_uncertainties_ten_times_too_small_are_unexplained_and_the_report_says_why(candidates):
    """Default suite: the baseline alone (no candidate can remove the misfit then, so this checks
    the noise model and the reason); -m slow: with the three candidates, none of which may."""
    _, honest = analysed(1.0, candidates)
    res, js = analysed(0.1, candidates)
    assert js["verdict"] == "unexplained" and js["cause"] is None
    assert len(js["candidates"]) == len(candidates)
    # the same data: the fitted values do not depend on a common scale of the uncertainties
    assert js["params"]["restitution"] == pytest.approx(honest["params"]["restitution"], rel=1e-6)
    ratio = js["baseline"]["residual_scatter"]
    assert ratio == pytest.approx(10 * honest["baseline"]["residual_scatter"], rel=1e-4)
    assert "no trend" in js["reason"] and "stated uncertainties are too small" in js["reason"]
    assert f"{ratio:.2g}" in js["reason"]
    text = markdown(res, [])
    assert "Noise model: **stated**" in text and "stated uncertainties are too small" in text
    assert "Verdict: **unexplained**" in text
    json.dumps(js, allow_nan=False)

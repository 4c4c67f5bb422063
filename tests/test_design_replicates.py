import numpy as np
import pytest
from scipy.stats import f_oneway

from design.replicates import reliability


def test_f_and_p_equal_scipy_one_way_anova_unbalanced():
    rng = np.random.default_rng(3)
    groups = [list(rng.normal(m, 1.0, size=n)) for m, n in zip([0, 1, 0.5, 2, -1], [3, 2, 4, 3, 2])]
    r = reliability(groups)
    ref = f_oneway(*groups)
    assert r["F"] == pytest.approx(ref.statistic, rel=1e-12)
    assert r["p"] == pytest.approx(ref.pvalue, rel=1e-10)
    assert r["designs"] == 5 and r["runs"] == 14


def test_icc_recovers_known_variance_share():
    # design sd 1, replicate sd 2: ICC = 1 / (1 + 4) = 0.2; R_3 = 0.6 / 1.4; ceiling its root
    rng = np.random.default_rng(0)
    mu = rng.normal(0.0, 1.0, size=4000)
    groups = [list(m + rng.normal(0.0, 2.0, size=3)) for m in mu]
    r = reliability(groups)
    assert r["icc"] == pytest.approx(0.2, abs=0.015)
    assert r["reliability_of_mean"] == pytest.approx(0.6 / 1.4, abs=0.02)
    assert r["ceiling"] == pytest.approx(np.sqrt(0.6 / 1.4), abs=0.02)
    assert r["sd_within"] == pytest.approx(2.0, rel=0.02)
    assert r["sd_between"] == pytest.approx(1.0, rel=0.05)
    # split-half: Spearman of two replicates ~ (6/pi) asin(ICC / 2) for normal data
    assert r["split_half_rho"] == pytest.approx(6 / np.pi * np.arcsin(0.1), abs=0.03)


def test_pure_replicate_noise_gives_no_design_share():
    rng = np.random.default_rng(1)
    groups = [list(rng.normal(5.0, 1.0, size=3)) for _ in range(3000)]
    r = reliability(groups)
    assert r["icc"] < 0.03 and r["ceiling"] < 0.25
    assert abs(r["split_half_rho"]) < 0.05
    assert r["p"] > 0.01


def test_noise_free_replicates_track_perfectly():
    groups = [[m, m, m] for m in (1.0, 2.0, 4.0, 3.0)]
    r = reliability(groups)
    assert r["icc"] == 1.0 and r["ceiling"] == 1.0 and r["split_half_rho"] == 1.0
    assert r["F"] is None and r["p"] is None


def test_needs_two_replicated_designs():
    with pytest.raises(ValueError, match="at least 2 designs"):
        reliability([[1.0, 2.0], [3.0]])


def test_device_records_grouped_by_design_in_plan_order():
    from jaxdem.device.window import replicate_reliability
    # G1 = plan index exactly (plans listed out of order): plan order is what the split-half pairs,
    # so every pair of plans orders the designs identically only if G1 also carries the design
    runs = []
    for i, a in enumerate((70.0, 90.0, 110.0, 130.0)):
        for plan in (2, 0, 1):
            runs.append({"design": {"speed_rpm": a, "gap_mm": 3.0, "angle_deg": 5.0, "plan": plan},
                         "G1": 10.0 * i + 0.1 * plan, "G2": 1.0 + 0.5 * plan})
    runs.append({"design": {"speed_rpm": 150.0, "gap_mm": 3.0, "angle_deg": 5.0, "plan": 0}, "G1": 99.0, "G2": 9.0})
    rel = replicate_reliability(runs)
    assert rel["G1"]["designs"] == 4 and rel["G1"]["runs"] == 12  # the single-plan design is left out
    assert rel["G1"]["split_half_rho"] == 1.0 and rel["G1"]["icc"] > 0.99
    # G2 depends on the plan only: no design share
    assert rel["G2"]["icc"] == 0.0 and rel["G2"]["ceiling"] == 0.0

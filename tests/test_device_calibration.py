"""Calibration of F0 and D from centre run records: constructed records with a known answer."""
import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import pytest

from jaxdem.device import calibration
from jaxdem.errors import ConfigError


def record(plan, load_sums, drain=0.01068, g1=5.0, speed=110.0):
    n = len(load_sums)
    u = np.random.default_rng(plan).uniform(size=n)
    return {"name": f"p{plan}", "design": {"speed_rpm": speed, "gap_mm": 3.0, "angle_deg": 5.0, "plan": plan,
                                           "pulp_drain_m": drain},
            "G1_product": g1, "G2_product": 0.0,
            "seed_loads": {"scale_N": 5.0, "modulus": 4.0, "load_sum_N_m": list(map(float, load_sums)),
                           "mass_kg": [1e-3] * n, "fed": [True] * (n - 1) + [False], "outlet": [False] * n,
                           "u": u.tolist()}}


def test_paper_targets_are_table8_centre_runs():
    t = calibration.paper_targets()
    assert t["runs"] == 5 and t["G1"] == pytest.approx(4.97, abs=0.005) and t["G2"] == pytest.approx(3.92, abs=0.005)
    assert t["table5_G1"] == pytest.approx(3.90)


def test_scratch_scale_recovers_the_scale_that_made_the_target():
    """Three plans of 60 seeds with log-normal load sums; the target is their mean smooth G2 at
    F0 = 1.3 N (the unfed seed excluded), so the calibration must return 1.3 N to 1e-8."""
    from jaxdem.device.outcomes import g2_at_scale
    rng = np.random.default_rng(0)
    runs = [record(k, np.exp(rng.normal(-1.0, 2.0, 60))) for k in range(3)]
    loads = [calibration._loads(r)[0] for r in runs]
    target = float(np.mean([g2_at_scale(L, 1.3)["G2_smooth"] for L in loads]))
    assert 1.0 < target < 50.0
    res = calibration.scratch_scale(runs, target, tol=1e-12)
    assert res["value"] == pytest.approx(1.3, rel=1e-8)
    assert len(res["per_plan"]) == 3 and res["se"] > 0
    assert np.mean(res["G2_smooth_per_plan"]) == pytest.approx(target, abs=1e-10)
    assert res["iterations"][-1]["method"] == "converged"
    with pytest.raises(ConfigError, match="seed_loads"):
        calibration.scratch_scale([{"name": "old", "design": runs[0]["design"]}], target)


def test_drain_depth_secant_from_two_levels():
    """Hard G1 linear in D (G1 = 60 - 5000 D, plan noise +-1): the secant from the two levels
    gives the D of the target exactly."""
    recs = [record(k, [1.0] * 3, drain=d, g1=60.0 - 5000.0 * d + e)
            for d in (0.00712, 0.01068) for k, e in enumerate((-1.0, 0.0, 1.0))]
    recs.append(record(9, [1.0] * 3, drain=0.01068, g1=0.0, speed=150.0))  # not the centre: ignored
    res = calibration.drain_depth(recs, 4.97)
    assert res["value"] == pytest.approx((60.0 - 4.97) / 5000.0, rel=1e-12)
    assert res["current"] == 0.01068 and len(res["levels"]) == 2
    assert res["se"] == pytest.approx((1.0 / np.sqrt(3)) / 5000.0, rel=1e-9)
    with pytest.raises(ConfigError, match="two or more"):
        calibration.drain_depth(recs[:3], 4.97)


def test_the_adopted_model_is_the_committed_calibration():
    """``jaxdem/data/calibrated_model.json`` (the production defaults) is what ``adopt`` makes of
    the committed report's calibration: no value typed by hand, none left stale."""
    import json
    from pathlib import Path
    data = json.loads((Path(__file__).resolve().parents[1] / "experiments" / "results" / "device" /
                       "report_data.json").read_text())
    got = calibration.calibrated_model()
    # beta adopted from the report's drain-model calibration, or the fixed depth (0)
    exponent = (data.get("drain_model") or {}).get("calibration") if got.pulp_drain_exponent else None
    assert exponent is not None or got.pulp_drain_exponent == 0.0
    # the scratch measure and its scale from the report's scratch-measure study, or F0 of the peak force
    scratch = data.get("scratch_measures") if got.scratch_measure != "load_sum" else None
    assert scratch is not None or got.scratch_measure == "load_sum"
    want = calibration.adopt(data["calibration"], data["provisional_model"], exponent, scratch)
    for k in ("flesh_strength", "pulp_cohesion", "pulp_drain", "scratch_scale", "pulp_drain_exponent"):
        assert getattr(got, k) == pytest.approx(getattr(want, k), rel=1e-12), k
    assert got.scratch_measure == want.scratch_measure


def test_a_missing_or_bad_model_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        calibration.calibrated_model(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"flesh_strength": -1, "pulp_cohesion": 0, "pulp_drain": 0.01, "scratch_scale": 1, "source": {}}')
    with pytest.raises(ConfigError, match="flesh_strength"):
        calibration.calibrated_model(bad)
    bad.write_text('{"flesh_strength": 1, "pulp_cohesion": 0, "pulp_drain": 0.01, "scratch_scale": 1, "source": {}, '
                   '"pulp_drain_exponent": -1}')
    with pytest.raises(ConfigError, match="pulp_drain_exponent"):
        calibration.calibrated_model(bad)


def _speed_record(speed, plan, g1, beta=None, drain=0.01068, gap=3.0):
    d = {"speed_rpm": speed, "gap_mm": gap, "angle_deg": 5.0, "plan": plan, "pulp_drain_m": drain}
    if beta is not None:
        d["pulp_drain_exponent"] = beta
    return {"name": f"A{speed}_p{plan}_b{beta}", "design": d, "G1_product": g1}


def test_paper_speed_effect_is_table8s_A_contrast():
    """(2.63 + 4.80 + 3.59 + 3.05) / 4 - (7.55 + 12.20 + 9.37 + 8.68) / 4 = -5.9325 points (Table 8
    runs 1-8), and the pairs at equal (B, C) are the four differences."""
    p = calibration.paper_speed_effect()
    assert p["effect_pct"] == pytest.approx((2.63 + 4.80 + 3.59 + 3.05) / 4 - (7.55 + 12.20 + 9.37 + 8.68) / 4, abs=1e-12)
    # the full quadratic's ends: intercept -+ b_A + b_AA, their difference the contrast
    assert p["fit_G1_hi_pct"] - p["fit_G1_lo_pct"] == pytest.approx(p["effect_pct"], abs=1e-9)
    assert (p["fit_G1_lo_pct"], p["fit_G1_hi_pct"]) == (pytest.approx(9.451, abs=5e-4), pytest.approx(3.5185, abs=5e-4))
    assert sorted(p["pairs_pct"]) == pytest.approx(sorted([2.63 - 7.55, 4.80 - 12.20, 3.59 - 9.37, 3.05 - 8.68]), abs=1e-12)


def test_speed_effects_pair_by_plan_and_drop_what_does_not_belong():
    """A plan run at one end only, another gap, another drain depth and a record without G1 drop
    out; a record without an exponent counts as beta 0 (the fixed depth)."""
    recs = [_speed_record(70.0, 0, 3.0), _speed_record(150.0, 0, 8.0),  # beta 0 (no key)
            _speed_record(70.0, 1, 1.0, 0.0), _speed_record(150.0, 1, 9.0, 0.0),
            _speed_record(70.0, 2, 4.0),  # one end only
            _speed_record(150.0, 0, 50.0, gap=1.0), _speed_record(150.0, 0, 50.0, drain=0.014),
            dict(_speed_record(150.0, 3, None), G1_product=None), _speed_record(70.0, 3, 2.0),
            _speed_record(70.0, 0, 10.0, 1.0), _speed_record(150.0, 0, 4.0, 1.0)]
    e = calibration.speed_effects(recs, 0.01068)
    assert sorted(e) == [0.0, 1.0]
    assert e[0.0]["plans"] == [0, 1] and e[0.0]["effect"] == [5.0, 8.0]
    assert e[1.0] == {"plans": [0], "G1_lo": [10.0], "G1_hi": [4.0], "effect": [-6.0]}


def test_drain_exponent_secant_lands_on_the_root_of_a_linear_response():
    """Speed effect = 7 - 13 beta (+- a plan offset that cancels in the mean): the secant from
    beta 0 and 1 must give beta = (7 - target) / 13 exactly, with se from the plans' scatter."""
    target = calibration.paper_speed_effect()["effect_pct"]
    recs = []
    for beta in (0.0, 1.0):
        for plan, off in enumerate((-1.0, 0.0, 1.0)):
            recs += [_speed_record(70.0, plan, 5.0, beta), _speed_record(150.0, plan, 5.0 + 7.0 - 13.0 * beta + off, beta)]
    c = calibration.drain_exponent(recs, 0.01068)
    assert c["value"] == pytest.approx((7.0 - target) / 13.0, abs=1e-12)
    assert c["current"] == 1.0 and c["slope_pct_per_unit"] == pytest.approx(-13.0, abs=1e-12)
    assert c["se"] == pytest.approx(1.0 / np.sqrt(3) / 13.0, rel=1e-12)
    with pytest.raises(ConfigError, match="two or more drain exponents"):
        calibration.drain_exponent([r for r in recs if r["design"]["pulp_drain_exponent"] == 0.0], 0.01068)


def _measured_record(plan, speed, abrasion, impact, gap=3.0, angle=5.0):
    r = record(plan, np.full(len(abrasion), 1.0), speed=speed)
    r["design"].update(gap_mm=gap, angle_deg=angle)
    r["seed_loads"].update(abrasion_J=list(map(float, abrasion)), impact_J=list(map(float, impact)))
    return r


def test_scratch_scale_on_an_energy_measure_and_a_record_without_it():
    """On the abrasion measure P = 1 - exp(-W / W0): one fed seed of W = 2e-3 J (and an unfed one)
    at target 10 % gives W0 = -W / ln(0.9) to 1e-9; a record without abrasion_J is a ConfigError
    naming the missing list."""
    from jaxdem.device.damage import ABRASION
    r = _measured_record(0, 110.0, [2e-3, 5e-3], [0.0, 0.0])
    res = calibration.scratch_scale([r], 10.0, measure=ABRASION, tol=1e-12)
    assert res["value"] == pytest.approx(-2e-3 / np.log(0.9), rel=1e-9) and res["measure"] == "abrasion"
    assert res["parameter"] == "scratch_scale_J"
    with pytest.raises(ConfigError, match="seed_loads.abrasion_J"):
        calibration.scratch_scale([record(0, [1.0, 2.0])], 10.0, measure=ABRASION)


def test_scratch_scale_refuses_a_target_above_the_loaded_share():
    """Two fed seeds of equal mass, one loaded: no scale scratches more than 50 % of the mass, so a
    55 % target is a ConfigError naming the measure, the 50 % ceiling and the plan; 45 % calibrates."""
    from jaxdem.device.damage import ABRASION
    r = record(3, np.full(3, 1.0))
    r["seed_loads"].update(abrasion_J=[2e-3, 0.0, 0.0], fed=[True, True, False], mass_kg=[1.0, 1.0, 1.0])
    with pytest.raises(ConfigError, match=r"out of reach on abrasion.* 50 % \(plan 3\)"):
        calibration.scratch_scale([r], 55.0, measure=ABRASION)
    res = calibration.scratch_scale([r], 45.0, measure=ABRASION, tol=1e-12)
    assert res["value"] == pytest.approx(-2e-3 / np.log(1 - 0.9), rel=1e-9)


def test_paired_speed_effect_pairs_by_plan_on_the_measure():
    """Plans 0 and 1 at both speed ends (3 mm, 5 deg), plan 2 at 150 only, one run off the line:
    the effect is per plan G2(150) - G2(70) of the expected G2 at the given scale, exactly."""
    from jaxdem.device.damage import ABRASION
    s = 1e-3
    p = lambda w: 100 * -np.expm1(-w / s)  # one fed seed per record: G2 = 100 P
    runs = [_measured_record(0, 70.0, [1e-4, 0], [0, 0]), _measured_record(0, 150.0, [4e-4, 0], [0, 0]),
            _measured_record(1, 70.0, [2e-4, 0], [0, 0]), _measured_record(1, 150.0, [3e-4, 0], [0, 0]),
            _measured_record(2, 150.0, [9e-4, 0], [0, 0]), _measured_record(1, 70.0, [5e-3, 0], [0, 0], gap=5.0)]
    e = calibration.paired_speed_effect(runs, s, ABRASION)
    assert e["plans"] == [0, 1]
    np.testing.assert_allclose(e["effect"], [p(4e-4) - p(1e-4), p(3e-4) - p(2e-4)], rtol=1e-12)
    assert calibration.paired_speed_effect(runs[4:], s, ABRASION) is None


def test_paper_speed_effect_on_g2_is_table8s_A_contrast():
    """Table 8's A contrast on G2: (7.05 + 4.98 + 6.10 + 6.55 - 3.57 - 1.28 - 2.20 - 2.44) / 4 = 3.7975."""
    p = calibration.paper_speed_effect("G2")
    assert p["effect_pct"] == pytest.approx(3.7975, abs=1e-9)
    assert p["fit_G2_hi_pct"] - p["fit_G2_lo_pct"] == pytest.approx(p["effect_pct"], abs=1e-9)
    with pytest.raises(ConfigError, match="response"):
        calibration.paper_speed_effect("G3")

"""The device report is generated from the run records: the provisional strength is the measured
one closest to G1 = 5 %, the table's numbers are the records' means, sweeps obey the >= 3 plans rule."""
import json
import math

import numpy as np
import pytest

from jaxdem.device import report


def _rec(a, b, c, plan, s, g1, g2=3.0, v=0.01):
    return {"name": f"r{a}{b}{c}{plan}{s}", "config": "slice-closed",
            "design": {"speed_rpm": a, "gap_mm": b, "angle_deg": c, "plan": plan, "flesh_strength_Pa": s,
                       "time_s": 1.0},
            "G1_product": g1, "G1_outlet": None, "G2_product": g2, "G2_product_smooth": g2, "axial_speed_m_s": v,
            "juice_kg": {"flesh": 0.1}, "fed_kg": {"flesh": 0.2}, "bonds_total": 100,
            "series": {"time": [0.0, 1.0], "juice_flesh_kg": [0.0, 0.1], "broken_bonds": [0, 50]},
            "performance": {"wall_s": 300.0, "particle_steps_per_s": 4e5}}


RECS = [_rec(110, 3, 5, 0, 2e4, 12.0), _rec(110, 3, 5, 0, 5e3, 6.0), _rec(110, 3, 5, 1, 5e3, 4.0),
        _rec(110, 3, 5, 2, 5e3, 5.0), _rec(70, 3, 5, 0, 5e3, 9.0), _rec(150, 3, 5, 0, 5e3, 2.0)]


def test_sensitivity_and_check_runs_stay_out_of_the_scan():
    weak = dict(_rec(110, 3, 5, 0, 5e3, 40.0), name="jkr0")
    weak["design"] = dict(weak["design"], cohesion_scale=0.0)
    drum = dict(_rec(110, 3, 5, 0, 5e3, 30.0), name="drum", config="drum3")
    sec = report.sections(RECS + [weak])
    row = next(r for r in sec["scan"] if r["strength_Pa"] == 5e3)
    assert row["G1_product"]["mean"] == pytest.approx(5.0)
    assert sec["sensitivity"][0]["G1_product"] == 40.0 and sec["sensitivity"][0]["baseline_G1_product"] == 6.0
    assert report.provisional_strength(RECS + [weak, drum]) == 5e3


def test_provisional_strength_is_the_one_closest_to_five_percent():
    assert report.provisional_strength(RECS) == 5e3
    assert report.provisional_strength(RECS[:1]) == 2e4
    assert report.provisional_strength([]) is None


def test_table_numbers_come_from_the_records():
    sec = report.sections(RECS)
    row = next(r for r in sec["scan"] if r["strength_Pa"] == 5e3)
    assert row["G1_product"]["mean"] == pytest.approx(5.0) and row["G1_product"]["n"] == 3
    assert row["G1_product"]["sd"] == pytest.approx(np.std([6.0, 4.0, 5.0], ddof=1))
    text = report.markdown(RECS)
    assert "5.00 ± 1.00" in text and "Provisional" in text
    pc = report.paper_centre()
    assert np.mean(pc["table8_G1"]) == pytest.approx(4.972, abs=1e-9) and pc["prototype_G1"] == 3.77
    # speed sweep: change 2 - 9 = -7 against 2 sd sqrt(2) = 2.83 with 3 centre plans: resolved
    j = next(s for s in sec["sweeps"] if s["factor"] == "speed" and s["key"] == "G1")
    assert j["resolved"] and j["delta"] == pytest.approx(-7.0)
    json.dumps(sec, allow_nan=False)


def test_hole_pattern_comparison_is_paired_by_plan_and_judged_against_the_scatter():
    ax = dict(_rec(110, 3, 5, 1, 5e3, 4.5), name="ax", config="slice-axial")
    sec = report.sections(RECS + [ax])
    assert sec["holes"] == [dict(sec["holes"][0], plan=1, G1_product=4.5, baseline_G1_product=4.0)]
    assert report.provisional_strength(RECS + [ax]) == 5e3  # the check run stays out of the scan
    assert "within twice the scatter" in report.markdown(RECS + [ax])  # 0.5 against sd 1.0
    far = dict(ax, G1_product=40.0)
    assert "beyond twice the scatter" in report.markdown(RECS + [far])


def test_variants_group_by_model_and_the_readme_block_is_regenerated_in_place():
    t1 = lambda r: dict(r, design=dict(r["design"], time_s=1.0), feed={"max_lag_fraction": 0.004})
    pulp = t1(dict(_rec(110, 3, 5, 0, 5e3, 8.0), name="pulp"))
    pulp["design"] = dict(pulp["design"], pulp_cohesion=0.0)
    recs = [t1(r) for r in RECS] + [pulp]
    v = report.variants(recs)
    base = next(x for x in v if x["pulp_cohesion"] is None and x["strength_Pa"] == 5e3)
    assert base["plans"] == [0, 1, 2] and base["G1_product"][0] == pytest.approx(5.0)
    assert base["G1_product"][1] == pytest.approx(1.0) and base["feed_max_lag"] == 0.004
    assert next(x for x in v if x["pulp_cohesion"] == 0.0)["G1_product"] == (8.0, None)
    scan = {r["strength_Pa"]: r for r in report.sections(recs)["scan"]}
    assert scan[5e3]["plans"] == [0, 1, 2]  # the pulp run stays out of the scan
    doc = ("# title\n\ntext\n<!-- generated:device-variants -->\nold\n<!-- end:device-variants -->\n"
           "<!-- generated:device-calibration -->\nold\n<!-- end:device-calibration -->\ntail\n")
    once = report.render_readme(doc, recs)
    assert once == report.render_readme(once, recs) and "old" not in once and once.endswith("tail\n")
    assert "| slice-closed | Table 3 | none | - | 5e+03 | 3 | 5.00 ± 1.00 |" in once
    assert "Lowest centre G1 among the variants: 5.00 %" in once and "below 10 %" in once


def test_provisional_model_takes_the_pulp_variant_and_the_sweeps_follow_it():
    def pulp(r, drain=0.01068):
        return dict(r, name=r["name"] + "pulp", design=dict(r["design"], pulp_cohesion=0.0, pulp_drain_m=drain))
    base = [_rec(110, 3, 5, p, 5e3, 60.0 + p) for p in range(3)] + [_rec(70, 3, 5, 0, 5e3, 50.0)]
    drained = [pulp(_rec(110, 3, 5, p, 5e3, g)) for p, g in enumerate((6.0, 4.0, 5.5))]
    drained += [pulp(_rec(a, 3, 5, p, 5e3, g)) for a, g0 in ((70, 12.0), (150, 2.0)) for p, g in
                enumerate((g0, g0 + 0.5, g0 - 0.5))]
    shallow = [pulp(_rec(110, 3, 5, 0, 5e3, 30.0), drain=0.00356)]
    m = report.provisional_model(base + drained + shallow)
    assert (m["strength_Pa"], m["pulp_cohesion"], m["pulp_drain_m"], m["plans"]) == (5e3, 0.0, 0.01068, 3)
    assert m["G1_product_mean"] == pytest.approx((6.0 + 4.0 + 5.5) / 3) and m["models_measured"] == 3
    sec = report.sections(base + drained + shallow)
    j = next(s for s in sec["sweeps"] if s["factor"] == "speed" and s["key"] == "G1")
    assert j["delta"] == pytest.approx(2.0 - 12.0) and j["resolved"]  # the drained runs, not the base's 50 %
    assert "draining from 10.7 mm" in report.markdown(base + drained + shallow)
    pts = {(p["factor"], p["level"]): p for p in sec["sweep_points"]}
    assert pts[("speed", 70.0)]["G1"] == {"mean": pytest.approx(12.0), "sd": pytest.approx(0.5), "n": 3}
    assert pts[("gap", 1.0)]["G1"]["n"] == 0 and pts[("speed", 110.0)]["G1"]["n"] == 3
    t05 = dict(drained[0], name="short", design=dict(drained[0]["design"], time_s=0.5, plan=7))
    assert report.provisional_model([t05]) is None  # only 1 s runs of the production model count


def _pulp_rec(a, b, c, plan, g1, loads=None):
    r = _rec(a, b, c, plan, 5e3, g1)
    r = dict(r, name=f"{r['name']}pulp", design=dict(r["design"], pulp_cohesion=0.0, pulp_drain_m=0.01068))
    if loads is not None:
        n = len(loads)
        r["seed_loads"] = {"scale_N": 5.0, "modulus": 4.0, "load_sum_N_m": list(loads), "mass_kg": [1e-3] * n,
                           "fed": [True] * n, "outlet": [False] * n, "u": [0.5, 0.01][:n]}
    return r


def test_predictions_score_table8_points_and_judge_effects_against_the_centre_scatter():
    """Runs at Table 8 points with G1 = Table 8's + 1 (plans 0, 1: +0.5, +1.5) give RMSE 1 and
    Spearman 1 over the points run and the paper's own contrasts as effects; G2 is rescored at
    the calibrated F0 from the seed loads. With a centre sd of 1 the A effect (-5.93 on 8 point
    means of 2 plans: se 0.5) is resolved and of Table 8's sign; C (+-0.1) is unresolved."""
    rows = [t for t in report._table8_rows() if any(t["coded"])]
    recs = [_pulp_rec(110, 3, 5, p, g, loads=[0.0, 1e3]) for p, g in enumerate((4.0, 5.0, 6.0))]
    for t in rows:
        recs += [_pulp_rec(*t["design"], p, t["G1"] + e, loads=[0.0, 1e3]) for p, e in ((0, 0.5), (1, 1.5))]
    sec = report.sections(recs)
    cal = sec["calibration"]
    assert cal["scratch"] is not None  # three centre runs with seed loads
    pr = sec["predictions"]
    assert pr["points_run_G1"] == 12 and pr["rmse_G1"] == pytest.approx(1.0, rel=1e-12)
    assert pr["spearman_G1"] == pytest.approx(1.0)
    eff = {e["effect"]: e for e in pr["effects_G1"]}
    paper_a = np.mean([t["G1"] for t in rows if t["coded"][0] > 0]) - np.mean([t["G1"] for t in rows if t["coded"][0] < 0])
    assert eff["A"]["sim"] == pytest.approx(paper_a, abs=1e-9) and eff["A"]["paper"] == pytest.approx(paper_a, abs=1e-12)
    assert eff["A"]["se"] == pytest.approx(1.0 * np.sqrt(2 * (4 * 0.5) / 16), rel=1e-12)
    assert eff["A"]["verdict"] == "same sign as Table 8"
    assert abs(eff["C"]["sim"]) < 2 * eff["C"]["se"] and eff["C"]["verdict"] == "unresolved"
    # G2 at the calibrated F0 (mean expected G2 3.92 %: the loaded seed's P = 7.84 % > its draw
    # 0.01, the unloaded one never): half the mass scratched
    assert cal["scratch"]["G2_smooth_per_plan"][0] == pytest.approx(3.922, abs=1e-5)
    assert all(p["G2"][0] == pytest.approx(50.0) for p in pr["points"])
    md = report.markdown(recs)
    assert "## Predictions at Table 8's other 12 points" in md and "| 1 | 70 | 1 | 5 | 2 |" in md


def test_rsm_on_the_runs_recovers_a_known_quadratic_and_writes_the_optimum(tmp_path, monkeypatch):
    """Runs whose G1 and G2 are known quadratics of the coded factors at Table 8's 12 edge points
    (one plan) and the centre (3 plans, +-0.25 about the intercept: the least-squares fit is then
    the quadratic itself): the fitted coefficients equal the quadratic's to 1e-9; the optimum's
    desirability is no lower than at any point of a 21^3 grid; rsm_optimum.json is what the
    gradient optimiser reads as its reference. With a setting missing, nothing is fitted."""
    from design.desirability import Goal, desirability, overall
    from design.doe import natural_to_coded
    from design.optimise import RANGES, load_reference
    c1 = {"Intercept": 5.0, "A": 2.0, "B": -1.0, "C": 0.5, "A*B": 1.5, "A*C": 0.0, "B*C": -0.4,
          "A^2": -0.7, "B^2": 0.3, "C^2": 0.2}
    c2 = {"Intercept": 3.0, "A": -1.0, "B": 0.6, "C": 0.0, "A*B": 0.0, "A*C": 0.3, "B*C": 0.0,
          "A^2": 0.5, "B^2": 0.0, "C^2": 0.4}

    def quad(c, x):
        a, b, cc = np.asarray(x, float).T
        return (c["Intercept"] + c["A"] * a + c["B"] * b + c["C"] * cc + c["A*B"] * a * b + c["A*C"] * a * cc
                + c["B*C"] * b * cc + c["A^2"] * a ** 2 + c["B^2"] * b ** 2 + c["C^2"] * cc ** 2)
    recs = [dict(_pulp_rec(110, 3, 5, p, 5.0 + e, loads=[0.0, 1e3]), G2_test=3.0 + e)
            for p, e in enumerate((-0.25, 0.0, 0.25))]
    for t in report._table8_rows():
        if any(t["coded"]):
            x = [t["coded"]]
            recs.append(dict(_pulp_rec(*t["design"], 0, float(quad(c1, x)[0]), loads=[0.0, 1e3]),
                             G2_test=float(quad(c2, x)[0])))
    monkeypatch.setattr(report, "_g2_rescored", lambda r, scale, measure=None, smooth=False: r["G2_test"])
    sec = report.sections(recs)
    rs = sec["rsm"]
    assert rs["fitted"] and rs["runs"] == 15 and rs["centre_runs"] == 3 and rs["settings_run"] == 13
    names = {"A*B": "AB", "A*C": "AC", "B*C": "BC", "A^2": "A^2", "B^2": "B^2", "C^2": "C^2"}
    for k, c in (("G1", c1), ("G2", c2)):
        got = rs["models"][k]["coefficients"]
        for t, v in c.items():
            key = t if t in got else next(g for g in got if g.replace("*", "").replace("^", "") ==
                                          names.get(t, t).replace("*", "").replace("^", ""))
            assert got[key] == pytest.approx(v, abs=1e-9), (k, t)
        assert rs["models"][k]["df_pure_error"] == 2
    lo = {k: min(r[k] for r in rs["table"]) for k in ("G1", "G2")}
    hi = {k: max(r[k] for r in rs["table"]) for k in ("G1", "G2")}
    goals = {k: Goal("min", lo[k], hi[k]) for k in lo}
    rng = list(RANGES.values())
    axes = np.meshgrid(*[np.linspace(a, b, 21) for a, b in rng], indexing="ij")
    grid = np.stack([a.ravel() for a in axes], 1)
    cx = natural_to_coded(grid, rng)
    d_grid = overall([desirability(quad(c1, cx), goals["G1"]), desirability(quad(c2, cx), goals["G2"])], [1, 1])
    o = rs["optimum"]
    assert o["desirability"] >= d_grid.max() - 1e-12
    xo = natural_to_coded(np.array([[o["A"], o["B"], o["C"]]]), rng)
    assert o["G1"] == pytest.approx(float(quad(c1, xo)[0]), rel=1e-9)
    md = report.markdown(recs)
    assert "## The paper's response-surface method on jaxdem's runs" in md
    # a run at the prototype's setting (off Table 8) is scored against the surface and the prototype
    proto = dict(_pulp_rec(117.53, 5, 10, 0, 6.5, loads=[0.0, 1e3]), G2_test=2.0)
    chk = report.sections(recs + [proto])["rsm"]
    assert chk["runs"] == 15 and len(chk["checks"]) == 1
    c = chk["checks"][0]
    xp = natural_to_coded(np.array([[117.53, 5.0, 10.0]]), rng)
    assert c["G1"] == 6.5 and c["rsm_G1"] == pytest.approx(float(quad(c1, xp)[0]), rel=1e-9)
    assert c["prototype_G1"] == 5.71 and c["prototype_G2"] == 2.91
    assert "| 117.53 | 5 | 10 | 0 | 6.50 |" in report.markdown(recs + [proto])
    runs = tmp_path / "runs"
    runs.mkdir()
    for r in recs:
        (runs / f"{r['name']}.json").write_text(json.dumps(r))
    monkeypatch.setattr(report, "figures", lambda records, out_dir: {})
    report.write(runs, tmp_path)
    ref, src = load_reference(tmp_path / "rsm_optimum.json")
    assert ref == {f: pytest.approx(o[f], rel=1e-12) for f in "ABC"}
    # a setting without a run: nothing is fitted, the report says how far it is
    short = report.sections(recs[:-1])["rsm"]
    assert not short["fitted"] and short["settings_run"] == 12
    assert "Not fitted yet: 12 of Table 8's 13 settings" in report.markdown(recs[:-1])


def test_speed_bed_section_from_constructed_censuses():
    from jaxdem.device.report import speed_bed_section
    rs = 0.15

    def run(a, plan, counts, depth, seed_depth, vt_ratio, g1):
        omega = a * 2 * math.pi / 60
        snaps, bed = [], []
        for k, n in enumerate(counts):
            t = 0.5 + 0.25 * k
            snaps.append({"time_s": t, "flesh_within_10mm": n // 4})
            bed.append({"time_s": t, "flesh": {"count": n, "depth_p10_mm": depth - 2, "depth_p50_mm": depth,
                                               "depth_p90_mm": depth + 2, "above_axis_share": 0.25},
                        "seed": {"count": 100, "depth_p50_mm": seed_depth,
                                 "tangential_speed_p50_m_s": vt_ratio * omega * (rs - 1e-3 * seed_depth)}})
        snaps.insert(0, {"time_s": 0.25, "flesh_within_10mm": 0})  # before t_late: left out
        bed.insert(0, {"time_s": 0.25, "flesh": {"count": 999}, "seed": {"count": 0}})
        return {"design": {"speed_rpm": a, "plan": plan}, "outcomes": {"G1": g1}, "pulp_drain_m": 0.01,
                "snapshots": snaps, "bed": bed}

    doc = {"a": run(70.0, 0, [400, 200, 100], 40.0, 9.0, 1.0, 2.0), "b": run(70.0, 1, [400, 100, 20], 40.0, 9.0, 1.0, 4.0),
           "c": run(150.0, 0, [400, 300, 200], 20.0, 6.0, 0.5, 8.0)}
    sec = speed_bed_section(doc, rs)
    lo, hi = sec["rows"]
    assert lo["speed_rpm"] == 70.0 and lo["plans"] == [0, 1] and hi["plans"] == [0]
    # k = ln(n(0.5) / n(1.0)) / 0.5 per plan (ln 4 / 0.5, ln 20 / 0.5), then the mean over plans
    assert abs(lo["k_late"] - 0.5 * (math.log(4) + math.log(20)) / 0.5) < 1e-12
    assert abs(hi["k_late"] - math.log(2) / 0.5) < 1e-12
    assert lo["G1_mean"] == 3.0 and abs(lo["G1_sd"] - math.sqrt(2)) < 1e-12 and hi["G1_sd"] is None
    assert abs(lo["seed_ride_ratio"] - 1.0) < 1e-12 and abs(hi["seed_ride_ratio"] - 0.5) < 1e-12
    assert abs(lo["flesh_within_10mm_share"] - 0.25) < 1e-12 and lo["flesh_depth_p50_mm"] == 40.0
    assert abs(hi["froude"] - (150 * 2 * math.pi / 60) ** 2 * rs / 9.81) < 1e-12
    assert sec["pulp_drain_mm"] == 10.0
    assert speed_bed_section({"a": doc["a"]}, rs) is None  # one speed: nothing to compare


def test_speed_bed_verdict_needs_three_plans_and_two_standard_errors():
    from jaxdem.device.report import speed_bed_verdict
    lo = {"plans": [0, 1, 2], "k": 10.0, "k_sd": 1.5}
    hi = {"plans": [0, 1, 2], "k": 7.0, "k_sd": 1.5}  # se = sqrt(2 * 2.25 / 3) = 1.22; 2 se = 2.45 < 3
    assert speed_bed_verdict(lo, hi, "k") == "resolved"
    assert speed_bed_verdict(lo, dict(hi, k=8.0), "k") == "not resolved"  # 2 < 2.45
    assert speed_bed_verdict(lo, dict(hi, plans=[0, 1]), "k") == "not resolved (fewer than 3 plans)"


def test_drain_sensitivity_groups_by_depth_and_speed():
    from jaxdem.device.report import drain_lines, drain_sensitivity
    rec = lambda a, d, g1: {"design": {"speed_rpm": a, "pulp_drain_m": d}, "G1": g1}
    runs = [rec(70.0, 0.01068, 2.0), rec(70.0, 0.01068, 4.0), rec(150.0, 0.01068, 10.0),
            rec(70.0, 0.01424, 1.0), rec(150.0, 0.01424, 1.5), rec(150.0, None, 99.0)]
    rows = drain_sensitivity(runs)
    assert [(r["drain_mm"], r["speed_rpm"], r["plans"]) for r in rows] == [(10.68, 70.0, 2), (10.68, 150.0, 1),
                                                                            (14.24, 70.0, 1), (14.24, 150.0, 1)]
    assert rows[0]["G1_mean"] == 3.0 and rows[1]["G1_sd"] is None
    text = "\n".join(drain_lines(rows))
    assert "At D = 10.68 mm G1 changes by 7.00 points" in text and "at D = 14.24 mm G1 changes by 0.50 points" in text
    assert drain_lines(rows[:2]) == []  # one depth: no sensitivity to show


def test_budget_counts_runs_within_ten_minutes_and_lists_the_run_alone():
    from jaxdem.device.report import budget_lines, budget_section
    rec = lambda w, t=1.0: {"design": {"speed_rpm": 110.0, "gap_mm": 3.0, "angle_deg": 5.0, "plan": 0, "time_s": t},
                            "performance": {"wall_s": w, "build_s": 14.0, "first_segment_s": 40.0,
                                            "particle_steps_per_s": 5e5, "peak_rss_mb": 2500.0}}
    b = budget_section([rec(300.0), rec(500.0), rec(650.0), rec(50.0, t=0.1)], [rec(355.0)])
    assert b["runs"] == 3 and b["within"] == 2 and b["max_s"] == 650.0 and b["median_s"] == 500.0
    text = "\n".join(budget_lines(b))
    assert "2 of 3 within 600 s" in text and "355 s in all" in text and "110 r/min, 3 mm, 5 deg, plan 0" in text
    assert budget_section([], []) is None


def test_drain_model_section_calibrates_beta_and_predicts_table8_with_it(tmp_path):
    """Fixed-depth runs at Table 8's 12 edge settings off by +3 points; at beta 1 the settings at 70
    and 150 r/min are run again, exactly on Table 8, while the four at 110 r/min are the fixed-depth
    runs themselves (D = D_c there): RMSE 3 at beta 0 and sqrt(4 x 9 / 12) at beta 1. The speed
    ends give effects +7 (beta 0) and -6 (beta 1), so beta 1 is the level nearest Table 8's -5.93
    and the secant's next beta is 1 - (0.0675 / 13). A beta-0 check run off 110 r/min and a run at
    another drain depth stay out."""
    rows = [t for t in report._table8_rows() if any(t["coded"])]
    recs = [_pulp_rec(110, 3, 5, p, g, loads=[0.0, 1e3]) for p, g in enumerate((4.0, 5.0, 6.0))]
    recs += [_pulp_rec(*t["design"], 0, t["G1"] + 3.0, loads=[0.0, 1e3]) for t in rows]

    def beta_rec(a, b, c, plan, g1, beta, drain=0.01068):
        r = _pulp_rec(a, b, c, plan, g1, loads=[0.0, 1e3])
        return dict(r, name=r["name"] + f"b{beta}{drain}",
                    design=dict(r["design"], pulp_drain_exponent=beta, pulp_drain_m=drain))
    checks = []
    for p in range(3):
        checks += [beta_rec(70, 3, 5, p, 3.0 + p, 0.0), beta_rec(150, 3, 5, p, 10.0 + p, 0.0),
                   beta_rec(70, 3, 5, p, 10.0 + p, 1.0), beta_rec(150, 3, 5, p, 4.0 + p, 1.0)]
    checks += [beta_rec(*t["design"], 0, t["G1"], 1.0) for t in rows if t["coded"][0] != 0]
    checks += [beta_rec(*rows[0]["design"], 0, 99.0, 0.0), beta_rec(*rows[0]["design"], 1, 99.0, 1.0, drain=0.014)]
    model = report.provisional_model(recs)
    scale = report.sections(recs)["calibration"]["scratch"]["value"]
    sec = report.drain_model_section(recs, checks, model, scale)
    c = sec["calibration"]
    assert [L["beta"] for L in c["levels"]] == [0.0, 1.0]
    assert [L["effect_mean"] for L in c["levels"]] == pytest.approx([7.0, -6.0], abs=1e-12)
    assert sec["beta"] == 1.0 and c["value"] == pytest.approx(1.0 + (c["target_pct"] + 6.0) / -13.0, abs=1e-12)
    assert sec["runs_off_reference"] == 8 and sec["drain_mm"][110.0] == 10.68
    assert sec["fixed"]["rmse_G1"] == pytest.approx(3.0, abs=1e-12)
    assert sec["prediction"]["rmse_G1"] == pytest.approx(math.sqrt(3.0), abs=1e-12)
    assert sec["prediction"]["points_run_G1"] == 12
    lk = sec["off_reference"]  # the 8 settings at 70 and 150 r/min, like for like
    assert lk["fixed_plan0"] == (pytest.approx(3.0, abs=1e-12), 8, 1)
    assert lk["beta_plan0"][:2] == (pytest.approx(0.0, abs=1e-12), 8) and lk["beta_mean"][1] == 8
    from jaxdem.device.calibration import calibrated_model
    assert lk["centre_sd"] == pytest.approx(1.0, abs=1e-12)
    assert sec["adopted"] == (calibrated_model().pulp_drain_exponent == 1.0)  # the packaged model's beta
    md = "\n".join(report.drain_model_lines(sec))
    assert "## Extension: drainage that grows with the bed's normal acceleration" in md
    assert "| RMSE against Table 8 (points) | 3.00 | 1.73 |" in md
    assert report.drain_model_figure(sec, tmp_path) == "drain_model.png" and (tmp_path / "drain_model.png").stat().st_size > 0
    none = report.drain_model_section(recs, [], model, scale)
    assert none["calibration"] is None and report.drain_model_figure(none, tmp_path) is None


def test_scratch_measures_calibrate_each_scale_choose_on_the_speed_pair_and_predict_the_edges():
    """One seed per run. At the centre (3 plans) every measure gives the same load, so each scale
    is L / -ln(1 - 0.03922) (to the Newton tolerance); at 70 / 150 r/min (3 mm, 5 deg, 3 plans) abrasion's loads give
    expected G2 = Table 8's quadratic ends (+- 0.1 by plan), the peak force stays flat, the
    impact energy falls by 2 points, blade abrasion rises by 0.5 and pinch abrasion by 6: abrasion
    is chosen, with its speed effect Table 8's 3.7975 (to 1e-5). At the 12 edge settings abrasion's
    G2 is Table 8's + 1: RMSE 1, Spearman 1. Four more edge runs (plan 1) carry only the first three
    measures: the comparison keeps the runs with all five, the chosen measure's RSM takes all."""
    from jaxdem.device import calibration, damage
    paper = calibration.paper_speed_effect("G2")
    target = calibration.paper_targets()["G2"]
    load = lambda pct, s: -s * math.log1p(-pct / 100.0)  # the load that gives G2 = pct at scale s
    s_true = {"load_sum": 2.0 ** 4, "impact": 1e-3, "abrasion": 0.4, "blade_abrasion": 0.05, "pinch_abrasion": 2e-3}
    energies = [m for m in damage.MEASURES if m is not damage.PEAK_FORCE]

    def rec(a, b, c, plan, pct, measures=energies):
        r = _pulp_rec(a, b, c, plan, 5.0, loads=[load(pct["load_sum"], s_true["load_sum"])])
        r["seed_loads"].update({m.record_key: [load(pct[m.key], s_true[m.key])] for m in measures}, u=[0.5])
        return dict(r, name=f"{r['name']}{a}{b}{c}")
    same = lambda v: {m.key: v for m in damage.MEASURES}
    runs = [rec(110, 3, 5, p, same(target)) for p in range(3)]
    for p, d in enumerate((-0.1, 0.0, 0.1)):
        runs.append(rec(70, 3, 5, p, {"load_sum": target, "impact": target + 1.0, "abrasion": paper["fit_G2_lo_pct"] + d,
                                      "blade_abrasion": target, "pinch_abrasion": target - 3.0}))
        runs.append(rec(150, 3, 5, p, {"load_sum": target, "impact": target - 1.0, "abrasion": paper["fit_G2_hi_pct"] + d,
                                       "blade_abrasion": target + 0.5, "pinch_abrasion": target + 3.0}))
    rows = [t for t in report._table8_rows() if any(t["coded"])]
    runs += [rec(*t["design"], 0, same(t["G2"] + 1.0)) for t in rows]
    older = [rec(*t["design"], 1, same(t["G2"] + 1.0), measures=energies[:2]) for t in rows[:4]]
    model = report.provisional_model(runs + older)
    sm = calibration.scratch_measures(runs + older, model)
    assert sm["runs"] == len(runs) and sm["chosen"] == "abrasion"
    assert sm["rsm"]["runs"] == len(runs + older) - 6  # the speed pair is off Table 8's settings
    by = {m["measure"]: m for m in sm["measures"]}
    assert sorted(by) == sorted(m.key for m in damage.MEASURES)
    for key, m in by.items():
        assert m["calibration"]["value"] == pytest.approx(s_true[key] if key != "load_sum" else 2.0, rel=1e-6)
    # to the scales' Newton tolerance (1e-6 points of G2)
    assert by["abrasion"]["speed"]["mean"] == pytest.approx(paper["effect_pct"], abs=1e-5)
    assert by["load_sum"]["speed"]["mean"] == pytest.approx(0.0, abs=1e-5)
    assert by["impact"]["speed"]["mean"] == pytest.approx(-2.0, abs=1e-5)
    assert by["blade_abrasion"]["speed"]["mean"] == pytest.approx(0.5, abs=1e-5)
    assert by["pinch_abrasion"]["speed"]["mean"] == pytest.approx(6.0, abs=1e-5)
    pr = by["abrasion"]["prediction"]
    assert pr["points_run_G2"] == 12 and pr["rmse_G2"] == pytest.approx(1.0, abs=1e-5)
    assert pr["spearman_G2"] == pytest.approx(1.0, abs=1e-12)
    md = "\n".join(report.scratch_measure_lines(sm))
    assert "Chosen on the speed pair (nearest in points): screen abrasion (Archard)" in md and f"Runs: {len(runs)}." in md
    assert "## Scratch rule: five load measures" in md
    # one seed per run, every measure loads it: the loaded share is 100 % at each gap run
    sh = by["pinch_abrasion"]["loaded_share_by_gap"]
    assert [g["gap_mm"] for g in sh] == [1.0, 3.0, 5.0] and all(g["mean_pct"] == pytest.approx(100.0) for g in sh)
    assert "| B = 1 mm | B = 3 mm | B = 5 mm |" in md
    assert damage.measure_named(sm["chosen"]) is damage.ABRASION
    # the measures every run records: the older runs' three, on which all runs are compared
    assert report.recorded_measures(older) == damage.MEASURES[:3] and report.recorded_measures(runs) == damage.MEASURES
    three = calibration.scratch_measures(runs + older, model, report.recorded_measures(runs + older))
    assert three["runs"] == len(runs + older) and [m["measure"] for m in three["measures"]] == ["load_sum", "impact",
                                                                                                "abrasion"]


def _check_rec(config, plan, juice, speeds, area):
    """A run whose flesh through the screen ends at ``juice`` kg and whose axial speed series is ``speeds``
    (at t = 0, 0.25, 0.5, 0.75, 1 s)."""
    r = _rec(110, 3, 5, plan, 5e3, 5.0)
    r["config"], r["screen_area_m2"] = config, area
    r["design"] = dict(r["design"], pulp_cohesion=0.0, pulp_drain_m=0.01068, pulp_drain_exponent=1.0)
    r["series"] = {"time": [0.0, 0.25, 0.5, 0.75, 1.0], "juice_flesh_kg": [0.0, 0.1, 0.2, 0.3, juice],
                   "axial_speed": speeds}
    r["out_kg"] = {"seed": 0.0, "flesh": 0.0 if config.startswith("slice") else 0.03}
    return r


def test_closed_drum3_check_compares_per_area_and_axial_speed_with_the_same_model_slice():
    # slice: 0.1 m^2, juice 0.40 / 0.42 / 0.44 kg -> 4.0 / 4.2 / 4.4 kg/m^2; speeds over [0.5, 1] s: means 1e-3 .. 3e-3
    slices = [_check_rec("slice-closed", p, 0.40 + 0.02 * p, [9.0, 9.0, 1e-3 * (p + 1), 1e-3 * (p + 1), 1e-3 * (p + 1)], 0.1)
              for p in range(3)]
    other = _check_rec("slice-closed", 0, 9.0, [0.0] * 5, 0.1)
    other["design"]["pulp_drain_exponent"] = 0.0                    # another model: left out
    # drum: 0.3 m^2; 1.26 kg -> 4.2 kg/m^2 each plan (mean equal to the slice's): agree
    same = [_check_rec("drum3-closed", p, 1.23 + 0.03 * p, [0.0, 0.0, 2e-3, 2e-3, 2e-3 + 1e-4 * p], 0.3) for p in range(3)]
    rows = report.validation_section(same, slices + [other])
    assert len(rows) == 1 and rows[0]["slice_plans"] == [0, 1, 2] and rows[0]["plans"] == [0, 1, 2]
    j = rows[0]["juice_per_area_kg_m2"]
    assert j["slice"][0] == pytest.approx(4.2, rel=1e-12) and j["slice"][1] == pytest.approx(0.2, rel=1e-12)
    assert j["drum"][0] == pytest.approx(4.2, rel=1e-12) and j["drum"][1] == pytest.approx(0.1, rel=1e-12)
    assert j["difference"]["difference"] == pytest.approx(0.0, abs=1e-12) and j["agree"] is True
    se = math.sqrt(0.2 ** 2 / 3 + 0.1 ** 2 / 3)
    assert j["difference"]["se"] == pytest.approx(se, rel=1e-12)
    assert rows[0]["axial_speed_m_s"]["slice"][0] == pytest.approx(2e-3, rel=1e-12)
    # a drum that passes 1.5x the flesh per area: 6.3 +- 0.1 against 4.2 +- 0.2, far beyond 2 se
    more = [_check_rec("drum3-closed", p, 1.5 * (1.23 + 0.03 * p), [0.0, 0.0, 2e-3, 2e-3, 2e-3], 0.3) for p in range(3)]
    j = report.validation_section(more, slices)[0]["juice_per_area_kg_m2"]
    assert j["agree"] is False and j["difference"]["difference"] == pytest.approx(2.1, rel=1e-12)
    # a drum run for 0.5 s is read against the 1 s slices at 0.5 s (their juice 0.2 kg there: 2 kg/m^2)
    half = [dict(r, design=dict(r["design"], time_s=0.5)) for r in same]
    h = report.validation_section(half, slices)[0]
    assert h["time_s"] == 0.5 and h["slice_plans"] == [0, 1, 2]
    assert h["juice_per_area_kg_m2"]["slice"][0] == pytest.approx(2.0, rel=1e-12)
    # two drum plans: unresolved, not "agree"
    row = report.validation_section(same[:2], slices)[0]
    assert row["juice_per_area_kg_m2"]["agree"] is None
    text = "\n".join(report.validation_lines(report.validation_section(more, slices)))
    assert "differ beyond 2 se" in text and "drum3-closed / slice-closed" in text
    json.dumps(report.validation_section(same, []), allow_nan=False)
    # the outlet's unsieved flesh per area (0.03 kg / 0.3 m^2), and the passage plus it
    row = report.validation_section(same, slices)[0]
    assert row["outlet_flesh_per_area_kg_m2"][0] == pytest.approx(0.1, rel=1e-12)
    assert row["juice_and_outlet_per_area_kg_m2"]["drum"][0] == pytest.approx(4.3, rel=1e-12)
    # profiles: the drum's middle bin against the mean over the slice's bins, matched by config, design and plan
    def prof(r, late):
        # snapshots at 0.25 s (outside [0.5, 1] s: ignored) and 0.5, 1 s carrying ``late``
        snap = lambda t, v: {"time_s": t, "bins": [{"axial_speed_m_s": x} for x in v]}
        return {"config": r["config"], "design": r["design"], "bins": 3,
                "snapshots": [snap(0.25, [9.0, 9.0, 9.0]), snap(0.5, late), snap(1.0, late)]}
    profiles = {f"d{p}": prof(same[p], [0.0, 0.02 + 0.001 * p, 0.09]) for p in range(3)}
    profiles.update({f"s{p}": prof(slices[p], [0.001 * p, 0.001 * p, 0.001 * p]) for p in range(3)})
    m = report.validation_section(same, slices, profiles)[0]["axial_speed_middle_m_s"]
    assert m["drum"][0] == pytest.approx(0.021, rel=1e-12) and m["slice"][0] == pytest.approx(0.001, rel=1e-12)
    assert m["agree"] is False
    by = report.validation_section(same, slices, profiles)[0]["axial_speed_by_bin_m_s"]
    np.testing.assert_allclose(by, [0.0, 0.021, 0.09], rtol=1e-12)
    assert "middle third" in "\n".join(report.validation_lines([report.validation_section(same, slices, profiles)[0]]))
    # the same plans run for 0.5 s, with their own profiles: each drum time reads its own runs' bins
    snaps = [{"time_s": t, "bins": [{"axial_speed_m_s": x} for x in (0.0, 0.05, 0.0)]} for t in (0.25, 0.5)]
    profiles.update({f"h{p}": {"config": "drum3-closed", "design": half[p]["design"], "bins": 3, "snapshots": snaps}
                     for p in range(3)})
    both = report.validation_section(same + half, slices, profiles)
    mid = {r["time_s"]: r["axial_speed_middle_m_s"]["drum"][0] for r in both}
    assert mid[1.0] == pytest.approx(0.021, rel=1e-12) and mid[0.5] == pytest.approx(0.05, rel=1e-12)


def test_bootstrap_lines_state_the_summary():
    from design.rsm import bootstrap_summary
    bo = {"n_boot": 4, "seed": 0, "optima": np.array([[70.0, 5.0, 0.0], [90.0, 5.0, 0.0], [110.0, 1.0, 10.0],
                                                       [90.0, 5.0, 0.0]]),
          "desirability": np.array([0.7, 0.8, 0.9, 1.0]), "base": {"A": 90.0, "B": 5.0, "C": 0.0, "desirability": 0.8},
          "distance": np.array([0.5, 0.0, np.sqrt(0.25 + 4 + 4), 0.0])}
    s = bootstrap_summary(bo, [(70.0, 150.0), (1.0, 5.0), (0.0, 10.0)], ["A", "B", "C"],
                          {"paper": [117.53, 5.0, 10.0]})
    text = "\n".join(report.bootstrap_lines(s))
    assert "4 residual-bootstrap draws" in text
    assert "| B (mm) | 5.00 | 5.00 | 1.60 to 5.00 | 25% | 75% |" in text
    assert "The paper's optimum 117.53/5.00/10.00 is 2.115 coded units away; 25% of the draws" in text
    assert report.bootstrap_lines(None) == []

"""The device report: every number and every sentence that states one is generated from the run
records (``runner.campaign``'s JSON files); figures are drawn from the same records.

Sections: the strength scan at the centre (which flesh bond strength brings G1 near the paper's;
the one closest to 5 % is labelled provisional, not calibrated), the centre's replicates against
the paper (Table 5, Table 8 runs 13-17, the prototype), the flesh passage over time (the seed
paper's Figure 12 analogue), the bed's axial speed against C with the time the machine's path
would take, and the one-factor sweeps with the resolution rule of ``design.sweeps``.
"""
from __future__ import annotations

import json
import math
from functools import partial
from pathlib import Path

import numpy as np

from design import sweeps as sweeps_mod

from .io import strict_json

CENTRE = (110.0, 3.0, 5.0)
TARGET_G1 = 5.0


def load(run_dir) -> list[dict]:
    """All run records under ``run_dir``, sorted by name."""
    return [json.loads(p.read_text()) for p in sorted(Path(run_dir).glob("*.json"))]


def paper_centre() -> dict:
    """The paper's centre (110 r/min, 3 mm, 5 deg) from the packaged Table 8 and prototype CSVs:
    Table 8's centre runs' G1 and G2 (lists, percent), Table 5's EDEM and prototype G1. The one
    reader of these rows (``calibration.paper_targets`` and ``design.sweeps.paper_centre_g1``
    summarise it)."""
    import csv
    from importlib import resources
    d = resources.files("jaxdem") / "data"
    with (d / "table8_box_behnken.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if float(r["A"]) == 0 and float(r["B"]) == 0 and float(r["C"]) == 0]
    g1 = [float(r["G1_impurity_pct"]) for r in rows]
    g2 = [float(r["G2_scratch_pct"]) for r in rows]
    with (d / "measured_prototype.csv").open() as f:
        proto = {r["source"]: float(r["G1_impurity_pct"]) for r in csv.DictReader(f)
                 if (float(r["A_rpm"]), float(r["B_mm"]), float(r["C_deg"])) == CENTRE}
    return {"table8_G1": g1, "table8_G2": g2, "table5_edem_G1": proto.get("paper_simulation"),
            "prototype_G1": proto.get("prototype_test")}


def design_of(r) -> tuple:
    """A run record's design point ``(A r/min, B mm, C deg)``."""
    d = r["design"]
    return (d["speed_rpm"], d["gap_mm"], d["angle_deg"])


def _baseline(r):
    """A run of the production model (``separator.PRODUCTION``) with Table 3's cohesion and no
    pulp (the scan and the sweeps)."""
    from .separator import PRODUCTION
    return (r.get("config") == PRODUCTION.name and r["design"].get("cohesion_scale") is None
            and r["design"].get("pulp_cohesion") is None)


def _at(r, t_end):
    """(juice flesh per unit screen area, mean axial speed over [t_end/2, t_end]) of run ``r`` at ``t_end``."""
    t = np.asarray(r["series"]["time"], float)
    j = np.asarray(r["series"]["juice_flesh_kg"], float)
    v = np.asarray(r["series"]["axial_speed"], float)
    k = max(int(np.searchsorted(t, t_end, side="right")) - 1, 0)
    window = (t >= 0.5 * t_end) & (t <= t_end)
    from .separator import CONFIGS, perforated_area
    area = r.get("screen_area_m2") or perforated_area(CONFIGS[r["config"]].dims)
    return j[k] / area, (float(np.mean(v[window])) if window.any() else None)


def _strength(r):
    s = r["design"]["flesh_strength_Pa"]
    return 2e5 if s is None else s  # bodies.FLESH_STRENGTH


def _fmt(v, nd=2):
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _stats(vals):
    v = [x for x in vals if x is not None]
    if not v:
        return None, None, 0
    return float(np.mean(v)), (float(np.std(v, ddof=1)) if len(v) > 1 else None), len(v)


def _centre_g1(records, keep, key) -> dict:
    """``{key(r): [G1 product, ...]}`` over the centre records ``keep`` accepts."""
    by = {}
    for r in records:
        if keep(r) and design_of(r) == CENTRE and r.get("G1_product") is not None:
            by.setdefault(key(r), []).append(r["G1_product"])
    return by


def provisional_strength(records) -> float | None:
    """The measured strength whose mean centre G1 (product basis) is closest to 5 % (provisional)."""
    by = _centre_g1(records, _baseline, _strength)
    if not by:
        return None
    return min(by, key=lambda s: abs(np.mean(by[s]) - TARGET_G1))


def _model(r):
    """(strength, pulp cohesion, pulp drain) of a run: the parameters a calibration may set."""
    d = r["design"]
    return (_strength(r), d.get("pulp_cohesion"), d.get("pulp_drain_m"))


def _production(r):
    """A 1 s run of the production model's geometry and protocol with Table 3's cohesion (any
    strength, pulp cohesion and drain)."""
    from .separator import PRODUCTION
    return (r.get("config") == PRODUCTION.name and r["design"].get("cohesion_scale") is None
            and r["design"].get("time_s") == 1.0)


def provisional_model(records) -> dict | None:
    """The centre model (strength, pulp cohesion, drain; ``_production`` runs) whose mean G1
    (product basis) is closest to 5 %: the sweeps are run with it. Provisional: chosen among
    the models measured at one condition, not calibrated."""
    by = _centre_g1(records, _production, _model)
    if not by:
        return None
    key = min(by, key=lambda k: (abs(np.mean(by[k]) - TARGET_G1), -len(by[k])))
    m, sd, n = _stats(by[key])
    return {"strength_Pa": key[0], "pulp_cohesion": key[1], "pulp_drain_m": key[2], "G1_product_mean": m,
            "G1_product_sd": sd, "plans": n, "models_measured": len(by)}


def model_label(m: dict) -> str:
    """``sigma_c 5e+03 Pa, cohesionless pulp draining from 10.68 mm`` for a ``provisional_model``."""
    out = f"sigma_c {m['strength_Pa']:.3g} Pa"
    if m["pulp_cohesion"] is not None:
        out += f", pulp x{m['pulp_cohesion']:g} cohesion"
        if m["pulp_drain_m"] is not None:
            out += f" draining from {1e3 * m['pulp_drain_m']:.3g} mm"
    return out


def _variant(r):
    d = r["design"]
    return (r.get("config"), d.get("cohesion_scale"), d.get("pulp_cohesion"), _strength(r), d.get("pulp_drain_m"))


def variants(records) -> list[dict]:
    """The centre's model variants: every (config, cohesion scale, pulp cohesion, strength, drain) run
    at 110/3/5 over 1 s, with its plans' G1 (mean, sd), G2, the flesh fraction sieved and the
    feed's largest lag behind its plan (records that carry it)."""
    groups = {}
    for r in records:
        if design_of(r) == CENTRE and r["design"].get("time_s") == 1.0:
            groups.setdefault(_variant(r), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple("" if v is None else str(v) for v in k)):
        rs = groups[key]
        cfg, jkr, pulp, strength, drain = key
        lag = [r["feed"]["max_lag_fraction"] for r in rs if r.get("feed")]
        out.append({"config": cfg, "cohesion_scale": jkr, "pulp_cohesion": pulp, "strength_Pa": strength,
                    "pulp_drain_m": drain,
                    "plans": sorted(r["design"]["plan"] for r in rs),
                    "G1_product": _stats([r.get("G1_product") for r in rs])[:2],
                    "G2_product": _stats([r.get("G2_product") for r in rs])[:2],
                    "juice_flesh_fraction": _stats([r["juice_kg"]["flesh"] / r["fed_kg"]["flesh"] for r in rs])[0],
                    "feed_max_lag": max(lag) if lag else None})
    return out


def variants_table(sec: dict) -> list[str]:
    """The centre's model variants (``variants``) as markdown lines, with the paper's centre."""
    pc = sec["paper"]
    m8 = _stats(pc["table8_G1"])[0]
    lines = ["`slice`: the inlet opening (120 mm wide) and its chute over the whole slice; `slice-closed`: the "
             "screen closed all round and the feed inside the drum (a slice downstream of the inlet); "
             "`cohesion`: Table 3's flesh-flesh and seed-flesh JKR surface energy x this factor for all "
             "flesh; `pulp`: a flesh sphere whose bonds have all broken becomes pulp with this x Table 3's "
             "surface energies (intact flesh keeps them); `drain`: pulp sieves within this distance of the "
             f"screen over a hole (its juice draining through what lies on the screen). Paper: Table 8 centre G1 {_fmt(m8)} %, G2 "
             f"{_fmt(_stats(pc['table8_G2'])[0])} %; prototype G1 {_fmt(pc['prototype_G1'])} %.", "",
             "| config | cohesion | pulp | drain | sigma_c (Pa) | plans | G1 product % | G2 % | flesh sieved | "
             "feed: largest lag behind plan |", "|---|---|---|---|---|---|---|---|---|---|"]
    for v in sec["variants"]:
        g1, g2 = v["G1_product"], v["G2_product"]
        sd = "" if g1[1] is None else " ± " + _fmt(g1[1])
        lag = v["feed_max_lag"]
        jkr = "Table 3" if v["cohesion_scale"] is None else f"x {v['cohesion_scale']:g}"
        pulp = "none" if v["pulp_cohesion"] is None else f"x {v['pulp_cohesion']:g}"
        drain = "-" if v["pulp_drain_m"] is None else f"{1e3 * v['pulp_drain_m']:g} mm"
        lines.append(f"| {v['config']} | {jkr} | {pulp} | {drain} | {v['strength_Pa']:.3g} | {len(v['plans'])} | "
                     f"{_fmt(g1[0])}{sd} | {_fmt(g2[0])} | {_fmt(100 * v['juice_flesh_fraction'], 1)} % | "
                     f"{'n/a' if lag is None else _fmt(100 * lag, 1) + ' %'} |")
    best = min((v for v in sec["variants"] if v["G1_product"][0] is not None), key=lambda v: v["G1_product"][0],
               default=None)
    if best is not None:
        lines += ["", f"Lowest centre G1 among the variants: {_fmt(best['G1_product'][0])} % ({best['config']}, "
                      f"cohesion {'Table 3' if best['cohesion_scale'] is None else 'x %g' % best['cohesion_scale']}, "
                      f"pulp {'none' if best['pulp_cohesion'] is None else 'x %g' % best['pulp_cohesion']}, "
                      f"drain {'-' if best['pulp_drain_m'] is None else '%g mm' % (1e3 * best['pulp_drain_m'])}; "
                      f"{len(best['plans'])} plan{'s' if len(best['plans']) > 1 else ''}): "
                      f"{'below' if best['G1_product'][0] < 10 else 'not below'} 10 %."]
    return lines


def render_readme(doc: str, records, drain_model: dict | None = None, scratch: dict | None = None) -> str:
    """``doc`` (README text) with its generated blocks written from ``records``:
    ``device-variants`` (the centre's model variants) and ``device-calibration`` (the centre
    calibration, the blind predictions and, with ``drain_model``, the drainage extension, with
    ``scratch`` the scratch measures, ``calibration.scratch_measures``); a missing block is
    appended."""
    import re
    sec = sections(records)
    adopted = bool(drain_model and drain_model.get("adopted"))
    bodies = {"device-variants": "\n".join(variants_table(sec)),
              "device-calibration": "\n".join((calibration_lines(sec.get("calibration"))
                                               + prediction_lines(sec.get("predictions"))
                                               + rsm_lines(sec.get("rsm"), reference=not adopted)
                                               + drain_model_lines(drain_model)
                                               + scratch_measure_lines(scratch))[3:]
                                              or ["(no calibration in the records)"])}
    for name, body in bodies.items():
        # the report's sections sit under the README's "### The seed-flesh separation device"
        body = re.sub(r"(?m)^## ", "#### ", body)
        block = f"<!-- generated:{name} -->\n{body}\n<!-- end:{name} -->"
        pat = re.compile(f"<!-- generated:{name} -->.*?<!-- end:{name} -->", re.S)
        doc = pat.sub(lambda _: block, doc) if pat.search(doc) else doc.rstrip() + "\n\n" + block + "\n"
    return doc


def calibration_section(records, model: dict | None) -> dict:
    """The centre calibration (``calibration``) of D on the production runs of the provisional
    model's strength and pulp, and of F0 on the provisional model's centre runs that carry seed
    loads; each part is None with a reason where the records do not allow it."""
    from . import calibration as cal
    from ..errors import ConfigError
    targets = cal.paper_targets()
    out = {"targets": targets, "drain": None, "scratch": None, "reasons": {}}
    if model is None:
        out["reasons"]["all"] = "no centre model measured"
        return out
    same_material = lambda r: (_production(r) and _strength(r) == model["strength_Pa"]
                               and r["design"].get("pulp_cohesion") == model["pulp_cohesion"])
    try:
        out["drain"] = cal.drain_depth(records, targets["G1"], keep=same_material)
    except ConfigError as e:
        out["reasons"]["drain"] = str(e)
    key = (model["strength_Pa"], model["pulp_cohesion"], model["pulp_drain_m"])
    runs = [r for r in cal.centre_runs(records, lambda r: _production(r) and _model(r) == key) if r.get("seed_loads")]
    if runs:
        from design.calibrate import CalibrationError
        try:
            out["scratch"] = cal.scratch_scale(runs, targets["G2"])
        except CalibrationError as e:
            out["reasons"]["scratch"] = str(e)
    else:
        out["reasons"]["scratch"] = "no centre run of the provisional model carries seed_loads"
    return out


def _table8_rows():
    import csv
    from importlib import resources
    from design.doe import coded_to_natural
    from design.optimise import RANGES
    with (resources.files("jaxdem") / "data" / "table8_box_behnken.csv").open() as f:
        rows = list(csv.DictReader(f))
    nat = coded_to_natural([[float(r[c]) for c in "ABC"] for r in rows], list(RANGES.values()))
    return [{"run": int(r["run"]), "coded": tuple(float(r[c]) for c in "ABC"),
             "design": tuple(float(round(v, 6)) for v in x), "G1": float(r["G1_impurity_pct"]),
             "G2": float(r["G2_scratch_pct"])} for r, x in zip(rows, nat)]


#: Box-Behnken effects judged against Tables 9-10: coded contrasts over the 12 non-centre points.
EFFECTS = {"A": lambda c: c[0], "B": lambda c: c[1], "C": lambda c: c[2], "AB": lambda c: c[0] * c[1]}


def _effect(points, key, contrast):
    """(effect, se) of a +-1 contrast over ``points`` ({coded, key: mean, n}): mean over the
    points where the contrast is +1 minus the mean where it is -1 (points at 0 drop out); se from
    the per-run scatter ``s`` (each point's mean over n runs has variance s^2 / n). None where a
    side has no point."""
    hi = [p for p in points if contrast(p["coded"]) > 0 and p[key] is not None]
    lo = [p for p in points if contrast(p["coded"]) < 0 and p[key] is not None]
    if not hi or not lo:
        return None
    e = np.mean([p[key] for p in hi]) - np.mean([p[key] for p in lo])
    var = sum(1.0 / p["n"] for p in hi) / len(hi) ** 2 + sum(1.0 / p["n"] for p in lo) / len(lo) ** 2
    return float(e), float(np.sqrt(var))


def _g2_rescored(r, scale, measure=None, smooth: bool = False):
    """G2 (hard, or with ``smooth`` the expected value; product basis) of record ``r`` rescored at
    scale ``scale`` on ``measure`` (``damage.MEASURES``; default the peak-force Weibull, F0 in N)
    from its seed loads; None without a scale or without that measure in its seed loads."""
    from .outcomes import g2_at_scale
    from . import calibration as cal_mod
    from .damage import PEAK_FORCE
    measure = measure or PEAK_FORCE
    if scale is not None and cal_mod.has_measure(r, measure):
        loads, m = cal_mod._loads(r, measure)
        return float(g2_at_scale(loads, scale, m, measure=measure)["G2_smooth" if smooth else "G2"])
    return None


def _at_model(records, model: dict):
    key = (model["strength_Pa"], model["pulp_cohesion"], model["pulp_drain_m"])
    return [r for r in records if _production(r) and _model(r) == key]


def rsm_section(records, model: dict | None, scale: float | None, measure=None, bootstrap: int = 0) -> dict | None:
    """The paper's response-surface method on jaxdem's own runs: every run of the model at
    Table 8's 13 settings (each plan a run; the centre's plans are its replicates), a full
    quadratic in coded A, B, C for G1 (product basis) and for G2 (rescored at F0 = ``scale``;
    each run's ``G2_expected`` beside it, the rule's expected value without the draw's noise),
    both untransformed, fitted by ``design.rsm.fit_rsm``; the desirability optimum
    (``design.desirability.optimize``) with both responses minimised between the lowest and the
    highest value jaxdem's runs gave -- the paper's own rule (Eq. 5, Table 8's observed bounds)
    applied to jaxdem's table. None until all 13 settings have a run with G1 and G2 and there
    are more runs than the 10 coefficients. ``measure``: G2 on that scratch measure
    (``damage.MEASURES``, ``scale`` in its unit; default the peak-force Weibull, F0 in N).
    ``bootstrap`` > 0: that many residual-bootstrap draws of both surfaces
    (``design.rsm.bootstrap_optimum``, seed 0, the goals held) and their optima's spread under
    ``bootstrap`` (``design.rsm.bootstrap_summary``; the paper's optimum as a named point)."""
    if model is None or scale is None:
        return None
    from design.desirability import Goal, optimize
    from design.doe import natural_to_coded
    from design.optimise import FACTORS, RANGES, paper_rsm_optimum
    from design.rsm import fit_rsm
    at = _at_model(records, model)
    points = list({t["design"]: t for t in _table8_rows()}.values())  # Table 8 repeats the centre 5 times
    runs = []
    for t in points:
        for r in at:
            if design_of(r) == t["design"] and r.get("G1_product") is not None:
                g2 = _g2_rescored(r, scale, measure)
                if g2 is not None:
                    perf = r.get("performance") or {}
                    runs.append({"design": t["design"], "coded": t["coded"], "plan": r["design"]["plan"],
                                 "G1": float(r["G1_product"]), "G2": g2,
                                 "G2_expected": _g2_rescored(r, scale, measure, smooth=True),
                                 "wall_s": perf.get("wall_s"), "steps": perf.get("steps")})
    settings = {r["design"] for r in runs}
    walls = [r["wall_s"] for r in runs]
    out = {"runs": len(runs), "settings_run": len(settings), "settings": len(points),
           "centre_runs": sum(r["coded"] == (0.0, 0.0, 0.0) for r in runs),
           # the campaign's cost: every run a full 1 s production run (float32, two runs at a time)
           "cost": {"runs": len(runs), "steps": int(sum(r["steps"] or 0 for r in runs)),
                    "wall_s": None if any(w is None for w in walls) else float(sum(walls))}}
    if len(settings) < len(points) or len(runs) <= 10:
        return dict(out, fitted=False)
    rng = list(RANGES.values())
    x = np.array([r["coded"] for r in runs])
    models, preds, goals = {}, {}, {}
    ys = {k: np.array([r[k] for r in runs]) for k in ("G1", "G2")}
    flat = [k for k, y in ys.items() if y.max() == y.min()]
    if flat:  # a response with one value has no surface and no desirability range
        return dict(out, fitted=False, constant=flat)
    for k, y in ys.items():
        m = fit_rsm(x, y, list(FACTORS), response=k)
        models[k] = m
        preds[k] = (lambda m: (lambda xn: m.predict(natural_to_coded(xn, rng))))(m)
        goals[k] = Goal("min", float(y.min()), float(y.max()))
    opt = optimize(preds, goals, rng, names=list(FACTORS))
    paper = paper_rsm_optimum()
    # runs away from Table 8's settings (the prototype point, the optimum's confirmation run):
    # what the runs gave, what this surface predicted there, what the paper measured there
    from ..reports import prototype_measured
    settings_8 = {t["design"] for t in points}
    checks = []
    for r in sorted((r for r in at if design_of(r) not in settings_8 and r.get("G1_product") is not None),
                    key=lambda r: (design_of(r), r["design"]["plan"])):
        d = design_of(r)
        q = prototype_measured(d)
        checks.append({"design": d, "plan": r["design"]["plan"], "G1": float(r["G1_product"]),
                       "G2": _g2_rescored(r, scale, measure), "G2_expected": _g2_rescored(r, scale, measure, smooth=True),
                       "rsm_G1": float(preds["G1"](np.array([d]))[0]), "rsm_G2": float(preds["G2"](np.array([d]))[0]),
                       "prototype_G1": q["G1"], "prototype_G2": q["G2"]})
    fits = {}
    for k, m in models.items():
        lof = m.anova.get("lack_of_fit")
        fits[k] = {"r2": float(m.r2), "adj_r2": float(m.adj_r2),
                   "pred_r2": float(m.pred_r2) if np.isfinite(m.pred_r2) else None,
                   "p_model": m.anova["model"]["p"], "p_lack_of_fit": lof["p"] if lof else None,
                   "df_pure_error": m.anova["pure_error"]["df"] if lof else 0,
                   "coefficients": {t: v["estimate"] for t, v in m.coefficients().items()},
                   "p": {t: v["p"] for t, v in m.coefficients().items()},
                   "goal": {"low": goals[k].low, "high": goals[k].high}}
    boot = None
    if bootstrap:
        from design.rsm import bootstrap_optimum, bootstrap_summary
        bo = bootstrap_optimum(models, x, goals, rng, list(FACTORS), n_boot=bootstrap, seed=0)
        boot = bootstrap_summary(bo, rng, list(FACTORS), {"paper": [paper[f] for f in FACTORS]})
    return dict(out, fitted=True, table=runs, models=fits, bootstrap=boot,
                optimum={**{f: opt[f] for f in FACTORS}, "G1": opt["G1"], "G2": opt["G2"],
                         "desirability": opt["desirability"]},
                paper_optimum={f: paper[f] for f in FACTORS}, checks=checks,
                measure=(measure.key if measure is not None else "load_sum"), scale=scale,
                scale_N=scale if measure is None or measure.unit == "N" else None)


def prediction_section(records, model: dict | None, scale: float | None, measure=None, smooth: bool = False) -> dict | None:
    """The 12 non-centre Table 8 points run with the provisional model: per point G1 (product)
    and G2 (rescored at the calibrated scale ``scale`` from each run's seed loads, product
    basis), mean and sd over plans, next to Table 8; RMSE and Spearman rank correlation over the
    points run; the A, B, C and AB effects (Box-Behnken contrasts) with standard errors from the
    centre's plan-to-plan sd, against the same contrasts of Table 8, each a sign at >= 2 se or
    'unresolved'. None without a model. ``measure`` and ``smooth``: G2 on that scratch measure
    (``damage.MEASURES``; ``scale`` in its unit), hard or its expected value (``_g2_rescored``)."""
    if model is None:
        return None
    from scipy.stats import spearmanr
    at = _at_model(records, model)

    g2 = partial(_g2_rescored, scale=scale, measure=measure, smooth=smooth)
    rows, centre = [], {"G1": [], "G2": []}
    for t in _table8_rows():
        runs = [r for r in at if design_of(r) == t["design"]]
        g1s = [r["G1_product"] for r in runs if r.get("G1_product") is not None]
        g2s = [v for v in (g2(r) for r in runs) if v is not None]
        if t["coded"] == (0.0, 0.0, 0.0):
            centre = {"G1": g1s, "G2": g2s}
            continue
        rows.append({"run": t["run"], "design": t["design"], "coded": t["coded"], "paper_G1": t["G1"],
                     "paper_G2": t["G2"], "plans": [r["design"]["plan"] for r in runs],
                     "G1": _stats(g1s)[:2], "G2": _stats(g2s)[:2], "n": len(g1s), "n_G2": len(g2s)})
    peak = measure is None or measure.unit == "N"
    out = {"scale_N": scale if peak else None, "scale": scale, "measure": "load_sum" if measure is None else measure.key,
           "points": rows, "centre": {k: _stats(v) for k, v in centre.items()}}
    for k in ("G1", "G2"):
        have = [r for r in rows if r[k][0] is not None]
        out[f"points_run_{k}"] = len(have)
        sim = np.array([r[k][0] for r in have])
        pap = np.array([r[f"paper_{k}"] for r in have])
        out[f"rmse_{k}"] = float(np.sqrt(np.mean((sim - pap) ** 2))) if have else None
        rho = spearmanr(sim, pap).statistic if len(have) >= 3 else None
        out[f"spearman_{k}"] = None if rho is None or not np.isfinite(rho) else float(rho)
        sd = _stats(centre[k])[1]
        sim_pts = [{"coded": r["coded"], "y": r[k][0], "n": max(r["n"] if k == "G1" else r["n_G2"], 1)} for r in rows]
        pap_pts = [{"coded": r["coded"], "y": r[f"paper_{k}"], "n": 1} for r in rows]
        eff = []
        for name, c in EFFECTS.items():
            sim_e = _effect(sim_pts, "y", c)
            pap_e = _effect(pap_pts, "y", c)
            row = {"effect": name, "paper": pap_e[0] if pap_e else None, "sim": None, "se": None, "verdict": None}
            if sim_e is not None:
                row["sim"] = sim_e[0]
                if sd is not None:
                    row["se"] = sd * sim_e[1]
                    z = sim_e[0] / row["se"] if row["se"] > 0 else (math.inf if sim_e[0] != 0 else 0.0)
                    row["verdict"] = ("unresolved" if abs(z) < 2 else
                                      ("same sign as Table 8" if np.sign(sim_e[0]) == np.sign(row["paper"]) else
                                       "opposite sign to Table 8"))
                else:
                    row["verdict"] = "no centre scatter to judge"
            eff.append(row)
        out[f"effects_{k}"] = eff
    return out


def sections(records) -> dict:
    """The report's tables as data (what the prose and the figures are made of)."""
    centre = [r for r in records if design_of(r) == CENTRE and _baseline(r)]
    scan = {}
    for r in centre:
        scan.setdefault(_strength(r), []).append(r)
    s_prov = provisional_strength(records)
    model = provisional_model(records)
    out = {"paper": paper_centre(), "provisional_strength_Pa": s_prov, "provisional_model": model, "scan": [],
           "sweeps": []}
    for s in sorted(scan):
        rs = scan[s]
        row = {"strength_Pa": s, "plans": [r["design"]["plan"] for r in rs]}
        for k in ("G1_product", "G1_outlet", "G2_product", "G2_product_smooth", "axial_speed_m_s"):
            m, sd, n = _stats([r.get(k) for r in rs])
            row[k] = {"mean": m, "sd": sd, "n": n}
        row["juice_flesh_fraction"] = _stats([r["juice_kg"]["flesh"] / r["fed_kg"]["flesh"] for r in rs])[0]
        row["broken_bond_fraction"] = _stats([r["series"]["broken_bonds"][-1] / max(r["bonds_total"], 1)
                                              for r in rs])[0]
        row["wall_s"] = _stats([r["performance"]["wall_s"] for r in rs])[0]
        row["particle_steps_per_s"] = _stats([r["performance"]["particle_steps_per_s"] for r in rs])[0]
        out["scan"].append(row)
    if model is not None:
        key = (model["strength_Pa"], model["pulp_cohesion"], model["pulp_drain_m"])
        at = [r for r in records if _production(r) and _model(r) == key]
        res = {}
        for r in at:
            a, b, c = design_of(r)
            res[sweeps_mod.name_of({"speed": a, "gap": b, "angle": c}, r["design"]["plan"])] = {
                "G1": r.get("G1_product"), "G2": r.get("G2_product"), "axial_speed": r.get("axial_speed_m_s")}
        plans = sorted({r["design"]["plan"] for r in at})
        for factor in ("speed", "gap", "angle"):
            for key in ("G1", "G2"):
                j = sweeps_mod.judge_trend(res, plans, factor, key)
                out["sweeps"].append({"factor": factor, "key": key, **{k: v for k, v in j.items()
                                                                        if isinstance(v, (int, float, str, bool,
                                                                                          type(None), list))}})
        out["sweep_points"] = []
        for factor, levels in sweeps_mod.LEVELS.items():
            for x in levels:
                d = dict(sweeps_mod.CENTRE, **{factor: x})
                row = {"factor": factor, "level": x}
                for key in ("G1", "G2"):
                    m, sd, n = _stats(sweeps_mod.values_at(res, d, plans, key))
                    row[key] = {"mean": m, "sd": sd, "n": n}
                out["sweep_points"].append(row)
        out["axial"] = [{"angle": design_of(r)[2], "plan": r["design"]["plan"], "axial_speed_m_s": r.get("axial_speed_m_s")}
                        for r in at if design_of(r)[:2] == CENTRE[:2]]
    base = {(_strength(r), r["design"]["plan"]): r for r in centre}
    out["sensitivity"] = []
    for r in records:
        k = r["design"].get("cohesion_scale")
        if k is None or design_of(r) != CENTRE:
            continue
        ref = base.get((_strength(r), r["design"]["plan"]))
        out["sensitivity"].append({"cohesion_scale": k, "strength_Pa": _strength(r), "plan": r["design"]["plan"],
                                   "G1_product": r.get("G1_product"), "G2_product": r.get("G2_product"),
                                   "baseline_G1_product": ref.get("G1_product") if ref else None,
                                   "baseline_G2_product": ref.get("G2_product") if ref else None})
    out["calibration"] = calibration_section(records, model)
    scratch = out["calibration"].get("scratch")
    out["predictions"] = prediction_section(records, model, scratch["value"] if scratch else None)
    out["rsm"] = rsm_section(records, model, scratch["value"] if scratch else None)
    out["variants"] = variants(records)
    out["holes"] = []
    axial = [r for r in records if r.get("config") == "slice-axial" and design_of(r) == CENTRE
             and r["design"].get("cohesion_scale") is None]
    for r in sorted(axial, key=lambda r: (_strength(r), r["design"]["plan"])):
        ref = base.get((_strength(r), r["design"]["plan"]))
        out["holes"].append({"strength_Pa": _strength(r), "plan": r["design"]["plan"],
                             "G1_product": r.get("G1_product"), "G2_product": r.get("G2_product"),
                             "juice_flesh_fraction": r["juice_kg"]["flesh"] / r["fed_kg"]["flesh"],
                             "baseline_G1_product": ref.get("G1_product") if ref else None,
                             "baseline_juice_flesh_fraction": (ref["juice_kg"]["flesh"] / ref["fed_kg"]["flesh"]
                                                               if ref else None)})
    out["validation"] = []
    for r in records:
        if r.get("config") != "drum3":
            continue
        t_end = r["design"]["time_s"]
        per_area, speed = _at(r, t_end)
        peers = [_at(q, t_end) for q in centre if _strength(q) == _strength(r)]
        pa = [p[0] for p in peers]
        sp = [p[1] for p in peers if p[1] is not None]
        out["validation"].append({"time_s": t_end, "strength_Pa": _strength(r), "plan": r["design"]["plan"],
                                  "drum3_juice_per_area_kg_m2": per_area, "drum3_axial_speed_m_s": speed,
                                  "slice_juice_per_area_kg_m2": _stats(pa)[:2], "slice_axial_speed_m_s": _stats(sp)[:2],
                                  "slice_plans": len(peers)})
    return strict_json(out)


def _calibrated_is(sec: dict, model: dict) -> bool:
    d = (sec.get("calibration") or {}).get("drain")
    return bool(d and d["converged"] and d["current"] == model["pulp_drain_m"])


def calibration_lines(cal: dict | None) -> list[str]:
    """The report's calibration section from ``calibration_section``'s data."""
    if cal is None:
        return []
    t = cal["targets"]
    lines = ["", "## Calibration at the centre (110 r/min, 3 mm, 5 deg), model against model", "",
             f"Targets: Table 8's centre runs ({t['runs']}): G1 {_fmt(t['G1'])} % (sd {_fmt(t['G1_sd'])}), "
             f"G2 {_fmt(t['G2'])} % (sd {_fmt(t['G2_sd'])}). Table 5 reports {_fmt(t['table5_G1'])} % G1 for the same "
             f"simulation, {_fmt(t['G1'] - t['table5_G1'])} points below Table 8's mean: an inconsistency in the "
             f"paper; the target is Table 8's mean."]
    d = cal.get("drain")
    if d is not None:
        lines += ["", "Pulp drainage depth D (secant on the plan means of the hard G1, product basis; D acts "
                      "through a hard distance test, so G1 has no gradient in it):", "",
                  "| D (mm) | plans | G1 per plan % | mean % | se |", "|---|---|---|---|---|"]
        for L in d["levels"]:
            lines.append(f"| {1e3 * L['pulp_drain_m']:.2f} | {L['plans']} | "
                         f"{', '.join(_fmt(g) for g in L['G1_per_plan'])} | {_fmt(L['G1_mean'])} | {_fmt(L['G1_se'])} |")
        se = d["se"]
        lines += ["", f"Secant from D = {1e3 * d['current']:.2f} mm (slope {_fmt(1e-3 * d['slope_pct_per_m'])} points "
                      f"per mm): D = {_fmt(1e3 * d['value'])} mm"
                      f"{'' if se is None else f' ± {_fmt(1e3 * se)} mm (se of the current level carried by the slope)'}"
                      f", a step of {_fmt(1e3 * d['step'])} mm. "
                      + ("The step is inside the standard error of D: stop; the calibrated depth is the measured "
                         f"level D = {1e3 * d['current']:.2f} mm." if d["converged"] else
                         ("Not converged: " + ("fewer than 3 plans at the current level"
                                               if next(L["plans"] for L in d["levels"] if L["pulp_drain_m"] == d["current"]) < 3
                                               else "the step exceeds the standard error of D")
                          + f"; the next iterate is D = {_fmt(1e3 * d['value'])} mm (3 plans), and until it is run the "
                            f"production model keeps the measured level nearest the target, D = "
                            f"{1e3 * d['current']:.2f} mm."))]
    elif "drain" in cal["reasons"]:
        lines += ["", f"D: not calibrated ({cal['reasons']['drain']})."]
    f = cal.get("scratch")
    if f is not None:
        lines += ["", f"Scratch scale F0 (Weibull m = 4): Newton in log F0 on the plan-mean smooth G2 "
                      f"({f['basis']} basis) with jax gradients; the seed loads do not depend on F0, so the "
                      f"gradient through the rollout is exact from the records' seed loads.", "",
                  "| iteration | F0 (N) | mean G2 expected % | dG2/dF0 (% per N) | step (N) | method |",
                  "|---|---|---|---|---|---|"]
        for it in f["iterations"]:
            lines.append(f"| {it['iteration']} | {it['x']:.4g} | {_fmt(it['value'], 3)} | {it['slope']:.4g} | "
                         f"{it['step']:.3g} | {it['method']} |")
        se, n = f["se"], len(f["per_plan"])
        lines += ["", f"F0 = {f['value']:.4g} N"
                      f"{'' if se is None else f' ± {se:.2g} N (se over {n} plans)'}; "
                      f"per plan {', '.join(f'{x:.4g}' for x in f['per_plan'])} N. Hard G2 at that F0 per plan "
                      f"{', '.join(_fmt(g) for g in f['G2_hard_per_plan'])} % (mean {_fmt(f['G2_hard_mean'])} %"
                      f"{'' if f['G2_hard_sd'] is None else ', sd ' + _fmt(f['G2_hard_sd'])}); at the recorded "
                      f"F0 = {f['recorded_scale_N'][0]:g} N the runs gave "
                      f"{', '.join(_fmt(g) for g in f['G2_at_recorded_scale'])} %."]
    elif "scratch" in cal["reasons"]:
        lines += ["", f"F0: not calibrated ({cal['reasons']['scratch']})."]
    return lines


def prediction_lines(pr: dict | None) -> list[str]:
    """The report's prediction section from ``prediction_section``'s data."""
    if pr is None or not (pr["points_run_G1"] or pr["points_run_G2"]):
        return []
    f0 = pr["scale_N"]
    lines = ["", "## Predictions at Table 8's other 12 points ("
             + ("the centre-calibrated model, blind)" if f0 is not None else "provisional model, F0 not calibrated)"), "",
             f"G1 product basis; G2 hard, rescored at the calibrated F0 = "
             f"{'n/a' if f0 is None else f'{f0:.4g} N'} from each run's seed loads. Mean ± sd over plans.", "",
             "| run | A | B | C | plans | G1 % | Table 8 G1 % | G2 % | Table 8 G2 % |", "|---|---|---|---|---|---|---|---|---|"]
    ms = lambda v: "not run" if v[0] is None else _fmt(v[0]) + ("" if v[1] is None else " ± " + _fmt(v[1]))
    for r in pr["points"]:
        a, b, c = r["design"]
        lines.append(f"| {r['run']} | {a:g} | {b:g} | {c:g} | {r['n']} | {ms(r['G1'])} | {_fmt(r['paper_G1'])} | "
                     f"{ms(r['G2'])} | {_fmt(r['paper_G2'])} |")
    for k in ("G1", "G2"):
        n = pr[f"points_run_{k}"]
        lines += ["", f"{k} over the {n} point{'s' if n != 1 else ''} run: RMSE {_fmt(pr[f'rmse_{k}'])} points, Spearman "
                      f"rank correlation {_fmt(pr[f'spearman_{k}'])} (n/a below 3 points)."]
        lines += ["", f"| {k} effect | jaxdem | se (centre sd) | Table 8 | verdict |", "|---|---|---|---|---|"]
        for e in pr[f"effects_{k}"]:
            lines.append(f"| {e['effect']} | {_fmt(e['sim'])} | {_fmt(e['se'])} | {_fmt(e['paper'])} | "
                         f"{e['verdict'] or 'not enough points'} |")
    lines += ["", "Effects are Box-Behnken contrasts (mean where the coded factor, or the product AB, is +1 minus "
                  "where it is -1), on the simulator's points and, by the same formula, on Table 8's. A sign is stated "
                  "at 2 standard errors or more, the errors from the centre's plan-to-plan sd."]
    return lines


def _checks_table(checks: list[dict]) -> list[str]:
    """Rows of ``rsm_section``'s ``checks``: each run off Table 8's settings against the surface
    and the prototype's measurement there."""
    na = lambda v: _fmt(v) if v is not None else "not measured"
    lines = ["", "| A | B | C | plan | G1 % | surface G1 % | prototype G1 % | G2 % | surface G2 % | prototype G2 % |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for c in checks:
        a, b, cc = c["design"]
        lines.append(f"| {a:g} | {b:g} | {cc:g} | {c['plan']} | {_fmt(c['G1'])} | {_fmt(c['rsm_G1'])} | "
                     f"{na(c['prototype_G1'])} | {_fmt(c['G2'])} | {_fmt(c['rsm_G2'])} | {na(c['prototype_G2'])} |")
    return lines


def bootstrap_lines(bs: dict | None) -> list[str]:
    """How far the surface's optimum moves under re-sampling (``rsm_section``'s ``bootstrap``)."""
    if not bs:
        return []
    units = {"A": "r/min", "B": "mm", "C": "deg"}
    lines = ["", f"How far this optimum moves if the campaign were run again: {bs['n_boot']} residual-bootstrap draws "
                 "of both surfaces at once (each run's leverage-adjusted residual resampled, the same runs for G1 "
                 "and G2; the goals held), each draw's desirability optimum.", "",
             "| factor | optimum | median of the draws | 5-95 % of the draws | draws at the lower bound | at the upper bound |",
             "|---|---|---|---|---|---|"]
    for f, v in bs["factors"].items():
        lines.append(f"| {f} ({units.get(f, '')}) | {_fmt(v['base'])} | {_fmt(v['median'])} | {_fmt(v['p05'])} to "
                     f"{_fmt(v['p95'])} | {v['at_low']:.0%} | {v['at_high']:.0%} |")
    d, dd = bs["distance"], bs["desirability"]
    lines += ["", f"The draws' optima lie a median {_fmt(d['median'], 3)} coded units from this optimum (90 % within "
                  f"{_fmt(d['p90'], 3)}); their desirability on their own surfaces {_fmt(dd['median'], 3)} "
                  f"({_fmt(dd['p05'], 3)} to {_fmt(dd['p95'], 3)}), this surface's {_fmt(dd['base'], 3)}."]
    for name, pt in bs.get("points", {}).items():
        lines.append(f"The {name}'s optimum {'/'.join(_fmt(v) for v in pt['design'])} is {_fmt(pt['distance'], 3)} "
                     f"coded units away; {pt['share_as_far']:.0%} of the draws are at least as far.")
    return lines


def rsm_lines(rs: dict | None, reference: bool = True, note: str | None = None,
              title: str = "## The paper's response-surface method on jaxdem's runs") -> list[str]:
    """The report's response-surface section from ``rsm_section``'s data; ``reference``: this
    surface's optimum is the one written to rsm_optimum.json (False: another surface is, which
    ``note`` names; default the drainage extension's)."""
    if rs is None:
        return []
    lines = ["", title, ""]
    if not rs["fitted"] and rs.get("constant"):
        return lines + [f"Not fitted: {', '.join(rs['constant'])} took one value in every run."]
    if not rs["fitted"]:
        return lines + [f"Not fitted yet: {rs['settings_run']} of Table 8's {rs['settings']} settings have a run with "
                        f"G1 and G2 ({rs['runs']} runs; the full quadratic has 10 coefficients)."]
    o, p = rs["optimum"], rs["paper_optimum"]
    per = {}
    for r in rs["table"]:
        if any(r["coded"]):
            per[tuple(r["design"])] = per.get(tuple(r["design"]), 0) + 1
    lo, hi = (min(per.values()), max(per.values())) if per else (0, 0)
    each = "one run at each other setting" if hi == 1 else f"{lo}-{hi} runs (plans) at each other setting"
    measure = rs.get("measure", "load_sum")
    scored = (f"G2 rescored at F0 = {rs['scale']:.4g} N" if measure == "load_sum" else
              f"G2 (hard) on the {measure} measure at s = {rs['scale']:.4g} J")
    lines += [f"{rs['runs']} runs at Table 8's {rs['settings']} settings ({rs['centre_runs']} plans at the centre, "
              f"{each}; the paper's design has 17 runs, 5 at the centre). Full quadratic in "
              f"coded A, B, C, untransformed; {scored}.", "",
              "| response | R² | adjusted R² | predicted R² | model p | lack-of-fit p (pure-error df) |",
              "|---|---|---|---|---|---|"]
    for k, m in rs["models"].items():
        lines.append(f"| {k} | {_fmt(m['r2'], 3)} | {_fmt(m['adj_r2'], 3)} | {_fmt(m['pred_r2'], 3)} | "
                     f"{_fmt(m['p_model'], 3)} | {_fmt(m['p_lack_of_fit'], 3)} ({m['df_pure_error']}) |")
    lines += ["", "| optimum | A (r/min) | B (mm) | C (deg) | G1 % | G2 % | desirability |", "|---|---|---|---|---|---|---|",
              f"| jaxdem's runs | {_fmt(o['A'])} | {_fmt(o['B'])} | {_fmt(o['C'])} | {_fmt(o['G1'])} | {_fmt(o['G2'])} | "
              f"{_fmt(o['desirability'], 3)} |",
              f"| paper (Table 8) | {_fmt(p['A'])} | {_fmt(p['B'])} | {_fmt(p['C'])} | | | |", "",
              "Both responses minimised between the lowest and highest value of jaxdem's runs (the paper's rule with "
              "its own table). " + ("Written to experiments/results/device/rsm_optimum.json, the reference the gradient "
                                    "optimiser is checked against." if reference else
                                    note or "The fixed-depth model's surface: the adopted model is the drainage "
                                    "extension's, whose surface (section \"Extension: drainage ...\") is the "
                                    "optimiser's reference.")]
    lines += bootstrap_lines(rs.get("bootstrap"))
    if rs.get("checks"):
        lines += ["", "Runs away from Table 8's settings, against this surface's prediction and the paper's prototype:"]
        lines += _checks_table(rs["checks"])
    weak = [k for k, m in rs["models"].items() if not (m["p_model"] is not None and m["p_model"] < 0.05)]
    if weak:
        lines += ["", f"Not significant at 0.05: the {' and '.join(weak)} model{'s' if len(weak) > 1 else ''} "
                      f"(model p {', '.join(_fmt(rs['models'][k]['p_model'], 3) for k in weak)}); with one plan per "
                      "edge setting the surface is not resolved beyond the plan-to-plan scatter, and the optimum "
                      "moves with it."]
    neg = [k for k in ("G1", "G2") if o[k] < 0]
    if neg:
        lines += ["", f"The quadratic predicts {' and '.join(f'{k} {_fmt(o[k])} %' for k in neg)} at the optimum: "
                      "below zero, an extrapolation of the fitted surface, not a possible outcome (the lowest run "
                      f"gave {_fmt(min(r[neg[0]] for r in rs['table']))} %)."]
    return lines


def markdown(records, figures: dict | None = None, speed_bed: dict | None = None, budget: dict | None = None,
             drain_model: dict | None = None, scratch: dict | None = None, validation: list | None = None,
             scratch_reruns: dict | None = None) -> str:
    """The report text; every number comes from ``records``, ``speed_bed`` (``speed_bed_section``),
    ``budget`` (``budget_section``), ``drain_model`` (``drain_model_section``), ``validation``
    (``validation_section``) or the packaged paper tables."""
    sec = sections(records)
    pc = sec["paper"]
    m8, sd8, n8 = _stats(pc["table8_G1"])
    lines = ["# The separation device: production slice at the paper's protocol", "",
             f"Records: {len(records)} runs. Paper at the centre (110 r/min, 3 mm, 5 deg): Table 8 runs 13-17 G1 "
             f"{_fmt(m8)} % (sd {_fmt(sd8)}, n = {n8}), Table 5 EDEM {_fmt(pc['table5_edem_G1'])} %, prototype "
             f"{_fmt(pc['prototype_G1'])} %; Table 8 centre G2 {_fmt(_stats(pc['table8_G2'])[0])} %. Table 5 and "
             f"Table 8 are the same simulation and disagree by {_fmt(m8 - pc['table5_edem_G1'])} points.", "",
             "G1 basis: `product` (everything not sieved after the run: the seeds and the flesh left with them) "
             "is the default, because in the paper's 1 s little can cross the machine's 850 mm path at the bed's "
             "axial speed (table below) and Table 8's C = 0 runs, with no helical conveying, still report a G1. "
             "`outlet` (what crossed the seed outlet, Eq. 1 as counted there) is given too.", "",
             "## Flesh bond strength at the centre (1 s)", "",
             "| sigma_c = tau_c (Pa) | plans | G1 product % | G1 outlet % | G2 % (hard) | G2 expected % | flesh sieved "
             "| bonds broken | axial speed (m/s) | wall s | particle-steps/s |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in sec["scan"]:
        g = lambda k: row[k]["mean"]
        sd = row["G1_product"]["sd"]
        lines.append(f"| {row['strength_Pa']:.3g} | {len(row['plans'])} | {_fmt(g('G1_product'))}"
                     f"{'' if sd is None else ' ± ' + _fmt(sd)} | {_fmt(g('G1_outlet'))} | {_fmt(g('G2_product'))} | "
                     f"{_fmt(g('G2_product_smooth'))} | {_fmt(100 * row['juice_flesh_fraction'], 1)} % | "
                     f"{_fmt(100 * row['broken_bond_fraction'], 1)} % | {_fmt(g('axial_speed_m_s'), 4)} | "
                     f"{_fmt(row['wall_s'], 0)} | {_fmt(row['particle_steps_per_s'], 0)} |")
    s_prov = sec["provisional_strength_Pa"]
    if s_prov is not None:
        row = next(r for r in sec["scan"] if r["strength_Pa"] == s_prov)
        lines += ["", f"Without pulp, closest to G1 = {TARGET_G1:g} % among the strengths measured: {s_prov:.3g} Pa "
                      f"(G1 {_fmt(row['G1_product']['mean'])} %)."]
    model = sec.get("provisional_model")
    if model is not None:
        lines += ["", f"Closest to G1 = {TARGET_G1:g} % among the {model['models_measured']} centre models measured "
                      f"(strength, pulp, drain; table of variants below): {model_label(model)}, G1 "
                      f"{_fmt(model['G1_product_mean'])} %"
                      f"{'' if model['G1_product_sd'] is None else ' ± ' + _fmt(model['G1_product_sd'])} "
                      f"({model['plans']} plan{'s' if model['plans'] != 1 else ''}). "
                      + ("Its D is the calibrated one (the secant at the centre stops on it, section below); the "
                         "sweeps and predictions below use it, with G2 rescored at the calibrated F0 in the "
                         "predictions." if _calibrated_is(sec, model) else
                         "**Provisional**: chosen at one condition among the models measured, not calibrated; the "
                         "sweeps below use it.")]
        from .separator import PRODUCTION
        lo = min(v["G1_product"][0] for v in sec["variants"] if v["G1_product"][0] is not None
                 and v["config"] == PRODUCTION.name and v["cohesion_scale"] is None)
        lines.append(f"Lowest centre G1 of the production geometry: {_fmt(lo)} % "
                     f"({'below' if lo < 10 else 'not below'} 10 %).")
        v = _stats([a["axial_speed_m_s"] for a in sec.get("axial", []) if a["angle"] == CENTRE[2]])[0]
        if v is not None and v > 0:
            lines.append(f"At the bed's axial speed {_fmt(v, 4)} m/s the machine's 0.850 m path takes "
                         f"{_fmt(0.850 / v, 1)} s, against the paper's 1 s of simulated time.")
    lines += calibration_lines(sec.get("calibration"))
    lines += prediction_lines(sec.get("predictions"))
    lines += rsm_lines(sec.get("rsm"), reference=not (drain_model and drain_model.get("adopted")))
    if sec.get("axial"):
        lines += ["", "## The bed's axial speed against C (provisional model)", "", "| C (deg) | plan | axial speed (m/s) |",
                  "|---|---|---|"]
        lines += [f"| {a['angle']:g} | {a['plan']} | {_fmt(a['axial_speed_m_s'], 4)} |"
                  for a in sorted(sec["axial"], key=lambda a: (a["angle"], a["plan"]))]
    if sec["sweeps"]:
        lines += ["", "## One-factor sweeps with the provisional model (product basis)", "",
                  "| factor | outcome | change low -> high | verdict |", "|---|---|---|---|"]
        for j in sec["sweeps"]:
            lines.append(f"| {j['factor']} | {j['key']} | {_fmt(j.get('delta'))} | {j.get('verdict', '')} |")
    lines += budget_lines(budget)
    if speed_bed:
        model = provisional_model(records)
        lines += speed_bed_lines(speed_bed, broken_share(_at_model(records, model) if model else records,
                                                          [r["speed_rpm"] for r in speed_bed["rows"]]))
        lines += drain_lines(speed_bed.get("drain", []))
    lines += drain_model_lines(drain_model)
    lines += scratch_measure_lines(scratch)
    lines += scratch_measure_lines(scratch_reruns, reference=False, title=(
        "## Scratch rule on re-runs: the two scraper measures beside the first three"))
    if sec.get("sensitivity"):
        lines += ["", "## Sensitivity: Table 3's flesh cohesion (JKR surface energy of flesh-flesh and seed-flesh)", "",
                  "| x Table 3 | sigma_c (Pa) | plan | G1 product % | G2 % | same run with Table 3: G1 % | G2 % |",
                  "|---|---|---|---|---|---|---|"]
        for x in sec["sensitivity"]:
            lines.append(f"| {x['cohesion_scale']:g} | {x['strength_Pa']:.3g} | {x['plan']} | {_fmt(x['G1_product'])} | "
                         f"{_fmt(x['G2_product'])} | {_fmt(x['baseline_G1_product'])} | {_fmt(x['baseline_G2_product'])} |")
    if sec.get("variants"):
        lines += ["", "## Model variants at the centre (110 r/min, 3 mm, 5 deg, 1 s)", ""] + variants_table(sec)
    if sec.get("holes"):
        h = sec["holes"]
        lines += ["", "## Hole rows along the axis (`slice-axial`) against rows round the circumference (`slice`)", "",
                  "With rows round the circumference (the default pattern) a sphere sliding round the screen at an "
                  "axial position between two rows never comes over a hole; with the same 60-degree pattern turned "
                  "by 90 deg every circumferential line meets holes. Same open area, same load per metre.", "",
                  "| sigma_c (Pa) | plan | slice-axial G1 product % | G2 % | flesh sieved | slice G1 product % (same plan) "
                  "| flesh sieved |", "|---|---|---|---|---|---|---|"]
        for x in h:
            bj = x["baseline_juice_flesh_fraction"]
            lines.append(f"| {x['strength_Pa']:.3g} | {x['plan']} | {_fmt(x['G1_product'])} | {_fmt(x['G2_product'])} | "
                         f"{_fmt(100 * x['juice_flesh_fraction'], 1)} % | {_fmt(x['baseline_G1_product'])} | "
                         f"{'n/a' if bj is None else _fmt(100 * bj, 1) + ' %'} |")
        g_ax = _stats([x["G1_product"] for x in h])
        g_sl = _stats([x["baseline_G1_product"] for x in h if x["baseline_G1_product"] is not None])
        lines += ["", f"Mean G1 product: slice-axial {_fmt(g_ax[0])} % (sd {_fmt(g_ax[1])}, n = {g_ax[2]}), slice "
                      f"{_fmt(g_sl[0])} % (sd {_fmt(g_sl[1])}, n = {g_sl[2]})."]
        scan = {row["strength_Pa"]: row for row in sec["scan"]}
        ref = scan.get(h[0]["strength_Pa"])
        if ref is not None and ref["G1_product"]["sd"] is not None and g_ax[0] is not None and g_sl[0] is not None:
            d, sd, n = g_ax[0] - g_sl[0], ref["G1_product"]["sd"], ref["G1_product"]["n"]
            lines.append(f"Difference {_fmt(d)} points against the slice's plan-to-plan sd {_fmt(sd)} ({n} plans at "
                         f"{h[0]['strength_Pa']:.3g} Pa): " + ("within twice the scatter: the hole pattern's orientation "
                         "is not what holds the flesh back." if abs(d) <= 2 * sd else "beyond twice the scatter."))
    if sec.get("validation"):
        lines += ["", "## The open-inlet drum3 against the closed slice (no pulp)", "",
                  "drum3 has the open inlet and chute of `slice` over its length, the closed slice has neither: the "
                  "inlets differ, so this is not the like-for-like check; that is drum3-closed (next section).", "",
                  "| time (s) | sigma_c (Pa) | drum3 flesh through the screen (kg/m^2) | slice (mean, sd) | "
                  "drum3 axial speed (m/s) | slice (mean, sd) | slice plans |", "|---|---|---|---|---|---|---|"]
        for v in sec["validation"]:
            sj, ss = v["slice_juice_per_area_kg_m2"], v["slice_axial_speed_m_s"]
            lines.append(f"| {v['time_s']:g} | {v['strength_Pa']:.3g} | {_fmt(v['drum3_juice_per_area_kg_m2'], 4)} | "
                         f"{_fmt(sj[0], 4)}, {_fmt(sj[1], 4)} | {_fmt(v['drum3_axial_speed_m_s'], 4)} | "
                         f"{_fmt(ss[0], 4)}, {_fmt(ss[1], 4)} | {v['slice_plans']} |")
        lines.append("")
        lines.append("One drum3 run: the agreement can only be judged against the slice's plan-to-plan scatter, "
                     "not the drum's own (one plan).")
    lines += validation_lines(validation or [])
    if figures:
        lines += [""] + [f"![{k}]({v})" for k, v in figures.items()]
    return "\n".join(lines) + "\n"


#: the speed-bed quantities whose change from the lowest to the highest speed is judged against the plans
SPEED_BED_JUDGED = ("k_late", "flesh_depth_p50_mm", "flesh_within_10mm_share")


def speed_bed_verdict(lo: dict, hi: dict, key: str) -> str:
    """'resolved' when |hi - lo| exceeds twice the standard error of the difference of the two
    plan means (sd_i^2 / n_i summed, each sd over that speed's plans), with 3 plans or more at
    both; otherwise 'not resolved' (with the reason when plans are missing)."""
    n0, n1 = len(lo["plans"]), len(hi["plans"])
    if min(n0, n1) < 3 or lo.get(f"{key}_sd") is None or hi.get(f"{key}_sd") is None:
        return "not resolved (fewer than 3 plans)"
    se = math.sqrt(lo[f"{key}_sd"] ** 2 / n0 + hi[f"{key}_sd"] ** 2 / n1)
    return "resolved" if abs(hi[key] - lo[key]) > 2.0 * se else "not resolved"


def speed_bed_section(doc: dict, screen_radius: float, t_late: float = 0.5) -> dict | None:
    """Where the flesh is against speed, from ``experiments.screen_layer`` output (``doc``: run
    name -> its census ``snapshots`` and ``bed``, with ``design``, ``outcomes``, ``pulp_drain_m``).
    Per speed (runs grouped by A; their plans listed): G1 mean and sd over plans; the flesh
    spheres' late decay rate k = ln(n(t_late) / n(end)) / (end - t_late) (1/s, from the counts
    left inside); averaged over the snapshots at t >= ``t_late`` and then over plans: the flesh's
    depth inside the screen (10th, 50th, 90th percentile, mm), its share within 10 mm of the
    screen and above the axis, the seed bed's median depth, and the seeds' median tangential
    speed over omega (R_s - that depth) (1: the bed turns with the roller); the Froude number
    omega^2 R_s / g (above 1 a bed turning with the roller is pressed on the screen all round)."""
    by = {}
    for name, run in doc.items():
        d = run.get("design") or {}
        if "speed_rpm" in d and run.get("bed"):
            by.setdefault(float(d["speed_rpm"]), []).append(run)
    if len(by) < 2:
        return None
    rows = []
    for a in sorted(by):
        runs = sorted(by[a], key=lambda r: r["design"]["plan"])
        omega = a * 2.0 * math.pi / 60.0
        per = []
        for r in runs:
            late = [(c, b) for c, b in zip(r["snapshots"], r["bed"]) if c["time_s"] >= t_late - 1e-9 and b["flesh"]["count"]]
            if not late:
                continue
            f = [b["flesh"] for _, b in late]
            sd = [b["seed"] for _, b in late if b["seed"]["count"]]
            n0, n1 = late[0][1]["flesh"]["count"], late[-1][1]["flesh"]["count"]
            t0, t1 = late[0][0]["time_s"], late[-1][0]["time_s"]
            ride = [x["tangential_speed_p50_m_s"] / (omega * (screen_radius - 1e-3 * x["depth_p50_mm"])) for x in sd]
            per.append({"plan": r["design"]["plan"], "G1": (r.get("outcomes") or {}).get("G1"),
                        "k_late": math.log(n0 / n1) / (t1 - t0) if t1 > t0 and n1 > 0 else None,
                        **{f"flesh_depth_p{q}_mm": float(np.mean([x[f"depth_p{q}_mm"] for x in f])) for q in (10, 50, 90)},
                        "flesh_within_10mm_share": float(np.mean([c["flesh_within_10mm"] / b["flesh"]["count"]
                                                                   for c, b in late])),
                        "flesh_above_axis_share": float(np.mean([x["above_axis_share"] for x in f])),
                        "seed_depth_p50_mm": float(np.mean([x["depth_p50_mm"] for x in sd])) if sd else None,
                        "seed_ride_ratio": float(np.mean(ride)) if ride else None})
        if not per:
            continue
        mean = lambda k: (float(np.mean([x[k] for x in per if x[k] is not None]))
                          if any(x[k] is not None for x in per) else None)
        g1 = [x["G1"] for x in per if x["G1"] is not None]
        rows.append({"speed_rpm": a, "plans": [x["plan"] for x in per], "froude": omega ** 2 * screen_radius / 9.81,
                     "G1_mean": float(np.mean(g1)) if g1 else None,
                     "G1_sd": float(np.std(g1, ddof=1)) if len(g1) > 1 else None,
                     **{k: mean(k) for k in ("k_late", "flesh_depth_p10_mm", "flesh_depth_p50_mm", "flesh_depth_p90_mm",
                                              "flesh_within_10mm_share", "flesh_above_axis_share", "seed_depth_p50_mm",
                                              "seed_ride_ratio")},
                     **{f"{k}_sd": (float(np.std([x[k] for x in per if x[k] is not None], ddof=1))
                                    if sum(x[k] is not None for x in per) > 1 else None)
                        for k in SPEED_BED_JUDGED},
                     "per_plan": per})
    drains = {r.get("pulp_drain_m") for r in doc.values()}
    return {"rows": rows, "t_late_s": t_late, "pulp_drain_mm": 1e3 * drains.pop() if len(drains) == 1 and None not in drains else None}


def broken_share(records, speeds, gap: float = 3.0, angle: float = 5.0) -> dict:
    """Per speed: the mean over the records at (speed, ``gap``, ``angle``) of the share of flesh
    bonds broken by the end (``series.broken_bonds[-1] / bonds_total``) and the records counted."""
    out = {}
    for a in speeds:
        v = [r["series"]["broken_bonds"][-1] / r["bonds_total"] for r in records
             if design_of(r) == (a, gap, angle) and r.get("series") and r.get("bonds_total")]
        out[a] = {"share": float(np.mean(v)) if v else None, "runs": len(v)}
    return out


def speed_bed_lines(sec: dict | None, broken: dict | None = None) -> list[str]:
    """The report's lines for ``speed_bed_section`` and ``broken_share`` (numbers from the data only)."""
    if not sec or not sec["rows"]:
        return []
    f = _fmt
    lines = ["", "## Why G1 rises with speed here: where the flesh is (snapshots every 50 ms)", "",
             "`python -m experiments.screen_layer RUN.h5 ... --out experiments/results/device/checks/screen_layer_speed.json` "
             "on runs written by `experiments.separator --out RUN.h5 --snapshot-every 0.05` (B = 3 mm, C = 5 deg, "
             f"provisional model); columns after k averaged over the snapshots from {sec['t_late_s']:g} s on, then over "
             "plans (`report.speed_bed_section`).", "",
             "| A (r/min) | plans | omega^2 R_s / g | G1 (%) | flesh decay k (1/s) | flesh depth p10 / p50 / p90 (mm) | "
             "flesh within 10 mm | flesh above the axis | seed bed depth p50 (mm) | seeds' speed / roller's |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sec["rows"]:
        g1 = f(r["G1_mean"]) + ("" if r["G1_sd"] is None else f" +- {f(r['G1_sd'])}")
        lines.append(f"| {r['speed_rpm']:g} | {len(r['plans'])} | {f(r['froude'])} | {g1} | {f(r['k_late'])} | "
                     f"{f(r['flesh_depth_p10_mm'], 1)} / {f(r['flesh_depth_p50_mm'], 1)} / {f(r['flesh_depth_p90_mm'], 1)} | "
                     f"{f(r['flesh_within_10mm_share'], 3)} | {f(r['flesh_above_axis_share'])} | "
                     f"{f(r['seed_depth_p50_mm'], 1)} | {f(r['seed_ride_ratio'])} |")
    lo, hi = sec["rows"][0], sec["rows"][-1]
    d = sec["pulp_drain_mm"]
    b = broken or {}
    shares = [b[r["speed_rpm"]] for r in (lo, hi) if b.get(r["speed_rpm"], {}).get("share") is not None]
    if len(shares) == 2:
        lines += ["", f"Flesh bonds broken by 1 s (all plans of the campaign at these designs): {f(100 * shares[0]['share'], 1)} % "
                  f"at {lo['speed_rpm']:g} r/min ({shares[0]['runs']} runs), {f(100 * shares[1]['share'], 1)} % at "
                  f"{hi['speed_rpm']:g} r/min ({shares[1]['runs']} runs)."
                  + (" The paper's mechanism for G1 falling with speed (faster scrapers break more flesh) has nothing left "
                     "to act on in this model at the provisional strength: G1 here is set by how fast the broken flesh "
                     "(pulp) reaches the screen and drains." if min(x["share"] for x in shares) >= 0.99 else "")]
    v = {k: speed_bed_verdict(lo, hi, k) for k in SPEED_BED_JUDGED}
    lines += ["", f"From {lo['speed_rpm']:g} to {hi['speed_rpm']:g} r/min the flesh's late decay rate goes from "
              f"{f(lo['k_late'])} to {f(hi['k_late'])} 1/s ({v['k_late']}: 2 standard errors of the difference of the "
              f"plan means) and G1 from {f(lo['G1_mean'])} to {f(hi['G1_mean'])} %; the flesh's median depth from "
              f"{f(lo['flesh_depth_p50_mm'], 1)} to {f(hi['flesh_depth_p50_mm'], 1)} mm ({v['flesh_depth_p50_mm']}), its "
              f"share within 10 mm of the screen from {f(lo['flesh_within_10mm_share'], 3)} to "
              f"{f(hi['flesh_within_10mm_share'], 3)} ({v['flesh_within_10mm_share']}). "
              f"The seeds turn with the roller at both (speed ratio {f(lo['seed_ride_ratio'])} and "
              f"{f(hi['seed_ride_ratio'])}); at {hi['speed_rpm']:g} r/min (omega^2 R_s / g {f(hi['froude'])}) their bed is "
              f"{f(hi['seed_depth_p50_mm'], 1)} mm deep (median; {f(lo['seed_depth_p50_mm'], 1)} mm at {lo['speed_rpm']:g}) "
              f"and the flesh left lies {f(hi['flesh_depth_p10_mm'], 1)}-{f(hi['flesh_depth_p90_mm'], 1)} mm inside the "
              f"screen (10th-90th percentile; {f(lo['flesh_depth_p10_mm'], 1)}-{f(lo['flesh_depth_p90_mm'], 1)} mm at "
              f"{lo['speed_rpm']:g})"
              + (": a thinner layer resting on the turning seed bed rather than spread through the compartments."
                 if (hi["flesh_depth_p90_mm"] - hi["flesh_depth_p10_mm"]) < (lo["flesh_depth_p90_mm"] - lo["flesh_depth_p10_mm"])
                 else ".")
              + ("" if d is None else
                 f" Pulp drains only from within {f(d, 2)} mm of the screen over a hole (the drain depth calibrated at "
                 "the centre), a hard distance that does not depend on how hard the bed is pressed against the screen. "
                 "Candidate cause, not yet tested: real juice flows through the seed bed under a centrifugal head that "
                 "grows with omega^2 (Darcy flow), which would make drainage faster at higher speed; this rule has no such "
                 "term.")]
    return lines


def drain_sensitivity(runs) -> list[dict]:
    """G1 (mean, sd, plans) per (speed, pulp drain depth) over full-run records ``runs`` (the
    speed checks' own runs, one gap and angle), sorted by depth then speed."""
    by = {}
    for r in runs:
        d = r["design"]
        if r.get("G1") is not None and d.get("pulp_drain_m") is not None:
            by.setdefault((round(1e3 * d["pulp_drain_m"], 2), d["speed_rpm"]), []).append(r["G1"])
    return [{"drain_mm": dm, "speed_rpm": a, "plans": len(v), "G1_mean": float(np.mean(v)),
             "G1_sd": float(np.std(v, ddof=1)) if len(v) > 1 else None} for (dm, a), v in sorted(by.items())]


def drain_lines(rows: list[dict]) -> list[str]:
    """The report's lines for ``drain_sensitivity`` (only when more than one depth was run)."""
    depths = sorted({r["drain_mm"] for r in rows})
    if len(depths) < 2:
        return []
    lines = ["", "Sensitivity of the speed effect to the drain depth D (the speed checks' own runs, "
             "`experiments/results/device/checks/speed/*.json`; D in seed thicknesses of 3.56 mm: 3 is the "
             "provisional model's, 4 one more):", "", "| D (mm) | A (r/min) | plans | G1 (%) |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['drain_mm']:g} | {r['speed_rpm']:g} | {r['plans']} | {_fmt(r['G1_mean'])}"
                     + ("" if r["G1_sd"] is None else f" +- {_fmt(r['G1_sd'])}") + " |")
    parts = []
    for dm in depths:
        rs = sorted((r for r in rows if r["drain_mm"] == dm), key=lambda r: r["speed_rpm"])
        if len(rs) >= 2:
            parts.append(f"at D = {dm:g} mm G1 changes by {_fmt(rs[-1]['G1_mean'] - rs[0]['G1_mean'])} points from "
                         f"{rs[0]['speed_rpm']:g} to {rs[-1]['speed_rpm']:g} r/min")
    if parts:
        text = "; ".join(parts)
        lines += ["", text[0].upper() + text[1:] + "."]
    return lines


#: the issue's budget for one production run of the paper's protocol on this machine (s)
RUN_BUDGET_S = 600.0


def budget_section(records, alone) -> dict | None:
    """Wall time of full production runs (``records``: 1 s runs of one model, any loading of the
    machine: n, min, median, max, how many within ``RUN_BUDGET_S``) and of the runs made alone
    on the otherwise idle machine (``alone``: records from ``checks/timing``; wall, build and
    first segment s, particle-steps/s, peak RSS MB)."""
    walls = [r["performance"]["wall_s"] for r in records
             if r.get("performance", {}).get("wall_s") is not None and r["design"].get("time_s") == 1.0]
    if not walls and not alone:
        return None
    out = {"budget_s": RUN_BUDGET_S, "runs": len(walls)}
    if walls:
        out.update({"min_s": float(min(walls)), "median_s": float(np.median(walls)), "max_s": float(max(walls)),
                    "within": int(sum(w <= RUN_BUDGET_S for w in walls))})
    out["alone"] = [{"design": list(design_of(r)), "plan": r["design"]["plan"],
                     **{k: r["performance"].get(k) for k in ("wall_s", "build_s", "first_segment_s",
                                                            "particle_steps_per_s", "peak_rss_mb")}}
                    for r in alone]
    return out


def budget_lines(b: dict | None) -> list[str]:
    """The report's lines for ``budget_section``."""
    if not b:
        return []
    lines = ["", "## The 10-minute budget for one run of the paper's protocol", ""]
    if b["runs"]:
        lines.append(f"Over the {b['runs']} full 1 s production runs on record (each timed with the engine and the "
                     "machine load of its day: campaigns run two at a time, one per core, and the older records predate "
                     f"the later speed work): wall time {_fmt(b['min_s'], 0)} to {_fmt(b['max_s'], 0)} s, median "
                     f"{_fmt(b['median_s'], 0)} s; {b['within']} of {b['runs']} within {b['budget_s']:.0f} s.")
    for a in b["alone"]:
        d = a["design"]
        lines.append(f"One run alone on the otherwise idle machine ({d[0]:g} r/min, {d[1]:g} mm, {d[2]:g} deg, plan "
                     f"{a['plan']}; `experiments/results/device/checks/timing/`): {_fmt(a['wall_s'], 0)} s in all, of "
                     f"which {_fmt(a['build_s'], 0)} s building and {_fmt(a['first_segment_s'], 0)} s to the end of the first "
                     f"segment (compilation), {_fmt(a['particle_steps_per_s'], 0)} particle-steps/s after it, peak RSS "
                     f"{_fmt(a['peak_rss_mb'], 0)} MB.")
    return lines


def drain_exponent_of(r) -> float:
    """A record's drain exponent beta (0 where it predates the option: the fixed depth)."""
    return float(r["design"].get("pulp_drain_exponent") or 0.0)


def drain_model_section(records, checks, model: dict | None, scale: float | None) -> dict | None:
    """The drainage extension (``separator.drain_depth``): beta calibrated on the speed effect at
    3 mm, 5 deg (``calibration.drain_exponent`` over the speed checks' fixed-depth runs and the
    ``checks`` records, ``checks/drain_exponent/``), then Table 8 predicted with the measured beta
    nearest the target: the settings at 110 r/min from the production records (D = D_c there
    whatever beta, so they are the extended model's runs bit for bit) and the settings at 70 and
    150 r/min from ``checks`` at that beta; ``prediction_section`` and ``rsm_section`` on that set,
    beside the same on the fixed-depth records. None without a model, a scale or two beta levels."""
    if model is None or scale is None or model.get("pulp_drain_m") is None:
        return None
    from ..errors import ConfigError
    from . import calibration as cal
    same = lambda r: _model(r) == (model["strength_Pa"], model["pulp_cohesion"], model["pulp_drain_m"])
    try:
        c = cal.drain_exponent(list(records) + list(checks), model["pulp_drain_m"], keep=same)
    except ConfigError as e:
        return {"calibration": None, "reason": str(e)}
    beta = c["current"]
    from .separator import PRODUCTION
    ref = PRODUCTION.pulp_drain_speed
    settings = {t["design"] for t in _table8_rows()}
    at_ref = [r for r in _at_model(records, model) if design_of(r)[0] == ref and design_of(r) in settings]
    # every run with beta off the reference speed: at Table 8's settings it is a prediction, elsewhere
    # (the calibration's speed ends, the paper's optimum) rsm_section scores it against the surface
    off_all = [r for r in checks if _production(r) and same(r) and drain_exponent_of(r) == beta and design_of(r)[0] != ref]
    off = [r for r in off_all if design_of(r) in settings]
    ext = at_ref + off
    fixed = prediction_section(records, model, scale)
    pred = prediction_section(ext, model, scale)
    from .separator import bed_acceleration
    accel = lambda rpm: float(bed_acceleration(rpm, PRODUCTION.dims.screen_radius))
    speeds = {a: 1e3 * model["pulp_drain_m"] * (accel(a) / accel(ref)) ** beta for a in (70.0, ref, 150.0)}
    from .calibration import calibrated_model
    cm = calibrated_model()
    adopted = beta != 0.0 and cm.pulp_drain_exponent == beta
    scratch_adopted = cm.scratch_measure != "load_sum"
    # like for like at the 8 settings off the reference speed: plan 0 of each model (the fixed
    # depth has one plan there), and the beta runs' plan means; a model exact in expectation
    # scores about the centre's plan-to-plan sd / sqrt(plans) (Table 8's own sd is 0.17)
    paper = {t["design"]: t["G1"] for t in _table8_rows()}
    fixed_off = [r for r in _at_model(records, model) if design_of(r) in settings and design_of(r)[0] != ref]

    def rmse(recs, plan=None):
        by = {}
        for r in recs:
            if r.get("G1_product") is not None and (plan is None or r["design"]["plan"] == plan):
                by.setdefault(design_of(r), []).append(float(r["G1_product"]))
        if not by:
            return None, 0, 0
        err = [np.mean(v) - paper[d] for d, v in by.items()]
        return float(np.sqrt(np.mean(np.square(err)))), len(by), min(len(v) for v in by.values())
    sd = (fixed or {}).get("centre", {}).get("G1", (None, None, 0))[1]
    like = {"fixed_plan0": rmse(fixed_off, 0), "beta_plan0": rmse(off, 0), "beta_mean": rmse(off),
            "centre_sd": sd}
    return {"calibration": c, "beta": beta, "reference_rpm": ref, "drain_mm": speeds, "adopted": adopted,
            "scratch_adopted": scratch_adopted,
            "off_reference": like,
            "runs_off_reference": len(off), "prediction": pred, "fixed": fixed,
            "rsm": rsm_section(at_ref + off_all, model, scale), "rsm_fixed": rsm_section(records, model, scale)}


def drain_model_at(out_dir, records, sec: dict | None = None) -> dict | None:
    """``drain_model_section`` over the checks under ``out_dir`` (``checks/speed``,
    ``checks/drain_exponent``) with the records' provisional model and calibrated F0."""
    sec = sec or sections(records)
    scratch = sec["calibration"].get("scratch")
    checks = load(Path(out_dir) / "checks" / "speed") + load(Path(out_dir) / "checks" / "drain_exponent")
    return drain_model_section(records, checks, sec["provisional_model"], scratch["value"] if scratch else None)


def drain_model_lines(sec: dict | None) -> list[str]:
    """The report's lines for ``drain_model_section``."""
    if not sec:
        return []
    lines = ["", "## Extension: drainage that grows with the bed's normal acceleration", ""]
    c = sec.get("calibration")
    if c is None:
        return lines + [f"Not calibrated: {sec.get('reason')}"]
    p = c["paper"]
    lines += ["The fixed drain depth D_c lets pulp sieve only within a set distance of the screen, whatever presses "
              "its juice through the seed layer. The extension (`separator.drain_depth`): "
              "D = D_c [(g + w² R_s) / (g + w_c² R_s)]^beta, the bed's largest normal acceleration on the screen "
              f"(the bed turns with the roller) normalised at the speed D_c was calibrated at ({sec['reference_rpm']:g} "
              "r/min), so every run at that speed is unchanged bit for bit. Darcy flow through a layer of fixed "
              "permeability gives beta = 1. beta is set on one condition: the paper's speed effect on the centre line, "
              f"Table 8's A contrast {_fmt(p['effect_pct'])} points (= G1(150, 3, 5) - G1(70, 3, 5) of its quadratic "
              f"fit; its four equal-(B, C) pairs {', '.join(_fmt(v) for v in p['pairs_pct'])}, sd {_fmt(p['pairs_sd_pct'])}).",
              "", "| beta | plans | G1 at 70 r/min % | G1 at 150 r/min % | speed effect (points) | se |",
              "|---|---|---|---|---|---|"]
    for L in c["levels"]:
        lines.append(f"| {L['beta']:g} | {len(L['plans'])} | {_fmt(L['G1_lo_mean'])} | {_fmt(L['G1_hi_mean'])} | "
                     f"{_fmt(L['effect_mean'])} | {_fmt(L['effect_se'])} |")
    lines.append(f"| Table 8 (quadratic fit) | | {_fmt(p['fit_G1_lo_pct'])} | {_fmt(p['fit_G1_hi_pct'])} | "
                 f"{_fmt(p['effect_pct'])} | |")
    lines += ["", "Only the difference is calibrated; the two ends' levels (the centre's D_c fixed) are a check."]
    lines += ["", f"Secant (paired by plan, the step stops within se(beta)): next beta {_fmt(c['value'], 3)} "
                  f"(se {_fmt(c['se'], 3)}), from the measured level nearest the target, beta {c['current']:g} "
                  f"({'converged' if c['converged'] else 'not converged: the step exceeds se(beta)'}). "
                  f"At beta {sec['beta']:g}: D = {', '.join(f'{v:.2f} mm at {a:g}' for a, v in sec['drain_mm'].items())} r/min."]
    pr, fx = sec["prediction"], sec["fixed"]
    if pr is None or fx is None:
        return lines
    lines += ["", f"Table 8 predicted with beta {sec['beta']:g} (settings at 70 and 150 r/min run with it: "
                  f"{sec['runs_off_reference']} runs; at 110 r/min the production runs), against the fixed depth (beta 0):",
              "", "| run | A | B | C | Table 8 G1 % | beta 0 G1 % (plans) | "
                  f"beta {sec['beta']:g} G1 % (plans) |", "|---|---|---|---|---|---|---|"]
    by0 = {q["run"]: q for q in fx["points"]}
    for q in pr["points"]:
        q0 = by0[q["run"]]
        a, b, cc = q["design"]
        lines.append(f"| {q['run']} | {a:g} | {b:g} | {cc:g} | {_fmt(q['paper_G1'])} | {_fmt(q0['G1'][0])} ({q0['n']}) | "
                     f"{_fmt(q['G1'][0])} ({q['n']}) |")
    lines += ["", "| G1 over Table 8's 12 edge settings | beta 0 | beta " + f"{sec['beta']:g} |", "|---|---|---|",
              f"| settings run | {fx['points_run_G1']} | {pr['points_run_G1']} |",
              f"| RMSE against Table 8 (points) | {_fmt(fx['rmse_G1'])} | {_fmt(pr['rmse_G1'])} |",
              f"| Spearman rho against Table 8 | {_fmt(fx['spearman_G1'])} | {_fmt(pr['spearman_G1'])} |"]
    lk = sec.get("off_reference") or {}
    if lk.get("fixed_plan0") and lk["fixed_plan0"][1]:
        f0, b0, bm = lk["fixed_plan0"], lk["beta_plan0"], lk["beta_mean"]
        sd = lk.get("centre_sd")
        lines += ["", "Like for like at the settings off " + f"{sec['reference_rpm']:g} r/min (RMSE against Table 8, points; "
                  "settings, plans each):", "",
                  "| fixed depth, plan 0 | beta " + f"{sec['beta']:g}, plan 0 | beta {sec['beta']:g}, plan mean | "
                  "floor of a model exact in expectation: one plan | that many plans |", "|---|---|---|---|---|",
                  f"| {_fmt(f0[0])} ({f0[1]}) | {_fmt(b0[0])} ({b0[1]}) | {_fmt(bm[0])} ({bm[1]} x {bm[2]}) | "
                  f"{_fmt(sd)} | {_fmt(sd / math.sqrt(bm[2]) if sd is not None and bm[2] else None)} |", "",
                  "The floor is the centre's plan-to-plan sd of G1 (over sqrt(plans) for a plan mean): the scatter "
                  "of the model's own mixture plans, which Table 8's single EDEM runs do not have (its centre sd is "
                  "0.17)."]
    e0 = {e["effect"]: e for e in fx["effects_G1"]}
    lines += ["", "| G1 effect | Table 8 | beta 0 (verdict) | beta " + f"{sec['beta']:g} (verdict) |", "|---|---|---|---|"]
    for e in pr["effects_G1"]:
        f0 = e0[e["effect"]]
        lines.append(f"| {e['effect']} | {_fmt(e['paper'])} | {_fmt(f0['sim'])} ({f0['verdict']}) | "
                     f"{_fmt(e['sim'])} ({e['verdict']}) |")
    g0 = {e["effect"]: e for e in fx["effects_G2"]}
    lines += ["", f"G2 (rescored at F0 = {pr['scale_N']:.4g} N, calibrated at the centre; beta acts on pulp, not on "
                  "seeds, so G2 moves only through the bed it leaves): RMSE against Table 8 "
                  f"{_fmt(fx['rmse_G2'])} (beta 0) and {_fmt(pr['rmse_G2'])} (beta {sec['beta']:g}), Spearman rho "
                  f"{_fmt(fx['spearman_G2'])} and {_fmt(pr['spearman_G2'])}; effects (Table 8 / beta 0 / beta "
                  f"{sec['beta']:g}): " + "; ".join(
                      f"{e['effect']} {_fmt(e['paper'])} / {_fmt(g0[e['effect']]['sim'])} ({g0[e['effect']]['verdict']}) / "
                      f"{_fmt(e['sim'])} ({e['verdict']})" for e in pr["effects_G2"]) + ".",
              "", "Effects are Box-Behnken contrasts over the edge settings with se from the centre's plan-to-plan "
                  "sd. beta was set on A's effect on the centre line (3 mm, 5 deg), not on these settings, so every contrast "
                  "here, A's included, is a prediction."]
    rs, r0 = sec.get("rsm"), sec.get("rsm_fixed")
    if rs and rs.get("fitted") and r0 and r0.get("fitted"):
        o, o0, pp = rs["optimum"], r0["optimum"], rs["paper_optimum"]
        lines += ["", "| RSM optimum (desirability, both minimised) | A (r/min) | B (mm) | C (deg) | G1 % | G2 % | G1 model p |",
                  "|---|---|---|---|---|---|---|",
                  f"| beta 0 | {_fmt(o0['A'])} | {_fmt(o0['B'])} | {_fmt(o0['C'])} | {_fmt(o0['G1'])} | {_fmt(o0['G2'])} | "
                  f"{_fmt(r0['models']['G1']['p_model'], 3)} |",
                  f"| beta {sec['beta']:g} | {_fmt(o['A'])} | {_fmt(o['B'])} | {_fmt(o['C'])} | {_fmt(o['G1'])} | {_fmt(o['G2'])} | "
                  f"{_fmt(rs['models']['G1']['p_model'], 3)} |",
                  f"| paper | {_fmt(pp['A'])} | {_fmt(pp['B'])} | {_fmt(pp['C'])} | | | |"]
        if rs.get("checks"):
            lines += ["", f"Runs with beta {sec['beta']:g} away from Table 8's settings, against its surface and the "
                          "paper's prototype:"]
            lines += _checks_table(rs["checks"])
        lines += ["", f"The beta {sec['beta']:g} surface: {rs['runs']} runs at Table 8's {rs['settings']} settings "
                      f"({rs['centre_runs']} at the centre). "
                      + (f"beta {sec['beta']:g} is the adopted model's (jaxdem/data/calibrated_model.json): this "
                         "optimum is written to experiments/results/device/rsm_optimum.json, the reference the "
                         "gradient optimiser is checked against." if sec.get("adopted") and not sec.get("scratch_adopted")
                         else f"beta {sec['beta']:g} is the adopted model's, with G2 on the peak-force rule: this "
                         "optimum is written to experiments/results/device/rsm_optimum_peak_force.json; the adopted "
                         "scratch measure's surface (section \"Scratch rule ...\") is the optimiser's reference."
                         if sec.get("adopted") else
                         "Not adopted: the fixed-depth surface above stays the optimiser's reference.")]
    return lines


def figures(records, out_dir) -> dict:
    """PNG figures from the records: G1 against strength, flesh passage over time (Figure 12
    analogue), the sweeps with error bars. Returns {title: file name}."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    made = {}
    sec = sections(records)
    if sec["scan"]:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        s = [r["strength_Pa"] for r in sec["scan"]]
        g = [r["G1_product"]["mean"] for r in sec["scan"]]
        e = [r["G1_product"]["sd"] or 0.0 for r in sec["scan"]]
        ax.errorbar(s, g, yerr=e, marker="o", capsize=3, label="jaxdem slice, product")
        m8 = np.mean(sec["paper"]["table8_G1"])
        ax.axhline(m8, color="k", ls="--", label=f"paper Table 8 centre ({m8:.2f} %)")
        ax.set_xscale("log")
        ax.set_xlabel("flesh bond strength (Pa)")
        ax.set_ylabel("G1 at the centre (%)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / "g1_vs_strength.png", dpi=120)
        plt.close(fig)
        made["G1 against flesh bond strength"] = "g1_vs_strength.png"
    centre = [r for r in records if design_of(r) == CENTRE and r["design"].get("time_s") == 1.0]
    if centre:
        fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
        for r in centre:
            t = np.asarray(r["series"]["time"])
            cfg, jkr, pulp, s, drain = _variant(r)
            lab = (f"{cfg}{'' if jkr is None else f' cohesion x{jkr:g}'}{'' if pulp is None else f' pulp x{pulp:g}'}"
                   f"{'' if drain is None else f' drain {1e3 * drain:g} mm'}, "
                   f"{s:.3g} Pa, plan {r['design']['plan']}")
            axs[0].plot(t, 1e3 * np.asarray(r["series"]["juice_flesh_kg"], float), label=lab)
            axs[1].plot(t, np.asarray(r["series"]["broken_bonds"], float) / max(r["bonds_total"], 1), label=lab)
        axs[0].set_xlabel("time (s)")
        axs[0].set_ylabel("flesh through the screen (g)")
        axs[1].set_xlabel("time (s)")
        axs[1].set_ylabel("fraction of bonds broken")
        axs[0].legend(fontsize=6)
        fig.tight_layout()
        fig.savefig(out_dir / "flesh_passage.png", dpi=120)
        plt.close(fig)
        made["Flesh passage and bond breakage over time (Figure 12 analogue)"] = "flesh_passage.png"
    pts = sec.get("sweep_points") or []
    if any(p["G1"]["n"] for p in pts if (p["factor"], p["level"]) not in
           (("speed", 110.0), ("gap", 3.0), ("angle", 5.0))):
        fig, axs = plt.subplots(2, 3, figsize=(10, 5.5), sharey="row")
        for col, factor in enumerate(sweeps_mod.LEVELS):
            rows = [p for p in pts if p["factor"] == factor and p["G1"]["n"]]
            for row, key in enumerate(("G1", "G2")):
                x = [p["level"] for p in rows]
                y = [p[key]["mean"] for p in rows]
                e = [p[key]["sd"] or 0.0 for p in rows]
                axs[row, col].errorbar(x, y, yerr=e, marker="o", capsize=3)
                for p in rows:
                    axs[row, col].annotate(f"n={p[key]['n']}", (p["level"], p[key]["mean"]), fontsize=7,
                                           textcoords="offset points", xytext=(4, 4))
                axs[row, col].set_xlabel(sweeps_mod.LABEL[factor])
            axs[0, col].set_ylabel("G1 product (%)") if col == 0 else None
            axs[1, col].set_ylabel("G2 (%)") if col == 0 else None
        fig.suptitle(f"One-factor sweeps, {model_label(sec['provisional_model'])} (error bars: sd over plans)",
                     fontsize=9)
        fig.tight_layout()
        fig.savefig(out_dir / "sweeps.png", dpi=120)
        plt.close(fig)
        made["One-factor sweeps with the provisional model (Figures 14-16 analogue)"] = "sweeps.png"
    cal = sec.get("calibration") or {}
    if cal.get("drain") or cal.get("scratch"):
        made["Calibration path at the centre: D by secant, F0 by Newton"] = _calibration_figure(records, sec, out_dir)
    return made


def recorded_measures(runs) -> tuple:
    """The entries of ``damage.MEASURES`` that every run in ``runs`` records (a measure added later
    is missing from the runs made before it)."""
    from . import calibration as cal
    from .damage import MEASURES
    return tuple(m for m in MEASURES if runs and all(cal.has_measure(r, m) for r in runs))


#: residual-bootstrap draws of the reference surface (``rsm_section``): about 15 s on this machine
REFERENCE_BOOTSTRAP = 200


def scratch_measures_at(out_dir, records, sec: dict | None = None, subdir: str = "scratch",
                        bootstrap: int = 0) -> dict | None:
    """``calibration.scratch_measures`` over the runs under ``out_dir``/checks/``subdir`` on the
    measures all of them record (``recorded_measures``), with the records' provisional model; None
    without such runs or model. ``subdir`` "scratch": the adopted model's campaign (its chosen
    measure's surface is the optimiser's reference); "scratch5": re-runs of the centre, the speed pair
    and Table 8's edges that record the two scraper measures too (new chaotic trajectories of the
    same plans, not copies of the first runs: a changed XLA program rounds differently).
    ``bootstrap``: draws of the chosen measure's surface (``rsm_section``)."""
    from . import calibration as cal
    sec = sec or sections(records)
    where = Path(out_dir) / "checks" / subdir
    runs = load(where) if where.is_dir() else []
    model = sec["provisional_model"]
    if not runs or model is None:
        return None
    out = cal.scratch_measures(runs, model, recorded_measures(runs), bootstrap=bootstrap)
    out["adopted"] = out.get("chosen") is not None and cal.calibrated_model().scratch_measure == out["chosen"]
    out["subdir"] = subdir
    return out


def _count_word(n: int) -> str:
    """'three', 'five', ...: a count in prose (digits past ten)."""
    words = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")
    return words[n] if 0 <= n < len(words) else str(n)


def scratch_measure_lines(sm: dict | None, title: str | None = None, reference: bool = True) -> list[str]:
    """The report's lines for ``calibration.scratch_measures`` (``reference`` False: its chosen
    measure's surface is shown but is not the optimiser's reference, whatever is adopted)."""
    if not sm:
        return []
    p = sm["paper_speed"]
    n_m = len(sm["measures"])
    where = sm.get("subdir", "scratch")
    descr = [m.get("description") or m["label"] for m in sm["measures"]]
    listing = ", ".join(descr[:-1]) + (" and " if len(descr) > 1 else "") + descr[-1]
    lines = ["", title or f"## Scratch rule: {_count_word(n_m)} load measures, one scale each, tested on A, B and C", "",
             f"Every run under `checks/{where}/` (the adopted model: beta as adopted, production slice, 1 s) records "
             f"{_count_word(n_m)} load measures per seed (`damage.MEASURES`): {listing}. Each scores "
             "P_b = 1 - exp(-L_b / s^k) with one scale s, calibrated at the centre on the plan-mean expected G2 "
             f"(target Table 8's {_fmt(sm['target_pct'])} %). A measure is chosen on one condition, the paired speed "
             f"effect G2(150) - G2(70) at 3 mm, 5 deg, against Table 8's A contrast on G2 {_fmt(p['effect_pct'])} "
             f"points (its quadratic's ends {_fmt(p['fit_G2_lo_pct'])} / {_fmt(p['fit_G2_hi_pct'])} %, its four "
             f"equal-(B, C) pairs sd {_fmt(p['pairs_sd_pct'])}); the edge points, B, C and AB are predictions. G2 here "
             "is the expected value (the hard count's mean without its draw noise).", "",
             f"Runs: {sm['runs']}.", "",
             "| measure | scale | centre G2 per plan % | G2 at 70 / 150 r/min % | speed effect ± se (plans) | "
             "off Table 8: points (combined se) | edge points | RMSE | Spearman rho |", "|---|---|---|---|---|---|---|---|---|"]
    for m in sm["measures"]:
        c = m.get("calibration")
        if c is None:
            lines.append(f"| {m['label']} | not calibrated: {m.get('reason')} | | | | | | | |")
            continue
        sp, pr = m.get("speed"), m.get("prediction") or {}
        spd = "n/a" if sp is None else (f"{_fmt(float(np.mean(sp['G2_lo'])))} / {_fmt(float(np.mean(sp['G2_hi'])))}")
        eff = "n/a" if sp is None else f"{_fmt(sp['mean'])} ± {_fmt(sp['se'])} ({len(sp['plans'])})"
        se_txt = f"{c['value']:.4g} ± {c['se']:.2g} {m['unit']}" if c.get("se") else f"{c['value']:.4g} {m['unit']}"
        lines.append(f"| {m['label']} | {se_txt} | {', '.join(_fmt(v) for v in c['G2_smooth_per_plan'])} | {spd} | "
                     f"{eff} | {_fmt(m.get('speed_gap_pct'))} ({_fmt(m.get('speed_gap_se'))}) | {pr.get('points_run_G2', 0)} | "
                     f"{_fmt(pr.get('rmse_G2'))} | "
                     f"{_fmt(pr.get('spearman_G2'))} |")
    lines += ["", "Effects over the edge points run (Box-Behnken contrasts of the plan means; se from the centre's "
              "plan-to-plan sd of the expected G2):", "", "| measure | " + " | ".join(
                  f"{k} (Table 8 {_fmt(_paper_effect(sm, k))})" for k in EFFECTS) + " |",
              "|---|" + "---|" * len(EFFECTS)]
    for m in sm["measures"]:
        pr = m.get("prediction")
        if not pr:
            continue
        cells = ["n/a (a side has no point)" if e["sim"] is None else
                 f"{_fmt(e['sim'])} ± {_fmt(e['se'])} ({e['verdict']})" for e in pr["effects_G2"]]
        lines.append(f"| {m['label']} | " + " | ".join(cells) + " |")
    gaps = sorted({g["gap_mm"] for m in sm["measures"] for g in m.get("loaded_share_by_gap") or []})
    if gaps:
        lines += ["", "The share of the fed seeds' mass that each measure loads at all (any positive L_b), by gap B, mean "
                  "(min-max) over the runs at that gap: the most any scale can scratch there.", "",
                  "| measure | " + " | ".join(f"B = {g:g} mm" for g in gaps) + " |", "|---|" + "---|" * len(gaps)]
        for m in sm["measures"]:
            at = {g["gap_mm"]: g for g in m.get("loaded_share_by_gap") or []}
            lines.append(f"| {m['label']} | " + " | ".join(
                f"{_fmt(at[g]['mean_pct'])} ({_fmt(at[g]['min_pct'])}-{_fmt(at[g]['max_pct'])}, {at[g]['runs']} runs)"
                if g in at else "" for g in gaps) + " |")
    chosen = next((m for m in sm["measures"] if m["measure"] == sm.get("chosen")), None)
    if chosen:
        lines += ["", f"Chosen on the speed pair (nearest in points): {chosen['label']}, "
                  f"{_fmt(chosen['speed_gap_pct'])} points ({_fmt(chosen['speed_gap_se'])} combined se) from Table 8's "
                  "A contrast. " + ("Adopted (jaxdem/data/calibrated_model.json, `scratch_measure`)." if sm.get("adopted")
                                    else "Not adopted: the production rule stays "
                                    f"{_adopted_measure_label()} (jaxdem/data/calibrated_model.json).")]
        lines += rsm_lines(sm.get("rsm"), reference=bool(sm.get("adopted")) and reference,
                           note=("Not the optimiser's reference: the measure is not adopted." if reference else
                                 "Not the optimiser's reference: that is the surface of the campaign under "
                                 "`checks/scratch/`."),
                           title=f"### The paper's response-surface method with G2 on {chosen['label']}")
    return lines


def _adopted_measure_label() -> str:
    from . import calibration as cal
    from .damage import measure_named
    return measure_named(cal.calibrated_model().scratch_measure).label


def _paper_effect(sm: dict, key: str):
    for m in sm["measures"]:
        for e in (m.get("prediction") or {}).get("effects_G2", []):
            if e["effect"] == key:
                return e["paper"]
    return None


def scratch_measure_figure(sm: dict | None, out_dir) -> str | None:
    """scratch_measures.png from ``calibration.scratch_measures``: each measure's expected G2 at
    70, 110 and 150 r/min on the centre line (plan means, each plan as a dot) against Table 8's
    quadratic there, and Table 8's G2 against each measure's at the edge settings run."""
    ms = [m for m in (sm or {}).get("measures", []) if m.get("calibration") and m.get("speed")]
    if not ms:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.8))
    p = sm["paper_speed"]
    marks = "osd^v"
    for k, m in enumerate(ms):
        c, sp = m["calibration"], m["speed"]
        xs = [70.0, 110.0, 150.0]
        ys = [float(np.mean(sp["G2_lo"])), float(np.mean(c["G2_smooth_per_plan"])), float(np.mean(sp["G2_hi"]))]
        line, = axs[0].plot(xs, ys, marker=marks[k % 5], label=m["label"])
        for x, v in ((70.0, sp["G2_lo"]), (110.0, c["G2_smooth_per_plan"]), (150.0, sp["G2_hi"])):
            axs[0].plot([x] * len(v), v, ".", color=line.get_color(), ms=4)
        pts = [q for q in (m.get("prediction") or {}).get("points", []) if q["G2"][0] is not None]
        if pts:
            axs[1].plot([q["paper_G2"] for q in pts], [q["G2"][0] for q in pts], marks[k % 5], color=line.get_color(),
                        label=m["label"], mfc="none")
    axs[0].plot([70.0, 110.0, 150.0], [p["fit_G2_lo_pct"], sm["target_pct"], p["fit_G2_hi_pct"]], "k--",
                label="Table 8 (quadratic ends, centre mean)")
    axs[0].set_xlabel("A, roller speed (r/min), at 3 mm, 5 deg")
    axs[0].set_ylabel("expected G2 (%)")
    axs[0].legend(fontsize=7)
    top = max([1.0] + [v for ln in axs[1].get_lines() for v in list(ln.get_xdata()) + list(ln.get_ydata())])
    return _against_table8(fig, axs[1], top, "G2", "jaxdem expected G2, plan mean (%)", "Table 8's edge settings run",
                           out_dir, "scratch_measures.png")


def _against_table8(fig, ax, top, response, ylabel, title, out_dir, name) -> str:
    """Finish a figure whose ``ax`` plots jaxdem against Table 8 (the 1:1 line, labels) and save it
    as ``name`` under ``out_dir``."""
    import matplotlib.pyplot as plt
    ax.plot([0, top], [0, top], "k:", lw=1, label="1:1")
    ax.set_xlabel(f"Table 8 {response} (%)")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(out_dir) / name, dpi=120)
    plt.close(fig)
    return name


def drain_model_figure(sec: dict, out_dir) -> str | None:
    """drain_model.png from ``drain_model_section``: the speed effect against beta (plan means
    +- se, each plan, Table 8's target, the secant's next beta) and Table 8's G1 against the
    model's at the 12 edge settings, fixed depth and the adopted beta."""
    c = (sec or {}).get("calibration")
    if c is None:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.8))
    lv = c["levels"]
    axs[0].errorbar([L["beta"] for L in lv], [L["effect_mean"] for L in lv], yerr=[L["effect_se"] or 0.0 for L in lv],
                    marker="o", capsize=3, label="plan mean ± se")
    for L in lv:
        axs[0].plot([L["beta"]] * len(L["effect"]), L["effect"], "k.", ms=4)
    axs[0].axhline(c["target_pct"], color="k", ls="--", label=f"Table 8 A contrast {c['target_pct']:.2f}")
    axs[0].errorbar([c["value"]], [c["target_pct"]], xerr=[c["se"] or 0.0], fmt="rs", capsize=3,
                    label=f"secant beta {c['value']:.3f}")
    axs[0].set_xlabel("drain exponent beta")
    axs[0].set_ylabel("G1(150) - G1(70) at 3 mm, 5 deg (points)")
    axs[0].legend(fontsize=7)
    top = 1.0
    for key, label, m in (("fixed", "beta 0 (fixed depth)", "o"), ("prediction", f"beta {sec['beta']:g}", "s")):
        pts = [q for q in (sec.get(key) or {}).get("points", []) if q["G1"][0] is not None]
        if pts:
            x, y = [q["paper_G1"] for q in pts], [q["G1"][0] for q in pts]
            axs[1].plot(x, y, m, label=label, mfc="none" if m == "o" else None)
            top = max(top, *x, *y)
    return _against_table8(fig, axs[1], top, "G1", "jaxdem G1, plan mean (%)", "Table 8's 12 edge settings", out_dir,
                           "drain_model.png")


def _calibration_figure(records, sec, out_dir) -> str:
    import matplotlib.pyplot as plt
    from . import calibration as cal_mod
    from .outcomes import g2_at_scale
    cal = sec["calibration"]
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.5))
    d = cal.get("drain")
    if d is not None:
        x = [1e3 * L["pulp_drain_m"] for L in d["levels"]]
        axs[0].errorbar(x, [L["G1_mean"] for L in d["levels"]], yerr=[L["G1_se"] or 0.0 for L in d["levels"]],
                        marker="o", capsize=3, label="plan mean ± se")
        for L in d["levels"]:
            axs[0].plot([1e3 * L["pulp_drain_m"]] * L["plans"], L["G1_per_plan"], "k.", ms=4)
        axs[0].axhline(d["target_pct"], color="k", ls="--", label=f"Table 8 centre {d['target_pct']:.2f} %")
        xe = 1e3 * d["value"]
        axs[0].errorbar([xe], [d["target_pct"]], xerr=[1e3 * (d["se"] or 0.0)], fmt="rs", capsize=3,
                        label=f"secant D = {xe:.2f} mm")
    axs[0].set_xlabel("pulp drainage depth D (mm)")
    axs[0].set_ylabel("G1 product at the centre (%)")
    axs[0].legend(fontsize=7)
    f = cal.get("scratch")
    if f is not None:
        grid = np.geomspace(0.25 * f["value"], 4.0 * f["value"], 60)
        for r in (q for q in records if q["name"] in f["runs"]):
            loads, m = cal_mod._loads(r)
            axs[1].plot(grid, [float(g2_at_scale(loads, g, m)["G2_smooth"]) for g in grid], lw=1,
                        label=f"plan {r['design']['plan']}")
        axs[1].axhline(f["target_pct"], color="k", ls="--", label=f"Table 8 centre {f['target_pct']:.2f} %")
        its = f["iterations"]
        axs[1].plot([it["x"] for it in its], [it["value"] for it in its], "r.-", label="Newton iterates (plan mean)")
        axs[1].set_xscale("log")
    axs[1].set_xlabel("Weibull scale F0 (N)")
    axs[1].set_ylabel("expected G2 at the centre (%)")
    axs[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(Path(out_dir) / "calibration.png", dpi=120)
    plt.close(fig)
    return "calibration.png"


#: Each non-periodic check and the periodic slice it checks (``separator.VALIDATION``, ``VALIDATION_CLOSED``).
VALIDATES = {"drum3": "slice", "drum3-closed": "slice-closed", "drum3-sealed": "slice-closed"}


def _run_model(r) -> tuple:
    """(strength, pulp cohesion, drain depth, drain exponent) of a run: what a check must share with its slice."""
    d = r["design"]
    return (_strength(r), d.get("pulp_cohesion"), d.get("pulp_drain_m"), d.get("pulp_drain_exponent"))


def _profile_key(config: str, design: dict) -> tuple:
    """A run's profile: by config, design, plan, model and machine time (a 0.5 s and a 1 s run of
    one plan are two runs)."""
    return (config, design["speed_rpm"], design["gap_mm"], design["angle_deg"], design["plan"],
            design.get("flesh_strength_Pa"), design.get("pulp_cohesion"), design.get("pulp_drain_exponent"),
            design.get("time_s"))


def _bin_speeds(prof: dict, t_end: float) -> list:
    """Per bin of a profile record, its mean axial speed over the snapshots in [t_end/2, t_end]."""
    snaps = [s for s in prof["snapshots"] if 0.5 * t_end - 1e-9 <= s["time_s"] <= t_end + 1e-9]
    out = []
    for i in range(prof["bins"]):
        v = [s["bins"][i]["axial_speed_m_s"] for s in snaps if s["bins"][i]["axial_speed_m_s"] is not None]
        out.append(float(np.mean(v)) if v else None)
    return out


def validation_section(drums, slices, profiles: dict | None = None) -> list[dict]:
    """Issue 10's check of the periodic slice against a non-periodic drum three slices long. For
    each group of check runs (``VALIDATES``' configs) at one design, model (``_run_model``) and
    machine time t: flesh through the screen per unit perforated area at t and the bed's mean axial
    speed over [t/2, t] (``_at``) of the drum's runs and of the checked slice's runs at the same
    design and model, run for t or longer and read at t; their means, sds (ddof 1) and plans, and drum minus slice with the
    Welch se (``design.compare.difference``: None below 3 plans a side). ``agree`` is True when
    the difference lies within 2 se (the slice is not told apart from the drum by its plans'
    scatter), False beyond, None when unresolved for want of plans. Also the drum's flesh that left
    by its outlet unsieved, per unit area (``outlet_flesh_per_area_kg_m2``; the slice's path to the
    outlet, 850 mm, is not crossed in 1 s) and the same comparison for the flesh through the screen
    plus that (``juice_and_outlet_per_area_kg_m2``). With ``profiles`` (the records of
    ``experiments.axial_profile`` by run name): the axial speed of the drum's middle bin, away from
    its end wall and its outlet, over [t/2, t], against the slice's (``axial_speed_middle_m_s``)."""
    from design.compare import difference
    from .separator import CONFIGS, perforated_area
    prof = {_profile_key(p["config"], p["design"]): p for p in (profiles or {}).values()}
    groups: dict = {}
    for r in drums:
        if r.get("config") in VALIDATES:
            groups.setdefault((r["config"], design_of(r), _run_model(r), r["design"]["time_s"]), []).append(r)
    rows = []
    for (cfg, des, model, t_end), rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        # a slice run at least as long as the drum's, read at the drum's end time
        peers = [q for q in slices if q.get("config") == VALIDATES[cfg] and design_of(q) == des
                 and _run_model(q) == model and (q["design"].get("time_s") or 0.0) >= t_end - 1e-9]
        d_at, s_at = [_at(r, t_end) for r in rs], [_at(q, t_end) for q in peers]
        row = {"config": cfg, "slice_config": VALIDATES[cfg], "design": list(des), "time_s": t_end,
               "model": {"strength_Pa": model[0], "pulp_cohesion": model[1], "pulp_drain_m": model[2],
                         "pulp_drain_exponent": model[3]},
               "plans": sorted(r["design"]["plan"] for r in rs), "slice_plans": sorted(q["design"]["plan"] for q in peers)}
        area = lambda r: r.get("screen_area_m2") or perforated_area(CONFIGS[r["config"]].dims)
        out_pa = [r["out_kg"]["flesh"] / area(r) for r in rs]
        pairs = {"juice_per_area_kg_m2": ([a[0] for a in d_at], [a[0] for a in s_at]),
                 "axial_speed_m_s": ([a[1] for a in d_at], [a[1] for a in s_at]),
                 "juice_and_outlet_per_area_kg_m2": ([a[0] + o for a, o in zip(d_at, out_pa)],
                                                     [a[0] for a in s_at])}
        if prof:
            pd = [prof.get(_profile_key(cfg, r["design"])) for r in rs]
            ps = [prof.get(_profile_key(q["config"], q["design"])) for q in peers]
            # the drum's middle bin (away from its end walls) against the mean over the slice's bins (alike)
            bins = [_bin_speeds(p, t_end) for p in pd if p is not None]
            sl = [[v for v in _bin_speeds(p, t_end) if v is not None] for p in ps if p is not None]
            pairs["axial_speed_middle_m_s"] = ([b[len(b) // 2] for b in bins],
                                               [float(np.mean(v)) if v else None for v in sl])
            row["axial_speed_by_bin_m_s"] = ([_stats([b[i] for b in bins if b[i] is not None])[0]
                                              for i in range(len(bins[0]))] if bins else None)
        for key, (dv, sv) in pairs.items():
            dv = [v for v in dv if v is not None]
            sv = [v for v in sv if v is not None]
            diff = difference({"v": dv}, {"v": sv}, "v")
            row[key] = {"drum": _stats(dv), "slice": _stats(sv), "difference": diff,
                        "agree": None if diff is None else not diff["resolved"]}
        row["outlet_flesh_per_area_kg_m2"] = _stats(out_pa)
        rows.append(row)
    return rows


def validation_lines(rows: list[dict]) -> list[str]:
    """The report's table of ``validation_section``."""
    if not rows:
        return []
    lines = ["", "## The production slice against non-periodic drums three slices long (drum3-closed, drum3-sealed)", "",
             "Each row: the check drum's runs against the periodic slice's at the same design, model and machine "
             "time; flesh through the screen per unit perforated area at the end time and the bed's mean axial "
             "speed over its second half, mean (sd, plans); drum minus slice with the Welch se. 'agree': within "
             "2 se, so the slice is not told apart from the drum by its plans' scatter; the se is the size of a "
             "difference this check could have seen."]
    header = ["| check / slice | design A/B/C | t (s) | quantity | drum mean (sd, plans) | slice mean (sd, plans) "
              "| drum - slice (se) | verdict |", "|---|---|---|---|---|---|---|---|"]

    def cell(q, nd):
        m, sd, n = q
        return f"{_fmt(m, nd)} ({_fmt(sd, nd)}, {n})"

    def verdict(x, nd):
        d = x["difference"]
        if d is None:
            return "n/a | unresolved (< 3 plans a side)"
        return (f"{_fmt(d['difference'], nd)} ({_fmt(d['se'], nd)}) | "
                + ("agree" if x["agree"] else "differ beyond 2 se"))

    names = (("juice_per_area_kg_m2", "flesh through the screen (kg/m^2)", 4),
             ("juice_and_outlet_per_area_kg_m2", "the same plus the drum's flesh out by its outlet (kg/m^2)", 4),
             ("axial_speed_m_s", "axial speed, whole drum (m/s)", 5),
             ("axial_speed_middle_m_s", "axial speed, the drum's middle third (m/s)", 5))
    for r in rows:
        lines += ["", *header]  # a table per check: the prose line after each would end a shared one
        head = f"| {r['config']} / {r['slice_config']} | {'/'.join(f'{x:g}' for x in r['design'])} | {r['time_s']:g} | "
        for key, label, nd in names:
            if key in r:
                q = r[key]
                lines.append(head + f"{label} | {cell(q['drum'], nd)} | {cell(q['slice'], nd)} | {verdict(q, nd)} |")
        o = r["outlet_flesh_per_area_kg_m2"]
        lines += ["", f"{r['config']} at {'/'.join(f'{x:g}' for x in r['design'])}: flesh out by the drum's outlet "
                      f"unsieved {cell(o, 4)} kg/m^2 of screen; the slice's path to the outlet (850 mm) is not crossed "
                      f"in {r['time_s']:g} s."]
        by = r.get("axial_speed_by_bin_m_s")
        if by:
            lines[-1] += (" The drum's axial speed over the second half of the run, by third from the end wall to the "
                          f"{'sealed end' if r['config'] == 'drum3-sealed' else 'outlet'}: "
                          + " / ".join(_fmt(v, 4) for v in by) + " m/s (mean over its plans).")
    return lines


def validation_at(out_dir) -> list[dict]:
    """``validation_section`` of the check drums under ``out_dir``/checks/drum3 against the slices
    under ``out_dir``/checks/scratch (the adopted model's full runs), with the axial profiles of
    ``out_dir``/checks/axial_profile.json (``experiments.axial_profile``) where present; [] without
    check runs."""
    d3, sc = Path(out_dir) / "checks" / "drum3", Path(out_dir) / "checks" / "scratch"
    if not d3.is_dir():
        return []
    pf = Path(out_dir) / "checks" / "axial_profile.json"
    profiles = json.loads(pf.read_text()) if pf.exists() else None
    return validation_section(load(d3), load(sc) if sc.is_dir() else [], profiles)


def reference_key(data) -> str:
    """The section of ``report_data.json`` (or of the in-memory ``sections``) whose RSM surface is
    the optimiser's reference, ``rsm_optimum.json``: "scratch_measures" when a scratch measure
    other than the peak-force sum is adopted, else "drain_model" when the drainage extension is,
    else "rsm" (the fixed drain depth). ``write`` and ``window.hard_outcomes`` both choose by it, so
    the anchor's full runs are those of the reference's model."""
    sm, dm = data.get("scratch_measures"), data.get("drain_model")
    if sm and sm.get("rsm") and sm.get("adopted") and sm.get("chosen") != "load_sum":
        return "scratch_measures"
    if dm and dm.get("adopted") and dm.get("rsm"):
        return "drain_model"
    return "rsm"


def reference_rsm(data, key: str | None = None) -> dict | None:
    """The RSM section of ``key`` ("rsm", "drain_model" or "scratch_measures"; None: the reference,
    ``reference_key``): its ``table`` and ``checks`` are the full runs of that model."""
    key = reference_key(data) if key is None else key
    return data.get("rsm") if key == "rsm" else data[key]["rsm"]


def write(run_dir, out_dir) -> Path:
    """Figures and report.md under ``out_dir`` from the records under ``run_dir``; returns the report's path."""
    records = load(run_dir)
    figs = figures(records, out_dir)
    path = Path(out_dir) / "report.md"
    sl = Path(out_dir) / "checks" / "screen_layer_speed.json"
    from .separator import PRODUCTION
    speed_bed = speed_bed_section(json.loads(sl.read_text()), PRODUCTION.dims.screen_radius) if sl.exists() else None
    if speed_bed is not None:
        speed_bed["drain"] = drain_sensitivity(load(Path(out_dir) / "checks" / "speed"))
    model = provisional_model(records)
    budget = budget_section(_at_model(records, model) if model else [], load(Path(out_dir) / "checks" / "timing"))
    sec = sections(records)
    drain_model = drain_model_at(out_dir, records, sec)
    f = drain_model_figure(drain_model, out_dir)
    if f:
        figs["Drainage extension: beta calibrated on the speed effect, Table 8 predicted"] = f
    scratch = scratch_measures_at(out_dir, records, sec, bootstrap=REFERENCE_BOOTSTRAP)
    f = scratch_measure_figure(scratch, out_dir)
    if f:
        figs["Scratch measures: the speed effect on G2 and Table 8's edge settings"] = f
    reruns = scratch_measures_at(out_dir, records, sec, subdir="scratch5")
    validation = validation_at(out_dir)
    path.write_text(markdown(records, figs, speed_bed, budget, drain_model, scratch, validation, reruns))
    sec["validation_closed"] = strict_json(validation)
    sec["scratch_measures"] = strict_json(scratch) if scratch else None
    sec["scratch_measures_reruns"] = strict_json(reruns) if reruns else None
    sec["speed_bed"] = speed_bed
    sec["budget"] = budget
    sec["drain_model"] = strict_json(drain_model) if drain_model else None
    (Path(out_dir) / "report_data.json").write_text(json.dumps(sec, indent=1, allow_nan=False))
    fixed = (sec.get("rsm"), "jaxdem.device.report.rsm_section on the records under " + str(run_dir))
    outputs = {"rsm_optimum.json": fixed}
    key = reference_key(sec)
    if key != "rsm":
        # the adopted model's surface is the reference; the fixed depth's stays beside it for the
        # studies made with that model (the optimiser runs before the extension)
        outputs = {"rsm_optimum.json": (drain_model.get("rsm"),
                                        f"jaxdem.device.report.drain_model_section (beta {drain_model['beta']:g}, the "
                                        f"adopted model): the records under {run_dir} at 110 r/min and under "
                                        f"{Path(out_dir) / 'checks' / 'drain_exponent'} at 70 and 150 r/min"),
                   "rsm_optimum_beta0.json": (fixed[0], fixed[1] + " (the fixed drain depth, beta 0)")}
    if key == "scratch_measures":
        # the adopted scratch measure's surface (beta and measure as adopted) is the reference; the
        # peak-force surface of the same drain model stays beside it
        prev = outputs["rsm_optimum.json"]
        outputs["rsm_optimum_peak_force.json"] = (prev[0], prev[1] + " (G2 on the peak-force Weibull sum)")
        outputs["rsm_optimum.json"] = (scratch["rsm"], f"jaxdem.device.calibration.scratch_measures (the adopted "
                                       f"model, G2 on {scratch['chosen']}): the records under "
                                       f"{Path(out_dir) / 'checks' / 'scratch'}")
    for name, (rs, source) in outputs.items():
        if rs and rs["fitted"]:
            doc = {"optimum": {f: rs["optimum"][f] for f in "ABC"}, "source": source,
                   **{k: rs[k] for k in ("runs", "centre_runs", "measure", "scale", "scale_N", "models", "paper_optimum",
                                         "cost")},
                   "predicted": {k: rs["optimum"][k] for k in ("G1", "G2", "desirability")},
                   **({"bootstrap": rs["bootstrap"]} if rs.get("bootstrap") else {})}
            (Path(out_dir) / name).write_text(json.dumps(doc, indent=1, allow_nan=False))
    return path

"""Calibration of the device's two free parameters at the centre point, from run records.

No bench test in the paper pins down the two parameters below; they are set on one condition,
the centre (110 r/min, 3 mm, 5 deg), against the paper's own simulation (Table 8 runs 13-17,
model against model), and every other condition is predicted with them.

* **Scratch scale F0** (``damage``): target the centre's mean G2 in Table 8. A run's seed loads
  do not depend on F0 (damage does not act back on the motion), so the smooth G2 of a finished
  run is an exact function of F0 (``outcomes.g2_at_scale`` over the record's ``seed_loads``) and
  its derivative through the rollout is the derivative of that function: ``design.calibrate.newton``
  solves mean_k G2~_k(F0) = target over the plans k, in log F0, with ``jax.grad``. Each plan is
  also solved alone; the standard error of F0 is sd_k(F0_k) / sqrt(n). The hard G2 of each plan
  at the calibrated F0 is reported (it is a step function of F0, so there is no secant to take
  on it: the finish is the check that its plan mean lies within its scatter of the target).
* **Pulp drainage depth D** (``SeparatorConfig.pulp_drain``): target the centre's mean G1 in
  Table 8. D enters the sieve as a hard distance test, so G1 (product basis, whose smooth value
  is the hard one) has no gradient in D: the calibration is secant steps on the plan means of
  the hard G1 at the measured D levels (``design.calibrate.secant_step``), stopped when the step
  is inside the standard error of D.

Table 5 gives 3.90 % for the same simulation the Table 8 centre runs give 4.97 % for
(``paper_targets`` records both; the target is Table 8's mean, with its sd).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from design import calibrate
from ..errors import ConfigError
from .damage import MEASURES, PEAK_FORCE, ScratchMeasure
from .outcomes import g2_at_scale
from .report import CENTRE, design_of, drain_exponent_of, paper_centre

def paper_targets() -> dict:
    """Table 8's centre runs (13-17): G1, G2 mean and sd (percent), with Table 5's G1
    (``report.paper_centre``)."""
    pc = paper_centre()
    g1, g2 = np.array(pc["table8_G1"]), np.array(pc["table8_G2"])
    return {"G1": float(g1.mean()), "G1_sd": float(g1.std(ddof=1)), "G2": float(g2.mean()),
            "G2_sd": float(g2.std(ddof=1)), "runs": len(g1), "table5_G1": pc["table5_edem_G1"]}


def centre_runs(records, keep=lambda r: True) -> list[dict]:
    """The centre records ``keep`` accepts, sorted by plan."""
    return sorted((r for r in records if design_of(r) == CENTRE and keep(r)), key=lambda r: r["design"]["plan"])


def has_measure(r, measure: ScratchMeasure = PEAK_FORCE) -> bool:
    """Whether record ``r`` carries ``measure`` in its seed loads (runs before a measure was kept
    do not)."""
    return measure.record_key in (r.get("seed_loads") or {})


def _loads(r, measure: ScratchMeasure = PEAK_FORCE):
    """A record's ``seed_loads`` as ``outcomes.g2_at_scale`` takes them, and the Weibull modulus;
    in float64 where x64 is on (``experiments.device_report`` turns it on: a Newton tolerance of
    1e-6 points is below float32's resolution of a G2 of a few percent). ConfigError naming the
    run where it lacks ``measure``."""
    _F = jnp.result_type(float)
    sl = r.get("seed_loads")
    if sl is None:
        raise ConfigError(f"records: run {r.get('name')!r} has no seed_loads (recorded before they were kept); re-run it")
    if measure.record_key not in sl:
        raise ConfigError(f"records: run {r.get('name')!r} has no seed_loads.{measure.record_key} (recorded before "
                          f"the measure was kept); re-run it")
    return {measure.key: jnp.asarray(sl[measure.record_key], _F), "mass": jnp.asarray(sl["mass_kg"], _F),
            "fed": jnp.asarray(sl["fed"], bool), "outlet": jnp.asarray(sl["outlet"], bool),
            "u": jnp.asarray(sl["u"], _F)}, float(sl["modulus"])


def _loaded_share(loads: dict, measure: ScratchMeasure, basis: str) -> float:
    """100 x the mass share of the sample's seeds (``g2_at_scale``'s basis) whose load on
    ``measure`` is positive: G2's limit as the scale goes to 0."""
    sample = np.asarray(loads["fed" if basis == "product" else "outlet"], bool)
    mass = np.where(sample, np.asarray(loads["mass"], float), 0.0)
    hit = np.asarray(loads[measure.key], float) > 0
    return float(100.0 * mass[hit].sum() / mass.sum()) if mass.sum() > 0 else 0.0


def scratch_scale(runs, target: float, bracket=None, basis: str = "product", tol: float = 1e-6,
                  measure: ScratchMeasure = PEAK_FORCE) -> dict:
    """The scale s (F0 in N for ``PEAK_FORCE``, J for the energies; ``damage.MEASURES``) at which
    the plan-mean smooth G2 of ``runs`` (centre records with ``seed_loads``) equals ``target``
    (%), by safeguarded Newton with jax gradients (module docstring); ``bracket`` defaults to the
    measure's."""
    if len(runs) < 1:
        raise ConfigError("runs: need at least one centre record with seed_loads")
    bracket = measure.bracket if bracket is None else bracket
    loads = [_loads(r, measure) for r in runs]
    g2 = lambda L, f, m: g2_at_scale(L, f, m, basis, measure)
    # as s -> 0 every seed with a load is scratched: the G2 no scale can exceed, per plan
    ceiling = [_loaded_share(L, measure, basis) for L, _ in loads]
    short = [(r["design"]["plan"], c) for r, c in zip(runs, ceiling) if not c > target]
    if short:
        raise ConfigError(f"scratch_scale: target G2 {target:g} % is out of reach on {measure.key}: the fed seed mass "
                          "with any load on it, the most any scale can scratch, is "
                          + ", ".join(f"{c:.3g} % (plan {p})" for p, c in short))
    pooled = calibrate.newton(lambda f: jnp.mean(jnp.stack([g2(L, f, m)["G2_smooth"] for L, m in loads])), target,
                              bracket, tol=tol)
    per_plan = [calibrate.newton(lambda f, L=L, m=m: g2(L, f, m)["G2_smooth"], target, bracket, tol=tol).x
                for L, m in loads]
    se = float(np.std(per_plan, ddof=1) / np.sqrt(len(per_plan))) if len(per_plan) > 1 else None
    hard = [float(g2(L, pooled.x, m)["G2"]) for L, m in loads]
    smooth = [float(g2(L, pooled.x, m)["G2_smooth"]) for L, m in loads]
    recorded = [float(r["seed_loads"].get("scale_N", r["seed_loads"].get("scale"))) for r in runs]
    return {"parameter": "scratch_scale_N" if measure is PEAK_FORCE else f"scratch_scale_{measure.unit}",
            "measure": measure.key, "value": pooled.x, "se": se, "target_pct": target, "basis": basis,
            "runs": [r["name"] for r in runs], "plans": [r["design"]["plan"] for r in runs], "per_plan": per_plan,
            "G2_smooth_per_plan": smooth, "G2_hard_per_plan": hard,
            "G2_hard_mean": float(np.mean(hard)),
            "G2_hard_sd": float(np.std(hard, ddof=1)) if len(hard) > 1 else None,
            "recorded_scale_N": recorded,
            "G2_at_recorded_scale": [float(r["G2_product"]) if r.get("G2_product") is not None else None for r in runs],
            "iterations": [it._asdict() for it in pooled.history], "method": "newton, log F0, jax.grad"}


def drain_depth(records, target: float, keep=lambda r: True) -> dict:
    """Secant step for D (m) on the plan means of the hard G1 (product basis) of the centre
    records ``keep`` accepts, grouped by their ``pulp_drain_m`` (module docstring)."""
    by: dict = {}
    for r in centre_runs(records, keep):
        d = r["design"].get("pulp_drain_m")
        if d is not None and r.get("G1_product") is not None:
            by.setdefault(float(d), []).append(float(r["G1_product"]))
    if len(by) < 2:
        raise ConfigError(f"records: need centre runs at two or more drainage depths, got {sorted(by)}")
    levels = [calibrate.level(d, v) for d, v in sorted(by.items())]
    step = calibrate.secant_step(levels, target)
    it = step.history[0]
    return {"parameter": "pulp_drain_m", "value": step.x, "se": step.se, "target_pct": target,
            "current": it.x, "step": it.step, "converged": step.converged,
            "levels": [{"pulp_drain_m": L.x, "G1_mean": L.mean, "G1_se": L.se, "plans": L.n,
                        "G1_per_plan": by[L.x]} for L in levels],
            "slope_pct_per_m": it.slope, "method": "secant on plan means of hard G1, stop when |step| <= se(D)"}


#: Where the adopted calibration lives (shipped with the package; written by
#: ``python -m experiments.device_calibration --adopt`` from the committed run records).
MODEL_FILE = Path(__file__).resolve().parents[1] / "data" / "calibrated_model.json"


@dataclasses.dataclass(frozen=True)
class CalibratedModel:
    """The production model's free parameters as calibrated at the centre: flesh bond strength
    sigma_c = tau_c (Pa; every bond breaks within the run at this strength, so G1 does not depend
    on it), cohesionless pulp (x Table 3's JKR energy), the pulp drainage depth D (m) and the
    Weibull scale F0 (N). ``source`` names the runs and the method."""

    flesh_strength: float
    pulp_cohesion: float
    pulp_drain: float
    scratch_scale: float
    source: dict
    pulp_drain_exponent: float = 0.0  # beta of separator.drain_depth (0: one depth at every speed)
    scratch_measure: str = PEAK_FORCE.key  # the measure scratch_scale scores (damage.MEASURES): F0 in N, or J

    @property
    def peak_force_scale(self) -> float:
        """F0 (N) of the peak-force Weibull rule as calibrated at the centre: ``scratch_scale`` when
        that is the measure adopted, else the one kept in ``source.scratch`` (studies made with
        that rule, e.g. the window checks, are scored with it)."""
        if self.scratch_measure == PEAK_FORCE.key:
            return self.scratch_scale
        f0 = (self.source.get("scratch") or {}).get("F0_N")
        if f0 is None:
            raise ConfigError("calibrated model: source.scratch.F0_N missing (re-adopt the calibration)")
        return float(f0)

    def check(self) -> "CalibratedModel":
        for name in ("flesh_strength", "pulp_drain", "scratch_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"calibrated model: {name} must be finite and > 0, got {v!r}")
        if not (math.isfinite(self.pulp_cohesion) and self.pulp_cohesion >= 0):
            raise ConfigError(f"calibrated model: pulp_cohesion must be >= 0, got {self.pulp_cohesion!r}")
        from .damage import measure_named
        try:
            measure_named(self.scratch_measure)
        except ConfigError as e:
            raise ConfigError(f"calibrated model: {e}") from None
        from .separator import DRAIN_EXPONENT_MAX
        if not (isinstance(self.pulp_drain_exponent, (int, float)) and 0 <= self.pulp_drain_exponent <= DRAIN_EXPONENT_MAX):
            raise ConfigError(f"calibrated model: pulp_drain_exponent must be in [0, {DRAIN_EXPONENT_MAX:g}], got "
                              f"{self.pulp_drain_exponent!r}")
        return self


def calibrated_model(path: str | Path | None = None) -> CalibratedModel:
    """The adopted calibration (``MODEL_FILE``); ConfigError naming the file when it is missing
    or malformed."""
    path = Path(path) if path is not None else MODEL_FILE
    try:
        d = json.loads(path.read_text())
        return CalibratedModel(**d).check()
    except (OSError, ValueError, TypeError) as e:
        raise ConfigError(f"calibrated model: cannot read {path}: {e}") from None


def adopt(calibration: dict, model: dict, exponent: dict | None = None, scratch: dict | None = None) -> CalibratedModel:
    """The model to adopt from a report's ``calibration`` section and its provisional ``model``:
    D is the measured level nearest the target (the secant's current iterate: a model that has
    been run), whether or not the secant has converged -- ``source.drain`` records which, and the
    secant's next D; F0 the Newton solution; with ``exponent`` (``drain_exponent``'s result) beta
    likewise its measured level nearest the target (``source.drain_exponent``); with ``scratch``
    (``scratch_measures``' result) its chosen measure and that measure's scale in place of F0
    (``source.scratch_measure``). ConfigError when a part is missing."""
    d, f = calibration.get("drain"), calibration.get("scratch")
    if d is None or f is None:
        raise ConfigError(f"calibration: both D and F0 are needed, reasons: {calibration.get('reasons')}")
    depth = d["current"]
    source = {"drain": {"secant_value_m": d["value"], "se_m": d["se"], "converged": d["converged"],
                        "levels_m": [L["pulp_drain_m"] for L in d["levels"]]},
              "scratch": {"F0_N": f["value"], "se_N": f["se"], "runs": f["runs"], "target_pct": f["target_pct"]},
              "target_G1_pct": d["target_pct"], "method": "device.calibration (secant on D, Newton on F0)"}
    beta = 0.0
    if exponent is not None:
        beta = float(exponent["current"])
        source["drain_exponent"] = {"secant_value": exponent["value"], "se": exponent["se"],
                                    "converged": exponent["converged"], "target_speed_effect_pct": exponent["target_pct"],
                                    "levels": [L["beta"] for L in exponent["levels"]],
                                    "method": "device.calibration.drain_exponent (secant on the paired speed effect)"}
    measure, scale = PEAK_FORCE.key, float(f["value"])
    if scratch is not None:
        chosen = next((m for m in scratch.get("measures", []) if m["measure"] == scratch.get("chosen")), None)
        if chosen is None or chosen.get("calibration") is None:
            raise ConfigError(f"scratch: no chosen measure with a calibrated scale (chosen {scratch.get('chosen')!r})")
        c = chosen["calibration"]
        measure, scale = chosen["measure"], float(c["value"])
        source["scratch_measure"] = {"measure": measure, "scale": scale, "unit": chosen["unit"], "se": c["se"],
                                     "runs": c["runs"], "target_pct": c["target_pct"],
                                     "speed_effect_pct": (chosen.get("speed") or {}).get("mean"),
                                     "speed_effect_se": (chosen.get("speed") or {}).get("se"),
                                     "target_speed_effect_pct": scratch["paper_speed"]["effect_pct"],
                                     "method": "device.calibration.scratch_measures (Newton on each measure's scale "
                                               "at the centre; the measure nearest Table 8's A contrast on G2)"}
    return CalibratedModel(
        flesh_strength=float(model["strength_Pa"]), pulp_cohesion=float(model["pulp_cohesion"]),
        pulp_drain=float(depth), scratch_scale=scale, source=source, pulp_drain_exponent=beta,
        scratch_measure=measure).check()


#: The speed ends (r/min) at which the drain exponent is calibrated, on the centre line (3 mm, 5 deg).
SPEED_ENDS = (70.0, 150.0)


def paper_speed_effect(response: str = "G1") -> dict:
    """Table 8's effect of A on ``response`` (G1 or G2, points): the mean over its four A = +1
    runs minus the mean over its four A = -1 runs, which in a Box-Behnken design is 2 b_A of the
    quadratic fit, i.e. the fit's y(150, 3, 5) - y(70, 3, 5) (the squared terms cancel);
    ``fit_{response}_lo/hi_pct`` are the fit's values at the two ends themselves
    (``design.rsm.fit_rsm``, full quadratic). ``pairs`` are the four differences at equal (B, C),
    whose scatter is the paper's own interaction with B and C."""
    if response not in ("G1", "G2"):
        raise ConfigError(f"response: 'G1' or 'G2', got {response!r}")
    from .report import _table8_rows
    rows = _table8_rows()
    by = {r["coded"]: r[response] for r in rows}
    pairs = [by[(1.0, b, c)] - by[(-1.0, b, c)] for (a, b, c) in by if a == -1.0]
    hi = [r[response] for r in rows if r["coded"][0] > 0]
    lo = [r[response] for r in rows if r["coded"][0] < 0]
    from design.rsm import fit_rsm
    fit = fit_rsm(np.array([r["coded"] for r in rows]), np.array([r[response] for r in rows]), ["A", "B", "C"])
    ends = fit.predict(np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    return {"response": response, "effect_pct": float(np.mean(hi) - np.mean(lo)), "pairs_pct": [float(p) for p in pairs],
            "pairs_sd_pct": float(np.std(pairs, ddof=1)), "speeds_rpm": list(SPEED_ENDS),
            f"fit_{response}_lo_pct": float(ends[0]), f"fit_{response}_hi_pct": float(ends[1])}


def _speed_pairs(records, value, gap: float, angle: float, response: str) -> dict | None:
    """The plan-paired values at the speed ends ``SPEED_ENDS`` on the line (gap, angle): per
    mixture plan run at both ends (the same feed sequence at both speeds), ``value(r)`` at 70 and
    150 r/min and their difference, as {"plans", "<response>_lo", "<response>_hi", "effect"}; None
    without a plan at both ends."""
    by: dict = {}
    for r in records:
        d = r["design"]
        if (d["gap_mm"], d["angle_deg"]) == (gap, angle) and d["speed_rpm"] in SPEED_ENDS:
            by.setdefault(int(d["plan"]), {})[d["speed_rpm"]] = value(r)
    both = sorted(p for p, v in by.items() if len(v) == 2)
    if not both:
        return None
    lo, hi = SPEED_ENDS
    return {"plans": both, f"{response}_lo": [by[p][lo] for p in both], f"{response}_hi": [by[p][hi] for p in both],
            "effect": [by[p][hi] - by[p][lo] for p in both]}


def speed_effects(records, drain_m: float, keep=lambda r: True, gap: float = 3.0, angle: float = 5.0) -> dict:
    """{beta: {"plans", "G1_lo", "G1_hi", "effect"}} from the records ``keep`` accepts at the speed
    ends ``SPEED_ENDS`` on the line (gap, angle) with drain depth ``drain_m`` at the centre: per
    mixture plan run at both ends, G1(150) - G1(70) (hard G1, product basis), paired by plan
    (``_speed_pairs``). beta is the record's ``pulp_drain_exponent`` (0 where the record predates
    it: the fixed depth)."""
    by: dict = {}
    for r in records:
        if r["design"].get("pulp_drain_m") == drain_m and r.get("G1_product") is not None and keep(r):
            by.setdefault(drain_exponent_of(r), []).append(r)
    out = {}
    for beta, group in sorted(by.items()):
        pairs = _speed_pairs(group, lambda r: float(r["G1_product"]), gap, angle, "G1")
        if pairs:
            out[beta] = pairs
    return out


def drain_exponent(records, drain_m: float, keep=lambda r: True) -> dict:
    """Secant step for beta (``separator.drain_depth``) on the plan means of the speed effect
    G1(150) - G1(70) at 3 mm, 5 deg (``speed_effects``) towards the paper's (``paper_speed_effect``),
    stopped when the step is inside the standard error of beta. Only A moves D (D = D_c at the
    centre speed whatever beta), so one condition -- the speed effect on the centre line -- sets
    beta, and every B and C effect, interaction and Table 8 point off that line is a prediction.
    ConfigError with fewer than two beta levels."""
    paper = paper_speed_effect()
    by = speed_effects(records, drain_m, keep)
    if len(by) < 2:
        raise ConfigError(f"records: need both speed ends at two or more drain exponents, got {sorted(by)}")
    levels = [calibrate.level(b, v["effect"]) for b, v in by.items()]
    step = calibrate.secant_step(levels, paper["effect_pct"])
    it = step.history[0]
    return {"parameter": "pulp_drain_exponent", "value": step.x, "se": step.se, "target_pct": paper["effect_pct"],
            "paper": paper, "current": it.x, "step": it.step, "converged": step.converged,
            "slope_pct_per_unit": it.slope, "pulp_drain_m": drain_m,
            "levels": [{"beta": L.x, "effect_mean": L.mean, "effect_se": L.se, "plans": L.n,
                        "G1_lo_mean": float(np.mean(by[L.x]["G1_lo"])), "G1_hi_mean": float(np.mean(by[L.x]["G1_hi"])),
                        **by[L.x]} for L in levels],
            "method": "secant on plan means of the paired speed effect of hard G1, stop when |step| <= se(beta)"}


def paired_speed_effect(runs, scale: float, measure: ScratchMeasure, gap: float = 3.0, angle: float = 5.0,
                        smooth: bool = True) -> dict | None:
    """G2(150) - G2(70) on the line (gap, angle), paired by mixture plan (``_speed_pairs``), of
    ``runs`` scored at ``scale`` on ``measure`` (expected G2 with ``smooth``, else hard), with the
    plan mean and its se. None without a plan at both ends."""
    from .report import _g2_rescored
    pairs = _speed_pairs([r for r in runs if has_measure(r, measure)],
                         lambda r: _g2_rescored(r, scale, measure, smooth), gap, angle, "G2")
    if pairs is None:
        return None
    eff = pairs["effect"]
    return {**pairs, "mean": float(np.mean(eff)),
            "se": float(np.std(eff, ddof=1) / np.sqrt(len(eff))) if len(eff) > 1 else None}


def scratch_measures(runs, model: dict, measures: tuple = MEASURES, bootstrap: int = 0) -> dict:
    """Each scratch measure of ``measures`` (default ``damage.MEASURES``) calibrated and tested on
    the same runs (records carrying every one of them, the production model ``model``):

    * its one scale at the centre (``scratch_scale``, Newton on the plan-mean expected G2 towards
      Table 8's centre G2);
    * at that scale, the paired speed effect G2(150) - G2(70) at 3 mm, 5 deg (``paired_speed_effect``)
      against Table 8's A contrast on G2 (``paper_speed_effect('G2')``): the one condition on which
      a measure is chosen (``chosen``: the one whose plan-mean effect is nearest the paper's in
      points; ``speed_gap_se`` states each gap in units of the combined se of both contrasts, the
      paper's being its 4 pairs' sd / 2 -- ranking by it would favour the noisiest measure);
    * Table 8's 12 edge points predicted (``report.prediction_section`` with the measure's expected
      G2): RMSE, Spearman rho, the A, B, C, AB contrasts with se from the centre's plan scatter;
    * the mass share of the fed seeds it loads at all, by gap (``loaded_share_by_gap``: runs, mean,
      min, max in %), the most any scale can scratch there;
    * for the chosen measure, the paper's RSM on every run that records it (``report.rsm_section``,
      hard G2 on it): a measure added later, recorded by re-runs of only some settings, narrows the
      comparison of measures to those re-runs but not the chosen one's surface; ``bootstrap`` > 0
      adds that many residual-bootstrap draws of its optimum (``rsm_section``).

    The expected G2 (``g2_at_scale``'s smooth value) is the model's G2 without the draw noise of
    the hard count (E[hard] = expected, exactly): the same quantity at a smaller variance."""
    from .report import prediction_section
    paper_t = paper_targets()
    paper = paper_speed_effect("G2")
    keep = [r for r in runs if all(has_measure(r, m) for m in measures)]
    centre = centre_runs(keep)
    out = {"target_pct": paper_t["G2"], "paper_speed": paper, "runs": len(keep), "measures": []}
    for m in measures:
        # the share of fed seed mass that the measure loads at all, by gap: the most any scale can
        # scratch there (``_loaded_share``)
        by_gap: dict = {}
        for r in keep:
            by_gap.setdefault(float(r["design"]["gap_mm"]), []).append(_loaded_share(_loads(r, m)[0], m, "product"))
        shares = [{"gap_mm": g, "runs": len(v), "mean_pct": float(np.mean(v)), "min_pct": float(np.min(v)),
                   "max_pct": float(np.max(v))} for g, v in sorted(by_gap.items())]
        try:
            c = scratch_scale(centre, paper_t["G2"], measure=m)
        except ConfigError as e:
            out["measures"].append({"measure": m.key, "label": m.label, "description": m.description,
                                    "calibration": None, "reason": str(e), "loaded_share_by_gap": shares})
            continue
        speed = paired_speed_effect(keep, c["value"], m)
        gap = z = None
        if speed is not None:
            gap = speed["mean"] - paper["effect_pct"]
            # the paper's contrast is a mean of 4 pairs: its se is their sd / 2
            se = math.hypot(speed["se"] or 0.0, paper["pairs_sd_pct"] / 2.0)
            z = gap / se if se > 0 else None
        out["measures"].append({"measure": m.key, "label": m.label, "description": m.description, "unit": m.unit,
                                "calibration": c, "speed": speed, "loaded_share_by_gap": shares,
                                "speed_gap_pct": gap, "speed_gap_se": z,
                                "prediction": prediction_section(keep, model, c["value"], measure=m, smooth=True)})
    # nearest in points, not in se: a z-score would favour the noisiest measure
    ranked = [x for x in out["measures"] if x.get("speed_gap_pct") is not None]
    out["chosen"] = min(ranked, key=lambda x: abs(x["speed_gap_pct"]))["measure"] if ranked else None
    if out["chosen"] is not None:
        from .damage import measure_named
        from .report import rsm_section
        c = next(x for x in out["measures"] if x["measure"] == out["chosen"])["calibration"]
        chosen = measure_named(out["chosen"])
        out["rsm"] = rsm_section([r for r in runs if has_measure(r, chosen)], model, c["value"], measure=chosen,
                                 bootstrap=bootstrap)
    return out

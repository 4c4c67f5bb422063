"""One-factor sweeps of the seed paper's section 3.2 (Figures 14-16): the design list, the
statistics of the outcomes over mixture plans, and the markdown report.

Designs: the centre point (A = 110 r/min, B = 3 mm, C = 5 deg) and each factor at its other two
levels with the others at the centre (A in {70, 110, 150}, B in {1, 3, 5}, C in {0, 5, 10}):
7 distinct designs, each run once per mixture plan (the factory's random seed). A run's
outcomes are a dict with at least G1, G2, G2_fed, G1_smooth, G2_smooth (percent) and the masses;
``results`` maps ``name_of(design, plan)`` to it.

Statistics (``judge_trend``), for a factor and an outcome:
* the change is delta = mean(high level) - mean(low level), each mean over the plans run there
  (n_lo, n_hi of them);
* the scatter is the sample standard deviation sd (ddof 1) of the outcome over the n plans run
  at the centre;
* the change is resolved when n >= ``MIN_PLANS`` (3) and |delta| > 2 sd sqrt(1/n_lo + 1/n_hi)
  (twice the standard error of a difference of two means, 2 sqrt(2) sd for single runs);
  with fewer centre plans it is "unresolved (n plans < 3)": a standard deviation from two runs
  is itself uncertain by a factor of about 2 and cannot support a verdict;
* the direction (``trend``) is the sign of delta, 0 (flat) when |delta| < 5 % of the mean over
  the levels.

The paper's directions (``PAPER``): impurity G1 falls with speed and rises with gap; scratch G2
rises with speed and falls with gap; the angle matters least. The paper's centre G1 (prototype
and EDEM) is read from the packaged jaxdem/data/measured_prototype.csv.
"""
from __future__ import annotations

import math

import numpy as np

CENTRE = {"speed": 110.0, "gap": 3.0, "angle": 5.0}
LEVELS = {"speed": (70.0, 110.0, 150.0), "gap": (1.0, 3.0, 5.0), "angle": (0.0, 5.0, 10.0)}
LABEL = {"speed": "A (r/min)", "gap": "B (mm)", "angle": "C (deg)"}
PAPER = {  # expected signs of the change from low to high level (section 3.2, Figures 14-16)
    ("speed", "G1"): -1, ("gap", "G1"): +1, ("speed", "G2"): +1, ("gap", "G2"): -1,
}
MIN_PLANS = 3  # centre plans needed before a change is judged against their scatter
FLAT = 0.05  # |change| below this fraction of the mean: flat


def designs() -> list:
    """The 7 distinct designs, the centre first."""
    out = [dict(CENTRE)]
    for f, lv in LEVELS.items():
        for v in lv:
            d = dict(CENTRE, **{f: v})
            if d not in out:
                out.append(d)
    return out


def name_of(d: dict, plan: int) -> str:
    """Result name of design ``d`` under mixture ``plan`` (``_s<plan>``: the files' convention)."""
    return f"A{d['speed']:g}_B{d['gap']:g}_C{d['angle']:g}_s{plan}"


def paper_centre_g1() -> dict:
    """The paper's G1 (percent) at the centre point: {'prototype': ..., 'EDEM': ...}
    (``jaxdem.device.report.paper_centre``, Table 5)."""
    from jaxdem.device.report import paper_centre  # the report imports this module
    pc = paper_centre()
    return {"prototype": pc["prototype_G1"], "EDEM": pc["table5_edem_G1"]}


def strict_outcomes(res: dict) -> dict:
    """``res`` with every non-finite number (e.g. G1 of a run whose seed outlet is still empty)
    replaced by None and named, with the reason, under 'null' (strict JSON; nested dicts too)."""
    nulls = {}

    def clean(v, path):
        if isinstance(v, dict):
            return {k: clean(x, f"{path}.{k}" if path else k) for k, x in v.items()}
        if isinstance(v, (float, np.floating)) and not np.isfinite(v):
            nulls[path] = f"not defined by this run ({v})"
            return None
        return v

    out = clean(res, "")
    if nulls:
        out["null"] = nulls
    return out


def values_at(results: dict, d: dict, plans, key: str) -> list:
    """The finite values of outcome ``key`` of design ``d`` over the plans that were run."""
    v = [results[name_of(d, p)].get(key) for p in plans if name_of(d, p) in results]
    return [float(x) for x in v if x is not None and np.isfinite(x)]


def mean_of(results: dict, d: dict, plans, key: str) -> float:
    """Mean over plans (NaN when none was run: a table entry, never JSON)."""
    v = values_at(results, d, plans, key)
    return float(np.mean(v)) if v else float("nan")


def trend(values) -> int | None:
    """Sign of the change from the low to the high level (0 if within 5 % of the mean)."""
    lo, hi = values[0], values[-1]
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    scale = max(abs(np.mean(values)), 1e-9)
    return 0 if abs(hi - lo) < FLAT * scale else int(np.sign(hi - lo))


def centre_scatter(results: dict, plans, key: str) -> tuple:
    """(sd or None, n): the sample standard deviation of ``key`` over the n centre plans."""
    v = values_at(results, CENTRE, plans, key)
    return (float(np.std(v, ddof=1)) if len(v) >= 2 else None), len(v)


def resolve(delta: float, sd: float | None, n_plans: int, n_lo: int, n_hi: int) -> dict:
    """The resolution rule (module docstring) for a change ``delta`` between means of n_lo and
    n_hi runs, against the scatter ``sd`` of ``n_plans`` centre plans. Returns {'resolved'
    (bool), 'threshold' (None when not judged), 'verdict' (text for the report)}."""
    if n_plans < MIN_PLANS or sd is None:
        return {"resolved": False, "threshold": None, "verdict": f"unresolved ({n_plans} plans < {MIN_PLANS})"}
    if not (np.isfinite(delta) and n_lo and n_hi):
        return {"resolved": False, "threshold": None, "verdict": "not run"}
    threshold = 2.0 * sd * math.sqrt(1.0 / n_lo + 1.0 / n_hi)
    ok = abs(delta) > threshold and delta != 0
    return {"resolved": bool(ok), "threshold": threshold,
            "verdict": f"{'yes' if ok else 'no'} ({n_plans} plans, |change| {'>' if ok else '<='} {threshold:.2f})"}


def judge_trend(results: dict, plans, factor: str, key: str) -> dict:
    """Change of ``key`` from the low to the high level of ``factor``, its direction and whether
    it is resolved beyond the centre plans' scatter (module docstring)."""
    lv = LEVELS[factor]
    means = [mean_of(results, dict(CENTRE, **{factor: x}), plans, key) for x in lv]
    n_lo, n_hi = (len(values_at(results, dict(CENTRE, **{factor: x}), plans, key)) for x in (lv[0], lv[-1]))
    delta = means[-1] - means[0]
    sd, n = centre_scatter(results, plans, key)
    return dict(resolve(delta, sd, n, n_lo, n_hi), delta=delta, direction=trend(means), sd=sd, n_plans=n,
                n_lo=n_lo, n_hi=n_hi)


def agreement(j: dict, paper_sign: int) -> str:
    """'yes' / 'no' when the change is resolved, 'unresolved' otherwise."""
    if not j["resolved"]:
        return "unresolved"
    return "yes" if np.sign(j["delta"]) == paper_sign else "no"


def _table(results, plans) -> list:
    lines = ["| factor | level | G1 % | G1~ % | G2 % | G2~ % | G2_fed % | seed-outlet kg | juice kg | fed kg | "
             "broken bonds | wall s |", "|" + "---|" * 12]
    cols = (("G1", ".2f"), ("G1_smooth", ".2f"), ("G2", ".2f"), ("G2_smooth", ".2f"), ("G2_fed", ".2f"),
            ("seed_outlet_mass", ".4f"), ("juice_mass", ".4f"), ("fed_mass", ".4f"), ("broken_bonds", ".0f"),
            ("wall_s", ".0f"))
    for f, lv in LEVELS.items():
        for v in lv:
            d = dict(CENTRE, **{f: v})
            lines.append(f"| {LABEL[f]} | {v:g} | " + " | ".join(format(mean_of(results, d, plans, k), fmt)
                                                               for k, fmt in cols) + " |")
    return lines


def _scatter_lines(results, plans) -> list:
    reps = [results[name_of(CENTRE, p)] for p in plans if name_of(CENTRE, p) in results]
    n = len(reps)
    if n < 2:
        return [f"Scatter at the centre: {n} mixture plan{'s' if n != 1 else ''} run, no standard deviation; "
                f"every trend is unresolved (it needs >= {MIN_PLANS} plans)."]
    sd = {k: centre_scatter(results, plans, k)[0] for k in ("G1", "G2", "G1_smooth", "G2_smooth")}
    text = (f"Scatter at the centre ({n} mixture plans): G1 " + ", ".join(f"{r['G1']:.2f}" for r in reps)
            + f" % (sd {sd['G1']:.3g}), G2 " + ", ".join(f"{r['G2']:.2f}" for r in reps)
            + f" % (sd {sd['G2']:.3g}), smooth G2 " + ", ".join(f"{r['G2_smooth']:.2f}" for r in reps)
            + f" % (sd {sd['G2_smooth']:.3g}). A standard deviation from {n} plans is itself uncertain by about "
            f"{100 / math.sqrt(2 * (n - 1)):.0f} % (1 / sqrt(2 (n - 1))).")
    if n < MIN_PLANS:
        text += f" With {n} plans < {MIN_PLANS} no trend is judged against it."
    else:
        text += (f" A change between single runs smaller than 2 sqrt(2) sd ({2 * math.sqrt(2) * sd['G1']:.2f} % for "
                 f"G1) is within this scatter.")
    return [text]


def report(results: dict, cfg_name: str, plans, t: float) -> str:
    """The markdown report of the sweeps in ``results`` (module docstring)."""
    plans = list(plans)
    paper = paper_centre_g1()
    c = CENTRE
    lines = [f"# One-factor sweeps of the separation device ({cfg_name} model, {t:g} s of machine time, "
             f"mixture plans {plans})", "",
             "Written by `experiments/sweeps.py` (statistics: `design/sweeps.py`). G1 = flesh mass / mass at the "
             "seed outlet (Eq. 1); G2 = scratched seed mass / seed mass at the seed outlet (Eq. 2; scratch rule in "
             "`jaxdem/device/outcomes.py`); G2_fed over every seed fed. `~` = smooth surrogate. Means over the "
             "plans run at each design.", "",
             f"Centre point (A {c['speed']:g} r/min, B {c['gap']:g} mm, C {c['angle']:g} deg): "
             f"G1 = {mean_of(results, c, plans, 'G1'):.2f} % (smooth {mean_of(results, c, plans, 'G1_smooth'):.2f} %), "
             "paper: " + ", ".join(f"{v:g} % ({k})" for k, v in paper.items()) + ".", ""]
    lines += _table(results, plans)
    lines += ["", "## Trends against the paper (change from the low to the high level)", "",
              f"A change is resolved when the centre has been run with >= {MIN_PLANS} mixture plans and the change "
              "exceeds 2 sd sqrt(1/n_lo + 1/n_hi), sd the standard deviation over the centre plans and n_lo, n_hi "
              f"the plans averaged at the two levels; with fewer centre plans it is unresolved. Flat: |change| < "
              f"{100 * FLAT:.0f} % of the mean.", "",
              "| factor | outcome | paper | model hard: change | model smooth: change | resolved beyond plan "
              "scatter: hard | smooth | agrees (hard / smooth) |", "|---|---|---|---|---|---|---|---|"]
    sym = {1: "rises", -1: "falls", 0: f"flat (<{100 * FLAT:.0f} %)", None: "n/a"}
    for (f, k), sgn in PAPER.items():
        h, s = judge_trend(results, plans, f, k), judge_trend(results, plans, f, k + "_smooth")
        lines.append(f"| {LABEL[f]} | {k} | {sym[sgn]} | {sym[h['direction']]} ({h['delta']:+.2f}) | "
                     f"{sym[s['direction']]} ({s['delta']:+.2f}) | {h['verdict']} | {s['verdict']} | "
                     f"{agreement(h, sgn)} / {agreement(s, sgn)} |")
    lines += [""] + _scatter_lines(results, plans)
    spans = {}
    for f, lv in LEVELS.items():
        g = np.asarray([mean_of(results, dict(CENTRE, **{f: v}), plans, "G1") for v in lv])
        spans[f] = float(np.nanmax(g) - np.nanmin(g)) if np.isfinite(g).any() else float("nan")
    least = min(spans, key=lambda f: spans[f] if np.isfinite(spans[f]) else np.inf)
    lines += ["", "Range of G1 over each factor's levels: " + ", ".join(f"{LABEL[f]} {spans[f]:.2f} %" for f in spans)
              + f". Smallest range: {LABEL[least]} (paper: the angle C matters least); these ranges are not judged "
              "against the plan scatter."]
    return "\n".join(lines) + "\n"

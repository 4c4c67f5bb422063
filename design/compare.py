"""Gradient optimisations against the response-surface optimum they are checked against.

Issue 12, section 6: each optimiser run (the JSON of ``python -m design.optimise --json``) is
compared with the reference RSM optimum (``rsm_optimum.json``): the distance between the final
design and the reference in coded units, the objective at both designs on the RSM's own surface,
and the cost. The RSM surface is rebuilt from the reference file's coefficients (coded units,
untransformed, as ``jaxdem.device.report.rsm_section`` fits it):

    y(x) = b_0 + sum_t b_t prod_{f in t} x_f        (the terms of ``design.rsm.quadratic_terms``)

and its desirability uses the reference's goals (``models.*.goal``), so the surface's D at the
reference optimum is the reference's own ``predicted.desirability`` (tested to 1e-9).

Shapes: x coded (n, 3) or (3,) in the order A, B, C.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from jaxdem.errors import ConfigError

from .desirability import Goal, desirability, overall
from .doe import natural_to_coded
from .rsm import term_matrix

__all__ = ["RSMSurface", "load_surface", "compare_run", "compare_runs", "hard_desirability", "difference", "verdict", "verdict_lines", "markdown",
           "figure"]

from . import optimise
from .optimise import FACTORS, RANGES, reference_goals

#: The paper's optimum and prototype point (A r/min, B mm, C deg).
PAPER_POINT = {"A": 117.53, "B": 5.0, "C": 10.0}


class RSMSurface:
    """The reference RSM: ``predict(x_coded) -> {response: (n,)}``, ``desirability(x_coded) ->
    (n,)`` with the reference's goals, ``optimum`` (natural A, B, C), ``source``; ``bootstrap``:
    the optima (natural, (n_boot, 3)) of the reference file's residual-bootstrap draws
    (``design.rsm.bootstrap_optimum``), None where the file has none."""

    def __init__(self, coefficients: Mapping[str, Mapping[str, float]], goals: Mapping[str, Goal],
                 optimum: Mapping[str, float], source: str, bootstrap=None):
        self.coefficients = {r: dict(c) for r, c in coefficients.items()}
        self.goals = dict(goals)
        self.optimum = {f: float(optimum[f]) for f in FACTORS}
        self.source = source
        self.bootstrap = None if bootstrap is None else np.atleast_2d(np.asarray(bootstrap, float))

    def scatter_share(self, x_coded) -> float | None:
        """The share of the bootstrap draws' optima at least as far (coded) from the reference
        optimum as ``x_coded`` (3,) is: near 1 inside the optimum's own resampling scatter, near 0
        outside it; None without draws."""
        if self.bootstrap is None or not len(self.bootstrap):
            return None
        ref = _coded(self.optimum)
        d = np.linalg.norm(natural_to_coded(self.bootstrap, list(RANGES.values())) - ref, axis=1)
        return float(np.mean(d >= np.linalg.norm(np.asarray(x_coded, float) - ref)))

    def predict(self, x) -> dict:
        x = np.atleast_2d(np.asarray(x, float))
        out = {}
        for r, c in self.coefficients.items():
            terms = [t for t in c if t != "Intercept"]
            b = np.array([float(c["Intercept"])] + [float(c[t]) for t in terms])
            out[r] = term_matrix(x, FACTORS, terms) @ b
        return out

    def desirability(self, x) -> np.ndarray:
        y = self.predict(x)
        return overall([desirability(y[r], g) for r, g in self.goals.items()])


def load_surface(path: str | Path | None = None) -> RSMSurface:
    """The reference RSM from ``rsm_optimum.json`` (default ``design.optimise.REFERENCE_PATH``);
    ConfigError naming ``reference`` when it lacks the coefficients or goals."""
    p = Path(optimise.REFERENCE_PATH if path is None else path)
    try:
        data = json.loads(p.read_text())
        coefs = {r: data["models"][r]["coefficients"] for r in ("G1", "G2")}
        optimum = data["optimum"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"reference: cannot read the RSM's coefficients and optimum from {p}: {exc}") from None
    goals, _ = reference_goals(p)
    boot = (data.get("bootstrap") or {}).get("optima")
    return RSMSurface(coefs, goals, optimum, str(p.name), bootstrap=boot)


def _coded(d: Mapping[str, float]) -> np.ndarray:
    return natural_to_coded([float(d[f]) for f in FACTORS], list(RANGES.values()))


def compare_run(run: Mapping, surface: RSMSurface, label: str = "") -> dict:
    """One optimiser run against the reference: start and final designs (natural and coded), the
    coded distance of the final design to the reference optimum and to the paper's optimum
    (117.53, 5, 10), the RSM surface's G1, G2, D at start, final and reference, the surrogate's
    final G1, G2, D (the run's own objective), iterations and cost."""
    traj = run["trajectory"]
    start, final = traj[0], run["final"]
    ref = surface.optimum
    x_s, x_f, x_r = _coded(start), _coded(final), _coded(ref)
    x_p = _coded(PAPER_POINT)
    pts = np.stack([x_s, x_f, x_r])
    y, D = surface.predict(pts), surface.desirability(pts)
    at = lambda i: {"G1": float(y["G1"][i]), "G2": float(y["G2"][i]), "desirability": float(D[i])}
    return {"label": label, "start": {f: float(start[f]) for f in FACTORS},
            "final": {f: float(final[f]) for f in FACTORS}, "reference": ref,
            "distance_coded": float(np.linalg.norm(x_f - x_r)),
            "distance_coded_start": float(np.linalg.norm(x_s - x_r)),
            "distance_coded_paper": float(np.linalg.norm(x_f - x_p)),
            # how the final's distance compares with the reference optimum's own resampling scatter
            "reference_scatter_share": surface.scatter_share(x_f),
            "rsm_at_start": at(0), "rsm_at_final": at(1), "rsm_at_reference": at(2),
            "surrogate_final": {k: float(final[k]) for k in ("G1", "G2", "desirability")},
            "iterates": len(traj), "cost": dict(run["cost"]),
            "objective_path": [float(t["objective"]) for t in traj if t.get("objective") is not None],
            "trajectory_coded": [_coded(t).tolist() for t in traj]}


def hard_desirability(hard: Mapping | None, surface: RSMSurface) -> dict | None:
    """``hard`` ({G1_mean, G2_mean, ...}, full runs at a design) with the D of its plan means on
    the reference's goals added, and each plan's D; where ``hard`` has ``G2_expected`` (the scratch
    rule's expected G2, no draw noise) also each plan's D with it in place of the hard G2
    (``desirability_per_plan_expected``); None stays None."""
    if hard is None:
        return None
    d = overall([desirability(np.atleast_1d(hard[f"{r}_mean"]), g) for r, g in surface.goals.items()])
    per = overall([desirability(np.asarray(hard[r], float), g) for r, g in surface.goals.items()])
    out = {**hard, "desirability": float(d[0]), "desirability_per_plan": [float(v) for v in per]}
    if hard.get("G2_expected") is not None:
        pe = overall([desirability(np.asarray(hard["G2_expected" if r == "G2" else r], float), g)
                      for r, g in surface.goals.items()])
        out["desirability_per_plan_expected"] = [float(v) for v in pe]
    return out


def difference(a: Mapping, b: Mapping, q: str) -> dict | None:
    """Mean of ``a`` minus mean of ``b`` over their plans for q in G1, G2, desirability_per_plan,
    with the Welch standard error; None unless both have >= 3 plans (the project's rule for a
    resolved difference); ``resolved`` when |difference| > 2 se."""
    va = np.asarray(a[q], float)
    vb = np.asarray(b[q], float)
    if len(va) < 3 or len(vb) < 3:
        return None
    diff = float(va.mean() - vb.mean())
    se = float(np.sqrt(va.var(ddof=1) / len(va) + vb.var(ddof=1) / len(vb)))
    return {"difference": diff, "se": se, "resolved": bool(abs(diff) > 2 * se), "plans": [len(va), len(vb)]}


def compare_runs(runs: Mapping[str, Mapping], surface: RSMSurface, hard_at=None) -> dict:
    """{label: :func:`compare_run`} and the surface's reference D; ``hard_at(design) -> dict |
    None`` (optional) gives the full runs at a design (``jaxdem.device.window.hard_outcomes``),
    added at each final design and at the reference with their D (:func:`hard_desirability`)."""
    out = {"reference": surface.optimum, "reference_source": surface.source,
           "reference_desirability": float(surface.desirability(_coded(surface.optimum))[0]),
           "reference_bootstrap_draws": None if surface.bootstrap is None else int(len(surface.bootstrap)),
           "paper_scatter_share": surface.scatter_share(_coded(PAPER_POINT)),
           "runs": {k: compare_run(r, surface, k) for k, r in sorted(runs.items())}}
    if hard_at is not None:
        out["hard_at_reference"] = hard_desirability(hard_at(surface.optimum), surface)
        out["hard_at_paper"] = hard_desirability(hard_at(PAPER_POINT), surface)
        pairs = (("G1", "G1"), ("G2", "G2"), ("D", "desirability_per_plan"))
        for r in out["runs"].values():
            r["hard_at_final"] = h = hard_desirability(hard_at(r["final"]), surface)
            for name, other in (("reference", out["hard_at_reference"]), ("paper", out["hard_at_paper"])):
                if h is not None and other is not None:
                    r[f"final_minus_{name}"] = {q: difference(h, other, k) for q, k in pairs}
    return out


def verdict(summary: dict, rsm_runs: int | None = None) -> dict:
    """The plain answer of issue 12 section 6, from ``summary`` (``compare_runs`` with full runs):
    per run whether its final design's full-run D is resolved above, below or not apart from the
    RSM optimum's and the paper point's (``difference`` at 2 se, >= 3 plans each side); the best
    final by full-run D; the runs' cost in full-run equivalents against ``rsm_runs`` (the RSM
    campaign's full runs)."""
    rows = {}
    for k, r in summary["runs"].items():
        row = {"full_run_D": None if r.get("hard_at_final") is None else r["hard_at_final"]["desirability"],
               "cost": r["cost"].get("work_full_run_equivalents") or r["cost"].get("full_run_equivalents")}
        for name in ("reference", "paper"):
            d = (r.get(f"final_minus_{name}") or {}).get("D")
            row[f"against_{name}"] = ("not compared (fewer than 3 plans)" if d is None else
                                      ("better" if d["difference"] > 0 else "worse") if d["resolved"] else "not resolved")
        rows[k] = row
    scored = {k: v for k, v in rows.items() if v["full_run_D"] is not None}
    ranked = sorted(scored, key=lambda k: -scored[k]["full_run_D"])
    best = ranked[0] if ranked else None
    # whether the best final is apart from the runner-up at all: one design or two, within the plans' scatter
    runner = ranked[1] if len(ranked) > 1 else None
    gap = (None if runner is None else
           difference(summary["runs"][best]["hard_at_final"], summary["runs"][runner]["hard_at_final"],
                      "desirability_per_plan"))
    # the same with the expected G2 (no draw noise) where both record it
    hb, hr = (None, None) if runner is None else (summary["runs"][best]["hard_at_final"],
                                                  summary["runs"][runner]["hard_at_final"])
    key = "desirability_per_plan_expected"
    gap_e = difference(hb, hr, key) if hb is not None and key in hb and key in hr else None
    costs = [v["cost"] for v in rows.values() if v["cost"] is not None]
    return {"runs": rows, "best": best, "runner_up": runner, "best_minus_runner_up": gap,
            "best_minus_runner_up_expected_G2": gap_e,
            "cost_total": float(sum(costs)) if costs else None,
            "cost_max": float(max(costs)) if costs else None, "rsm_runs": rsm_runs}


def verdict_lines(v: dict, summary: dict) -> list[str]:
    """Markdown sentences of ``verdict``, every number from it and ``summary``."""
    ref, pap = summary.get("hard_at_reference"), summary.get("hard_at_paper")
    out = []
    if pap is not None:
        out.append(f"Full runs at the paper's 117.53/5/10: G1 {pap['G1_mean']:.2f} %, G2 {pap['G2_mean']:.2f} %, "
                   f"D {pap['desirability']:.3f} ({pap['n']} plan(s)).")
    for k, r in v["runs"].items():
        out.append(f"{k}: full-run D at its final {'n/a' if r['full_run_D'] is None else format(r['full_run_D'], '.3f')}; "
                   f"against the RSM optimum's full runs {r['against_reference']}; against the paper point's "
                   f"{r['against_paper']}.")
    if v["best"] is not None:
        out.append(f"Best final by full-run D: {v['best']} ({v['runs'][v['best']]['full_run_D']:.3f}"
                   + ("" if ref is None else f", the RSM optimum's {ref['desirability']:.3f}") + ").")
    g = v.get("best_minus_runner_up")
    if v.get("runner_up") is not None:
        out.append(f"Best minus the runner-up ({v['runner_up']}) in full-run D: " + (
            "not compared (fewer than 3 plans)" if g is None else
            f"{g['difference']:+.3f} +- {g['se']:.3f} ({'resolved' if g['resolved'] else 'not resolved'} at 2 se)") + ".")
        ge = v.get("best_minus_runner_up_expected_G2")
        if ge is not None:
            out.append(f"The same with the full runs' expected G2 in place of the hard count (no draw noise): "
                       f"{ge['difference']:+.3f} +- {ge['se']:.3f} "
                       f"({'resolved' if ge['resolved'] else 'not resolved'} at 2 se).")
    if v["cost_max"] is not None and v["rsm_runs"]:
        out.append(f"Cost: each optimiser run {v['cost_max']:.2f} full-run equivalents at most "
                   f"({v['cost_total']:.2f} for all {len(v['runs'])}), against {v['rsm_runs']} full runs for the RSM "
                   "surface; the confirmation runs at each final (its plans in the table) are not counted in either.")
    return out


def markdown(summary: dict) -> str:
    """The comparison table, every number from ``summary``."""
    ref = summary["reference"]
    lines = [f"Reference: the RSM optimum A {ref['A']:.2f} r/min, B {ref['B']:.2f} mm, C {ref['C']:.2f} deg "
             f"({summary['reference_source']}; its surface's D there {summary['reference_desirability']:.3f}).", "",
             "| run | start A/B/C | final A/B/C | coded distance to the RSM optimum (start -> final) | to the paper's 117.53/5/10 "
             "| surrogate G1, G2, D at final | RSM surface G1, G2, D at final | full runs G1, G2, D at final (plans) "
             "| iterates | stop | full-run equivalents (steps; work) | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, r in summary["runs"].items():
        s, f, sf, rf, c = r["start"], r["final"], r["surrogate_final"], r["rsm_at_final"], r["cost"]
        fre = "n/a" if c.get("full_run_equivalents") is None else f"{c['full_run_equivalents']:.2f}"
        wre = c.get("work_full_run_equivalents")
        fre += "" if wre is None else f"; {wre:.2f}"
        h = r.get("hard_at_final")
        hard = ("none run" if h is None else
                f"{h['G1_mean']:.2f}, {h['G2_mean']:.2f}, {h['desirability']:.3f} ({h['n']})")
        lines.append(f"| {k} | {s['A']:.0f}/{s['B']:.1f}/{s['C']:.1f} | {f['A']:.1f}/{f['B']:.2f}/{f['C']:.2f} | "
                     f"{r['distance_coded_start']:.2f} -> {r['distance_coded']:.2f} | {r['distance_coded_paper']:.2f} | "
                     f"{sf['G1']:.2f}, {sf['G2']:.2f}, {sf['desirability']:.3f} | "
                     f"{rf['G1']:.2f}, {rf['G2']:.2f}, {rf['desirability']:.3f} | {hard} | {r['iterates']} | "
                     f"{c.get('stop', 'n/a')} | {fre} | {c['wall_s']:.0f} |")
    if surface_draws := summary.get("reference_bootstrap_draws"):
        lines += ["", f"The RSM optimum's own scatter: {surface_draws} residual-bootstrap draws of its surfaces "
                      "(rsm_optimum.json's `bootstrap`); the share of the draws' optima at least as far from it as "
                      "each final (a large share: the final lies inside the scatter of the campaign's own optimum), "
                      f"and the paper's 117.53/5/10 ({summary['paper_scatter_share']:.0%}):", "",
                  "| run | coded distance to the RSM optimum | draws at least as far |", "|---|---|---|"]
        for k, r in summary["runs"].items():
            lines.append(f"| {k} | {r['distance_coded']:.2f} | {r['reference_scatter_share']:.0%} |")
    for key, where in (("final_minus_reference", "the RSM optimum"), ("final_minus_paper", "the paper's 117.53/5/10")):
        for k, r in summary["runs"].items():
            fm = r.get(key) or {}
            if all(fm.get(q) for q in ("G1", "G2", "D")):
                lines.append("")
                lines.append(f"{k}, full runs at its final design minus at {where} (plans {fm['G1']['plans']}): " +
                             "; ".join(f"{q} {fm[q]['difference']:+.3f} +- {fm[q]['se']:.3f} "
                                       f"({'resolved' if fm[q]['resolved'] else 'not resolved'} at 2 se)"
                                       for q in ("G1", "G2", "D")) + ".")
    h = summary.get("hard_at_reference")
    if h is not None:
        lines += ["", f"Full runs at the RSM optimum: G1 {h['G1_mean']:.2f} %, G2 {h['G2_mean']:.2f} %, "
                      f"D {h['desirability']:.3f} ({h['n']} plan(s))."]
    return "\n".join(lines) + "\n"


def figure(summary: dict, surface: RSMSurface, path: str | Path, grid: int = 81) -> str:
    """Trajectories on the RSM's desirability contours: A-B at the reference's C and A-C at its B."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ref = _coded(surface.optimum)
    u = np.linspace(-1, 1, grid)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    for ax, (j, name) in zip(axes, ((1, "B"), (2, "C"))):
        U, V = np.meshgrid(u, u)
        X = np.tile(ref, (U.size, 1))
        X[:, 0], X[:, j] = U.ravel(), V.ravel()
        D = surface.desirability(X).reshape(U.shape)
        cs = ax.contourf(U, V, D, levels=np.linspace(0, 1, 11), cmap="viridis")
        for i, (k, r) in enumerate(summary["runs"].items()):
            t = np.array(r["trajectory_coded"])
            ax.plot(t[:, 0], t[:, j], "-o", ms=3, color=f"C{(i + 1) % 10}", label=k)
            ax.plot(t[-1, 0], t[-1, j], "s", ms=7, color=f"C{(i + 1) % 10}", mec="k")
        if surface.bootstrap is not None:
            bc = natural_to_coded(surface.bootstrap, list(RANGES.values()))
            ax.plot(bc[:, 0], bc[:, j], ".", ms=4, color="0.3", alpha=0.5, zorder=3, clip_on=False,
                    label=f"RSM optimum, {len(bc)} bootstrap draws")
        ax.plot(ref[0], ref[j], "*", ms=14, color="w", mec="k", label="RSM optimum")
        p = _coded(PAPER_POINT)
        ax.plot(p[0], p[j], "P", ms=10, color="r", mec="k", label="paper 117.53/5/10")
        ax.set_xlabel("A (coded)")
        ax.set_ylabel(f"{name} (coded)")
        other = "C" if name == "B" else "B"
        ax.set_title(f"RSM desirability, {other} at the RSM optimum's; runs projected", fontsize=9)
        ax.set_xlim(-1.05, 1.05)
        ax.set_ylim(-1.05, 1.05)
    axes[1].legend(fontsize=7, loc="lower left")
    fig.colorbar(cs, ax=axes, label="D (RSM surface)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)

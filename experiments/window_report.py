"""The device window on the production slice: anchor, tracking against full runs, gradient against H, costs.

    python -m experiments.window_report [--dir experiments/results/window] [--runs DIR]
        [--full-runs rsm|drain_model|scratch_measures]

Reads ``anchor.json``, every ``production_*.json`` (``experiments.window_production``) and the
centre's extra warm-ups ``signs_A110_B3_C5_seed*.json`` (the same command with ``--seed S
--horizons 50 --fd-step 0 --out ...``, pooled into the AD side of the sign agreement) and
the re-warmed-state records ``relaxation/relaxation_*.json`` (``experiments.window_relaxation``) in
``--dir`` and writes ``production_report.md`` (every number generated from those files, via
``jaxdem.device.window.tracking``) and ``production_summary.json``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _f(v, nd=2):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _g(v):
    return "n/a" if v is None else f"{v:.3g}"


DEFAULT_DIR = "experiments/results/window"
DEFAULT_RUNS = "experiments/results/device/runs"


def _args(args) -> str:
    """The command line's options that differ from the defaults (for the report's header)."""
    return ((f" --dir {args.dir}" if args.dir != DEFAULT_DIR else "")
            + (f" --runs {args.runs}" if args.runs != DEFAULT_RUNS else "")
            + (f" --full-runs {args.full_runs}" if args.full_runs else ""))


def _relaxation_lines(d: Path, design, sa) -> dict:
    """The section on re-warmed states (``experiments.window_relaxation`` records in
    ``d/relaxation`` at ``design``, grouped by re-warm length and moves; ``window.relaxation_summary``
    against the sign check ``sa``)."""
    from jaxdem.device.window import relaxation_summary
    recs = [json.loads(p.read_text()) for p in sorted((d / "relaxation").glob("relaxation_*.json"))]
    recs = [r for r in recs if r["design"] == list(design)]
    groups: dict = {}
    for r in recs:
        groups.setdefault((r["rewarm_steps"], r["moves"]), []).append(r)
    lines, summaries = [], []
    for (w, moves), rs in sorted(groups.items()):
        s = relaxation_summary(rs, sa)
        summaries.append(s)
        if not s["factors"]:
            continue
        lines += ["", f"### Re-warmed states ({s['moves']} x {w} steps): the bed's share of the design's effect", "",
                  f"`python -m experiments.window_relaxation --seed S` (S = {', '.join(str(v) for v in s['seeds'])}: "
                  + "; ".join(f"{f} {', '.join(str(v) for v in seeds)}" for f, seeds in s["seeds_by_factor"].items())
                  + "; "
                  f"records in `relaxation/`): from each warm-up's snapshots, the states are re-warmed m times "
                  f"{w} steps ({1e3 * w * s['dt_s']:.1f} ms each) at the centre +- the sign check's step, one factor "
                  "at a time, and the anchored surrogate is evaluated after each; fd is the central difference per "
                  "coded unit, mean over the warm-ups that have the factor, se from their spread (by the delta "
                  "method with one). "
                  "m = 0 is the window's direct effect on the same states (what the AD gradient sees); later m "
                  "carry the design's effect on the bed. G2 is judged against the full runs' expected G2.", "",
                  "Each cell: fd per coded unit (se) and the verdict against the full runs' central difference "
                  "(2 se on both sides; ln k against minus G1's, a faster sieving rate lowering G1; ln hbar, the "
                  "seeds' mean hazard rate, against G2's).", "",
                  "| factor | m | re-warm (ms) | G1 | ln k | G2 | ln hbar |", "|---|---|---|---|---|---|---|"]
        last = {}
        qs = ("G1", "ln_k", "G2", "ln_hbar")
        cell = lambda r, q: ("n/a" if q not in r else
                             f"{_g(r[q])} ({_g(r[q + '_se'])}): {r.get(q + '_verdict', 'no full runs')}")
        for f, rows in s["factors"].items():
            for r in rows:
                lines.append(f"| {f} | {r['move']} | {1e3 * r['rewarm_s']:.1f} | "
                             + " | ".join(cell(r, q) for q in qs) + " |")
            last[f] = (rows[0], rows[-1])
        count = lambda k: [v[k].get(f"{q}_verdict") for v in last.values() for q in qs
                           if v[k].get(f"{q}_verdict")]
        v0, v1 = count(0), count(1)
        tally = lambda vs: ", ".join(f"{v} {vs.count(v)}" for v in sorted(set(vs))) or "none"
        lines += ["", f"Verdicts at m = 0: {tally(v0)}; after {s['moves']} re-warms "
                  f"({1e3 * s['moves'] * w * s['dt_s']:.0f} ms): {tally(v1)}."]
        K = rs[0]["plans"]
        steps = 2 * K * s["moves"] * w
        full = round(1.0 / s["dt_s"])
        lines += ["", f"Cost: one factor's difference after {s['moves']} re-warms is 2 sides x {K} snapshots x "
                  f"{s['moves']} x {w} = {steps} steps per warm-up, {steps / full:.2f} full 1 s runs "
                  f"({full} steps); the three factors {3 * steps / full:.2f}, against 6 full runs per plan for the "
                  "full-run central differences."]
    return {"lines": lines, "summaries": summaries}


def _remainder_lines(sa, runs) -> dict:
    """The section on when each sign-check step acts on G1 over the full runs
    (``window.remainder_difference`` of the step's + and - runs, paired by plan)."""
    import numpy as np
    from jaxdem.errors import ConfigError
    from jaxdem.device.window import remainder_difference
    pairs = {}
    for f, fac in sa["factors"].items():
        try:
            pairs[f] = remainder_difference(runs, fac["plus"], fac["minus"])
        except ConfigError:
            continue
    if not pairs:
        return {"lines": [], "pairs": pairs}
    names = list(pairs)
    L = ["", "### When the design acts on G1 over a full run", "",
         "The flesh fed and not yet sieved, M(t) in grams (G1 is M at 1 s over the product), at the sign check's + "
         "design minus its - design, paired by mixture plan (`window.remainder_difference`); mean (se) and the plans with "
         "a positive difference. A negative difference early in the run is the step speeding the bulk's sieving, which "
         "is what a window's rate sees; the last row is the step's effect on G1's numerator.", "",
         "| t (s) | " + " | ".join(f"{f}: {'/'.join(f'{v:g}' for v in pairs[f]['plus'])} - "
                                   f"{'/'.join(f'{v:g}' for v in pairs[f]['minus'])} ({len(pairs[f]['plans'])} plans)"
                                   for f in names) + " |",
         "|---|" + "---|" * len(names)]
    cell = lambda f, r: "" if r is None else f"{r['mean']:+.2f} ({r['se']:.2f}) {r['positive']}/{len(pairs[f]['plans'])}"
    times = sorted({round(r["t"], 6) for f in names for r in pairs[f]["rows"][:-1]})
    for t in times:
        L.append(f"| {t:.2f} | " + " | ".join(cell(f, next((r for r in pairs[f]["rows"][:-1] if abs(r["t"] - t) < 1e-6),
                                                           None)) for f in names) + " |")
    ends = [pairs[f]["rows"][-1]["t"] for f in names]
    L.append(f"| end ({min(ends):.3f}{'' if max(ends) - min(ends) < 5e-4 else f'-{max(ends):.3f}'}) | "
             + " | ".join(cell(f, pairs[f]["rows"][-1]) for f in names) + " |")
    says = []
    for f in names:
        p = pairs[f]
        last = p["rows"][-1]
        if not p["final_sign"]:
            says.append(f"{f}: the difference at {last['t']:.2f} s, {last['mean']:+.2f} ({last['se']:.2f}) g, is inside "
                        "twice its se")
            continue
        early = [r for r in p["rows"] if r["t"] < p["settled_s"] and abs(r["mean"]) > 2 * r["se"]
                 and np.sign(r["mean"]) != p["final_sign"]]
        says.append(f"{f}: {last['mean']:+.2f} ({last['se']:.2f}) g at {last['t']:.2f} s ({last['positive']} of "
                    f"{len(p['plans'])} plans positive), of that sign beyond 2 se from {p['settled_s']:.2f} s on"
                    + (f"; before, {len(early)} of the rows are beyond 2 se of the other sign (largest "
                       f"{min(early, key=lambda r: -abs(r['mean']))['mean']:+.2f} g at "
                       f"{min(early, key=lambda r: -abs(r['mean']))['t']:.2f} s)" if early else ""))
    L += ["", "; ".join(says) + "."]
    return {"lines": L, "pairs": pairs}


def _tail_layer_lines(d: Path) -> dict:
    """Where the runs' last flesh is (``window.tail_layer`` on ``d/tail_layer_*.json``,
    ``experiments.screen_layer`` on the runs' HDF5 snapshots)."""
    from jaxdem.device.separator import PRODUCTION
    from jaxdem.device.window import tail_layer
    files = sorted(d.glob("tail_layer_*.json"))
    if not files:
        return {"lines": [], "summary": None}
    doc = {}
    for p in files:
        doc.update(json.loads(p.read_text()))
    tl = tail_layer(doc)
    dims = PRODUCTION.dims
    cell = lambda r, q, nd=2: "n/a" if r.get(q) is None else (
        f"{r[q]:.{nd}f}" + ("" if r.get(q + "_se") is None else f" ({r[q + '_se']:.{nd}f})"))
    L = ["", "### Where the last flesh is", "",
         f"From the runs' snapshots (every 0.05 s) at t >= {tl['t_min']:g} s: `python -m experiments.screen_layer RUN.h5 ... "
         f"--out {d}/tail_layer_NAME.json` on runs written with `experiments.separator --out RUN.h5 --snapshot-every 0.05` "
         "(`window.tail_layer`: each run's late snapshots averaged, then mean (se) over the runs). Depth is the centres' "
         f"distance inside the screen; the scrapers' pads span {1e3 * dims.pad_height:g} mm inward from the gap B; a sphere "
         "turns with the roller when its angular rate is within 10 % of the roller's.", "",
         "| design A/B/C | runs (plans) | flesh spheres left | flesh depth p10 / p50 / p90 (mm) | drain depth (mm) | "
         "flesh within 10 mm of the screen | flesh turning with the roller | seeds turning with the roller |",
         "|---|---|---|---|---|---|---|---|"]
    for r in tl["designs"]:
        L.append(f"| {'/'.join(f'{v:g}' for v in r['design'])} | {r['runs']} ({', '.join(str(p) for p in r['plans'])}) | "
                 f"{cell(r, 'flesh_left', 1)} | {cell(r, 'flesh_depth_p10_mm', 1)} / {cell(r, 'flesh_depth_p50_mm', 1)} / "
                 f"{cell(r, 'flesh_depth_p90_mm', 1)} | {cell(r, 'drain_depth_mm', 1)} | {cell(r, 'flesh_within_10mm_share')} | "
                 f"{cell(r, 'flesh_co_rotating_share')} | {cell(r, 'seed_co_rotating_share')} |")
    if len(tl["designs"]) >= 2:
        lo, hi = tl["designs"][0], tl["designs"][-1]
        q = "flesh_co_rotating_share"
        if None not in (lo.get(q), hi.get(q), lo.get(q + "_se"), hi.get(q + "_se")):
            diff, se = hi[q] - lo[q], (lo[q + "_se"] ** 2 + hi[q + "_se"] ** 2) ** 0.5
            deeper = [r for r in tl["designs"] if None not in (r.get("flesh_depth_p10_mm"), r.get("drain_depth_mm"))
                      and r["flesh_depth_p10_mm"] > r["drain_depth_mm"]]
            L += ["", f"The share of the last flesh turning with the roller at {'/'.join(f'{v:g}' for v in hi['design'])} "
                  f"minus at {'/'.join(f'{v:g}' for v in lo['design'])}: {diff:+.2f} ({se:.2f}), "
                  + ("beyond" if abs(diff) > 2 * se else "inside") + " twice its se. "
                  + (("Designs whose last flesh lies, to its 10th percentile, deeper than the drain depth (out of the "
                      "sieve's reach in this model): " + ", ".join('/'.join(f'{v:g}' for v in r['design'])
                                                                              for r in deeper) + ".")
                     if deeper else "At every design some of the last flesh lies within the drain depth.")]
    return {"lines": L, "summary": tl}


def _tail_lines(d: Path, early, sa, rsm) -> dict:
    """The section on windows late in the run (``late/production_*.json``, ``window_production
    --warmup-time``) beside the early ones (the sign check's records): the direct effect on ln k
    and ln hbar (``window.log_rate_gradients``), judged against minus the full runs' G1 FD and
    their expected G2's (the sign check ``sa``) and against the RSM gradient (``rsm``)."""
    from jaxdem.device.window import log_rate_gradients, sign_verdict
    late = [json.loads(p.read_text()) for p in sorted((d / "late").glob("production_*.json"))]
    late = [r for r in late if r["design"] == list(sa["design"]) and any(
        int(h["horizon"]) == sa["horizon"] for h in r.get("horizons") or [])]
    if not late:
        return {"lines": [], "summary": None}
    groups = {"early": log_rate_gradients(early)}
    for t in sorted({r.get("warmup_time_s") for r in late}, key=lambda v: (v is None, v)):
        groups[f"late {t:g} s"] = log_rate_gradients([r for r in late if r.get("warmup_time_s") == t])
    L = ["", "### Windows in the run's tail: the direct effect late in the run", "",
         "The window's direct effect on the logs of its rates (`window.log_rate_gradients`, per coded unit, H = "
         f"{sa['horizon']}) from the sign check's warm-ups (early) and from warm-ups run on to a later machine time "
         "(`python -m experiments.window_production --warmup-time T --seed S --horizons "
         f"{sa['horizon']} --fd-step 0 --out {d}/late/...`); ln k against minus the full runs' G1 (FD of the sign "
         "check, then the RSM gradient), ln hbar against their expected G2.", "",
         "| windows | warm-ups (plans) | snapshot times (s) | factor | d ln k (se): vs -G1 FD; vs -G1 RSM | "
         "d ln hbar (se): vs G2 FD; vs G2 RSM |", "|---|---|---|---|---|---|"]
    for name, g in groups.items():
        for f, v in g["factors"].items():
            fac, rf = sa["factors"].get(f, {}), rsm["factors"].get(f, {})
            g2 = "G2_expected" if "G2_expected" in fac else "G2"
            cell = lambda q, s_, ref, rr: (
                f"{_g(v[q])} ({_g(v[q + '_se'])}): "
                + (sign_verdict(s_ * v[q], v[q + "_se"], ref["fd"], ref["fd_se"], ("window", "full runs"))
                   if ref and ref.get("fd") is not None else "no full runs") + "; "
                + (sign_verdict(s_ * v[q], v[q + "_se"], rr["rsm"], rr["rsm_se"], ("window", "RSM")) if rr else "no RSM"))
            span = g["snapshot_time_s"]
            L.append(f"| {name} | {g['records']} ({', '.join(str(x) for x in g['seeds'])}) | "
                     + ("n/a" if span is None else f"{span[0]:.3f}-{span[1]:.3f}") + f" | {f} | "
                     + cell("ln_k", -1, fac.get("G1"), rf.get("G1")) + " | "
                     + cell("ln_hbar", 1, fac.get(g2), rf.get(g2) or rf.get("G2")) + " |")
    tallies = []
    for name, g in groups.items():
        vs = []
        for f, v in g["factors"].items():
            fac = sa["factors"].get(f, {})
            g2 = "G2_expected" if "G2_expected" in fac else "G2"
            for q, s_, ref in (("ln_k", -1, fac.get("G1")), ("ln_hbar", 1, fac.get(g2))):
                if ref and ref.get("fd") is not None:
                    vs.append(sign_verdict(s_ * v[q], v[q + "_se"], ref["fd"], ref["fd_se"], ("window", "full runs")))
        tallies.append(f"{name}: " + (", ".join(f"{v} {vs.count(v)}" for v in sorted(set(vs))) or "none"))
    L += ["", "Verdicts against the full runs' central differences, " + "; ".join(tallies) + "."]
    return {"lines": L, "summary": groups}


def _rsm_gradient_lines(surf, sa, summaries, args) -> dict:
    """The section on the RSM's gradient at the centre (``window.rsm_gradient_check`` on the
    reference surface's runs ``surf["table"]``, against the sign check ``sa`` and the re-warmed
    differences after the last move of the relaxation summary with the most factors)."""
    from jaxdem.device.window import rsm_gradient_check
    best = max((s for s in summaries if s["factors"]), key=lambda s: (len(s["factors"]), -s["moves"]), default=None)
    relaxed = None if best is None else {f: rows[-1] for f, rows in best["factors"].items()}
    chk = rsm_gradient_check(surf["table"], sa, relaxed)
    used = "" if best is None else (f"; re-warmed: the difference after {best['moves']} x {best['rewarm_steps']} "
                                    f"steps ({1e3 * best['moves'] * best['rewarm_steps'] * best['dt_s']:.0f} ms) "
                                    "of the section above, ln k against minus G1's")
    L = ["", "## Against the full runs' own RSM gradient at the centre", "",
         f"The full quadratic fitted to the reference surface's {chk['runs']} full runs (the RSM the optimiser is "
         f"checked against; {chk['df']} residual degrees of freedom) and differentiated at the centre "
         "(`design.rsm.RSMModel.gradient`, se from the coefficients' covariance), per coded unit: the design's "
         "effect over the whole box, where the sign check's central differences see +- "
         f"{sa['steps'][0]:g} r/min, +- {sa['steps'][1]:g} mm, +- {sa['steps'][2]:g} deg. AD and full-run FD "
         f"as in the sign check{used}. `python -m experiments.window_report" + _args(args) + "`.", "",
         "| factor | outcome | RSM gradient (se) | AD (se): verdict | full-run FD (se): verdict | re-warmed (se): verdict |",
         "|---|---|---|---|---|---|"]
    for f, fac in chk["factors"].items():
        for q, c in fac.items():
            rel = ("n/a" if "relaxed" not in c else
                   f"{c['relaxed_quantity']} {_g(c['relaxed'])} ({_g(c['relaxed_se'])}): {c['relaxed_verdict']}")
            L.append(f"| {f} | {q} | {_g(c['rsm'])} ({_g(c['rsm_se'])}) | {_g(c['ad'])} ({_g(c['ad_se'])}): "
                     f"{c['ad_verdict']} | {_g(c['fd'])} ({_g(c['fd_se'])}): {c['fd_verdict']} | {rel} |")
    like = [(f, q) for f, fac in chk["factors"].items() for q in fac
            if q == "G1" or q == ("G2_expected" if "G2_expected" in fac else "G2")]
    tally = lambda key: (lambda vs: ", ".join(f"{v} {vs.count(v)}" for v in sorted(set(vs))) or "none")(
        [chk["factors"][f][q][key] for f, q in like if key in chk["factors"][f][q]])
    L += ["", "Verdicts against the RSM gradient over G1 and the like-for-like G2 (" + ", ".join(f"{f} {q}" for f, q in like)
          + f"): the window's direct effect (AD) {tally('ad_verdict')}; the local full-run FD {tally('fd_verdict')}; "
          f"the re-warmed window {tally('relaxed_verdict')}."]
    runs = surf["table"] + [r for r in surf.get("checks", []) if r.get("G1") is not None]
    every = rsm_gradient_check(runs, sa)
    lof = lambda c, q: ("n/a" if not c["lack_of_fit"].get(q) else
                        f"F {_g(c['lack_of_fit'][q]['F'])} on {c['lack_of_fit'][q]['df']} df, p {_g(c['lack_of_fit'][q]['p'])}")
    L += ["", f"The same quadratic fitted to every full run of the model ({every['runs']} runs at {every['settings']} "
          "settings: the surface's and every check's, the sign check's and the optimisers' finals among them) has the gradient below; its lack of fit "
          "against the replicates' pure error tests whether a quadratic can follow the runs at all.", "",
          "| outcome | dA (se) | dB (se) | dC (se) | lack of fit, every run | lack of fit, the surface's runs |",
          "|---|---|---|---|---|---|"]
    for q in every["lack_of_fit"]:
        g = [every["factors"][f][q] for f in every["factors"]]
        L.append(f"| {q} | " + " | ".join(f"{_g(c['rsm'])} ({_g(c['rsm_se'])})" for c in g)
                 + f" | {lof(every, q)} | {lof(chk, q)} |")
    bad = [q for q, v in every["lack_of_fit"].items() if v and v["p"] < 0.05]
    L += ["", ("At the 5 % level the quadratic does not follow every run for " + ", ".join(bad) + ": the response has "
               "structure at a finer scale than the surface's design, which is where the local differences and the box-scale "
               "gradient can disagree." if bad else "At the 5 % level the quadratic follows every run for each outcome.")]
    return {"lines": L, "check": chk, "every_run": every}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dir", default=DEFAULT_DIR)
    ap.add_argument("--runs", default=DEFAULT_RUNS, help="full-run records (late sieving rates)")
    ap.add_argument("--full-runs", default=None, choices=("rsm", "drain_model", "scratch_measures"),
                    help="report_data.json section whose full runs the signs are checked on (default: the reference's)")
    args = ap.parse_args(argv)
    import numpy as np
    from functools import partial
    from jaxdem.device.window import (SIGN_OUTCOMES, factor_profiles, hard_outcomes, replicate_reliability, sieving_rate_check, sign_agreement, tracking,
                                      window_length_check)
    d = Path(args.dir)
    recs = [json.loads(p.read_text()) for p in sorted(d.glob("production_A*.json"))]
    anchor = json.loads((d / "anchor.json").read_text())
    tr = tracking(recs)
    L = ["# The device window on the production slice", "",
         f"Generated by `python -m experiments.window_report{_args(args)}` from `anchor.json` and `production_*.json` "
         "(`python -m experiments.window_production`). Each design has its own warm-up (float64, "
         f"{recs[0]['spheres']} sphere slots, dt {recs[0]['dt_s']:.3g} s) and K = {recs[0]['plans']} snapshots over one blade "
         f"interval; windows of H = {recs[0]['horizon']} steps.", "",
         "## Anchor", "",
         f"At {anchor['design']} the unanchored surrogate gives G1 {anchor['window_responses'][0]:.3f} %, "
         f"G2 {anchor['window_responses'][1]:.4f} %; the full 1 s runs there (plans {anchor['hard']['plans']}) give "
         f"G1 {anchor['targets'][0]:.2f} %, G2 {anchor['targets'][1]:.2f} %. Scales: c_k = {anchor['scales'][0]:.4g}, "
         f"c_h = {anchor['scales'][1]:.4g}.", "",
         "## Does the surrogate track the full runs? (issue 12, section 2)", "",
         "| design A/B/C | surrogate G1 (se) | hard G1 (runs) | surrogate G2 (se) | hard G2 |", "|---|---|---|---|---|"]
    for p in tr["points"]:
        a, b, c = p["design"]
        L.append(f"| {a:g}/{b:g}/{c:g} | {_f(p['surrogate_G1'])} ({_f(p['surrogate_G1_se'])}) | {_f(p['hard_G1'])} ({p['n']}) | "
                 f"{_f(p['surrogate_G2'])} ({_f(p['surrogate_G2_se'])}) | {_f(p['hard_G2'])} |")
    L += ["", f"Main effects over the non-centre points (hard se from the centre plans' sd: G1 "
          f"{_f(tr['hard_sd_centre']['G1'])}, G2 {_f(tr['hard_sd_centre']['G2'])} points):", "",
          "| effect | surrogate (se) | full runs (se) | verdict (2 se) |", "|---|---|---|---|"]
    for k, e in tr["effects"].items():
        L.append(f"| {k} | {_f(e['surrogate'])} ({_f(e['surrogate_se'])}) | {_f(e['hard'])} ({_f(e['hard_se'])}) | "
                 f"{e['verdict']} |")
    from jaxdem.device import report as device_report
    runs_all = device_report.load(args.runs)
    model = device_report.provisional_model(runs_all)
    from jaxdem.device.damage import measure_named
    from jaxdem.device.window import REPORT_DATA_PATH
    # the G2 of the full runs is scored as the surface the signs are checked on is (measure, scale)
    data = json.loads(REPORT_DATA_PATH.read_text())
    surf = device_report.reference_rsm(data, args.full_runs)
    measure = measure_named(surf.get("measure", "load_sum"))
    sv = sieving_rate_check(recs, [] if model is None else device_report._at_model(runs_all, model),
                            scale=surf["scale"], measure=measure)
    L += ["", "### The sieving rate itself: window against full runs", "",
          "The window's k (anchored, one value per snapshot) against the full runs' own late sieving rate "
          "k_late = ln(M(t0) / M(1 s)) / (1 s - t0), M the flesh fed and not yet sieved, t0 the first snapshot's time "
          "(per plan), and the window's hard-sieve rate; last columns the anchored mean seed hazard per snapshot "
          "(1/s) and its spread in decades, and the share of the full runs' smooth G2 that their 10 most-loaded seeds "
          "carry (G2 on " f"{measure.label} at s = {surf['scale']:.4g} {measure.unit}) out of the seeds fed.", "",
          "| design A/B/C | t0 (s) | window k per snapshot | k_late per plan | hard G1 | window hard-sieve rate | "
          "seed hazard per snapshot | decades | top-10 seeds' share of G2 | seeds fed |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in sv["rows"]:
        a, b, c = r["design"]
        L.append(f"| {a:g}/{b:g}/{c:g} | {r['t0_s']:.3f} | " + ", ".join(f"{v:.2f}" for v in r["k_anchored"]) + " | "
                 + (", ".join(f"{v:.2f}" for v in r["k_late"]) or "n/a") + f" | {_f(r['hard_G1'])} | "
                 + ", ".join(f"{v:.2f}" for v in r["hard_rate_window"]) + " | "
                 + ", ".join(f"{v:.3g}" for v in r["hbar_anchored"]) + f" | {_f(r['hbar_decades'], 1)} | "
                 f"{_f(r['g2_top10_share'])} | {_f(r['seeds_fed'], 0)} |")
    L += ["", f"Spearman's rank correlation over the {sv['designs']} designs of the hard G1 with the full runs' k_late: "
          f"{_f(sv['rho_late'])}; with the window's mean k: {_f(sv['rho_window'])} (tracking is rho near -1: G1 falls "
          "as k rises)."]
    wl = window_length_check([] if model is None else device_report._at_model(runs_all, model))
    if wl["rows"] and wl["designs"]:
        n_runs = sum(wl["plans"])
        counts = list(wl["rows"][0]["rho_n_windows"])
        L += ["", "### How long, and how many, sieving-rate windows must be (full runs alone)", "",
              f"Every window [t, t + L] after t0 = {wl['t0_s']:g} s (feed in) of the full runs' 5 ms series gives "
              "k = ln(M(t) / M(t + L)) / L; Spearman's rho over the "
              f"{len(wl['designs'])} designs ({n_runs} runs) of the mean hard G1 with: the mean k over all late windows; "
              "one window per design at a common start (median and 10-90 % range over the starts); n windows per design "
              "at random starts (median over draws). The surrogate's windows (H = 50 steps, 1.3 ms) are shorter than the "
              "shortest here.", "",
              "| L (ms) | all windows | one window, common start | " + " | ".join(f"{n} random windows" for n in counts)
              + " | single-window CV | share of windows below a tenth of the mean |",
              "|---|---|---|" + "---|" * len(counts) + "---|---|"]
        for r in wl["rows"]:
            spread = [r["rho_n_windows"].get(n) for n in counts]
            L.append(f"| {1e3 * r['length_s']:g} | {_f(r['rho_many_windows'])} | {_f(r['rho_one_window_median'])} "
                     f"({_f(r['rho_one_window_p10'])} to {_f(r['rho_one_window_p90'])}) | "
                     + " | ".join(_f(x["median"]) if x else "n/a" for x in spread)
                     + f" | {_f(r['cv_single_window'])} | {_f(r['share_below_tenth'])} |")
        L += ["", "The all-windows rate is nearly G1's own definition (G1 is the remainder M(1 s) over the product), so "
              "it orders G1 almost by construction; the question is how few windows come near it. A surrogate that "
              "tracks needs many windows spread over the late bed at each design, each longer than the horizon at "
              "which this model's gradients stay reliable (section 3), and every design move re-warms them."]
    rel = replicate_reliability([] if model is None else device_report._at_model(runs_all, model))
    if rel.get("G1"):
        L += ["", "### How well any surrogate could track: the plans' own agreement", "",
              "A design's hard outcome from one run is its true value plus the mixture plan's scatter. One-way "
              "random-effects ANOVA over the designs with 2 or more plans (`design.replicates.reliability`): the share "
              "of one run's variance that is the design's (ICC), the reliability of a mean over k plans "
              "(Spearman-Brown) and its square root, the best correlation any surrogate can reach with those means; "
              "the split-half rho is Spearman's rho of one plan's outcome against another's over the designs.", "",
              "| outcome | designs | runs | F | p (designs differ) | ICC | k | reliability of a k-plan mean | ceiling | "
              "split-half rho | sd within (points) | sd between (points) |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for key in ("G1", "G2"):
            x = rel.get(key)
            if x:
                L.append(f"| {key} | {x['designs']} | {x['runs']} | {_f(x['F'])} | {_g(x['p'])} | {_f(x['icc'])} | "
                         f"{x['k']} | {_f(x['reliability_of_mean'])} | {_f(x['ceiling'])} | {_f(x['split_half_rho'])} | "
                         f"{_f(x['sd_within'])} | {_f(x['sd_between'])} |")
        g1, g2 = rel["G1"], rel.get("G2")
        verdict = ("do" if g1["p"] is not None and g1["p"] < 0.05 else "do not")
        L += ["", f"The designs {verdict} differ in G1 beyond the plans' scatter at the 5 % level (p {_g(g1['p'])}); "
              f"{100 * (1 - g1['icc']):.0f} % of one run's G1 variance over these designs is the plan's. "
              + ("" if g2 is None else
                 f"For G2, {100 * (1 - g2['icc']):.0f} % is the plan's (p {_g(g2['p'])}): "
                 + ("the designs do not differ in G2 beyond the plans' scatter at the 5 % level."
                    if g2["p"] is None or g2["p"] >= 0.05 else "the designs differ in G2 beyond the plans' scatter."))
              + " So a tracking rho is judged against the ceiling, not against 1, and any optimiser of this model, "
              "gradient or not, must average over plans to see the designs' differences at all."]
    centre = next((r for r in recs if r["design"] == [110.0, 3.0, 5.0]), None)
    sa = None
    summary_extra = {}
    if centre is not None:
        s = centre["surrogate"]
        L += ["", "## Gradient at the centre", "",
              f"Objective 1 - D = {s['objective']:.4f} (se {_g(s['value_se'])}); gradient per coded unit "
              f"dA {s['grad_coded'][0]:.4g}, dB {s['grad_coded'][1]:.4g}, dC {s['grad_coded'][2]:.4g}."]
        if centre.get("horizons"):
            L += ["", "Per-snapshot gradients of the anchored G1, G2 (mean +- sd over the snapshots, per coded unit) "
                  "and AD against central FD of the objective on the same snapshots:", "",
                  "| H | dG1/dA | dG1/dB | dG1/dC | dG2/dA | dG2/dB | dG2/dC | objective AD (A, B, C) | FD | "
                  "rel. error per component | in norm |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
            for r in centre["horizons"]:
                m, sd = r["mean"], r["sd"]
                cells = [f"{m[i][j]:.3g} +- {_g(sd[i][j])}" for i in (2, 3) for j in range(3)]
                gc = r.get("gradcheck")
                if gc is None:
                    tail = "n/a | n/a | n/a | n/a"
                else:
                    ad, fd = np.asarray(gc["ad"]), np.asarray(gc["fd"])
                    norm = float(np.linalg.norm(ad - fd) / max(np.linalg.norm(ad), np.linalg.norm(fd)))
                    tail = (", ".join(f"{v:.3g}" for v in ad) + " | " + ", ".join(f"{v:.3g}" for v in fd) + " | "
                            + ", ".join(f"{v:.3g}" for v in gc["rel_err"]) + f" | {norm:.3g}")
                L.append(f"| {r['horizon']} | " + " | ".join(cells) + " | " + tail + " |")
        if centre.get("horizons"):
            from design.plots import horizon_figure
            hs = [r["horizon"] for r in centre["horizons"]]
            horizon_figure(hs, centre["horizons"], ((2, "d G1 / d x (% per coded unit)"), (3, "d G2 / d x (% per coded unit)")),
                           f"device window, production slice at {centre['design']} ({centre['spheres']} sphere slots, "
                           f"{centre['plans']} snapshots, dt {centre['dt_s']:.3g} s)", d / "production_horizon.png")
            L += ["", "![Gradient against H at the centre](production_horizon.png)"]
            extra = [json.loads(p.read_text()) for p in sorted(d.glob("signs_A110_B3_C5_seed*.json"))]
            extra = [r for r in extra if any(int(h["horizon"]) == centre["horizon"] for h in r.get("horizons") or [])]
            sa = sign_agreement([centre] + extra, hard_at=partial(hard_outcomes, surface=args.full_runs))
            L += ["", "## Sign agreement with full-run finite differences (issue 12, section 3)", "",
                  f"AD: the per-snapshot forward-mode gradient of the anchored G1, G2 at H = {sa['horizon']}, "
                  f"{sa['snapshots']} snapshots from {sa['records']} warm-up(s) (mixture plans {sa['seeds']}), se from the "
                  f"{'spread of the warm-ups means' if sa['ad_se_basis'] == 'warm-ups' else 'spread of the snapshots'}; "
                  "FD: central differences of the hard outcomes over full 1 s runs at the centre "
                  f"+- {sa['steps'][0]:g} r/min, +- {sa['steps'][1]:g} mm, +- {sa['steps'][2]:g} deg (one factor at a time), "
                  "Welch se of the plan means (paired se over the common plans in brackets). Both per coded unit; "
                  "a sign is compared only where both exceed 2 se.", "",
                  "| factor | runs (+, -) | outcome | AD (se) | full-run FD (se; paired se) | verdict |",
                  "|---|---|---|---|---|---|"]
            for f, fac in sa["factors"].items():
                for q in (q for q in SIGN_OUTCOMES if q in fac):
                    e = fac[q]
                    runs = "none" if fac["runs"] is None else f"{fac['runs'][0]}, {fac['runs'][1]}"
                    L.append(f"| {f} | {runs} | {q} | {_g(e['ad'])} ({_g(e['ad_se'])}) | {_g(e['fd'])} "
                             f"({_g(e['fd_se'])}; {_g(e['fd_se_paired'])}) | {e['verdict']} |")
            verdicts = [fac[q]["verdict"] for fac in sa["factors"].values() for q in ("G1", "G2")]
            L += ["", "G2_expected: the scratch rule's expected G2 given each run's loads (the hard count's mean "
                  "without the Bernoulli draw's noise), the like-for-like quantity for the surrogate's G2; it is "
                  "listed where the runs record it and the verdict count below is over the hard outcomes."]
            L += ["", "Verdicts: " + ", ".join(f"{v} {verdicts.count(v)}" for v in sorted(set(verdicts))) + "."]
            ve = [fac["G2_expected"]["verdict"] for fac in sa["factors"].values() if "G2_expected" in fac]
            if ve:
                L += ["", "Expected-G2 verdicts: " + ", ".join(f"{v} {ve.count(v)}" for v in sorted(set(ve))) + "."]
            prof = factor_profiles(partial(hard_outcomes, surface=args.full_runs), tuple(centre["design"]))
            L += ["", "What the central differences sit on: the full runs along each factor through the centre, the "
                      "others held (mean over plans, se = sd / sqrt(plans)).", "",
                  "| factor | design A/B/C | plans | G1 % (se) | G2 % (se) | G2 expected % (se) |", "|---|---|---|---|---|---|"]
            for f, rows in prof.items():
                for r in rows:
                    cell = lambda q: "n/a" if q not in r else f"{_f(r[q])} ({_f(r[q + '_se'])})"
                    L.append(f"| {f} | {'/'.join(f'{v:g}' for v in r['design'])} | {r['plans']} | {cell('G1')} | "
                             f"{cell('G2')} | {cell('G2_expected')} |")
            rd = _remainder_lines(sa, [] if model is None else device_report._at_model(runs_all, model))
            L += rd["lines"]
            summary_extra["remainder_difference"] = rd["pairs"]
            tl = _tail_layer_lines(d)
            L += tl["lines"]
            summary_extra["tail_layer"] = tl["summary"]
            relax = _relaxation_lines(d, centre["design"], sa)
            L += relax["lines"]
            summary_extra["relaxation"] = relax["summaries"]
            longest = max((x for x in relax["summaries"] if x["factors"]), key=lambda x: x["moves"] * x["rewarm_steps"],
                          default=None)
            snap_t = centre.get("snapshot_time_s")
            for f, p in rd["pairs"].items():
                if longest is None or not snap_t or not p["settled_s"] or f not in longest["factors"]:
                    continue
                reach = max(snap_t) + longest["moves"] * longest["rewarm_steps"] * longest["dt_s"]
                L += ["", f"Timing ({f}): the re-warms start from snapshots at {min(snap_t):.3f}-{max(snap_t):.3f} s of "
                      f"machine time (plan {centre.get('seed', 0)}'s warm-up) and the longest "
                      f"({longest['moves']} x {longest['rewarm_steps']} steps) reaches {reach:.2f} s; the full runs' "
                      f"remainder difference for {f} takes its final sign beyond 2 se from {p['settled_s']:.2f} s on "
                      f"(section \"When the design acts on G1 over a full run\"), "
                      + ("after" if p["settled_s"] > reach else "before") + " the longest re-warm ends."]
            rg = _rsm_gradient_lines(surf, sa, relax["summaries"], args)
            L += rg["lines"]
            summary_extra["rsm_gradient"] = {"surface": rg["check"], "every_run": rg["every_run"]}
            tail = _tail_lines(d, [centre] + extra, sa, rg["check"])
            L += tail["lines"]
            summary_extra["tail_windows"] = tail["summary"]
        if centre.get("cost"):
            c = centre["cost"]
            mem = c.get("memory", {})
            L += ["", "## Cost at the centre (this machine, one core)", "",
                  f"One value (K = {centre['plans']} windows of H = {centre['horizon']} steps): {c['value_s']:.2f} s; "
                  f"forward mode (3 tangents) {c['forward_s']:.2f} s = {c['forward_ratio']:.2f} x; checkpointed reverse "
                  f"{c['reverse_s']:.2f} s = {c['reverse_ratio']:.2f} x. XLA temporaries: value "
                  f"{(mem.get('value') or {}).get('temp_size_in_bytes', 0) / 1e6:.0f} MB, forward "
                  f"{(mem.get('forward') or {}).get('temp_size_in_bytes', 0) / 1e6:.0f} MB, reverse "
                  f"{(mem.get('reverse') or {}).get('temp_size_in_bytes', 0) / 1e6:.0f} MB; peak RSS "
                  f"{centre['peak_rss_mb']:.0f} MB. Warm-up and snapshots {centre['wall_s']['build_and_snapshots']:.0f} s."]
    text = "\n".join(L) + "\n"
    (d / "production_report.md").write_text(text)
    (d / "production_summary.json").write_text(json.dumps({"anchor": anchor, "tracking": tr, "sieving_rate": sv, "window_length": wl, "replicates": rel, "sign_agreement": sa, **summary_extra}, indent=1, allow_nan=False))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

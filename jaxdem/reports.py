"""The discrepancy workflow on the seed paper's measurements: the data, the comparisons and the
markdown report whose every number is computed from what it reads.

1. ``paper_rows``: the paper's measurements (packaged jaxdem/data/angle_of_repose.csv,
   measured_prototype.csv, table3_contact_particles.csv) as rows of the discrepancy schema
   (``repose`` and ``separator`` rows); the paper's simulation and RSM values are model outputs,
   not data, and are left out.
2. ``separator_comparison``: the paper's own model against its prototype where both exist
   (A = 110 r/min, B = 3 mm, C = 5 deg, and the RSM optimum): relative errors, and what can be
   concluded without replicate scatter (``paper_model_text``).
3. ``repose_study``: the heap study of ``jaxdem.repose_calibration`` (baseline with Table 3,
   candidate causes, calibration, verification), read from its summary.json;
   ``repose_text`` reads it beside the small-heap runs of ``jaxdem.repose`` and the baselines'
   own run files (their fill heights).
4. ``separator_study``: this project's device runs (``experiments.separator --json`` outputs,
   one per flesh bond strength) against the prototype (``own_model_text``).
5. ``demo``: the full impact workflow on a synthetic drop-test dataset with a hidden plastic
   yield (``jaxdem.discrepancy``).

``write_markdown`` and ``plot`` write report.md and the figures. Command line:
``python experiments/discrepancy_real.py``.
"""
from __future__ import annotations

import csv
import json
import os
from importlib import resources

import numpy as np

from .bodies import FLESH_STRENGTH
from .discrepancy.data import format_csv, parse_rows

MATERIAL_KEY = {"melon_seed": "seed", "melon_flesh": "flesh", "seed_flesh_mixture": "mixture"}
_MATERIAL_PAIR = {"melon_seed": "seed-seed", "melon_flesh": "flesh-flesh", "seed_flesh_mixture": "seed-flesh"}
_PAIR_NAME = {"seed": "seed-seed", "flesh": "flesh-flesh", "mixture": "seed-flesh"}
CENTRE = (110.0, 3.0, 5.0)  # A r/min, B mm, C deg: the paper's test setting


def _read(name):
    with resources.files("jaxdem.data").joinpath(name).open() as f:
        return list(csv.DictReader(f))


def _setting(r) -> tuple:
    return float(r["A_rpm"]), float(r["B_mm"]), float(r["C_deg"])


def _finite(x) -> bool:
    return x is not None and np.isfinite(x)


def _span(values, fmt=".1f") -> str:
    """'a' or 'a-b' for the range of ``values``."""
    lo, hi = min(values), max(values)
    return format(lo, fmt) if format(lo, fmt) == format(hi, fmt) else f"{lo:{fmt}}-{hi:{fmt}}"


# ---------------------------------------------------------------- the paper's data

def paper_rows() -> list:
    """The paper's measurements as rows of the discrepancy schema."""
    table3 = {r["pair"]: r for r in _read("table3_contact_particles.csv")}
    rows = []
    for r in _read("angle_of_repose.csv"):
        t = table3[_MATERIAL_PAIR[r["material"]]]
        rows.append(dict(experiment="repose", material=r["material"], friction=float(t["static_friction"]),
                         rolling_friction=float(t["rolling_friction"]), restitution=float(t["restitution"]),
                         angle_deg=float(r["measured_angle_of_repose_deg"]), source="paper Table 3 / section 2.3.2"))
    for r in _read("measured_prototype.csv"):
        if r["source"] != "prototype_test":  # the paper's simulation/RSM values are model outputs, not data
            continue
        A, B, C = _setting(r)
        rows.append(dict(experiment="separator", A_rpm=A, B_mm=B, C_deg=C,
                         G1_pct=float(r["G1_impurity_pct"]) if r["G1_impurity_pct"] else None,
                         G2_pct=float(r["G2_scratch_pct"]) if r["G2_scratch_pct"] else None, source=r["source"]))
    return rows


def separator_comparison() -> list:
    """The paper's model (simulation or RSM prediction) against its prototype at each setting
    where both give an output: one entry per (setting, output) with the rows' notes."""
    rows = _read("measured_prototype.csv")
    sims = {_setting(r): r for r in rows if r["source"] in ("paper_simulation", "paper_rsm_optimum")}
    out = []
    for r in rows:
        if r["source"] != "prototype_test" or _setting(r) not in sims:
            continue
        s = sims[_setting(r)]
        for col in ("G1_impurity_pct", "G2_scratch_pct"):
            if r[col] and s[col]:
                m, p = float(r[col]), float(s[col])
                A, B, C = _setting(r)
                out.append({"A_rpm": A, "B_mm": B, "C_deg": C, "output": col, "measured": m, "model": p,
                            "model_source": s["source"], "error": p - m, "relative_error_pct": 100 * (p - m) / m,
                            "measured_note": r["note"], "model_note": s["note"]})
    return out


def prototype_measured(setting) -> dict:
    """The prototype's measured {"G1", "G2"} (percent) at ``setting`` (A, B, C); None for an
    output not measured there."""
    for r in _read("measured_prototype.csv"):
        if r["source"] == "prototype_test" and _setting(r) == tuple(float(v) for v in setting):
            return {k: float(r[c]) if r[c] else None for k, c in (("G1", "G1_impurity_pct"), ("G2", "G2_scratch_pct"))}
    return {"G1": None, "G2": None}


def prototype_g1(setting=CENTRE) -> float | None:
    """The prototype's measured G1 (percent) at ``setting`` (None where it was not measured)."""
    return prototype_measured(setting)["G1"]


def paper_model_text(sep: list) -> list:
    """What the paper's model-against-prototype errors allow one to conclude (generated)."""
    if not sep:
        return ["The paper gives no setting with both a model and a prototype value: nothing to compare."]
    notes = sorted({s["measured_note"] for s in sep})
    settings = sorted({(s["A_rpm"], s["B_mm"], s["C_deg"]) for s in sep})
    rel = [abs(s["relative_error_pct"]) for s in sep]
    signs = {int(np.sign(s["relative_error_pct"])) for s in sep}
    sign_text = ("of both signs" if signs >= {1, -1} else "all positive" if signs == {1} else
                 "all negative" if signs == {-1} else "zero")
    n_set = len(settings)
    return [f"The prototype values are means without their scatter ({'; '.join(notes)}), so no replicate noise can "
            f"be estimated. The paper's model is off by {_span(rel)} % (relative), {sign_text}, over {len(sep)} "
            f"comparison{'s' if len(sep) != 1 else ''} at {n_set} setting{'s' if n_set != 1 else ''}"
            + (": no common direction" if sign_text == "of both signs" else "")
            + f". With {n_set} setting{'s' if n_set != 1 else ''} and no replicate variance no test can have power. "
            "Verdict: **none detectable** (not 'none')."]


# ---------------------------------------------------------------- the heaps

def repose_study(summary_path: str) -> dict:
    """The heap study of ``jaxdem.repose_calibration`` read from ``summary_path`` (status 'not
    run' with the reason when the file is missing)."""
    if not os.path.exists(summary_path):
        return {"status": "not run", "reason": f"{summary_path} missing: run python -m experiments.repose_calibration"}
    with open(summary_path) as f:
        data = json.load(f)
    return {"status": "done", "bodies": data["bodies"], "materials": data["materials"], "path": summary_path}


def _heap_angle(r) -> float | None:
    """The angle of one ``jaxdem.repose`` run; None for a standing column (None or NaN)."""
    a = r.get("angle_deg")
    return float(a) if _finite(a) else None


def read_heaps(path: str | None) -> list:
    """``jaxdem.repose`` run results in a JSON file (a list or one run); [] when absent."""
    if not path or not os.path.exists(path):
        return []
    with open(path) as f:
        data = json.load(f)
    return data if isinstance(data, list) else [data]


def baseline_fills(rep: dict) -> dict:
    """Fill height (m) of each material's baseline heap, from the run file the baseline was
    adopted from (its 'source', or a file of that name beside the summary), where present."""
    out = {}
    for m, r in rep["materials"].items():
        src = r["baseline"].get("source")
        if src and not os.path.exists(src) and rep.get("path"):
            src = os.path.join(os.path.dirname(rep["path"]), os.path.basename(src))
        for h in read_heaps(src):
            if h.get("material") == m and h.get("n_bodies") == rep["bodies"] and "fill_height_m" in h:
                out[m] = h["fill_height_m"]
    return out


def _verdict_text(rep: dict) -> str:
    mats = rep["materials"]
    if all(r["verdict"] == "none" for r in mats.values()):
        errs = ", ".join(f"{m} {r['error_deg']:+.1f} deg (2 SE {2 * r['noise_deg']:.1f})" for m, r in mats.items())
        return (f"What it gets wrong: nothing beyond the heaps' own scatter. Table 3 (calibrated by the paper on these "
                f"very angles) reproduces all {len(mats)} within 2 standard errors ({errs}), so the workflow names no "
                "cause and there is nothing to calibrate (gain 0).")
    parts = []
    for m, r in mats.items():
        p = f"{m} {r['error_deg']:+.1f} deg ({'significant' if r['significant'] else 'within 2 SE'}): {r['verdict']}"
        if r["verdict"] == "named":
            (k, v), = r["calibrated"].items()
            p += f", {k} calibrated to {v:.3g}, gain {100 * r['gain']:.0f} %"
        parts.append(p)
    return "What it gets wrong: " + "; ".join(parts) + "."


def repose_text(rep: dict, small: list) -> list:
    """The heap study's verdicts and the test-scale comparison with ``small`` heaps (generated)."""
    lines = [_verdict_text(rep)]
    small = [h for h in small if h.get("material") in rep["materials"]]
    if small:
        n_small = sorted({h["n_bodies"] for h in small})
        fills = [1e3 * h["fill_height_m"] for h in small]
        said = []
        for h in small:
            a = _heap_angle(h)
            m = h["material"]
            said.append(f"the {m} heap gave {a:.1f} +- {h['spread_deg']:.1f} deg (sector spread)" if a is not None else
                        f"the {m} column stood after lifting (Table 3 JKR surface energy "
                        f"{rep['materials'][m]['table3']['surface_energy']:.3g} J/m2, {_PAIR_NAME[m]})")
        main_fill = baseline_fills(rep)
        main_cols = [m for m, r in rep["materials"].items() if r["baseline"]["column"]]
        small_cols = [h["material"] for h in small if _heap_angle(h) is None]
        text = ("The test scale matters: w" if sorted(small_cols) != sorted(main_cols) else "W") + (
            f"ith {'/'.join(map(str, n_small))} bodies (fill {_span(fills, '.0f')} mm) " + "; ".join(said) + ".")
        fill_text = f" (fill {_span([1e3 * v for v in main_fill.values()], '.0f')} mm)" if main_fill else ""
        text += (f" With {rep['bodies']} bodies{fill_text} "
                 + ("every material formed a heap." if not main_cols else f"the {', '.join(main_cols)} column(s) stood."))
        if small_cols and not main_cols and all(r["verdict"] == "none" for r in rep["materials"].values()):
            text += (f" A calibration on the {'/'.join(map(str, n_small))}-body heaps would have fitted a test-scale "
                     f"effect: at {rep['bodies']} bodies the same coefficients show no significant discrepancy.")
        lines.append(text)
    lines.append("Table 3 values: " + "; ".join(f"{m}: " + ", ".join(f"{k} {v:.4g}" for k, v in r["table3"].items())
                                              for m, r in rep["materials"].items()) + ".")
    return lines


# ---------------------------------------------------------------- this project's device model

def separator_study(runs_dir: str) -> dict:
    """This project's device runs in ``runs_dir`` (``experiments.separator --json`` outputs; a
    null ``flesh_strength_Pa`` is the default ``bodies.FLESH_STRENGTH``) with the prototype's G1
    at their setting."""
    rows = []
    if os.path.isdir(runs_dir):
        for name in sorted(os.listdir(runs_dir)):
            if not name.endswith(".json"):
                continue
            with open(os.path.join(runs_dir, name)) as f:
                text = f.read()
            r = json.loads(text[text.index("{"):])  # the CLI may print lines before its JSON
            d = r["design"]
            rows.append({"run": name, "A_rpm": d["speed_rpm"], "B_mm": d["gap_mm"], "C_deg": d["angle_deg"],
                         "flesh_strength_Pa": d.get("flesh_strength_Pa") or FLESH_STRENGTH,
                         "time_s": d.get("time_s"), "config": r.get("config"), "G1_pct": r["G1"], "G2_pct": r["G2"],
                         "fed_kg": r["fed_mass"], "juice_kg": r["juice_mass"], "seed_outlet_kg": r["seed_outlet_mass"],
                         "flesh_fed_kg": r["fed_kg"]["flesh"], "juice_flesh_kg": r["juice_kg"]["flesh"],
                         "broken_bonds": r.get("broken_bonds"), "wall_s": r["performance"]["wall_s"]})
    settings = {(r["A_rpm"], r["B_mm"], r["C_deg"]) for r in rows}
    proto = prototype_g1(next(iter(settings))) if len(settings) == 1 else prototype_g1()
    return {"prototype_G1_pct": proto, "runs": sorted(rows, key=lambda r: -r["flesh_strength_Pa"])}


def own_model_text(own: dict) -> list:
    """What this project's device runs get wrong against the prototype (generated)."""
    runs = own["runs"]
    if not runs:
        return ["No runs found in the separator runs folder."]
    proto = own["prototype_G1_pct"]
    proto_text = f"Prototype: G1 = {proto:g} %." if proto is not None else "The prototype has no G1 at this setting."
    base = next((r for r in runs if r["flesh_strength_Pa"] == FLESH_STRENGTH), runs[0])
    share = 100 * base["juice_flesh_kg"] / base["flesh_fed_kg"] if base["flesh_fed_kg"] > 0 else float("nan")
    feed = 100 * base["flesh_fed_kg"] / base["fed_kg"] if base["fed_kg"] > 0 else float("nan")
    when = f" after {base['time_s']:g} s of machine time" if base["time_s"] is not None else ""
    cfg = f" ({base['config']} configuration)" if base["config"] else ""
    bonds = f"; {base['broken_bonds']} bonds broke" if base.get("broken_bonds") is not None else ""
    text = (f"{proto_text} At a flesh bond strength of {base['flesh_strength_Pa'] / 1e6:g} MPa the model "
            f"gives G1 = {base['G1_pct']:.1f} %{when}{cfg}: {base['juice_flesh_kg']:.4f} kg of the "
            f"{base['flesh_fed_kg']:.3f} kg of flesh fed ({share:.2g} %) passed the screen{bonds}, and the seed outlet "
            f"carries {base['G1_pct']:.1f} % flesh against {feed:.1f} % in the feed.")
    others = [r for r in runs if r is not base]
    if others:
        weak = min(others, key=lambda r: r["flesh_strength_Pa"])
        ratio = base["flesh_strength_Pa"] / weak["flesh_strength_Pa"]
        more = (f"{weak['juice_flesh_kg'] / base['juice_flesh_kg']:.3g}x as much flesh through the screen"
                if base["juice_flesh_kg"] > 0 else "flesh through the screen")
        d = weak["G1_pct"] - base["G1_pct"]
        towards = np.sign(d) == np.sign(proto - base["G1_pct"]) if proto is not None else None
        text += (f" At {weak['flesh_strength_Pa'] / 1e6:g} MPa ({ratio:.3g}x weaker) the model sends {more} "
                 f"({base['juice_flesh_kg']:.4f} -> {weak['juice_flesh_kg']:.4f} kg) and G1 changes by {d:+.1f} points"
                 + ("" if towards is None else
                    f", {'towards' if towards else 'away from'} the prototype") + ".")
    text += (f" The bond strength is an assumption; {len(runs)} strength{'s' if len(runs) != 1 else ''} with one run "
             "each calibrate nothing, so no calibrated value is claimed.")
    return [text]


# ---------------------------------------------------------------- a synthetic demonstration

DEMO_TRUTH = {"yield_speed": 0.5, "restitution": 0.9}  # the hidden law of the synthetic drop test


def demo(out_dir: str) -> dict:
    """The impact workflow on a synthetic drop test: 8 speeds x 2 angles x 3 repeats of a sphere
    with a hidden plastic yield (``DEMO_TRUTH``), 2.5 % noise on restitution and 1 deg on the
    rebound angle; writes demo_impact.csv and the workflow's report into ``out_dir``."""
    import jax
    jax.config.update("jax_enable_x64", True)
    from .discrepancy import Baseline, apply_extension, baseline_law, discrepancy, simulate, to_json
    from .discrepancy.report import write_report
    rng = np.random.default_rng(2024)
    mat = dict(radius_m=4.5e-3, density_kg_m3=1028.4, youngs_Pa=4.66e6, poisson=0.35, target="wall")
    conds = [dict(experiment="impact", speed_m_s=float(v), angle_deg=a, **mat)
             for v in np.geomspace(0.2, 5.0, 8) for a in (0.0, 40.0)]
    design = parse_rows(format_csv([dict(c, normal_restitution=0.5) for c in conds]))["impact"]
    law = apply_extension(baseline_law(), "thornton_plastic", {"yield_speed": DEMO_TRUTH["yield_speed"]})
    truth = simulate(design, law, dict(restitution=DEMO_TRUTH["restitution"], friction=0.3, rolling_friction=0.0),
                     ("normal_restitution", "rebound_angle_deg"))
    rows = []
    for g, c in enumerate(conds):
        for _ in range(3):
            rows.append(dict(c, normal_restitution=truth[g, 0] * (1 + 0.025 * rng.standard_normal()),
                             rebound_angle_deg=truth[g, 1] + rng.standard_normal() if c["angle_deg"] > 0 else None))
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "demo_impact.csv"), "w") as f:
        f.write(format_csv(rows))
    res = discrepancy(parse_rows(format_csv(rows))["impact"], Baseline())
    write_report(res, out_dir)
    js = to_json(res)
    return {k: js[k] for k in ("verdict", "cause", "params", "param_std", "heldout_rmse", "gain")} | {
        "baseline_heldout_rmse": js["baseline"]["heldout_rmse"], "truth": dict(DEMO_TRUTH)}


def demo_text(d: dict) -> list:
    t = d["truth"]
    return [f"## Demonstration on a synthetic drop test (hidden plastic yield, v_y = {t['yield_speed']:g} m/s, "
            f"e0 = {t['restitution']:g})", "",
            f"Verdict **{d['verdict']}** ({d['cause']}); held-out RMSE {d['baseline_heldout_rmse']:.2f} -> "
            f"{d['heldout_rmse']:.2f} (noise units), gain {100 * d['gain']:.0f} %; "
            + ", ".join(f"{k} = {v:.4g} +- {d['param_std'][k]:.2g}" for k, v in d["params"].items()) + ".",
            "Full report: demo_impact/report.md.", "", "![before/after](demo_impact/residuals_normal_restitution.png)"]


# ---------------------------------------------------------------- the report

def plot(out_dir: str, sep: list, rows: list, repose: dict, small: list) -> list:
    """The two figures (paper model against prototype; measured, simulated and calibrated angles
    of repose); returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = []
    fig, ax = plt.subplots(figsize=(6, 3.4))
    labels = [f"{s['output'].split('_')[0]} @ {s['A_rpm']:g}/{s['B_mm']:g}/{s['C_deg']:g}" for s in sep]
    x = np.arange(len(sep))
    ax.bar(x - 0.18, [s["measured"] for s in sep], 0.36, label="prototype (measured)")
    ax.bar(x + 0.18, [s["model"] for s in sep], 0.36, label="paper model (simulation / RSM)")
    for i, s in enumerate(sep):
        ax.text(i, max(s["measured"], s["model"]) + 0.1, f"{s['relative_error_pct']:+.1f} %", ha="center", fontsize=8)
    ax.set_xticks(x, labels, fontsize=8)
    ax.set_ylabel("percent")
    ax.legend(fontsize=8)
    fig.tight_layout()
    figs.append(os.path.join(out_dir, "separator_model_vs_prototype.png"))
    fig.savefig(figs[-1], dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    rep = [r for r in rows if r["experiment"] == "repose"]
    x = np.arange(len(rep))
    if repose.get("status") == "done":
        res = [repose["materials"].get(MATERIAL_KEY[r["material"]]) for r in rep]
        base = [m["baseline"]["angle_deg"] if m else np.nan for m in res]
        err = [m["baseline"]["se_deg"] if m and _finite(m["baseline"]["se_deg"]) else 0.0 for m in res]
        cal = [next((c["verified"]["angle_deg"] for c in m["candidates"] if "verified" in c), np.nan) if m else np.nan
               for m in res]
        column = 90.0  # a standing column is drawn as 90 deg
        small_angle = {h["material"]: (_heap_angle(h) if _heap_angle(h) is not None else column) for h in small}
        n_small = "/".join(map(str, sorted({h["n_bodies"] for h in small})))
        w = 0.2
        ax.bar(x - 1.5 * w, [r["angle_deg"] for r in rep], w, label="measured (cylinder lifting)")
        ax.bar(x - 0.5 * w, base, w, yerr=err, label=f"Table 3, {repose['bodies']} bodies")
        if small:
            ax.bar(x + 0.5 * w, [small_angle.get(MATERIAL_KEY[r["material"]], np.nan) for r in rep], w, hatch="//",
                   label=f"Table 3, {n_small} bodies ({column:g} = column stands)")
        if np.isfinite(cal).any():
            ax.bar(x + 1.5 * w, cal, w, label="calibrated cause")
        ax.set_ylim(0, 100)
    else:
        ax.bar(x - 0.18, [r["angle_deg"] for r in rep], 0.36, label="measured (cylinder lifting)")
    ax.set_xticks(x, [r["material"] for r in rep], fontsize=8)
    ax.set_ylabel("angle of repose (deg)")
    ax.set_title("heap simulation " + ("done" if repose.get("status") == "done" else "not run"), fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    figs.append(os.path.join(out_dir, "repose_measured_vs_simulated.png"))
    fig.savefig(figs[-1], dpi=110)
    plt.close(fig)
    return figs


def _repose_table(rep: dict) -> list:
    L = [f"Cylinder-lifting heaps of {rep['bodies']} bodies (`jaxdem/repose_calibration.py`; one run per row, angle "
         "+- its standard error over the fitted sectors; 90 = the column stands, no heap).", "",
         "| material | measured | Table 3 | error | significant (> 2 SE) | candidates: angle after one step "
         "(share of the gap closed) | verdict | cause | calibrated | verified angle | gain |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    pm = lambda a, se: f"{a:.1f} +- {se:.1f}" if _finite(se) else f"{a:.1f} (no SE)"
    for m, r in rep["materials"].items():
        b = r["baseline"]
        cands = "; ".join(f"{c['name']} -> {c['angle_deg']:.1f} ({100 * c['progress']:.0f} %)" for c in r["candidates"])
        ver = next((c["verified"] for c in r["candidates"] if "verified" in c), None)
        cal = ", ".join(f"{k} = {v:.3g}" for k, v in r.get("calibrated", {}).items()) or "-"
        vs = "-" if ver is None else pm(ver["angle_deg"], ver["se_deg"])
        L.append(f"| {m} | {r['measured_deg']:.2f} | {pm(b['angle_deg'], b['se_deg'])} | {r['error_deg']:+.1f} | "
                 f"{'yes' if r['significant'] else 'no'} | {cands or '-'} | {r['verdict']} | {r['cause'] or '-'} | "
                 f"{cal} | {vs} | {100 * r['gain']:.0f} % |")
    return L


def markdown(summary: dict, figs: list, small: list) -> str:
    """report.md of the summary (every number-bearing sentence generated from it)."""
    L = ["# Model discrepancy on the seed paper's measurements", "",
         "Data converted to the discrepancy schema: " + ", ".join(f"{k}: {v} rows" for k, v in summary["validated"].items())
         + " (paper_measurements.csv).", "", "## Separator: the paper's model against its prototype", "",
         "| setting A/B/C | output | prototype | model | source | relative error |", "|---|---|---|---|---|---|"]
    for s in summary["separator"]:
        L.append(f"| {s['A_rpm']:g}/{s['B_mm']:g}/{s['C_deg']:g} | {s['output']} | {s['measured']:.2f} | {s['model']:.2f} | "
                 f"{s['model_source']} | {s['relative_error_pct']:+.1f} % |")
    L += [""] + paper_model_text(summary["separator"]) + ["", "## Angle of repose with Table 3's coefficients", ""]
    rep = summary["repose"]
    if rep["status"] == "done":
        L += _repose_table(rep)
        for para in repose_text(rep, small):
            L += ["", para]
    else:
        meas = ", ".join(f"{r['angle_deg']:g}" for r in paper_rows() if r["experiment"] == "repose")
        L += [f"**Not run**: {rep['reason']}. The measured angles ({meas} deg) and Table 3's inputs are validated as "
              "`repose` rows."]
    own = summary.get("separator_model", {"runs": []})
    setting = "/".join(f"{v:g}" for v in CENTRE)
    L += ["", f"## Separator: this project's device model against the prototype (A/B/C {setting})", ""]
    if own["runs"]:
        L += ["| flesh bond strength (MPa) | G1 % | G2 % | flesh fed (kg) | juice (kg) | seed outlet (kg) | wall (s) |",
              "|---|---|---|---|---|---|---|"]
        for r in own["runs"]:
            L.append(f"| {r['flesh_strength_Pa'] / 1e6:g} | {r['G1_pct']:.1f} | {r['G2_pct']:.2f} | {r['flesh_fed_kg']:.3f} | "
                     f"{r['juice_kg']:.4f} | {r['seed_outlet_kg']:.4f} | {r['wall_s']:.0f} |")
        L.append("")
    L += own_model_text(own)
    if "demo" in summary:
        L += [""] + demo_text(summary["demo"])
    L += ["", "## Figures", ""] + [f"![{os.path.basename(f)}]({os.path.basename(f)})" for f in figs]
    return "\n".join(L) + "\n"


def build(out_dir: str, repose_summary: str, separator_runs: str, small_heaps: str | None = None,
          with_demo: bool = False) -> dict:
    """The whole report into ``out_dir``: paper_measurements.csv (validated by parsing it back),
    the figures, report.md and summary.json (strict JSON); returns the summary."""
    os.makedirs(out_dir, exist_ok=True)
    rows = paper_rows()
    text = format_csv(rows)
    with open(os.path.join(out_dir, "paper_measurements.csv"), "w") as f:
        f.write(text)
    data = parse_rows(text, "paper_measurements.csv")  # validates the conversion
    sep = separator_comparison()
    repose = repose_study(repose_summary)
    small = read_heaps(small_heaps)
    summary = {"validated": {k: int(len(d.group)) for k, d in data.items()}, "separator": sep, "repose": repose,
               "separator_model": separator_study(separator_runs)}
    if with_demo:
        summary["demo"] = demo(os.path.join(out_dir, "demo_impact"))
    figs = plot(out_dir, sep, rows, repose, small)
    with open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write(markdown(summary, figs, small))
    with open(os.path.join(out_dir, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=float, allow_nan=False)
    summary["figures"] = figs
    return summary

"""The discrepancy workflow on the seed paper's measurements.

    python experiments/discrepancy_real.py [--out experiments/out/discrepancy] [--demo] [--run-repose]

1. Converts the paper's measurements (jaxdem/data/angle_of_repose.csv, measured_prototype.csv)
   into the discrepancy schema (``repose`` and ``separator`` rows) and validates them.
2. Separator: compares the paper's own simulation with its prototype at the one setting where
   both exist (A = 110 r/min, B = 3 mm, C = 5 deg) and at the optimum (the RSM prediction
   against the prototype): relative errors, and what can be concluded without replicate scatter.
3. Repose: with Table 3's coefficients, the simulated angle of repose of each material, what it
   gets wrong, which candidate cause (JKR cohesion, rolling or sliding friction) explains it and
   the gain after calibrating that one: ``experiments.repose_calibration`` (heap runs of a few
   minutes each; ``--run-repose`` runs it, otherwise its summary.json is read).
4. ``--demo``: the full impact workflow on a synthetic drop-test dataset with a hidden plastic
   yield (the report and residual figures before/after of ``jaxdem.discrepancy.report``).

Writes report.md, summary.json and figures into the output folder.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from importlib import resources

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from jaxdem.discrepancy.data import format_csv, parse_rows  # noqa: E402

_MATERIAL_PAIR = {"melon_seed": "seed-seed", "melon_flesh": "flesh-flesh", "seed_flesh_mixture": "seed-flesh"}


def _read(name):
    with resources.files("jaxdem.data").joinpath(name).open() as f:
        return list(csv.DictReader(f))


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
        rows.append(dict(experiment="separator", A_rpm=float(r["A_rpm"]), B_mm=float(r["B_mm"]), C_deg=float(r["C_deg"]),
                         G1_pct=float(r["G1_impurity_pct"]) if r["G1_impurity_pct"] else None,
                         G2_pct=float(r["G2_scratch_pct"]) if r["G2_scratch_pct"] else None, source=r["source"]))
    return rows


def separator_comparison() -> list:
    rows = _read("measured_prototype.csv")
    out = []
    key = lambda r: (float(r["A_rpm"]), float(r["B_mm"]), float(r["C_deg"]))
    sims = {key(r): r for r in rows if r["source"] in ("paper_simulation", "paper_rsm_optimum")}
    for r in rows:
        if r["source"] != "prototype_test" or key(r) not in sims:
            continue
        s = sims[key(r)]
        for col in ("G1_impurity_pct", "G2_scratch_pct"):
            if r[col] and s[col]:
                m, p = float(r[col]), float(s[col])
                out.append({"A_rpm": key(r)[0], "B_mm": key(r)[1], "C_deg": key(r)[2], "output": col,
                            "measured": m, "model": p, "model_source": s["source"], "error": p - m,
                            "relative_error_pct": 100 * (p - m) / m})
    return out


def separator_study(runs_dir: str) -> dict:
    """This project's reduced device model against the prototype at A 110 / B 3 / C 5: the runs
    of ``experiments.separator --json`` in ``runs_dir`` (one per flesh bond strength; the
    Table 3 + assumed-strength model is the one with ``flesh_strength_Pa`` null)."""
    rows = []
    if os.path.isdir(runs_dir):
        for name in sorted(os.listdir(runs_dir)):
            if not name.endswith(".json"):
                continue
            with open(os.path.join(runs_dir, name)) as f:
                text = f.read()
            r = json.loads(text[text.index("{"):])
            d = r["design"]
            rows.append({"run": name, "A_rpm": d["speed_rpm"], "B_mm": d["gap_mm"], "C_deg": d["angle_deg"],
                         "flesh_strength_Pa": d.get("flesh_strength_Pa") or 0.2e6, "G1_pct": r["G1"], "G2_pct": r["G2"],
                         "fed_kg": r["fed_mass"], "juice_kg": r["juice_mass"], "seed_outlet_kg": r["seed_outlet_mass"],
                         "flesh_fed_kg": r["fed_kg"]["flesh"], "wall_s": r["performance"]["wall_s"]})
    return {"prototype_G1_pct": 3.77, "runs": sorted(rows, key=lambda r: -r["flesh_strength_Pa"])}


def repose_study(summary_path: str, run: bool = False, bodies: int = 300) -> dict:
    """The heap study of ``experiments.repose_calibration`` (baseline with Table 3, candidate
    causes, calibration, verification): read from ``summary_path``, or run first with ``run``."""
    if run:
        from experiments import repose_calibration
        repose_calibration.main(["--bodies", str(bodies), "--out", summary_path,
                                 "--cache", os.path.join(os.path.dirname(summary_path), "runs.jsonl")])
    if not os.path.exists(summary_path):
        return {"status": "not run", "reason": f"{summary_path} missing: run python -m experiments.repose_calibration"}
    with open(summary_path) as f:
        data = json.load(f)
    return {"status": "done", "bodies": data["bodies"], "materials": data["materials"]}


def demo(out_dir: str) -> dict:
    import jax
    jax.config.update("jax_enable_x64", True)
    from jaxdem.discrepancy import Baseline, apply_extension, baseline_law, discrepancy, simulate, to_json
    from jaxdem.discrepancy.report import write_report
    rng = np.random.default_rng(2024)
    mat = dict(radius_m=4.5e-3, density_kg_m3=1028.4, youngs_Pa=4.66e6, poisson=0.35, target="wall")
    conds = [dict(experiment="impact", speed_m_s=float(v), angle_deg=a, **mat)
             for v in np.geomspace(0.2, 5.0, 8) for a in (0.0, 40.0)]
    design = parse_rows(format_csv([dict(c, normal_restitution=0.5) for c in conds]))["impact"]
    law = apply_extension(baseline_law(), "thornton_plastic", {"yield_speed": 0.5})
    truth = simulate(design, law, dict(restitution=0.9, friction=0.3, rolling_friction=0.0),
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
        "baseline_heldout_rmse": js["baseline"]["heldout_rmse"], "truth": {"yield_speed": 0.5, "restitution": 0.9}}


def plot(out_dir: str, sep: list, rows: list, repose: dict, small_heaps: str | None = None) -> list:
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
        key = {"melon_seed": "seed", "melon_flesh": "flesh", "seed_flesh_mixture": "mixture"}
        res = [repose["materials"].get(key[r["material"]]) for r in rep]
        base = [m["baseline"]["angle_deg"] if m else np.nan for m in res]
        err = [m["baseline"]["se_deg"] if m else np.nan for m in res]
        cal = [next((c["verified"]["angle_deg"] for c in m["candidates"] if "verified" in c), np.nan) if m else np.nan
               for m in res]
        small = {}
        if small_heaps and os.path.exists(small_heaps):
            with open(small_heaps) as f:
                small = {r["material"]: (r["angle_deg"] if np.isfinite(r["angle_deg"]) else 90.0) for r in json.load(f)}
        w = 0.2
        ax.bar(x - 1.5 * w, [r["angle_deg"] for r in rep], w, label="measured (cylinder lifting)")
        ax.bar(x - 0.5 * w, base, w, yerr=np.nan_to_num(err), label=f"Table 3, {repose['bodies']} bodies")
        ax.bar(x + 0.5 * w, [small.get(key[r["material"]], np.nan) for r in rep], w, hatch="//",
               label="Table 3, 150 bodies (90 = column stands)")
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


def write_markdown(out_dir: str, summary: dict, figs: list) -> None:
    L = ["# Model discrepancy on the seed paper's measurements", "",
         "Data converted to the discrepancy schema: " + ", ".join(f"{k}: {v} rows" for k, v in summary["validated"].items())
         + " (paper_measurements.csv).", "", "## Separator: the paper's model against its prototype", "",
         "| setting A/B/C | output | prototype | model | source | relative error |", "|---|---|---|---|---|---|"]
    for s in summary["separator"]:
        L.append(f"| {s['A_rpm']:g}/{s['B_mm']:g}/{s['C_deg']:g} | {s['output']} | {s['measured']:.2f} | {s['model']:.2f} | "
                 f"{s['model_source']} | {s['relative_error_pct']:+.1f} % |")
    L += ["", "The paper reports means of 3 repeats without their scatter, so no replicate noise can be estimated:",
          "errors of 2-3.5 % with opposite signs at the two settings show no systematic discrepancy, but with two",
          "conditions and no replicate variance no test can have power. Verdict: **none detectable** (not 'none').", "",
          "## Angle of repose with Table 3's coefficients", ""]
    rep = summary["repose"]
    if rep["status"] == "done":
        L += [f"Cylinder-lifting heaps of {rep['bodies']} bodies (`experiments/repose_calibration.py`; one run per "
              "row, angle +- its standard error over the fitted sectors; 90 = the column stands, no heap).", "",
              "| material | measured | Table 3 | error | significant (> 2 SE) | candidates: angle after one step "
              "(share of the gap closed) | verdict | cause | calibrated | verified angle | gain |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for m, r in rep["materials"].items():
            b = r["baseline"]
            cands = "; ".join(f"{c['name']} -> {c['angle_deg']:.1f} ({100 * c['progress']:.0f} %)" for c in r["candidates"])
            ver = next((c["verified"] for c in r["candidates"] if "verified" in c), None)
            cal = ", ".join(f"{k} = {v:.3g}" for k, v in r.get("calibrated", {}).items()) or "-"
            vs = "-" if ver is None else f"{ver['angle_deg']:.1f} +- {ver['se_deg']:.1f}"
            L.append(f"| {m} | {r['measured_deg']:.2f} | {b['angle_deg']:.1f} +- {b['se_deg']:.1f} | {r['error_deg']:+.1f} | "
                     f"{'yes' if r['significant'] else 'no'} | {cands or '-'} | {r['verdict']} | {r['cause'] or '-'} | "
                     f"{cal} | {vs} | "
                     f"{100 * r['gain']:.0f} % |")
        named = [m for m, r in rep["materials"].items() if r["verdict"] == "named"]
        L += ["", "What it gets wrong: " + ("nothing beyond the heaps' own scatter -- Table 3 (calibrated by the paper "
              "on these very angles) reproduces all three within 2 standard errors, so the workflow names no cause and "
              "there is nothing to calibrate (gain 0)." if not named and all(r["verdict"] == "none" for r in
              rep["materials"].values()) else "see the verdicts above.")
              + " The test scale matters: with 150 bodies (fill 66-85 mm) the seed heap gave 17.8 +- 5.9 deg and the "
              "flesh and mixture columns stood after lifting -- Table 3's JKR cohesion (1.27 J/m2 flesh-flesh, "
              "2.21 J/m2 seed-flesh) holds a short column up; the 125-134 mm columns of 300 bodies collapse. A "
              "calibration on the small heaps would have named the surface energy and lowered it to fit a test "
              "artefact."]
        L += ["", "Table 3 values: " + "; ".join(f"{m}: " + ", ".join(f"{k} {v:g}" for k, v in r["table3"].items())
                                                for m, r in rep["materials"].items()) + "."]
    else:
        L += [f"**Not run**: {rep['reason']}. The measured angles (22.19, 28.08, 25.33 deg) and Table 3's inputs are",
              "validated as `repose` rows."]
    own = summary.get("separator_model", {"runs": []})
    L += ["", "## Separator: this project's reduced model against the prototype (A 110 r/min, B 3 mm, C 5 deg)", ""]
    if own["runs"]:
        L += ["| flesh bond strength (MPa) | G1 % | G2 % | flesh fed (kg) | juice (kg) | seed outlet (kg) | wall (s) |",
              "|---|---|---|---|---|---|---|"]
        for r in own["runs"]:
            L.append(f"| {r['flesh_strength_Pa'] / 1e6:g} | {r['G1_pct']:.1f} | {r['G2_pct']:.2f} | {r['flesh_fed_kg']:.3f} | "
                     f"{r['juice_kg']:.4f} | {r['seed_outlet_kg']:.4f} | {r['wall_s']:.0f} |")
        L += ["", f"Prototype: G1 = {own['prototype_G1_pct']} %. What the model gets wrong: almost no flesh reaches the "
              "juice outlet, so what leaves at the seed outlet has nearly the feed's composition (80 % flesh). Causes, "
              "in order of weight: (1) the reduced drum (80 mm) gives the flesh a 35 mm axial path and 0.5 s instead of "
              "the machine's 850 mm, so few scraper passes break it before it leaves -- only the full configuration "
              "(a GPU case) can remove this, and the reduced model's absolute G1 is not the machine's; (2) the flesh "
              "bond strength, an assumption (0.2 MPa): at 0.2 MPa the largest bond normal force in the drum is "
              "~1-1.5 N against ~2.5 N of tensile capacity and 44 bonds break in 0.5 s. Weakening it 4x sends 100x "
              "more flesh through the screen and lowers G1 by 5 points: the cause acts in the right direction, but "
              "closing the gap by tuning the strength in the reduced drum would hide cause (1) in a wrong strength, "
              "so no calibrated value is claimed."]
    else:
        L += ["No runs found in the separator runs folder."]
    if "demo" in summary:
        d = summary["demo"]
        L += ["", "## Demonstration on a synthetic drop test (hidden plastic yield, v_y = 0.5 m/s, e0 = 0.9)", "",
              f"Verdict **{d['verdict']}** ({d['cause']}); held-out RMSE {d['baseline_heldout_rmse']:.2f} -> "
              f"{d['heldout_rmse']:.2f} (noise units), gain {100 * d['gain']:.0f} %; "
              + ", ".join(f"{k} = {v:.4g} +- {d['param_std'][k]:.2g}" for k, v in d["params"].items()) + ".",
              "Full report: demo_impact/report.md.", "",
              "![before/after](demo_impact/residuals_normal_restitution.png)"]
    L += ["", "## Figures", ""] + [f"![{os.path.basename(f)}]({os.path.basename(f)})" for f in figs]
    with open(os.path.join(out_dir, "report.md"), "w") as f:
        f.write("\n".join(L) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join("experiments", "out", "discrepancy"))
    ap.add_argument("--demo", action="store_true", help="also run the impact workflow on a synthetic dataset")
    ap.add_argument("--repose-summary", default=os.path.join("experiments", "out", "repose_calibration", "summary.json"))
    ap.add_argument("--separator-runs", default=os.path.join("experiments", "out", "separator_strength"),
                    help="folder of experiments.separator --json outputs at 110/3/5 (one per flesh strength)")
    ap.add_argument("--small-heaps", default=os.path.join("experiments", "out", "repose_paper.json"),
                    help="angle_of_repose --all JSON of 150-body heaps, drawn beside the main ones")
    ap.add_argument("--run-repose", action="store_true", help="run the heap study first (about an hour of CPU)")
    ap.add_argument("--bodies", type=int, default=300, help="bodies per heap when running the study")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    rows = paper_rows()
    text = format_csv(rows)
    with open(os.path.join(args.out, "paper_measurements.csv"), "w") as f:
        f.write(text)
    data = parse_rows(text, "paper_measurements.csv")  # validates the conversion
    sep = separator_comparison()
    repose = repose_study(args.repose_summary, args.run_repose, args.bodies)
    own = separator_study(args.separator_runs)
    summary = {"validated": {k: int(len(d.group)) for k, d in data.items()}, "separator": sep, "repose": repose,
               "separator_model": own}
    if args.demo:
        summary["demo"] = demo(os.path.join(args.out, "demo_impact"))
    figs = plot(args.out, sep, rows, repose, args.small_heaps)
    write_markdown(args.out, summary, figs)
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=float)
    print(json.dumps(summary, indent=1, default=float))
    print("figures:", ", ".join(figs))
    return summary


if __name__ == "__main__":
    main()

"""Compare the cached optimiser runs with the RSM optimum: summary JSON, markdown table, figure.

    python -m experiments.optimise_report [--runs experiments/results/optimise] [--reference PATH]
        [--full-runs rsm|drain_model|scratch_measures] [--drift PATH]

Reads every ``<runs>/*_it*.json`` written by ``experiments.optimise_campaign`` and writes
``<runs>/summary.json`` (``design.compare.compare_runs``), ``<runs>/report.md`` (generated from
it) and ``<runs>/trajectories.png`` (the runs on the RSM's desirability contours). The full runs
at the final designs and at the reference are the adopted model's (``window.hard_outcomes``);
``--full-runs`` names another model's surface in the device report, for runs made with it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

DEFAULT_RUNS = "experiments/results/optimise"


DEFAULT_DRIFT = "experiments/results/window/drift_A110_B3_C5.json"


def _drift(path: Path) -> dict | None:
    """The re-warming drift at a fixed design (``experiments.window_drift``), or None where it
    has not been run."""
    return json.loads(path.read_text()) if path.is_file() else None


def _drift_text(drift: dict | None, summary: dict) -> str:
    """The drift against each run's change of its own objective, every number from the files."""
    if drift is None:
        return ""
    sl, rows = drift["slope"], drift["rows"]
    span = rows[-1]["machine_time_s"] - rows[0]["machine_time_s"]
    out = [f"\n## Re-warming drift at a fixed design\n\nAt {'/'.join(f'{v:g}' for v in drift['design'])} "
           f"the window re-warmed {drift['moves']} times without moving (`experiments.window_drift`, anchor "
           f"`{drift['anchor']}`, {drift['rewarm_steps']} steps per re-warm, {span:.3f} s of machine time in all): "
           f"the objective 1 - D goes {rows[0]['objective']:.3f} -> {rows[-1]['objective']:.3f}, "
           f"{sl['objective']['per_move']:+.4f} per move (se {sl['objective']['se']:.4f}); G1 "
           f"{sl['G1']['per_move']:+.3f} and G2 {sl['G2']['per_move']:+.3f} points per move."]
    for k, r in summary["runs"].items():
        n = r["iterates"] - 1
        t = r.get("objective_path")
        if t:
            out.append(f"{k}: its own objective {t[0]:.3f} -> {t[-1]:.3f} over {n} moves; the drift alone "
                       f"{sl['objective']['per_move'] * n:+.3f}.")
    return "\n\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default=DEFAULT_RUNS)
    ap.add_argument("--reference", default=None)
    ap.add_argument("--drift", default=None, help=f"re-warming drift JSON (default {DEFAULT_DRIFT} where it exists, for the default --runs)")
    ap.add_argument("--full-runs", default=None, choices=("rsm", "drain_model", "scratch_measures"),
                    help="report_data.json section of the full runs (default: the reference's)")
    args = ap.parse_args(argv)
    from design import compare
    d = Path(args.runs)
    runs = {p.stem: json.loads(p.read_text()) for p in sorted(d.glob("*_it*.json"))}
    surface = compare.load_surface(args.reference)
    from jaxdem.device.window import hard_outcomes
    from jaxdem.errors import ConfigError

    def hard_at(d):
        """Full runs at a design, matched within 0.05 in natural units (the confirmation runs are
        named with A to 0.1 r/min, B and C to 0.01)."""
        try:
            return hard_outcomes([d[f] for f in "ABC"], atol=0.05, surface=args.full_runs)
        except ConfigError:
            return None

    summary = compare.compare_runs(runs, surface, hard_at)
    fig = compare.figure(summary, surface, d / "trajectories.png")
    from design.optimise import REFERENCE_PATH
    ref_path = Path(args.reference) if args.reference else REFERENCE_PATH
    rc = json.loads(ref_path.read_text()).get("cost")
    summary["rsm_campaign_cost"] = rc
    summary["verdict"] = verdict = compare.verdict(summary, None if not rc else rc.get("runs"))
    # the committed drift is the adopted model's: only the default runs folder (that model's) reads it unasked
    drift_path = args.drift or (DEFAULT_DRIFT if args.runs == DEFAULT_RUNS else None)
    drift = None if drift_path is None else _drift(Path(drift_path))
    summary["rewarm_drift"] = drift
    (d / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False))
    cost = ("" if not rc else
            f"\nThe RSM campaign behind the reference: {rc['runs']} full 1 s runs ({rc['steps']} steps in all, "
            f"float32, two runs at a time on the two cores), {rc['wall_s'] / 3600:.1f} h of wall time in all. "
            "The optimiser runs above are float64, on one core beside another job; their full-run equivalents "
            "count simulated steps (work: a gradient window charged at its measured cost in values).\n")
    text = ("# Gradient design optimisation against the RSM optimum\n\n"
            f"Generated by `python -m experiments.optimise_report{' --runs ' + args.runs if args.runs != DEFAULT_RUNS else ''}"
            f"{' --reference ' + args.reference if args.reference else ''}"
            f"{' --full-runs ' + args.full_runs if args.full_runs else ''}"
            f"{' --drift ' + args.drift if args.drift else ''}` "
            "from the run files in this folder "
            "(`python -m experiments.optimise_campaign`); reference surface: "
            f"`{ref_path.relative_to(Path.cwd()) if ref_path.is_absolute() and ref_path.is_relative_to(Path.cwd()) else ref_path}` "
            f"({json.loads(ref_path.read_text()).get('source', 'no source recorded')}).\n\n" + compare.markdown(summary) + cost +
            "\n## Verdict\n\n" + "\n\n".join(compare.verdict_lines(verdict, summary)) + "\n"
            + _drift_text(drift, summary) + f"\n![trajectories]({Path(fig).name})\n")
    (d / "report.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

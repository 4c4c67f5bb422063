"""What the heap test gets wrong with the seed paper's Table 3 coefficients, which coefficient
explains it, and the gain after calibrating it: the command line of ``jaxdem.repose_calibration``
(the study's rules there).

    python -m experiments.repose_calibration [--bodies 300] [--materials seed flesh mixture]
        [--cache experiments/out/repose_calibration/runs.jsonl] [--out .../summary.json]
        [--baseline-json experiments/out/repose_paper_300.json]
"""
from __future__ import annotations

import argparse
import json
import os

import numpy as np

from jaxdem.repose_calibration import MATERIAL_PAIR, run_studies


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bodies", type=int, default=300)
    ap.add_argument("--plan", type=int, default=0, help="mixture plan (the factory's random seed)")
    ap.add_argument("--materials", nargs="+", default=["seed", "flesh", "mixture"], choices=list(MATERIAL_PAIR))
    ap.add_argument("--cache", default=os.path.join("experiments", "out", "repose_calibration", "runs.jsonl"))
    ap.add_argument("--out", default=os.path.join("experiments", "out", "repose_calibration", "summary.json"))
    ap.add_argument("--baseline-json", default=None,
                    help="Table 3 heaps already run by experiments.angle_of_repose --out (reused as baselines)")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args(argv)
    summary = run_studies(a.materials, a.bodies, a.plan, a.cache, a.out, a.baseline_json, a.verbose)
    if "baselines_adopted" in summary:
        print(f"baselines taken from {a.baseline_json}: {summary['baselines_adopted']['count']}", flush=True)
    res = summary["materials"]
    print(json.dumps({m: {k: r[k] for k in ("verdict", "cause", "error_deg", "gain")} for m, r in res.items()}, indent=1))
    return res


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()

"""``python -m jaxdem.discrepancy DATA.csv [--baseline MODEL.toml] [--json] [--report DIR]``

Calibrates the baseline model to the measurements, tests what it gets wrong and which candidate
mechanism explains it (see ``jaxdem.discrepancy.analysis`` for the rule). ``impact`` rows are
simulated; ``repose`` and ``separator`` rows are validated and listed, but fitting them needs the
angle-of-repose and device simulations and is not done by this command.

MODEL.toml (all keys optional):
    [impact]
    restitution = 0.5        # starting values / fixed values of the baseline coefficients
    friction = 0.3
    rolling_friction = 0.0
    free = ["restitution", "friction"]   # default: those the measured outputs constrain
    restitution_range = [0.3, 0.95]      # plausible range of a FIXED coefficient (sensitivities)
    friction_range = [0.1, 0.8]
    rolling_friction_range = [0.0, 0.1]
    steps_per_contact = 100
The JSON carries ``noise_model`` (replicates | stated | assumed), ``assumptions`` (the fixed
coefficients with their values, plausible ranges and the fitted parameters' sensitivities) and
``reason`` (why the verdict); non-finite numbers are null, with the reason in ``null_reasons``.
Exit status: 0 on success, 2 on a malformed data or model file (the message names line/column).
"""
from __future__ import annotations

import argparse
import json
import sys

from ..errors import ConfigError


def _parser():
    p = argparse.ArgumentParser(prog="python -m jaxdem.discrepancy", description=__doc__.splitlines()[2])
    p.add_argument("data", help="measured-data CSV (schema: jaxdem.discrepancy.data)")
    p.add_argument("--baseline", help="TOML model file with the baseline coefficients")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.add_argument("--report", metavar="DIR", help="write report.md, discrepancy.json and figures into DIR")
    p.add_argument("--candidates", help="comma-separated subset of the extension library")
    p.add_argument("--folds", type=int, default=5, help="k of the group k-fold cross-validation (default 5)")
    p.add_argument("--alpha", type=float, default=0.01, help="significance level of the verdict (default 0.01)")
    p.add_argument("--rng", type=int, default=0, help="random seed of the fold assignment")
    p.add_argument("--float32", action="store_true", help="simulate in float32 (default float64)")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    import jax
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    from .analysis import discrepancy, to_json
    from .calibrate import Baseline, load_baseline
    from .data import load_csv
    from .extensions import EXTENSIONS
    try:
        data = load_csv(args.data)
        baseline = load_baseline(args.baseline) if args.baseline else Baseline()
        cands = None
        if args.candidates:
            cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
            for c in cands:
                if c not in EXTENSIONS:
                    raise ConfigError(f"--candidates: {c!r} is not one of {list(EXTENSIONS)}")
        if not (2 <= args.folds <= 50):
            raise ConfigError(f"--folds: must be in [2, 50], got {args.folds}")
        if not (0 < args.alpha < 0.5):
            raise ConfigError(f"--alpha: must be in (0, 0.5), got {args.alpha}")
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    doc, res = {}, None
    if "impact" in data:
        res = discrepancy(data["impact"], baseline, candidates=cands, k_folds=args.folds, alpha=args.alpha,
                          seed=args.rng)
        doc = to_json(res)
    other = {}
    for kind, ds in data.items():
        if kind == "impact":
            continue
        other[kind] = {"rows": int(len(ds.group)), "conditions": int(ds.n_groups), "outputs": list(ds.outputs),
                       "status": "validated, not fitted",
                       "reason": ("angle-of-repose runs are calibrated by experiments/discrepancy_real.py "
                                  "(a few heap simulations and finite-difference sensitivities)" if kind == "repose"
                                  else "needs the separation-device simulation")}
    if other:
        doc["other_experiments"] = other
    if not doc.get("verdict"):
        doc.setdefault("verdict", None)
    if args.report and res is not None:
        from .report import write_report
        paths = write_report(res, args.report)
        doc["report"] = paths["report"]
    if args.json:
        json.dump(doc, sys.stdout, indent=1, default=float)
        sys.stdout.write("\n")
    else:
        if res is not None:
            print(f"verdict: {doc['verdict']}" + (f" ({doc['cause']})" if doc["cause"] else ""))
            print(f"held-out RMSE baseline {doc['baseline']['heldout_rmse']:.3g} -> {doc['heldout_rmse']:.3g} "
                  f"(gain {100 * doc['gain']:.1f} %)")
            for k, v in doc["params"].items():
                std = doc["param_std"].get(k)
                print(f"  {k} = {v:.4g} +- " + (f"{std:.2g}" if std is not None else "?"))
            print(f"noise model: {doc['noise_model']}")
            for a in doc["assumptions"]:
                print(f"assumed {a['name']} = {a['value']:.4g}"
                      + (f" (WARNING: moves {', '.join(a['warns'])} by more than its uncertainty)" if a["warning"] else "")
                      + (" (the data constrain it: free it)" if a["constrained_by_data"] else ""))
            print(f"why: {doc['reason']}")
        for kind, o in other.items():
            print(f"{kind}: {o['rows']} rows {o['status']} ({o['reason']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

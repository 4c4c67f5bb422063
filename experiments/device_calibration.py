"""Calibrate the device's free parameters at the centre from the committed run records and,
with ``--adopt``, make them the production model's defaults (``jaxdem/data/calibrated_model.json``).

    python -m experiments.device_calibration [--runs experiments/results/device/runs] [--adopt]

Prints the calibration (D by secant on the plan means of G1, F0 by Newton on the expected G2;
``jaxdem.device.calibration``) as JSON.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import jax


def main(argv=None) -> int:
    jax.config.update("jax_enable_x64", True)
    from jaxdem.device import calibration, report
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", default="experiments/results/device/runs")
    ap.add_argument("--adopt", action="store_true", help=f"write the result to {calibration.MODEL_FILE}")
    a = ap.parse_args(argv)
    records = report.load(a.runs)
    sec = report.sections(records)
    cal = sec["calibration"]
    print(json.dumps(cal, indent=1, allow_nan=False))
    if a.adopt:
        m = calibration.adopt(cal, sec["provisional_model"])
        calibration.MODEL_FILE.write_text(json.dumps(dataclasses.asdict(m), indent=1, allow_nan=False) + "\n")
        print(calibration.MODEL_FILE, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

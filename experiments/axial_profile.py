"""The bed along the drum axis over device runs, from their HDF5 snapshots: the check drum's
axial speed away from its end wall and its outlet, against the periodic slice's.

    python -m experiments.axial_profile RUN.h5 [RUN.h5 ...] [--bins 3] \
        --out experiments/results/device/checks/axial_profile.json [--merge]

Each run file is written by ``experiments.separator --out RUN.h5 --snapshot-every 0.05``; its
config (drum length, periodic or not) and design come from the file. Per run and snapshot
(``jaxdem.device.io.axial_profile``): per axial bin the spheres of each kind, the mass and the
mass-weighted mean axial velocity. The device report (``report.validation_section``) reads the
check drum's middle bin against the slice's mean over its bins, over the second half of the run. ``--merge`` keeps the runs
already in ``--out``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def profile_of(path, bins: int) -> dict:
    """One run file's record: config name, design and per-snapshot profiles."""
    from jaxdem.device import io as dio
    from jaxdem.materials import paper_materials, with_pulp
    meta = dio.read_meta(path)
    cfg, dims = meta["config"], meta["config"]["dims"]
    mats = paper_materials()
    if cfg.get("pulp_cohesion") is not None:
        mats = with_pulp(mats, cfg["pulp_cohesion"])
    density = np.asarray(mats.density, float)
    snaps = [dio.axial_profile(s, dims["length"], density, bins, periodic=dims["periodic"])
             for s in dio.read_snapshots(path)]
    return {"config": cfg["name"], "design": meta["design"], "length_m": dims["length"], "periodic": dims["periodic"],
            "bins": bins, "snapshots": snaps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--bins", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--merge", action="store_true", help="keep the other runs already in --out")
    a = ap.parse_args(argv)
    if a.bins < 1:
        ap.error(f"--bins: must be >= 1, got {a.bins}")
    doc = {Path(p).stem: profile_of(p, a.bins) for p in a.runs}
    if a.merge and a.out and Path(a.out).exists():
        doc = {**json.loads(Path(a.out).read_text()), **doc}
    text = json.dumps(doc, indent=1, allow_nan=False)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(text)
    print(f"wrote {a.out}" if a.out else text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

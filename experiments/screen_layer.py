"""What lies against the screen over a device run, from its HDF5 snapshots.

    python -m experiments.screen_layer RUN.h5 [RUN.h5 ...] --config slice-closed \
        --out experiments/results/device/checks/screen_layer.json [--merge]

Each run file is written by ``experiments.separator --out RUN.h5 --snapshot-every 0.05``; the
JSON holds, per run and snapshot, the flesh and seed spheres within 0.5 mm of the screen, the
flesh among them over a hole, and the flesh in radial bands and the seed bed's depth (``jaxdem.device.io.screen_layer``), and where each
kind lies about the axis: depth percentiles, share above the axis, tangential speed, share turning
with the roller (``jaxdem.device.io.bed_distribution``, key ``bed``);
``--merge`` keeps the runs already in the file.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def main(argv=None) -> int:
    from jaxdem.device import io as dio
    from jaxdem.device.separator import CONFIGS
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--config", choices=tuple(CONFIGS), default="slice-closed")
    ap.add_argument("--out", default=None)
    ap.add_argument("--merge", action="store_true", help="keep the other runs already in --out")
    a = ap.parse_args(argv)
    dims = CONFIGS[a.config].dims
    doc = {}
    for p in a.runs:
        snaps = dio.read_snapshots(p)
        meta = dio.read_meta(p)
        out = meta.get("outcomes", {})
        rpm = (meta.get("design") or {}).get("speed_rpm")
        omega = None if rpm is None else rpm * 2.0 * math.pi / 60.0
        doc[Path(p).stem] = {"config": a.config, "design": meta.get("design"),
                             "pulp_drain_m": meta.get("config", {}).get("pulp_drain"),
                             # strict JSON: an outcome the run could not define (NaN in the file) is null
                             "outcomes": {k: (v if isinstance(v, (int, float)) and math.isfinite(v) else None)
                                          for k, v in ((k, out.get(k)) for k in ("G1", "G2", "G1_product", "G1_outlet"))},
                             "snapshots": [dio.screen_layer(s, dims) for s in snaps],
                             "bed": [dio.bed_distribution(s, dims, omega) for s in snaps]}
    if a.merge and a.out and Path(a.out).exists():
        doc = {**json.loads(Path(a.out).read_text()), **doc}
    text = json.dumps(doc, indent=1, allow_nan=False)
    if a.out:
        Path(a.out).write_text(text)
    print(text if not a.out else f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Gradient design optimisation of the device from several starts, and the SPSA baseline; cached per run.

    python -m experiments.optimise_campaign [--starts "110,3,5;70,1,0;150,1,0"] [--methods adam,spsa]
        [--iterations 15] [--horizon 50] [--plans 3] [--seed 0] [--out experiments/results/optimise]

For each start and method, ``python -m design.optimise --objective device`` (in process, the
same ``design.optimise.run``) with the committed reference and anchor; each run's contract JSON
is written to ``<out>/<method>_A.._B.._C.._it<N>_H<H>_K<K>_s<seed>.json`` with the argv and the
anchor's scales beside it, and a run whose file exists is skipped (resumable: run the command
again). Then ``python -m experiments.optimise_report`` compares them with the RSM optimum.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--starts", default="110,3,5;70,1,0;150,1,0", help="A,B,C;A,B,C;...")
    ap.add_argument("--methods", default="adam,spsa")
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--plans", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/optimise")
    args = ap.parse_args(argv)
    from design import optimise as op
    from jaxdem.device.io import strict_json
    from jaxdem.device.window import load_scales
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
        for start in [s.strip() for s in args.starts.split(";") if s.strip()]:
            vals = [float(v) for v in start.split(",")]
            tag = "_".join(f"{f}{v:g}" for f, v in zip("ABC", vals))
            path = out / f"{method}_{tag}_it{args.iterations}_H{args.horizon}_K{args.plans}_s{args.seed}.json"
            if path.exists():
                print(f"skip {path} (exists)")
                continue
            cli = ["--start", start, "--objective", "device", "--method", method, "--iterations",
                   str(args.iterations), "--horizon", str(args.horizon), "--plans", str(args.plans),
                   "--seed", str(args.seed), "--json"]
            t0 = time.perf_counter()
            res = op.run(cli)
            scales, src = load_scales()
            res.update({"argv": ["python", "-m", "design.optimise", *cli], "scales": list(scales),
                        "scales_source": src, "campaign_wall_s": time.perf_counter() - t0})
            path.write_text(json.dumps(strict_json(res), indent=1, allow_nan=False))
            f = res["final"]
            print(f"{method} from {start}: final {f['A']:.1f}/{f['B']:.2f}/{f['C']:.2f} D {f['desirability']:.3f} "
                  f"({len(res['trajectory'])} iterates, {res['cost']['wall_s']:.0f} s) -> {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""How long the bed takes to carry a design change into the window surrogate (``window.relaxation``).

    python -m experiments.window_relaxation [--design 110,3,5] [--seed 0] [--moves 3]
        [--rewarm-steps 2500] [--factors A,B,C] [--out DIR]

Builds the production window at ``--design`` as ``design.optimise --objective device`` does
(``window.device_window``: float64, the committed anchor, K snapshots of the warm-up of mixture plan
``--seed``), with re-warms of ``--rewarm-steps`` steps chained (``anchor="latest"``), and for each
factor re-warms the snapshots ``--moves`` times at the design +- the full-run sign check's step
(10 r/min, 0.5 mm, 2 deg), evaluating the surrogate after each. Writes
``DIR/relaxation_<design>_W<steps>_m<moves>_seed<seed>.json`` (strict JSON) and adds the factors
missing from an existing file only, so an interrupted campaign resumes factor by factor.
``experiments.window_report`` reads the files beside the sign check.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax

DEFAULT_DIR = "experiments/results/window/relaxation"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--design", default="110,3,5", help="A,B,C (r/min, mm, deg)")
    ap.add_argument("--seed", type=int, default=0, help="mixture plan of the warm-up run")
    ap.add_argument("--moves", type=int, default=3)
    ap.add_argument("--rewarm-steps", type=int, default=2500)
    ap.add_argument("--factors", default="A,B,C")
    ap.add_argument("--out", default=DEFAULT_DIR)
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from design.optimise import RANGES, parse_design
    from jaxdem.device import window as W
    from jaxdem.device.io import strict_json
    from jaxdem.errors import ConfigError

    names = list(RANGES)
    want = [f.strip() for f in args.factors.split(",") if f.strip()]
    bad = [f for f in want if f not in names]
    if bad or not want:
        raise ConfigError(f"factors: a comma list of {', '.join(names)}, got {args.factors!r}")
    x = jnp.asarray(parse_design(args.design, "design"))
    design = [float(v) for v in args.design.split(",")]
    tag = "_".join(f"{f}{v:g}" for f, v in zip("ABC", design))
    out = Path(args.out) / f"relaxation_{tag}_W{args.rewarm_steps}_m{args.moves}_seed{args.seed}.json"
    rec = json.loads(out.read_text()) if out.exists() else None
    todo = [f for f in want if rec is None or f not in rec["factors"]]
    if not todo:
        print(f"{out}: factors {want} already there")
        return 0
    t0 = time.perf_counter()
    cfg = dataclasses.replace(W.WindowConfig(), rewarm_steps=args.rewarm_steps, anchor="latest")
    win = W.device_window(design, seed=args.seed, config=cfg, measure_cost=False)
    build_s = time.perf_counter() - t0
    key = jax.random.PRNGKey(args.seed)
    for f in todo:
        t1 = time.perf_counter()
        res = W.relaxation(win, x, key, args.moves, factors=[names.index(f)])
        if rec is None:
            rec = {**res, "seed": args.seed, "factors": {}, "wall_s": {"build": build_s},
                   "source": "python -m experiments.window_relaxation (per factor: --factors)"}
        rec["factors"][f] = res["factors"][f]
        rec["wall_s"][f] = time.perf_counter() - t1
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(strict_json(rec), indent=1, allow_nan=False))
        fd = res["factors"][f]["fd"]
        print(f"{f}: fd per coded unit after m re-warms of {args.rewarm_steps} steps: "
              + "; ".join(f"m={r['move']}: G1 {r['G1']:+.3g}, G2 {r['G2']:+.3g}" for r in fd)
              + f" ({rec['wall_s'][f]:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

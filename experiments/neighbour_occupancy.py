"""How full the production slice's neighbour and cell lists get over a whole run.

    python -m experiments.neighbour_occupancy --design 150,1,0 [--time 1.0] \
        [--out experiments/results/bench/occupancy_A150_B1_C0.json]

Runs the production model (slice-closed, pulp as in production, plan 0, float32) through the
production driver and records after every segment the largest row of the neighbour list
(partners within cutoff + skin) and the largest cell occupancy, against the allocated width and
cell capacity (``SeparatorConfig.neighbour_spacing`` sizes both). A width that the rows outgrow
is reallocated by the driver (``widths`` then lists more than one value)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from design.optimise import parse_design
from jaxdem import engine
from jaxdem.device import separator as sep_mod
from jaxdem.device.io import check_run_options
from jaxdem.neighbours import cell_occupancy


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default="110,3,5", help="A,B,C (r/min, mm, deg)")
    ap.add_argument("--time", type=float, default=1.0)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    parse_design(a.design, "--design")  # ConfigError naming the option outside the box
    check_run_options(time=a.time)
    A, B, C = (float(x) for x in a.design.split(","))
    cfg = dataclasses.replace(sep_mod.PRODUCTION, pulp_cohesion=0.0, pulp_drain=0.01068)
    sep = sep_mod.build_separator(cfg, A, B, C, plan=0)
    system = sep.system
    row = jax.jit(lambda idx: jnp.max(jnp.sum(idx < idx.shape[0], axis=1)))
    cell = jax.jit(lambda s: cell_occupancy(system.neighbour, s.particles.pos, s.particles.active, system.lo,
                                            system.park))
    rows = []

    def on_segment(s, done):
        rows.append({"step": int(done), "max_row": int(row(s.nbrs.idx)), "max_cell": int(cell(s)),
                     "width": int(s.nbrs.idx.shape[1]), "cell_capacity": int(s.nbrs.cell_list_capacity)})

    t = time.perf_counter()
    engine.run(sep.system, sep.state, sep.steps(a.time, 200), 200, sep.hooks, callback=on_segment)
    res = {"design": {"A": A, "B": B, "C": C}, "config": cfg.name, "plan": 0, "time_s": a.time,
           "neighbour_spacing_m": cfg.neighbour_spacing, "reach_m": system.neighbour.cutoff + system.neighbour.skin,
           "wall_s": time.perf_counter() - t, "max_row": max(r["max_row"] for r in rows),
           "max_cell": max(r["max_cell"] for r in rows), "widths": sorted({r["width"] for r in rows}),
           "cell_capacities": sorted({r["cell_capacity"] for r in rows}), "segments": rows}
    out = Path(a.out or f"experiments/results/bench/occupancy_A{A:g}_B{B:g}_C{C:g}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "segments"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The engine with half neighbour lists (the default) against jax-md's full rows, on one drum state.

The drum of ``bench_drum`` is filled, settled and turned at 110 r/min (its protocol's settle and
spin steps by default, so the state is the one its timed part starts from); from that one state each
list kind is allocated afresh (``engine.reallocate``: widths sized from the same positions) and
timed in interleaved rounds: ``engine.step`` in one jitted scan of ``--steps`` steps (rebuilds as
they fall), the pair stage alone, one rebuild (``neighbours.rebuild_dense``) and one history remap;
on the half list also the pair stage with each buffer ladder of ``LADDERS`` (``forces.pair_forces``
levels).

    python -m experiments.bench_half_list --n 5000 --out experiments/results/bench/half_list/drum_5000.json
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem
from experiments.bench_drum import PROTOCOL, make_case, spin
from experiments.bench_gradient import interleaved
from jaxdem import engine, forces, neighbours
from jaxdem.benchmarks import emit
from jaxdem.pytree import replace

KINDS = {"half": True, "full": False}
# the pair stage's buffer ladders (forces.pair_forces levels), timed on the half list
LADDERS = {"0.25,1,4": (0.25, 1.0, 4.0), "0.25,0.5,1,2,4": (0.25, 0.5, 1.0, 2.0, 4.0)}


def programs(system, state, steps: int):
    """Compiled (scan, pair stage, rebuild, remap) of one list kind and their arguments."""
    nb, p = state.nbrs, state.particles
    sp = neighbours.search_positions(p.pos, p.active, system.lo, system.park)

    def body(c, _):
        new = engine.step(system, c)
        return new, jnp.any(new.nbrs.reference_position != c.nbrs.reference_position)  # a rebuild

    def pair_stage(**levels):
        return jax.jit(lambda s: forces.pair_forces(system.pair_law, s.particles, system.materials, s.nbrs.idx,
                                                    s.pair_hist, s.exclude, system.dt, period=system.neighbour.period,
                                                    **levels))

    scan = jax.jit(lambda s: jax.lax.scan(body, s, None, length=steps))
    pairs = pair_stage()
    ladders = {name: pair_stage(levels=lv) for name, lv in LADDERS.items()}
    spec = system.neighbour
    rebuild = jax.jit(lambda q: neighbours.rebuild_dense(spec, q, nb.cell_list_capacity, nb.max_occupancy))
    t = time.perf_counter()
    compiled = {"scan": scan.lower(state).compile()}
    compile_s = time.perf_counter() - t
    compiled.update(pairs=pairs.lower(state).compile(), rebuild=rebuild.lower(sp).compile(),
                    remap=jax.jit(neighbours.remap_history).lower(nb.idx, nb.idx, state.pair_hist).compile())
    args = {"scan": (state,), "pairs": (state,), "rebuild": (sp,), "remap": (nb.idx, nb.idx, state.pair_hist)}
    if system.neighbour.half:
        for name, f in ladders.items():
            compiled[f"ladder {name}"] = f.lower(state).compile()
            args[f"ladder {name}"] = (state,)
    return compiled, args, compile_s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--settle", type=int, default=PROTOCOL["settle"])
    ap.add_argument("--spin", type=int, default=PROTOCOL["spin"])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    system0, state0 = make_case(a.n, jnp.float32)
    state0, _ = jaxdem.run(system0, state0, a.settle, segment=500)
    system0 = spin(system0, 110.0)
    state0, _ = jaxdem.run(system0, state0, a.spin, segment=500)
    progs, kinds = {}, {}
    for kind, half in KINDS.items():
        spec = dataclasses.replace(system0.neighbour, half=half)
        system = replace(system0, neighbour=spec, allocate=spec.allocator())
        state = engine.initial_forces(system, engine.reallocate(system, state0))
        compiled, args, compile_s = programs(system, state, a.steps)
        for name, c in compiled.items():
            progs[f"{kind}/{name}"] = (c, args[name])
        cand, _ = forces.pair_candidates(state.particles, state.nbrs.idx, state.pair_hist, state.exclude,
                                         forces.law_margin(system.pair_law), system.neighbour.period)
        kinds[kind] = {"width": int(state.nbrs.idx.shape[1]), "cell_capacity": int(state.nbrs.cell_list_capacity),
                       "compile_s": compile_s, "candidates_per_particle": int(jnp.sum(cand)) / a.n}
    outs, secs = interleaved({k: (lambda c=c, args=args: c(*args)) for k, (c, args) in progs.items()}, (), a.rounds)
    for kind, d in kinds.items():
        final, rebuilt = outs[f"{kind}/scan"]
        d.update(step_ms_rounds=[1e3 * x / a.steps for x in secs[f"{kind}/scan"]],
                 pair_stage_ms_rounds=[1e3 * x for x in secs[f"{kind}/pairs"]],
                 rebuild_ms_rounds=[1e3 * x for x in secs[f"{kind}/rebuild"]],
                 remap_ms_rounds=[1e3 * x for x in secs[f"{kind}/remap"]],
                 rebuilds_in_scan=int(np.sum(np.asarray(rebuilt))),
                 contacts_per_particle_end=2.0 * int(final.n_contacts) / a.n)
        if kind == "half":
            d["pair_stage_ms_rounds_by_ladder"] = {name: [1e3 * x for x in secs[f"{kind}/ladder {name}"]]
                                                   for name in LADDERS}
    pos = {k: np.asarray(outs[f"{k}/scan"][0].particles.pos) for k in KINDS}
    res = {"host": platform.node(), "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "case": f"drum of bench_drum, N = {a.n}, float32, settle {a.settle}, spin {a.spin} at 110 r/min; "
                   f"each list allocated afresh from that state, then {a.steps} steps of engine.step in one scan",
           "N": a.n, "steps": a.steps, "rounds": a.rounds, "kinds": kinds,
           "max_position_difference_m": float(np.abs(pos["half"] - pos["full"]).max())}
    emit(res, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A batch of runs (``jaxdem.batch.drive``, one program ``vmap``-ped over the members) against the
same runs one after another (``jaxdem.run``): particle-steps per second of each, and whether the
members' final states agree.

Case: the drum of ``bench_drum`` (``--n`` spheres, at least 14 mm long, filled, settled at rest for ``--settle`` steps,
once, not timed), then each member turns at its own speed (``--rpm``, one member per value, a
system leaf) for ``--steps`` steps; both ways start from the same settled state. Each way runs
once untimed (compilation) and is then timed over the same steps from the same start.

    python -m experiments.bench_batch [--n 2000] [--rpm 90,130] [--steps 2000] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem
from experiments.bench_drum import drum_length, make_case, spin
from jaxdem import batch
from jaxdem.benchmarks import emit


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--rpm", default="90,130", help="one member per value (r/min)")
    ap.add_argument("--settle", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--segment", type=int, default=500)
    ap.add_argument("--note", default=None)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    speeds = [float(v) for v in a.rpm.split(",")]
    if a.n < 1 or a.steps < 1 or a.segment < 1 or not speeds:
        raise SystemExit("--n, --steps, --segment: must be >= 1; --rpm: at least one value")
    # below 5 000 spheres the case's own length is too short for its lattice: the 14 mm drum of bench_gradient
    system, state = make_case(a.n, jnp.float32, length=max(drum_length(a.n), 0.014))
    state, _ = jaxdem.run(system, state, a.settle, segment=min(a.settle, 500))
    systems = [spin(system, r) for r in speeds]

    def sequential():
        return [jaxdem.run(s, state, a.steps, segment=a.segment)[0] for s in systems]

    stacked_sys, stacked_state = batch.stack(systems), batch.stack([state] * len(systems))

    def batched():
        return batch.unstack(batch.drive(stacked_sys, stacked_state, a.steps, segment=a.segment, devices=jax.devices()[:1]))

    out = {"host": platform.node(), "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
           "backend": jax.default_backend(), "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""), "N": a.n, "members": len(speeds),
           "rpm": speeds, "settle_steps": a.settle, "steps": a.steps, "segment": a.segment, "note": a.note}
    for name, fn in (("sequential", sequential), ("batch", batched)):
        t = time.perf_counter()
        jax.block_until_ready(fn())  # compiles
        first = time.perf_counter() - t
        t = time.perf_counter()
        finals = jax.block_until_ready(fn())
        wall = time.perf_counter() - t
        out[name] = {"wall_s": wall, "first_call_s": first,
                     "particle_steps_per_s": len(speeds) * a.n * a.steps / wall}
        out[name + "_pos"] = [np.asarray(f.particles.pos) for f in finals]
    diff = max(float(np.max(np.abs(p - q))) for p, q in zip(out.pop("sequential_pos"), out.pop("batch_pos")))
    out["max_position_difference_m"] = diff
    out["batch_over_sequential"] = out["batch"]["particle_steps_per_s"] / out["sequential"]["particle_steps_per_s"]
    out["host_peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    emit(out, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The engine step with jaxdem's XLA:CPU flags (``jaxdem.xla_flags``) against XLA's defaults.

Case: the drum of ``bench_drum`` (float32), filled, settled ``--settle`` steps, turned ``--spin``
steps at 110 r/min, then ``--steps`` steps of ``engine.step`` in one jitted scan, timed
``--repeats`` times after a compiling call (best and median). Each setting runs in its own
process (XLA reads its flags when the backend starts); the processes alternate, ``--rounds``
each, so a drift of the shared machine's speed falls on both. Also reported: the wall stage and
the pair stage alone on the same state (best of 20), and the largest difference between the two
settings' positions after the scan (rounding, grown by the flow's chaos over the scan).

    python -m experiments.bench_xla_flags [--n 5000] [--rounds 2] --out experiments/results/bench/xla_flags/drum_5000.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: the settings compared: name -> extra environment (jaxdem's flags are set on import; JAXDEM_XLA_FLAGS=0
#: keeps XLA's defaults, which no value of the flag spells: its cost model picks the library fusions)
SETTINGS = {"jaxdem": {}, "xla_default": {"JAXDEM_XLA_FLAGS": "0"}}


def child(n: int, settle: int, spin_steps: int, steps: int, repeats: int, out: str) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxdem
    from experiments.bench_drum import make_case, spin
    from experiments.bench_gradient import interleaved
    from jaxdem import engine, forces

    system, state = make_case(n, jnp.float32)
    state, _ = jaxdem.run(system, state, settle, segment=500)
    system = spin(system, 110.0)
    state, _ = jaxdem.run(system, state, spin_steps, segment=500)

    scan = jax.jit(lambda s: jax.lax.scan(lambda c, _: (engine.step(system, c), None), s, None, length=steps)[0])
    t = time.perf_counter()
    scan_c = scan.lower(state).compile()
    compile_s = time.perf_counter() - t
    outs, ts = interleaved({"scan": scan_c}, (state,), repeats)
    final = outs["scan"]
    p = state.particles
    walls = jax.jit(lambda s: forces.wall_forces(system.wall_law, system.walls, s.particles, system.materials,
                                                 s.wall_hist, s.time, system.dt))
    pairs = jax.jit(lambda s: forces.pair_forces(system.pair_law, s.particles, system.materials, s.nbrs.idx,
                                                 s.pair_hist, s.exclude, system.dt))
    _, stage = interleaved({"walls": walls, "pairs": pairs}, (state,), 20)
    res = {"xla_flags": os.environ.get("XLA_FLAGS", ""), "N": int(np.asarray(p.active).sum()), "steps": steps,
           "compile_s": compile_s, "step_ms_rounds": [1e3 * x / steps for x in ts["scan"]],
           "wall_stage_ms": 1e3 * min(stage["walls"]), "pair_stage_ms": 1e3 * min(stage["pairs"]),
           "contacts_per_particle": 2.0 * int(state.n_contacts) / int(np.asarray(p.active).sum())}
    np.save(out + ".npy", np.asarray(final.particles.pos))
    Path(out).write_text(json.dumps(res))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--settle", type=int, default=3000)
    ap.add_argument("--spin", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.n, a.settle, a.spin, a.steps, a.repeats, a.child)
        return 0
    import numpy as np

    from jaxdem.benchmarks import emit
    runs = {k: [] for k in SETTINGS}
    pos = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.rounds):
            for name, flags in SETTINGS.items():
                env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXDEM_XLA_FLAGS")}
                env.update(flags)
                f = str(Path(tmp) / f"{name}_{r}.json")
                subprocess.run([sys.executable, "-m", "experiments.bench_xla_flags", "--n", str(a.n), "--settle",
                                str(a.settle), "--spin", str(a.spin), "--steps", str(a.steps), "--repeats",
                                str(a.repeats), "--child", f], env=env, check=True)
                runs[name].append(json.loads(Path(f).read_text()))
                pos[name] = np.load(f + ".npy")
    res = {"host": platform.node(), "cpus": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
           "case": f"drum of bench_drum, N = {a.n}, float32, settle {a.settle}, spin {a.spin} at 110 r/min, "
                   f"then {a.steps} steps of engine.step in one scan",
           "rounds": a.rounds, "settings": runs,
           "step_ms_best": {k: min(min(x["step_ms_rounds"]) for x in v) for k, v in runs.items()},
           "max_position_difference_m": float(np.abs(pos["jaxdem"] - pos["xla_default"]).max())}
    emit(res, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cost of a gradient through a DEM rollout, relative to the forward run, and its memory.

Case: the drum of ``bench_drum`` (seed material, Hertz-Mindlin + rolling friction, dt 2e-5 s),
~1 000 spheres in a 14 mm long drum, filled and settled at rest (``--settle`` steps, not
differentiated), then the drum turns at ``rpm`` from the first differentiated step. Outcome: the bed's centre-of-mass height after ``steps`` steps. Gradient
with respect to three parameters, the drum speed omega (all three walls), the particle friction mu
and the restitution e (every pair), as the device's three design leaves are: forward mode
(``jax.jacfwd``, 3 tangents carried with the state, nothing stored) and reverse mode
(``jax.value_and_grad`` through ``jaxdem.rollout``, with and without ``jax.checkpoint`` per segment).

Reported: wall seconds of the compiled forward run and of each compiled gradient (each
the best of ``--repeats``), their ratio to the forward run, compile times, XLA's buffer sizes of each compiled
program (``memory_analysis``: temporaries = the peak working set of the tape), the host peak RSS,
and central finite differences of the outcome in each parameter (1 % steps) for comparison.

    python -m experiments.bench_gradient [--n 1000] [--steps 400] [--segment 50] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem
from experiments.bench_drum import RPM, make_case
from jaxdem.pytree import replace


#: the differentiated parameters, in the order of ``theta``
PARAMETERS = ("omega (rad/s)", "friction mu", "restitution e")


def setup(n: int, rpm: float, dtype, settle: int):
    """The drum case, settled at rest for ``settle`` steps (forward only, not differentiated)."""
    system, state = make_case(n, dtype, length=0.014)
    if settle:
        state, _ = jaxdem.run(system, state, settle, segment=min(settle, 500))
    omega = jnp.asarray(rpm * 2.0 * np.pi / 60.0, dtype)
    mu = jnp.asarray(system.materials.friction[0, 0], dtype)
    e = jnp.asarray(system.materials.restitution[0, 0], dtype)
    return system, state, jnp.stack([omega, mu, e])


def outcome_fn(system, state, steps: int, segment: int, checkpoint: bool):
    """theta = (omega, mu, e) (3,) -> centre-of-mass height of the active particles after ``steps`` steps."""

    def outcome(theta):
        omega, mu, e = theta[0], theta[1], theta[2]
        walls = tuple(replace(w, motion=replace(w.motion, omega=omega)) for w in system.walls)
        mats = replace(system.materials, friction=jnp.full_like(system.materials.friction, mu),
                       restitution=jnp.full_like(system.materials.restitution, e))
        sys_ = replace(system, walls=walls, materials=mats, pair_law=system.pair_law)
        final, _ = jaxdem.rollout(sys_, state, steps, segment=segment, checkpoint=checkpoint)
        p = final.particles
        w = jnp.where(p.active, p.mass, 0.0)
        return jnp.sum(w * p.pos[:, 2]) / jnp.sum(w)

    return outcome


def timed(fn, args, repeats: int):
    t = time.perf_counter()
    lowered = fn.lower(*args)
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))
    best = float("inf")
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    mem = compiled.memory_analysis()
    mem_d = None
    if mem is not None:
        mem_d = {k: int(getattr(mem, k)) for k in ("temp_size_in_bytes", "argument_size_in_bytes",
                                                   "output_size_in_bytes", "generated_code_size_in_bytes")
                 if hasattr(mem, k)}
    return out, best, compile_s, mem_d


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--segment", type=int, default=50)
    ap.add_argument("--settle", type=int, default=3000)
    ap.add_argument("--rpm", type=float, default=RPM)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-plain", action="store_true", help="skip the un-checkpointed gradient")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.float64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if a.float64 else jnp.float32
    system, state, theta = setup(a.n, a.rpm, dtype, a.settle)
    res = {"host": platform.node(), "cpus": os.cpu_count(), "backend": jax.default_backend(), "jax": jax.__version__,
           "N": int(np.asarray(state.particles.active).sum()), "steps": a.steps, "segment": a.segment,
           "dtype": jnp.dtype(dtype).name, "rpm": a.rpm, "settle_steps": a.settle,
           "contacts_per_particle_at_start": 2.0 * int(state.n_contacts) / int(np.asarray(state.particles.active).sum()),
           "outcome": "centre-of-mass height (m)", "parameters": list(PARAMETERS)}

    fwd = jax.jit(outcome_fn(system, state, a.steps, a.segment, checkpoint=False))
    z, t_fwd, c_fwd, m_fwd = timed(fwd, (theta,), a.repeats)
    res["forward"] = {"value": float(z), "seconds": t_fwd, "compile_s": c_fwd, "memory": m_fwd}

    # forward mode: one pass carrying 3 tangents (jacfwd vmaps the jvp over the basis)
    jf = jax.jit(jax.jacfwd(outcome_fn(system, state, a.steps, a.segment, checkpoint=False)))
    g, t_g, c_g, m_g = timed(jf, (theta,), a.repeats)
    res["grad_forward_mode"] = {"grad": [float(v) for v in g], "tangents": 3, "seconds": t_g, "compile_s": c_g,
                                "ratio_to_forward": t_g / t_fwd, "memory": m_g}
    for name, ckpt in (("grad_checkpointed", True), ("grad_plain", False)):
        if name == "grad_plain" and a.no_plain:
            continue
        vg = jax.jit(jax.value_and_grad(outcome_fn(system, state, a.steps, a.segment, checkpoint=ckpt)))
        (v, g), t_g, c_g, m_g = timed(vg, (theta,), a.repeats)
        res[name] = {"value": float(v), "grad": [float(x) for x in g], "seconds": t_g,
                     "compile_s": c_g, "ratio_to_forward": t_g / t_fwd, "memory": m_g}

    # central finite differences (1 % of each parameter) through the compiled forward run
    fd = []
    for i in range(3):
        h = 0.01 * float(theta[i])
        dp = theta.at[i].add(h)
        dm = theta.at[i].add(-h)
        fd.append((float(fwd(dp)) - float(fwd(dm))) / (2 * h))
    res["finite_difference"] = fd
    res["host_peak_rss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    text = json.dumps(res, indent=None if a.json else 2)
    print(text)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cost of a gradient through a DEM rollout, relative to the forward run, and its memory.

Case: the drum of ``bench_drum`` (seed material, Hertz-Mindlin + rolling friction, dt 2e-5 s),
~1 000 spheres in a 14 mm long drum, filled and settled at rest (``--settle`` steps, not
differentiated), then the drum turns at ``rpm`` from the first differentiated step. Outcome: the bed's centre-of-mass height after ``steps`` steps. Gradient
with respect to three parameters, the drum speed omega (all three walls), the particle friction mu
and the restitution e (every pair), as the device's three design leaves are: forward mode
(``jax.jacfwd``, 3 tangents carried with the state, nothing stored) and reverse mode
(``jax.value_and_grad`` through ``jaxdem.rollout``, with and without ``jax.checkpoint`` per segment).

Reported: wall seconds of the compiled forward run and of each compiled gradient (each the
best of ``--repeats`` rounds, the programs called in turn within a round), their ratio to the
forward run (of the best times, and the median over rounds of each round's own ratio), compile times, XLA's buffer sizes of each compiled
program (``memory_analysis``: temporaries = the peak working set of the tape), the host peak RSS,
and central finite differences of the outcome in each parameter (1 % steps) for comparison.

    python -m experiments.bench_gradient [--n 1000] [--steps 400] [--segment 50] [--float64] [--no-plain] [--json]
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


def compiled_program(fn, args):
    """(compiled, compile seconds, XLA buffer sizes) of ``jax.jit``-ed ``fn`` at ``args``."""
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t
    mem = compiled.memory_analysis()
    mem_d = None
    if mem is not None:
        mem_d = {k: int(getattr(mem, k)) for k in ("temp_size_in_bytes", "argument_size_in_bytes",
                                                   "output_size_in_bytes", "generated_code_size_in_bytes")
                 if hasattr(mem, k)}
    return compiled, compile_s, mem_d


def interleaved(programs: dict, args, rounds: int) -> tuple[dict, dict]:
    """(outputs, seconds per round) of every compiled program, called in turn within each of
    ``rounds`` rounds after one untimed call each. On a shared machine the speed drifts between
    minutes (the same forward run measured 0.47 s and 0.76 s in two invocations): a gradient's
    cost is judged against the forward run of the same round."""
    outs = {k: jax.block_until_ready(c(*args)) for k, c in programs.items()}
    secs = {k: [] for k in programs}
    for _ in range(rounds):
        for k, c in programs.items():
            t = time.perf_counter()
            jax.block_until_ready(c(*args))
            secs[k].append(time.perf_counter() - t)
    return outs, secs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--segment", type=int, default=50)
    ap.add_argument("--settle", type=int, default=3000)
    ap.add_argument("--rpm", type=float, default=RPM)
    ap.add_argument("--repeats", type=int, default=5, help="interleaved timing rounds")
    ap.add_argument("--no-plain", action="store_true",
                    help="skip the un-checkpointed gradient (its working set, GBs, slows the other programs' rounds)")
    ap.add_argument("--note", default=None, help="a line recorded in the JSON (BENCHMARKS.md prints it under the table)")
    ap.add_argument("--float64", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    if a.float64:
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.float64 if a.float64 else jnp.float32
    system, state, theta = setup(a.n, a.rpm, dtype, a.settle)
    res = {"host": platform.node(), "cpus": os.cpu_count(), "backend": jax.default_backend(), "jax": jax.__version__, "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "N": int(np.asarray(state.particles.active).sum()), "steps": a.steps, "segment": a.segment,
           "dtype": jnp.dtype(dtype).name, "rpm": a.rpm, "settle_steps": a.settle,
           "contacts_per_particle_at_start": 2.0 * int(state.n_contacts) / int(np.asarray(state.particles.active).sum()),
           "outcome": "centre-of-mass height (m)", "parameters": list(PARAMETERS)}
    if a.note:
        res["note"] = a.note

    fwd = jax.jit(outcome_fn(system, state, a.steps, a.segment, checkpoint=False))
    # forward mode: one pass carrying 3 tangents (jacfwd vmaps the jvp over the basis)
    makers = {"forward": fwd,
              "grad_forward_mode": jax.jit(jax.jacfwd(outcome_fn(system, state, a.steps, a.segment, checkpoint=False))),
              "grad_checkpointed": jax.jit(jax.value_and_grad(outcome_fn(system, state, a.steps, a.segment, True)))}
    if not a.no_plain:
        makers["grad_plain"] = jax.jit(jax.value_and_grad(outcome_fn(system, state, a.steps, a.segment, False)))
    built = {k: compiled_program(f, (theta,)) for k, f in makers.items()}
    outs, secs = interleaved({k: b[0] for k, b in built.items()}, (theta,), a.repeats)
    t_fwd = min(secs["forward"])
    res["forward"] = {"value": float(outs["forward"]), "seconds": t_fwd, "seconds_rounds": secs["forward"],
                      "compile_s": built["forward"][1], "memory": built["forward"][2]}
    res["rounds"] = a.repeats
    for name in makers:
        if name == "forward":
            continue
        out = outs[name]
        value, g = (None, out) if name == "grad_forward_mode" else out
        t_g = min(secs[name])
        paired = [tg / tf for tg, tf in zip(secs[name], secs["forward"])]
        res[name] = {"grad": [float(x) for x in g], "seconds": t_g, "seconds_rounds": secs[name],
                     "compile_s": built[name][1], "ratio_to_forward": t_g / t_fwd,
                     "ratio_paired_median": float(np.median(paired)), "memory": built[name][2]}
        if value is not None:
            res[name]["value"] = float(value)
        if name == "grad_forward_mode":
            res[name]["tangents"] = 3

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

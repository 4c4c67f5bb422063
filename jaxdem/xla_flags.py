"""XLA:CPU options jaxdem sets before JAX starts its CPU backend (imported first by ``jaxdem``).

``--xla_cpu_experimental_ynn_fusion_type=`` (no library fusions). jax 0.10.2's XLA:CPU hands
element-wise, reduction and dot fusions to the YNNPACK library by default. A DEM step is made of
many small contractions over a size-3 axis (dot products, norms, cross products of positions and
velocities, vmapped over 10^4 contacts or wall lanes); as library fusions they run several times
slower than XLA's own loop fusions (a trace of the drum's wall stage: its vmapped 3-vector
``dot_general`` fusions took most of the stage). The step with and without them:
``experiments.bench_xla_flags`` (BENCHMARKS.md, section generated from
``experiments/results/bench/xla_flags/``). The results differ only in rounding (tested to 1e-9
in float64, ``tests/test_xla_flags.py``). The trade-off, measured by ``experiments.bench_gradient``
with and without (``gradient_*_library_fusions.json``): reverse-mode gradients in float64, whose
transposed programs are reductions and scatter-adds, can take longer without the library; a user
whose work is mostly such gradients can keep XLA's defaults with ``JAXDEM_XLA_FLAGS=0`` (no
value of the flag spells XLA's default: its cost model picks the fusions; the explicit
``eltwise,reduce,dot`` ran the drum's step slower still).

A flag already in ``XLA_FLAGS`` is the user's and is kept as it is; ``JAXDEM_XLA_FLAGS=0`` in the
environment adds none. Flags are read when the
backend starts, on the first computation: ``apply`` warns when that already happened (jax used
before jaxdem was imported), and then changes nothing.
"""
from __future__ import annotations

import os
import warnings

#: (flag, value) pairs jaxdem adds to XLA_FLAGS unless the user set the flag
CPU_FLAGS = (("--xla_cpu_experimental_ynn_fusion_type", ""),)


def merged(flags: str, defaults=CPU_FLAGS) -> str:
    """``flags`` (an XLA_FLAGS string) with each default flag appended that it does not set."""
    have = {f.split("=", 1)[0] for f in flags.split()}
    extra = [f"{name}={value}" for name, value in defaults if name not in have]
    return " ".join([flags.strip()] + extra if flags.strip() else extra)


def apply() -> bool:
    """Add ``CPU_FLAGS`` to ``os.environ["XLA_FLAGS"]`` (nothing with ``JAXDEM_XLA_FLAGS=0``); False (with a warning) when a JAX backend
    was already started, so the flags could not take effect."""
    from jax._src import xla_bridge
    if os.environ.get("JAXDEM_XLA_FLAGS", "1") == "0":
        return True
    new = merged(os.environ.get("XLA_FLAGS", ""))
    if new == os.environ.get("XLA_FLAGS", ""):
        return True
    if xla_bridge.backends_are_initialized():
        warnings.warn("jaxdem: JAX's backend was started before jaxdem was imported, so XLA_FLAGS "
                      f"{new!r} cannot take effect (the engine's step runs slower on CPU, jaxdem.xla_flags): import jaxdem "
                      "first, or set XLA_FLAGS yourself", RuntimeWarning, stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = new
    return True

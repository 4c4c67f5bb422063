"""XLA:CPU options jaxdem sets before JAX starts its CPU backend (imported first by ``jaxdem``).

``--xla_cpu_experimental_ynn_fusion_type=`` (no library fusions). jax 0.10.2's XLA:CPU hands
element-wise, reduction and dot fusions to the YNNPACK library by default. A DEM step is made of
many small contractions over a size-3 axis (dot products, norms, cross products of positions and
velocities, vmapped over 10^4 contacts or wall lanes); as library fusions they ran 2-4x slower than
XLA's own loop fusions: on the settled, spinning 5 000-sphere drum (``experiments.bench_drum``)
the wall stage took 1.59 ms against 0.88 ms, the whole step 4.0-4.4 ms against 2.6-2.9 ms
(float32, both cores, alternating processes). The results differ from the library's only in
rounding (the physics tests hold at their tolerances either way).

A flag already in ``XLA_FLAGS`` is the user's and is kept as it is. Flags are read when the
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
    """Add ``CPU_FLAGS`` to ``os.environ["XLA_FLAGS"]``; False (with a warning) when a JAX backend
    was already started, so the flags could not take effect."""
    from jax._src import xla_bridge
    new = merged(os.environ.get("XLA_FLAGS", ""))
    if new == os.environ.get("XLA_FLAGS", ""):
        return True
    if xla_bridge.backends_are_initialized():
        warnings.warn("jaxdem: JAX's backend was started before jaxdem was imported, so XLA_FLAGS "
                      f"{new!r} cannot take effect (the engine runs 1.5x slower on CPU): import jaxdem "
                      "first, or set XLA_FLAGS yourself", RuntimeWarning, stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = new
    return True

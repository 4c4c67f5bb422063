"""One XLA compilation cache for the whole test session, shared by the xdist workers and the
subprocesses the CLI tests start.

The default suite is compile-bound: most tests build a small system and compile its step, and
with ``-n 2`` each worker (and each subprocess) would compile the same programs again. The
session's controller sets ``JAX_COMPILATION_CACHE_DIR`` to a fresh temporary directory before
the workers start (they and every subprocess inherit the environment, and jax reads it when it
is imported), with no minimum compile time or entry size, so a program compiled once is read
from disk by every other process. The cache is keyed by the program and the compile options,
so it changes no result; the directory is removed at the end. A cache directory set by the
caller is used as given and kept.
"""
import os
import shutil
import tempfile

_CREATED = None


def pytest_configure(config):
    global _CREATED
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    _CREATED = tempfile.mkdtemp(prefix="jaxdem-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CREATED
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


def pytest_unconfigure(config):
    if _CREATED is not None:
        shutil.rmtree(_CREATED, ignore_errors=True)

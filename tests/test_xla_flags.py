"""jaxdem's XLA:CPU flags (``jaxdem.xla_flags``): set before the backend starts, the user's kept."""
import os
import subprocess
import sys

from jaxdem.xla_flags import merged

PROBE = ("import jaxdem, jax, jax.numpy as jnp, os; "
         "t = jax.jit(jax.vmap(jnp.dot)).lower(jnp.ones((15000, 3)), jnp.ones((15000, 3))).compile().as_text(); "
         "print(os.environ.get('XLA_FLAGS', ''), '|', '__ynn_fusion' in t)")


def _probe(env_flags, code=PROBE):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if env_flags is not None:
        env["XLA_FLAGS"] = env_flags
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1], out.stderr


def test_merge_appends_only_what_the_user_did_not_set():
    assert merged("") == "--xla_cpu_experimental_ynn_fusion_type="
    assert merged("--xla_force_host_platform_device_count=2") == (
        "--xla_force_host_platform_device_count=2 --xla_cpu_experimental_ynn_fusion_type=")
    assert merged("--xla_cpu_experimental_ynn_fusion_type=dot") == "--xla_cpu_experimental_ynn_fusion_type=dot"


def test_importing_jaxdem_turns_the_library_fusions_off_before_the_backend_starts():
    """A vmapped 3-vector dot (the shape of every contact's normal product) compiles without
    YNNPACK fusions after ``import jaxdem``; with the user's own setting it keeps them, so the
    probe can tell the two apart."""
    line, _ = _probe(None)
    assert line == "--xla_cpu_experimental_ynn_fusion_type= | False"
    line, _ = _probe("--xla_cpu_experimental_ynn_fusion_type=eltwise,reduce,dot")
    assert line.endswith("| True")


def test_a_backend_started_before_jaxdem_is_reported():
    code = "import jax, jax.numpy as jnp; jnp.ones(1).block_until_ready(); " + PROBE
    line, err = _probe(None, code)
    assert line.endswith("| True") and "cannot take effect" in err

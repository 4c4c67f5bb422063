"""jaxdem's XLA:CPU flags (``jaxdem.xla_flags``): set before the backend starts, the user's kept."""
import os
import subprocess
import sys

from jaxdem.xla_flags import merged

PROBE = ("import jaxdem, jax, jax.numpy as jnp, os; "
         "t = jax.jit(jax.vmap(jnp.dot)).lower(jnp.ones((15000, 3)), jnp.ones((15000, 3))).compile().as_text(); "
         "print(os.environ.get('XLA_FLAGS', ''), '|', '__ynn_fusion' in t)")


def _env(xla_flags=None, **extra):
    """This process's environment without XLA_FLAGS / JAXDEM_XLA_FLAGS, then ``extra`` and ``xla_flags``."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXDEM_XLA_FLAGS")}
    env.update(extra)
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    return env


def _probe(env_flags, code=PROBE, **extra):
    env = _env(env_flags, **extra)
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
    line, _ = _probe(None, JAXDEM_XLA_FLAGS="0")  # opted out: XLA's defaults, which fuse this dot
    assert line == "| True"


def test_a_backend_started_before_jaxdem_is_reported():
    code = "import jax, jax.numpy as jnp; jnp.ones(1).block_until_ready(); " + PROBE
    line, err = _probe(None, code)
    assert line.endswith("| True") and "cannot take effect" in err


FORCES = """
import sys, jaxdem, jax, numpy as np, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
from jaxdem.geometry import Plane, CylinderInside
from jaxdem.geometry.walls import Wall, RigidMotion
rng = np.random.default_rng(11)
n = 800
r = rng.uniform(1.2e-3, 2.8e-3, n)                      # polydisperse
rho, th = 0.02 * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
pos = np.stack([rng.uniform(-0.02, 0.02, n), rho * np.cos(th), rho * np.sin(th)], 1)
mats = jaxdem.paper_materials(dtype=jnp.float64)
p = jaxdem.make_particles(pos, r, ["seed"] * n, mats, vel=0.2 * rng.standard_normal((n, 3)),
                          angvel=20.0 * rng.standard_normal((n, 3)), dtype=jnp.float64)
turn = RigidMotion.rotation((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 9.0, dtype=jnp.float64)
walls = (Wall(CylinderInside(jnp.zeros(3), jnp.array([1.0, 0, 0]), jnp.asarray(0.021)), turn, 0, "shell"),
         Wall(Plane(jnp.array([-0.02, 0, 0]), jnp.array([1.0, 0, 0])), turn, 0, "cap"))
system, state = jaxdem.build(p, mats, 1e-6, walls=walls, domain=((-0.03,) * 3, (0.03,) * 3))
state, _ = jaxdem.run(system, state, 20, segment=10)     # histories carried over 20 steps
leaves = [state.force, state.torque, state.pair_hist.shear, state.wall_hist.shear, state.wall_force]
np.savez(sys.argv[1], *[np.asarray(a) for a in leaves], n_contacts=np.asarray(state.n_contacts))
"""


def test_forces_and_histories_with_and_without_the_library_fusions_agree_to_1e_9(tmp_path):
    """Issue 13's no-physics-change rule for this flag: forces, torques, pair and wall histories
    and wall loads after 20 steps of a random polydisperse packing of 800 spheres (float64,
    overlapping, moving, in a turning drum) agree to 1e-9 relative to each array's largest entry,
    and the contact count exactly, with jaxdem's flags and with XLA's defaults (``JAXDEM_XLA_FLAGS=0``)."""
    import numpy as np
    runs = {}
    for name, extra in (("ours", {}), ("library", {"JAXDEM_XLA_FLAGS": "0"})):
        f = tmp_path / f"{name}.npz"
        subprocess.run([sys.executable, "-c", FORCES, str(f)], env=_env(**extra), check=True, capture_output=True)
        runs[name] = np.load(f)
    a, b = runs["ours"], runs["library"]
    assert int(a["n_contacts"]) == int(b["n_contacts"]) > 500
    for k in a.files:
        scale = max(float(np.abs(a[k]).max()), 1e-300)
        np.testing.assert_allclose(b[k], a[k], rtol=0, atol=1e-9 * scale, err_msg=k)

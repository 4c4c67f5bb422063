"""jaxdem.profiling: the HLO call stacks, the opcode parser, stage names and the attribution."""
import time

import jax
import jax.numpy as jnp
import pytest

from jaxdem import profiling
from jaxdem.errors import ConfigError


def heavy(x):
    for _ in range(40):
        x = jnp.tanh(x @ x.T) @ x
    return x


def light(y):
    return y + 1.0


def stepper(c):
    x, y = c
    return heavy(x), light(y)


def _scan(n=5):
    return jax.jit(lambda c: jax.lax.scan(lambda s, _: (stepper(s), None), c, None, length=n)[0])


def _args():
    return ((jnp.ones((96, 96)) * 0.01, jnp.zeros(5)),)


def test_call_stacks_name_the_chain_outermost_first():
    text = _scan().lower(*_args()).compile().as_text()
    stacks = profiling.hlo_call_stacks(text, package="tests")
    chains = {tuple(fn.split(".<locals>.")[-1] for _, fn, _ in frames) for _, frames in stacks.values()}
    assert any(c[-2:] == ("stepper", "heavy") for c in chains)
    assert any(c[-2:] == ("stepper", "light") for c in chains)
    # never the reversed order (the parent ids read the wrong way round would give it)
    assert not any(c[-2:] == ("heavy", "stepper") for c in chains)
    assert all(path == "test_profiling.py" for _, frames in stacks.values() for path, _, _ in frames)
    assert any(op == "while" for op, _ in stacks.values())


def test_opcode_skips_tuple_types_without_backtracking():
    plain = "  %fusion.3 = f32[5000,3]{1,0} fusion(%a, %b), kind=kLoop, calls=%fused"
    assert profiling._opcode(plain, plain.index("= ") + 2) == "fusion"
    long_tuple = "(" + ", ".join(["f32[5000,3]{1,0}"] * 20000) + ")"
    line = f"  %while.1 = {long_tuple} while({long_tuple} %t), condition=%c, body=%b"
    t = time.perf_counter()
    assert profiling._opcode(line, line.index("= ") + 2) == "while"
    assert time.perf_counter() - t < 1.0


def test_stage_names_drop_lambdas_and_the_step_itself():
    frames = (("engine.py", "step", 1), ("engine.py", "contact_forces", 2), ("forces.py", "pair_forces.<locals>.<lambda>", 3),
              ("forces.py", "pair_forces.<locals>.evaluate", 4))
    assert profiling.stage_name(frames, 2) == "contact_forces / evaluate"
    assert profiling.stage_name(frames, 1) == "contact_forces"
    assert profiling.stage_name(frames[:1], 2) == "step"
    assert profiling.stage_name((), 2) == profiling.NO_FRAME
    assert profiling.coarse({"a / b": 1.0, "a / c": 2.0, "d": 0.5}, 1) == {"a": 3.0, "d": 0.5}
    # in a rollout: the names below the first ``step``; outside it, the chain with repeats merged
    rolled = (("engine.py", "rollout", 1), ("engine.py", "rollout.<locals>.one_segment", 2),
              ("engine.py", "rollout.<locals>.one_segment", 3)) + frames
    assert profiling.stage_name(rolled, 2, below="step") == "contact_forces / evaluate"
    assert profiling.stage_name(rolled[:3], 2, below="step") == "rollout / one_segment"


def test_attribution_puts_the_work_where_it_is_and_skips_containers():
    stacks = {"f1": ("fusion", (("m.py", "step", 1), ("m.py", "a", 2))), "f2": ("fusion", (("m.py", "step", 1), ("m.py", "b", 3))),
              "w": ("while", (("m.py", "step", 1),)), "copy.1": ("copy", ())}
    thunks = {"f1": (300.0, 3), "f2": (30.0, 3), "w": (1000.0, 1), "copy.1": (9.0, 3), "ThunkExecutor::Execute": (5e4, 9)}
    r = profiling.attribute(stacks, thunks, steps=3)
    assert r["stages"] == {"a": 100.0, "b": 10.0, profiling.NO_FRAME: 3.0}
    assert r["container_us_per_step"] == pytest.approx(1000.0 / 3)
    assert [t["thunk"] for t in r["thunks"]] == ["f1", "f2", "copy.1"]


def test_profile_of_a_traced_scan_finds_the_heavy_stage():
    compiled = _scan().lower(*_args()).compile()
    # package "tests": this file's functions are the stages (40 matmuls against one add)
    # (the chain starts at the test function that traced the scan)
    prof = profiling.profile_stages(compiled, _args(), steps=5, depth=6, skip=0, package="tests")
    assert prof["steps"] == 5 and prof["wall_us_per_step"] > 0
    heavy_us = sum(v for k, v in prof["stages"].items() if "heavy" in k.split(" / "))
    light_us = sum(v for k, v in prof["stages"].items() if "light" in k.split(" / "))
    assert heavy_us > 0.5 * prof["thread_us_per_step"]
    assert heavy_us > 10 * max(light_us, 1e-9)
    assert prof["thread_us_per_step"] == pytest.approx(sum(prof["stages"].values()))
    # without frames of the package every thunk is unattributed
    other = profiling.profile_stages(compiled, _args(), steps=5, package="jaxdem")
    assert set(other["stages"]) <= {profiling.NO_FRAME}


def test_bad_input_is_named(tmp_path):
    with pytest.raises(ConfigError, match="steps"):
        profiling.profile_stages(None, (), steps=0)
    with pytest.raises(ConfigError, match="log_dir"):
        profiling.trace_thunks(tmp_path)


def test_profile_section_lists_stages_with_shares():
    from jaxdem.benchmarks import profile_section
    d = {"case": "c", "active_spheres": 10, "neighbour_width": 4, "affinity": 2, "wall_us_per_step": 800.0,
         "particle_steps_per_s": 1.25e7, "thread_us_per_step": 1000.0, "container_us_per_step": 50.0,
         "stages_by_depth": {"2": {"contact_forces / pair_forces": 700.0, "after / _after": 295.0, "drift": 5.0}},
         "thunks": [{"thunk": "f", "opcode": "fusion", "source": "forces.py:1", "stage": "contact_forces", "us_per_step": 300.0}]}
    out = profile_section({"device.json": d})
    assert "| contact_forces / pair_forces | 700 | 70.0 % |" in out
    assert "| after / _after | 295 | 29.5 % |" in out
    assert "| stages under 1 % each | 5 | 0.5 % |" in out
    assert "wall 0.80 ms per step" in out and "f (fusion, forces.py:1, contact_forces) 300 us" in out


def test_profile_gradient_section_gives_each_mode_and_its_multiple_of_the_forward_stage():
    from jaxdem.benchmarks import profile_gradient_section

    def prog(wall, stages):
        return {"wall_us_per_step": wall, "thread_us_per_step": sum(stages.values()), "container_us_per_step": 0.0,
                "stages_by_depth": {"2": stages}}
    d = {"case": "c", "affinity": 2, "programs": {
        "forward": prog(500.0, {"contact_forces / wall_forces": 100.0, "contact_forces / pair_forces": 300.0}),
        "forward_mode": prog(2000.0, {"contact_forces / wall_forces": 600.0, "contact_forces / pair_forces": 1200.0,
                                      "drift": 1.0}),
        "checkpointed": prog(4000.0, {"contact_forces / wall_forces": 300.0, "contact_forces / pair_forces": 900.0,
                                      "rollout": 2000.0, "drift": 2.0})}}
    out = profile_gradient_section({"float32.json": d})
    assert "forward mode 2000 us (4.00x), checkpointed 4000 us (8.00x)" in out
    assert "| contact_forces / wall_forces | 100 | 600 (6.0x) | 300 (3.0x) |" in out
    assert "| contact_forces / pair_forces | 300 | 1200 (4.0x) | 900 (3.0x) |" in out
    assert "| rollout | 0 | 0 | 2000 |" in out
    assert "| stages under 1 % each | 0 | 1 | 2 |" in out


@pytest.mark.parametrize("argv, field", [(["--steps", "0"], "--steps"), (["--n", "0"], "--n"),
                                         (["--settle", "-1"], "--settle"), (["--load-time", "0"], "--load-time")])
def test_profile_step_refuses_bad_values_naming_the_option(argv, field, capsys):
    from experiments.profile_step import main
    with pytest.raises(SystemExit):
        main(argv)
    assert field in capsys.readouterr().err

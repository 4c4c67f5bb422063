"""BENCHMARKS.md's generated sections are rewritten from the raw JSON, idempotently."""
import json

from jaxdem import benchmarks as bench_report


def _bench(ms, rebuild):
    run = {"neighbour_width": 30, "active_spheres": 3000, "ms_per_step": ms, "particle_steps_per_s": 3000 / (1e-3 * ms),
           "steps_per_rebuild": 7.0, "rebuild_ms": rebuild, "pair_forces_ms": 3.0, "wall_forces_ms": 1.0,
           "device_update_ms": 0.1, "error_bits": 0}
    return {"case": "c", "spheres": 3494, "dt_s": 2.7e-5, "skin_m": 1.2e-3, "cutoff_m": 4.8e-3, "load_time_s": 0.4,
            "fill": {"steps": 15000, "wall_s": 280.0}, "backend": "cpu", "jax": "0.10.2", "affinity": 1, "cpus": 2,
            "peak_rss_mb": 2500.0, "built_width": 39, "runs": [run]}


def test_generated_section_comes_from_the_json_and_is_idempotent(tmp_path):
    (tmp_path / "device_slice.json").write_text(json.dumps(_bench(19.4, 92.0)))
    (tmp_path / "device_slice_old.json").write_text(json.dumps(_bench(23.4, 132.0)))
    doc = "# Benchmarks\n\nhand-written text\n"
    once = bench_report.render(doc, tmp_path)
    assert once.count("<!-- generated:device -->") == 1 and "hand-written text" in once
    assert "| device_slice.json | 30 (built 39, reallocated on overflow) | 3000 | 19.40 |" in once
    assert "| device_slice_old.json |" in once and "132.0" in once
    assert "the rebuild, amortised over 7.0 steps, is 68 % of the step" in once  # 92 / 7 / 19.4
    assert bench_report.render(once, tmp_path) == once


def test_the_rebuild_comparison_is_printed_when_the_json_has_it(tmp_path):
    d = _bench(10.0, 60.0)
    d["runs"][0].update(rebuild_ms_jaxmd=90.0, rebuilds=5, rebuilds_jaxmd=27, rebuild_steps_counted=200)
    (tmp_path / "device_slice.json").write_text(json.dumps(d))
    once = bench_report.render("# B\n", tmp_path)
    assert ("one rebuild takes 60.0 ms (`neighbours.rebuild_dense`) against 90.0 ms (jax-md's), and over 200 "
            "steps the list is rebuilt 5 times (parked slots not triggering) against 27") in once


def test_the_history_remap_counts_into_the_rebuild_share_when_measured(tmp_path):
    d = _bench(19.4, 92.0)
    d["runs"][0]["remap_ms"] = 13.0
    (tmp_path / "device_slice.json").write_text(json.dumps(d))
    (tmp_path / "device_slice_old.json").write_text(json.dumps(_bench(23.4, 132.0)))
    once = bench_report.render("# B\n", tmp_path)
    assert "the rebuild and its history remap, amortised over 7.0 steps, are 77 % of the step" in once  # 105/7/19.4
    assert "| 7.0 | 92.0 | 13.0 | 3.00 |" in once and "| 7.0 | 132.0 | not measured | 3.00 |" in once


def _drum(n, jd, one, two):
    peers = {}
    if one:
        peers["1"] = {"particle_steps_per_s": one, "contacts_per_particle": 2.8}
    if two:
        peers["2"] = {"particle_steps_per_s": two, "contacts_per_particle": 2.7}
    best = max(peers.values(), key=lambda v: v["particle_steps_per_s"]) if peers else {}
    return {"cpus": 2, "affinity": 2, "protocol": {"settle": 12500, "spin": 10000, "timed": 4000},
            "jaxdem": {"N": n, "particle_steps_per_s": jd, "contacts_per_particle": 3.14, "compile_s": 26.0},
            "liggghts_by_ranks": peers, "liggghts": best}


def test_drum_rows_compare_with_the_better_liggghts_figure(tmp_path):
    split = _drum(5000, 8.0e5, 1.4e6, 2.0e6)
    split["jaxdem"]["row_split"] = {"devices": 2, "particle_steps_per_s": 1.2e6, "over_one_device_by_round": [1.5, 1.234]}
    (tmp_path / "drum_5000.json").write_text(json.dumps(split))
    (tmp_path / "drum_20000.json").write_text(json.dumps(_drum(20000, 6.0e5, 1.5e6, None)))
    once = bench_report.render("# B\n", tmp_path)
    assert ("| drum_5000.json | 5000 | 12500 / 10000 / 4000 | 8e+05 | 2 | 1.4e+06 | 2e+06 | 0.4 | 3.14 / 2.70 | 26 "
            "| 1.2e+06 (2 devices) | 0.6 |" in once)  # 8e5 / max(1.4e6, 2e6); 1.2e6 / 2e6
    assert "| drum_20000.json | 20000 |" in once and "| 1.5e+06 | not run | 0.4 |" in once
    assert once.rstrip().count("| not run | not run |") == 1  # the 20 000 row has no row-split run
    assert "drum_5000.json: the row split over 2 devices against the one-device step, round by round" in once
    assert "): 1.50x, 1.23x." in once
    assert once.index("drum_5000.json |") < once.index("drum_20000.json |")  # by N
    assert bench_report.render(once, tmp_path) == once


def test_a_doc_that_marks_only_some_sections_gets_only_those(tmp_path):
    (tmp_path / "device_slice.json").write_text(json.dumps(_bench(19.4, 92.0)))
    (tmp_path / "drum_5000.json").write_text(json.dumps(_drum(5000, 8.0e5, 1.4e6, 2.0e6)))
    doc = "# R\n\n<!-- generated:drum -->\nold table\n<!-- end:drum -->\n\ntail\n"
    out = bench_report.render(doc, tmp_path, append=False)
    assert "old table" not in out and "| drum_5000.json |" in out and out.endswith("tail\n")
    assert "generated:device" not in out


def test_drum_table_leaves_the_n_spread_to_the_scaling_section(tmp_path):
    """Rows of different dates do not compare per particle-step: the drum table says so and
    judges no O(N) spread (the scaling section does, on one engine version)."""
    from jaxdem.benchmarks import drum_section
    out = drum_section({"drum_5000.json": _drum(5000, 8.0e5, 1.4e6, 2.0e6),
                        "drum_20000.json": _drum(20000, 6.4e5, 1.5e6, None)})
    assert "above the smallest" not in out and "judged on one engine version in the scaling section" in out
    noted = _drum(5000, 8.0e5, 1.4e6, 2.0e6)
    noted["note"] = "machine shared with a test run"  # bench_drum --note
    assert "drum_5000.json: machine shared with a test run." in drum_section({"drum_5000.json": noted})
    assert "drum_5000.json: machine" not in out


def test_gradient_rows_give_cost_memory_and_agreement(tmp_path):
    from jaxdem.benchmarks import gradient_section
    mem = lambda b: {"temp_size_in_bytes": b}
    d = {"dtype": "float64", "N": 1000, "steps": 400, "segment": 50,
         "forward": {"seconds": 2.0, "memory": mem(5e6)},
         "grad_forward_mode": {"grad": [3.0, 4.0, 0.0], "seconds": 6.0, "ratio_to_forward": 3.0, "memory": mem(2e7)},
         "grad_checkpointed": {"grad": [3.0, 4.0, 0.5], "seconds": 16.0, "ratio_to_forward": 8.0, "memory": mem(1e9)},
         "finite_difference": [3.0, 4.0, 0.0]}
    out = gradient_section({"gradient_float64.json": d})
    assert "| gradient_float64.json | float64 | n/a | 1000 | 400 (50) | forward | 2.00 | 1 | | 5 | | |" in out
    assert "| forward mode (3 tangents) | 6.00 | 3.00 | n/a | 20 | 0 |  |" in out
    assert "| checkpointed reverse | 16.00 | 8.00 | n/a | 1e+03 | 0.1 | 0.1 |" in out  # 0.5 / 5
    assert "plain reverse" not in out  # not in the JSON: no row
    assert "forward mode (3 tangents) 3.00x (within 4x), checkpointed reverse 8.00x (within 10x)" in out
    # with timing rounds the goal is judged on the paired median, not on the ratio of best times
    d["rounds"] = 5
    d["xla_flags"] = "--xla_cpu_experimental_ynn_fusion_type="
    d["note"] = "idle machine"
    d["grad_forward_mode"]["ratio_paired_median"] = 4.4
    d["grad_checkpointed"]["ratio_paired_median"] = 9.5
    out = gradient_section({"gradient_float64.json": d})
    assert "| gradient_float64.json | float64 | off | 1000 |" in out and "gradient_float64.json: idle machine." in out
    assert "| forward mode (3 tangents) | 6.00 | 3.00 | 4.40 (5) |" in out
    assert "forward mode (3 tangents) 4.40x (above 4x), checkpointed reverse 9.50x (within 10x)" in out


def test_batch_rows_give_both_speeds_and_their_ratio():
    from jaxdem.benchmarks import batch_section
    d = {"N": 5000, "members": 2, "rpm": [90.0, 130.0], "steps": 1000, "affinity": 2,
         "sequential": {"particle_steps_per_s": 4.0e5}, "batch": {"particle_steps_per_s": 3.0e5},
         "batch_over_sequential": 0.75, "max_position_difference_m": 2e-7, "note": "idle machine"}
    out = batch_section({"batch_5000.json": d})
    assert "| batch_5000.json | 5000 | 2 (90, 130) | 1000 | 2 | 4e+05 | 3e+05 | 0.75 | 2e-07 |" in out
    assert "batch_5000.json: idle machine" in out


def test_scaling_section_compares_one_code_version_and_judges_the_30_percent_goal(tmp_path):
    """scaling/drum_*.json: rows by N, ns per particle-step, and the spread judged against 30 %."""
    (tmp_path / "scaling").mkdir()
    d5, d80 = _drum(5000, 8.0e5, None, None), _drum(80000, 6.4e5, None, None)
    for d, length in ((d5, 0.014), (d80, 0.224)):
        d["jaxdem"].update(drum_length_m=length, neighbour_width=33, settle_s=90.0, spin_s=60.0, host_peak_rss_MiB=1400.0)
    (tmp_path / "scaling" / "drum_80000.json").write_text(json.dumps(d80))
    (tmp_path / "scaling" / "drum_5000.json").write_text(json.dumps(d5))
    out = bench_report.render("# B\n", tmp_path)
    assert "generated:scaling" in out and out.index("| drum_5000.json | 5000 |") < out.index("| drum_80000.json | 80000 |")
    assert "| 8e+05 | 1250 |" in out and "| 6.4e+05 | 1562 |" in out
    assert "25 % above the smallest: issue 13's O(N) goal (within 30 %) is met over N = 5000, 80000" in out
    d80["jaxdem"]["particle_steps_per_s"] = 5.0e5                       # 2000 ns: 60 % above
    (tmp_path / "scaling" / "drum_80000.json").write_text(json.dumps(d80))
    assert "60 % above the smallest: issue 13's O(N) goal (within 30 %) is not met" in bench_report.render(out, tmp_path)


def test_xla_flags_section_gives_both_settings_and_the_speed_up(tmp_path):
    from jaxdem.benchmarks import xla_flags_section
    run = lambda ms, wall: {"N": 5000, "step_ms_rounds": ms, "wall_stage_ms": wall, "pair_stage_ms": 1.5,
                            "compile_s": 7.0}
    d = {"rounds": 2, "affinity": 2, "max_position_difference_m": 3e-9,
         "settings": {"jaxdem": [run([2.8, 2.9], 0.9), run([2.7, 3.0], 0.8)],
                      "xla_default": [run([4.2, 4.4], 1.6), run([4.05, 4.5], 1.7)]},
         "step_ms_best": {"jaxdem": 2.7, "xla_default": 4.05}}
    out = xla_flags_section({"drum_5000.json": d})
    assert "| drum_5000.json | 5000 | jaxdem | 2.70 | 2.85 | 0.80 | 1.50 | 7.0 |" in out
    assert "| drum_5000.json | 5000 | xla_default | 4.05 | 4.30 | 1.60 | 1.50 | 7.0 |" in out
    assert "the step 1.50x as fast with jaxdem's flags (2 rounds a setting, 2 cores)" in out
    assert "at most 3.0e-09 m" in out


def test_half_list_section_gives_both_lists_and_the_speed_up():
    from jaxdem.benchmarks import half_list_section
    kind = lambda width, step, pair: {"width": width, "step_ms_rounds": step, "pair_stage_ms_rounds": pair,
                                      "rebuild_ms_rounds": [9.0, 8.5], "remap_ms_rounds": [0.7, 0.6],
                                      "rebuilds_in_scan": 5}
    d = {"N": 5000, "steps": 200, "rounds": 2, "affinity": 2, "max_position_difference_m": 0.0,
         "kinds": {"half": kind(17, [3.0, 2.5, 4.0], [2.0, 1.9]), "full": kind(27, [4.0, 5.0, 6.0], [3.8, 3.9])}}
    out = half_list_section({"drum_5000.json": d})
    assert "| drum_5000.json | 5000 | half | 17 | 2.50 | 3.00 | 1.90 | 8.5 | 0.60 | 5 in 200 |" in out
    assert "| drum_5000.json | 5000 | full | 27 | 4.00 | 5.00 | 3.80 | 8.5 | 0.60 | 5 in 200 |" in out
    assert "the step 1.60x as fast with the half list (2 rounds, 2 cores)" in out
    assert "ladder" not in out
    d["kinds"]["half"].update(candidates_per_particle=1.7, pair_stage_ms_rounds_by_ladder={
        "0.25,1,4": [2.4, 2.3], "0.25,0.5,1,2,4": [1.9, 1.8]})
    out = half_list_section({"drum_5000.json": d})
    assert ("pair stage (1.70 candidates per particle) with the buffer ladder (0.25,1,4) 2.30 ms, "
            "(0.25,0.5,1,2,4) 1.80 ms") in out


def test_library_fusions_reads_the_recorded_flags():
    from jaxdem.benchmarks import library_fusions
    assert library_fusions(None) == "n/a"
    assert library_fusions("") == "on"
    assert library_fusions("--xla_force_host_platform_device_count=2 --xla_cpu_experimental_ynn_fusion_type=") == "off"
    assert library_fusions("--xla_cpu_experimental_ynn_fusion_type=dot") == "on (dot)"


def test_emit_writes_strict_json_and_refuses_nan(tmp_path, capsys):
    import pytest
    from jaxdem.benchmarks import emit
    out = tmp_path / "a" / "b.json"
    emit({"x": 1.5, "y": None}, str(out))
    assert json.loads(out.read_text()) == {"x": 1.5, "y": None} and '"x": 1.5' in capsys.readouterr().out
    with pytest.raises(ValueError):
        emit({"x": float("nan")}, None)

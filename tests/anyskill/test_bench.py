"""Benchmarks run and report sane numbers on the CPU (speed targets are checked on GPUs, not here)."""

from __future__ import annotations

from anyskill.bench import bench_render_suite, bench_sim


def test_bench_sim_reports_env_and_bare_rates():
    out = bench_sim([2], blocks=1, block_steps=2, warmup=1, device="cpu")
    row = out["results"][0]
    assert row["num_worlds"] == 2 and row["env_steps_per_s"] > 0 and row["bare_solver_steps_per_s"] > 0
    assert 0.2 < row["env_over_bare"] < 5.0


def test_bench_render_compares_with_newtons_camera():
    out = bench_render_suite([1, 2], size=16, repeats=1, warmup=1, device="cpu", clip_model=None)
    assert [row["num_worlds"] for row in out["results"]] == [1, 2]
    for row in out["results"]:
        assert row["ours_shadows_images_per_s"] > 0 and row["newton_camera_images_per_s"] > 0 and row["ours_over_newton"] > 0
    assert out["shapes_per_world"] == 18

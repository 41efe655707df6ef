"""Benchmarks run and report sane numbers on the CPU (speed targets are checked on GPUs, not here)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from anyskill.bench import bench_render_suite, bench_sim

REPO = Path(__file__).resolve().parents[2]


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


def test_clip_encode_bench_runs_where_warp_and_newton_are_missing(tmp_path):
    """scripts/bench_clip_encode.py is the one-call GPU job that needs no staging: it must import neither."""
    block = "import runpy, sys\nfor m in ('warp', 'newton', 'rsl_rl', 'pxr', 'trimesh'): sys.modules[m] = None\n"
    run = f"sys.argv = sys.argv[1:]\nrunpy.run_path({str(REPO / 'scripts/bench_clip_encode.py')!r}, run_name='__main__')"
    out = tmp_path / "clip.json"
    cmd = [sys.executable, "-c", block + run, "bench", "--device", "cpu", "--batch", "2", "--repeats", "1", "--warmup", "0",
           "--out", str(out)]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    got = json.loads(out.read_text())
    assert got["benchmark"] == "clip_encode" and got["device_name"] == "cpu"
    assert [row["batch"] for row in got["results"]] == [2] and got["results"][0]["autocast_bf16_frames_per_s"] > 0



def test_seconds_to_plateau_is_when_the_smoothed_similarity_covers_most_of_its_rise():
    import math

    from anyskill.bench import seconds_to_plateau

    # similarity jumps from 0.1 to 0.3 at t = 10 s and stays; the EMA (0.9 per step) then covers
    # 90% of the 0.2 rise after n steps with 0.9**n <= 0.1 (+ the small shortfall of its maximum)
    history = [(float(t), t, 0.1 if t < 10 else 0.3) for t in range(200)]
    n = math.ceil(math.log(0.1) / math.log(0.9))  # 22
    assert seconds_to_plateau(history) in (9.0 + n, 10.0 + n)
    assert seconds_to_plateau([(float(t), t, 0.2) for t in range(5)]) == 0.0  # no rise: the start is the plateau
    assert seconds_to_plateau([]) is None

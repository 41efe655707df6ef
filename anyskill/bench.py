"""Throughput benchmarks that print JSON (``make bench-sim``).

``bench_sim`` measures, for each world count and in one process, the control-steps/s summed
over worlds of (a) the full env step — PD targets, solver substeps, state gather,
observations, termination and resets of finished worlds (random actions, so worlds do fall
and reset) — and (b) the bare solver loop over the same model (the same number of substeps,
no kernels of ours). Both are CUDA-graph captured on the GPU; the ratio is our overhead.
"""

from __future__ import annotations

import json
import platform
import time

import torch
import warp as wp

from .envs import EnvConfig, HumanoidEnv
from .sim import SimConfig, resolve_device

__all__ = ["bench_sim"]


def _sync(device: str) -> None:
    wp.synchronize_device(device)


def _time_env(env: HumanoidEnv, steps: int, warmup: int) -> float:
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.empty(env.num_envs, env.num_actions, device=env.device)
    for i in range(warmup + steps):
        if i == warmup:
            _sync(env.wp_device)
            t0 = time.perf_counter()
        actions.uniform_(-1.0, 1.0, generator=gen)
        env.step(actions)
    _sync(env.wp_device)
    return steps * env.num_envs / (time.perf_counter() - t0)


def _time_bare_solver(env: HumanoidEnv, steps: int, warmup: int) -> float:
    sim = env.sim
    graph = None
    if env.device.startswith("cuda"):
        with wp.ScopedCapture(sim.device) as capture:
            sim.simulate()
        graph = capture.graph
    for i in range(warmup + steps):
        if i == warmup:
            _sync(sim.device)
            t0 = time.perf_counter()
        if graph is not None:
            wp.capture_launch(graph)
        else:
            sim.simulate()
    _sync(sim.device)
    return steps * sim.num_worlds / (time.perf_counter() - t0)


def bench_sim(world_counts: list[int], *, steps: int = 200, warmup: int = 20, device: str | None = None, motion_lib=None) -> dict:
    """Control-steps/s (summed over worlds) of the env and of the bare solver for each world count."""
    device = resolve_device(device)
    results = []
    for n in world_counts:
        cfg = EnvConfig(sim=SimConfig(num_worlds=n, device=device), reset_mode="reference" if motion_lib else "default")
        t_build = time.perf_counter()
        env = HumanoidEnv(cfg, motion_lib=motion_lib)
        build_s = time.perf_counter() - t_build
        env_rate = _time_env(env, steps, warmup)
        bare_rate = _time_bare_solver(env, steps, warmup)
        results.append(
            {
                "num_worlds": n,
                "env_steps_per_s": round(env_rate),
                "bare_solver_steps_per_s": round(bare_rate),
                "env_over_bare": round(env_rate / bare_rate, 4),
                "divergence_resets": env.divergence_total(),
                "build_s": round(build_s, 2),
            }
        )
        print(json.dumps(results[-1]), flush=True)
        del env
    dev_name = wp.get_device(device).name if device != "cpu" else platform.processor() or "cpu"
    return {
        "benchmark": "sim",
        "device": device,
        "device_name": dev_name,
        "physics_hz": SimConfig().physics_hz,
        "control_hz": SimConfig().control_hz,
        "steps": steps,
        "warmup": warmup,
        "reset_mode": "reference" if motion_lib else "default",
        "warp": wp.__version__,
        "results": results,
    }

"""Throughput benchmarks that print JSON (``make bench-sim``).

``bench_sim`` measures, for each world count and in one process, the control-steps/s summed
over worlds of (a) the full env step — PD targets, solver substeps, state gather,
observations, termination and resets of finished worlds (random actions, so worlds do fall
and reset) — and (b) the bare solver loop over the same model (the same number of substeps,
no kernels of ours). Physics cost depends on the state (a fallen humanoid has more contacts),
so both run over the same states: blocks of steps replayed from one snapshot. Both are
CUDA-graph captured on the GPU; the ratio is our overhead.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import torch
import torch.nn.functional as F
import warp as wp

from .envs import EnvConfig, HumanoidEnv
from .sim import SimConfig, resolve_device

__all__ = ["bench_sim"]


def _sync(device: str) -> None:
    wp.synchronize_device(device)


class _Snapshot:
    """A copy of the simulator state (and episode counters) to replay a block from the same start."""

    def __init__(self, env: HumanoidEnv):
        s = env.sim.state_0
        self.arrays = [(a, wp.clone(a)) for a in (s.joint_q, s.joint_qd, s.body_q, s.body_qd, env._episode_length)]

    def restore(self) -> None:
        for dst, src in self.arrays:
            wp.copy(dst, src)


def _paired_rates(env: HumanoidEnv, blocks: int, block_steps: int, warmup: int) -> tuple[float, float]:
    """(env, bare) control-steps/s over the same states: each block runs the env from a snapshot,
    recording the PD targets its kernel wrote, then the bare solver graph from the same snapshot
    replaying those targets (a device copy per step), then continues the env where it left off.
    Random actions make worlds fall and reset; the bare loop has no resets."""
    sim = env.sim
    gen = torch.Generator(device=env.device).manual_seed(0)
    actions = torch.empty(env.num_envs, env.num_actions, device=env.device)
    targets = [wp.clone(sim.control.joint_target_q) for _ in range(block_steps)]

    def env_steps(k):
        for i in range(k):
            actions.uniform_(-1.0, 1.0, generator=gen)
            env.step(actions)
            wp.copy(targets[i % block_steps], sim.control.joint_target_q)

    graph = None
    if env.device.startswith("cuda"):
        with wp.ScopedCapture(sim.device) as capture:
            sim.simulate()
        graph = capture.graph

    def bare_steps(k):
        for i in range(k):
            wp.copy(sim.control.joint_target_q, targets[i % block_steps])
            if graph is not None:
                wp.capture_launch(graph)
            else:
                sim.simulate()

    env_steps(warmup)
    bare_steps(2)
    t_env = t_bare = 0.0
    for _ in range(blocks):
        start = _Snapshot(env)
        _sync(sim.device)
        t0 = time.perf_counter()
        env_steps(block_steps)
        _sync(sim.device)
        t_env += time.perf_counter() - t0
        end = _Snapshot(env)
        start.restore()
        _sync(sim.device)
        t0 = time.perf_counter()
        bare_steps(block_steps)
        _sync(sim.device)
        t_bare += time.perf_counter() - t0
        end.restore()
    total = blocks * block_steps * env.num_envs
    return total / t_env, total / t_bare


def bench_sim(world_counts: list[int], *, blocks: int = 10, block_steps: int = 20, warmup: int = 20,
              device: str | None = None, motion_lib=None) -> dict:
    """Control-steps/s (summed over worlds) of the env and of the bare solver for each world count."""
    device = resolve_device(device)
    results = []
    for n in world_counts:
        cfg = EnvConfig(sim=SimConfig(num_worlds=n, device=device), reset_mode="reference" if motion_lib else "default")
        t_build = time.perf_counter()
        env = HumanoidEnv(cfg, motion_lib=motion_lib)
        build_s = time.perf_counter() - t_build
        env_rate, bare_rate = _paired_rates(env, blocks, block_steps, warmup)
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
        "blocks": blocks,
        "block_steps": block_steps,
        "warmup": warmup,
        "reset_mode": "reference" if motion_lib else "default",
        "warp": wp.__version__,
        "results": results,
    }


def bench_pd_stability(*, num_worlds: int = 4, steps: int = 90, zero_steps: int = 30, device: str | None = "cpu") -> dict:
    """Explicit PD torques vs the solver's implicit PD drive at 120 Hz with the asset's gains.

    Rest-pose start, ``zero_steps`` control steps of zero actions then random actions in [-1, 1];
    reports the peak hinge speed [rad/s] and the worlds reset for divergence (non-finite state or
    a root beyond 1 km; the speed cap is lifted so that only blow-ups count).
    """
    from .sim import PDMode

    out = {"benchmark": "pd_stability", "device": resolve_device(device), "num_worlds": num_worlds, "steps": steps, "modes": {}}
    for mode in (PDMode.EXPLICIT, PDMode.IMPLICIT):
        cfg = EnvConfig(sim=SimConfig(num_worlds=num_worlds, device=device, pd_mode=mode), reset_mode="default", max_joint_speed=1e30)
        env = HumanoidEnv(cfg)
        gen = torch.Generator(device=env.device).manual_seed(0)
        peak = 0.0
        for i in range(steps):
            a = torch.zeros(num_worlds, env.num_actions, device=env.device)
            if i >= zero_steps:
                a.uniform_(-1.0, 1.0, generator=gen)
            env.step(a)
            qd = wp.to_torch(env.dof_vel)
            finite = torch.isfinite(qd).all()
            peak = max(peak, float(qd.abs().max()) if finite else float("inf"))
        out["modes"][mode.value] = {"peak_hinge_speed": peak, "divergence_resets": env.divergence_total()}
    return out


def bench_llc(env_cfg, latent_cfg: dict, train_cfg: dict, *, motion_lib, iterations: int = 10, warmup: int = 2) -> dict:
    """Training samples/s of the CALM LLC: rollout (sim + policy + style reward) and every update
    (PPO, discriminator, encoder) included, over ``iterations`` after ``warmup`` iterations."""
    from .envs import LatentEnv
    from .learning import AtomicRunner

    torch.set_float32_matmul_precision("high")  # as train_llc does
    env = LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg)
    runner = AtomicRunner(env, train_cfg, log_dir=None, device=env.device)
    runner.learn(warmup, init_at_random_ep_len=True)
    _sync(env.env.wp_device)
    t0 = time.perf_counter()
    runner.learn(iterations)
    _sync(env.env.wp_device)
    elapsed = time.perf_counter() - t0
    samples = iterations * env.num_envs * train_cfg["num_steps_per_env"]
    dev = env.env.wp_device
    return {
        "benchmark": "llc",
        "device": dev,
        "device_name": wp.get_device(dev).name if dev != "cpu" else "cpu",
        "num_envs": env.num_envs,
        "num_steps_per_env": train_cfg["num_steps_per_env"],
        "iterations": iterations,
        "samples_per_s": round(samples / elapsed),
        "seconds_per_iteration": round(elapsed / iterations, 3),
        "divergence_resets": env.env.divergence_total(),
    }


def _timed(fn, device: str, repeats: int, warmup: int) -> float:
    """Seconds per call of ``fn`` after ``warmup`` calls, the device synchronised around the timing."""
    for _ in range(warmup):
        fn()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    _sync(device)
    return (time.perf_counter() - t0) / repeats


def bench_render_suite(world_counts: list[int], *, size: int = 224, repeats: int = 10, warmup: int = 3,
                       device: str | None = None, clip_model: str | None = "ViT-B-32", newton_camera: bool = True,
                       compile_clip: bool = False) -> dict:
    """Images/s on one scene, in one process: our batched renderer (with shadows, without and with
    screen-space culling; without shadows, culled), Newton's ``SensorCamera`` (one light,
    no shadows, colour only, with its BVH refit per frame), and render + CLIP image encoding (bf16 on GPU;
    weights are random: the speed does not depend on them) vs the encoder alone; ``compile_clip``: also the
    bf16 weights through ``torch.compile`` (GPU)."""
    import copy
    import math

    from .render import BatchRenderer, CameraConfig, ShadingConfig
    from .sim import HumanoidSim

    device = resolve_device(device)
    encoder = None
    if clip_model:
        import open_clip

        from .rewards.clip_scorer import ClipScorer

        model = open_clip.create_model(clip_model, device=device)
        tdev, tok = str(wp.device_to_torch(device)), open_clip.get_tokenizer(clip_model)
        encoder = ClipScorer(model, tok, device=tdev, name=f"{clip_model} (random weights)")
        # the same weights cast to bfloat16 (the autocast encoder casts them on every call)
        pure = ClipScorer(copy.deepcopy(model), tok, device=tdev, pure_bf16=True) if tdev.startswith("cuda") else None
        compiled = ClipScorer(copy.deepcopy(model), tok, device=tdev, pure_bf16=True).compile() \
            if compile_clip and pure is not None else None
    results = []
    for n in world_counts:
        sim = HumanoidSim(SimConfig(num_worlds=n, device=device))
        yaw = torch.linspace(0.0, 2.0 * math.pi, n + 1, device=wp.device_to_torch(device))[:n]
        rot = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), torch.sin(yaw / 2), torch.cos(yaw / 2)], -1)
        zeros3 = torch.zeros(n, 3, device=yaw.device)
        root = zeros3.clone()
        root[:, 2] = EnvConfig().default_root_height
        zeros_d = torch.zeros(n, len(sim.spec.dofs), device=yaw.device)
        sim.set_joint_state(torch.arange(n, device=yaw.device), root, rot, zeros3, zeros3, zeros_d, zeros_d)
        row = {"num_worlds": n}
        for name, shadows, cull in (("ours_shadows_no_cull", True, False), ("ours_shadows", True, True),
                                    ("ours_no_shadows", False, True)):  # fmt: skip
            r = BatchRenderer(sim, CameraConfig(width=size, height=size), ShadingConfig(shadows=shadows, cull=cull))
            row[f"{name}_images_per_s"] = round(n / _timed(r.render, device, repeats, warmup))
        if newton_camera:
            from newton.sensors import SensorCamera

            cam = SensorCamera(sim.model)
            cam.create_default_light(enable_shadows=False)
            rays = SensorCamera.compute_camera_rays_pinhole(size, size, camera_fov=math.radians(r.camera.fov_deg), device=device)
            poses = wp.from_torch(r.camera_pose.contiguous(), dtype=wp.transformf)
            color = cam.allocate_image_color(n, size, size)

            def newton_render():
                sim.model.bvh_refit_shapes(sim.state_0)
                cam.update(sim.state_0, poses, rays, color_image=color)

            row["newton_camera_images_per_s"] = round(n / _timed(newton_render, device, repeats, warmup))
            row["ours_over_newton"] = round(row["ours_no_shadows_images_per_s"] / row["newton_camera_images_per_s"], 3)
        if encoder is not None:
            images = r.render().clone()
            row["encode_only_frames_per_s"] = round(n / _timed(lambda: encoder.encode_images(images), device, repeats, warmup))
            row["render_and_encode_frames_per_s"] = round(n / _timed(lambda: encoder.encode_images(r.render()), device, repeats, warmup))
            row["render_and_encode_over_encode"] = round(row["render_and_encode_frames_per_s"] / row["encode_only_frames_per_s"], 3)
            if pure is not None:
                row["pure_bf16_encode_only_frames_per_s"] = round(n / _timed(lambda: pure.encode_images(images), device, repeats, warmup))
                row["pure_bf16_render_and_encode_frames_per_s"] = round(n / _timed(lambda: pure.encode_images(r.render()), device, repeats, warmup))
            if compiled is not None:
                row["compiled_bf16_encode_only_frames_per_s"] = round(n / _timed(lambda: compiled.encode_images(images), device, repeats, warmup))
                row["compiled_bf16_render_and_encode_frames_per_s"] = round(
                    n / _timed(lambda: compiled.encode_images(r.render()), device, repeats, warmup))
                row["compiled_ran_compiled"] = compiled.compiled  # False: compiling failed and it fell back
        print(json.dumps(row), flush=True)
        results.append(row)
    name = wp.get_device(device).name if device != "cpu" else "cpu"
    return {"benchmark": "render", "device": device, "device_name": name, "size": size, "repeats": repeats,
            "clip_model": clip_model, "shapes_per_world": r.shape_count, "results": results}


def seconds_to_plateau(history: list[tuple[float, int, float]], *, fraction: float = 0.9, smooth: float = 0.9) -> float | None:
    """Wall time at which the smoothed similarity first covers ``fraction`` of its rise from the start
    to its best; ``history`` is ``train_text``'s (seconds, iteration, mean similarity) list."""
    if not history:
        return None
    ema, smoothed = history[0][2], []
    for _, _, sim in history:
        ema = smooth * ema + (1 - smooth) * sim
        smoothed.append(ema)
    lo, hi = smoothed[0], max(smoothed)
    goal = lo + fraction * (hi - lo)
    return next(history[i][0] for i, v in enumerate(smoothed) if v >= goal)


def bench_text(text: str, *, llc: str | None = None, scorer: str = "offline", clip_checkpoint: str | None = None,
               num_envs: int | None = None, iterations: int = 300, max_seconds: float | None = None,
               projection: bool = False, projection_warmup: int | None = None, device: str | None = None,
               run_dir=None, init: str = "best-clip", compile_scorer: bool = False, screen_steps: int | None = None,
               screen_starts: int = 1) -> dict:
    """One train-text run timed: HLC and LLC steps/s over training (updates included) and the wall
    time to the similarity plateau (``seconds_to_plateau``; ``screening_seconds`` of ``init``'s clip
    screening come before it, as in train-text); with ``projection``, ``projection_warmup`` iterations
    (default: a fifth of ``iterations``) score with the real scorer before the state-projection MLP
    takes over, and ``projection_phase`` times the iterations after it (drift checks and refits included)
    and the HLC step with the fitted MLP as the scorer. A ``max_seconds`` that ends the run before the
    warm-up does is an error: its numbers would be the real scorer's."""
    import tempfile

    from .learning.train_text import (SCREEN_HLC_STEPS, build_text_env, choose_initial_latent,
                                      default_projection_warmup, make_hlc_train_cfg, train_text)

    env, _, scorer_name, _ = build_text_env(text, llc=llc, scorer_kind=scorer, clip_checkpoint=clip_checkpoint,
                                            reward="cosine", early_termination=True, num_envs=num_envs, device=device,
                                            compile_scorer=compile_scorer)
    cfg = make_hlc_train_cfg()
    z0, screening = choose_initial_latent(env, init, SCREEN_HLC_STEPS if screen_steps is None else screen_steps,
                                          screen_starts)
    warmup = (projection_warmup or default_projection_warmup(iterations)) if projection else None
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(run_dir or tmp)
        runner = train_text(env, cfg, out_dir, iterations=iterations, progress=False, max_seconds=max_seconds,
                            projection_warmup=warmup, init_latent=z0)
        hist = runner.text_history
        if projection and len(hist) <= warmup:
            raise ValueError(f"bench-text --projection: the run ended after {len(hist)} iterations, inside the "
                             f"{warmup}-iteration warm-up with the real scorer, so the projection never scored: "
                             "give more --max-minutes or a smaller --projection-warmup")
        phase = _projection_phase(env, runner, out_dir / "projection.pt", warmup, cfg) if projection else None
    seconds = hist[-1][0]
    hlc_steps = len(hist) * cfg["num_steps_per_env"] * env.num_envs
    dev = env.env.wp_device
    breakdown = hlc_step_breakdown(env, runner)
    return {
        "benchmark": "text",
        "text": env.text,
        "scorer": scorer_name,
        "projection": projection,
        "scorer_compiled": bool(getattr(env.scorer, "compiled", False)),
        "device_name": wp.get_device(dev).name if dev != "cpu" else "cpu",
        "num_envs": env.num_envs,
        "iterations": len(hist),
        "train_seconds": round(seconds, 1),
        "hlc_steps_per_s": round(hlc_steps / seconds),
        "llc_steps_per_s": round(hlc_steps * env.cfg_hlc.llc_steps / seconds),
        "seconds_to_plateau": round(seconds_to_plateau(hist), 1),
        "init": init,
        "screening_seconds": screening["seconds"] if screening else 0.0,
        "similarity_start": round(hist[0][2], 4),
        "similarity_end": round(sum(h[2] for h in hist[-10:]) / len(hist[-10:]), 4),
        "ms_per_hlc_step": breakdown,
        **({"projection_warmup": warmup, "projection_phase": phase} if projection else {}),
    }


def _projection_phase(env, runner, projection_file: Path, warmup: int, cfg: dict) -> dict:
    """The iterations after the projection took over (``text_history`` from ``warmup`` on: training on the
    MLP with its drift checks and refits) and one HLC step's parts with the fitted MLP as the scorer."""
    from .rewards.state_projection import ProjectionScorer, StateProjection

    hist = runner.text_history
    steps = (len(hist) - warmup) * cfg["num_steps_per_env"] * env.num_envs
    seconds = hist[-1][0] - hist[warmup - 1][0]
    state = torch.load(projection_file, map_location=env.device)
    weights = [v for k, v in state.items() if k.startswith("net.") and k.endswith("weight")]
    model = StateProjection(state["mean"].numel(), weights[-1].shape[0], [w.shape[0] for w in weights[:-1]])
    model.load_state_dict(state)
    real = env.scorer
    env.scorer = ProjectionScorer(model.to(env.device).eval(), real, inputs=lambda _: env.get_observations()["policy"])
    try:
        breakdown = hlc_step_breakdown(env, runner)
    finally:
        env.scorer = real
    return {"iterations": len(hist) - warmup, "seconds": round(seconds, 1),
            "hlc_steps_per_s": round(steps / seconds), "ms_per_hlc_step": breakdown}


@torch.no_grad()
def hlc_step_breakdown(env, runner, repeats: int = 20, warmup: int = 3) -> dict:
    """Milliseconds of one HLC step's parts, each timed alone (device synchronised): the HLC policy, the LLC's
    ``llc_steps`` control steps (policy and simulation), the scorer (agent features and cosine: render + encode,
    the offline captioner or the projection MLP) and the whole ``env.step``. An offline scorer that ran
    eagerly is also timed compiled (``scorer_when_compiled``, after ``scorer_compile_seconds`` of compiling:
    whether :meth:`OfflineScorer.compile` pays on this device) and then put back as it was."""
    device = str(env.device)
    obs = env.get_observations()
    policy = runner.get_inference_policy(device=env.device)
    z = env.llc_latent(F.normalize(policy(obs).float(), dim=-1))

    def llc_steps():
        for _ in range(env.cfg_hlc.llc_steps):
            env.env.step(env.llc.act(env.env.obs_t, z))

    parts = {"hlc_policy": lambda: policy(obs), "llc_steps": llc_steps, "scorer": env._similarity,
             "env_step": lambda: env.step(policy(obs))}
    out = {name: round(1000 * _timed(fn, device, repeats, warmup), 3) for name, fn in parts.items()}
    scorer = env.scorer
    if hasattr(scorer, "compile") and not scorer.compiled:  # the offline scorer, run eagerly: also time it compiled
        t0 = time.perf_counter()
        scorer.compile()
        env._similarity()
        _sync(device)
        if scorer.compiled:  # (compiling may have failed and fallen back, saying so)
            out["scorer_compile_seconds"] = round(time.perf_counter() - t0, 1)
            out["scorer_when_compiled"] = round(1000 * _timed(env._similarity, device, repeats, warmup), 3)
        scorer.compile(False)
    env.reset()
    return out

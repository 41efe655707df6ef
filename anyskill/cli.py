"""The ``anyskill`` command line: ``anyskill bench-sim``, ``anyskill view-motion CLIP``.

Each subcommand is a thin wrapper over a library function; nothing in the library imports this.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .atomic_io import write_json_atomic

__all__ = ["main"]


def _cmd_bench_sim(args) -> None:
    from .bench import bench_sim

    motion_lib = None
    if args.reference_reset:
        from .motion import MotionLib
        from .sim import resolve_device

        motion_lib = MotionLib(device=resolve_device(args.device))
    worlds = args.worlds or ([1024, 4096, 16384] if _has_cuda(args.device) else [16])
    result = bench_sim(worlds, blocks=args.blocks, block_steps=args.block_steps, warmup=args.warmup, device=args.device, motion_lib=motion_lib)
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(result, args.out)


def _cmd_bench_pd(args) -> None:
    from .bench import bench_pd_stability

    result = bench_pd_stability(num_worlds=args.worlds, steps=args.steps, device=args.device)
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(result, args.out)


def _has_cuda(device: str | None) -> bool:
    import warp as wp

    return (device or "").startswith("cuda") or (device is None and wp.is_cuda_available())


def _cmd_view_motion(args) -> None:
    import torch

    from .motion import MotionLib
    from .viz import render_stick_figure_gif

    lib = MotionLib(clips=[_clip_file(args.clip)])
    frames = lib.clip_frames(0)
    body_pos = frames.body_pos
    title = args.clip
    if args.sim:
        body_pos, title = _simulate_tracking(lib, frames), f"{args.clip}: clip (grey), Newton PD tracking"
        body_pos = torch.as_tensor(body_pos)
    out = render_stick_figure_gif(body_pos.cpu().numpy(), lib.parent_indices, args.out, fps=lib.fps, title=title)
    print(f"wrote {out}")


def _clip_file(name: str) -> str:
    return name if name.endswith(".npz") else f"{name}.npz"


def _simulate_tracking(lib, frames):
    """Start one world at the clip's first frame and drive PD targets with the clip's joint angles.

    Returns body positions (T, 2, B, 3): the reference and the simulated humanoid per frame.
    """
    from types import SimpleNamespace

    import numpy as np
    import torch

    from .envs import EnvConfig, HumanoidEnv
    from .sim import SimConfig

    # no fall termination: show what open-loop tracking does, falls included
    cfg = EnvConfig(sim=SimConfig(num_worlds=1, device="cpu"), reset_mode="default", episode_length=10**9, min_body_height={})
    env = HumanoidEnv(cfg)
    first = SimpleNamespace(**{k: getattr(frames, k)[:1] for k in ("root_pos", "root_rot", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_vel")})
    env.reset_to(torch.zeros(1, dtype=torch.long), first)
    offset, scale = torch.as_tensor(env.action_offset.numpy()), torch.as_tensor(env.action_scale.numpy())
    sim_pos = []
    for t in range(frames.dof_pos.shape[0]):
        sim_pos.append(env.body_pos_t[0].clone())
        env.step(((frames.dof_pos[t : t + 1].float() - offset) / scale).clamp(-1, 1))
    return np.stack([frames.body_pos.cpu().numpy(), torch.stack(sim_pos).cpu().numpy()], axis=1)


def _seconds(minutes: float | None) -> float | None:
    return None if minutes is None else 60 * minutes


def _set_aside(run_dir: Path) -> None:
    """A new run in a folder that holds an earlier one: move that one to ``<folder>.prev<k>`` and say so."""
    from .learning.runner import set_aside_previous_run

    moved = set_aside_previous_run(run_dir)
    if moved is not None:
        print(f"{run_dir} held an earlier run: moved it to {moved} (--resume continues a run instead)")


def _slug(text: str) -> str:
    keep = "".join(c if c.isalnum() else "_" for c in text.lower()).strip("_")
    return "_".join(w for w in keep.split("_") if w)[:60] or "text"


_HLC_ARGS = ("w_text", "w_latent", "alive_bonus", "manifold_temperature", "llc_action_std", "seed")  # train-text options that set HLCConfig fields


def _cmd_train_text(args) -> None:
    import torch

    from .learning.train_text import (build_text_env, choose_initial_latent, default_projection_warmup,
                                      evaluate_text_policy, make_hlc_train_cfg, train_text)
    from .overrides import apply_overrides

    original = args.text
    run_dir = Path(args.run_dir or f"runs/text/{_slug(original)}")
    if args.resume:
        _take_run_settings(args, run_dir)
    else:
        _set_aside(run_dir)
    torch.manual_seed(args.seed)  # the networks' init and the policy's noise; the starts stay the env's
    if args.enhance:
        from .rewards.text_enhancement import enhance_instructions

        e = enhance_instructions([args.text])[0]
        if not e.kept:
            raise SystemExit(f"--enhance: {args.text!r} was filtered out ({e.reason}); train it without --enhance")
        print(f"enhanced {args.text!r} -> {e.text!r} (pose score {e.score:.2f})")
        args.text = e.text
    env, renderer, scorer_name, llc_path = build_text_env(
        args.text, llc=args.llc, scorer_kind=args.scorer, clip_checkpoint=args.clip_checkpoint, reward=args.reward,
        early_termination=not args.no_early_termination, num_envs=args.num_envs, device=args.device, start=args.start,
        hlc={k: getattr(args, k) for k in _HLC_ARGS}, scene=args.scene, fall_head_height=args.fall_head_height,
        compile_scorer=args.compile_scorer)
    run_dir.mkdir(parents=True, exist_ok=True)
    train_cfg = make_hlc_train_cfg()
    overrides = apply_overrides(train_cfg, args.set or [])
    run_cfg = {"text": env.text, "llc": _llc_record(llc_path), "scorer": args.scorer, "clip_checkpoint": args.clip_checkpoint,
               "reward": args.reward, "early_termination": not args.no_early_termination, "projection": args.projection,
               "overrides": overrides, "start": args.start, **{k: getattr(env.cfg_hlc, k) for k in _HLC_ARGS},
               "original_text": original, "scene": env.scene_object.scene.to_dict() if env.scene_object else None,
               "init": args.init, "screen_steps": args.screen_steps, "screen_starts": args.screen_starts,
               "select_every": args.select_every, "num_envs": env.num_envs,
               "fall_head_height": args.fall_head_height,
               **_scorer_reading(env.scorer, env.text)}
    if not args.resume:  # a resumed run keeps the record of how it began
        write_json_atomic(run_cfg, run_dir / "text_run.json")
    print(f"train-text {env.text!r}: {env.num_envs} worlds on {env.device}, scorer: {scorer_name}, LLC: {llc_path}")
    if not args.scene:
        from .scene import load_scene, scene_named_by

        if named := scene_named_by(env.text):
            print(f"note: the text names a {load_scene(named).noun}, but this run has no scene, so there is none to act on; "
                  f"add SCENE={named} (--scene {named}) for one beside the humanoid")
    _print_scorer_reading(run_cfg)
    budget = _seconds(args.max_minutes)
    init_latent, screening = (None, None)  # resumed: the weights are loaded
    if not args.resume:
        init_latent, screening = choose_initial_latent(env, args.init, args.screen_steps, args.screen_starts)
    if screening is not None:
        if budget is not None:  # --max-minutes covers the screening too
            budget = max(1.0, budget - screening["seconds"])
        write_json_atomic(screening, run_dir / "latent_screening.json")
        print(f"the HLC starts at the latent of {screening['best_clip']} (screening score {screening['best_score']}, "
              f"{screening['starts_per_clip']} start(s) per clip): {run_dir / 'latent_screening.json'}")
    warmup = (args.projection_warmup or default_projection_warmup(args.iterations)) if args.projection else None
    runner = train_text(env, train_cfg, run_dir, iterations=args.iterations, projection_warmup=warmup,
                        projection_check_every=args.projection_check_every,
                        projection_refit_every=args.projection_refit_every,
                        max_seconds=budget, init_latent=init_latent, select_every=args.select_every, resume=args.resume,
                        verbose=args.verbose)
    if runner.selection is not None:
        sel = runner.selection.as_dict()
        print(f"kept the policy after {sel['kept_iteration']} iterations: score {sel['kept_score_falls_as_zero']} (steps "
              f"after a fall as 0) on the selection starts, against {sel['history'][-1]['score_falls_as_zero']} after "
              f"the last: {run_dir / 'selection.json'}, model_best.pt")
    scores = evaluate_text_policy(runner, run_dir, scorer_name=scorer_name, renderer=renderer, original_text=original)
    print(json.dumps(scores, indent=2))
    _print_down_warning(scores)
    upright = ", best_upright_episode.gif (the best world that stayed up)" if "best_upright_world" in scores else ""
    print(f"outputs in {run_dir}: best_episode.gif{upright}, curves.png, scores.json, states.npz, model_*.pt, TensorBoard logs")


def _print_down_warning(scores: dict) -> None:
    """Say it in words when most evaluation worlds ended on the ground: the scores alone do not show it."""
    if scores.get("down_rate", 0.0) >= 0.5:
        print(f"note: {scores['down_rate']:.0%} of the {scores['num_worlds']} evaluation worlds ended on the ground (fell, "
              f"or lay with the head under {scores['down_head_height']} m over the last second); with the shipped LLC "
              f"most episodes do (README, 'Low-level controller')")


_RUN_DEFAULTS = {"start": "rest", "init": "spread", "select_every": 0, "manifold_temperature": 0.0, "alive_bonus": 0.0,
                 "projection": False, "overrides": [], "scene": None, "clip_checkpoint": None, "fall_head_height": 0.15}
"""What a train-text run did about an option recorded in text_run.json only later (runs from before it)."""
_RUN_REQUIRED = ("text", "llc", "scorer", "reward", "early_termination")


def _read_text_run(run_dir: Path, why: str) -> dict:
    """A train-text run's settings (``text_run.json``), with :data:`_RUN_DEFAULTS` for options older runs did not
    record: what ``--resume`` continues with and what ``eval-text`` re-scores with. Errors name the file."""
    path = run_dir / "text_run.json"
    if not path.is_file():
        raise FileNotFoundError(f"{why}: {path} not found: {run_dir} holds no train-text run")
    try:
        cfg = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{why}: {path} is not valid JSON ({e})") from None
    missing = [k for k in _RUN_REQUIRED if k not in cfg] if isinstance(cfg, dict) else list(_RUN_REQUIRED)
    if missing:
        raise ValueError(f"{why}: {path} lacks {missing}: not a train-text run record")
    return {**_RUN_DEFAULTS, **cfg}


def _llc_record(path: Path) -> str:
    """How text_run.json names the LLC: relative to the checkout when it lies inside it (``models/llc_default.pt``),
    so that the run still finds it from another checkout (a run trained on a GPU machine, re-scored here)."""
    from .paths import REPO_ROOT

    path = path.resolve()
    return path.relative_to(REPO_ROOT).as_posix() if path.is_relative_to(REPO_ROOT) else str(path)


def _llc_from_record(record: str | None) -> str | None:
    """The LLC path a run recorded (:func:`_llc_record`), for this checkout; an absolute path that is gone and ends
    in the shipped LLC's path (recorded by an earlier version) becomes this checkout's shipped LLC."""
    from .learning.train_text import DEFAULT_LLC
    from .paths import REPO_ROOT

    if not record:
        return record
    path = Path(record)
    if not path.is_absolute():
        return str(REPO_ROOT / path)
    if not path.exists() and path.as_posix().endswith("/" + DEFAULT_LLC):
        return str(REPO_ROOT / DEFAULT_LLC)
    return record


def _take_run_settings(args, run_dir: Path) -> None:
    """``train-text --resume``: the run's own settings from its ``text_run.json`` replace the command's (all but
    --iterations, --max-minutes, --device and --num-envs), so the checkpoint continues with what it was trained on."""
    cfg = _read_text_run(run_dir, "--resume")
    began = cfg.get("original_text", cfg["text"])
    if began != args.text:
        raise ValueError(f"--resume: {run_dir} is a run of {began!r}, not {args.text!r} (--run-dir names another run)")
    args.text, args.enhance = cfg["text"], False  # an --enhance run resumes on its rewrite
    for key in ("llc", "scorer", "clip_checkpoint", "reward", "projection", "start", "init", "select_every",
                "fall_head_height", *_HLC_ARGS):  # fmt: skip
        setattr(args, key, cfg.get(key, getattr(args, key)))  # HLC weights a run did not record: the defaults
    args.llc = _llc_from_record(args.llc)
    args.no_early_termination = not cfg["early_termination"]
    args.set, args.scene = cfg["overrides"], _run_scene(cfg)
    args.num_envs = args.num_envs or cfg.get("num_envs")
    print(f"resuming {run_dir} with its own settings ({run_dir / 'text_run.json'})")


def _scorer_reading(scorer, text: str) -> dict:
    """What the offline scorer takes the text to ask for: its top posecodes and how well the text is
    grounded in its vocabulary (nothing for CLIP, which reads any text)."""
    if not hasattr(scorer, "grounding"):
        return {}
    return {"scorer_reading": [[p, round(w, 3)] for p, w in scorer.phrase_relevance(text, top=4)],
            "scorer_grounding": round(scorer.grounding(text), 3)}


def _print_scorer_reading(run_cfg: dict) -> None:
    from .rewards.offline_scorer import GROUNDING_MIN

    if "scorer_reading" not in run_cfg:
        return
    print("the offline scorer reads it as: " + "; ".join(f"{p} ({w:.2f})" for p, w in run_cfg["scorer_reading"]))
    if run_cfg["scorer_grounding"] < GROUNDING_MIN:
        print(f"warning: {run_cfg['text']!r} names no pose, body part or activity the offline scorer knows (closest "
              f"cosine {run_cfg['scorer_grounding']:.2f} < {GROUNDING_MIN}): its reward will be close to noise; "
              "describe the pose, or give CLIP weights (--clip-checkpoint)")


def _cmd_enhance_text(args) -> None:
    from .rewards.text_enhancement import enhance_instructions

    texts = list(args.texts)
    if args.file:
        path = Path(args.file)
        if not path.is_file():
            raise SystemExit(f"enhance-text: {path} does not exist")
        texts += [line.strip() for line in path.read_text().splitlines() if line.strip() and not line.lstrip().startswith("#")]
    if not texts:
        raise SystemExit("enhance-text: give instructions or --file")
    results = enhance_instructions(texts)
    for i, e in enumerate(results):
        status = "kept" if e.kept else f"dropped: {e.reason}"
        print(f"{i:3d}  {e.score:.2f}  {e.original!r} -> {e.text!r}  ({status})")
    if args.out:
        write_json_atomic({"results": [e.as_dict() for e in results]}, args.out)


def _add_start_arg(p) -> None:
    """``--start`` of the HLC commands (the choices are ``train_text.START_MODES``, not imported here to keep
    ``--help`` free of torch)."""
    p.add_argument("--start", default="reference", choices=("reference", "rest"),
                   help="episode start: a motion frame at the origin (the LLC's training starts) or the rest pose")


def _add_compile_arg(p) -> None:
    """``--compile-scorer`` of train-text and bench-text."""
    p.add_argument("--compile-scorer", action="store_true",
                   help="run the scorer through torch.compile (the offline scorer, or CLIP's image path): fewer, "
                        "fused kernels per step (compiles on the first step; results match the eager path to rounding)")


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (``--screen-steps 0`` is refused by name, not deep in the screening)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _add_init_arg(p) -> None:
    """``--init``, ``--screen-steps`` and ``--screen-starts`` of train-text and bench-text (the choices are
    ``train_text.INIT_MODES``)."""
    p.add_argument("--init", default="best-clip", choices=("best-clip", "spread"),
                   help="where the HLC's mean latent starts: at the clip latent that a screening of every "
                        "clip scores highest for the text (default), or near 0, so the first latents spread over "
                        "the sphere (the paper's / ASE's start)")
    p.add_argument("--screen-steps", type=_positive_int, default=20,
                   help="HLC steps each clip latent is held for in the best-clip screening (default 20, 3.3 s; "
                        "60 is a whole 300-step episode, the measure the scores use)")
    p.add_argument("--screen-starts", type=_positive_int, default=1,
                   help="least number of starts each clip latent is screened from (default 1; more when the worlds "
                        "hold more: 1024 GPU worlds give 11 for the 93 clips; 16 CPU worlds give 1 unless this is raised)")


def _add_fall_arg(p) -> None:
    """``--fall-head-height`` of train-text, text-baselines and train-llc (0.15: ``anyskill.envs.FALL_HEAD_HEIGHT``,
    spelt out so the command line stays free of torch and Warp until a command runs)."""
    p.add_argument("--fall-head-height", type=float, default=0.15,
                   help="[m] a world whose head is lower has fallen and is reset (0.15: the paper's rule; 0.5, "
                        "anyskill.envs.DOWN_HEAD_HEIGHT, also resets one lying on its side)")


def _add_scene_arg(p) -> None:
    p.add_argument("--scene", default=None,
                   help="an interaction scene: ball, door, chair, pillar (assets_usd/scenes/) or a scene USD file")


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, not {text}")
    return value


def _add_llc_action_std_arg(p) -> None:
    p.add_argument("--llc-action-std", type=_non_negative, default=None,
                   help="noise on the LLC's mean actions [rad], as its training sampled them (0.055, or 0.02 for the shipped LLC's last fine-tune; default 0: the mean)")


def _cmd_text_baselines(args) -> None:
    from .learning.train_text import build_text_env, text_baselines

    env, _, scorer_name, llc_path = build_text_env(
        args.text, llc=args.llc, scorer_kind=args.scorer, clip_checkpoint=args.clip_checkpoint, reward="cosine",
        early_termination=True, num_envs=args.num_envs, device=args.device, start=args.start, scene=args.scene,
        fall_head_height=args.fall_head_height, hlc={"llc_action_std": args.llc_action_std})
    result = {"text": env.text, "scorer": scorer_name, "llc": str(llc_path), "scene": args.scene,
              "fall_head_height": args.fall_head_height, "llc_action_std": env.cfg_hlc.llc_action_std, **text_baselines(env)}
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(result, args.out)


def _run_scene(cfg: dict) -> str | None:
    """The scene a train-text run used: its file if still there, else the shipped scene of that name."""
    scene = cfg.get("scene") or {}
    if not scene:
        return None
    return scene["path"] if Path(scene["path"]).is_file() else scene["name"]


def _cmd_eval_text(args) -> None:
    from .learning import AtomicRunner, latest_checkpoint
    from .learning.train_text import build_text_env, evaluate_text_policy, make_hlc_train_cfg
    from .overrides import apply_overrides

    run_dir = Path(args.run)
    cfg = _read_text_run(run_dir, "eval-text")
    ckpt = Path(args.checkpoint) if args.checkpoint else (
        run_dir / "model_best.pt" if (run_dir / "model_best.pt").is_file() else latest_checkpoint(run_dir))
    if ckpt is None:
        raise FileNotFoundError(f"no model_*.pt in {run_dir}")
    env, renderer, scorer_name, _ = build_text_env(
        args.text or cfg["text"], llc=args.llc or _llc_from_record(cfg["llc"]), scorer_kind=args.scorer or cfg["scorer"],
        clip_checkpoint=args.clip_checkpoint or cfg["clip_checkpoint"], reward=cfg["reward"],
        early_termination=cfg["early_termination"], num_envs=args.num_envs or cfg.get("num_envs"), device=args.device,
        start=cfg["start"], hlc={k: cfg[k] for k in _HLC_ARGS if k in cfg}, scene=_run_scene(cfg),
        fall_head_height=cfg["fall_head_height"])
    train_cfg = make_hlc_train_cfg()
    apply_overrides(train_cfg, cfg["overrides"] or [])  # the run's --set, so its checkpoint fits
    runner = AtomicRunner(env, train_cfg, log_dir=None, device=env.device)
    runner.load(str(ckpt), map_location=env.device)
    out = Path(args.out or run_dir / "eval")
    scores = evaluate_text_policy(runner, out, scorer_name=scorer_name, renderer=renderer)
    print(json.dumps(scores, indent=2))
    _print_down_warning(scores)
    print(f"re-scored {ckpt} into {out}")


def _cmd_bench_render(args) -> None:
    from .bench import bench_render_suite

    worlds = args.worlds or ([256, 1024, 4096] if _has_cuda(args.device) else [4])
    result = bench_render_suite(worlds, size=args.size, repeats=args.repeats, warmup=args.warmup, device=args.device,
                                clip_model=None if args.no_clip else args.clip_model, newton_camera=not args.no_newton,
                                compile_clip=args.compile_clip)
    print(json.dumps(result, indent=2))
    if args.out:
        write_json_atomic(result, args.out)


def _cmd_bench_text(args) -> None:
    from .bench import bench_text

    results = []
    for projection in ((False, True) if args.compare_projection else (args.projection,)):
        warmup = args.projection_warmup
        if projection and warmup is None and results and args.max_minutes is not None:
            warmup = max(1, results[0]["iterations"] // 5)  # a fifth of what the same budget ran without it
        results.append(bench_text(args.text, llc=args.llc, scorer=args.scorer, clip_checkpoint=args.clip_checkpoint,
                                  num_envs=args.num_envs, iterations=args.iterations,
                                  max_seconds=_seconds(args.max_minutes), projection=projection,
                                  projection_warmup=warmup, device=args.device, init=args.init, screen_steps=args.screen_steps,
                                  screen_starts=args.screen_starts,
                                  compile_scorer=args.compile_scorer))
        print(json.dumps(results[-1]), flush=True)
    out = {"benchmark": "text", "results": results}
    if len(results) == 2:  # the paper's speed-up: training on the MLP against training on the real scorer
        plain, proj = results
        out["projection_speedup_steps_per_s"] = round(proj["projection_phase"]["hlc_steps_per_s"]
                                                      / plain["hlc_steps_per_s"], 2)
        out["projection_speedup_whole_run"] = round(proj["hlc_steps_per_s"] / plain["hlc_steps_per_s"], 2)
    print(json.dumps(out, indent=2))
    if args.out:
        write_json_atomic(out, args.out)


def _cmd_bench_llc(args) -> None:
    from .bench import bench_llc
    from .motion import MotionLib
    from .sim import resolve_device
    from .tasks.llc_calm import make_config

    device = resolve_device(args.device)
    results = []
    for n in args.num_envs or ([4096, 16384] if device.startswith("cuda") else [16]):
        env_cfg, latent_cfg, train_cfg = make_config(num_envs=n, device=device)
        result = bench_llc(env_cfg, latent_cfg, train_cfg, motion_lib=MotionLib(device=device), iterations=args.iterations, warmup=args.warmup)
        print(json.dumps(result), flush=True)
        results.append(result)
    out = {"benchmark": "llc", "results": results}
    print(json.dumps(out, indent=2))
    if args.out:
        write_json_atomic(out, args.out)


def _cmd_eval_llc(args) -> None:
    from .learning.evaluate_llc import evaluate_llc
    from .sim import resolve_device

    device = resolve_device(args.device)
    ckpt = Path(args.checkpoint)
    num_envs = args.num_envs or (256 if device.startswith("cuda") else 8)
    if ckpt.is_file() and _is_exported_llc(ckpt):  # a shipped / exported LLC
        from .learning.evaluate_llc import frozen_llc_runner
        from .motion import MotionLib
        from .tasks.llc_calm import make_config

        env_cfg, latent_cfg, _ = make_config(num_envs=num_envs, device=device)
        from .learning.frozen_llc import FrozenLLC

        options = FrozenLLC(ckpt, device="cpu").motion_options  # measured on the clips as it learned them
        runner = frozen_llc_runner(ckpt, env_cfg, latent_cfg, MotionLib(device=device, **options))
        run_dir = Path(args.run_dir) if args.run_dir else None
    else:
        runner = _llc_runner_from_checkpoint(ckpt, device, num_envs)
        run_dir = ckpt.parent
    out = Path(args.out or ckpt.parent / "eval")
    metrics = evaluate_llc(runner, out, episode_seconds=args.episode_seconds, fidelity_seconds=args.fidelity_seconds,
                           run_dir=run_dir, action_std=args.action_std)
    # the summary only: the per-clip and per-episode lists stay in eval.json
    print(json.dumps({k: v for k, v in metrics.items() if not isinstance(v, list)}, indent=2))
    up = [c["clip"] for c in metrics["per_clip"] if not c["ended_down"]]
    print(f"{len(up)} of {metrics['num_clips']} clips stay up through their own {args.fidelity_seconds:g} s rollout"
          + (f": {', '.join(n.removesuffix('.npz') for n in up[:8])}{' ...' if len(up) > 8 else ''}" if up else "")
          + " (per clip: eval.json's per_clip)")
    print(f"wrote {out}/eval.json, {out}/llc_grid.gif" + (f", {out}/curves.png" if (out / "curves.png").exists() else ""))


def _is_exported_llc(path: Path) -> bool:
    import torch

    from .learning.frozen_llc import FORMAT

    try:
        blob = torch.load(path, map_location="cpu", weights_only=True, mmap=True)  # tensors stay on disk
    except Exception:  # a training checkpoint (pickled objects) or not a torch file
        return False
    return isinstance(blob, dict) and blob.get("format") == FORMAT


def _llc_runner_from_checkpoint(ckpt: Path, device: str, num_envs: int):
    from .learning.evaluate_llc import load_llc_runner
    from .motion import MotionLib
    from .tasks.llc_calm import make_config

    env_cfg, latent_cfg, train_cfg = make_config(num_envs=num_envs, device=device)
    saved = ckpt.parent / "config.json"
    options = {}
    if saved.is_file():  # the run's own network and latent settings, and its clips' lift
        cfg = json.loads(saved.read_text())
        latent_cfg, train_cfg = cfg["latent"], cfg["train"]
        options = _run_motion_options(cfg)
    return load_llc_runner(ckpt, env_cfg, latent_cfg, train_cfg, MotionLib(device=device, **options))


def _run_motion_options(cfg: dict) -> dict:
    """The MotionLib options a train-llc run's config.json records (runs from before them: no lift, the
    data's velocities: the clips as they came)."""
    motion = cfg.get("motion", {})
    return {"ground_clearance": float(motion.get("ground_clearance", 0.0)), "root_velocity": motion.get("root_velocity", "data")}


def _cmd_slim_llc(args) -> None:
    from .learning.runner import slim_checkpoint

    try:
        out = slim_checkpoint(args.checkpoint, args.out)
    except (FileNotFoundError, ValueError) as e:
        raise SystemExit(f"slim-llc: {e}") from None
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB); put it in a run folder beside that run's config.json "
          "and continue with train-llc --run-dir FOLDER --resume")


def _cmd_export_llc(args) -> None:
    from .learning.frozen_llc import export_llc
    from .sim import resolve_device

    runner = _llc_runner_from_checkpoint(Path(args.checkpoint), resolve_device(args.device), 2)
    out = export_llc(runner, args.out)
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)")


def _resumed_run_config(path: Path) -> dict | None:
    """A train-llc run's config.json, or None where the run has none."""
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise SystemExit(f"train-llc --resume: {path}: not JSON ({e})") from None


def _llc_fall_head_height(given: float | None, resumed: dict | None, where: Path | None = None) -> float:
    """train-llc's fall rule: ``given``, else the resumed run's own (``resumed``: its config.json, read from
    ``where``), else 0.5 m (``anyskill.envs.DOWN_HEAD_HEIGHT``: under the paper's 0.15 m the shipped LLC learned
    to lie on its side)."""
    recorded = None
    if resumed is not None:
        try:
            recorded = resumed["env"]["min_body_height"]["head"]
        except (KeyError, TypeError) as e:
            raise SystemExit(f"train-llc --resume: {where}: no env.min_body_height.head ({e!r})") from None
    if given is None:
        return 0.5 if recorded is None else float(recorded)
    if recorded is not None and given != recorded:
        print(f"note: --fall-head-height {given:g} replaces the {recorded:g} m this run was trained with")
    return given


def _llc_fall_rule_armed(given: str | None, resumed: dict | None) -> bool:
    """train-llc's ``--fall-rule``: ``armed`` (a body's height counts once it has been above it in the episode)
    or ``always``; not given, the resumed run's own (runs before session 34 recorded none: ``always``)."""
    recorded = None if resumed is None else bool((resumed.get("env") or {}).get("fall_rule_armed", False))
    if given is None:
        return bool(recorded)
    if recorded is not None and (given == "armed") != recorded:
        print(f"note: --fall-rule {given} replaces the {'armed' if recorded else 'always'} rule this run was trained with")
    return given == "armed"


def _llc_recorded_algorithm(train_cfg: dict, resumed: dict | None) -> None:
    """A resumed run goes on with its own algorithm settings: each key of ``train_cfg["algorithm"]`` that the run's
    config.json recorded takes the recorded value (a default changed since, such as session 35's minibatches and D
    updates, does not change a run in progress); keys added since keep their defaults. ``--set`` applies after."""
    recorded = ((resumed or {}).get("train") or {}).get("algorithm") or {}
    algorithm = train_cfg["algorithm"]
    for key, value in recorded.items():
        if key in algorithm:
            algorithm[key] = value


def _llc_motion_options(root_velocity: str | None, resumed: dict | None, where: Path | None = None) -> dict:
    """train-llc's MotionLib options: a resumed run (``resumed``: its config.json, read from ``where``) goes on
    with its own clips, and a ``--root-velocity`` other than its own is refused; a new run lifts the clips (the
    default) and takes ``root_velocity`` (default ``data``)."""
    if resumed is None:
        return {"root_velocity": root_velocity or "data"}
    options = _run_motion_options(resumed)
    if root_velocity and root_velocity != options["root_velocity"]:
        raise SystemExit(f"train-llc --resume: {where} trained on root_velocity={options['root_velocity']!r}, "
                         f"not --root-velocity {root_velocity}")
    return options


def _llc_num_envs(given: int | None, device: str, resumed: dict | None, where: Path | None = None) -> int:
    """train-llc's world count: ``given``, else the resumed run's own (``resumed``: its config.json, read from
    ``where``) where it ran on the same kind of device (a GPU run resumed on the CPU takes the CPU's default),
    else 16,384 on a GPU (4096 until session 35; smaller GPUs: --num-envs 4096) and 16 on the CPU."""
    default = 16384 if device.startswith("cuda") else 16
    recorded = None
    if resumed is not None:
        try:
            sim = resumed["env"]["sim"]
            recorded, recorded_device = int(sim["num_worlds"]), str(sim["device"] or "")
        except (KeyError, TypeError, ValueError) as e:
            raise SystemExit(f"train-llc --resume: {where}: no env.sim.num_worlds / env.sim.device ({e!r})") from None
        if recorded_device.startswith("cuda") != device.startswith("cuda"):
            recorded = None  # another kind of device: its count says nothing about this one
    if given is None:
        return default if recorded is None else recorded
    if recorded is not None and given != recorded:
        print(f"note: --num-envs {given} replaces the {recorded} worlds this run was trained with")
    return given


def _cmd_train_llc(args) -> None:
    from .learning import train_llc
    from .motion import MotionLib
    from .sim import resolve_device
    from .overrides import apply_overrides
    from .tasks.llc_calm import make_config

    if args.init_from and not args.resume and not Path(args.init_from).is_file():  # before an earlier run is moved aside
        raise SystemExit(f"train-llc: --init-from {args.init_from}: no such file (an exported LLC, e.g. models/llc_default.pt)")
    device = resolve_device(args.device)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:  # torchrun: one process per GPU, each with its own worlds
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
    run_dir = Path(args.run_dir)
    saved = run_dir / "config.json"
    resumed = _resumed_run_config(saved) if args.resume else None  # the run's own settings, read once
    num_envs = _llc_num_envs(args.num_envs, device, resumed, saved)
    fall = _llc_fall_head_height(args.fall_head_height, resumed, saved)
    env_cfg, latent_cfg, train_cfg = make_config(num_envs=num_envs, device=device, seed=args.seed, fall_head_height=fall,
                                                 fall_rule_armed=_llc_fall_rule_armed(args.fall_rule, resumed))
    if args.save_interval:
        train_cfg["save_interval"] = args.save_interval
    if not args.resume:
        _set_aside(run_dir)
    overrides = args.set
    if resumed is not None and overrides is None:  # a resumed run keeps its --set
        overrides = resumed.get("train", {}).get("overrides")
    _llc_recorded_algorithm(train_cfg, resumed)
    train_cfg["overrides"] = apply_overrides(train_cfg, overrides or [])
    motion_lib = MotionLib(device=device, **_llc_motion_options(args.root_velocity, resumed, saved))
    runner = train_llc(env_cfg, latent_cfg, train_cfg, run_dir, iterations=args.iterations, motion_lib=motion_lib,
                       resume=args.resume, max_seconds=_seconds(args.max_minutes), init_from=args.init_from)
    print(f"checkpoints and TensorBoard logs in {run_dir} (last iteration {runner.current_learning_iteration})")


def _cmd_render_motion(args) -> None:
    import imageio.v2 as imageio

    from .motion import MotionLib
    from .render import CameraConfig, ShadingConfig, render_motion
    from .sim import resolve_device

    device = resolve_device(args.device)
    lib = MotionLib(clips=[_clip_file(args.clip)])
    frames = lib.clip_frames(0)
    if args.frames:
        frames = type(frames)(**{k: v[: args.frames] if v is not None else None for k, v in frames.__dict__.items()})
    camera = CameraConfig(width=args.size, height=args.size, offset=tuple(args.offset), follow=not args.fixed_eye)
    images = render_motion(frames, camera=camera, shading=ShadingConfig(supersample=args.supersample),
                           batch_size=args.batch, device=device)  # fmt: skip
    out = Path(args.out or f"runs/motions/{Path(args.clip).stem}_render.gif")
    out.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out, list(images.numpy()), duration=1000.0 / float(lib.fps[0]), loop=0)
    print(f"wrote {out} ({images.shape[0]} frames, {args.batch} worlds per batch, {device})")


def _quiet_warp() -> None:
    """Warp logs every module it loads (dozens of lines per run); keep its warnings and say once when the
    kernel cache is cold, since the first run then compiles for minutes in silence. ANYSKILL_WARP_VERBOSE=1
    keeps Warp's own log."""
    import warp as wp

    if os.environ.get("ANYSKILL_WARP_VERBOSE", "") not in ("", "0"):
        return
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    cache = Path(wp.config.kernel_cache_dir or "")
    if wp.config.cache_kernels and (not cache.is_dir() or not any(cache.iterdir())):
        print(f"first run: Warp compiles its kernels (1-4 minutes, once; cached in {cache})", flush=True)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="anyskill", description="open-vocabulary physical skills for simulated humanoids")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("bench-sim", help="env vs bare-solver control-steps/s as JSON")
    p.add_argument("--worlds", type=int, nargs="*", help="world counts (default: 1024 4096 16384 on GPU, 16 on CPU)")
    p.add_argument("--blocks", type=int, default=10, help="timed blocks (env and bare solver from the same snapshot)")
    p.add_argument("--block-steps", type=int, default=20, help="control steps per block")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--device", default=None, help="cpu or cuda:0 (default: cuda if present)")
    p.add_argument("--reference-reset", action="store_true", help="reset from motion frames instead of the rest pose")
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_bench_sim)

    p = sub.add_parser("bench-pd", help="explicit PD torques vs the implicit PD drive: peak speeds and divergences")
    p.add_argument("--worlds", type=int, default=4)
    p.add_argument("--steps", type=int, default=90)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_bench_pd)

    p = sub.add_parser("train-text", help="train a high-level policy for one instruction on the frozen LLC")
    p.add_argument("text", help='the instruction, e.g. "raise both arms"')
    p.add_argument("--llc", default=None, help="exported LLC (default: models/llc_default.pt)")
    p.add_argument("--scorer", default="auto", choices=("auto", "clip", "offline"),
                   help="auto: CLIP if its weights are at hand, else the offline scorer")
    p.add_argument("--verbose", action="store_true",
                   help="also print rsl-rl's per-iteration block (left out beside the progress bar; TensorBoard has it)")
    p.add_argument("--clip-checkpoint", default=None, help="a local open_clip ViT-B-32 checkpoint file")
    p.add_argument("--reward", default="cosine", choices=("cosine", "projection", "clip_s", "avgpool", "velocity_bonus", "ground_prior"))
    p.add_argument("--no-early-termination", action="store_true", help="the ablation: no similarity-drop resets")
    p.add_argument("--enhance", action="store_true",
                   help="reward the text's rewrite into pose phrases (see enhance-text) instead of the text itself")
    p.add_argument("--w-text", type=float, default=None, help="weight of the text-similarity reward (default 1.0)")
    p.add_argument("--w-latent", type=float, default=None, help="weight of the latent prior exp(-4||z - z_hat||) (default 0.1)")
    p.add_argument("--alive-bonus", type=float, default=None,
                   help="reward per HLC step a world stays up (default: see HLCConfig.alive_bonus)")
    p.add_argument("--manifold-temperature", type=float, default=None,
                   help="the LLC gets a soft nearest latent of its set, softmax(z.L/T) (0: z itself, as the paper)")
    _add_llc_action_std_arg(p)
    p.add_argument("--seed", type=int, default=0, help="seeds torch and the HLC env (the episode starts do not change)")
    _add_start_arg(p)
    _add_fall_arg(p)
    _add_scene_arg(p)
    p.add_argument("--projection", action="store_true", help="after a warm-up with the real scorer, train on the state-projection MLP")
    _add_compile_arg(p)
    p.add_argument("--projection-warmup", type=int, default=None, help="iterations with the real scorer (default: 1/5)")
    p.add_argument("--projection-check-every", type=int, default=10, help="real-scorer drift check every k steps (0: never)")
    p.add_argument("--projection-refit-every", type=int, default=10,
                   help="refit the projection every k iterations on the drift checks' real features (0: never)")
    _add_init_arg(p)
    p.add_argument("--num-envs", type=int, default=None, help="worlds (default: 1024 on GPU, 16 on CPU)")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--max-minutes", type=float, default=None, help="end training after this wall time (checkpoint kept)")
    p.add_argument("--select-every", type=int, default=25,
                   help="score the policy on other starts than the evaluation's at the start, every k iterations "
                        "and at the end, and keep the best (model_best.pt, selection.json); 0 keeps the last")
    p.add_argument("--run-dir", default=None, help="default: runs/text/<instruction>; an earlier run there is moved to "
                                                    "<run-dir>.prev<k> unless --resume")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run-dir from its newest model_*.pt with its own settings (text_run.json), "
                        "up to --iterations in all")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=None,
                   help="override a key of the HLC's rsl-rl config, e.g. --set actor.distribution_cfg.init_std=0.1")
    p.add_argument("--device", default=None)
    p.set_defaults(func=_cmd_train_text)

    p = sub.add_parser("enhance-text", help="filter, de-duplicate, score and rewrite instructions into short pose descriptions")
    p.add_argument("texts", nargs="*", help="instructions (or --file)")
    p.add_argument("--file", default=None, help="a text file, one instruction per line ('#' lines skipped)")
    p.add_argument("--out", default=None, help="also write the results as JSON here")
    p.set_defaults(func=_cmd_enhance_text)

    p = sub.add_parser("eval-text", help="re-score a train-text run (the policy it kept) into RUN/eval")
    p.add_argument("run", help="the run folder train-text wrote")
    p.add_argument("--checkpoint", default=None, help="a model_*.pt (default: RUN's model_best.pt, else the newest)")
    p.add_argument("--scorer", default=None, choices=("auto", "clip", "offline"), help="default: the run's")
    p.add_argument("--text", default=None, help="score against this instruction instead of the one the run was trained on")
    p.add_argument("--clip-checkpoint", default=None)
    p.add_argument("--llc", default=None, help="default: the run's (the exported LLC it was trained on)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="default: the run's (world w starts from the same state only with the same number of worlds)")
    p.add_argument("--device", default=None)
    p.add_argument("--out", default=None, help="default: RUN/eval")
    p.set_defaults(func=_cmd_eval_text)

    p = sub.add_parser("text-baselines", help="scores without an HLC: random latents, and the best single clip latent")
    p.add_argument("text")
    _add_start_arg(p)
    _add_fall_arg(p)
    _add_scene_arg(p)
    p.add_argument("--llc", default=None, help="exported LLC (default: models/llc_default.pt)")
    p.add_argument("--scorer", default="auto", choices=("auto", "clip", "offline"))
    p.add_argument("--clip-checkpoint", default=None)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--device", default=None)
    _add_llc_action_std_arg(p)
    p.add_argument("--out", default=None)
    p.set_defaults(func=_cmd_text_baselines)

    p = sub.add_parser("bench-text", help="one train-text run timed: steps/s and wall time to the similarity plateau, as JSON")
    p.add_argument("text", nargs="?", default="raise both arms")
    p.add_argument("--llc", default=None, help="exported LLC (default: models/llc_default.pt)")
    p.add_argument("--scorer", default="offline", choices=("auto", "clip", "offline", "clip-untrained"),
                   help="clip-untrained: ViT-B/32 with random weights, to time render + encode without weights")
    p.add_argument("--clip-checkpoint", default=None)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--projection", action="store_true", help="train on the state-projection MLP after a warm-up")
    p.add_argument("--compare-projection", action="store_true", help="run without and with the projection, same settings")
    p.add_argument("--projection-warmup", type=int, default=None,
                   help="iterations with the real scorer before the projection (default: a fifth of --iterations, or "
                        "with --compare-projection and --max-minutes a fifth of what the first run reached)")
    _add_compile_arg(p)
    _add_init_arg(p)
    p.add_argument("--device", default=None)
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.set_defaults(func=_cmd_bench_text)

    p = sub.add_parser("bench-render", help="images/s: our renderer vs Newton's SensorCamera, and render + CLIP encode")
    p.add_argument("--worlds", type=int, nargs="*", help="default: 256 1024 4096 on GPU, 4 on CPU")
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--device", default=None)
    p.add_argument("--clip-model", default="ViT-B-32")
    p.add_argument("--no-clip", action="store_true")
    p.add_argument("--no-newton", action="store_true")
    p.add_argument("--compile-clip", action="store_true",
                   help="also time the bf16 encoder through torch.compile (GPU; compiles once per world count)")
    p.add_argument("--out", default=None)
    p.set_defaults(func=_cmd_bench_render)

    p = sub.add_parser("bench-llc", help="CALM LLC training samples/s (everything included) as JSON")
    p.add_argument("--device", default=None)
    p.add_argument("--num-envs", type=int, nargs="*", help="default: 4096 16384 on GPU, 16 on CPU")
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--out", default=None)
    p.set_defaults(func=_cmd_bench_llc)

    p = sub.add_parser("train-llc", help="train the CALM low-level controller (rsl-rl PPO + encoder + discriminator)")
    p.add_argument("--device", default=None, help="cpu or cuda:0 (default: cuda if present)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="worlds (default: 16384 on GPU, 16 on CPU; a resumed run keeps its own on the same kind of device)")
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--run-dir", default="runs/llc")
    p.add_argument("--resume", action="store_true", help="continue from the newest model_*.pt in --run-dir")
    p.add_argument("--init-from", default=None, metavar="LLC",
                   help="start a new run from an exported LLC's policy and encoder (e.g. models/llc_default.pt; "
                        "critic and discriminator start fresh)")
    p.add_argument("--save-interval", type=int, default=None)
    p.add_argument("--max-minutes", type=float, default=None, help="stop cleanly (checkpoint + logs) after this wall time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fall-head-height", type=float, default=None,
                   help="[m] a world whose head is lower has fallen and is reset (default: 0.5, "
                        "anyskill.envs.DOWN_HEAD_HEIGHT, which also resets one lying on its side; 0.15 is the "
                        "rule the shipped LLC learned under, and it learned to lie down; a resumed run keeps its own)")
    p.add_argument("--fall-rule", choices=("always", "armed"), default=None,
                   help="'always' (the default): a body under its height is a fall from the episode's second step; "
                        "'armed': only once that body has been above its height in the episode, so a start from a "
                        "crawl frame (head under 0.5 m in 35%% of Low_Crawl's frames) is not ended at once; a resumed "
                        "run keeps its own")
    p.add_argument("--root-velocity", choices=("data", "differences", "step"), default=None,  # motion.ROOT_VELOCITIES
                   help="the clips' root velocities, which the discriminator sees beside the simulator's: the data's "
                        "(smoothed over ~2 frames; the default, as the shipped LLC learned), central differences "
                        "of the root's positions and rotations, or 'step': backward differences, with the simulator's "
                        "measured the same way (its displacement over the control step, not its instantaneous "
                        "velocity); recorded in the run and its export")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=None,
                   help="override a training config key, e.g. --set algorithm.learning_rate=1e-4 (repeatable; "
                        "a resumed run reuses its own)")
    p.set_defaults(func=_cmd_train_llc)

    p = sub.add_parser("eval-llc", help="fall rate, latent retrieval, a video grid and curves of an LLC checkpoint")
    p.add_argument("checkpoint", help="model_*.pt of a train-llc run (its config.json beside it is used), or an "
                                      "exported LLC such as models/llc_default.pt")
    p.add_argument("--run-dir", default=None, help="for an exported LLC: the training run whose logs to plot")
    p.add_argument("--device", default=None)
    p.add_argument("--num-envs", type=int, default=None, help="worlds (default: 256 on GPU, 8 on CPU)")
    p.add_argument("--episode-seconds", type=float, default=10.0)
    p.add_argument("--fidelity-seconds", type=float, default=4.0)
    p.add_argument("--action-std", type=_non_negative, default=0.0,
                   help="Gaussian noise on the mean actions (0: deterministic, as train-text drives the LLC; training: 0.055, the shipped LLC's last fine-tune 0.02)")
    p.add_argument("--out", default=None, help="output folder (default: <run>/eval)")
    p.set_defaults(func=_cmd_eval_llc)

    p = sub.add_parser("export-llc", help="write a train-llc checkpoint as a small frozen LLC file for inference")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="output .pt (policy, encoder, clip latents)")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_cmd_export_llc)

    p = sub.add_parser("slim-llc", help="a train-llc checkpoint without optimiser states, weights float16: to carry a run "
                                        "to another machine and --resume it there")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="output model_N.pt (keep the name: --resume takes the highest N)")
    p.set_defaults(func=_cmd_slim_llc)

    p = sub.add_parser("view-motion", help="render a motion clip (and optionally its PD tracking in Newton) to a GIF")
    p.add_argument("clip", help="clip name from motions/index.json, e.g. h_amp_humanoid_walk")
    p.add_argument("--out", default=None, help="GIF path (default: runs/motions/CLIP.gif)")
    p.add_argument("--sim", action="store_true", help="also simulate PD tracking of the clip from its first frame")
    p.set_defaults(func=_cmd_view_motion)

    p = sub.add_parser("render-motion", help="render a motion clip with the batched ray-casting renderer to a GIF")
    p.add_argument("clip", help="clip name from motions/index.json, e.g. h_amp_humanoid_walk")
    p.add_argument("--out", default=None, help="GIF path (default: runs/motions/CLIP_render.gif)")
    p.add_argument("--frames", type=int, default=None, help="render only the first N frames")
    p.add_argument("--batch", type=int, default=64, help="frames rendered at once, one simulator world each")
    p.add_argument("--size", type=int, default=224, help="image width and height [px]")
    p.add_argument("--supersample", type=int, default=2, help="rays per pixel along each axis")
    p.add_argument("--offset", type=float, nargs=3, default=[3.0, 0.0, 1.0], metavar=("X", "Y", "Z"),
                   help="eye position [m]: x, y relative to the pelvis, z above the ground")
    p.add_argument("--fixed-eye", action="store_true",
                   help="keep the eye at OFFSET from the world origin, only turning to the pelvis (clips that travel leave it)")
    p.add_argument("--device", default=None, help="cpu or cuda:0 (default: cuda if present)")
    p.set_defaults(func=_cmd_render_motion)

    args = parser.parse_args(argv)
    _quiet_warp()
    if getattr(args, "out", None) is None and args.command == "view-motion":
        args.out = f"runs/motions/{Path(args.clip).stem}{'_sim' if args.sim else ''}.gif"
    try:
        args.func(args)
    except KeyboardInterrupt:  # the trainers said what they saved
        raise SystemExit(130) from None
    except (FileNotFoundError, ValueError) as exc:  # bad input, missing data or weights: one line, no traceback
        print(f"anyskill {args.command}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except RuntimeError as exc:
        clip = sys.modules.get("anyskill.rewards.clip_scorer")  # loaded if CLIP was asked for
        if clip is None or not isinstance(exc, clip.ClipUnavailable):
            raise
        print(f"anyskill {args.command}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()

"""Measure a trained CALM low-level controller: falls, latent fidelity, pictures.

- **fall rate**: worlds started from random reference frames, each driven by one latent
  z = E(a random clip window) for a whole episode (default 10 s); the fraction that fell.
  ``down_rate`` adds the worlds that did not fall but lay on the ground (head under
  ``DOWN_HEAD_HEIGHT``, 0.5 m) over the episode's last second: the fall rule misses those.
  ``fall_rate_matched`` is the same with each world started at the first frame of the window
  its latent encodes, so that start state and command agree (how much of the first is asking
  for a crawl from a sprint);
- **latent fidelity**: for each clip, start at its first frame with z = E(its first window),
  run ``fidelity_seconds``, encode the produced motion with E, and rank the commanded clip among
  all clips by cosine similarity to their latents: top-1 / top-5 retrieval (chance 1/C, 5/C);
  ``per_clip`` lists each clip's rank and whether that rollout fell or ended down (which motions
  the LLC can do), ``fidelity_fall_rate`` / ``fidelity_down_rate`` their shares;
- **motion speed**: how fast the body points move (mean over the 15 bodies of their world-frame displacement over
  a third of a second, per second: motion, not the jitter of the PD targets),
  the LLC's against the clips': per clip, its fidelity rollout's over the clip's own over the same frames
  (``speed_ratio``; ``frozen_clips`` counts the rollouts that stood but moved at under half their clip's
  speed), and over the fall-rate episodes, the speed in their last 2 s (``late_speed``) beside the clips'
  mean (``clip_speed``). An LLC that stands still never falls: these catch it;
- ``action_std``: the rollouts use the policy's mean actions unless told to add noise (training samples
  actions with a fixed std, exp(-2.9) = 0.055 rad by default, 0.02 in the shipped LLC's last fine-tune:
  ``--action-std`` with that std measures the LLC as D saw it);
- **pictures**: a stick-figure GIF grid of up to 8 clips (reference grey, policy black) and a
  PNG of the training curves from the run's TensorBoard logs.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import torch
import torch.nn.functional as F

from ..atomic_io import write_json_atomic

__all__ = ["load_llc_runner", "frozen_llc_runner", "evaluate_llc"]

CURVE_TAGS = ["Train/mean_episode_length", "/style_reward", "/fall_rate", "Loss/disc", "Loss/acc_real", "Loss/acc_policy",
              "Loss/acc_mismatch", "Loss/acc_slow", "Loss/grad_penalty", "Loss/align", "Loss/uniform", "Loss/value", "Perf/total_fps",
              "Loss/start_weight_max_ratio", "Loss/start_fall_rate_max"]  # the last two: hard-start mining, when on


def load_llc_runner(checkpoint: str | Path, env_cfg, latent_cfg: dict, train_cfg: dict, motion_lib):
    """An ``AtomicRunner`` over a fresh env with the checkpoint's weights (no logging); a slim checkpoint
    (``slim-llc``) loads too, so a run carried back from a GPU session exports and evaluates as it is."""
    from ..envs import HumanoidEnv, LatentEnv
    from .runner import AtomicRunner

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"LLC checkpoint {checkpoint} does not exist")
    env = LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg)
    runner = AtomicRunner(env, train_cfg, log_dir=None, device=env.device)
    state = torch.load(checkpoint, map_location=env.device, weights_only=False)
    want = runner.alg.get_policy().state_dict()
    for key, value in state.get("actor_state_dict", {}).items():
        if key in want and want[key].shape != value.shape:
            raise ValueError(f"{checkpoint}: actor {key} has shape {tuple(value.shape)}, this env needs {tuple(want[key].shape)}")
    runner.load(str(checkpoint), map_location=env.device)
    runner.alg.eval_mode()
    return runner


def frozen_llc_runner(path: str | Path, env_cfg, latent_cfg: dict, motion_lib):
    """What ``evaluate_llc`` needs (env, encoder, motion features, inference policy) from an
    exported LLC file (``export-llc``), so a shipped LLC is measured without its training checkpoint."""
    from ..envs import HumanoidEnv, LatentEnv
    from .frozen_llc import FrozenLLC
    from .motion_features import MotionFeatures

    base = HumanoidEnv(env_cfg, motion_lib=motion_lib)
    frozen = FrozenLLC(path, device=base.device)
    frozen.check_env(base)
    if list(motion_lib.clip_names) != list(frozen.clip_names):
        raise ValueError(f"{path}: LLC was exported with {len(frozen.clip_names)} clips, the motion library has "
                         f"{len(motion_lib.clip_names)} (or another order)")
    env = LatentEnv(base, **dict(latent_cfg, latent_dim=frozen.latent_dim))
    alg = SimpleNamespace(motion=MotionFeatures(motion_lib, base, device=base.device), encoder=frozen.encoder)
    return SimpleNamespace(env=env, alg=alg, get_inference_policy=lambda device=None: frozen.policy)


def _fixed_latent_rollout(runner, latents: torch.Tensor, steps: int, start_state=None, action_std: float = 0.0):
    """Run the policy with ``latents`` held fixed; returns (features (steps, N, F), body_pos (steps, N, B, 3), fell (N,),
    ended_down (N,): fell, or the head under :data:`~anyskill.envs.DOWN_HEAD_HEIGHT` over the episode's last second,
    done_step (N,): the step it first fell or timed out in (``steps`` if never): its frames from there on belong
    to another episode). ``action_std`` > 0 adds Gaussian noise to the mean actions, as training samples them."""
    from ..envs.hlc_env import sample_llc_actions

    env, base = runner.env, runner.env.env
    policy = runner.get_inference_policy(device=env.device)
    noise = torch.Generator(device=env.device).manual_seed(1)
    n = env.num_envs
    if start_state is not None:
        base.reset_to(torch.arange(n, device=env.device), start_state)
    else:
        base.reset()
    env.latents.copy_(latents)
    env.latent_timer.fill_(10**9)
    features, bodies = [], []
    fell = torch.zeros(n, dtype=torch.bool, device=env.device)
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    down_steps = torch.zeros(n, dtype=torch.long, device=env.device)  # successive steps down, in the first episode
    done_step = torch.full((n,), steps, dtype=torch.long, device=env.device)
    with torch.inference_mode():
        for step in range(steps):
            obs = env.get_observations()
            _, _, dones, extras = env.step(sample_llc_actions(policy(obs), action_std, noise))
            features.append(extras["observations_before_reset"].clone())
            bodies.append(base.body_pos_t.clone())
            fell |= base.terminated_t & ~finished
            live = ~finished & ~dones  # a world finished in this step was reset: its state is the next episode's
            down_steps = torch.where(live, torch.where(base.down_t, down_steps + 1, torch.zeros_like(down_steps)), down_steps)
            done_step = torch.where(dones & ~finished, step, done_step)
            finished |= dones
            env.latents.copy_(latents)  # keep the commanded latent after resets too
    ended_down = fell | (down_steps >= int(round(base.cfg.sim.control_hz)))
    return torch.stack(features), torch.stack(bodies), fell, ended_down, done_step


EVAL_WINDOW_POOL = 4096
"""The fall-rate episodes' clip windows are the first ``num_envs`` of this many, drawn once on the CPU."""


def evaluation_windows(feats, n: int, length: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The evaluation's random clip windows (n, length, F), their clips (n,) and first frames (n,): the first ``n``
    of :data:`EVAL_WINDOW_POOL` (or of ``n``, if more) drawn by clip weight from a CPU generator seeded 0, so
    evaluations on the CPU and on a GPU, and with fewer or more worlds, play the same windows (64 worlds: the
    first 64 episodes of a 256-world evaluation). World w's start state is keyed by w alone (the reset RNG after
    ``restart_reset_sampling(0)``), so episode w is the same episode everywhere, up to the devices' physics."""
    gen = torch.Generator().manual_seed(0)
    pool = max(n, EVAL_WINDOW_POOL)
    clips = torch.multinomial(feats.clip_weights.float().cpu(), pool, replacement=True, generator=gen)[:n]
    u = torch.rand(pool, generator=gen)[:n]
    clips = clips.to(feats.device)
    starts = feats.starts_at(clips, length, u.to(feats.device))
    return feats.windows(clips, starts, length), clips, starts


def body_speed(body_pos: torch.Tensor, hz: float, span: int = 1) -> torch.Tensor:
    """(T, ..., B, 3) body positions at ``hz`` -> (T - span, ...) mean speed of the bodies over ``span`` frames [m/s].
    A span of a few frames measures motion, not the frame-to-frame jitter of PD targets (which one frame counts)."""
    return (body_pos[span:] - body_pos[:-span]).norm(dim=-1).mean(-1) * hz / span


def evaluate_llc(runner, out_dir: str | Path, *, episode_seconds: float = 10.0, fidelity_seconds: float = 4.0,
                 num_videos: int = 8, run_dir: str | Path | None = None, action_std: float = 0.0) -> dict:
    """Write eval.json, llc_grid.gif and (if ``run_dir`` has logs) curves.png into ``out_dir``; return the metrics."""
    from ..plots import plot_scalars
    from ..viz import render_stick_figure_grid_gif

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env, alg = runner.env, runner.alg
    base, ml, feats, enc = env.env, env.env.motion_lib, alg.motion, alg.encoder
    hz = base.cfg.sim.control_hz
    n = env.num_envs
    base.restart_reset_sampling(0)
    base.reset()  # the fall-rate episodes' starts, recorded: the rollout below draws them again from the same counter
    start_clip, start_time = base.reset_clip_t.cpu().numpy().copy(), base.reset_time_t.cpu().numpy().copy()
    base.restart_reset_sampling(0)
    with torch.inference_mode():
        windows, win_clips, win_starts = evaluation_windows(feats, n, enc.window)  # the same on every device
        z_random = enc(windows)
    episode_steps = int(round(episode_seconds * hz))
    _, bodies_random, fell, ended_down, done_step = _fixed_latent_rollout(runner, z_random, episode_steps, None, action_std)
    fall_rate = float(fell.float().mean())
    hold = int(env.latent_steps[1])  # training holds a latent at most this many steps: later falls are off that
    fall_rate_within_hold = float((fell & (done_step < hold)).float().mean())
    span = max(1, int(round(hz / 3)))  # speeds over a third of a second (10 frames at 30 Hz): motion, not jitter
    last = episode_steps - 1  # a world that times out does so in the last step: its last frame is the next start
    late = body_speed(bodies_random[last - int(round(2 * hz)) - span : last], hz, span).mean(0)  # (N,) over the 2 s before it
    whole = (done_step >= last) & ~fell  # the rest fell, or ended earlier and were reset (their frames jump)
    late_speed = float(late[whole].mean()) if bool(whole.any()) else float("nan")
    clip_speeds = [body_speed(ml.clip_frames(c).body_pos, float(ml.fps[c]), span) for c in range(feats.num_clips)]
    clip_speed = float(torch.cat(clip_speeds).mean())
    st = ml.state_at(win_clips, win_starts.float() / ml.fps.to(win_starts.device)[win_clips])
    _, _, fell_matched, down_matched, _ = _fixed_latent_rollout(runner, z_random, episode_steps, st, action_std)
    fall_rate_matched = float(fell_matched.float().mean())

    # latent fidelity: one world per clip (in chunks of num_envs worlds)
    num_clips = feats.num_clips
    with torch.inference_mode():
        clip_ids = torch.arange(num_clips, device=feats.device)
        z_clip = enc(feats.windows(clip_ids, torch.zeros_like(clip_ids), enc.window))
    steps = int(round(fidelity_seconds * hz))
    z_made, videos, clip_fell, clip_down, speed_ratio = [], [], [], [], []
    for lo in range(0, num_clips, n):
        ids = torch.arange(lo, min(lo + n, num_clips), device=feats.device)
        pad = torch.cat([ids, ids[:1].expand(n - len(ids))])  # fill the batch, ignore the padding
        st = ml.state_at(pad, torch.zeros(n, device=feats.device))
        f, bodies, fell_c, down_c, done_c = _fixed_latent_rollout(runner, z_clip[pad], steps, st, action_std)
        done_c = done_c < steps
        with torch.inference_mode():
            made = enc(f[-enc.window :].transpose(0, 1))[: len(ids)]
        z_made.append(made)
        clip_fell += fell_c[: len(ids)].tolist()
        clip_down += down_c[: len(ids)].tolist()
        for j, c in enumerate(ids.tolist()):
            frames = ml.clip_frames(c).body_pos[:steps].to(bodies.device)
            t = min(len(frames), steps)
            own = float(body_speed(frames[:t], hz, span).mean())
            made_speed = float(body_speed(bodies[:t, j], hz, span).mean())
            speed_ratio.append(made_speed / max(own, 1e-3) if not bool(done_c[j]) else float("nan"))
            if len(videos) < num_videos:
                videos.append((ml.clip_names[c], torch.stack([frames[:t], bodies[:t, j]], dim=1).cpu()))
    sim = F.normalize(torch.cat(z_made), dim=-1) @ z_clip.T  # (C, C): produced vs commanded latents
    # how many other clips score at least as high as the commanded one (a tie is a miss: a collapsed
    # encoder, every latent alike, must not score 100%)
    rank = (sim >= sim.diagonal()[:, None]).sum(-1) - 1
    stood = ~torch.tensor(clip_fell, dtype=torch.bool, device=rank.device)
    ratio_stood = torch.tensor(speed_ratio)[stood.cpu()]
    ratio_stood = ratio_stood[~ratio_stood.isnan()]  # (a rollout that timed out within its seconds: none at 4 s)
    metrics = {
        "num_worlds": n,
        "episode_windows": f"the first {n} of {max(n, EVAL_WINDOW_POOL)} drawn on the CPU (seed 0)",  # since session 32
        "action_std": action_std,  # 0: the policy's mean actions (as the high-level policy drives it)
        "episode_seconds": episode_seconds,
        "fall_rate": fall_rate,
        "fall_rate_matched": fall_rate_matched,
        # fell before training's longest hold of one latent (latent_steps_max: 150 steps, 5 s): the rest fell later
        "fall_rate_within_latent_hold": fall_rate_within_hold,
        "latent_hold_seconds": hold / hz,
        "down_rate": float(ended_down.float().mean()),  # fell, or lay on the ground over the last second
        "down_rate_matched": float(down_matched.float().mean()),
        "fidelity_seconds": fidelity_seconds,
        "num_clips": num_clips,
        "top1_retrieval": float((rank < 1).float().mean()),
        "top5_retrieval": float((rank < 5).float().mean()),
        # a rollout that fell was reset to another start before its last frames were encoded: a miss here
        "top1_retrieval_falls_as_miss": float(((rank < 1) & stood).float().mean()),
        "top5_retrieval_falls_as_miss": float(((rank < 5) & stood).float().mean()),
        "chance_top1": 1.0 / num_clips,
        "fidelity_fall_rate": sum(clip_fell) / num_clips,  # of the fidelity rollouts: each clip's own start and latent
        "fidelity_down_rate": sum(clip_down) / num_clips,
        # of the fidelity rollouts that stood: their body speed over their clip's (1 = as lively as the clip)
        "speed_ratio_median": float(ratio_stood.median()) if len(ratio_stood) else float("nan"),
        "frozen_clips": int((ratio_stood < 0.5).sum()),
        "late_speed": late_speed,  # m/s, the fall-rate episodes' last 2 s (worlds that ran the whole episode)
        "late_speed_worlds": int(whole.sum()),
        "clip_speed": clip_speed,  # m/s, every frame of every clip
        # per fall-rate episode (world w plays window w of the shared list): to set two devices' episodes side by side
        "episode_fell": [int(x) for x in fell.tolist()],
        "episode_fall_seconds": [round((int(t) + 1) / hz, 3) if f else None for f, t in zip(fell.tolist(), done_step.tolist())],
        "episode_clip": [ml.clip_names[c] for c in win_clips.tolist()],
        # where each of those episodes started: a clip's frame (its name, seconds into it), or the rest pose (None)
        "episode_start_clip": [ml.clip_names[int(c)] if c >= 0 else None for c in start_clip],
        "episode_start_seconds": [round(float(t), 4) if c >= 0 else None for c, t in zip(start_clip, start_time)],
        # which motions the LLC can do: per clip, the fidelity rollout's retrieval rank (1 = its own clip) and its end
        "per_clip": [{"clip": name, "rank": int(r) + 1, "fell": bool(fl), "ended_down": bool(dn), "speed_ratio": round(sr, 4)}
                     for name, r, fl, dn, sr in zip(ml.clip_names, rank.tolist(), clip_fell, clip_down, speed_ratio)],
    }
    write_json_atomic(metrics, out_dir / "eval.json")
    render_stick_figure_grid_gif([v for _, v in videos], ml.parent_indices, out_dir / "llc_grid.gif",
                                 titles=[name.removesuffix(".npz")[:22] for name, _ in videos], fps=hz, stride=3)
    if run_dir is not None and any(Path(run_dir).glob("events.out.tfevents*")):
        plot_scalars(run_dir, CURVE_TAGS, out_dir / "curves.png", title=f"LLC training ({Path(run_dir).name})")
    return metrics

"""What a discriminator pays for: moving vs still policy windows, clips, clips with another clip's latent, still poses.

    python scripts/llc_disc_reward_probe.py CHECKPOINT [--updates 30 100 200] [--disc-batch 512] [--out FILE.json]

CHECKPOINT is a train-llc checkpoint (it has D and E; an export has no D). The policy is held: its windows are
collected once from the simulator (reference starts, one latent E(random window) per world, 300 steps, actions
sampled with the training std for D to train on; a second set with mean and with sampled actions to measure
on), then D and E go on training on them (``CALM.calm_update``, no simulator) until each count of ``--updates``
(counted from the checkpoint's own), and at each the style reward -log(1 - D) is measured on

- the held-out policy windows: mean, the Spearman correlation with the body speed over the window, and the
  mean in the slowest and fastest quarter (a D that pays more for slower windows pays for standing still);
- clip windows with their own latent (what D calls real), with another clip's latent (the mismatch D must
  learn), *still poses* (a clip frame held for 10 steps with its velocities zeroed) and the clip played at a
  quarter of its speed (``MotionFeatures.slowed_windows``), both with that clip's latent.

``--disc-batch`` sets D's minibatch for the continued training (training uses 4096; 512 keeps a CPU run short).
``--action-std S`` samples the policy's actions with std S instead of the run's (D trains on, and is measured on, those).
``--slow-clip-weight W`` trains D on with the clips played slower as a further fake class (``CALM.slow_clip_weight``);
at any weight it also measures the clips played at a quarter of their speed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout, installed or not

WINDOW = 10


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    ra, rb = a.argsort().argsort().double(), b.argsort().argsort().double()
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra * rb).sum() / (ra.norm() * rb.norm()).clamp_min(1e-12))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--updates", type=int, nargs="+", default=[30, 100, 200])
    ap.add_argument("--disc-batch", type=int, default=512)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--slow-clip-weight", type=float, default=0.0)
    ap.add_argument("--action-std", type=float, default=None, help="the std of the sampled actions (default: the run's)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)

    from anyskill.cli import _resumed_run_config, _run_motion_options
    from anyskill.learning.evaluate_llc import _fixed_latent_rollout, load_llc_runner
    from anyskill.motion import MotionLib
    from tasks.llc_calm import make_config

    ckpt = Path(args.checkpoint)
    options = _run_motion_options(_resumed_run_config(ckpt.parent / "config.json") or {})
    env_cfg, latent_cfg, train_cfg = make_config(num_envs=args.num_envs, device="cpu", fall_head_height=0.5)
    lib = MotionLib(device="cpu", **options)
    runner = load_llc_runner(ckpt, env_cfg, latent_cfg, train_cfg, lib)
    alg = runner.alg
    feats, enc = alg.motion, alg.encoder
    done_before = int(torch.load(ckpt, map_location="cpu", weights_only=False).get("iter", 0)) + 1

    def collect(seed: int, std: float):
        with torch.inference_mode():
            w, clips, starts = feats.sample_windows(args.num_envs, enc.window, torch.Generator().manual_seed(seed))
            z = enc(w)
        f, bodies, _, _, done = _fixed_latent_rollout(runner, z, args.steps, lib.state_at(clips, starts.float() / lib.fps[clips]), std)
        rows, lat, src, speed = [], [], [], []
        for n in range(args.num_envs):
            for t in range(WINDOW + 5, min(int(done[n]), args.steps) + 1, 2):
                rows.append(f[t - WINDOW : t, n])
                lat.append(z[n])
                src.append(torch.stack((clips[n], starts[n])))
                speed.append(float((bodies[t - 1, n] - bodies[t - WINDOW, n]).norm(dim=-1).mean()) * 30 / (WINDOW - 1))
        return torch.stack(rows), torch.stack(lat), torch.stack(src), torch.tensor(speed)

    std = float(train_cfg["actor"]["distribution_cfg"]["init_std"]) if args.action_std is None else args.action_std
    windows, latents, sources, _ = collect(0, std)
    test = {"mean_actions": collect(10, 0.0), "sampled_actions": collect(10, std)}
    alg._policy_windows, alg._policy_latents, alg._policy_sources = windows, latents, sources
    alg._policy_valid = torch.ones(len(windows), dtype=torch.bool)
    alg.discriminator_batch_size = args.disc_batch
    alg.slow_clip_weight = args.slow_clip_weight

    clips = feats.sample_clips(4000, torch.Generator().manual_seed(3))
    starts = feats.sample_starts(clips, enc.window, torch.Generator().manual_seed(4))
    disc_starts = starts + enc.window - WINDOW  # D's window: the end of the encoder's, as CALM._real_batch takes it
    real = feats.windows(clips, disc_starts, WINDOW)
    still = feats.slowed_windows(clips, disc_starts, WINDOW, torch.zeros(len(clips)))
    quarter = feats.slowed_windows(clips, disc_starts, WINDOW, torch.full((len(clips),), 0.25))
    other = clips != torch.roll(clips, 1, 0)

    def reward(w, z):
        with torch.inference_mode():
            return alg.style_reward(w, z) / alg.style_reward_scale

    def measure() -> dict:
        alg.eval_mode()
        with torch.inference_mode():
            z_real = enc(feats.windows(clips, starts, enc.window))
        out = {"clip_own_latent": float(reward(real, z_real).mean()),
               "clip_other_latent": float(reward(real[other], torch.roll(z_real, 1, 0)[other]).mean()),
               "still_pose_own_latent": float(reward(still, z_real).mean()),
               "clip_quarter_speed_own_latent": float(reward(quarter, z_real).mean())}
        for name, (w, _, src, speed) in test.items():
            with torch.inference_mode():
                z_now = enc(feats.windows(src[:, 0], src[:, 1], enc.window))  # as calm_update re-encodes them
            r = reward(w, z_now)
            slow, fast = speed.quantile(torch.tensor([0.25, 0.75]))
            out[f"policy_{name}"] = {"mean": float(r.mean()), "spearman_with_body_speed": round(spearman(r, speed), 3),
                                     "slowest_quarter": float(r[speed <= slow].mean()), "fastest_quarter": float(r[speed >= fast].mean()),
                                     "windows": len(r)}
        alg.train_mode()
        return out

    result = {"checkpoint": str(ckpt), "updates_in_checkpoint": done_before, "disc_batch": args.disc_batch,
              "slow_clip_weight": args.slow_clip_weight, "action_std": std,
              "policy_windows_trained_on": len(windows), "after_updates": {}}
    t0, u = time.time(), done_before
    for target in sorted(args.updates):
        while u < target:
            stats = alg.calm_update()
            u += 1
        m = measure()
        if u > done_before:
            m.update(train_acc_policy=stats["acc_policy"], train_acc_mismatch=stats["acc_mismatch"], train_acc_real=stats["acc_real"],
                     train_acc_slow=stats["acc_slow"])
        result["after_updates"][str(u)] = m
        print(f"after {u} updates ({time.time() - t0:.0f} s):", json.dumps(m), flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

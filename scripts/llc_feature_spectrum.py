"""How the discriminator's features move, in the simulator under an LLC and in the clips: power by frequency.

    python scripts/llc_feature_spectrum.py [LLC] [--action-std 0 0.02 0.055] [--root-velocity data|differences|step]
                                           [--probe] [--num-envs 64] [--steps 150] [--device cpu] [--out FILE.json]

Rolls the LLC out from reference starts, each world on one latent z = E(a random clip window) (as eval-llc's fall
episodes), and cuts every world's feature rows (the env's observations, which are D's per-step features) into
10-step windows, D's length, inside its first episode; the clips are cut the same way. Per feature group (root
height and rotation, root velocities, joint rotations, joint velocities, key body positions) it prints the mean
power of the detrended, Hann-windowed windows at 0, 3, ..., 15 Hz (30 Hz control), the policy's over the
clips'. A ratio far from 1 at 9-15 Hz is texture a discriminator can tell policy windows from clips by,
whatever the motion. ``--probe`` also trains a small MLP (two layers of 256, 400 Adam steps) per group to tell
policy windows from as many clip windows by the second differences of that group's features alone, and
reports its accuracy on a held-out fifth of each. ``--root-velocity`` measures with other clip root velocities than the LLC learned on
(``step`` also makes the env measure the simulator's over the control step; ``anyskill.motion``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout, installed or not

WINDOW = 10


def feature_groups(feats) -> dict[str, tuple[int, int]]:
    """Column ranges of the observation row's groups (``kernels.observations``), from the features' velocity columns."""
    root_vel, joint_vel = feats.velocity_columns
    return {"root_height_rotation": (0, root_vel.start), "root_velocity": (root_vel.start, root_vel.stop),
            "joint_rotation": (root_vel.stop, joint_vel.start), "joint_velocity": (joint_vel.start, joint_vel.stop),
            "key_bodies": (joint_vel.stop, feats.num_features)}


def window_power(windows: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """(M, K, F) windows -> (K // 2 + 1, F) mean power per frequency bin of each feature over its std."""
    x = (windows - windows.mean(1, keepdim=True)) / std
    hann = torch.hann_window(windows.shape[1], periodic=False, dtype=x.dtype)[None, :, None]
    return (torch.fft.rfft(x * hann, dim=1).abs() ** 2).mean(0)


def policy_windows(features: torch.Tensor, done_step: torch.Tensor, stride: int = 3) -> torch.Tensor:
    """(T, N, F) rollout rows -> (M, WINDOW, F) windows inside each world's first episode (past its first steps)."""
    out = [features[t - WINDOW : t, n] for n in range(features.shape[1])
           for t in range(WINDOW + 5, min(int(done_step[n]), features.shape[0]) + 1, stride)]
    if not out:
        raise SystemExit("no world lasted long enough for one window: use more --steps or another LLC")
    return torch.stack(out)


def probe_accuracy(real: torch.Tensor, policy: torch.Tensor, seed: int = 0, steps: int = 400) -> dict:
    """Held-out accuracy of a small MLP telling ``policy`` (M, ...) from ``real`` (M, ...) samples apart."""
    g = torch.Generator().manual_seed(seed)
    x = torch.cat([real, policy]).flatten(1)
    x = (x - x.mean(0)) / x.std(0).clamp_min(1e-3)
    y = torch.cat([torch.ones(len(real)), torch.zeros(len(policy))])
    perm = torch.randperm(len(x), generator=g)
    x, y = x[perm], y[perm]
    cut = int(0.8 * len(x))
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(),
                              torch.nn.Linear(256, 1))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    for _ in range(steps):
        b = torch.randint(cut, (512,), generator=g)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(x[b]).squeeze(-1), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        said_real, is_real = net(x[cut:]).squeeze(-1) > 0, y[cut:].bool()
    return {"acc_real": round(float(said_real[is_real].float().mean()), 4), "acc_policy": round(float((~said_real[~is_real]).float().mean()), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("llc", nargs="?", default="models/llc_default.pt")
    ap.add_argument("--action-std", type=float, nargs="+", default=[0.0, 0.02, 0.055])
    ap.add_argument("--root-velocity", choices=("data", "differences", "step"), default=None)
    ap.add_argument("--probe", action="store_true", help="also an MLP probe on each group's second differences")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)

    from anyskill.learning.evaluate_llc import _fixed_latent_rollout, frozen_llc_runner
    from anyskill.learning.frozen_llc import FrozenLLC
    from anyskill.motion import MotionLib
    from tasks.llc_calm import make_config

    options = FrozenLLC(args.llc, device="cpu").motion_options
    if args.root_velocity:
        options["root_velocity"] = args.root_velocity
    env_cfg, latent_cfg, _ = make_config(num_envs=args.num_envs, device=args.device, fall_head_height=0.5)
    lib = MotionLib(device=args.device, **options)
    runner = frozen_llc_runner(args.llc, env_cfg, latent_cfg, lib)
    feats, enc = runner.alg.motion, runner.alg.encoder
    groups = feature_groups(feats)
    with torch.inference_mode():
        windows, clips, starts = feats.sample_windows(args.num_envs, enc.window, torch.Generator(device=feats.device).manual_seed(0))
        z = enc(windows)
    start = lib.state_at(clips, starts.float() / lib.fps[clips])
    real = feats.sample_windows(20000, WINDOW, torch.Generator(device=feats.device).manual_seed(1))[0].cpu()
    std = feats.std.cpu()
    p_real = window_power(real, std)
    freqs = torch.fft.rfftfreq(WINDOW, 1.0 / env_cfg.sim.control_hz)
    result = {"llc": args.llc, "motion_options": options, "num_envs": args.num_envs, "steps": args.steps,
              "frequencies_hz": [round(float(f), 2) for f in freqs], "power_policy_over_clips": {}}
    print("Hz".rjust(28), " ".join(f"{float(f):7.1f}" for f in freqs))
    for a in args.action_std:
        f, _, fell, _, done = _fixed_latent_rollout(runner, z, args.steps, start, a)
        mine = policy_windows(f.cpu(), done.cpu())
        p = window_power(mine, std)
        rows = {}
        for g, (lo, hi) in groups.items():
            ratio = p[:, lo:hi].mean(1) / p_real[:, lo:hi].mean(1)
            rows[g] = [round(float(r), 3) for r in ratio]
            print(f"std {a:<5} {g:20s}", " ".join(f"{r:7.2f}" for r in rows[g]))
        result["power_policy_over_clips"][str(a)] = dict(rows, fell=float(fell.float().mean()), windows=len(mine))
        if args.probe:
            d2 = lambda w: (w[:, 2:] - 2 * w[:, 1:-1] + w[:, :-2]) / std  # noqa: E731
            sample = real[torch.randperm(len(real), generator=torch.Generator().manual_seed(2))[: len(mine)]]
            probe = {g: probe_accuracy(d2(sample)[..., lo:hi], d2(mine)[..., lo:hi]) for g, (lo, hi) in groups.items()}
            result.setdefault("probe_second_differences", {})[str(a)] = probe
            print(f"std {a:<5} probe (held-out accuracy real / policy):",
                  ", ".join(f"{g} {v['acc_real']:.2f} / {v['acc_policy']:.2f}" for g, v in probe.items()))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

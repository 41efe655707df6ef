"""How often an exported LLC falls from different start states (CPU), as JSON.

    python scripts/llc_start_states.py [--llc models/llc_default.pt] [--worlds 32] [--out FILE]

Each of the clips' first latents (one per clip) is held for 10 s from: the asset's rest pose; frames
of two standing-idle clips, re-centred at the origin with the heading removed and zero velocity;
random motion frames (clip by category weight, as the LLC is trained) of all clips, and of the
standing "usual" clips only. The random-frame starts are also run with a fresh random LLC latent
every 5 steps (what an untrained HLC sends). A fall is the env's termination (head or other body
too low), counted once per episode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout, installed or not

from anyskill.envs import EnvConfig, HumanoidEnv  # noqa: E402
from anyskill.learning.frozen_llc import FrozenLLC  # noqa: E402
from anyskill.motion import CATEGORIES_PATH, MotionLib  # noqa: E402
from anyskill.rotations import quat_mul  # noqa: E402
from anyskill.sim import SimConfig  # noqa: E402

IDLE_CLIPS = {"h_t_market_customerbasket_idle_m_clipped.npz": None, "h_t_stand-idle-to-crouch-idle.npz": 0.5}
"""Standing-idle clips and the span [s] of their frames used (None: all; the second one crouches later)."""
STEPS = 300


def heading_free(q: torch.Tensor) -> torch.Tensor:
    """xyzw quaternions with their rotation about world z removed."""
    x, y, z, w = q.unbind(-1)
    yaw = torch.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    inv = torch.stack([torch.zeros_like(yaw), torch.zeros_like(yaw), -torch.sin(yaw / 2), torch.cos(yaw / 2)], -1)
    return quat_mul(inv, q)


def idle_starts(ml: MotionLib, name: str, n: int, span: float | None) -> SimpleNamespace:
    c = ml.clip_names.index(name)
    t = torch.linspace(0, float(ml.durations[c]) if span is None else span, n)
    st = ml.state_at(torch.full((n,), c), t)
    root = st.root_pos.clone()
    root[:, :2] = 0
    zeros = torch.zeros(n, 3)
    return SimpleNamespace(root_pos=root, root_rot=heading_free(st.root_rot), root_lin_vel=zeros, root_ang_vel=zeros,
                           dof_pos=st.dof_pos, dof_vel=torch.zeros_like(st.dof_pos))  # fmt: skip


def fall_rate(env: HumanoidEnv, llc: FrozenLLC, firsts: torch.Tensor, *, start=None, random_every: int = 0,
              gen: torch.Generator | None = None) -> dict:  # fmt: skip
    n = env.num_envs
    batches = [firsts[lo : lo + n] for lo in range(0, len(firsts), n)] if not random_every else [None, None]
    fell_all, steps_all = [], []
    for idx in batches:
        env.reset()
        if start is not None:
            env.reset_to(torch.arange(n), start)
        if idx is not None:
            z = llc.latents[torch.cat([idx, idx[:1].expand(n - len(idx))])]
        fell = torch.zeros(n, dtype=torch.bool)
        alive = torch.ones(n, dtype=torch.bool)
        t_fall = torch.full((n,), STEPS)
        with torch.inference_mode():
            for k in range(STEPS):
                if idx is None and k % random_every == 0:
                    z = llc.latents[torch.randint(len(llc.latents), (n,), generator=gen)]
                _, _, d, ex = env.step(llc.act(env.obs_t, z))
                f = d & ~ex["time_outs"] & alive
                t_fall[f] = k
                fell |= f
                alive &= ~d
        keep = n if idx is None else len(idx)
        fell_all.append(fell[:keep])
        steps_all.append(t_fall[:keep])
    fell, t = torch.cat(fell_all), torch.cat(steps_all)
    return {"episodes": len(fell), "fall_rate": round(float(fell.float().mean()), 3),
            "median_fall_step": float(t[fell].float().median()) if fell.any() else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--llc", default="models/llc_default.pt")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    llc = FrozenLLC(args.llc)
    firsts = torch.stack([torch.nonzero(llc.latent_clip == c)[0, 0] for c in torch.unique(llc.latent_clip)])
    out = {"llc": args.llc, "worlds": args.worlds, "episode_steps": STEPS, "device": "cpu", "clip_first_latent_held": {}}
    held = out["clip_first_latent_held"]
    ml = MotionLib(device="cpu", **llc.motion_options)  # the clips as the LLC learned them
    rest_env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=args.worlds, device="cpu"), reset_mode="default"))
    held["rest_pose"] = fall_rate(rest_env, llc, firsts)
    for name, span in IDLE_CLIPS.items():
        held[f"idle_frames:{name}"] = fall_rate(rest_env, llc, firsts, start=idle_starts(ml, name, args.worlds, span))
    cats = json.loads(Path(CATEGORIES_PATH).read_text())["clips"]
    standing = [k for k, v in cats.items() if v["action"] == "usual" and v["min_pelvis_z_m"] >= 0.7]
    out["random_latent_every_5_steps"] = {}
    gen = torch.Generator().manual_seed(0)
    for label, lib in (("motion_frames:all_clips", ml), (f"motion_frames:{len(standing)}_standing_usual_clips",
                                                         MotionLib(device="cpu", clips=standing,
                                                                   ground_clearance=llc.ground_clearance))):  # fmt: skip
        env = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=args.worlds, device="cpu"), reset_mode="reference"), motion_lib=lib)
        out["random_latent_every_5_steps"][label] = fall_rate(env, llc, firsts, random_every=5, gen=gen)
        held[label] = fall_rate(env, llc, firsts)
    out["seconds"] = round(time.time() - t0)
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()

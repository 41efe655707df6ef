"""The trained low-level controller for inference: export from a CALM run, load frozen.

An exported LLC is one small file (``torch.save`` of plain tensors, read back with
``weights_only=True``): the policy's weights and observation normaliser, the motion encoder
(with its feature normaliser), the latents of every clip (E of windows every
``latent_stride`` frames, with their clip ids) and the layout it was trained on (observation
and action sizes, DOF names, control rate), so a mismatching env is refused by name.
Weights are stored in float16 to keep the file under 16 MiB; they are used in float32.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDict

from rsl_rl.models import MLPModel

from .networks import FeatureNormalizer, MotionEncoder

__all__ = ["export_llc", "FrozenLLC", "warm_start_from_export"]

FORMAT = "anyskill-llc-1"


def _half(state: dict) -> dict:
    return {k: v.detach().to("cpu", torch.float16) if v.is_floating_point() else v.detach().cpu() for k, v in state.items()}


@torch.no_grad()
def export_llc(runner, path: str | Path, *, latent_stride: int = 15) -> Path:
    """Write the runner's policy, encoder and clip latents to ``path`` (atomically); returns the path."""
    alg, env = runner.alg, runner.env
    base, feats, enc = env.env, alg.motion, alg.encoder
    actor_cfg = dict(runner.cfg["actor"])
    clips, starts = [], []
    for c in range(feats.num_clips):
        n = int(feats.clip_num_frames[c])
        s = torch.arange(0, max(n - enc.window, 0) + 1, latent_stride, device=feats.device)
        clips.append(torch.full_like(s, c))
        starts.append(s)
    clips, starts = torch.cat(clips), torch.cat(starts)
    latents = torch.cat([enc(feats.windows(clips[i : i + 4096], starts[i : i + 4096], enc.window)) for i in range(0, len(clips), 4096)])
    blob = {
        "format": FORMAT,
        "num_obs": base.num_obs,
        "num_actions": base.num_actions,
        "latent_dim": env.latent_dim,
        "dof_names": list(base.spec.dof_names),
        "control_hz": base.cfg.sim.control_hz,
        "actor_cfg": {k: v for k, v in actor_cfg.items() if k != "class_name"},
        "actor_state_dict": _half(alg.get_policy().state_dict()),
        "encoder_window": enc.window,
        "encoder_hidden_dims": list(alg.calm_cfg["encoder_hidden_dims"]),
        "encoder_state_dict": _half(enc.state_dict()),
        "clip_names": list(base.motion_lib.clip_names),
        "ground_clearance": float(base.motion_lib.ground_clearance),
        "root_velocity": base.motion_lib.root_velocity,
        "latents": latents.cpu(),
        "latent_clip": clips.cpu(),
        "latent_start_frame": starts.cpu(),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)
    return path


class FrozenLLC:
    """pi_L(a | s, z) frozen: ``act(obs (N, num_obs), z (N, latent_dim)) -> actions (N, num_actions)`` (mean action)."""

    def __init__(self, path: str | Path, device: str | torch.device = "cpu"):
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"LLC file {path} does not exist")
        blob = torch.load(path, map_location="cpu", weights_only=True)
        if blob.get("format") != FORMAT:
            raise ValueError(f"{path}: not an exported anyskill LLC (format {blob.get('format')!r}, expected {FORMAT!r})")
        self.path, self.device = path, torch.device(device)
        self.num_obs, self.num_actions, self.latent_dim = blob["num_obs"], blob["num_actions"], blob["latent_dim"]
        self.dof_names, self.control_hz, self.clip_names = blob["dof_names"], blob["control_hz"], blob["clip_names"]
        dummy = TensorDict({"policy": torch.zeros(1, self.num_obs + self.latent_dim)}, batch_size=[1])
        self.policy = MLPModel(dummy, {"actor": ["policy"]}, "actor", self.num_actions, **blob["actor_cfg"])
        self.policy.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in blob["actor_state_dict"].items()})
        self.policy.to(self.device).eval()
        enc_state = {k: v.float() if v.is_floating_point() else v for k, v in blob["encoder_state_dict"].items()}
        norm = FeatureNormalizer(enc_state["normalizer.mean"], enc_state["normalizer.std"])
        self.encoder = MotionEncoder(norm, blob["encoder_window"], self.latent_dim, blob["encoder_hidden_dims"])
        self.encoder.load_state_dict(enc_state)
        self.encoder.to(self.device).eval()
        self.latents = blob["latents"].to(self.device)
        self.latent_clip = blob["latent_clip"].to(self.device)
        # the MotionLib lift of the clips it learned (LLCs exported before it existed: 0, the data as it came)
        self.ground_clearance = float(blob.get("ground_clearance", 0.0))
        self.root_velocity = str(blob.get("root_velocity", "data"))  # LLCs exported before it: the data's

    @property
    def motion_options(self) -> dict:
        """``MotionLib(**options)`` rebuilds the clips as this LLC learned them (their lift, their velocities)."""
        return {"ground_clearance": self.ground_clearance, "root_velocity": self.root_velocity}

    def check_env(self, env) -> None:
        """Raise ValueError naming the first mismatch between this LLC and a HumanoidEnv."""
        if env.num_obs != self.num_obs:
            raise ValueError(f"{self.path}: LLC expects {self.num_obs} observations, the env gives {env.num_obs}")
        if list(env.spec.dof_names) != list(self.dof_names):
            diff = next(i for i, (a, b) in enumerate(zip(env.spec.dof_names, self.dof_names)) if a != b) if len(env.spec.dof_names) == len(self.dof_names) else None
            raise ValueError(f"{self.path}: LLC DOFs differ from the env's" + (f" at {diff}: {self.dof_names[diff]!r} vs {env.spec.dof_names[diff]!r}" if diff is not None else f" ({len(self.dof_names)} vs {len(env.spec.dof_names)})"))
        if env.cfg.sim.control_hz != self.control_hz:
            raise ValueError(f"{self.path}: LLC runs at {self.control_hz} Hz, the env at {env.cfg.sim.control_hz} Hz")

    @torch.no_grad()
    def act(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        x = TensorDict({"policy": torch.cat([obs, z], dim=-1)}, batch_size=[obs.shape[0]])
        return self.policy(x)


@torch.no_grad()
def warm_start_from_export(runner, path: str | Path) -> None:
    """Load an exported LLC's policy (weights and observation normaliser) and motion encoder into a fresh CALM
    runner, so that training goes on from it (``train-llc --init-from``: e.g. the shipped LLC under a stricter fall
    rule) instead of from scratch. An export holds no critic and no discriminator: both start fresh, the critic
    with the policy's observation normaliser (they read the same observations). A fixed action std (not learned)
    stays this run's own (``--set actor.distribution_cfg.init_std=...``): the export's is what it was trained with,
    and a fine-tune may choose another."""
    alg, env = runner.alg, runner.env
    llc = FrozenLLC(path, device="cpu")
    llc.check_env(env.env)
    if llc.latent_dim != env.latent_dim:
        raise ValueError(f"{llc.path}: LLC latents have {llc.latent_dim} dimensions, this run's {env.latent_dim}")
    for name, ours, theirs in (("actor", alg.actor, llc.policy), ("encoder", alg.encoder, llc.encoder)):
        want, have = ours.state_dict(), theirs.state_dict()
        for key in want.keys() | have.keys():
            if key not in want or key not in have or want[key].shape != have[key].shape:
                shape = lambda d: tuple(d[key].shape) if key in d else "missing"  # noqa: E731
                raise ValueError(f"{llc.path}: {name} {key} is {shape(have)} there, {shape(want)} in this run's config "
                                 f"(hidden dims, encoder window or observations differ)")
        fixed = {k: v.clone() for k, v in ours.named_parameters() if k.startswith("distribution.") and not v.requires_grad}
        ours.load_state_dict(have)
        for key, value in fixed.items():
            ours.get_parameter(key).copy_(value)
    norm = alg.actor.obs_normalizer.state_dict()
    critic_norm = alg.critic.obs_normalizer
    if norm and {k: v.shape for k, v in critic_norm.state_dict().items()} == {k: v.shape for k, v in norm.items()}:
        critic_norm.load_state_dict(norm)

"""Per-frame features of the reference motions, and windows of them for the encoder and discriminator.

The features are the env's observation rows (``kernels.observations``) computed once for
every frame of every clip, so the discriminator compares motion data and simulation through
one code path. Windows are runs of consecutive frames (30 fps, the control rate) inside one
clip, sampled by the motion library's clip weights.
"""

from __future__ import annotations

import torch
import warp as wp
from torch import Tensor

from ..kernels import observations as obs_kernels

__all__ = ["MotionFeatures"]


class MotionFeatures:
    """Feature table (num_frames_total, num_features) of a ``MotionLib``, laid out like ``HumanoidEnv`` observations."""

    def __init__(self, motion_lib, env, device: str | torch.device | None = None):
        device = torch.device(device or env.device)
        frames = motion_lib.all_frames()
        table = motion_lib.frame_table()
        n = frames.root_pos.shape[0]
        f = lambda x, dtype=wp.float32: wp.from_torch(x.to(device, torch.float32).contiguous(), dtype=dtype)  # noqa: E731
        out = torch.zeros(n, env.num_obs, device=device)
        obs_kernels.launch_humanoid_observations(
            f(frames.root_pos, wp.vec3), f(frames.root_rot, wp.quat), f(frames.root_lin_vel, wp.vec3),
            f(frames.root_ang_vel, wp.vec3), f(frames.dof_pos), f(frames.dof_vel), f(frames.body_pos, wp.vec3),
            env.joint_dof_start, env.joint_dof_count, env.key_body_index, wp.from_torch(out),
        )
        self.device = device
        self.features = out
        self.num_features = env.num_obs
        self.velocity_columns = env.obs_velocity_columns
        self.clip_start = table["clip_start"].to(device).long()
        self.clip_num_frames = table["clip_num_frames"].to(device).long()
        self.clip_weights = motion_lib.weights.to(device)
        self.clip_fps = motion_lib.fps.to(device)
        self.num_clips = len(self.clip_weights)
        self.mean = out.mean(0)
        self.std = out.std(0).clamp_min(1e-2)

    def sample_clips(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """(n,) clip ids drawn by the library's sampling weights."""
        return torch.multinomial(self.clip_weights, n, replacement=True, generator=generator)

    def sample_starts(self, clip_ids: Tensor, length: int, generator: torch.Generator | None = None) -> Tensor:
        """(n,) first frames of windows of ``length`` frames, uniform within each clip (clamped for short clips)."""
        return self.starts_at(clip_ids, length, torch.rand(clip_ids.shape[0], device=self.device, generator=generator))

    def starts_at(self, clip_ids: Tensor, length: int, u: Tensor) -> Tensor:
        """(n,) first frames of windows of ``length`` frames at fractions ``u`` (n,) in [0, 1) of each clip's span
        of window starts (clamped for short clips): :meth:`sample_starts` with the uniform draws given."""
        span = (self.clip_num_frames[clip_ids] - length + 1).clamp_min(1)
        return (u * span).long().clamp_max(span - 1)

    def windows(self, clip_ids: Tensor, starts: Tensor, length: int) -> Tensor:
        """(n, length, num_features) consecutive frames from ``starts``; frames past a clip's end repeat its last,
        frames before its start (negative ``starts``) its first."""
        offs = torch.arange(length, device=self.device)
        frame = (starts[:, None] + offs[None, :]).clamp(min=0).minimum(self.clip_num_frames[clip_ids][:, None] - 1)
        return self.features[self.clip_start[clip_ids][:, None] + frame]

    def rows_before(self, clip_ids: Tensor, times: Tensor, length: int) -> tuple[Tensor, Tensor]:
        """The ``length`` frames of each clip just before time ``times`` [s] (a reference start's past, oldest
        first; frames before the clip's start repeat its first) and how many of them are real (n,)."""
        end = torch.ceil(times * self.clip_fps[clip_ids] - 1e-4).long()  # the first frame at or after the time
        return self.windows(clip_ids, end - length, length), end.clamp(0, length)

    def slowed_windows(self, clip_ids: Tensor, starts: Tensor, length: int, rates: Tensor) -> Tensor:
        """(n, length, num_features) each clip played from ``starts`` at ``rates`` (n,) times its speed: frame k at
        clip frame starts + rate * k, features interpolated linearly between neighbouring frames (rotation columns
        too: neighbours are 1/30 s apart), velocities scaled by the rate. Rate 0 holds the first frame with zero
        velocities (a still pose); rate 1 is ``windows``. D's slowed-clip fakes (``CALM.slow_clip_weight``)."""
        pos = starts[:, None].float() + rates[:, None].float() * torch.arange(length, device=self.device)
        last = self.clip_num_frames[clip_ids][:, None] - 1
        pos = pos.clamp(min=0).minimum(last.float())
        lo = pos.floor().long()
        hi = (lo + 1).minimum(last)
        w = (pos - lo)[..., None]
        base = self.clip_start[clip_ids][:, None]
        out = (1 - w) * self.features[base + lo] + w * self.features[base + hi]
        for cols in self.velocity_columns:
            out[..., cols] *= rates[:, None, None]
        return out

    def sample_windows(self, n: int, length: int, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """(windows (n, length, F), clip_ids (n,), starts (n,)) drawn by clip weight, uniform in time."""
        clips = self.sample_clips(n, generator)
        starts = self.sample_starts(clips, length, generator)
        return self.windows(clips, starts, length), clips, starts

"""The LLC's view of the humanoid: a latent z per world, and windows of features for the discriminator.

``LatentEnv`` wraps ``HumanoidEnv``. Each world holds a unit latent z (resampled at resets and
every ``latent_steps_min..max`` control steps) that is appended to the policy's observation.
It keeps the last ``disc_window`` feature rows of each world and, per step, hands the learner
the window that *ends in the state the step reached* — built from the rows before a reset,
so the last transition of an episode pairs with its own history, never the next episode's
first state — with the latent that produced it (``extras["disc_windows"]``,
``extras["latents"]``) and the motion window that latent was encoded from
(``extras["latent_source"]``: clip, start frame). ``extras["disc_valid"]`` is False for windows
that still contain the padding of a fresh episode; ``extras["episode_start_clip"]`` is the clip each
world's episode started in (-1: the rest pose) and ``extras["episode_steps"]`` its steps so far, this one
included, for an episode that ended this step too. The style reward comes from ``reward_fn(windows, latents)``,
attached by the learner (zeros until then). With ``reference_rows`` attached (the learner's
motion features), an episode started from a motion frame begins with that clip's preceding
frames as its history, as CALM does, instead of copies of its first state: the first steps'
windows are then motions the discriminator has seen, not a frozen pose it never trained on.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from .humanoid_env import HumanoidEnv

__all__ = ["LatentEnv"]


class LatentEnv(VecEnv):
    """HumanoidEnv + per-world latents + discriminator windows. Observations (num_envs, num_obs + latent_dim)."""

    def __init__(self, env: HumanoidEnv, *, latent_dim: int = 64, disc_window: int = 10,
                 latent_steps_min: int = 30, latent_steps_max: int = 150, seed: int = 0):
        self.env = env
        self.cfg = env.cfg
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.max_episode_length
        self.device = env.device
        self.latent_dim = latent_dim
        self.disc_window = disc_window
        self.latent_steps = (latent_steps_min, latent_steps_max)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)
        self.reward_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
        # n -> (n unit latents, the (clip, start frame) of the motion window each was encoded from)
        self.latent_sampler: Callable[[int], tuple[torch.Tensor, torch.Tensor]] | None = None
        # (clip ids, times [s], k) -> (the k motion feature rows before each time, how many are real)
        self.reference_rows: Callable[[torch.Tensor, torch.Tensor, int], tuple[torch.Tensor, torch.Tensor]] | None = None
        n = self.num_envs
        self.latents = torch.zeros(n, latent_dim, device=self.device)
        self.latent_timer = torch.zeros(n, dtype=torch.long, device=self.device)
        self.latent_source = torch.full((n, 2), -1, dtype=torch.long, device=self.device)  # (clip, start); -1: none
        self.history = torch.zeros(n, disc_window, env.num_obs, device=self.device)
        self.history_len = torch.zeros(n, dtype=torch.long, device=self.device)
        self._restart(torch.arange(n, device=self.device))

    # ----------------------------------------------------------------------------- latents
    def sample_latents(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(n, latent_dim) unit latents and (n, 2) their motion windows' (clip, start frame): from the attached
        sampler (the encoder on motion windows), else uniform on the sphere with source -1."""
        if self.latent_sampler is not None:
            return self.latent_sampler(n)
        z = F.normalize(torch.randn(n, self.latent_dim, device=self.device, generator=self.generator), dim=-1)
        return z, torch.full((n, 2), -1, dtype=torch.long, device=self.device)

    def _resample(self, ids: torch.Tensor) -> None:
        if ids.numel() == 0:
            return
        z, source = self.sample_latents(ids.numel())
        self.latents[ids] = z.to(self.latents)
        self.latent_source[ids] = source.to(self.latent_source)
        lo, hi = self.latent_steps
        self.latent_timer[ids] = torch.randint(lo, hi + 1, (ids.numel(),), device=self.device, generator=self.generator)

    def _restart(self, ids: torch.Tensor) -> None:
        """New episode for ``ids``: a fresh latent; the history ends in the reset state, before it the motion's
        preceding frames for a reference start (with ``reference_rows``), else (and before a clip's start)
        copies of the reset state."""
        obs = self.env.obs_t[ids]
        history = obs[:, None, :].expand(-1, self.disc_window, -1).clone()
        count = torch.zeros(ids.numel(), dtype=torch.long, device=self.device)
        if self.reference_rows is not None and ids.numel() > 0:
            clips, k = self.env.reset_clip_t[ids].long(), self.disc_window - 1
            rows, count = self.reference_rows(clips.clamp_min(0), self.env.reset_time_t[ids], k)
            count = torch.where(clips >= 0, count, 0)  # a rest-pose start has no past
            real = torch.arange(k, device=self.device)[None, :] >= (k - count)[:, None]  # the last `count` slots
            history[:, :k] = torch.where(real[..., None], rows.to(history), history[:, :k])
        self.history[ids] = history
        self.history_len[ids] = 1 + count
        self._resample(ids)

    # ----------------------------------------------------------------------------- VecEnv
    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        self.env.episode_length_buf = value

    def get_observations(self) -> TensorDict:
        obs = torch.cat([self.env.obs_t, self.latents], dim=-1)
        return TensorDict({"policy": obs}, batch_size=[self.num_envs], device=self.device)

    def reset(self) -> TensorDict:
        self.env.reset()
        self._restart(torch.arange(self.num_envs, device=self.device))
        return self.get_observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        z, source = self.latents.clone(), self.latent_source.clone()
        # the episodes this step is in (the env overwrites both for the worlds it resets)
        start_clip, steps = self.env.reset_clip_t.long(), self.env.episode_length_buf.long() + 1
        _, _, dones, extras = self.env.step(actions)
        reached = extras["observations_before_reset"]
        windows = torch.cat([self.history[:, 1:], reached[:, None]], dim=1)
        self.history_len.add_(1)
        valid = self.history_len >= self.disc_window
        self.history.copy_(windows)
        rewards = self.reward_fn(windows, z) if self.reward_fn is not None else torch.zeros(self.num_envs, device=self.device)
        self.latent_timer.sub_(1)
        done_ids = dones.nonzero(as_tuple=False).flatten()
        self._restart(done_ids)
        expired = ((self.latent_timer <= 0) & ~dones).nonzero(as_tuple=False).flatten()
        self._resample(expired)
        extras["disc_windows"] = windows
        extras["latents"] = z
        extras["latent_source"] = source
        extras["disc_valid"] = valid
        extras["episode_start_clip"] = start_clip
        extras["episode_steps"] = steps
        extras["log"]["/style_reward"] = rewards.mean()
        return self.get_observations(), rewards, dones, extras

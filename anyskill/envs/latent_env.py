"""The LLC's view of the humanoid: a latent z per world, and windows of features for the discriminator.

``LatentEnv`` wraps ``HumanoidEnv``. Each world holds a unit latent z (resampled at resets and
every ``latent_steps_min..max`` control steps) that is appended to the policy's observation.
It keeps the last ``disc_window`` feature rows of each world and, per step, hands the learner
the window that *ends in the state the step reached* — built from the rows before a reset,
so the last transition of an episode pairs with its own history, never the next episode's
first state — with the latent that produced it (``extras["disc_windows"]``,
``extras["latents"]``). ``extras["disc_valid"]`` is False for windows that still contain the
padding of a fresh episode. The style reward comes from ``reward_fn(windows, latents)``,
attached by the learner (zeros until then).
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
        self.latent_sampler: Callable[[int], torch.Tensor] | None = None
        n = self.num_envs
        self.latents = torch.zeros(n, latent_dim, device=self.device)
        self.latent_timer = torch.zeros(n, dtype=torch.long, device=self.device)
        self.history = torch.zeros(n, disc_window, env.num_obs, device=self.device)
        self.history_len = torch.zeros(n, dtype=torch.long, device=self.device)
        self._restart(torch.arange(n, device=self.device))

    # ----------------------------------------------------------------------------- latents
    def sample_latents(self, n: int) -> torch.Tensor:
        """(n, latent_dim) unit latents: from the attached sampler (the encoder on motion windows), else uniform."""
        if self.latent_sampler is not None:
            return self.latent_sampler(n)
        return F.normalize(torch.randn(n, self.latent_dim, device=self.device, generator=self.generator), dim=-1)

    def _resample(self, ids: torch.Tensor) -> None:
        if ids.numel() == 0:
            return
        self.latents[ids] = self.sample_latents(ids.numel()).to(self.latents)
        lo, hi = self.latent_steps
        self.latent_timer[ids] = torch.randint(lo, hi + 1, (ids.numel(),), device=self.device, generator=self.generator)

    def _restart(self, ids: torch.Tensor) -> None:
        """New episode for ``ids``: history padded with the reset state, a fresh latent."""
        obs = self.env.obs_t[ids]
        self.history[ids] = obs[:, None, :].expand(-1, self.disc_window, -1)
        self.history_len[ids] = 1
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
        z = self.latents.clone()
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
        extras["disc_valid"] = valid
        extras["log"]["/style_reward"] = rewards.mean()
        return self.get_observations(), rewards, dones, extras

"""The high-level policy's env: choose a latent every few LLC steps, rewarded by text similarity.

``HLCEnv`` wraps ``HumanoidEnv`` and a frozen LLC (``FrozenLLC`` or anything with
``act(obs, z)``, ``latents`` and ``latent_dim``). An action (num_envs, latent_dim) is
normalised onto the LLC's latent sphere and held for ``llc_steps`` LLC steps (30 Hz -> 6 Hz).
The reward after those steps is

    r = w_text * cos(f_agent, f_text) + w_latent * exp(-4 ||z - z_hat||)

(the text term is any variant of ``anyskill.rewards.variants``; plain cosine by default) with f_agent from a scorer (CLIP on rendered images, or the offline scorer on the state;
anything with ``agent_features(env) -> (N, D)`` and ``text_features(texts) -> (M, D)``) and
z_hat the LLC latent nearest to z among ``latent_candidates`` drawn from the LLC's set (the
official code's best match; keeps z on the manifold of natural motions). ``manifold_temperature``
(off by default) hands the LLC a soft nearest latent of its set instead of z itself.

With a scene (``scene_object``, an :class:`~anyskill.scene.SceneObject`), the observation is the
humanoid's followed by the object's (position, rotation and velocities in the humanoid's heading
frame); the LLC still sees the humanoid's only. There is no object-specific reward: the scorer
sees the object (CLIP through the camera aimed at it, the offline scorer through its object phrases).

Early termination as the paper states: the humanoid env resets a world whose head is under
0.15 m (``EnvConfig.min_body_height``); here, a world whose similarity dropped
``drop_patience`` times in a row is reset with probability ``drop_reset_prob`` and its counter
zeroed. ``early_termination=False`` turns the similarity rule off (the ablation).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
import warp as wp
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from .humanoid_env import HumanoidEnv

__all__ = ["HLCConfig", "HLCEnv"]


@dataclass
class HLCConfig:
    """HLC settings; lengths in LLC (control) steps unless named otherwise."""

    llc_steps: int = 5
    w_text: float = 1.0
    w_latent: float = 0.1
    # reward for each HLC step a world does not fall during (ours; 0 is the paper's reward). CLIP's
    # cosine between a person and any text sits at ~0.2-0.3, so under CLIP staying up earns reward
    # and a fall or a similarity-drop reset forfeits it. The offline scorer's cosine is 0 for every
    # pose that shows none of the text's posecodes (median over the mocap 0.04-0.2 for the paper's
    # first five instructions), and a reset lands in a mocap frame that scores about the average:
    # there a fall costs little and can pay. The bonus gives back the incentive to stay up; on the
    # CPU table 0.2 cut falls from 42% to 36% but lowered the scores (README), so it is off
    alive_bonus: float = 0.0
    latent_candidates: int = 128
    early_termination: bool = True
    drop_patience: int = 8
    drop_reset_prob: float = 0.8
    # > 0: the LLC gets normalize(softmax(z . L / t) @ L) over its latent set L instead of z, a soft
    # nearest latent, and the latent prior scores that latent (ours; 0: z itself, as the paper). The
    # LLC was trained on encoder latents only; a policy's z sat as far from that set as a random
    # direction (nearest cosine ~0.3) and made it fall, and exp(-4 ||z - z_hat||) is ~0.01 there,
    # too flat to pull z back
    manifold_temperature: float = 0.0
    # > 0: Gaussian noise of this std [rad] on the LLC's mean actions (PD targets), as the LLC's training
    # sampled them (exp(-2.9) = 0.055; the shipped LLC's last fine-tune 0.02). Driven by its mean actions the
    # session-21 LLC barely moved; sampled, it moved about three times as much (eval-llc --action-std, README).
    # 0: the mean actions
    llc_action_std: float = 0.0
    seed: int = 0


def sample_llc_actions(mean: torch.Tensor, std: float, generator: torch.Generator) -> torch.Tensor:
    """The LLC's mean actions with Gaussian noise of ``std`` added (as its training sampled them); ``std`` 0: ``mean``."""
    return mean if std <= 0 else mean + std * torch.randn(mean.shape, device=mean.device, generator=generator)


class HLCEnv(VecEnv):
    """Latent actions (num_envs, latent_dim) at 1/llc_steps of the control rate; observations = humanoid observations
    (then the scene object's, with ``scene_object``)."""

    def __init__(self, env: HumanoidEnv, llc, scorer, text: str, cfg: HLCConfig | None = None, text_reward=None,
                 scene_object=None):  # fmt: skip
        from ..rewards.variants import Cosine

        self.env, self.llc, self.scorer = env, llc, scorer
        self.scene_object = scene_object
        self.text_reward = text_reward or Cosine()
        self.cfg_hlc = cfg or HLCConfig()
        self.cfg = env.cfg
        if hasattr(llc, "check_env"):
            llc.check_env(env)
        self.num_envs = env.num_envs
        self.num_actions = llc.latent_dim
        self.device = env.device
        self.max_episode_length = -(-env.max_episode_length // self.cfg_hlc.llc_steps)
        self._episode_length = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(self.cfg_hlc.seed)
        if self.cfg_hlc.llc_action_std < 0:
            raise ValueError(f"llc_action_std must be >= 0, not {self.cfg_hlc.llc_action_std}")
        # its own stream, so the other draws (nearest latents, drop-rule coins) do not change with the noise
        self._action_noise = torch.Generator(device=self.device).manual_seed(self.cfg_hlc.seed + 1)
        self.llc_latents = llc.latents.to(self.device)
        self.set_text(text)
        self.drop_count = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.recorder: list[torch.Tensor] | None = None  # set to a list to record body poses every LLC step
        self._body_index = torch.as_tensor(env.sim.body_index_np, dtype=torch.long, device=self.device)
        if scene_object is not None:  # recorded poses: the humanoid's bodies, then the scene's
            scene = torch.as_tensor(env.sim.scene_body_index_np, dtype=torch.long, device=self.device)
            self._body_index = torch.cat((self._body_index, scene))
        self.body_names = list(env.spec.body_names) + (list(env.sim.scene_body_names) if scene_object is not None else [])

    def set_text(self, text: str) -> None:
        """Reward (and score) ``text`` from now on: its features are computed once, here."""
        if not text or not text.strip():
            raise ValueError("the instruction text is empty")
        self.text = text
        self.text_features = F.normalize(self.scorer.text_features([text]).to(self.device).float(), dim=-1)  # (1, D)
        self.similarity = self._similarity()[1]
        self._drop_baseline = self.similarity.clone()  # what the next step's similarity is compared with

    def body_poses(self) -> torch.Tensor:
        """(N, bodies, 7) canonical body origins and rotations (xyzw) of every world, world frame (with a
        scene, its bodies follow the humanoid's: ``body_names``)."""
        return wp.to_torch(self.env.sim.views.body_q)[:, self._body_index].clone()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        """HLC steps into the episode; the humanoid env's counter (LLC steps), which times the episode
        out, follows, so rsl-rl's ``init_at_random_ep_len`` spreads the time-outs."""
        self._episode_length.copy_(value)
        llc = (value.to(self.device).long() * self.cfg_hlc.llc_steps).clamp(0, self.env.max_episode_length - 1)
        self.env.episode_length_buf = llc.to(self.env.episode_length_buf.dtype)

    def _similarity(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(agent features (N, D) unit, cosine to the text (N,))."""
        f = F.normalize(self.scorer.agent_features(self.env).to(self.device).float(), dim=-1)
        return f, (f @ self.text_features.T).squeeze(-1)

    def nearest_llc_latent(self, z: torch.Tensor) -> torch.Tensor:
        """(N, D) for each z the closest of ``latent_candidates`` latents drawn from the LLC's set."""
        k = min(self.cfg_hlc.latent_candidates, len(self.llc_latents))
        idx = torch.randint(len(self.llc_latents), (z.shape[0], k), device=self.device, generator=self.generator)
        cand = self.llc_latents[idx]  # (N, k, D)
        best = (cand - z[:, None]).norm(dim=-1).argmin(dim=-1)
        return cand[torch.arange(z.shape[0], device=self.device), best]

    def llc_latent(self, z: torch.Tensor) -> torch.Tensor:
        """(N, D) the latent the LLC is given for the policy's unit z (see ``manifold_temperature``)."""
        t = self.cfg_hlc.manifold_temperature
        if not t:
            return z
        w = torch.softmax(z @ self.llc_latents.T / t, dim=-1)
        return F.normalize(w @ self.llc_latents, dim=-1)

    def get_observations(self) -> TensorDict:
        obs = self.env.obs_t.clone()
        if self.scene_object is not None:
            root = wp.to_torch(self.env.root_pos), wp.to_torch(self.env.root_rot)
            obs = torch.cat((obs, self.scene_object.observations(*root)), dim=-1)
        return TensorDict({"policy": obs}, batch_size=[self.num_envs], device=self.device)

    def reset(self) -> TensorDict:
        self.env.reset()
        self._episode_length.zero_()
        self.drop_count.zero_()
        self.similarity.copy_(self._similarity()[1])
        self._drop_baseline.copy_(self.similarity)
        self.text_reward.reset(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        return self.get_observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        c = self.cfg_hlc
        z = self.llc_latent(F.normalize(actions.to(self.device).float(), dim=-1))
        done = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        timeout, fell = torch.zeros_like(done), torch.zeros_like(done)
        # of this step's LLC steps, how many ended in the episode: a world that finished in LLC step i
        # was reset in it, so its state after that step (and a recorded frame) is the next episode's
        in_episode = torch.full((self.num_envs,), c.llc_steps, dtype=torch.long, device=self.device)
        for i in range(c.llc_steps):
            actions = sample_llc_actions(self.llc.act(self.env.obs_t, z), c.llc_action_std, self._action_noise)
            _, _, d, extras = self.env.step(actions)
            if self.recorder is not None:
                self.recorder.append(self.body_poses())
            fell |= d & ~extras["time_outs"] & ~done  # the humanoid env's termination: a fall (or divergence)
            timeout |= extras["time_outs"] & ~done
            in_episode = torch.where(d & ~done, torch.full_like(in_episode, i), in_episode)
            done |= d
        timeout &= done
        feats, sim = self._similarity()
        self.text_reward.reset(done)
        r_text = self.text_reward(feats, self.text_features[0], root_lin_vel=wp.to_torch(self.env.root_lin_vel))
        # a world that finished during these steps has been reset: its features are of the new first
        # state, not of what the policy did, so its text reward is withheld for this step
        r_text = torch.where(done, torch.zeros_like(r_text), r_text)
        z_hat = self.nearest_llc_latent(z)
        reward = c.w_text * r_text + c.w_latent * torch.exp(-4.0 * (z - z_hat).norm(dim=-1)) + c.alive_bonus * (~fell).float()
        dropped = (sim < self._drop_baseline) & ~done
        self.drop_count.copy_(torch.where(dropped, self.drop_count + 1, torch.zeros_like(self.drop_count)))
        self._episode_length += 1
        cut = None
        if c.early_termination:  # masks, not index lists: no host sync per step on a GPU
            hit = self.drop_count >= c.drop_patience
            self.drop_count.masked_fill_(hit, 0)
            coin = torch.rand(self.num_envs, device=self.device, generator=self.generator) < c.drop_reset_prob
            cut = hit & coin
            self.env.reset(cut)
            self.text_reward.reset(cut)
            done |= cut
        self._episode_length.masked_fill_(done, 0)
        self.drop_count.masked_fill_(done, 0)
        self.similarity.copy_(sim)
        # scoring the cut worlds' new starts would render and encode every world again (with 1024 worlds
        # some are cut nearly every step): their first step compares with nothing, so cannot drop
        self._drop_baseline.copy_(sim)
        if cut is not None:
            self._drop_baseline.masked_fill_(cut, float("-inf"))
        extras = {"time_outs": timeout, "fell": fell, "llc_steps_in_episode": in_episode, "log": {"/similarity": sim.mean(), "/reward_text": (c.w_text * r_text).mean()}}
        drift = getattr(self.scorer, "drift_cosine", None)
        if drift is not None:  # the state projection's agreement with the real scorer, when it was last checked
            extras["log"]["/projection_drift_cosine"] = drift
        return self.get_observations(), reward, done, extras

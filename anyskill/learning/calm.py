"""CALM on rsl-rl: PPO for pi(a | s, z) plus a motion encoder and a conditional discriminator.

``CALM`` is a ``rsl_rl.algorithms.PPO`` subclass, chosen with ``{"class_name":
"anyskill.learning.calm:CALM"}`` in the runner config; it needs a ``LatentEnv``. On
construction it builds E and D from the env's feature layout and the reference motions, and
attaches to the env the style reward -log(1 - D(window | z)) and the latent sampler (E of
random motion windows). During the rollout it keeps a sample of the policy's discriminator
windows; after each PPO update it trains D (ternary loss + gradient penalty on real inputs)
and E (alignment + uniformity; D sees E's latents through a stop-gradient), with AMP's
regularisers on D (squared weights of its logit layer, weight decay on all its weights), on minibatches of
policy windows and fresh motion windows. E, D and their optimiser are saved in the rsl-rl
checkpoint. ``policy_warmup_updates`` > 0 holds the policy for a run's first updates, while a fresh
critic and D catch up with a policy that starts trained (``train-llc --init-from``). ``slow_clip_weight`` > 0
adds a fourth class to D's loss: the clips played slower (0 to ``slow_clip_max_rate`` times their speed), as fakes;
``policy_replay_size`` > 0 keeps a replay of earlier rollouts' policy windows, half of D's policy minibatch.
``hard_start_share`` > 0 draws that share of the reference starts from clips by their episodes' fall rates
(``start_mining``), updated once per update.
"""

from __future__ import annotations

import time

import torch
from tensordict import TensorDict

from rsl_rl.algorithms import PPO
from rsl_rl.utils import reduce_gradients_in_buckets

from . import calm_losses as L
from .motion_features import MotionFeatures
from .networks import ConditionalDiscriminator, FeatureNormalizer, MotionEncoder
from .start_mining import FallWeightedStarts

__all__ = ["CALM", "TimeBudgetReached"]

SLOW_CLIPS_LOGGED = 256  # slowed clips D is measured on per minibatch when they are not trained on
REPLAY_ROLLOUTS = 8  # a replay of policy windows spans about this many rollouts (CALM.policy_replay_size)


class TimeBudgetReached(Exception):
    """Raised at the start of an update once ``CALM.deadline`` (time.time()) has passed."""


class CALM(PPO):
    """PPO + CALM's encoder/discriminator. Extra config keys are the keyword arguments below."""

    def __init__(self, actor, critic, storage, *, latent_dim: int = 64, encoder_window: int = 30,
                 encoder_hidden_dims=(1024, 1024, 512), discriminator_hidden_dims=(1024, 1024, 512),
                 discriminator_learning_rate: float = 2e-5, gradient_penalty_weight: float = 5.0,
                 discriminator_logit_reg: float = 0.01, discriminator_weight_decay: float = 1e-4,
                 alignment_weight: float = 0.1, uniformity_weight: float = 0.05, discriminator_batch_size: int = 4096,
                 discriminator_updates: int = 8, policy_window_buffer: int = 65536, style_reward_scale: float = 1.0,
                 policy_warmup_updates: int = 0, slow_clip_weight: float = 0.0, slow_clip_max_rate: float = 0.5,
                 policy_replay_size: int = 0, hard_start_share: float = 0.0, **ppo_kwargs):
        super().__init__(actor, critic, storage, **ppo_kwargs)
        self.calm_cfg = dict(latent_dim=latent_dim, encoder_window=encoder_window, encoder_hidden_dims=tuple(encoder_hidden_dims),
                             discriminator_hidden_dims=tuple(discriminator_hidden_dims))
        self.discriminator_learning_rate = discriminator_learning_rate
        self.gradient_penalty_weight = gradient_penalty_weight
        self.discriminator_logit_reg = discriminator_logit_reg
        self.discriminator_weight_decay = discriminator_weight_decay
        self.alignment_weight = alignment_weight
        self.uniformity_weight = uniformity_weight
        self.discriminator_batch_size = discriminator_batch_size
        self.discriminator_updates = discriminator_updates
        self.policy_window_buffer = policy_window_buffer
        self.style_reward_scale = style_reward_scale
        if policy_warmup_updates < 0:
            raise ValueError(f"policy_warmup_updates must be >= 0, got {policy_warmup_updates}")
        self.policy_warmup_updates = policy_warmup_updates  # updates of this process that hold the policy (see update)
        if slow_clip_weight < 0 or not 0 <= slow_clip_max_rate < 1:
            raise ValueError(f"slow_clip_weight must be >= 0 and slow_clip_max_rate in [0, 1), got {slow_clip_weight}, "
                             f"{slow_clip_max_rate}")
        self.slow_clip_weight = slow_clip_weight  # > 0: the clips played slower are a further fake class of D
        self.slow_clip_max_rate = slow_clip_max_rate
        if policy_replay_size < 0:
            raise ValueError(f"policy_replay_size must be >= 0, got {policy_replay_size}")
        self.policy_replay_size = policy_replay_size  # > 0: half of D's policy windows come from earlier rollouts
        if not 0.0 <= hard_start_share <= 1.0:
            raise ValueError(f"hard_start_share must be in [0, 1], got {hard_start_share}")
        self.hard_start_share = hard_start_share  # > 0: that share of reference starts drawn by the clips' fall rates
        self.start_mining: FallWeightedStarts | None = None
        self.progress = None  # an optional tqdm bar, advanced once per update
        self.updates_done = 0  # updates finished in this process (what an interrupted run saves)
        self.deadline: float | None = None  # wall-clock time after which update() stops the run
        self.encoder = self.discriminator = self.calm_optimizer = self.motion = None

    # ----------------------------------------------------------------------------- construction
    @staticmethod
    def construct_algorithm(obs: TensorDict, env, cfg: dict, device: str) -> CALM:
        alg = PPO.construct_algorithm(obs, env, cfg, device)
        if not isinstance(alg, CALM):
            raise TypeError(f"algorithm class_name must name CALM, got {type(alg).__name__}")
        alg.attach(env)
        return alg

    def attach(self, latent_env) -> None:
        """Build E and D for ``latent_env`` (a LatentEnv over a HumanoidEnv with a MotionLib) and hook them in."""
        base = latent_env.env
        if base.motion_lib is None:
            raise ValueError("CALM needs reference motions: build the HumanoidEnv with a MotionLib")
        c = self.calm_cfg
        if latent_env.latent_dim != c["latent_dim"]:
            raise ValueError(f"LatentEnv latent_dim {latent_env.latent_dim} != CALM latent_dim {c['latent_dim']}")
        self.motion = MotionFeatures(base.motion_lib, base, device=self.device)
        norm = FeatureNormalizer(self.motion.mean, self.motion.std)
        self.disc_window = latent_env.disc_window
        self.encoder = MotionEncoder(norm, c["encoder_window"], c["latent_dim"], c["encoder_hidden_dims"]).to(self.device)
        self.discriminator = ConditionalDiscriminator(norm, self.disc_window, c["latent_dim"], c["discriminator_hidden_dims"]).to(self.device)
        self.calm_optimizer = torch.optim.Adam(self._calm_parameters(), lr=self.discriminator_learning_rate)
        if self.is_multi_gpu:
            self._broadcast_calm()
        steps = self.storage.num_transitions_per_env
        self._keep_per_step = max(1, min(latent_env.num_envs, self.policy_window_buffer // steps))
        self._policy_windows = torch.zeros(steps * self._keep_per_step, self.disc_window, self.motion.num_features, device=self.device)
        self._policy_latents = torch.zeros(steps * self._keep_per_step, c["latent_dim"], device=self.device)
        self._policy_sources = torch.full((steps * self._keep_per_step, 2), -1, dtype=torch.long, device=self.device)
        self._policy_valid = torch.zeros(steps * self._keep_per_step, dtype=torch.bool, device=self.device)
        self._buffer_step = 0
        r = self.policy_replay_size
        self._replay_windows = torch.zeros(r, self.disc_window, self.motion.num_features, device=self.device)
        self._replay_latents = torch.zeros(r, c["latent_dim"], device=self.device)
        self._replay_sources = torch.full((r, 2), -1, dtype=torch.long, device=self.device)
        self._replay_count = self._replay_next = 0
        if self.hard_start_share > 0:
            self.start_mining = FallWeightedStarts(base.motion_lib.weights.to(self.device), self.hard_start_share)
            self._start_env = base
        latent_env.reward_fn = self.style_reward
        latent_env.latent_sampler = self.sample_latents
        latent_env.reference_rows = self.motion.rows_before
        latent_env.reset()

    def _deadline_passed(self) -> bool:
        """Rank 0's clock decides for every rank, so all stop at the same iteration."""
        if self.deadline is None:
            return False
        passed = torch.tensor(float(time.time() > self.deadline), device=self.device)
        if self.is_multi_gpu:
            torch.distributed.broadcast(passed, src=0)
        return bool(passed.item())

    def _calm_parameters(self) -> list[torch.nn.Parameter]:
        return list(self.encoder.net.parameters()) + list(self.discriminator.net.parameters())

    def _broadcast_calm(self) -> None:
        for module in (self.encoder, self.discriminator):
            for tensor in module.state_dict().values():
                torch.distributed.broadcast(tensor, src=0)

    def broadcast_parameters(self) -> None:
        """Rank 0's actor, critic, encoder and discriminator weights to every rank."""
        super().broadcast_parameters()
        if self.encoder is not None:
            self._broadcast_calm()

    # ----------------------------------------------------------------------------- hooks
    @torch.no_grad()
    def style_reward(self, windows: torch.Tensor, latents: torch.Tensor) -> torch.Tensor:
        """(N,) scale * -log(1 - D(windows | latents))."""
        return self.style_reward_scale * L.style_reward(self.discriminator(windows, latents))

    @torch.no_grad()
    def sample_latents(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(n, latent_dim) E(random motion windows), and (n, 2) their (clip, start frame)."""
        windows, clips, starts = self.motion.sample_windows(n, self.encoder.window)
        return self.encoder(windows), torch.stack((clips, starts), dim=-1)

    def process_env_step(self, obs, rewards, dones, extras) -> None:
        k = self._keep_per_step
        rows = slice(self._buffer_step * k, (self._buffer_step + 1) * k)
        pick = torch.randperm(rewards.shape[0], device=self.device)[:k]
        self._policy_windows[rows] = extras["disc_windows"][pick].to(self.device)
        self._policy_latents[rows] = extras["latents"][pick].to(self.device)
        self._policy_sources[rows] = extras["latent_source"][pick].to(self.device)
        self._policy_valid[rows] = extras["disc_valid"][pick].to(self.device)
        self._buffer_step += 1
        if self.start_mining is not None:
            ended = dones.to(self.device).bool()
            self.start_mining.record(extras["episode_start_clip"].to(self.device), ended,
                                     ended & ~extras["time_outs"].to(self.device).bool(),
                                     extras["episode_steps"].to(self.device), self._start_env.cfg.termination_min_steps)
        super().process_env_step(obs, rewards, dones, extras)

    # ----------------------------------------------------------------------------- training
    def _real_batch(self, n: int):
        """Motion windows for D (the last K frames of an encoder window) and their clips' latents."""
        m, we, k = self.motion, self.encoder.window, self.disc_window
        clips = m.sample_clips(n)
        starts = m.sample_starts(clips, we)
        enc_windows = m.windows(clips, starts, we)
        disc_starts = starts + max(we - k, 0)
        disc_windows = m.windows(clips, disc_starts, k)
        other = m.windows(clips, m.sample_starts(clips, we), we)  # a second window of the same clip
        return enc_windows, other, disc_windows, clips, disc_starts

    @torch.no_grad()
    def _latent_now(self, sources: torch.Tensor, stored: torch.Tensor) -> torch.Tensor:
        """Policy windows' latents as the current E encodes their motion windows ``sources`` (n, 2) (CALM
        re-encodes them: the latent a world was given came from an E up to a few updates older, a difference
        between policy and real pairs that D could learn instead of the motion); ``stored`` where there is no source."""
        known = sources[:, 0] >= 0
        windows = self.motion.windows(sources[:, 0].clamp_min(0), sources[:, 1].clamp_min(0), self.encoder.window)
        return torch.where(known[:, None], self.encoder(windows), stored)

    def _policy_latent_now(self, idx: torch.Tensor) -> torch.Tensor:
        """``_latent_now`` of this rollout's kept windows ``idx``."""
        return self._latent_now(self._policy_sources[idx], self._policy_latents[idx])

    def _policy_batch(self, valid: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(windows, latents) of ``n`` policy windows for D: drawn from this rollout's ``valid`` ones, half of them
        from the replay of earlier rollouts once it holds any (AMP's and CALM's replay buffer: D keeps seeing
        what the policy did a few updates ago, and the policy cannot win reward by moving back to it)."""
        n_old = n // 2 if self._replay_count else 0
        idx = valid[torch.randint(valid.numel(), (n - n_old,), device=self.device)]
        windows, latents = self._policy_windows[idx], self._policy_latent_now(idx)
        if n_old:
            old = torch.randint(self._replay_count, (n_old,), device=self.device)
            windows = torch.cat((windows, self._replay_windows[old]))
            latents = torch.cat((latents, self._latent_now(self._replay_sources[old], self._replay_latents[old])))
        return windows, latents

    def _store_replay(self, valid: torch.Tensor) -> None:
        """Copy a random sample of this rollout's valid windows into the replay ring (it spans about
        ``REPLAY_ROLLOUTS`` rollouts)."""
        r = self.policy_replay_size
        if not r or not valid.numel():
            return
        k = min(valid.numel(), max(1, r // REPLAY_ROLLOUTS))
        pick = valid[torch.randperm(valid.numel(), device=self.device)[:k]]
        rows = (self._replay_next + torch.arange(k, device=self.device)) % r
        self._replay_windows[rows] = self._policy_windows[pick]
        self._replay_latents[rows] = self._policy_latents[pick]
        self._replay_sources[rows] = self._policy_sources[pick]
        self._replay_next = (self._replay_next + k) % r
        self._replay_count = min(r, self._replay_count + k)

    def calm_update(self) -> dict[str, float]:
        """Train D and E for ``discriminator_updates`` minibatches; returns mean losses and accuracies."""
        valid = self._policy_valid.nonzero(as_tuple=False).flatten()
        if valid.numel() == 0:
            valid = torch.arange(self._policy_valid.numel(), device=self.device)
        totals: dict[str, torch.Tensor] = {}
        for _ in range(self.discriminator_updates):
            n = min(self.discriminator_batch_size, valid.numel())
            policy_windows, policy_latents = self._policy_batch(valid, n)
            enc_a, enc_b, real, clips, disc_starts = self._real_batch(n)
            z_a, z_b = self.encoder(enc_a), self.encoder(enc_b)
            z_real = z_a.detach()
            mismatch_z = torch.roll(z_real, 1, 0)
            same = clips == torch.roll(clips, 1, 0)
            # the penalty is on D's normalised inputs (as AMP's): on raw features it weighed each by
            # 1/std^2, on average 120x, and most on the features that vary least
            real_x = self.discriminator.normalize(real).requires_grad_(True)
            logit_real = self.discriminator.logit(real_x, z_real)
            logit_policy = self.discriminator(policy_windows, policy_latents)
            logit_mismatch = self.discriminator.logit(real_x.detach()[~same], mismatch_z[~same])
            disc_loss, acc = L.ternary_discriminator_loss(logit_real, logit_policy, logit_mismatch)
            slow_loss, slow_stats = self._slow_clip_term(real, z_real, clips, disc_starts)
            disc_loss = disc_loss + self.slow_clip_weight * slow_loss
            acc.update(slow_stats)
            gp = L.gradient_penalty(logit_real, real_x)
            align = L.alignment_loss(z_a, z_b)
            uniform = L.uniformity_loss(z_a)
            logit_reg, weight_decay = L.discriminator_weight_penalties(self.discriminator.net)
            loss = (disc_loss + self.gradient_penalty_weight * gp + self.discriminator_logit_reg * logit_reg
                    + self.discriminator_weight_decay * weight_decay + self.alignment_weight * align + self.uniformity_weight * uniform)
            self.calm_optimizer.zero_grad()
            loss.backward()
            if self.is_multi_gpu:  # average E's and D's gradients over ranks, as rsl-rl does the actor's
                reduce_gradients_in_buckets(self._calm_parameters(), self.gpu_world_size, self.grad_reduce_bucket_mb)
            self.calm_optimizer.step()
            stats = {"disc": disc_loss, "grad_penalty": gp, "disc_logit_weights": logit_reg, "align": align, "uniform": uniform, **acc}
            for key, value in stats.items():  # summed on the device: one host sync per update, not per value
                totals[key] = totals.get(key, 0.0) + value.detach() / self.discriminator_updates
        self._store_replay(valid)
        return {key: float(value) for key, value in zip(totals, torch.stack(list(totals.values())).tolist())}

    def _slow_clip_term(self, real, z_real, clips, starts) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """D's loss on slowed clips as fakes, and its accuracy and style reward on them (logged at any weight).

        A slowed clip is a real window played at a rate drawn from [0, ``slow_clip_max_rate``] of its speed (0:
        a still pose), paired with its clip's latent. D trained on the three classes alone pays a still pose most
        of what it pays the clip (README, "What D pays for"), and the LLC plays its clips at about a quarter of
        their speed. Only the faster half of the batch's windows gives slowed clips: a clip that barely moves
        is not a fake of itself."""
        m = self.motion
        vel = torch.cat([real[..., cols] for cols in m.velocity_columns], -1)
        std = torch.cat([m.std[cols] for cols in m.velocity_columns])
        speed = (vel / std).pow(2).mean((1, 2))
        half = max(1, speed.numel() // 2)
        moving = speed.argsort(descending=True)[:half]  # the faster half
        if self.slow_clip_weight == 0:  # logged only: a random sample of it, to cost little
            moving = moving[torch.randperm(half, device=self.device)[:SLOW_CLIPS_LOGGED]]
        rates = torch.rand(moving.numel(), device=self.device) * self.slow_clip_max_rate
        slow = m.slowed_windows(clips[moving], starts[moving], real.shape[1], rates)
        with torch.set_grad_enabled(self.slow_clip_weight > 0 and torch.is_grad_enabled()):
            logit = self.discriminator(slow, z_real[moving])
        loss = L.fake_loss(logit) if self.slow_clip_weight > 0 else logit.detach().sum() * 0.0
        with torch.no_grad():
            stats = {"acc_slow": (logit < 0).float().mean(), "style_slow": L.style_reward(logit).mean()}
        return loss, stats

    def update(self) -> dict[str, float]:
        if self._deadline_passed():
            raise TimeBudgetReached
        if self.updates_done < self.policy_warmup_updates:
            loss_dict = self._update_holding_policy()
        else:
            loss_dict = super().update()
        loss_dict.update(self.calm_update())
        if self.start_mining is not None:
            loss_dict.update(self._update_start_weights())
        self._buffer_step = 0
        self.updates_done += 1
        if self.progress is not None:
            self.progress.update(1)
        return loss_dict

    def _update_start_weights(self) -> dict[str, float]:
        """New reference-start weights from the fall counts; logs the largest weight against the library's and
        the highest clip fall rate."""
        weights = self.start_mining.update()
        self._start_env.set_start_weights(weights)
        ratio, rate = (weights / self.start_mining.base).max(), self.start_mining.fall_rates().max()
        return {"start_weight_max_ratio": float(ratio), "start_fall_rate_max": float(rate)}

    def _update_holding_policy(self) -> dict[str, float]:
        """PPO's update with the actor held: the critic learns, the policy (weights, observation normaliser) and
        its optimiser state stay as they were. A run warm-started from an exported LLC (``--init-from``) has a
        fresh critic and discriminator; their first advantages and rewards are noise, and PPO steps taken on
        them pull the policy away from what it had learned before they can tell it anything."""
        held = {key: value.clone() for key, value in self.actor.state_dict().items()}
        params = list(self.actor.parameters())
        flags = [p.requires_grad for p in params]
        for p in params:
            p.requires_grad_(False)  # no gradient: Adam neither steps nor updates its moments for these
        try:
            return super().update()
        finally:
            for p, flag in zip(params, flags):
                p.requires_grad_(flag)
            self.actor.load_state_dict(held)  # the normaliser's statistics, which update() moved

    # ----------------------------------------------------------------------------- checkpoints
    def train_mode(self) -> None:
        super().train_mode()
        if self.encoder is not None:
            self.encoder.train()
            self.discriminator.train()

    def eval_mode(self) -> None:
        super().eval_mode()
        if self.encoder is not None:
            self.encoder.eval()
            self.discriminator.eval()

    def save(self) -> dict:
        saved = super().save()
        saved["encoder_state_dict"] = self.encoder.state_dict()
        saved["discriminator_state_dict"] = self.discriminator.state_dict()
        saved["calm_optimizer_state_dict"] = self.calm_optimizer.state_dict()
        saved["calm_cfg"] = dict(self.calm_cfg, disc_window=self.disc_window)
        if self.start_mining is not None:
            saved["start_mining"] = self.start_mining.state_dict()
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if load_cfg is None or load_cfg.get("calm", True):
            self.encoder.load_state_dict(loaded_dict["encoder_state_dict"], strict=strict)
            self.discriminator.load_state_dict(loaded_dict["discriminator_state_dict"], strict=strict)
            if load_cfg is None or load_cfg.get("optimizer"):
                self.calm_optimizer.load_state_dict(loaded_dict["calm_optimizer_state_dict"])
        if self.start_mining is not None and "start_mining" in loaded_dict:  # the run's counts, and its start weights
            self.start_mining.load_state_dict({k: v.to(self.device) for k, v in loaded_dict["start_mining"].items()})
            self._start_env.set_start_weights(self.start_mining.weights())
        return load_iteration

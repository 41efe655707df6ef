"""The low-level controller task: CALM on all clips, reference-state init, 300-step episodes.

``make_config`` returns the env config and the rsl-rl runner config (a plain nested dict)
that ``anyskill train-llc`` uses. Hyper-parameters start from CALM's table (gamma 0.99,
GAE 0.95, clip 0.2, lr 2e-5, fixed action std exp(-2.9), D's logit regulariser 0.01 and weight
decay 1e-4, style reward scale 2); changes for our scale are noted. The first 3-minute GPU run
used a discriminator learning rate of 1e-4 without the two regularisers and style scale 1,
and D overpowered the policy (accuracy on policy windows 0.998). Since session 35 the defaults are the recipe that
trained an LLC from scratch there (16,384 worlds on a GPU, 8 minibatches, 2 D updates per iteration; before: 4096,
4 and 8). The fixed action std stays CALM's: from scratch at 0.02 the policy never learned to stand. ``anyskill
train-llc --set KEY=VALUE`` changes one of these for a run (``anyskill.overrides``).
"""

from __future__ import annotations

import math

from anyskill.envs import FALL_HEAD_HEIGHT, EnvConfig
from anyskill.sim import SimConfig

__all__ = ["make_config"]


def make_config(*, num_envs: int = 4096, device: str | None = None, seed: int = 0,
                fall_head_height: float = FALL_HEAD_HEIGHT, fall_rule_armed: bool = False) -> tuple[EnvConfig, dict, dict]:  # fmt: skip
    """(env_cfg, latent_cfg, train_cfg) for ``num_envs`` worlds; ``fall_head_height``: the head height under
    which an episode ends as a fall (``anyskill.envs.DOWN_HEAD_HEIGHT``, 0.5 m, also ends a humanoid that
    lies on its side: at 0.15 m it collects style reward lying there, and the LLC learns to). ``train-llc``
    trains with 0.5 m; the default here, the paper's 0.15 m, is the rule eval-llc measures falls by.
    ``fall_rule_armed``: a body's height counts only once it has been above it in the episode
    (``EnvConfig.fall_rule_armed``), so a start from a crawl frame under 0.5 m is not a fall at once."""
    env_cfg = EnvConfig(
        sim=SimConfig(num_worlds=num_envs, device=device),
        episode_length=300,
        reset_mode="reference",
        reference_init_prob=1.0,
        # falls: the head, torso or pelvis near the ground (crawling clips keep them above 0.15-0.25 m)
        min_body_height={"head": fall_head_height, "torso": 0.15, "pelvis": 0.1},
        fall_rule_armed=fall_rule_armed,
        seed=seed,
    )
    latent_cfg = {"latent_dim": 64, "disc_window": 10, "latent_steps_min": 30, "latent_steps_max": 150, "seed": seed}
    hidden = [1024, 1024, 512]
    train_cfg = {
        "num_steps_per_env": 32,
        "save_interval": 50,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "logger": "tensorboard",
        "check_for_nan": True,
        "algorithm": {
            "class_name": "anyskill.learning.calm:CALM",
            "num_learning_epochs": 5,
            "num_mini_batches": 8,  # 65k samples per Adam step at train-llc's 16,384 worlds (session 33's recipe)
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "value_loss_coef": 1.0,
            "entropy_coef": 0.0,
            "learning_rate": 2e-5,
            "max_grad_norm": 1.0,
            "schedule": "fixed",
            "desired_kl": 0.01,
            "latent_dim": latent_cfg["latent_dim"],
            "encoder_window": 30,
            "encoder_hidden_dims": hidden,
            "discriminator_hidden_dims": hidden,
            "discriminator_learning_rate": 2e-5,  # the paper's single learning rate (1e-4 let D overpower the policy)
            "gradient_penalty_weight": 5.0,
            "discriminator_logit_reg": 0.01,  # AMP / CALM regularisers on D
            "discriminator_weight_decay": 1e-4,
            "alignment_weight": 0.1,
            "uniformity_weight": 0.05,
            "discriminator_batch_size": 4096,
            "discriminator_updates": 2,  # D steps per iteration: 8 until session 35 (a fresh D passes 0.99 on policy windows either way)
            "policy_window_buffer": 65536,
            "style_reward_scale": 2.0,  # CALM's disc_reward_scale
            "policy_warmup_updates": 0,  # > 0: the first updates train critic, D and E only (for --init-from runs)
            "slow_clip_weight": 0.0,  # > 0: the clips played slower are a further fake class of D (logged at any weight)
            "slow_clip_max_rate": 0.5,  # their rates: uniform in [0, this] times the clip's speed (0: a still pose)
            "policy_replay_size": 0,  # > 0: windows of earlier rollouts kept for D (half its policy minibatch), as AMP/CALM do
            "hard_start_share": 0.0,  # > 0: that share of reference starts drawn by the start clips' fall rates (PHC's mining)
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": hidden,
            "activation": "relu",
            "obs_normalization": True,
            "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": math.exp(-2.9), "learn_std": False},
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "relu", "obs_normalization": True},
    }
    return env_cfg, latent_cfg, train_cfg


"""Environments: the vectorized humanoid, and the wrappers the LLC (latents) and HLC (text reward) learn on."""

from .hlc_env import HLCConfig, HLCEnv
from .humanoid_env import DOWN_HEAD_HEIGHT, FALL_HEAD_HEIGHT, EnvConfig, HumanoidEnv
from .latent_env import LatentEnv

__all__ = ["DOWN_HEAD_HEIGHT", "FALL_HEAD_HEIGHT", "EnvConfig", "HumanoidEnv", "LatentEnv", "HLCConfig", "HLCEnv"]

"""Environments: the vectorized humanoid (and, later, wrappers for the LLC and HLC learners)."""

from .humanoid_env import EnvConfig, HumanoidEnv
from .latent_env import LatentEnv

__all__ = ["EnvConfig", "HumanoidEnv", "LatentEnv"]

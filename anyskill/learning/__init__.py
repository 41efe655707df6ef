"""Learners: CALM's low-level controller on rsl-rl (and, later, the text-conditioned high-level policy)."""

from .calm import CALM
from .runner import AtomicRunner, latest_checkpoint, slim_checkpoint, train_llc

__all__ = ["CALM", "AtomicRunner", "latest_checkpoint", "slim_checkpoint", "train_llc"]

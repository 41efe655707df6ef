"""Test setup: CPU only, one torch thread, quiet Warp, the checkout importable without install."""

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
torch.set_num_threads(1)

import warp as wp  # noqa: E402

wp.config.quiet = True

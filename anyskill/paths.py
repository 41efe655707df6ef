"""Where anyskill finds its data and assets.

The motion clips and the MJCF humanoid are research-only releases that are never copied into
the repo: they are read from ``$ANYSKILL_DATA``, or by default from ``../shared/data`` beside
the checkout (then beside the working directory).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["REPO_ROOT", "DataNotFoundError", "data_root", "humanoid_usd_path", "humanoid_mjcf_path", "scenes_dir"]

REPO_ROOT = Path(__file__).resolve().parent.parent
"""The checkout (or install prefix) that holds ``anyskill/``, ``assets_usd/`` and ``kernels/``."""


class DataNotFoundError(FileNotFoundError):
    """The data folder (motions, MJCF asset) is missing; the message names the path and ANYSKILL_DATA."""


def data_root() -> Path:
    """The data folder: ``$ANYSKILL_DATA`` if set, else ``../shared/data`` beside the repo or the cwd."""
    env = os.environ.get("ANYSKILL_DATA")
    if env:
        root = Path(env).expanduser()
        if not root.is_dir():
            raise DataNotFoundError(f"data folder {root} (from ANYSKILL_DATA) does not exist")
        return root
    candidates = [REPO_ROOT.parent / "shared" / "data", Path.cwd().parent / "shared" / "data"]
    for root in candidates:
        if root.is_dir():
            return root
    raise DataNotFoundError(
        f"data folder not found at {candidates[0]}: set ANYSKILL_DATA to the folder holding motions/ and assets/"
    )


def humanoid_usd_path() -> Path:
    """The project's humanoid, written by ``scripts/make_humanoid_usd.py`` from the MJCF."""
    return REPO_ROOT / "assets_usd" / "humanoid.usda"


def humanoid_mjcf_path() -> Path:
    """The source MJCF humanoid (15 bodies, 28 DOF) in the data folder."""
    path = data_root() / "assets" / "amp_humanoid.xml"
    if not path.is_file():
        raise DataNotFoundError(f"humanoid MJCF not found at {path}: set ANYSKILL_DATA to the data folder")
    return path


def scenes_dir() -> Path:
    """The shipped interaction scenes (``<name>.usda``), written by ``scripts/make_scene_usd.py``."""
    return REPO_ROOT / "assets_usd" / "scenes"

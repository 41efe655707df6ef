"""Files a run writes appear whole or not at all: written to a temporary name, then renamed.

A crash (or a GPU call cut at its time limit) mid-write then leaves the previous file, never a
truncated one. Torch-free, so the command line can use it before torch is imported.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["write_json_atomic"]


def write_json_atomic(data, path: str | Path, *, default=None) -> None:
    """``data`` as indented JSON at ``path`` (parent folders created); ``default`` as in ``json.dumps``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=default) + "\n")
    os.replace(tmp, path)

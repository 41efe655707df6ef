"""The project's JSON files: written whole or not at all, read with errors that name the file.

A file is written to a temporary name, then renamed: a crash (or a GPU call cut at its time
limit) mid-write leaves the previous file, never a truncated one. A file that is missing, not
JSON or without the expected top-level entry is refused in one line naming it, not with a
``KeyError`` three calls later. Torch-free, so the command line can use it before torch is imported.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Mapping

__all__ = ["read_json_entry", "temporary_beside", "write_json_atomic"]


def write_json_atomic(data, path: str | Path, *, default=None) -> None:
    """``data`` as indented JSON at ``path`` (parent folders created); ``default`` as in ``json.dumps``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=default) + "\n")
    os.replace(tmp, path)


def temporary_beside(path: str | Path) -> Path:
    """A temporary name beside ``path`` with its suffix (writers that pick the format from it, GIF or
    PNG): write there, then ``os.replace`` it onto ``path``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.tmp{path.suffix}")


def read_json_entry(source: str | Path | Mapping, key: str, kind: type, what: str):
    """``source[key]`` (a file's, or a dict's already read) checked to be a ``kind`` (``dict`` or ``list``).

    Returns ``(where, entry)``, ``where`` naming the file for the caller's own checks of the entries.
    ``what`` says in the errors what the file should hold (e.g. "posecode exemplars")."""
    where = str(source) if not isinstance(source, Mapping) else what
    if isinstance(source, Mapping):
        data = source
    else:
        try:
            data = json.loads(Path(source).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{what} file {where} not found") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{where}: not valid JSON, cannot read the {what} ({e})") from None
    entry = data.get(key) if isinstance(data, Mapping) else None
    if not isinstance(entry, Mapping if kind is dict else kind):
        raise ValueError(f"{where}: needs a top-level {key!r} {'object' if kind is dict else kind.__name__} ({what})")
    return where, entry

"""``--set KEY=VALUE``: change one key of a plain training-config dict from the command line."""

from __future__ import annotations

import ast

__all__ = ["apply_overrides"]


def apply_overrides(train_cfg: dict, overrides: list[str]) -> list[str]:
    """Set ``KEY=VALUE`` items (dotted keys into ``train_cfg``, Python literals or plain strings) in place.

    Only keys the config already has can be set, so a typo fails here, naming the key, instead of
    being silently ignored. Returns ``overrides`` (kept in the run's config.json).
    """
    for item in overrides:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE, e.g. algorithm.learning_rate=1e-4")
        node, *path = train_cfg, *key.split(".")
        for part in path[:-1]:
            node = node.get(part) if isinstance(node, dict) else None
            if not isinstance(node, dict):
                raise ValueError(f"--set {key}: {part!r} is not a section of the training config")
        if path[-1] not in node:
            raise ValueError(f"--set {key}: no such key (has: {', '.join(sorted(node))})")
        try:
            node[path[-1]] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            node[path[-1]] = text
    return list(overrides)

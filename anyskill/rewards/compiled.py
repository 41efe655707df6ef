"""``torch.compile`` with a one-line fall-back to eager: the mechanism behind both scorers' ``compile()``."""

from __future__ import annotations

from typing import Callable

import torch

__all__ = ["CompiledOrEager"]


class CompiledOrEager:
    """``fn`` through ``torch.compile`` (static shapes: each new batch size compiles once). If compiling or a
    compiled call fails, it says so in one line through ``log``, answers that call eagerly and runs ``fn``
    eagerly from then on (``compiled`` turns False). Bad input fails the eager path too, so nothing is hidden."""

    def __init__(self, fn: Callable, what: str, log: Callable[[str], object] = print):
        self.fn, self.what, self.log = fn, what, log
        self._compiled = torch.compile(fn, dynamic=False)

    @property
    def compiled(self) -> bool:
        """Whether calls still go through the compiled function."""
        return self._compiled is not None

    def __call__(self, *args):
        if self._compiled is not None:
            try:
                return self._compiled(*args)
            except Exception as exc:  # noqa: BLE001  (a compiler failure; bad input fails the eager call below too)
                self._compiled = None
                reason = (str(exc).strip().splitlines() or [""])[0][:200]
                self.log(f"torch.compile of {self.what} failed ({type(exc).__name__}: {reason}); running it eagerly")
        return self.fn(*args)

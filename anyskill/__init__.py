"""anyskill: open-vocabulary physical skill learning for simulated humanoids on Warp + Newton + rsl-rl."""

import importlib.util as _ilu
import sys as _sys
from pathlib import Path as _Path

__version__ = "0.1.0"


def _mount_top_level(name: str) -> None:
    """Serve the repo's top-level ``kernels/`` and ``tasks/`` as ``anyskill.kernels`` / ``anyskill.tasks``.

    setup.py installs them under ``anyskill`` (``kernels`` and ``tasks`` are unrelated PyPI names);
    in a source checkout or on ``PYTHONPATH`` they sit beside this package, so mount them here.
    """
    qualified = f"{__name__}.{name}"
    if qualified in _sys.modules or (_Path(__file__).parent / name).is_dir():
        return
    src = _Path(__file__).resolve().parent.parent / name
    if not (src / "__init__.py").is_file():
        return
    spec = _ilu.spec_from_file_location(qualified, src / "__init__.py", submodule_search_locations=[str(src)])
    module = _ilu.module_from_spec(spec)
    _sys.modules[qualified] = module
    spec.loader.exec_module(module)
    globals()[name] = module


_mount_top_level("kernels")
_mount_top_level("tasks")

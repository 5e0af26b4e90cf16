"""The module names before the structure move (docs/moves.md) keep working for one release: importing an old name
warns once and gives the new module itself (the same object, so attributes set on one are seen through the other);
``python -m <old name>`` runs the new module."""

from __future__ import annotations

import importlib
import runpy
import sys
import warnings

REMOVED_IN = "fixture-bench 0.3"


def moved(old: str, new: str) -> None:
    """Make ``sys.modules[old]`` the module ``new``; under ``python -m old``, run ``new`` as ``__main__``."""
    warnings.warn(f"{old} moved to {new}; the old name works until {REMOVED_IN} (docs/moves.md)", DeprecationWarning,
                  stacklevel=3)
    sys.modules[old] = importlib.import_module(new)


def run_moved(new: str) -> None:
    """``python -m <old name>``: run ``new`` as the main module with the same arguments."""
    runpy.run_module(new, run_name="__main__", alter_sys=True)

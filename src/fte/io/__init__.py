"""Readers and writers, one module per format.

Submodules load on first attribute access (``fte.io.actions.poses_from_actions`` after ``import fte``).
"""

from __future__ import annotations

import importlib
import pkgutil


def __getattr__(name: str):
    # Any submodule of this package, found on disk (no list to keep in step with the files).
    if not name.startswith("_") and any(m.name == name for m in pkgutil.iter_modules(__path__)):
        mod = importlib.import_module(f"{__name__}.{name}")
        globals()[name] = mod
        return mod
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

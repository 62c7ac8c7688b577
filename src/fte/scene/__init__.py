"""3DGS scenes: file-format-free geometry, density, objects, alignment, cameras and rendering.

Submodules load on first attribute access (``fte.scene.render.get_renderer``).
"""

from __future__ import annotations

import importlib

_SUBMODULES = {"align", "cameras", "density", "gripper", "layers", "objects", "obstacles", "plant", "procedural",
               "render", "transform"}

__all__ = sorted(_SUBMODULES)


def __getattr__(name: str):
    if name in _SUBMODULES:
        mod = importlib.import_module(f"fte.scene.{name}")
        globals()[name] = mod
        return mod
    raise AttributeError(f"module 'fte.scene' has no attribute {name!r}")

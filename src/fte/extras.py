"""Optional dependencies: import one, or fail with the extra that installs it."""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import FteError

__all__ = ["require"]


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module``, or raise :class:`FteError` naming the ``pip install`` extra that brings it.

    Parameters
    ----------
    module : str
        e.g. ``"zarr"``.
    extra : str
        The package extra, e.g. ``"datasets"``.
    what : str
        What needs it, for the message (``"--format dp-zarr"``).
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise FteError(f"{what} needs {module.split('.')[0]}, which is not installed; "
                       f"pip install 'follow-the-expert[{extra}]'") from None

"""Whether numba's on-disk cache already holds the compiled kernels (a first run compiles them).

``fte`` kernels are ``@njit(cache=True)``: the first run compiles them (about a minute on a
2-core machine) and stores them next to the sources (``__pycache__/*.nbi``, ``*.nbc``), or under
``NUMBA_CACHE_DIR`` when that is set or the package folder is read-only. :func:`kernels_cached`
looks for the index file of the DMP rollout kernel, which every synth run uses first, so the
command can say "compiling kernels (first run only)" instead of a silent minute.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["kernels_cached", "FIRST_KERNEL"]

#: (module file relative to the package, kernel name) of the first kernel a synth run calls.
FIRST_KERNEL = ("motion/dmp.py", "_rollout_kernel")


def kernels_cached() -> bool:
    """True when a numba cache index of :data:`FIRST_KERNEL` exists (next to the source or in the cache dir)."""
    rel, name = FIRST_KERNEL
    src = Path(__file__).resolve().parent / rel
    pattern = f"{src.stem}.{name}-*.nbi"
    places = [src.parent / "__pycache__"]
    for env in (os.environ.get("NUMBA_CACHE_DIR"), str(Path.home() / ".cache" / "numba")):
        if env:
            places.append(Path(env))
    for p in places:
        if p.is_dir() and (any(p.glob(pattern)) or (p != places[0] and any(p.rglob(pattern)))):
            return True
    return False

"""Summary statistics of per-demo metrics for ``metrics.json``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..errors import input_error

__all__ = ["summarize"]


def summarize(values: ArrayLike) -> dict[str, float]:
    """Summary statistics of a per-demo metric for ``metrics.json``.

    ``std`` is the population standard deviation (``ddof=0``). NaNs propagate (a NaN metric is a
    bug to see, not to hide).

    Parameters
    ----------
    values : (N,) array-like, N >= 1

    Returns
    -------
    dict with float values ``{"mean", "std", "min", "max", "median"}``
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise input_error("summarize", "values", "expected at least one value")
    return {
        "mean": float(np.mean(v)),
        "std": float(np.std(v)),
        "min": float(np.min(v)),
        "max": float(np.max(v)),
        "median": float(np.median(v)),
    }

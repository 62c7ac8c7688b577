"""The paper's collision rate: the share of demos whose body density crossed the threshold.

The per-sample body density and the ``collided`` flags themselves are computed where the scene
and the density field live (:func:`fte.motion.skill.collision_extras`); this module only reduces
them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..errors import input_error

__all__ = ["collision_rate"]


def collision_rate(collided: ArrayLike) -> float:
    """Share of demos that collided: ``sum(collided) / N``.

    Parameters
    ----------
    collided : (N,) bool array, N >= 1

    Returns
    -------
    float in [0, 1]
    """
    c = np.asarray(collided).reshape(-1)
    if c.size == 0:
        raise input_error("collision_rate", "collided", "expected at least one demo")
    return float(np.count_nonzero(c.astype(bool)) / c.size)

"""The paper's evaluation metrics: DTW of position and orientation, writing error, collision rate.

Everything here compares a synthesized demonstration with the expert one it came from.

Modules
-------
:mod:`fte.metrics.dtw`
    Time normalisation (resampling on normalised time) and dynamic time warping of positions
    and orientations: :func:`dtw_position`, :func:`dtw_orientation`, their ``_batch`` forms,
    :func:`dtw_path`; joint paths: :func:`dtw_joints_batch`.
:mod:`fte.metrics.writing`
    Writing-plane basis, pen contact, stroke rasterising and the writing error.
:mod:`fte.metrics.collision`
    :func:`collision_rate`.
:mod:`fte.metrics.summary`
    :func:`summarize`, the per-metric statistics of ``metrics.json``.

Every public name is re-exported here, so ``fte.metrics.dtw_position`` and
``from fte.metrics import writing_error`` work as before the split.
"""

from __future__ import annotations

from .collision import collision_rate
from .dtw import (
    dtw_orientation,
    dtw_joints_batch,
    dtw_orientation_batch,
    dtw_path,
    dtw_position,
    dtw_position_batch,
    resample_positions,
    resample_quats,
)
from .summary import summarize
from .writing import (
    pen_down_from_plane,
    rasterize_path,
    writing_error,
    writing_error_batch,
    writing_plane_basis,
)

__all__ = [
    "resample_positions",
    "resample_quats",
    "dtw_position",
    "dtw_orientation",
    "dtw_position_batch",
    "dtw_orientation_batch",
    "dtw_joints_batch",
    "dtw_path",
    "writing_plane_basis",
    "pen_down_from_plane",
    "rasterize_path",
    "writing_error",
    "writing_error_batch",
    "collision_rate",
    "summarize",
]

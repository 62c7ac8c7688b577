"""Split an expert demo into segments: operator marks first, else gripper events, optionally pauses.

The paper segments at operator marks pressed during teleoperation at interaction events
(grasp, release, contact). Without marks, open/close events of the gripper are the natural
split points; long pauses (speed minima) can be added.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from ..demo import Demo, Segment, marks_to_indices
from ..errors import FteError
from ..options import options

__all__ = ["SegmentOptions", "segment", "gripper_events", "pause_splits"]


@options
class SegmentOptions:
    """How to find split points.

    Attributes
    ----------
    use_marks : bool
        Use the demo's operator marks when it has any (then gripper events are not used).
    gripper_events : bool
        Without marks, split where the gripper opens or closes.
    gripper_threshold : float or None
        Level separating open from closed; default midway between the gripper's min and max.
    pause_min_s : float or None
        Also split at the middle of every pause (speed below ``pause_speed_m_s``) longer than this.
    pause_speed_m_s : float
        Speed under which the end effector counts as paused, m/s.
    min_samples : int
        Fewest samples a segment may have. Too-short segments from operator marks raise an
        error; automatic split points that would make one are dropped.
    """

    use_marks: bool = True
    gripper_events: bool = True
    gripper_threshold: float | None = None
    pause_min_s: Annotated[float, Field(gt=0)] | None = None
    pause_speed_m_s: Annotated[float, Field(gt=0)] = 0.01
    min_samples: Annotated[int, Field(ge=3)] = 8


def gripper_events(gripper: np.ndarray, threshold: float | None = None, min_range: float = 1e-3) -> np.ndarray:
    """Sample indices where the binarised gripper state changes.

    Parameters
    ----------
    gripper : (T,) array
    threshold : float, optional
        Default: midway between min and max.
    min_range : float
        A gripper that varies less than this never changes state.

    Returns
    -------
    (E,) int array: the first sample of each new state.
    """
    g = np.asarray(gripper, dtype=np.float64)
    lo, hi = float(g.min()), float(g.max())
    if hi - lo < min_range:
        return np.zeros(0, dtype=np.int64)
    thr = 0.5 * (lo + hi) if threshold is None else float(threshold)
    state = g > thr
    return np.flatnonzero(state[1:] != state[:-1]) + 1


def pause_splits(t: np.ndarray, pos: np.ndarray, min_duration_s: float, speed_m_s: float = 0.01) -> np.ndarray:
    """Middle sample of every pause longer than ``min_duration_s``.

    A pause is a run of samples whose speed (central differences) is below ``speed_m_s``.
    Pauses touching the first or last sample are not split points.

    Returns
    -------
    (P,) int array
    """
    v = np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)
    slow = v < speed_m_s
    edges = np.diff(np.concatenate([[0], slow.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1) - 1
    keep = (t[stops] - t[starts] >= min_duration_s) & (starts > 0) & (stops < len(t) - 1)
    return ((starts[keep] + stops[keep]) // 2).astype(np.int64)


def segment(demo: Demo, options: SegmentOptions | None = None, *, marks=None) -> list[Segment]:
    """Segment a demo.

    Parameters
    ----------
    demo : Demo
    options : SegmentOptions, optional
    marks : split indices or per-step flags, optional
        Operator marks overriding ``demo.marks``.

    Returns
    -------
    list of Segment, consecutive ones sharing their boundary sample.

    Raises
    ------
    FteError
        When operator marks make a segment shorter than ``options.min_samples``.
    """
    o = options or SegmentOptions()
    n = demo.n
    mk = marks_to_indices(marks, n, source=f"{demo.source}: marks") if marks is not None else demo.marks
    splits: dict[int, str] = {}
    if o.use_marks and mk:
        splits.update({int(i): "mark" for i in mk})
        bounds = [0, *sorted(splits), n - 1]
        short = [(a, b) for a, b in zip(bounds[:-1], bounds[1:]) if b - a + 1 < o.min_samples]
        if short:
            a, b = short[0]
            raise FteError(
                f"{demo.source}: marks: the segment from sample {a} to {b} has {b - a + 1} samples; "
                f"at least {o.min_samples} are needed (move or remove a mark, or lower min_samples)"
            )
    elif o.gripper_events:
        splits.update({int(i): "gripper" for i in gripper_events(demo.gripper, o.gripper_threshold)})
    if o.pause_min_s is not None:
        for i in pause_splits(demo.t, demo.pos, o.pause_min_s, o.pause_speed_m_s):
            splits.setdefault(int(i), "pause")
    # Automatic split points too close to another one (or to the ends) are dropped.
    kept: list[int] = []
    for i in sorted(splits):
        if i - (kept[-1] if kept else 0) + 1 < o.min_samples or n - 1 - i + 1 < o.min_samples:
            if splits[i] == "mark":
                kept.append(i)
            continue
        kept.append(i)
    bounds = [0, *kept, n - 1]
    if n < o.min_samples:
        raise FteError(f"{demo.source}: only {n} samples; a segment needs at least {o.min_samples}")
    segs = []
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        segs.append(
            Segment(index=k, start=a, stop=b, gripper=float(np.median(demo.gripper[a : b + 1])),
                    reason="start" if k == 0 else splits[a])
        )
    return segs

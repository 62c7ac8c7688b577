"""Compressing the expert's hesitations in time, before it is segmented and fitted.

A teleoperator hovers before committing to a move: above the box before the descent, at the box
before closing the gripper. The path is right; the pauses are not part of the task. A policy
trained on data that keeps them sees the same state (the hand still, gripper open) for several
control steps before two different next actions, and under a time-scale perturbation the step
count does not tell them apart either: measured on push-pick-place, BC policies trained on fte's
data closed the gripper while still hovering 5 cm above the box (``benchmarks/bench_policy.py``).

The warp keeps every sample and its pose, gripper, joints and images, and changes only the
timestamps: an interval in which the hand moves slower than ``speed_floor_m_s`` is played
faster, by up to ``max_speedup``. What counts as moving (per interval, averaged over
``window_s`` so the expert's tremor does not open gaps)::

    e = |dp|/dt + r_rot * max(|dω|/dt - ω_noise, 0) + s_grip * |dg|/dt / range(g)
    dt' = dt * clip(e / v_floor, 1 / max_speedup, 1)

so rotating in place or actuating the gripper keeps its time, and intervals faster than the
floor keep theirs exactly. The path (every sample's pose) is unchanged; the duration shrinks.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Annotated

import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from ..demo import Demo
from ..options import options

__all__ = ["RetimeOptions", "hesitation_rate", "retime_hesitations"]


@options
class RetimeOptions:
    """The task config's ``retime:`` section (off by default: the expert's clock as recorded).

    Attributes
    ----------
    enabled : bool
        Compress the expert's hesitations before segmenting and fitting it (every method then
        follows the retimed expert).
    speed_floor_m_s : float
        Intervals moving slower than this are played faster (to this speed, at most
        ``max_speedup`` times), m/s.
    max_speedup : float
        Most an interval is sped up (a still hold of 0.4 s keeps 0.4 / ``max_speedup`` s).
    window_s : float
        Moving-average window of the motion measure, s (longer than the tremor's period).
    rot_radius_m : float
        Angular speed counts as linear speed at this radius, m.
    rot_noise_rad_s : float
        Angular speed under this is tremor, not motion, rad/s.
    gripper_scale_m : float
        A full-range gripper change per second counts as this speed, m/s.
    """

    enabled: bool = False
    speed_floor_m_s: Annotated[float, Field(gt=0)] = 0.08
    max_speedup: Annotated[float, Field(ge=1.0)] = 4.0
    window_s: Annotated[float, Field(ge=0)] = 0.2
    rot_radius_m: Annotated[float, Field(ge=0)] = 0.2
    rot_noise_rad_s: Annotated[float, Field(ge=0)] = 0.3
    gripper_scale_m: Annotated[float, Field(ge=0)] = 0.1


def _moving_average(x: np.ndarray, k: int) -> np.ndarray:
    # scipy.ndimage.uniform_filter1d(x, k, mode="nearest") to 1e-14; this is what the measured
    # push-pick-place data (benchmarks/results/policy_table.md) were made with, bit for bit.
    if k <= 1 or len(x) < 2:
        return x
    k = min(k | 1, (len(x) - 1) | 1 if len(x) > 2 else 1)  # odd, no longer than the signal
    pad = k // 2
    xp = np.pad(x, pad, mode="edge")
    c = np.cumsum(np.r_[0.0, xp])
    return (c[k:] - c[:-k]) / k


def hesitation_rate(t: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray,
                    opts: RetimeOptions) -> np.ndarray:
    """Per interval, the factor its duration is multiplied by (1: kept; 1 / max_speedup: fastest).

    Parameters
    ----------
    t : (T,) s, strictly increasing
    pos : (T, 3) m
    quat_xyzw : (T, 4)
    gripper : (T,)
    opts : RetimeOptions

    Returns
    -------
    (T - 1,) float64 in [1 / max_speedup, 1]
    """
    t = np.asarray(t, dtype=np.float64)
    dt = np.diff(t)
    v = np.linalg.norm(np.diff(np.asarray(pos, dtype=np.float64), axis=0), axis=1) / dt
    r = Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64))
    w = (r[1:] * r[:-1].inv()).magnitude() / dt
    g = np.asarray(gripper, dtype=np.float64)
    span = float(np.ptp(g)) if len(g) else 0.0
    gr = np.abs(np.diff(g)) / dt / span if span > 1e-9 else np.zeros_like(dt)
    k = int(round(opts.window_s / float(np.median(dt)))) if len(dt) else 1
    ma = lambda x: _moving_average(x, k)  # noqa: E731
    e = ma(v) + opts.rot_radius_m * np.maximum(ma(w) - opts.rot_noise_rad_s, 0.0) + opts.gripper_scale_m * ma(gr)
    return np.clip(e / opts.speed_floor_m_s, 1.0 / opts.max_speedup, 1.0)


def retime_hesitations(demo: Demo, opts: RetimeOptions) -> Demo:
    """``demo`` with its hesitations compressed in time (see the module docstring).

    Parameters
    ----------
    demo : Demo
    opts : RetimeOptions

    Returns
    -------
    Demo with new timestamps ``t`` (starting at the same time, never longer); every other field
    (poses, gripper, joints, marks, extras) is the same object's, sample for sample.
    """
    if not opts.enabled or demo.n < 3:
        return demo
    f = hesitation_rate(demo.t, demo.pos, demo.quat_xyzw, demo.gripper, opts)
    t = demo.t[0] + np.r_[0.0, np.cumsum(np.diff(demo.t) * f)]
    return replace(demo, t=t)

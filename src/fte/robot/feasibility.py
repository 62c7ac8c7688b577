"""Per-demo feasibility of joint paths: IK failure, joint limits, joint speed and acceleration.

Speeds and accelerations are finite differences on the demo's own timestamps: speed on each interval
``(q[k+1] - q[k]) / dt_k``, acceleration between consecutive intervals
``(v_k - v_{k-1}) / ((dt_{k-1} + dt_k) / 2)``. Limits: the URDF's velocity limits (or the configured
``velocity_limits``) and the configured ``acceleration_limits`` (URDFs have none: no acceleration
check without them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import input_error
from .ik import IKResult
from .model import Robot

__all__ = ["Feasibility", "check_feasibility", "joint_speeds", "REASONS"]

#: Reasons a demo is infeasible, in the order of :class:`Feasibility`'s fields.
REASONS = ("ik_failed", "joint_limit", "velocity", "acceleration")

#: Tolerance on the position limits (rad or m): values the IK clipped to a limit are within it.
LIMIT_TOL = 1e-9


@dataclass(frozen=True, eq=False)
class Feasibility:
    """Per-demo feasibility (N demos).

    Attributes
    ----------
    ik_failed : (N,) bool, some sample's tool pose is outside the IK tolerances
    joint_limit : (N,) bool, some joint value is outside its limits
    velocity : (N,) bool, some joint speed exceeds its limit
    acceleration : (N,) bool, some joint acceleration exceeds its limit (False when unchecked)
    feasible : (N,) bool, none of the above
    max_speed_ratio : (N,) float64, largest |speed| / limit over joints and samples
    max_accel_ratio : (N,) float64, likewise for accelerations (NaN when unchecked)
    max_pos_err_m, max_rot_err_rad : (N,) float64, worst IK errors
    """

    ik_failed: np.ndarray
    joint_limit: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    feasible: np.ndarray
    max_speed_ratio: np.ndarray
    max_accel_ratio: np.ndarray
    max_pos_err_m: np.ndarray
    max_rot_err_rad: np.ndarray

    def rejection_shares(self) -> dict[str, float]:
        """Share of demos infeasible for each reason (a demo may count under several) and in all."""
        n = max(len(self.feasible), 1)
        out = {r: float(getattr(self, r).sum() / n) for r in REASONS}
        out["any"] = float((~self.feasible).sum() / n)
        return out


def joint_speeds(q: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finite-difference joint speeds (N, T-1, n) and accelerations (N, T-2, n).

    Parameters
    ----------
    q : (N, T, n)
    t : (N, T) or (T,) strictly increasing timestamps, s
    """
    q = np.asarray(q, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if t.ndim == 1:
        t = np.broadcast_to(t, q.shape[:2])
    if t.shape != q.shape[:2]:
        raise input_error("joint_speeds", "t", f"expected shape {q.shape[:2]} or ({q.shape[1]},), got {t.shape}")
    dt = np.diff(t, axis=1)
    if np.any(dt <= 0):
        raise input_error("joint_speeds", "t", "timestamps must be strictly increasing")
    v = np.diff(q, axis=1) / dt[..., None]
    a = np.diff(v, axis=1) / (0.5 * (dt[:, 1:] + dt[:, :-1]))[..., None]
    return v, a


def check_feasibility(robot: Robot, ik: IKResult, t: np.ndarray) -> Feasibility:
    """Why each demo's joint path cannot be run on the robot.

    Parameters
    ----------
    robot : Robot
    ik : IKResult
        ``q (N, T, n)`` on the timestamps ``t``.
    t : (N, T) or (T,) float, s

    Returns
    -------
    Feasibility
    """
    q = ik.q
    N = q.shape[0]
    fail = ~ik.success.all(axis=1) if q.shape[1] else np.zeros(N, bool)
    lim = ((q < robot.lower - LIMIT_TOL) | (q > robot.upper + LIMIT_TOL)).any(axis=(1, 2))
    v, a = joint_speeds(q, t)
    sr = np.abs(v) / robot.velocity_limit
    msr = sr.max(axis=(1, 2)) if sr.shape[1] else np.zeros(N)
    vel = msr > 1.0
    if robot.acceleration_limit is not None and a.shape[1]:
        mar = (np.abs(a) / robot.acceleration_limit).max(axis=(1, 2))
        acc = mar > 1.0
    else:
        mar = np.full(N, np.nan)
        acc = np.zeros(N, bool)
    pe = ik.pos_err_m.max(axis=1) if q.shape[1] else np.zeros(N)
    re = ik.rot_err_rad.max(axis=1) if q.shape[1] else np.zeros(N)
    return Feasibility(ik_failed=fail, joint_limit=lim, velocity=vel, acceleration=acc,
                       feasible=~(fail | lim | vel | acc), max_speed_ratio=msr, max_accel_ratio=mar,
                       max_pos_err_m=pe, max_rot_err_rad=re)

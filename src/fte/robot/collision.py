"""Arm collisions: points on the URDF's collision meshes, posed by forward kinematics, against the
obstacle field the end effector is checked against.

The points are sampled once (area-weighted, fixed seed) in their joint frames; per sample the
kinematics kernel poses the joints and the points follow. :func:`arm_collisions` evaluates the scene's
obstacle field (:class:`fte.motion.avoid.AvoidContext`: the same layers, per-segment exclusions and
per-demo object poses as :func:`fte.motion.skill.collision_extras` uses for the end effector) at every
point of every sample in one numba kernel, without materialising the (N, T, P, 3) points;
:func:`posed_collision_points` gives those points when they are wanted, and
:func:`arm_collisions_from_density` takes any density callable instead of an AvoidContext.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np

from ..errors import input_error
from ..scene.density import field_density_value_at
from .kinematics import fk_all
from .meshes import load_meshes, sample_surface
from .model import Robot

__all__ = ["CollisionPoints", "ArmCollisions", "collision_points", "posed_collision_points",
           "arm_collisions", "arm_collisions_from_density"]


@dataclass(frozen=True, eq=False)
class CollisionPoints:
    """Points on the robot's collision geometry.

    Attributes
    ----------
    joint : (P,) int64, pinocchio joint each point moves with
    local : (P, 3) float64, joint frame, m
    link : (P,) int64, index into ``link_names``
    link_names : tuple of str
    """

    joint: np.ndarray
    local: np.ndarray
    link: np.ndarray
    link_names: tuple[str, ...]

    @property
    def n(self) -> int:
        return int(len(self.joint))


@dataclass(frozen=True, eq=False)
class ArmCollisions:
    """Per-demo arm collision summary.

    Attributes
    ----------
    rho : (N, T) float64, largest obstacle density over the arm's points at each sample
    rho_max : (N,) float64
    clearance : (N,) float64, ``rho_th - rho_max`` (the same density-margin measure as the end
        effector's ``clearance`` in :func:`fte.motion.skill.collision_extras`)
    collided : (N,) bool, ``rho_max > rho_th``
    worst_link : (N,) int64, index into ``link_names`` of the point with ``rho_max`` (-1: none)
    link_names : tuple of str
    """

    rho: np.ndarray
    rho_max: np.ndarray
    clearance: np.ndarray
    collided: np.ndarray
    worst_link: np.ndarray
    link_names: tuple[str, ...]


def collision_points(robot: Robot, n_points: int = 512, seed: int = 0,
                     links: tuple[str, ...] | None = None) -> CollisionPoints:
    """Sample ``n_points`` on the collision meshes (area-weighted, ``default_rng(seed)``).

    Parameters
    ----------
    links : tuple of str, optional
        Only these links (default: every link with collision geometry).
    """
    meshes = load_meshes(robot, "collision")
    if links is not None:
        have = {m.link for m in meshes}
        bad = [nm for nm in links if nm not in have]
        if bad:
            raise input_error(robot.urdf, "collision links", f"{bad} have no collision geometry; links with "
                                                            f"some: {sorted(have)}")
    joint, local, _, _, mi = sample_surface(meshes, n_points, seed, links)
    names = tuple(dict.fromkeys(m.link for m in meshes))
    link = np.array([names.index(meshes[i].link) for i in mi], np.int64)
    return CollisionPoints(joint=joint, local=np.ascontiguousarray(local), link=link, link_names=names)


@nb.njit(cache=True, parallel=True)
def _posed_points_kernel(parent, placement, jtype, axis, qidx, qf, task_from_base, pj, pl, out):
    N, Tn = qf.shape[0], qf.shape[1]
    nj = parent.shape[0]
    for i in nb.prange(N):
        Ms = np.empty((nj, 3, 4))
        for t in range(Tn):
            fk_all(parent, placement, jtype, axis, qidx, qf[i, t], Ms)
            for p in range(pj.shape[0]):
                M = Ms[pj[p]]
                x0 = M[0, 0] * pl[p, 0] + M[0, 1] * pl[p, 1] + M[0, 2] * pl[p, 2] + M[0, 3]
                x1 = M[1, 0] * pl[p, 0] + M[1, 1] * pl[p, 1] + M[1, 2] * pl[p, 2] + M[1, 3]
                x2 = M[2, 0] * pl[p, 0] + M[2, 1] * pl[p, 1] + M[2, 2] * pl[p, 2] + M[2, 3]
                for r in range(3):
                    out[i, t, p, r] = (task_from_base[r, 0] * x0 + task_from_base[r, 1] * x1
                                       + task_from_base[r, 2] * x2 + task_from_base[r, 3])


def _full_q_batch(robot: Robot, q: np.ndarray, gripper) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 3 or q.shape[2] != robot.n:
        raise input_error("arm collisions", "q", f"expected shape (N, T, {robot.n}), got {q.shape}")
    return np.ascontiguousarray(robot.full_q(q, gripper))


def posed_collision_points(robot: Robot, points: CollisionPoints, q: np.ndarray,
                           gripper: np.ndarray | None = None) -> np.ndarray:
    """The collision points in the task frame for every sample.

    Parameters
    ----------
    q : (N, T, n) arm joints
    gripper : (N, T) fte gripper values, optional (default open)

    Returns
    -------
    (N, T, P, 3) float64, task frame, m
    """
    qf = _full_q_batch(robot, q, gripper)
    c = robot.chain
    out = np.empty(qf.shape[:2] + (points.n, 3))
    if out.size:
        _posed_points_kernel(c.parent, c.placement, c.jtype, c.axis, c.qidx, qf, robot.task_from_base,
                             points.joint, points.local, out)
    return out


@nb.njit(cache=True, parallel=True)
def _arm_density_kernel(fa0, fa1, fa2, fa3, fa4, fa5, fa6, fa7, poses, active_k, seg_of,
                        parent, placement, jtype, axis, qidx, qf, task_from_base, pj, pl, power,
                        out, arg):
    N, Tn = qf.shape[0], qf.shape[1]
    nj = parent.shape[0]
    A = task_from_base
    for i in nb.prange(N):
        Ms = np.empty((nj, 3, 4))
        for t in range(Tn):
            fk_all(parent, placement, jtype, axis, qidx, qf[i, t], Ms)
            act = active_k[seg_of[t]]
            rmax = 0.0
            amax = -1
            for p in range(pj.shape[0]):
                M = Ms[pj[p]]
                bx = M[0, 0] * pl[p, 0] + M[0, 1] * pl[p, 1] + M[0, 2] * pl[p, 2] + M[0, 3]
                by = M[1, 0] * pl[p, 0] + M[1, 1] * pl[p, 1] + M[1, 2] * pl[p, 2] + M[1, 3]
                bz = M[2, 0] * pl[p, 0] + M[2, 1] * pl[p, 1] + M[2, 2] * pl[p, 2] + M[2, 3]
                x = A[0, 0] * bx + A[0, 1] * by + A[0, 2] * bz + A[0, 3]
                y = A[1, 0] * bx + A[1, 1] * by + A[1, 2] * bz + A[1, 3]
                z = A[2, 0] * bx + A[2, 1] * by + A[2, 2] * bz + A[2, 3]
                s = field_density_value_at(fa0, fa1, fa2, fa3, fa4, fa5, fa6, fa7, poses, act, i, x, y, z)
                r = s ** (1.0 / power) if s > 0.0 else 0.0
                if r > rmax:
                    rmax = r
                    amax = p
            out[i, t] = rmax
            arg[i, t] = amax


def _summarise(rho, arg, points: CollisionPoints, rho_th: float) -> ArmCollisions:
    N = rho.shape[0]
    if rho.shape[1] == 0:
        z = np.zeros(N)
        return ArmCollisions(rho, z, np.full(N, rho_th), np.zeros(N, bool), np.full(N, -1, np.int64),
                             points.link_names)
    k = rho.argmax(axis=1)
    rmax = rho[np.arange(N), k]
    pidx = arg[np.arange(N), k]
    worst = np.where(pidx >= 0, points.link[np.maximum(pidx, 0)] if points.n else -1, -1)
    return ArmCollisions(rho=rho, rho_max=rmax, clearance=rho_th - rmax, collided=rmax > rho_th,
                         worst_link=np.asarray(worst, np.int64), link_names=points.link_names)


def arm_collisions(robot: Robot, points: CollisionPoints, q: np.ndarray, gripper: np.ndarray | None,
                   avoid, bounds: np.ndarray) -> ArmCollisions:
    """Arm collisions against the scene's obstacle field, as the end effector's are measured.

    Parameters
    ----------
    robot, points
    q : (N, T, n) arm joints (e.g. ``solve_ik(...).q``), on the same samples as the rollout
    gripper : (N, T) fte gripper values or None
    avoid : fte.motion.avoid.AvoidContext
        The rollout's context (``avoid.take(idx)`` for a subset of demos): field, per-demo object
        poses, per-segment active layers, threshold ``avoid.options.rho_th``, ``avoid.power``.
    bounds : (K + 1,) int, segment boundaries of the batch (``SynthBatch.bounds``)

    Returns
    -------
    ArmCollisions
    """
    qf = _full_q_batch(robot, q, gripper)
    N, Tn = qf.shape[:2]
    seg_of = np.zeros(Tn, dtype=np.int64)
    b = np.asarray(bounds, dtype=np.int64)
    for k in range(len(b) - 1):
        seg_of[b[k]:] = k
    pa = np.ascontiguousarray(avoid.pose_array())
    if pa.shape[1] not in (1, N):
        raise input_error("arm_collisions", "avoid", f"object poses for {pa.shape[1]} demos, q for {N}")
    rho = np.zeros((N, Tn))
    arg = np.full((N, Tn), -1, np.int64)
    c = robot.chain
    if rho.size and points.n:
        if pa.shape[1] == 1 and N > 1:
            pa = np.ascontiguousarray(np.repeat(pa, N, axis=1))
        _arm_density_kernel(*avoid.field.kernel_args(), pa, np.ascontiguousarray(avoid.active), seg_of,
                            c.parent, c.placement, c.jtype, c.axis, c.qidx, qf, robot.task_from_base,
                            points.joint, points.local, float(avoid.power), rho, arg)
    return _summarise(rho, arg, points, float(avoid.options.rho_th))


def arm_collisions_from_density(points_world: np.ndarray, density: Callable[[np.ndarray], np.ndarray],
                                rho_th: float, points: CollisionPoints | None = None) -> ArmCollisions:
    """Arm collisions from posed points and any density callable.

    Parameters
    ----------
    points_world : (N, T, P, 3) float, task frame (:func:`posed_collision_points`)
    density : callable
        ``density(pts (N, M, 3)) -> (N, M)`` obstacle density (e.g.
        ``lambda p: field.density(p, exclude=..., poses=...)`` of a
        :class:`fte.scene.density.DensityField`).
    rho_th : float
        Collision threshold.
    points : CollisionPoints, optional
        For ``worst_link``.
    """
    pw = np.asarray(points_world, dtype=np.float64)
    if pw.ndim != 4 or pw.shape[-1] != 3:
        raise input_error("arm_collisions_from_density", "points_world", f"expected (N, T, P, 3), got {pw.shape}")
    N, Tn, P = pw.shape[:3]
    rho_all = np.asarray(density(pw.reshape(N, Tn * P, 3)), dtype=np.float64).reshape(N, Tn, P)
    if P == 0:
        rho, arg = np.zeros((N, Tn)), np.full((N, Tn), -1, np.int64)
    else:
        arg = rho_all.argmax(axis=2)
        rho = np.take_along_axis(rho_all, arg[..., None], 2)[..., 0]
    cp = points if points is not None else CollisionPoints(np.zeros(P, np.int64), np.zeros((P, 3)),
                                                           np.zeros(P, np.int64), ("arm",))
    return _summarise(rho, arg, cp, float(rho_th))

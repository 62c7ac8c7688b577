"""Forward kinematics and tool Jacobians of a pinocchio-parsed chain, as numba kernels.

The chain arrays (:class:`fte.robot.model.Chain`) are read from ``pinocchio.Model``: joint ``j`` has
``world_from_joint[j] = world_from_joint[parent[j]] @ placement[j] @ motion_j(q)``, with ``motion_j``
a rotation about (revolute) or a translation along (prismatic) the unit ``axis[j]`` of the joint
frame; this is the composition pinocchio's ``forwardKinematics`` performs. Poses are (3, 4)
``[R | t]`` float64 in the robot's base frame (the URDF root link). The tests compare these kernels
with ``pinocchio.forwardKinematics`` and ``pinocchio.computeFrameJacobian`` (LOCAL_WORLD_ALIGNED).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .model import JOINT_PRISMATIC, JOINT_REVOLUTE, Robot

__all__ = ["fk_all", "link_poses", "tool_poses", "tool_jacobians"]


@nb.njit(cache=True)
def fk_all(parent, placement, jtype, axis, qidx, q, out):
    """``out[j] = base_from_joint[j]`` (J, 3, 4) for the full configuration ``q`` (nq,).

    No allocation (scalars only): this runs several times per IK iteration.
    """
    nj = parent.shape[0]
    out[0, :, :] = 0.0
    out[0, 0, 0] = 1.0
    out[0, 1, 1] = 1.0
    out[0, 2, 2] = 1.0
    for j in range(1, nj):
        P = out[parent[j]]
        L = placement[j]
        o = out[j]
        # A = P @ L (3 x 4, the joint frame at q = 0) written straight into o
        for r in range(3):
            p0, p1, p2 = P[r, 0], P[r, 1], P[r, 2]
            o[r, 0] = p0 * L[0, 0] + p1 * L[1, 0] + p2 * L[2, 0]
            o[r, 1] = p0 * L[0, 1] + p1 * L[1, 1] + p2 * L[2, 1]
            o[r, 2] = p0 * L[0, 2] + p1 * L[1, 2] + p2 * L[2, 2]
            o[r, 3] = p0 * L[0, 3] + p1 * L[1, 3] + p2 * L[2, 3] + P[r, 3]
        x = q[qidx[j]] if qidx[j] >= 0 else 0.0
        ax, ay, az = axis[j, 0], axis[j, 1], axis[j, 2]
        if jtype[j] == JOINT_REVOLUTE:
            c, s = np.cos(x), np.sin(x)
            C = 1.0 - c
            r00 = c + ax * ax * C
            r01 = ax * ay * C - az * s
            r02 = ax * az * C + ay * s
            r10 = ay * ax * C + az * s
            r11 = c + ay * ay * C
            r12 = ay * az * C - ax * s
            r20 = az * ax * C - ay * s
            r21 = az * ay * C + ax * s
            r22 = c + az * az * C
            for r in range(3):
                a0, a1, a2 = o[r, 0], o[r, 1], o[r, 2]
                o[r, 0] = a0 * r00 + a1 * r10 + a2 * r20
                o[r, 1] = a0 * r01 + a1 * r11 + a2 * r21
                o[r, 2] = a0 * r02 + a1 * r12 + a2 * r22
        elif jtype[j] == JOINT_PRISMATIC:
            for r in range(3):
                o[r, 3] += x * (o[r, 0] * ax + o[r, 1] * ay + o[r, 2] * az)


@nb.njit(cache=True, inline="always")
def tool_from_joints(M, jft, out):
    """``out = M[tool_joint] @ joint_from_tool`` given ``M = base_from_joint[tool_joint]`` (3, 4)."""
    for r in range(3):
        for c in range(4):
            v = M[r, 0] * jft[0, c] + M[r, 1] * jft[1, c] + M[r, 2] * jft[2, c]
            if c == 3:
                v += M[r, 3]
            out[r, c] = v


@nb.njit(cache=True, inline="always")
def tool_jacobian(Ms, jtype, axis, arm_jid, T, J):
    """(6, n) Jacobian of the tool point ``T[:, 3]`` (rows 0..2 linear, 3..5 angular), base-aligned."""
    n = arm_jid.shape[0]
    for k in range(n):
        j = arm_jid[k]
        M = Ms[j]
        wx = M[0, 0] * axis[j, 0] + M[0, 1] * axis[j, 1] + M[0, 2] * axis[j, 2]
        wy = M[1, 0] * axis[j, 0] + M[1, 1] * axis[j, 1] + M[1, 2] * axis[j, 2]
        wz = M[2, 0] * axis[j, 0] + M[2, 1] * axis[j, 1] + M[2, 2] * axis[j, 2]
        if jtype[j] == JOINT_REVOLUTE:
            dx, dy, dz = T[0, 3] - M[0, 3], T[1, 3] - M[1, 3], T[2, 3] - M[2, 3]
            J[0, k] = wy * dz - wz * dy
            J[1, k] = wz * dx - wx * dz
            J[2, k] = wx * dy - wy * dx
            J[3, k] = wx
            J[4, k] = wy
            J[5, k] = wz
        else:
            J[0, k] = wx
            J[1, k] = wy
            J[2, k] = wz
            J[3, k] = 0.0
            J[4, k] = 0.0
            J[5, k] = 0.0


@nb.njit(cache=True, parallel=True)
def _link_poses_kernel(parent, placement, jtype, axis, qidx, qs, out):
    for i in nb.prange(qs.shape[0]):
        fk_all(parent, placement, jtype, axis, qidx, qs[i], out[i])


@nb.njit(cache=True, parallel=True)
def _tool_kernel(parent, placement, jtype, axis, qidx, arm_jid, tool_joint, jft, qs, out, jac, want_jac):
    nj = parent.shape[0]
    for i in nb.prange(qs.shape[0]):
        Ms = np.empty((nj, 3, 4))
        fk_all(parent, placement, jtype, axis, qidx, qs[i], Ms)
        tool_from_joints(Ms[tool_joint], jft, out[i])
        if want_jac:
            tool_jacobian(Ms, jtype, axis, arm_jid, out[i], jac[i])


def _chain_args(robot: Robot) -> tuple:
    c = robot.chain
    return (c.parent, c.placement, c.jtype, c.axis, c.qidx)


def _homog(m34: np.ndarray) -> np.ndarray:
    out = np.zeros(m34.shape[:-2] + (4, 4))
    out[..., :3, :] = m34
    out[..., 3, 3] = 1.0
    return out


def link_poses(robot: Robot, q_full: np.ndarray, *, frame: str = "task") -> np.ndarray:
    """Poses of every pinocchio joint frame (link frames) for full configurations.

    Parameters
    ----------
    robot : Robot
    q_full : (..., nq) float, see :meth:`Robot.full_q`
    frame : {"task", "base"}
        Return ``task_from_joint`` (default) or ``base_from_joint``.

    Returns
    -------
    (..., J, 4, 4) float64, J = ``robot.model.njoints`` (joint 0: the base link)
    """
    q = np.ascontiguousarray(np.asarray(q_full, dtype=np.float64))
    lead = q.shape[:-1]
    flat = q.reshape(-1, robot.nq)
    out = np.empty((len(flat), robot.chain.n_joints, 3, 4))
    if len(flat):
        _link_poses_kernel(*_chain_args(robot), flat, out)
    m = _homog(out).reshape(lead + (robot.chain.n_joints, 4, 4))
    return robot.task_from_base @ m if frame == "task" else m


def tool_poses(robot: Robot, q: np.ndarray, gripper: np.ndarray | float | None = None, *,
               frame: str = "task") -> np.ndarray:
    """fte tool frame poses for arm configurations.

    Parameters
    ----------
    q : (..., n) arm joint values
    gripper : (...) fte gripper values, optional
    frame : {"task", "base"}

    Returns
    -------
    (..., 4, 4) float64
    """
    qf = robot.full_q(q, gripper)
    lead = qf.shape[:-1]
    flat = np.ascontiguousarray(qf.reshape(-1, robot.nq))
    out = np.empty((len(flat), 3, 4))
    jac = np.empty((1, 6, robot.n))
    if len(flat):
        _tool_kernel(*_chain_args(robot), robot.arm_joint_ids, robot.tool_joint,
                     np.ascontiguousarray(robot.joint_from_tool[:3]), flat, out, jac, False)
    m = _homog(out).reshape(lead + (4, 4))
    return robot.task_from_base @ m if frame == "task" else m


def tool_jacobians(robot: Robot, q: np.ndarray, gripper: np.ndarray | float | None = None) -> np.ndarray:
    """(..., 6, n) tool Jacobians in the base frame's axes at the tool point (pinocchio's
    LOCAL_WORLD_ALIGNED convention: rows ``[v; omega]``) for arm configurations ``q (..., n)``."""
    qf = robot.full_q(q, gripper)
    lead = qf.shape[:-1]
    flat = np.ascontiguousarray(qf.reshape(-1, robot.nq))
    out = np.empty((len(flat), 3, 4))
    jac = np.empty((len(flat), 6, robot.n))
    if len(flat):
        _tool_kernel(*_chain_args(robot), robot.arm_joint_ids, robot.tool_joint,
                     np.ascontiguousarray(robot.joint_from_tool[:3]), flat, out, jac, True)
    return jac.reshape(lead + (6, robot.n))

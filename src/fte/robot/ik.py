"""Inverse kinematics along demos: Levenberg–Marquardt on the full 6-D tool pose, batched over demos.

Per sample, the error ``e = [p* - p; log(R* R^T)]`` (base frame; rotation weighted by
``ROT_WEIGHT_M`` metres per radian) is reduced by damped least-squares steps
``dq = (J^T W J + mu I)^-1 J^T W e`` with ``mu = lam (E + MU_FLOOR)`` (``E = e^T W e / 2``, the
damping of Sugihara 2011), ``lam`` adapted as in Levenberg–Marquardt (a step that does not lower
``E`` is retried with 8x the damping), and ``q`` clipped to the joint limits after each step.
Samples are solved in order, each started from the previous one's solution extrapolated by the last
joint step (so the joint path is continuous and stays on the branch it started on), and iterated
past the success tolerance to ``POLISH x`` tolerance, so that a path that is exactly reachable comes
back to the same joints whatever the tolerance. The first sample starts from the given ``q0``; if it
fails there, ``restarts`` deterministic starts near ``q0`` are tried and the best is kept.

The hot path is one numba kernel, parallel over demos; there is no Python call per sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import input_error
from .kinematics import fk_all, tool_from_joints, tool_jacobian
from .model import Robot

__all__ = ["IKResult", "solve_ik", "ik_first_pose", "targets_in_base", "q0_from_demo",
           "ROT_WEIGHT_M", "POLISH"]

#: Metres per radian weighting the rotation error against the position error.
ROT_WEIGHT_M = 0.2
#: Iterate each sample until the error is below this fraction of the tolerance (or stalls).
POLISH = 1e-3
#: Damping floor added to the squared error (Sugihara's w_bar), m^2.
MU_FLOOR = 1e-5


@dataclass(frozen=True, eq=False)
class IKResult:
    """IK of N demos of T samples.

    Attributes
    ----------
    q : (N, T, n) float64, arm joint values (rad, or m for prismatic joints), within the limits
    success : (N, T) bool, both errors within the robot's tolerances
    pos_err_m : (N, T) float64, tool position error, m
    rot_err_rad : (N, T) float64, tool rotation error (geodesic angle), rad
    iterations : (N, T) int32, LM iterations spent
    joint_names : tuple of str, the n arm joints
    """

    q: np.ndarray
    success: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    iterations: np.ndarray
    joint_names: tuple[str, ...] = ()

    @property
    def demo_success(self) -> np.ndarray:
        """(N,) bool: every sample of the demo solved."""
        return self.success.all(axis=1)

    @property
    def success_rate(self) -> float:
        """Share of samples solved."""
        return float(self.success.mean()) if self.success.size else 1.0


# ----------------------------------------------------------------------------------------------
# kernels


@nb.njit(cache=True, inline="always")
def _pose_error(T, tgt, e):
    """e[0:3] = p* - p, e[3:6] = log(R* R^T); returns (|dp|, angle)."""
    e[0] = tgt[0, 3] - T[0, 3]
    e[1] = tgt[1, 3] - T[1, 3]
    e[2] = tgt[2, 3] - T[2, 3]
    # M = R* R^T: the trace and the skew part first (no allocation on the common path)
    m00 = tgt[0, 0] * T[0, 0] + tgt[0, 1] * T[0, 1] + tgt[0, 2] * T[0, 2]
    m11 = tgt[1, 0] * T[1, 0] + tgt[1, 1] * T[1, 1] + tgt[1, 2] * T[1, 2]
    m22 = tgt[2, 0] * T[2, 0] + tgt[2, 1] * T[2, 1] + tgt[2, 2] * T[2, 2]
    m21 = tgt[2, 0] * T[1, 0] + tgt[2, 1] * T[1, 1] + tgt[2, 2] * T[1, 2]
    m12 = tgt[1, 0] * T[2, 0] + tgt[1, 1] * T[2, 1] + tgt[1, 2] * T[2, 2]
    m02 = tgt[0, 0] * T[2, 0] + tgt[0, 1] * T[2, 1] + tgt[0, 2] * T[2, 2]
    m20 = tgt[2, 0] * T[0, 0] + tgt[2, 1] * T[0, 1] + tgt[2, 2] * T[0, 2]
    m10 = tgt[1, 0] * T[0, 0] + tgt[1, 1] * T[0, 1] + tgt[1, 2] * T[0, 2]
    m01 = tgt[0, 0] * T[1, 0] + tgt[0, 1] * T[1, 1] + tgt[0, 2] * T[1, 2]
    tr = m00 + m11 + m22
    cth = 0.5 * (tr - 1.0)
    if cth > 1.0:
        cth = 1.0
    if cth < -1.0:
        cth = -1.0
    vx = 0.5 * (m21 - m12)
    vy = 0.5 * (m02 - m20)
    vz = 0.5 * (m10 - m01)
    sth = np.sqrt(vx * vx + vy * vy + vz * vz)
    th = np.arctan2(sth, cth)
    if th < 1e-8:
        f = 1.0
    elif th < np.pi - 1e-4:
        f = th / sth
    else:
        # Near pi: the axis from the symmetric part (largest diagonal), sign from the skew part.
        m = np.empty((3, 3))
        m[0, 0], m[0, 1], m[0, 2] = m00, m01, m02
        m[1, 0], m[1, 1], m[1, 2] = m10, m11, m12
        m[2, 0], m[2, 1], m[2, 2] = m20, m21, m22
        k = 0
        if m[1, 1] > m[k, k]:
            k = 1
        if m[2, 2] > m[k, k]:
            k = 2
        a = np.empty(3)
        d = np.sqrt(max((m[k, k] - cth) / (1.0 - cth), 0.0))
        for r in range(3):
            a[r] = 0.5 * (m[r, k] + m[k, r]) / (1.0 - cth) / max(d, 1e-12)
        a[k] = d
        nrm = np.sqrt(a[0] ** 2 + a[1] ** 2 + a[2] ** 2)
        s = 1.0
        if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
            s = -1.0
        e[3] = s * th * a[0] / nrm
        e[4] = s * th * a[1] / nrm
        e[5] = s * th * a[2] / nrm
        return np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), th
    e[3] = f * vx
    e[4] = f * vy
    e[5] = f * vz
    return np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), th


@nb.njit(cache=True, inline="always")
def _cholesky_solve(A, b, L, x):
    """Solve A x = b for symmetric positive definite A (n, n) in place buffers; False if not PD."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return True


@nb.njit(cache=True)
def _solve_one(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx, tool_joint, jft, lower, upper,
               tgt, qfull, q, max_iter, tol_p, tol_r, wr, Ms, T, Jm, e, A, b, L, dq, qn):
    """LM from ``q`` (n,) towards ``tgt`` (3, 4); ``q`` is updated. Returns (pos err, rot err, iters)."""
    n = q.shape[0]
    w2 = wr * wr
    for k in range(n):
        qfull[arm_qidx[k]] = q[k]
    fk_all(parent, placement, jtype, axis, qidx, qfull, Ms)
    tool_from_joints(Ms[tool_joint], jft, T)
    pe, re = _pose_error(T, tgt, e)
    E = 0.5 * (e[0] ** 2 + e[1] ** 2 + e[2] ** 2 + w2 * (e[3] ** 2 + e[4] ** 2 + e[5] ** 2))
    lam = 1.0
    it = 0
    while it < max_iter:
        if pe <= tol_p * 1e-3 and re <= tol_r * 1e-3:
            break
        it += 1
        tool_jacobian(Ms, jtype, axis, arm_jid, T, Jm)
        for r in range(n):
            s = 0.0
            for c in range(3):
                s += Jm[c, r] * e[c]
            for c in range(3, 6):
                s += w2 * Jm[c, r] * e[c]
            b[r] = s
            for c2 in range(r + 1):
                s = 0.0
                for c in range(3):
                    s += Jm[c, r] * Jm[c, c2]
                for c in range(3, 6):
                    s += w2 * Jm[c, r] * Jm[c, c2]
                A[r, c2] = s
                A[c2, r] = s
        accepted = False
        while lam < 1e10:
            mu = lam * (E + 1e-5)
            for r in range(n):
                A[r, r] += mu
            ok = _cholesky_solve(A, b, L, dq)
            for r in range(n):
                A[r, r] -= mu
            if not ok:
                lam *= 8.0
                continue
            for k in range(n):
                v = q[k] + dq[k]
                if v < lower[k]:
                    v = lower[k]
                elif v > upper[k]:
                    v = upper[k]
                qn[k] = v
                qfull[arm_qidx[k]] = v
            fk_all(parent, placement, jtype, axis, qidx, qfull, Ms)
            tool_from_joints(Ms[tool_joint], jft, T)
            pe2, re2 = _pose_error(T, tgt, e)
            E2 = 0.5 * (e[0] ** 2 + e[1] ** 2 + e[2] ** 2 + w2 * (e[3] ** 2 + e[4] ** 2 + e[5] ** 2))
            if E2 < E:
                for k in range(n):
                    q[k] = qn[k]
                E, pe, re = E2, pe2, re2
                lam = max(lam * 0.3, 1e-3)
                accepted = True
                break
            lam *= 8.0
        if not accepted:
            # Stalled (no step lowers the error): restore the state of q and stop.
            for k in range(n):
                qfull[arm_qidx[k]] = q[k]
            fk_all(parent, placement, jtype, axis, qidx, qfull, Ms)
            tool_from_joints(Ms[tool_joint], jft, T)
            pe, re = _pose_error(T, tgt, e)
            break
    return pe, re, it


@nb.njit(cache=True, parallel=True)
def _ik_kernel(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx, grip_qidx, tool_joint, jft,
               lower, upper, qdefault, grip_val, tgt, q0, restarts, max_iter, max_iter_first, tol_p, tol_r,
               wr, q_out, pe_out, re_out, it_out):
    N, Tn = tgt.shape[0], tgt.shape[1]
    n = arm_jid.shape[0]
    nj = parent.shape[0]
    for i in nb.prange(N):
        qfull = qdefault.copy()
        Ms = np.empty((nj, 3, 4))
        T = np.empty((3, 4))
        Jm = np.empty((6, n))
        e = np.empty(6)
        A = np.empty((n, n))
        b = np.empty(n)
        L = np.zeros((n, n))
        dq = np.empty(n)
        qn = np.empty(n)
        q = np.empty(n)
        qbest = np.empty(n)
        prev = np.empty(n)
        for t in range(Tn):
            for g in range(grip_qidx.shape[0]):
                qfull[grip_qidx[g]] = grip_val[i, t]
            if t == 0:
                for k in range(n):
                    q[k] = min(max(q0[i, k], lower[k]), upper[k])
                pe, re, it = _solve_one(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx, tool_joint,
                                        jft, lower, upper, tgt[i, 0], qfull, q, max_iter_first, tol_p, tol_r,
                                        wr, Ms, T, Jm, e, A, b, L, dq, qn)
                tot = it
                if not (pe <= tol_p and re <= tol_r):
                    best = pe * pe + wr * wr * re * re
                    qbest[:] = q
                    for r in range(restarts.shape[0]):
                        for k in range(n):
                            q[k] = min(max(q0[i, k] + restarts[r, k], lower[k]), upper[k])
                        pe2, re2, it2 = _solve_one(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx,
                                                   tool_joint, jft, lower, upper, tgt[i, 0], qfull, q,
                                                   max_iter_first, tol_p, tol_r, wr, Ms, T, Jm, e, A, b, L,
                                                   dq, qn)
                        tot += it2
                        c = pe2 * pe2 + wr * wr * re2 * re2
                        if c < best:
                            best, pe, re = c, pe2, re2
                            qbest[:] = q
                        if pe2 <= tol_p and re2 <= tol_r:
                            break
                    q[:] = qbest
                it = tot
            else:
                for k in range(n):
                    v = q_out[i, t - 1, k]
                    if t >= 2:
                        v += v - q_out[i, t - 2, k]
                    q[k] = min(max(v, lower[k]), upper[k])
                pe, re, it = _solve_one(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx, tool_joint,
                                        jft, lower, upper, tgt[i, t], qfull, q, max_iter, tol_p, tol_r, wr,
                                        Ms, T, Jm, e, A, b, L, dq, qn)
                if not (pe <= tol_p and re <= tol_r) and t >= 2:
                    # Retry from the previous sample itself (the extrapolation may have overshot).
                    for k in range(n):
                        prev[k] = q[k]
                        q[k] = q_out[i, t - 1, k]
                    pe2, re2, it2 = _solve_one(parent, placement, jtype, axis, qidx, arm_jid, arm_qidx,
                                               tool_joint, jft, lower, upper, tgt[i, t], qfull, q, max_iter,
                                               tol_p, tol_r, wr, Ms, T, Jm, e, A, b, L, dq, qn)
                    it += it2
                    if pe2 * pe2 + wr * wr * re2 * re2 < pe * pe + wr * wr * re * re:
                        pe, re = pe2, re2
                    else:
                        q[:] = prev
            for k in range(n):
                q_out[i, t, k] = q[k]
            pe_out[i, t] = pe
            re_out[i, t] = re
            it_out[i, t] = it


# ----------------------------------------------------------------------------------------------
# Python API


def targets_in_base(robot: Robot, pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Tool targets ``base_from_tool`` (..., 3, 4) from task-frame poses (..., 3) and (..., 4) xyzw."""
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    lead = pos.shape[:-1]
    R = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(lead + (3, 3))
    base_from_task = np.linalg.inv(robot.task_from_base)
    out = np.empty(lead + (3, 4))
    out[..., :3, :3] = base_from_task[:3, :3] @ R
    out[..., :3, 3] = pos @ base_from_task[:3, :3].T + base_from_task[:3, 3]
    return out


def _restart_offsets(robot: Robot, count: int) -> np.ndarray:
    rng = np.random.default_rng(12345)
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    return rng.normal(0.0, 0.15, size=(count, robot.n)) * span


def _as_batch(a: np.ndarray, width: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[2] != width:
        raise input_error("solve_ik", name, f"expected shape (N, T, {width}) or (T, {width}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise input_error("solve_ik", name, "NaN or inf values")
    return a


def solve_ik(robot: Robot, pos: np.ndarray, quat_xyzw: np.ndarray, q0: np.ndarray | None = None,
             gripper: np.ndarray | None = None, *, max_iter: int | None = None,
             max_iter_first: int | None = None, restarts: int | None = None) -> IKResult:
    """IK of the tool pose along every demo.

    Parameters
    ----------
    robot : Robot
    pos : (N, T, 3) or (T, 3) float, task frame, m
        fte tool positions.
    quat_xyzw : (N, T, 4) or (T, 4) float
        fte tool orientations, task frame.
    q0 : (N, n) or (n,) float, optional
        Start of the first sample of each demo (e.g. the expert's ``arm_q[0]``, see
        :func:`q0_from_demo`); default the robot's rest pose.
    gripper : (N, T) or (T,) float, optional
        fte gripper values (0 open .. 1 closed) setting the gripper joints (default open).
    max_iter, max_iter_first, restarts : int, optional
        Override ``robot.options.ik_max_iter`` (tracking), ``4 x`` that (first sample) and
        ``ik_restarts``.

    Returns
    -------
    IKResult
        ``q (N, T, n)`` etc.; a 2-D input gives ``N = 1``.
    """
    pos = _as_batch(pos, 3, "pos")
    quat = _as_batch(quat_xyzw, 4, "quat_xyzw")
    if pos.shape[:2] != quat.shape[:2]:
        raise input_error("solve_ik", "quat_xyzw", f"shape {quat.shape} does not match pos {pos.shape}")
    N, Tn = pos.shape[:2]
    n = robot.n
    if q0 is None:
        q0a = np.broadcast_to(robot.rest_q, (N, n))
    else:
        q0a = np.asarray(q0, dtype=np.float64)
        if q0a.shape == (n,):
            q0a = np.broadcast_to(q0a, (N, n))
        if q0a.shape != (N, n) or not np.all(np.isfinite(q0a)):
            raise input_error("solve_ik", "q0", f"expected finite shape ({N}, {n}) or ({n},), got {q0a.shape}")
    if gripper is None:
        g = np.zeros((N, Tn))
    else:
        g = np.asarray(gripper, dtype=np.float64)
        g = np.broadcast_to(g[None] if g.ndim == 1 else g, (N, Tn))
    gv = np.ascontiguousarray(robot.gripper_joint_value(g))
    tgt = np.ascontiguousarray(targets_in_base(robot, pos, quat))
    o = robot.options
    mi = int(o.ik_max_iter if max_iter is None else max_iter)
    mf = int(4 * mi if max_iter_first is None else max_iter_first)
    rs = _restart_offsets(robot, int(o.ik_restarts if restarts is None else restarts))
    q_out = np.empty((N, Tn, n))
    pe = np.empty((N, Tn))
    re = np.empty((N, Tn))
    it = np.empty((N, Tn), np.int32)
    c = robot.chain
    if N and Tn:
        _ik_kernel(c.parent, c.placement, c.jtype, c.axis, c.qidx, robot.arm_joint_ids, robot.arm_qidx,
                   robot.gripper_qidx, robot.tool_joint, np.ascontiguousarray(robot.joint_from_tool[:3]),
                   robot.lower, robot.upper, robot.q_default, gv, tgt, np.ascontiguousarray(q0a), rs, mi, mf,
                   robot.tol_pos_m, robot.tol_rot_rad, ROT_WEIGHT_M, q_out, pe, re, it)
    ok = (pe <= robot.tol_pos_m) & (re <= robot.tol_rot_rad)
    return IKResult(q=q_out, success=ok, pos_err_m=pe, rot_err_rad=re, iterations=it,
                    joint_names=robot.arm_joints)


def ik_first_pose(robot: Robot, pos: np.ndarray, quat_xyzw: np.ndarray, q_start: np.ndarray | None = None) -> IKResult:
    """IK of single poses (N, 3) / (N, 4) from the rest pose (or ``q_start``), restarts included."""
    pos = np.asarray(pos, dtype=np.float64).reshape(-1, 1, 3)
    quat = np.asarray(quat_xyzw, dtype=np.float64).reshape(-1, 1, 4)
    return solve_ik(robot, pos, quat, q_start)


def q0_from_demo(robot: Robot, demo) -> np.ndarray | None:
    """The expert's recorded arm joints at its first sample, in the robot's arm joint order.

    Columns are matched by name when the demo names its joints (``Demo.joint_names``, the teleop
    file's ``arm_joint_names``); otherwise the first ``n`` columns are taken when the width is ``n``
    (arm only) or ``n + len(gripper_joints)`` (arm then gripper, as in Spot's ``arm_q``).

    Returns
    -------
    (n,) float64, or None when the demo has no joints.

    Raises
    ------
    FteError
        ``arm_q`` of the wrong width, or names that miss an arm joint (naming the demo's source).
    """
    joints = getattr(demo, "joints", None)
    if joints is None:
        return None
    return arm_q_of_demo(robot, demo)[0]


def arm_q_of_demo(robot: Robot, demo) -> np.ndarray:
    """The demo's joints (T, n) in the robot's arm joint order (see :func:`q0_from_demo`)."""
    j = np.asarray(demo.joints, dtype=np.float64)
    names = tuple(getattr(demo, "joint_names", ()) or ())
    src = getattr(demo, "source", "demo")
    n = robot.n
    if names:
        missing = [nm for nm in robot.arm_joints if nm not in names]
        if missing:
            raise input_error(src, "arm_joint_names", f"no column for the arm joints {missing}; the file names {list(names)}")
        return j[:, [names.index(nm) for nm in robot.arm_joints]]
    ok = (n, n + len(robot.options.gripper_joints))
    if j.shape[1] not in ok:
        raise input_error(src, "arm_q", f"{j.shape[1]} columns; expected {ok[0]} (arm joints "
                                        f"{list(robot.arm_joints)}) or {ok[1]} (arm then gripper)")
    return j[:, :n]

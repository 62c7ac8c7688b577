"""The robot executing stored actions: an action to a tool target, the IK step that reaches it.

One place for what happens between a dataset's action and the pose the gripper is commanded to,
shared by the closed-loop environment (:class:`fte.env.TaskEnv`, every step) and the dataset
writers (:func:`fte.task.outputs.stored_twin_poses`: the physics twin's object poses of a stored
demo are those of its stored actions executed this way). The twin's contacts are sensitive to
the commanded path far below a millimetre (a 1e-7 rad change of the arm joints moves a grasped and
dropped box by millimetres), so both must compute the same commands from the same float32 actions
with the same operations, not merely close ones.

- :func:`action_target`: a stored-layout action (``delta`` or ``absolute``, ``rot6d`` columns or
  rows, the files' frames and gripper value, :mod:`fte.io.actions`) to fte's task-frame tool
  target and gripper value;
- :func:`reach`: the robot's IK from its current joints towards a target (joint limits enforced,
  a target it cannot reach within its tolerance kept as close as it gets and flagged, a joint
  step over the velocity limit of one control period clipped to it and flagged), and the tool
  pose it reaches (forward kinematics);
- :func:`execute_actions`: a whole stored demo's actions from its first state, one control
  period each.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..io.actions import ACTION_DIM, rot6d_decode
from ..io.conventions import Conventions
from .model import Robot

__all__ = ["action_target", "Reached", "reach", "execute_actions"]


def action_target(action, pos: np.ndarray, quat_xyzw: np.ndarray, *, kind: str, rot6d: str,
                  conventions: Conventions) -> tuple[np.ndarray, np.ndarray, float]:
    """The tool target an action asks for (the inverse of the writers' action encoding).

    Parameters
    ----------
    action : (10,) float
        ``delta``: ``[p_{t+1} - p_t, rot6d(R_t^T R_{t+1}), gripper_{t+1}]``, applied to the current
        pose ``pos`` / ``quat_xyzw``; ``absolute``: ``[p_{t+1}, rot6d(R_{t+1}), gripper_{t+1}]``. The
        6D part is decoded by Gram-Schmidt (any two independent 3-vectors give a rotation).
    pos : (3,) m, quat_xyzw : (4,)
        The current tool pose (fte's, task frame); a ``delta`` action is applied to its stored
        form, the target converted back to fte's frames.
    kind : {"delta", "absolute"}
    rot6d : {"columns", "rows"}
    conventions : Conventions
        The files' frames and gripper value.

    Returns
    -------
    pos (3,) m task frame, quat_xyzw (4,) fte tool, gripper (0 open .. 1 closed, clipped)

    Raises
    ------
    FteError
        An action of the wrong shape, non-finite, or whose 6D part is degenerate.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
        raise FteError(f"action: expected {ACTION_DIM} finite numbers "
                       f"[{'dpos' if kind == 'delta' else 'pos'} (3), rot6d (6), gripper (1)], got "
                       f"shape {np.shape(action)}")
    r6 = a[3:9]
    v1, v2 = r6[:3], r6[3:]
    if np.linalg.norm(v1) < 1e-9 or np.linalg.norm(np.cross(v1, v2)) < 1e-9 * max(np.linalg.norm(v2), 1e-9):
        raise FteError(f"action: the rot6d part {r6.tolist()} does not define a rotation (parallel or zero vectors)")
    conv = conventions
    m = rot6d_decode(r6[None], rot6d)[0]
    if kind == "delta":
        p0, q0 = conv.poses_to_file(np.asarray(pos, dtype=np.float64), np.asarray(quat_xyzw, dtype=np.float64))
        p1 = p0 + a[:3]
        m = Rotation.from_quat(q0).as_matrix() @ m
    else:
        p1 = a[:3].copy()
    p1, q1 = conv.poses_from_file(p1, Rotation.from_matrix(m).as_quat())
    g = float(np.clip(conv.gripper_from_file(np.array(a[9])), 0.0, 1.0))
    return p1, q1, g


@dataclass(frozen=True, eq=False)
class Reached:
    """Where one IK step took the arm.

    Attributes
    ----------
    q : (n,) float64, rad
        The arm joints after the step.
    pos : (3,) float64, m, task frame ; quat_xyzw : (4,) float64
        The tool pose they give (forward kinematics).
    ik_clipped : bool
        The IK did not reach the target within the robot's tolerances.
    speed_clipped : bool
        A joint step was over the velocity limit of the period and was clipped to it.
    """

    q: np.ndarray
    pos: np.ndarray
    quat_xyzw: np.ndarray
    ik_clipped: bool
    speed_clipped: bool


@contextlib.contextmanager
def _one_thread():
    # One sample: the kernels' prange has one iteration, and waking numba's worker threads for
    # it costs more than the work (on this loaded 2-core machine: the IK of an environment step
    # 1.9 -> 0.5 ms with OMP_WAIT_POLICY=PASSIVE, 14 -> 2 ms without). The rows are independent,
    # so the results are the same bits either way.
    import numba

    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(n)


def reach(robot: Robot, q_now: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: float,
          dt: float) -> Reached:
    """The robot's IK step from ``q_now`` (n,) rad towards a tool target over ``dt`` seconds.

    The IK (:func:`fte.robot.solve_ik`, the robot's limits and tolerances) starts at the current
    joints; the joint step is then clipped to ``velocity_limit * dt``.
    """
    from .ik import solve_ik
    from .kinematics import tool_poses

    q_now = np.asarray(q_now, dtype=np.float64)
    with _one_thread():
        ik = solve_ik(robot, np.asarray(pos, dtype=np.float64)[None, None],
                      np.asarray(quat_xyzw, dtype=np.float64)[None, None], q_now, np.array([[gripper]]))
        q1 = ik.q[0, 0]
        lim = robot.velocity_limit * dt
        dq = q1 - q_now
        fast = bool(np.any(np.abs(dq) > lim + 1e-12))
        if fast:
            q1 = q_now + np.clip(dq, -lim, lim)
        m = tool_poses(robot, q1, gripper)
    return Reached(q1, m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat(), not bool(ik.success[0, 0]), fast)


def execute_actions(actions: np.ndarray, pos0: np.ndarray, quat0: np.ndarray, q0: np.ndarray | None, *,
                    robot: Robot | None, kind: str, rot6d: str, conventions: Conventions,
                    dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tool poses and gripper values a sequence of actions commands, one per control period.

    Parameters
    ----------
    actions : (K, 10) float
        Applied in order (a stored demo's first ``T - 1`` actions: the last stored row has no
        next sample).
    pos0 : (3,) m task frame, quat0 : (4,)
        The tool pose at the start (with a robot: the forward kinematics of ``q0``).
    q0 : (n,) rad or None
        The arm joints at the start (None without a robot: the targets are the commands).
    robot : Robot or None
    kind, rot6d, conventions
        The actions' layout and the files' conventions (:func:`action_target`).
    dt : float, s
        The control period.

    Returns
    -------
    pos (K + 1, 3), quat_xyzw (K + 1, 4), gripper (K,)
        Row 0 the start, row ``k + 1`` the pose reached after action ``k``; the gripper value
        each action commands.
    """
    acts = np.asarray(actions)
    p, q = np.asarray(pos0, dtype=np.float64).copy(), np.asarray(quat0, dtype=np.float64).copy()
    qj = None if q0 is None else np.asarray(q0, dtype=np.float64).copy()
    ps, qs, gs = [p], [q], []
    for k in range(len(acts)):
        p, q, g = action_target(acts[k], p, q, kind=kind, rot6d=rot6d, conventions=conventions)
        if robot is not None:
            r = reach(robot, qj, p, q, g, dt)
            qj, p, q = r.q, r.pos, r.quat_xyzw
        ps.append(p)
        qs.append(q)
        gs.append(g)
    return np.stack(ps), np.stack(qs), np.asarray(gs, dtype=np.float64)

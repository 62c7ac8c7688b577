"""The robot's own conventions for what files store (:class:`fte.io.conventions.Conventions`).

A robot declares them in its options (``dataset_frame``, ``ee_frame`` + ``ee_offset``,
``gripper_value``); :func:`robot_conventions` turns a loaded :class:`~fte.robot.Robot` into the
plain numbers the readers and writers use, and :func:`stored_ee_states` computes what the robot
reports for a joint path (forward kinematics of the stored end-effector frame and the gripper
value of the finger joint): the observation its rollout feeds a policy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..io.conventions import Conventions
from ..rotations import fix_quat_signs
from .kinematics import tool_poses
from .model import Robot

__all__ = ["robot_conventions", "stored_ee_states"]


def robot_conventions(robot: Robot) -> Conventions:
    """The conventions files of this robot are written (and its experts read) in."""
    o = robot.options
    base = o.dataset_frame == "base"
    frame_from_task = np.eye(4)
    if base:  # the exact rigid inverse
        r, t = robot.task_from_base[:3, :3], robot.task_from_base[:3, 3]
        frame_from_task = np.eye(4)
        frame_from_task[:3, :3] = r.T
        frame_from_task[:3, 3] = -r.T @ t
    a, b = o.gripper_map
    return Conventions(frame=robot.base_link if base else "task", ee_frame=robot.ee_name, gripper=o.gripper_value,
                       frame_from_task=frame_from_task, tool_from_ee=robot.tool_from_ee,
                       gripper_q=np.array([a, b, robot.gripper_full_open]))


def stored_ee_states(robot: Robot, conv: Conventions, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the robot reports at joint configurations: its end-effector pose and gripper value.

    Parameters
    ----------
    robot : Robot
    conv : Conventions
        :func:`robot_conventions` of ``robot`` (the stored frames and gripper value).
    joints : (T, n + G) float64, rad
        Arm joints then gripper joints (the ``arm_q`` layout of the files).

    Returns
    -------
    pos : (T, 3) m, in ``conv.frame`` ; quat_xyzw : (T, 4), ``conv.ee_frame`` orientation
    (sign-continuous) ; gripper : (T,) the stored gripper value of the first gripper joint
    (fte's closed fraction of the arm's configuration without one).
    """
    j = np.asarray(joints, dtype=np.float64)
    n = robot.n
    if j.ndim != 2 or j.shape[1] < n:
        raise FteError(f"stored_ee_states: expected joints (T, >= {n}), got {j.shape}")
    # The finger does not move the tool frame: the arm joints decide the pose.
    m = conv.ee_from_tool_matrices(tool_poses(robot, j[:, :n], frame="task"))
    quat, _ = fix_quat_signs(Rotation.from_matrix(m[:, :3, :3]).as_quat())
    if len(robot.gripper_qidx) and j.shape[1] > n:
        g = conv.gripper_from_joint(j[:, n])
    else:
        g = np.zeros(len(j))
    return m[:, :3, 3].copy(), quat, g

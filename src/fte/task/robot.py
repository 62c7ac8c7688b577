"""The task's robot: its ``robot:`` section loaded into a :class:`~fte.robot.Robot`.

The section *is* :class:`~fte.robot.RobotOptions` (a packaged robot by name is expanded when the
config is read); its ``urdf`` and ``package_dirs`` resolve against the task file's folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import TaskConfig, load_config
from ..errors import FteError, input_error
from ..io.conventions import FTE_CONVENTIONS, Conventions
from ..robot import Robot, load_robot, robot_conventions, robot_surface_points
from ..robot.model import urdf_options

__all__ = ["task_robot", "render_robot", "robot_target", "task_conventions", "load_expert"]


def task_robot(cfg: TaskConfig) -> Robot | None:
    """The task's robot (None without a ``robot`` section).

    Raises
    ------
    FteError
        A URDF that is missing or does not parse, a missing mesh, an unknown tool frame or joint,
        option values of the wrong length (naming the URDF and the ``robot.*`` item).
    """
    if cfg.robot is None:
        return None
    return load_robot(cfg.robot, cfg.base_dir)


def task_conventions(cfg: TaskConfig, robot: Robot | None = None) -> Conventions:
    """How the task's files store poses and the gripper: its robot's conventions
    (:func:`fte.robot.robot_conventions`), fte's own frames without a robot.

    ``robot``: the task's robot when already loaded (else it is loaded here).
    """
    if cfg.robot is None:
        return FTE_CONVENTIONS
    return robot_conventions(robot if robot is not None else task_robot(cfg))


def load_expert(cfg: TaskConfig, robot: Robot | None = None):
    """The task's expert demo in fte's frames: read in its robot's conventions when the file
    records none of its own (a recording from the robot; :func:`fte.io.loaders.load_demo`)."""
    from ..io.loaders import load_demo

    return load_demo(cfg.expert_path, demo_key=cfg.demo_key, conventions=task_conventions(cfg, robot))


def render_robot(cfg: TaskConfig) -> bool:
    """Whether the images show the robot: ``render.robot``, by default when the task has one."""
    if cfg.robot is None:
        return False
    return True if cfg.render.robot is None else bool(cfg.render.robot)


def robot_target(task: str | Path | None = None, urdf: str | Path | None = None, q=None, *,
                 n_points: int = 20_000) -> np.ndarray:
    """ICP target of ``fte align --robot`` / ``--urdf``: points on the robot's visual surface.

    Parameters
    ----------
    task : path of a task config with a ``robot`` section (the robot at its base pose, task frame)
    urdf : path of a URDF (at the origin; see :func:`fte.robot.model.urdf_options`)
    q : sequence of float, optional
        The arm joints of the configuration the scan shows (default: the robot's rest pose).

    Returns
    -------
    (n_points, 3) float64, task (or URDF root) frame, m
    """
    if (task is None) == (urdf is None):
        raise FteError("robot_target: give a task config or a URDF")
    if task is not None:
        cfg = load_config(task)
        if cfg.robot is None:
            raise input_error(task, "robot", "the task config has no 'robot' section")
        robot = task_robot(cfg)
    else:
        robot = load_robot(urdf_options(urdf))
    qv = None
    if q is not None:
        qv = np.asarray(q, dtype=np.float64)
        if qv.shape != (robot.n,):
            raise input_error(task or urdf, "q", f"expected {robot.n} values (the arm joints "
                                                 f"{list(robot.arm_joints)}), got {len(qv)}")
        if np.any(qv < robot.lower - 1e-9) or np.any(qv > robot.upper + 1e-9):
            bad = [robot.arm_joints[i] for i in np.flatnonzero((qv < robot.lower) | (qv > robot.upper))]
            raise input_error(task or urdf, "q", f"outside the joint limits for {bad}")
    return robot_surface_points(robot, qv, n_points=n_points)

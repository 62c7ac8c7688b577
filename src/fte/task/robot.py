"""The task's robot: its ``robot:`` section loaded into a :class:`~fte.robot.Robot`.

The section *is* :class:`~fte.robot.RobotOptions` (a packaged robot by name is expanded when the
config is read); its ``urdf`` and ``package_dirs`` resolve against the task file's folder.
"""

from __future__ import annotations

from ..config import TaskConfig
from ..robot import Robot, load_robot

__all__ = ["task_robot", "render_robot"]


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


def render_robot(cfg: TaskConfig) -> bool:
    """Whether the images show the robot: ``render.robot``, by default when the task has one."""
    if cfg.robot is None:
        return False
    return True if cfg.render.robot is None else bool(cfg.render.robot)

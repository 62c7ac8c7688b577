"""The robot's surface in a given configuration as an ICP target (the paper's "point-cloud proxy of the
robot in a canonical configuration derived from its kinematic model").

Pass the points as ``target_points`` to :func:`fte.scene.align.align_scene` / :func:`fte.scene.align.icp`
to register a capture that shows the robot to the robot's task frame.
"""

from __future__ import annotations

import numpy as np

from ..errors import input_error
from .kinematics import link_poses
from .meshes import load_meshes, sample_surface
from .model import Robot

__all__ = ["robot_surface_points"]


def robot_surface_points(robot: Robot, q: np.ndarray | None = None, gripper: float = 0.0, *,
                         n_points: int = 20_000, seed: int = 0, kind: str = "visual",
                         links: tuple[str, ...] | None = None, frame: str = "task") -> np.ndarray:
    """Area-weighted points on the robot's meshes in configuration ``q``.

    Parameters
    ----------
    q : (n,) arm joints, optional (default the rest pose)
    gripper : float, fte gripper value (0 open .. 1 closed)
    n_points : int
    seed : int
        ``default_rng(seed)``: the same points every call.
    kind : {"visual", "collision"}
    links : tuple of str, optional
        Only these links (e.g. the ones a capture shows).
    frame : {"task", "base"}
        Points in the task frame (the robot placed at its base pose) or the robot's base frame.

    Returns
    -------
    (n_points, 3) float64, m
    """
    qv = robot.rest_q if q is None else np.asarray(q, dtype=np.float64)
    if qv.shape != (robot.n,):
        raise input_error("robot_surface_points", "q", f"expected ({robot.n},) arm joints, got {qv.shape}")
    if frame not in ("task", "base"):
        raise input_error("robot_surface_points", "frame", f"expected 'task' or 'base', got {frame!r}")
    meshes = load_meshes(robot, kind)
    if links is not None:
        have = {m.link for m in meshes}
        bad = [nm for nm in links if nm not in have]
        if bad:
            raise input_error(robot.urdf, f"{kind} links", f"{bad} have no {kind} geometry; links with some: {sorted(have)}")
    joint, p, _, _, _ = sample_surface(meshes, int(n_points), seed, links)
    M = link_poses(robot, robot.full_q(qv, float(gripper)), frame=frame)
    return np.einsum("pij,pj->pi", M[joint, :3, :3], p) + M[joint, :3, 3]

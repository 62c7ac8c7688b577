"""The hand as the obstacle coupling sees it: points on the links rigid with the tool frame.

The end effector of a real arm is not its tool point: the Spot Arm's hand is 24 cm long and its
jaw 10 cm wide, so a tool point kept 2 cm from a plant's leaves still puts the hand through them.
:func:`hand_body` samples the collision meshes of the tool frame's link and of every link below it
(the gripper's jaws), sets each point into the surface by ``inset_m`` along the inward normal, and
expresses them in fte's tool frame at a few gripper openings; a farthest-point subset about
``spacing_m`` apart keeps the coupling's cost proportional to a few dozen points. The result is a
:class:`fte.motion.avoid.HandBody`, which the coupling poses with the rollout's orientation.
"""

from __future__ import annotations

import numpy as np

from ..motion.avoid import HandBody
from .kinematics import link_poses
from .meshes import load_meshes, sample_surface
from .model import Robot

__all__ = ["hand_body", "hand_joints"]


def hand_joints(robot: Robot) -> np.ndarray:
    """Pinocchio joints rigid with the tool frame or moved only by the gripper: the tool's joint and
    every joint below it, (J',) int64."""
    parent = robot.chain.parent
    out = []
    for j in range(robot.chain.n_joints):
        k = j
        while k != robot.tool_joint and k != 0:
            k = int(parent[k])
        if k == robot.tool_joint:
            out.append(j)
    return np.array(out, np.int64)


def _farthest_points(p: np.ndarray, spacing: float, first: int = 0) -> np.ndarray:
    """Greedy farthest-point subset of ``p`` (P, 3) until every point is within ``spacing`` of one."""
    idx = [first]
    d = np.linalg.norm(p - p[first], axis=1)
    while True:
        k = int(d.argmax())
        if d[k] <= spacing:
            return np.array(idx, np.int64)
        idx.append(k)
        d = np.minimum(d, np.linalg.norm(p - p[k], axis=1))


def hand_body(robot: Robot, *, spacing_m: float = 0.045, inset_m: float = 0.015,
              levels: tuple[float, ...] = (0.0, 0.5, 1.0), n_samples: int = 6000, seed: int = 0) -> HandBody:
    """Points on the hand and gripper in fte's tool frame (cached on the robot per arguments).

    Parameters
    ----------
    robot : Robot
    spacing_m : float, m
        Largest distance of a sampled surface point from the nearest kept point (at the open
        gripper).
    inset_m : float, m
        Depth below the surface (along the inward normal) at which the points sit. With the
        coupling's field inflated by ``avoid.ee_radius_m``, ``ee_radius_m - collision_margin_m``
        makes a point at the threshold a surface about the arm's collision margin from the obstacle.
    levels : tuple of float
        Gripper values (0 open .. 1 closed) the points are posed at.
    n_samples : int
        Area-weighted samples on the hand's collision meshes before the subset.
    seed : int

    Returns
    -------
    HandBody
        ``points`` (len(levels), 1 + B, 3): the tool point, then the B kept points.
    """
    key = ("hand_body", float(spacing_m), float(inset_m), tuple(float(g) for g in levels), int(n_samples), int(seed))
    if key in robot._cache:
        return robot._cache[key]
    meshes = [m for m in load_meshes(robot, "collision") if m.joint in set(hand_joints(robot).tolist())]
    lv = np.sort(np.asarray(levels, dtype=np.float64))
    if not meshes:  # no collision geometry on the hand: the tool point alone
        out = HandBody(points=np.zeros((len(lv), 1, 3)), gripper=lv)
        robot._cache[key] = out
        return out
    joint, local, normal, _, mi = sample_surface(meshes, n_samples, seed)
    # Normals as wound may point in or out; orient each mesh's outward from its vertex centroid.
    sign = np.ones(len(meshes))
    for i, m in enumerate(meshes):
        c = m.triangles().reshape(-1, 3).mean(axis=0)
        sel = mi == i
        if sel.any() and np.mean(np.einsum("ij,ij->i", local[sel] - c, normal[sel])) < 0:
            sign[i] = -1.0
    inner = local - inset_m * sign[mi, None] * normal
    posed = []
    for g in lv:
        M = link_poses(robot, robot.full_q(robot.rest_q, g), frame="base")
        tool = M[robot.tool_joint] @ robot.joint_from_tool
        tool_from_base = np.linalg.inv(tool)
        pts = np.einsum("pij,pj->pi", M[joint, :3, :3], inner) + M[joint, :3, 3]
        posed.append(pts @ tool_from_base[:3, :3].T + tool_from_base[:3, 3])
    posed = np.stack(posed)
    # Subset on the open hand (the widest), the same surface points at every opening.
    open_i = int(np.argmin(lv))
    cand = np.concatenate([np.zeros((1, 3)), posed[open_i]])
    keep = _farthest_points(cand, float(spacing_m))[1:] - 1
    pts = np.concatenate([np.zeros((len(lv), 1, 3)), posed[:, keep]], axis=1)
    out = HandBody(points=pts, gripper=lv)
    robot._cache[key] = out
    return out

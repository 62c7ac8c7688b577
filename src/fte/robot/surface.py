"""The robot's visual meshes as surface Gaussians, posed per frame by forward kinematics.

Once per robot: area-weighted random points on each link's visual meshes (``default_rng(seed)``),
about ``spacing_m`` apart on average, each a flat disc (standard deviation ``0.5 spacing`` along the
surface, ``0.1 spacing`` along the face normal) coloured from the MTL material of its face, else the
URDF material colour. Per frame, :func:`posed_robot_gaussians` moves each link's discs by its joint's
pose (the gripper joints follow fte's gripper value) and bakes the same half-Lambert light as the
procedural scene objects (:mod:`fte.scene.procedural`) using the posed normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import input_error
from ..gaussians import SH_C0, GaussianScene
from .kinematics import link_poses
from .meshes import load_meshes, sample_surface
from .model import Robot

__all__ = ["RobotSurface", "robot_surface", "posed_robot_gaussians", "place_surface", "TANGENT_RATIO", "THICKNESS_RATIO"]

#: Disc standard deviation along the surface / mean spacing (no holes at alpha 0.5 in the
#: silhouette test; larger values only widen the rim at sharp edges).
TANGENT_RATIO = 0.5
#: Disc standard deviation along the normal / mean spacing.
THICKNESS_RATIO = 0.1
#: Light direction of the baked shading (task frame): from above, on the robot's side.
LIGHT = np.array([-0.5, -0.3, 1.0]) / np.linalg.norm([-0.5, -0.3, 1.0])


@dataclass(frozen=True, eq=False)
class RobotSurface:
    """Surface Gaussians of a robot in its joint frames (G Gaussians).

    Attributes
    ----------
    joint : (G,) int64, pinocchio joint each Gaussian moves with
    means : (G, 3) float64, joint frame, m
    normals : (G, 3) float64, unit, joint frame (the disc's local z)
    quats_wxyz : (G, 4) float64, disc orientation in the joint frame
    scales : (G, 3) float64, m
    opacities : (G,) float64
    rgb : (G, 3) float64, unshaded colour, 0..1
    spacing_m : float
    """

    joint: np.ndarray
    means: np.ndarray
    normals: np.ndarray
    quats_wxyz: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    rgb: np.ndarray
    spacing_m: float

    @property
    def n(self) -> int:
        return int(len(self.joint))


def _quats_from_z(n: np.ndarray) -> np.ndarray:
    """wxyz quaternions of rotations taking +z to the unit vectors ``n`` (N, 3) (minimal rotation)."""
    z = np.array([0.0, 0.0, 1.0])
    c = n @ z
    ax = np.cross(np.broadcast_to(z, n.shape), n)
    q = np.concatenate([(1.0 + c)[:, None], ax], axis=1)
    anti = c < -1.0 + 1e-9
    q[anti] = [0.0, 1.0, 0.0, 0.0]  # half turn about x
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def robot_surface(robot: Robot, spacing_m: float = 0.004, seed: int = 0, opacity: float = 0.98) -> RobotSurface:
    """Sample the visual meshes into surface Gaussians (cached on the robot per arguments).

    Parameters
    ----------
    spacing_m : float, m
        Mean distance between neighbouring discs: ``G = total visual area / spacing^2``.
    seed : int
    opacity : float, 0..1
    """
    if not spacing_m > 0:
        raise input_error("robot_surface", "spacing_m", f"expected > 0, got {spacing_m!r}")
    if not 0 < opacity <= 1:
        raise input_error("robot_surface", "opacity", f"expected 0 < opacity <= 1, got {opacity!r}")
    key = ("surface", float(spacing_m), int(seed), float(opacity))
    if key in robot._cache:
        return robot._cache[key]
    meshes = load_meshes(robot, "visual")
    area = 0.0
    for m in meshes:
        t = m.triangles()
        area += 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())
    n = int(np.ceil(area / spacing_m ** 2))
    joint, p, nrm, rgb, _ = sample_surface(meshes, n, seed)
    s = TANGENT_RATIO * spacing_m
    scales = np.tile([s, s, THICKNESS_RATIO * spacing_m], (len(p), 1))
    surf = RobotSurface(joint=joint, means=p, normals=nrm, quats_wxyz=_quats_from_z(nrm), scales=scales,
                        opacities=np.full(len(p), float(opacity)), rgb=rgb, spacing_m=float(spacing_m))
    robot._cache[key] = surf
    return surf


def _mat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # xyzw
    return np.concatenate([q[:, 3:], q[:, :3]], axis=1)


def _quat_mul_wxyz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)


def posed_robot_gaussians(robot: Robot, q: np.ndarray, gripper: float = 0.0, *,
                          surface: RobotSurface | None = None, shading: float = 0.3,
                          label: str = "robot") -> GaussianScene:
    """The robot's surface Gaussians in the task frame for one configuration.

    Parameters
    ----------
    q : (n,) arm joints
    gripper : float, fte gripper value (0 open .. 1 closed)
    surface : RobotSurface, optional
        Default ``robot_surface(robot)``.
    shading : float, 0..1
        Strength of the baked half-Lambert light (0: the material colours as they are).
    label : str
        Label name of every Gaussian (``GaussianScene.label_names``).

    Returns
    -------
    GaussianScene, SH degree 0, float32
    """
    s = robot_surface(robot) if surface is None else surface
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (robot.n,):
        raise input_error("posed_robot_gaussians", "q", f"expected ({robot.n},) arm joints, got {q.shape}")
    M = link_poses(robot, robot.full_q(q, float(gripper)))  # (J, 4, 4) task frame
    return place_surface(s, np.arange(s.n), M, s.joint, shading, label)


def place_surface(s: RobotSurface, idx: np.ndarray, M: np.ndarray, which: np.ndarray, shading: float = 0.3,
                  label: str = "robot") -> GaussianScene:
    """Surface Gaussians ``idx`` placed by task-frame poses: Gaussian ``idx[k]`` by ``M[which[k]]``
    (``M`` (P, 4, 4)), with the baked light of :func:`posed_robot_gaussians`."""
    R = M[which, :3, :3]
    means = np.einsum("gij,gj->gi", R, s.means[idx]) + M[which, :3, 3]
    quats = _quat_mul_wxyz(_mat_to_quat_wxyz(M[:, :3, :3])[which], s.quats_wxyz[idx])
    rgb = s.rgb[idx]
    if shading > 0:
        nw = np.einsum("gij,gj->gi", R, s.normals[idx])
        rgb = rgb * (1.0 - shading * (0.5 - 0.5 * (nw @ LIGHT)))[:, None]
    return GaussianScene(
        means=means.astype(np.float32), quats_wxyz=quats.astype(np.float32),
        scales=s.scales[idx].astype(np.float32), opacities=s.opacities[idx].astype(np.float32),
        sh=((np.clip(rgb, 0, 1) - 0.5) / SH_C0).astype(np.float32)[:, None, :],
        labels=np.zeros(len(idx), np.int32), label_names=(label,),
    )

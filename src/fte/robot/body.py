"""The robot's surface Gaussians split by the frame they move with, for a renderer that reuses the
parts of a frame that did not move (:mod:`fte.scene.render.incremental`).

:class:`RobotBody` holds, once, the surface Gaussians of each moving pinocchio joint frame (a link
and the fixed links under it); per frame, :meth:`RobotBody.poses` gives every such frame's pose and
:meth:`RobotBody.gaussians` one frame's Gaussians placed there, shaded as
:func:`fte.robot.surface.posed_robot_gaussians` shades them: the concatenation over all frames is
that function's scene, Gaussian for Gaussian (in the order of :attr:`RobotBody.order`).
"""

from __future__ import annotations

import numpy as np

from scipy.spatial.transform import Rotation

from ..gaussians import SH_C0, GaussianScene
from .kinematics import link_poses
from .model import Robot
from .surface import LIGHT, RobotSurface, place_surface, robot_surface

__all__ = ["RobotBody"]


class RobotBody:
    """A robot's surface Gaussians per moving frame.

    Parameters
    ----------
    robot : Robot
    surface : RobotSurface, optional
        Default ``robot_surface(robot, spacing_m)``.
    spacing_m : float
        Disc spacing of the default surface, m.
    shading : float
        Baked half-Lambert light (as :func:`~fte.robot.surface.posed_robot_gaussians`).

    Attributes
    ----------
    joints : (L,) int64, the pinocchio joints that carry Gaussians, ascending
    order : (G,) int64, surface indices of the Gaussians in the order of the frames' concatenation
    n_arm : int, arm joints a configuration has (``robot.n``)
    """

    def __init__(self, robot: Robot, surface: RobotSurface | None = None, spacing_m: float = 0.004,
                 shading: float = 0.3):
        self.robot = robot
        self.surface = robot_surface(robot, spacing_m) if surface is None else surface
        self.shading = float(shading)
        self.joints = np.unique(self.surface.joint)
        self._idx = [np.flatnonzero(self.surface.joint == j) for j in self.joints]
        self.order = np.concatenate(self._idx) if self._idx else np.zeros(0, np.int64)
        self.n_arm = robot.n
        # Per frame only three small matrix products per link (placement is on the render path).
        s = self.surface
        self._local = [(s.means[i], s.normals[i], s.quats_wxyz[i], s.rgb[i],
                        s.scales[i].astype(np.float32), s.opacities[i].astype(np.float32)) for i in self._idx]

    @property
    def n_links(self) -> int:
        return int(len(self.joints))

    def poses(self, q: np.ndarray, gripper: float | np.ndarray = 0.0) -> np.ndarray:
        """(..., L, 4, 4) task-frame poses of the frames in :attr:`joints` for arm joints ``q``
        (..., n) (further columns are ignored) and gripper values (...)."""
        q = np.asarray(q, dtype=np.float64)[..., : self.n_arm]
        return link_poses(self.robot, self.robot.full_q(q, np.asarray(gripper, dtype=np.float64)))[..., self.joints, :, :]

    def gaussians(self, link: int, pose: np.ndarray, quat_xyzw: np.ndarray | None = None) -> GaussianScene:
        """Frame ``link``'s Gaussians (index into :attr:`joints`) placed at ``pose`` (4, 4), shaded.

        ``quat_xyzw`` (4,): ``Rotation.from_matrix(pose[:3, :3]).as_quat()`` when the caller has
        it already (one batched call for many poses gives the same values)."""
        M = np.asarray(pose, dtype=np.float64)
        means, normals, quats, rgb, scales, opac = self._local[link]
        R = M[:3, :3]
        x, y, z, w = Rotation.from_matrix(R).as_quat() if quat_xyzw is None else quat_xyzw
        # q_link * q_local as a linear map of q_local (wxyz)
        L = np.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])
        if self.shading > 0:
            rgb = rgb * (1.0 - self.shading * (0.5 - 0.5 * (normals @ (R.T @ LIGHT))))[:, None]
        return GaussianScene(
            means=(means @ R.T + M[:3, 3]).astype(np.float32), quats_wxyz=(quats @ L.T).astype(np.float32),
            scales=scales, opacities=opac,
            sh=((np.clip(rgb, 0, 1) - 0.5) / SH_C0).astype(np.float32)[:, None, :],
            labels=np.zeros(len(means), np.int32), label_names=("robot",))

    def gaussians_reference(self, link: int, pose: np.ndarray) -> GaussianScene:
        """:meth:`gaussians` through :func:`~fte.robot.surface.place_surface` (the slow, general path)."""
        idx = self._idx[link]
        M = np.asarray(pose, dtype=np.float64).reshape(1, 4, 4)
        return place_surface(self.surface, idx, M, np.zeros(len(idx), np.int64), self.shading)

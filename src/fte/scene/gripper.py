"""The gripper as Gaussians attached to the end-effector frame, opening with the gripper state.

It is rendered in every image (scene and wrist cameras) and is never part of the density field.
The end-effector frame is the tool centre point (between the fingertips) with z along the tool
axis (pointing away from the wrist, towards what is grasped) and y along the closing direction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..gaussians import GaussianScene
from .transform import Sim3, transform_scene

__all__ = ["GripperModel", "procedural_gripper"]


@dataclass(frozen=True, eq=False)
class GripperModel:
    """Gripper Gaussians in the end-effector frame.

    Attributes
    ----------
    body : GaussianScene
        Parts that do not move (palm, wrist), end-effector frame, m.
    finger : GaussianScene or None
        One finger at zero opening, centred on the closing axis; it is placed at ``+w/2`` and,
        mirrored, at ``-w/2`` along y for an opening ``w``.
    open_m, closed_m : float
        Opening at gripper value 0 (open) and 1 (closed), m.
    """

    body: GaussianScene
    finger: GaussianScene | None = None
    open_m: float = 0.08
    closed_m: float = 0.01

    def opening(self, gripper: float) -> float:
        """Finger opening for a gripper value (0 open .. 1 closed), m."""
        g = float(np.clip(gripper, 0.0, 1.0))
        return self.open_m + g * (self.closed_m - self.open_m)

    def local(self, gripper: float) -> GaussianScene:
        """All gripper Gaussians in the end-effector frame for this gripper value."""
        if self.finger is None:
            return self.body
        w = self.opening(gripper) / 2
        a = transform_scene(self.finger, Sim3(1.0, np.eye(3), (0.0, w, 0.0)), rotate_sh=False)
        # The other finger is the first one turned half a turn about the tool axis.
        rz = np.diag([-1.0, -1.0, 1.0])
        b = transform_scene(self.finger, Sim3(1.0, rz, (0.0, -w, 0.0)), rotate_sh=False)
        return GaussianScene.concat([self.body, a, b])

    def at(self, world_from_ee: np.ndarray, gripper: float) -> GaussianScene:
        """The gripper in the world frame, labelled ``gripper``."""
        g = self.local(gripper)
        m = np.asarray(world_from_ee, dtype=np.float64)
        out = transform_scene(g, Sim3(1.0, m[:3, :3], m[:3, 3]))
        return replace(out, labels=np.zeros(out.n, np.int32), label_names=("gripper",))

    @classmethod
    def from_splat(cls, path, **kw) -> "GripperModel":
        """A user gripper from a splat file already in the end-effector frame (rigid, no opening)."""
        from ..io.splat import read_scene

        return cls(body=read_scene(path), finger=None, **kw)


def procedural_gripper(*, open_m: float = 0.08, closed_m: float = 0.012, color=(0.22, 0.22, 0.25),
                       pad_color=(0.85, 0.45, 0.1), spacing: float = 0.004, seed: int = 0) -> GripperModel:
    """A parallel-jaw gripper: wrist cylinder, palm, two fingers with coloured pads.

    Fingertips reach the end-effector origin; the palm sits 6 cm behind it (negative z).
    """
    from .procedural import box_gaussians, cylinder_gaussians

    def placed(g, t):
        return transform_scene(g, Sim3(1.0, np.eye(3), t), rotate_sh=False)

    palm = placed(box_gaussians((0.04, open_m + 0.03, 0.02), color, spacing=spacing, seed=seed), (0.0, 0.0, -0.07))
    wrist = placed(cylinder_gaussians(0.025, 0.06, color, spacing=spacing, seed=seed + 1), (0.0, 0.0, -0.11))
    finger = placed(box_gaussians((0.018, 0.008, 0.06), color, spacing=spacing * 0.75, seed=seed + 2), (0.0, 0.006, -0.03))
    pad = placed(box_gaussians((0.018, 0.003, 0.02), pad_color, spacing=spacing * 0.6, seed=seed + 3), (0.0, 0.0005, -0.01))
    return GripperModel(body=GaussianScene.concat([palm, wrist]), finger=GaussianScene.concat([finger, pad]),
                        open_m=open_m, closed_m=closed_m)

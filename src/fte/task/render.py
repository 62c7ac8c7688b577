"""The render plan of a task config: its camera rig, gripper model and demo renderer."""

from __future__ import annotations

import numpy as np

from ..config import TaskConfig
from ..errors import FteError
from ..scene.cameras import Camera
from ..scene.gripper import GripperModel, procedural_gripper
from ..scene.layers import TaskScene
from ..scene.render.demos import CameraRig, DemoRenderer

__all__ = ["camera_rig", "gripper_model", "demo_renderer"]


def camera_rig(cfg: TaskConfig) -> CameraRig:
    """The task's cameras from its ``cameras`` section."""
    cams, wrist = [], []
    for c in cfg.cameras:
        if c.intrinsics is not None:
            fx, fy, cx, cy = c.intrinsics
            k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
        else:
            f = 0.5 * c.height / np.tan(np.radians(c.fov_y_deg) / 2)
            k = np.array([[f, 0, c.width / 2], [0, f, c.height / 2], [0, 0, 1.0]])
        if c.mount == "world" and c.look_at is not None:
            cam = Camera.look_at(c.look_at.eye, c.look_at.target, c.look_at.up, width=c.width, height=c.height, K=k,
                                 name=c.name)
        else:
            pose = c.pose.matrix() if c.pose is not None else np.eye(4)
            cam = Camera(K=k, viewmat=np.linalg.inv(pose), height=c.height, width=c.width, name=c.name)
        cams.append(cam)
        wrist.append(c.mount == "wrist")
    return CameraRig(tuple(cams), tuple(wrist), tuple(c.perturb for c in cfg.cameras),
                     tuple(c.jitter for c in cfg.cameras))


def gripper_model(cfg: TaskConfig) -> GripperModel:
    """The rendered gripper of ``render.gripper``: procedural, or a splat in the end-effector frame."""
    g = cfg.render.gripper
    if g.source == "procedural":
        return procedural_gripper(open_m=g.open_m, closed_m=g.closed_m)
    return GripperModel.from_splat(cfg.resolve(g.source), open_m=g.open_m, closed_m=g.closed_m)


#: Disc spacing of the rendered robot's surface Gaussians, m (9.8k discs for the Spot Arm; 1.3 px at the
#: examples' scene camera, what fte.robot.surface's inset assumes; 4 mm, 39k discs, +67 % render time
#: instead of +24 %, benchmarks/bench_robot.py).
ROBOT_SPACING_M = 0.008


_BODY: list = [None, None]  # (Robot, its RobotBody) of the last call


def demo_renderer(cfg: TaskConfig, scene: TaskScene, renderer: str | None = None, *,
                  incremental: bool = True, robot=None) -> DemoRenderer:
    """The :class:`~fte.scene.render.demos.DemoRenderer` of a task (``renderer`` overrides ``render.renderer``).

    ``incremental=False`` renders every CPU frame in full (the reference the cached path equals).
    ``robot`` (a :class:`fte.robot.Robot`): render the arm from each frame's joints, its own
    gripper instead of ``render.gripper`` (the surface is sampled once, per link).
    """
    if not cfg.cameras:
        raise FteError(f"{cfg.name}: rendering needs at least one entry in 'cameras'")
    body = None
    if robot is not None:
        from ..robot import RobotBody

        # sampled once per Robot object (every shard of a run in one process shares it)
        if _BODY[0] is not robot:
            _BODY[:] = [robot, RobotBody(robot, spacing_m=ROBOT_SPACING_M)]
        body = _BODY[1]
    return DemoRenderer(camera_rig(cfg), scene.objects, gripper_model(cfg), renderer or cfg.render.renderer,
                        background=cfg.render.background, incremental=incremental, robot=body)

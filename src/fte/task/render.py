"""The render plan of a task config: its camera rig, gripper model and demo renderer."""

from __future__ import annotations

import numpy as np

from ..config import TaskConfig
from ..errors import FteError
from ..scene.cameras import Camera
from ..scene.gripper import GripperModel, procedural_gripper
from ..scene.layers import TaskScene
from ..scene.render.demos import CameraRig, DemoRenderer, LinkMount

__all__ = ["camera_rig", "camera_intrinsics", "link_mount", "gripper_model", "demo_renderer"]


def camera_intrinsics(c) -> np.ndarray:
    """``K`` (3, 3) of a camera config at its render (sensor) size: ``intrinsics``, else from
    ``fov_y_deg`` (pinhole ``f = (h/2) / tan(fov/2)``, fisheye ``f = (h/2) / (fov/2)``, the
    equidistant model's), principal point at the centre."""
    if c.intrinsics is not None:
        fx, fy, cx, cy = c.intrinsics
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    w, h = c.render_size
    half = np.radians(c.fov_y_deg) / 2
    f = 0.5 * h / (half if c.model == "fisheye" else np.tan(half))
    return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])


def link_mount(robot, link: str, where: str) -> LinkMount:
    """The :class:`LinkMount` of URDF link ``link`` of ``robot`` (a :class:`fte.robot.Robot`):
    its task-frame poses by forward kinematics, ``static`` when it hangs from no joint (the base)."""
    from ..robot.kinematics import link_poses

    model = robot.model
    fid = model.getFrameId(link)
    if fid >= model.nframes:
        names = sorted({f.name for f in model.frames if str(f.type).endswith("BODY")})
        raise FteError(f"{where}: the robot {robot.urdf.name} has no link {link!r}; links: {names}")
    fr = model.frames[fid]
    joint = int(fr.parentJoint if hasattr(fr, "parentJoint") else fr.parent)  # pinocchio 3 / 2
    placement = np.asarray(fr.placement.homogeneous, dtype=np.float64)

    def poses(joints: np.ndarray, gripper: np.ndarray) -> np.ndarray:
        q = np.asarray(joints, dtype=np.float64)[..., : robot.n]
        return link_poses(robot, robot.full_q(q, gripper))[..., joint, :, :] @ placement

    return LinkMount(link, poses, static=joint == 0)


def camera_rig(cfg: TaskConfig, robot=None) -> CameraRig:
    """The task's cameras from its ``cameras`` section (``robot``: a loaded
    :class:`fte.robot.Robot`, needed by ``mount: link`` cameras; loaded here when not given)."""
    cams, wrist, links, sizes = [], [], [], []
    for i, c in enumerate(cfg.cameras):
        k = camera_intrinsics(c)
        w, h = c.render_size
        model = dict(model=c.model, distortion=tuple(c.distortion) if c.distortion is not None else (0.0,) * 4)
        if c.mount == "world" and c.look_at is not None:
            cam = Camera.look_at(c.look_at.eye, c.look_at.target, c.look_at.up, width=w, height=h, K=k,
                                 name=c.name, **model)
        else:
            pose = c.pose.matrix() if c.pose is not None else np.eye(4)
            cam = Camera(K=k, viewmat=np.linalg.inv(pose), height=h, width=w, name=c.name, **model)
        cams.append(cam)
        wrist.append(c.mount == "wrist")
        if c.mount == "link":
            if robot is None:
                from .robot import task_robot

                robot = task_robot(cfg)
            links.append(link_mount(robot, c.link, f"cameras[{i}].link"))
        else:
            links.append(None)
        sizes.append((c.width, c.height) if (c.width, c.height) != (w, h) else None)
    return CameraRig(tuple(cams), tuple(wrist), tuple(c.perturb for c in cfg.cameras),
                     tuple(c.jitter for c in cfg.cameras), link=tuple(links), output_size=tuple(sizes),
                     gray=tuple(c.color == "gray" for c in cfg.cameras))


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
    return DemoRenderer(camera_rig(cfg, robot), scene.objects, gripper_model(cfg), renderer or cfg.render.renderer,
                        background=cfg.render.background, incremental=incremental, robot=body)

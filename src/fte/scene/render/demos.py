"""Render what the cameras see during a synthesized demo: scene, moved objects, the gripper.

:class:`DemoRenderer` holds the task's static Gaussians (composed once), its movable objects and
gripper model, and the camera rig; :meth:`DemoRenderer.render_episode` renders every frame of one
demo (at the dataset rate) for every camera, with each object at its pose of that frame (pushed,
carried, released; see :mod:`fte.motion.attach`), the gripper opened as the demo says, and the
demo's viewpoint perturbation applied to the scene cameras. With a robot body (an
:class:`fte.robot.RobotBody`, passed in by the task layer) the arm is rendered in its frame's joint
configuration, one keyed part per link, and its own gripper replaces the gripper model.

A camera is fixed in the world, rides on the end effector (``wrist``) or is rigid with a robot
link, posed per frame from the demo's joints by a forward-kinematics function the task layer passes
in (:attr:`CameraRig.link`). It may render at its sensor's size and be shrunk to its output size by
area averaging, and give greyscale replicated to three channels, as a Spot camera reaches a policy
(:mod:`fte.scene.render.imaging`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ...errors import FteError
from ...gaussians import GaussianScene
from ...options import Bounded, draw_rigid
from ..cameras import Camera
from ..gripper import GripperModel
from ..transform import Sim3, transform_scene

__all__ = ["CameraRig", "LinkMount", "DemoRenderer", "camera_perturbations"]


@dataclass(frozen=True, eq=False)
class CameraRig:
    """The cameras of a task.

    Attributes
    ----------
    cameras : tuple of Camera
        Nominal cameras; a wrist camera's ``viewmat`` is ``camera_from_end_effector``.
    wrist : tuple of bool
        Which cameras ride on the end effector.
    perturb : tuple of (Bounded or None)
        Per camera, the per-demo viewpoint change (scene cameras).
    jitter : tuple of (Bounded or None)
        Per camera, the per-frame noise on top.
    link : tuple of (LinkMount or None), optional
        Per camera, the robot link it is rigid with (its ``viewmat`` is then ``camera_from_link``).
    output_size : tuple of ((width, height) or None), optional
        Per camera, the stored image size when it differs from the rendered (sensor) one: the
        rendered image is shrunk by area averaging.
    gray : tuple of bool, optional
        Per camera, store the luma in all three channels (a greyscale sensor).
    """

    cameras: tuple[Camera, ...]
    wrist: tuple[bool, ...]
    perturb: tuple[Bounded | None, ...]
    jitter: tuple[Bounded | None, ...]
    link: tuple = ()
    output_size: tuple = ()
    gray: tuple = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def link_of(self, i: int) -> "LinkMount | None":
        return self.link[i] if self.link else None

    def size_of(self, i: int) -> tuple[int, int]:
        """``(width, height)`` of camera ``i``'s stored images."""
        o = self.output_size[i] if self.output_size else None
        c = self.cameras[i]
        return (int(o[0]), int(o[1])) if o is not None else (c.width, c.height)

    def gray_of(self, i: int) -> bool:
        return bool(self.gray[i]) if self.gray else False


@dataclass(frozen=True, eq=False)
class LinkMount:
    """A camera's robot link: its name and ``poses(joints (T, n), gripper (T,)) -> (T, 4, 4)``,
    the link's world (task-frame) poses; ``static``: the link never moves (the robot's base)."""

    name: str
    poses: object
    static: bool = False


def camera_perturbations(rig: CameraRig, seed: int, index: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per camera, this demo's viewpoint change ``(trans (3,), rotvec (3,))`` (m, rad).

    Drawn from the demo's own generator stream for cameras, so it never changes the motion's
    perturbations, and the same for every frame of the demo.
    """
    rng = np.random.default_rng([int(seed), int(index), 0xCA])
    out = []
    for b in rig.perturb:
        raw = draw_rigid(rng, b)
        out.append((raw[:3], raw[3:]))
    return out


class DemoRenderer:
    """Renders the camera images of demos in a task's scene.

    Parameters
    ----------
    rig : CameraRig
    objects : fte.scene.objects.ObjectScene
        The task's Gaussians (background and objects), robot base frame.
    gripper : GripperModel
    renderer : {"auto", "cpu", "gsplat"}
    background : (3,) RGB in 0..1
    robot : fte.robot.RobotBody, optional
        The arm, rendered from each frame's joints (``render_episode(..., joints=)``) instead of
        ``gripper``: ``robot.poses(q, gripper) -> (L, 4, 4)`` and ``robot.gaussians(l, pose)``.
    """

    def __init__(self, rig: CameraRig, objects, gripper: GripperModel, renderer: str = "auto",
                 background=(0.93, 0.93, 0.95), incremental: bool = True, robot=None):
        from . import get_renderer, render_cpu

        if not rig.cameras:
            raise FteError("rendering needs at least one camera")
        self.rig = rig
        self.render_fn = get_renderer(renderer)
        obj = objects
        static = [obj.background] + [o.placed() for o in obj.objects if not o.movable]
        self.static = GaussianScene.concat(static)
        self.movable = {o.name: o for o in obj.objects if o.movable}
        self.gripper = gripper
        self.robot = robot
        self._links: dict = {}
        self.background = np.asarray(background, dtype=np.float32)
        self.sh_degree = max(self.static.sh_degree, *(o.gaussians.sh_degree for o in self.movable.values()),
                             self.gripper.body.sh_degree)
        self.antialiased = (self.static.antialiased or self.gripper.body.antialiased
                            or any(o.gaussians.antialiased for o in self.movable.values()))
        # CPU: frames reuse the static scene's projection and unchanged tiles (same images; see
        # fte.scene.render.incremental). ``incremental=False`` renders every frame in full.
        self._inc = None
        if incremental and self.render_fn is render_cpu:
            from .incremental import IncrementalRenderer

            self._inc = IncrementalRenderer(self.static, sh_degree=self.sh_degree, background=self.background,
                                            antialiased=self.antialiased)
            self._placed: dict = {}
            self._grip_local: tuple = (None, None)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self.rig.names

    def frame_scene(self, ee_pose: np.ndarray, gripper: float, object_poses: dict[str, np.ndarray],
                    joints: np.ndarray | None = None) -> GaussianScene:
        """All Gaussians of one frame: static scene, objects at ``object_poses``, the gripper (or
        the robot at ``joints``)."""
        parts = [self.static]
        for nm, o in self.movable.items():
            p = object_poses.get(nm, o.pose)
            parts.append(transform_scene(o.gaussians, Sim3(1.0, p[:3, :3], p[:3, 3])))
        if self.robot is not None and joints is not None:
            parts += [p.scene for p in self._robot_parts(joints, gripper)]
        else:
            parts.append(self.gripper.at(ee_pose, gripper))
        return GaussianScene.concat(parts)

    def _robot_parts(self, joints: np.ndarray, gripper: float, links=None) -> list:
        # One part per link, keyed by its pose: a link that did not move keeps its Gaussians (and,
        # in the incremental renderer, its tiles). ``links``: this frame's (poses, quaternions)
        # when render_episode computed them for every frame at once.
        from .incremental import Part

        poses, quats = links if links is not None else (self.robot.poses(joints, gripper), None)
        out = []
        for k, m in enumerate(poses):
            key = ("robot", k, m.tobytes())
            if self._links.get(k, (None,))[0] != key:
                self._links[k] = (key, self.robot.gaussians(k, m, None if quats is None else quats[k]))
            out.append(Part(*self._links[k]))
        return out

    def _episode_links(self, joints: np.ndarray, gripper: np.ndarray):
        """Per frame, the robot's link poses (T, L, 4, 4) and their rotations as quaternions
        (T, L, 4): the values the frame-by-frame path computes, in two batched calls."""
        poses = self.robot.poses(joints, gripper)
        quats = Rotation.from_matrix(poses[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(poses.shape[:-2] + (4,))
        return poses, quats

    def viewmats(self, ee_pose: np.ndarray, perturbation=None, jitter_rng=None, link_poses=None) -> list[np.ndarray]:
        """World-to-camera matrices of every camera for an end-effector pose (``link_poses``: per
        camera, the (4, 4) pose of its link this frame, None for the others; a link camera without
        its link's pose gets None)."""
        from ..cameras import perturb_viewmats

        out = []
        for i, (cam, wr, jit) in enumerate(zip(self.rig.cameras, self.rig.wrist, self.rig.jitter)):
            lk = None if link_poses is None else link_poses[i]
            if self.rig.link_of(i) is not None:
                if lk is None:
                    out.append(None)
                    continue
                vm = cam.viewmat @ np.linalg.inv(lk)
            elif wr:
                vm = cam.viewmat @ np.linalg.inv(ee_pose)
            else:
                vm = cam.viewmat
                if perturbation is not None:
                    tr, rv = perturbation[i]
                    vm = perturb_viewmats(vm, tr, rv)
            if jit is not None and jitter_rng is not None:
                raw = draw_rigid(jitter_rng, jit)
                vm = perturb_viewmats(vm, raw[:3], raw[3:])
            out.append(np.asarray(vm, dtype=np.float64))
        return out

    def frame_parts(self, ee_pose: np.ndarray, gripper: float, object_poses: dict[str, np.ndarray],
                    joints: np.ndarray | None = None, _links=None) -> list:
        """The moving parts of a frame (objects, then the gripper or the robot's links) as keyed
        :class:`~fte.scene.render.incremental.Part`; a part placed as in the last frame is reused."""
        from .incremental import Part

        parts = []
        for nm, o in self.movable.items():
            p = np.asarray(object_poses.get(nm, o.pose), dtype=np.float64)
            key = (nm, p.tobytes())
            if self._placed.get(nm, (None,))[0] != key:
                self._placed[nm] = (key, transform_scene(o.gaussians, Sim3(1.0, p[:3, :3], p[:3, 3])))
            parts.append(Part(*self._placed[nm]))
        if self.robot is not None and joints is not None:
            return parts + self._robot_parts(joints, gripper, _links)
        m = np.asarray(ee_pose, dtype=np.float64)
        g = float(gripper)
        if self._grip_local[0] != g:  # the fingers at this opening
            self._grip_local = (g, self.gripper.local(g))
        # as GripperModel.at (without its labels, which do not render)
        grip = transform_scene(self._grip_local[1], Sim3(1.0, m[:3, :3], m[:3, 3]))
        parts.append(Part(("gripper", m.tobytes(), g), grip))
        return parts

    def _moving(self, i: int) -> bool:
        """Camera ``i`` moves from frame to frame (nothing of the last frame can be reused)."""
        lk = self.rig.link_of(i)
        return bool(self.rig.wrist[i] or self.rig.jitter[i] is not None or (lk is not None and not lk.static))

    def _stored(self, i: int, img: np.ndarray) -> np.ndarray:
        """The sensor image as stored: greyscale (at the sensor, as the robot gives it), shrunk to
        the output size, the luma replicated to three channels (the resize acts per channel, so
        shrinking one channel and replicating it is the same image)."""
        from .imaging import area_resize, luma

        w, h = self.rig.size_of(i)
        if self.rig.gray_of(i):
            y = luma(img)
            y = y if y.shape == (h, w) else area_resize(y, w, h)
            return np.repeat(y[..., None], 3, axis=-1)
        return img if img.shape[:2] == (h, w) else area_resize(img, w, h)

    def render_frame(self, ee_pose, gripper, object_poses, perturbation=None, jitter_rng=None,
                     joints=None, _links=None, link_poses=None) -> list[np.ndarray]:
        """One frame from every camera: list of (H, W, 3) uint8 at each camera's output size
        (``joints``: the robot's, with a robot; ``link_poses``: per camera its link's (4, 4) pose
        this frame, for link-mounted cameras)."""
        vms = self.viewmats(ee_pose, perturbation, jitter_rng, link_poses)
        for cam, vm in zip(self.rig.cameras, vms):
            if vm is None:
                raise FteError(f"camera {cam.name!r} rides on link {self.rig.link_of(self.rig.names.index(cam.name)).name!r}:"
                               " rendering it needs its link's pose (the robot's joints) at every frame")
        if self._inc is not None:
            parts = self.frame_parts(ee_pose, gripper, object_poses, joints, _links)
            return [self._stored(i, self._inc.render(i, vm, cam.K, cam.width, cam.height, parts,
                                                     reuse=not self._moving(i), camera_model=cam.model,
                                                     distortion=cam.distortion).rgb_uint8)
                    for i, (cam, vm) in enumerate(zip(self.rig.cameras, vms))]
        sc = self.frame_scene(ee_pose, gripper, object_poses, joints)
        imgs = []
        for i, (cam, vm) in enumerate(zip(self.rig.cameras, vms)):
            r = self.render_fn(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, vm, cam.K, cam.width,
                               cam.height, background=self.background, sh_degree=self.sh_degree,
                               antialiased=self.antialiased, camera_model=cam.model, distortion=cam.distortion)
            im = r.rgb_uint8 if hasattr(r, "rgb_uint8") else np.clip(np.asarray(r.rgb) * 255 + 0.5, 0, 255).astype(np.uint8)
            imgs.append(self._stored(i, im))
        return imgs

    def render_episode(self, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray,
                       object_poses: dict[str, np.ndarray], perturbation=None, jitter_seed=None,
                       progress=None, joints: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """All frames of one demo.

        Parameters
        ----------
        pos : (T, 3), quat_xyzw : (T, 4), gripper : (T,)
            End-effector trajectory at the dataset rate.
        object_poses : dict name -> (T, 4, 4)
            Poses of the movable objects at those frames.
        perturbation : list of (trans, rotvec) per camera, optional
            This demo's viewpoint change (:func:`camera_perturbations`).
        jitter_seed : int sequence, optional
            Seed of the per-frame jitter stream (cameras with ``jitter``).
        progress : callable(done, total), optional
            Called after each frame (all cameras) with the frames done and ``T``.
        joints : (T, n) array, optional
            The robot's arm joints at those frames (needed with a robot; further columns, the
            gripper joints, are ignored: the gripper follows ``gripper``).

        Returns
        -------
        dict camera name -> (T, H, W, 3) uint8 (H, W: the camera's output size)
        """
        t_n = len(pos)
        mounted = [i for i in range(len(self.rig.cameras)) if self.rig.link_of(i) is not None]
        if (self.robot is not None or mounted) and (joints is None or len(joints) != t_n):
            what = ("the robot needs its joints" if self.robot is not None else
                    f"camera {self.rig.cameras[mounted[0]].name!r} on a link needs the robot's joints")
            raise FteError(f"rendering {what} at every frame ({t_n}), got {None if joints is None else np.shape(joints)}")
        ee = np.tile(np.eye(4), (t_n, 1, 1))
        ee[:, :3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
        ee[:, :3, 3] = pos
        out = {c.name: np.empty((t_n,) + self.rig.size_of(i)[::-1] + (3,), np.uint8)
               for i, c in enumerate(self.rig.cameras)}
        rng = None if jitter_seed is None else np.random.default_rng(jitter_seed)
        links = None
        if self.robot is not None and self._inc is not None:
            links = self._episode_links(np.asarray(joints, dtype=np.float64), np.asarray(gripper, dtype=np.float64))
        cam_links = [None] * len(self.rig.cameras)
        for i in mounted:  # every frame's link pose in one batched forward kinematics
            cam_links[i] = np.asarray(self.rig.link_of(i).poses(np.asarray(joints, dtype=np.float64),
                                                                 np.asarray(gripper, dtype=np.float64)))
        for k in range(t_n):
            imgs = self.render_frame(ee[k], float(gripper[k]), {nm: p[k] for nm, p in object_poses.items()},
                                     perturbation, rng, None if joints is None else joints[k],
                                     None if links is None else (links[0][k], links[1][k]),
                                     [None if cl is None else cl[k] for cl in cam_links])
            for c, im in zip(self.rig.cameras, imgs):
                out[c.name][k] = im
            if progress is not None:
                progress(k + 1, t_n)
        return out

"""The environment's observations and actions, in the datasets' layouts and conventions.

This module is the one place that maps the environment's internal state (fte's frames: the
task-frame tool pose, the gripper 0 = open .. 1 = closed, the arm and gripper joints) to what the
datasets store, and a stored-layout action back to an internal target. :func:`file_states` is the
conversion (the writers' own: with a robot, :func:`fte.robot.conventions.stored_ee_states`, the
forward kinematics of the stored end-effector frame in the stored frame and the finger joint's
gripper value; without one :class:`fte.io.conventions.Conventions`); :func:`observation` builds
every observation the environment returns from it, and :func:`target_from_action` decodes every
action it is given (:mod:`fte.io.actions` layouts, then the conventions back to fte's frames). So
an observation is a row of ``dataset.zarr`` and a stored action row is a valid action.

Keys (``dataset.zarr``'s ``data/`` arrays, one sample each):

- ``lowdim_ee_states`` (10,) float32: ``[eef_pos (3), rot6d(R) (6), gripper (1)]`` in the stored
  frame, end-effector frame and gripper value (the Spot: the ``hand`` in ``body``, open fraction);
- ``lowdim_joint_states`` (J,) float32: arm then gripper joints, rad (with a robot);
- ``lowdim_object_<name>`` (7,) float32: ``[x, y, z, qx, qy, qz, qw]`` of every task object, in
  the stored frame;
- ``rgb_<key>`` (H, W, 3) uint8 per camera (when rendering), in ``output.channel_order`` (the
  examples: BGR, as their dataset.zarr).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.actions import states_from_poses
from ..io.conventions import FTE_CONVENTIONS, Conventions

__all__ = ["ObsLayout", "file_states", "observation", "target_from_action", "observation_space", "action_space"]


@dataclass(frozen=True, eq=False)
class ObsLayout:
    """What an observation holds and in which layout.

    Attributes
    ----------
    rot6d : {"columns", "rows"}
    action : {"delta", "absolute"}
    joint_names : tuple of str
        The stored joints (arm then gripper); empty without a robot.
    object_names : tuple of str
        The objects whose poses are observed (``lowdim_object_<name>``).
    camera_keys : tuple of str
        ``rgb_<key>`` per rendered camera (empty: rendering off).
    image_shape : dict key -> (H, W), or None
        Each camera's stored image size.
    conventions : Conventions
        The stored frames and gripper value (:func:`fte.task.robot.task_conventions`).
    robot : fte.robot.Robot or None
        With a robot, stored poses are the forward kinematics of the stored joints (as the writers).
    channel_order : {"rgb", "bgr"}
        Of the images (``output.channel_order``).
    """

    rot6d: str = "columns"
    action: str = "delta"
    joint_names: tuple[str, ...] = ()
    object_names: tuple[str, ...] = ()
    camera_keys: tuple[str, ...] = ()
    image_shape: dict | None = None
    conventions: Conventions = FTE_CONVENTIONS
    robot: object = None
    channel_order: str = "rgb"


def file_states(layout: ObsLayout, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray,
                joints: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """fte's tool path to the stored end-effector path, as the dataset writers convert it.

    Parameters
    ----------
    layout : ObsLayout
    pos : (T, 3) m task frame, quat_xyzw : (T, 4), gripper : (T,) 0 open .. 1 closed
    joints : (T, J) rad, optional
        Arm then gripper joints; with a robot the stored pose and gripper come from them.

    Returns
    -------
    pos (T, 3) m, quat_xyzw (T, 4), gripper (T,) in the stored frames and gripper value
    """
    conv = layout.conventions
    if joints is not None and layout.robot is not None:
        from ..robot.conventions import stored_ee_states

        return stored_ee_states(layout.robot, conv, np.asarray(joints, dtype=np.float64))
    p, q = conv.poses_to_file(np.asarray(pos, dtype=np.float64), np.asarray(quat_xyzw, dtype=np.float64))
    return p, q, conv.gripper_to_file(np.asarray(gripper, dtype=np.float64))


def observation(layout: ObsLayout, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: float,
                joints: np.ndarray | None = None, objects: dict | None = None,
                images: dict | None = None) -> dict:
    """One observation, exactly as the datasets store a sample.

    Parameters
    ----------
    layout : ObsLayout
    pos : (3,) m, task frame; quat_xyzw : (4,)
        fte's tool pose.
    gripper : float
        fte's gripper value, 0 open .. 1 closed.
    joints : (J,) rad, optional
        Arm then gripper joints (with a robot): the stored pose and gripper value are computed
        from them, as the writers do.
    objects : dict name -> (4, 4), optional
        ``world_from_object`` of the observed objects, task frame.
    images : dict key -> (H, W, 3) uint8, optional
        Per camera key, RGB as rendered (stored in ``layout.channel_order``).

    Returns
    -------
    dict key -> array (see the module docstring)
    """
    jq = None if joints is None else np.asarray(joints, dtype=np.float64)[None]
    p, q, g = file_states(layout, np.asarray(pos, dtype=np.float64)[None], np.asarray(quat_xyzw, dtype=np.float64)[None],
                          np.array([float(gripper)]), jq)
    out = {"lowdim_ee_states": states_from_poses(p, q, g, rot6d=layout.rot6d)[0]}
    if layout.joint_names:
        out["lowdim_joint_states"] = np.asarray(joints, dtype=np.float32).reshape(len(layout.joint_names))
    if layout.object_names:
        m = np.stack([np.asarray(objects[nm], dtype=np.float64) for nm in layout.object_names])
        xyzw = np.concatenate([m[:, :3, 3], Rotation.from_matrix(m[:, :3, :3]).as_quat()], axis=1)
        xyzw = layout.conventions.objects_to_file(xyzw).astype(np.float32)
        for j, nm in enumerate(layout.object_names):
            out[f"lowdim_object_{nm}"] = xyzw[j]
    bgr = layout.channel_order == "bgr"
    for k in layout.camera_keys:
        im = np.asarray(images[k], dtype=np.uint8)
        out[f"rgb_{k}"] = np.ascontiguousarray(im[..., ::-1]) if bgr else im
    return out


def target_from_action(layout: ObsLayout, action, pos: np.ndarray, quat_xyzw: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """The internal target an action asks for: :func:`fte.robot.control.action_target` with the
    layout's action kind, rot6d layout and conventions (a ``delta`` action is applied to the
    observed pose ``pos`` (3,) m / ``quat_xyzw`` (4,), task frame).

    Returns
    -------
    pos (3,) m task frame, quat_xyzw (4,) fte tool, gripper (0 open .. 1 closed, clipped)
    """
    from ..robot.control import action_target

    return action_target(action, pos, quat_xyzw, kind=layout.action, rot6d=layout.rot6d,
                         conventions=layout.conventions)


#: Bound of observed positions, m (the range fte writes poses in, ``fte.task.preflight``).
POS_BOUND_M = 100.0


def observation_space(layout: ObsLayout, joint_limits: tuple | None = None):
    """The gymnasium ``Dict`` space of :func:`observation`.

    ``joint_limits``: ``(lower (J,), upper (J,))`` of the stored joints (rad; default +-10 pi).
    """
    from gymnasium import spaces

    b = POS_BOUND_M
    d = {"lowdim_ee_states": spaces.Box(np.array([-b] * 3 + [-1.0] * 6 + [0.0], np.float32),
                                        np.array([b] * 3 + [1.0] * 6 + [1.0], np.float32), dtype=np.float32)}
    if layout.joint_names:
        j = len(layout.joint_names)
        lo, hi = joint_limits if joint_limits is not None else (np.full(j, -10 * np.pi), np.full(j, 10 * np.pi))
        lo = np.where(np.isfinite(lo), lo, -10 * np.pi) - 1e-4  # float32 rounding at a limit
        hi = np.where(np.isfinite(hi), hi, 10 * np.pi) + 1e-4
        d["lowdim_joint_states"] = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
    for nm in layout.object_names:
        d[f"lowdim_object_{nm}"] = spaces.Box(np.array([-b] * 3 + [-1.0] * 4, np.float32),
                                              np.array([b] * 3 + [1.0] * 4, np.float32), dtype=np.float32)
    for k in layout.camera_keys:
        h, w = layout.image_shape[k]
        d[f"rgb_{k}"] = spaces.Box(0, 255, (h, w, 3), np.uint8)
    return spaces.Dict(d)


def action_space(layout: ObsLayout, pos_bound_m: float = 0.1):
    """The gymnasium ``Box`` of actions: ``delta`` positions within ``pos_bound_m`` per step (the
    examples' demos move under 3 cm per 0.1 s), ``absolute`` within 2 m; rot6d entries in
    [-1, 1]; gripper in [0, 1]."""
    from gymnasium import spaces

    p = pos_bound_m if layout.action == "delta" else 2.0
    lo = np.array([-p] * 3 + [-1.0] * 6 + [0.0], np.float32)
    hi = np.array([p] * 3 + [1.0] * 6 + [1.0], np.float32)
    return spaces.Box(lo, hi, dtype=np.float32)

"""The environment's observations and actions, in the datasets' layouts.

This module is the one place that maps the environment's internal state (fte's frames: the
task-frame tool pose, the gripper 0 = open .. 1 = closed, the arm joints) to what the datasets
store, and a stored-layout action back to an internal target. :func:`observation` builds every
observation the environment returns; :func:`target_from_action` decodes every action it is given.
Both use the dataset writers' own conversions (:mod:`fte.io.actions`), so an observation is a row
of ``dataset.zarr`` and a stored action row is a valid action.

Keys (``dataset.zarr``'s ``data/`` arrays, one sample each):

- ``lowdim_ee_states`` (10,) float32: ``[eef_pos (3), rot6d(R) (6), gripper (1)]``;
- ``lowdim_joint_states`` (J,) float32: arm then gripper joints, rad (with a robot);
- ``lowdim_object_<name>`` (7,) float32: ``[x, y, z, qx, qy, qz, qw]`` of every task object;
- ``rgb_<key>`` (H, W, 3) uint8, RGB, per camera (when rendering).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..io.actions import ACTION_DIM, STATE_DIM, rot6d_decode, states_from_poses

__all__ = ["ObsLayout", "observation", "target_from_action", "observation_space", "action_space"]


@dataclass(frozen=True)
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
    image_shape : (H, W) or None
    """

    rot6d: str = "columns"
    action: str = "delta"
    joint_names: tuple[str, ...] = ()
    object_names: tuple[str, ...] = ()
    camera_keys: tuple[str, ...] = ()
    image_shape: tuple[int, int] | None = None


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
        Arm then gripper joints (with a robot).
    objects : dict name -> (4, 4), optional
        ``world_from_object`` of the observed objects, task frame.
    images : dict key -> (H, W, 3) uint8, optional
        Per camera key, RGB.

    Returns
    -------
    dict key -> array (see the module docstring)
    """
    out = {"lowdim_ee_states": states_from_poses(np.asarray(pos, dtype=np.float64)[None],
                                                 np.asarray(quat_xyzw, dtype=np.float64)[None],
                                                 np.array([float(gripper)]), rot6d=layout.rot6d)[0]}
    if layout.joint_names:
        out["lowdim_joint_states"] = np.asarray(joints, dtype=np.float32).reshape(len(layout.joint_names))
    if layout.object_names:
        m = np.stack([np.asarray(objects[nm], dtype=np.float64) for nm in layout.object_names])
        xyzw = np.concatenate([m[:, :3, 3], Rotation.from_matrix(m[:, :3, :3]).as_quat()], axis=1).astype(np.float32)
        for j, nm in enumerate(layout.object_names):
            out[f"lowdim_object_{nm}"] = xyzw[j]
    for k in layout.camera_keys:
        out[f"rgb_{k}"] = np.asarray(images[k], dtype=np.uint8)
    return out


def target_from_action(layout: ObsLayout, action, pos: np.ndarray, quat_xyzw: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """The internal target an action asks for (the inverse of the writers' action encoding).

    Parameters
    ----------
    layout : ObsLayout
    action : (10,) float
        ``delta``: ``[p_{t+1} - p_t, rot6d(R_t^T R_{t+1}), gripper_{t+1}]``, applied to the current
        pose ``pos`` / ``quat_xyzw`` (the observed one); ``absolute``: ``[p_{t+1}, rot6d(R_{t+1}),
        gripper_{t+1}]``. The 6D part is decoded by Gram-Schmidt (any two independent 3-vectors
        give a rotation).
    pos : (3,) m, quat_xyzw : (4,)
        The current tool pose (task frame).

    Returns
    -------
    pos (3,) m, quat_xyzw (4,), gripper (0 open .. 1 closed, clipped)

    Raises
    ------
    FteError
        An action of the wrong shape, non-finite, or whose 6D part is degenerate.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
        raise FteError(f"action: expected {ACTION_DIM} finite numbers "
                       f"[{'dpos' if layout.action == 'delta' else 'pos'} (3), rot6d (6), gripper (1)], got "
                       f"shape {np.shape(action)}")
    r6 = a[3:9]
    v1, v2 = r6[:3], r6[3:]
    if np.linalg.norm(v1) < 1e-9 or np.linalg.norm(np.cross(v1, v2)) < 1e-9 * max(np.linalg.norm(v2), 1e-9):
        raise FteError(f"action: the rot6d part {r6.tolist()} does not define a rotation (parallel or zero vectors)")
    m = rot6d_decode(r6[None], layout.rot6d)[0]
    if layout.action == "delta":
        r0 = Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)).as_matrix()
        p1 = np.asarray(pos, dtype=np.float64) + a[:3]
        m = r0 @ m
    else:
        p1 = a[:3].copy()
    q1 = Rotation.from_matrix(m).as_quat()
    return p1, q1, float(np.clip(a[9], 0.0, 1.0))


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
        h, w = layout.image_shape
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

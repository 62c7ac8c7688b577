"""Where the objects are during a demo: static, pushed or carried by the end effector.

An object "attached" in a segment moves rigidly with the end effector for that segment: its pose
relative to the end effector is the one at the segment's start (``T_obj(t) = T_ee(t) T_ee(t0)^-1
T_obj(t0)``). Otherwise it stays where it is. By default a manipulated object is attached while
the gripper is closed (grasped and carried); ``segments[k].attach`` names the objects attached in
segment k explicitly (a push moves the box with an open gripper).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["segment_attachments", "object_trajectories"]


def segment_attachments(model, manipulated: tuple[str, ...], attach: tuple = ()) -> list[tuple[str, ...]]:
    """Per segment, the objects that move with the end effector.

    Parameters
    ----------
    model : SkillModel
    manipulated : tuple of str
        Objects attached by default while the gripper is closed.
    attach : tuple of (tuple of str or None)
        Per segment (may be shorter than the model's), the explicit list (None: the default).
    """
    g = model.demo.gripper
    thr = 0.5 * (g.min() + g.max()) if g.max() - g.min() > 1e-3 else np.inf
    out = []
    for k, seg in enumerate(model.segments):
        explicit = attach[k] if k < len(attach) else None
        if explicit is not None:
            out.append(tuple(explicit))
        else:
            out.append(tuple(manipulated) if seg.gripper > thr else ())
    return out


def object_trajectories(pos: np.ndarray, quat_xyzw: np.ndarray, bounds: np.ndarray,
                        attachments: list[tuple[str, ...]], initial: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Poses of the objects at every sample of one demo.

    Parameters
    ----------
    pos : (T, 3), quat_xyzw : (T, 4)
        End-effector trajectory, robot base frame.
    bounds : (K + 1,) int
        Segment boundaries.
    attachments : list of K tuples of names
        Objects moving with the end effector in each segment.
    initial : dict name -> (4, 4)
        World poses at the start of the demo.

    Returns
    -------
    dict name -> (T, 4, 4) world poses.
    """
    t_n = len(pos)
    ee = np.tile(np.eye(4), (t_n, 1, 1))
    ee[:, :3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    ee[:, :3, 3] = pos
    out = {nm: np.repeat(np.asarray(p, dtype=np.float64)[None], t_n, 0) for nm, p in initial.items()}
    for k in range(len(bounds) - 1):
        a, b = int(bounds[k]), int(bounds[k + 1])
        for nm in attachments[k]:
            if nm not in out:
                continue
            rel = np.linalg.inv(ee[a]) @ out[nm][a]
            out[nm][a:] = ee[a:] @ rel if k == len(bounds) - 2 else out[nm][a:]
            out[nm][a:b + 1] = ee[a:b + 1] @ rel
            # After the segment the object stays where it was left.
            out[nm][b + 1:] = out[nm][b]
    return out

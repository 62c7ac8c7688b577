"""The action and state vectors written to demos.h5 and the training datasets.

Two action layouts (``output.action``), both 10 numbers per sample, as in the paper's teleop
HDF5 (``data/demo_<i>/actions``):

* ``delta`` (default, the paper's): ``[dpos (3), rot6d(R_t^T R_{t+1}) (6), gripper_{t+1} (1)]``.
  ``dpos = p_{t+1} - p_t`` in the robot base frame; the rotation is the body-frame increment.
  The last step has no successor: zero translation, the identity rotation, the last gripper.
  Decode: ``p_{t+1} = p_t + dpos``, ``R_{t+1} = R_t · M(rot6d)`` (:func:`poses_from_actions`).
* ``absolute``: ``[p_{t+1} (3), rot6d(R_{t+1}) (6), gripper_{t+1} (1)]``, the next target pose in
  the robot base frame (the last step repeats the last pose). Decode: ``R = M(rot6d)``.

Two 6D rotation layouts (``output.rot6d``), used for actions and states alike:

* ``columns`` (default, the paper's data and Zhou et al.): the first two COLUMNS of ``R``,
  ``[R00, R10, R20, R01, R11, R21]``; ``M`` = Gram-Schmidt on the two 3-vectors, stacked as
  columns (:func:`fte.rotations.matrix_from_rot6d`).
* ``rows`` (pytorch3d's ``matrix_to_rotation_6d``, which Diffusion Policy's
  ``RotationTransformer`` uses): the first two ROWS, ``[R00, R01, R02, R10, R11, R12]``;
  ``M`` = Gram-Schmidt on the two 3-vectors, stacked as rows (``rotation_6d_to_matrix``).
  Decoding ``columns`` data with the ``rows`` decoder gives ``R^T``, the inverse rotation.

The state vector (``lowdim_ee_states`` / LeRobot ``observation.state``) is
``[eef_pos (3), rot6d(R_t) (6), gripper_t (1)]`` with the same 6D layout.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..rotations import fix_quat_signs, matrix_from_rot6d, rot6d_from_matrix

__all__ = [
    "ACTION_DIM",
    "STATE_DIM",
    "ROT6D_CONVENTIONS",
    "ACTION_KINDS",
    "actions_from_poses",
    "poses_from_actions",
    "states_from_poses",
    "rot6d_encode",
    "rot6d_decode",
    "state_names",
    "action_names",
    "convention_attrs",
]

#: Width of one action vector.
ACTION_DIM = 10
#: Width of one state vector ``[eef_pos (3), rot6d (6), gripper (1)]``.
STATE_DIM = 10
#: 6D rotation layouts: the first two columns (default) or the first two rows of R.
ROT6D_CONVENTIONS = ("columns", "rows")
#: Action layouts: relative to the current pose (default) or the next absolute pose.
ACTION_KINDS = ("delta", "absolute")

_IDENTITY_6D = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])


def _check_conventions(rot6d: str, kind: str | None = None) -> None:
    if rot6d not in ROT6D_CONVENTIONS:
        raise FteError(f"rot6d: expected one of {list(ROT6D_CONVENTIONS)}, got {rot6d!r}")
    if kind is not None and kind not in ACTION_KINDS:
        raise FteError(f"action: expected one of {list(ACTION_KINDS)}, got {kind!r}")


def rot6d_encode(mats: np.ndarray, rot6d: str = "columns") -> np.ndarray:
    """6D representation of rotation matrices in the given layout.

    Parameters
    ----------
    mats : (..., 3, 3) array
    rot6d : {"columns", "rows"}
        ``columns``: ``[R00, R10, R20, R01, R11, R21]``; ``rows``: ``[R00, R01, R02, R10, R11, R12]``.

    Returns
    -------
    (..., 6) array
    """
    _check_conventions(rot6d)
    m = np.asarray(mats)
    return rot6d_from_matrix(m if rot6d == "columns" else np.swapaxes(m, -1, -2))


def rot6d_decode(r6: np.ndarray, rot6d: str = "columns") -> np.ndarray:
    """Rotation matrices from 6D vectors of the given layout (Gram-Schmidt), (..., 3, 3)."""
    _check_conventions(rot6d)
    m = matrix_from_rot6d(r6)
    return m if rot6d == "columns" else np.swapaxes(m, -1, -2)


def _as_pose_arrays(pos, quat_xyzw, gripper, fn: str):
    p = np.asarray(pos, dtype=np.float64)
    q = np.asarray(quat_xyzw, dtype=np.float64)
    g = np.asarray(gripper, dtype=np.float64)
    if g.ndim == 2 and g.shape[1] == 1:
        g = g[:, 0]
    if p.ndim != 2 or p.shape[1] != 3 or q.shape != (len(p), 4) or g.shape != (len(p),) or len(p) == 0:
        raise FteError(
            f"{fn}: expected pos (T, 3), quat_xyzw (T, 4), gripper (T,) with T >= 1, "
            f"got {p.shape}, {q.shape}, {np.shape(gripper)}"
        )
    return p, q, g


def actions_from_poses(
    pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray, *, kind: str = "delta", rot6d: str = "columns"
) -> np.ndarray:
    """Actions from an end-effector trajectory.

    Parameters
    ----------
    pos : (T, 3) array, robot base frame, m
    quat_xyzw : (T, 4) array, scalar-last (need not be sign-continuous; renormalised)
    gripper : (T,) or (T, 1) array
    kind : {"delta", "absolute"}
        ``delta``: ``[p_{t+1} - p_t, rot6d(R_t^T R_{t+1}), g_{t+1}]``, the last row
        ``[0, 0, 0, rot6d(I), g_{T-1}]``. ``absolute``: ``[p_{t+1}, rot6d(R_{t+1}), g_{t+1}]``,
        the last row repeating the last pose.
    rot6d : {"columns", "rows"}
        6D layout (:func:`rot6d_encode`).

    Returns
    -------
    (T, 10) float32 array
    """
    _check_conventions(rot6d, kind)
    p, q, g = _as_pose_arrays(pos, quat_xyzw, gripper, "actions_from_poses")
    n = len(p)
    out = np.empty((n, ACTION_DIM), dtype=np.float64)
    r = Rotation.from_quat(q)
    if kind == "absolute":
        nxt = np.append(np.arange(1, n), n - 1)
        out[:, 0:3] = p[nxt]
        out[:, 3:9] = rot6d_encode(r.as_matrix()[nxt], rot6d)
        out[:, 9] = g[nxt]
        return out.astype(np.float32)
    out[:-1, 0:3] = p[1:] - p[:-1]
    out[-1, 0:3] = 0.0
    if n > 1:
        out[:-1, 3:9] = rot6d_encode((r[:-1].inv() * r[1:]).as_matrix(), rot6d)
    out[-1, 3:9] = _IDENTITY_6D
    out[:-1, 9] = g[1:]
    out[-1, 9] = g[-1]
    return out.astype(np.float32)


def states_from_poses(pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray, *,
                      rot6d: str = "columns") -> np.ndarray:
    """(T, 10) float32 states ``[eef_pos, rot6d(R_t), gripper_t]`` in the given 6D layout."""
    _check_conventions(rot6d)
    p, q, g = _as_pose_arrays(pos, quat_xyzw, gripper, "states_from_poses")
    r6 = rot6d_encode(Rotation.from_quat(q).as_matrix(), rot6d)
    return np.concatenate([p, r6, g[:, None]], axis=1).astype(np.float32)


def _cumulative_matmul(m: np.ndarray) -> np.ndarray:
    """Inclusive prefix products ``m[0] @ m[1] @ ... @ m[k]`` for all k, (T, 3, 3).

    Hillis-Steele scan: log2(T) batched matmuls instead of a Python loop over time.
    """
    out = np.array(m, dtype=np.float64, copy=True)
    step = 1
    while step < len(out):
        out[step:] = out[:-step] @ out[step:]
        step *= 2
    return out


def poses_from_actions(
    pos0: np.ndarray, quat0_xyzw: np.ndarray, actions: np.ndarray, *, kind: str = "delta", rot6d: str = "columns"
) -> tuple[np.ndarray, np.ndarray]:
    """Poses back from actions (inverse of :func:`actions_from_poses`).

    Parameters
    ----------
    pos0 : (3,) array, robot base frame, m
        Position of the first sample.
    quat0_xyzw : (4,) array
        Orientation of the first sample.
    actions : (T, 10) array
        As produced by :func:`actions_from_poses` with the same ``kind`` and ``rot6d`` (the
        last row is not used).
    kind, rot6d : as :func:`actions_from_poses`

    Returns
    -------
    pos : (T, 3) float64, m
    quat_xyzw : (T, 4) float64, unit, sign-continuous, starting with the sign of ``quat0_xyzw``.
    """
    _check_conventions(rot6d, kind)
    a = np.asarray(actions, dtype=np.float64)
    p0 = np.asarray(pos0, dtype=np.float64).reshape(3)
    q0 = np.asarray(quat0_xyzw, dtype=np.float64).reshape(4)
    if a.ndim != 2 or a.shape[1] != ACTION_DIM or len(a) == 0:
        raise FteError(f"poses_from_actions: expected actions (T, {ACTION_DIM}) with T >= 1, got {a.shape}")
    n = len(a)
    pos = np.empty((n, 3))
    pos[0] = p0
    r0 = Rotation.from_quat(q0).as_matrix()
    if kind == "absolute":
        pos[1:] = a[:-1, 0:3]
        mats = np.concatenate([r0[None], rot6d_decode(a[:-1, 3:9], rot6d)], axis=0)
    else:
        pos[1:] = p0 + np.cumsum(a[:-1, 0:3], axis=0)
        if n > 1:
            # Gram-Schmidt makes every increment an exact rotation despite float32 storage.
            inc = rot6d_decode(a[:-1, 3:9], rot6d)
            mats = np.concatenate([r0[None], r0 @ _cumulative_matmul(inc)], axis=0)
        else:
            mats = r0[None]
    quat = Rotation.from_matrix(mats).as_quat()
    quat, _ = fix_quat_signs(quat)
    if np.dot(quat[0], q0) < 0:
        quat = -quat
    return pos, quat


def _rot6d_labels(rot6d: str) -> tuple[str, ...]:
    idx = [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1)]
    if rot6d == "rows":
        idx = [(c, r) for r, c in idx]
    return tuple(f"R{r}{c}" for r, c in idx)


def state_names(rot6d: str = "columns") -> tuple[str, ...]:
    """Names of the 10 state columns; the rotation entries name their matrix element ``R<row><col>``."""
    _check_conventions(rot6d)
    return ("eef_pos_x", "eef_pos_y", "eef_pos_z", *(f"eef_{x}" for x in _rot6d_labels(rot6d)), "gripper")


def action_names(kind: str = "delta", rot6d: str = "columns") -> tuple[str, ...]:
    """Names of the 10 action columns (``delta_*`` for the relative layout, ``target_*`` for absolute)."""
    _check_conventions(rot6d, kind)
    pre = "delta" if kind == "delta" else "target"
    return (f"{pre}_pos_x", f"{pre}_pos_y", f"{pre}_pos_z", *(f"{pre}_{x}" for x in _rot6d_labels(rot6d)),
            "gripper_next")


_LAYOUT_TEXT = {
    "columns": "first two columns of R, [R00, R10, R20, R01, R11, R21] (Zhou et al.; the paper's data)",
    "rows": "first two rows of R, [R00, R01, R02, R10, R11, R12] (pytorch3d matrix_to_rotation_6d)",
    "delta": "[p_{t+1} - p_t (base frame), rot6d(R_t^T R_{t+1}), gripper_{t+1}]; last row: zero motion",
    "absolute": "[p_{t+1}, rot6d(R_{t+1}), gripper_{t+1}] (base frame); last row repeats the last pose",
}


def convention_attrs(kind: str = "delta", rot6d: str = "columns") -> dict[str, str]:
    """The layouts as file attributes: ``rot6d``, ``rot6d_layout``, ``action``, ``action_layout``, ``state_layout``."""
    _check_conventions(rot6d, kind)
    return {
        "rot6d": rot6d,
        "rot6d_layout": _LAYOUT_TEXT[rot6d],
        "action": kind,
        "action_layout": _LAYOUT_TEXT[kind],
        "state_layout": "[eef_pos (base frame, m), rot6d(R_t), gripper_t]",
    }

"""One demonstration at the dataset rate, as the dataset writers take it.

:class:`Episode` is what :class:`fte.io.zarr_dp.DPZarrWriter` and
:class:`fte.io.lerobot.LeRobotWriter` write: poses, gripper, actions, optional arm joints
and camera images, all sampled on one regular clock (10 Hz by default, the paper's policy rate).
:func:`resample_episode` brings a trajectory recorded at any rate onto that clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import input_error
from ..rotations import fix_quat_signs
from .actions import (
    ACTION_DIM,
    ACTION_KINDS,
    ROT6D_CONVENTIONS,
    STATE_DIM,
    actions_from_poses,
    states_from_poses,
)

__all__ = ["Episode", "resample_episode", "resample_poses", "episode_layout", "STATE_DIM", "DEFAULT_RATE_HZ"]

#: The dataset rate used when none is given, Hz.
DEFAULT_RATE_HZ = 10.0


def _as_float(x, name: str, shape_tail: tuple[int, ...], n: int | None, src: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise input_error(src, name, f"expected numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    want = ("T",) + shape_tail
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail or (n is not None and len(a) != n):
        raise input_error(src, name, f"expected shape {want} with T = {n}, got {a.shape}")
    return a


def _gripper_1d(x, n: int | None, src: str) -> np.ndarray:
    g = np.asarray(x)
    if g.ndim == 2 and g.shape[1] == 1:
        g = g[:, 0]
    return _as_float(g, "gripper", (), n, src)


@dataclass(frozen=True, eq=False)
class Episode:
    """One demonstration sampled at the dataset rate.

    Attributes
    ----------
    t : (T,) float64, s
        Strictly increasing sample times (only their count matters to the writers, which
        store ``frame_index / fps``; kept for provenance).
    eef_pos : (T, 3) float64, robot base frame, m
    eef_quat_xyzw : (T, 4) float64
        Unit, scalar-last (renormalised on construction).
    gripper : (T,) float64
        Gripper command as recorded.
    actions : (T, 10) float32
        In the layout ``action_kind`` / ``rot6d`` say (:mod:`fte.io.actions`): by default
        ``[Δpos, rot6d(R_t^T R_{t+1}), gripper_{t+1}]``; computed from the poses when not given.
    joints : (T, J) float64 or None
        Arm joint positions (``arm_q``), rad; None when the episode has no joint states.
    images : dict camera name -> (T, H, W, 3) uint8
        RGB frames per camera (OpenCV camera convention, row-major ``(H, W)``).
    task : str
        Natural-language task (LeRobot's per-episode task string).
    attrs : dict
        Free-form metadata (kept by the caller; the writers do not interpret it).
    joint_names : tuple of str
        Names of the ``J`` joints (empty: unnamed, or no joints).
    rot6d : {"columns", "rows"}
        6D rotation layout of :attr:`lowdim_ee_states` and of computed actions.
    action_kind : {"delta", "absolute"}
        Layout of :attr:`actions` (given actions are taken to be in this layout).
    objects : (T, M, 7) float64 or None
        Every task object's pose ``[x, y, z, qx, qy, qz, qw]`` at every sample (the frame of
        ``eef_pos``, m); None when the episode has none.
    object_names : tuple of str
        Names of the ``M`` objects.
    """

    t: np.ndarray
    eef_pos: np.ndarray
    eef_quat_xyzw: np.ndarray
    gripper: np.ndarray
    actions: np.ndarray | None = None
    joints: np.ndarray | None = None
    images: Mapping[str, np.ndarray] = field(default_factory=dict)
    task: str = ""
    attrs: dict[str, Any] = field(default_factory=dict)
    joint_names: tuple[str, ...] = ()
    rot6d: str = "columns"
    action_kind: str = "delta"
    objects: np.ndarray | None = None
    object_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        src = "Episode"
        t = _as_float(self.t, "t", (), None, src)
        n = len(t)
        if n == 0:
            raise input_error(src, "t", "empty episode (T = 0)")
        if n > 1 and not np.all(np.diff(t) > 0):
            raise input_error(src, "t", "timestamps must be strictly increasing")
        pos = _as_float(self.eef_pos, "eef_pos", (3,), n, src)
        q = _as_float(self.eef_quat_xyzw, "eef_quat_xyzw", (4,), n, src)
        norms = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(norms)) or np.any(norms < 1e-6):
            raise input_error(src, "eef_quat_xyzw", "zero or non-finite quaternion")
        q = q / norms[:, None]
        g = _gripper_1d(self.gripper, n, src)
        if self.rot6d not in ROT6D_CONVENTIONS:
            raise input_error(src, "rot6d", f"expected one of {list(ROT6D_CONVENTIONS)}, got {self.rot6d!r}")
        if self.action_kind not in ACTION_KINDS:
            raise input_error(src, "action_kind", f"expected one of {list(ACTION_KINDS)}, got {self.action_kind!r}")
        for name, a in (("t", t), ("eef_pos", pos), ("gripper", g)):
            if not np.all(np.isfinite(a)):
                raise input_error(src, name, "non-finite values")
        if self.actions is None:
            act = actions_from_poses(pos, q, g, kind=self.action_kind, rot6d=self.rot6d)
        else:
            act = _as_float(self.actions, "actions", (ACTION_DIM,), n, src).astype(np.float32)
        jq = None
        if self.joints is not None:
            jq = np.asarray(self.joints)
            if jq.ndim != 2:
                raise input_error(src, "joints", f"expected shape (T, J), got {jq.shape}")
            jq = _as_float(jq, "joints", (jq.shape[1],), n, src)
            if not np.all(np.isfinite(jq)):
                raise input_error(src, "joints", "non-finite values")
        names = tuple(str(x) for x in (self.joint_names or ()))
        if names and (jq is None or len(names) != jq.shape[1]):
            raise input_error(src, "joint_names", f"{len(names)} names for "
                                                  f"{'no joints' if jq is None else f'{jq.shape[1]} joints'}")
        imgs: dict[str, np.ndarray] = {}
        for k, im in dict(self.images or {}).items():
            im = np.asarray(im)
            if im.dtype != np.uint8 or im.ndim != 4 or im.shape[0] != n or im.shape[3] != 3:
                raise input_error(src, f"images[{k!r}]", f"expected ({n}, H, W, 3) uint8, got {im.shape} {im.dtype}")
            imgs[str(k)] = im
        if not isinstance(self.task, str):
            raise input_error(src, "task", f"expected a string, got {type(self.task).__name__}")
        obj = None
        onames = tuple(str(x) for x in (self.object_names or ()))
        if self.objects is not None:
            obj = np.asarray(self.objects, dtype=np.float64)
            if obj.ndim != 3 or obj.shape[0] != n or obj.shape[2] != 7 or not np.all(np.isfinite(obj)):
                raise input_error(src, "objects", f"expected finite ({n}, M, 7) poses, got {obj.shape}")
            if len(onames) != obj.shape[1] or len(set(onames)) != len(onames) or not all(onames):
                raise input_error(src, "object_names", f"expected {obj.shape[1]} unique names, got {list(onames)}")
        elif onames:
            raise input_error(src, "object_names", "names given without objects")
        # Frozen dataclass: normalised copies are stored through object.__setattr__.
        for name, v in (("t", t), ("eef_pos", pos), ("eef_quat_xyzw", q), ("gripper", g), ("actions", act),
                        ("joints", jq), ("images", imgs), ("attrs", dict(self.attrs or {})),
                        ("joint_names", names), ("objects", obj), ("object_names", onames)):
            object.__setattr__(self, name, v)

    @property
    def n(self) -> int:
        """Number of samples ``T``."""
        return int(len(self.t))

    def __len__(self) -> int:
        return self.n

    @property
    def lowdim_ee_states(self) -> np.ndarray:
        """(T, 10) float32 ``[eef_pos (3), rot6d(R_t) (6), gripper (1)]``.

        ``rot6d`` in the layout :attr:`rot6d` says: by default the first two columns of the
        end-effector rotation matrix (the paper's convention, which its Diffusion Policy fork
        stores as ``data/lowdim_ee_states``). Upstream Diffusion Policy's ``RotationTransformer``
        (pytorch3d) reads the first two ROWS; write with ``rot6d="rows"`` for it.
        """
        return states_from_poses(self.eef_pos, self.eef_quat_xyzw, self.gripper, rot6d=self.rot6d)

    @property
    def camera_names(self) -> tuple[str, ...]:
        """Names of the cameras with images, in insertion order."""
        return tuple(self.images)


def episode_layout(first: tuple, ep: "Episode", where: str) -> tuple:
    """The ``(rot6d, action_kind)`` a dataset is written in: the first episode's (``first`` is
    ``(None, None)`` before it); a later episode in another layout is an error naming ``where``."""
    if first[0] is None:
        return ep.rot6d, ep.action_kind
    if (ep.rot6d, ep.action_kind) != tuple(first):
        raise input_error(where, "rot6d/action_kind", f"({ep.rot6d}, {ep.action_kind}) differs from the first "
                                                      f"episode's ({first[0]}, {first[1]})")
    return tuple(first)


def _resample_times(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """``t0 + k / rate`` up to ``t1``, ending exactly on ``t1``.

    A remainder of at most a quarter period is absorbed by moving the last grid point onto
    ``t1`` (no near-duplicate final frame); a longer one gets ``t1`` appended.
    """
    dt = 1.0 / rate_hz
    k = int(np.floor((t1 - t0) * rate_hz + 1e-9))
    grid = t0 + np.arange(k + 1) * dt
    rem = t1 - grid[-1]
    if k == 0:
        return np.array([t0, t1]) if rem > 1e-9 else grid
    if rem <= 0.25 * dt:
        grid[-1] = t1
        return grid
    return np.append(grid, t1)


def resample_episode(
    t: np.ndarray,
    pos: np.ndarray,
    quat_xyzw: np.ndarray,
    gripper: np.ndarray,
    rate_hz: float = DEFAULT_RATE_HZ,
    joints: np.ndarray | None = None,
    hold_joints: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Resample a trajectory onto the dataset clock ``t[0] + k / rate_hz``.

    Parameters
    ----------
    t : (N,) or (N, 1) array, s, strictly increasing
    pos : (N, 3) array, robot base frame, m
        Interpolated linearly.
    quat_xyzw : (N, 4) array
        Interpolated by spherical linear interpolation (:class:`scipy.spatial.transform.Slerp`).
    gripper : (N,) or (N, 1) array
        Zero-order hold (the last sample at or before each new time), so a command is never
        blended into a value the operator did not send.
    rate_hz : float
        Dataset rate, Hz (10 by default).
    joints : (N, J) array, rad, optional
        Interpolated linearly, except the last ``hold_joints`` columns.
    hold_joints : int
        Trailing columns of ``joints`` that are the gripper's joints: held as ``gripper`` is
        (zero-order hold, the same source sample), so the stored finger joints are the gripper
        command a frame shows, never a blend of two.

    Returns
    -------
    t : (M,) float64, s
        Starts at ``t[0]`` and ends exactly at ``t[-1]`` (the first and last samples are kept);
        the last step is shortened or stretched by at most a quarter period to land there.
    pos : (M, 3) float64
    quat_xyzw : (M, 4) float64, unit, sign-continuous, with the sign of the input's first sample
    gripper : (M,) float64
    joints : (M, J) float64 or None
    """
    src = "resample_episode"
    tt = np.asarray(t, dtype=np.float64)
    if tt.ndim == 2 and tt.shape[1] == 1:
        tt = tt[:, 0]
    tt = _as_float(tt, "t", (), None, src)
    n = len(tt)
    if n == 0:
        raise input_error(src, "t", "empty trajectory")
    if not np.all(np.isfinite(tt)) or (n > 1 and not np.all(np.diff(tt) > 0)):
        raise input_error(src, "t", "timestamps must be finite and strictly increasing")
    rate = float(rate_hz)
    if not np.isfinite(rate) or rate <= 0:
        raise input_error(src, "rate_hz", f"expected a positive rate, got {rate_hz!r}")
    p = _as_float(pos, "pos", (3,), n, src)
    q = _as_float(quat_xyzw, "quat_xyzw", (4,), n, src)
    g = _gripper_1d(gripper, n, src)
    jq = None
    if joints is not None:
        jq = np.asarray(joints)
        if jq.ndim != 2:
            raise input_error(src, "joints", f"expected shape (N, J), got {jq.shape}")
        jq = _as_float(jq, "joints", (jq.shape[1],), n, src)
    if not 0 <= int(hold_joints) <= (0 if jq is None else jq.shape[1]):
        raise input_error(src, "hold_joints", f"expected 0 .. {0 if jq is None else jq.shape[1]} (the joints' "
                          f"trailing gripper columns), got {hold_joints!r}")
    hold_joints = int(hold_joints)
    norms = np.linalg.norm(q, axis=1)
    if not np.all(np.isfinite(norms)) or np.any(norms < 1e-6):
        raise input_error(src, "quat_xyzw", "zero or non-finite quaternion")
    q = q / norms[:, None]
    if n == 1:
        return tt.copy(), p.copy(), q, g.copy(), None if jq is None else jq.copy()
    rot = Rotation.from_quat(q)

    tn = _resample_times(tt[0], tt[-1], rate)
    # Segment index and fraction for every new time; one gather serves positions and joints.
    i = np.clip(np.searchsorted(tt, tn, side="right") - 1, 0, n - 2)
    w = ((tn - tt[i]) / (tt[i + 1] - tt[i]))[:, None]
    pn = p[i] * (1.0 - w) + p[i + 1] * w
    jn = None if jq is None else jq[i] * (1.0 - w) + jq[i + 1] * w
    qn = Slerp(tt, rot)(tn).as_quat()
    qn, _ = fix_quat_signs(qn)
    if np.dot(qn[0], q[0]) < 0:
        qn = -qn
    # A new time within 1 ns after rounding of a recorded one counts as that one.
    hold = np.clip(np.searchsorted(tt, tn + 1e-9, side="right") - 1, 0, n - 1)
    gn = g[hold]
    if jn is not None and hold_joints > 0:
        jn[:, -hold_joints:] = jq[hold, -hold_joints:]
    return tn, pn, qn, gn, jn


def resample_poses(t: np.ndarray, poses: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Object poses ``(T, M, 7)`` ``[x, y, z, qx, qy, qz, qw]`` at times ``t`` resampled at ``t_new``
    (inside ``[t[0], t[-1]]``): positions linearly, rotations by slerp, as
    :func:`resample_episode` resamples the end effector (a carried object stays where the hand holds it).

    Returns
    -------
    (T', M, 7) float64
    """
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    p = np.asarray(poses, dtype=np.float64)
    tn = np.asarray(t_new, dtype=np.float64)
    n, m = p.shape[:2]
    if n == 1:
        return np.repeat(p, len(tn), axis=0)
    i = np.clip(np.searchsorted(tt, tn, side="right") - 1, 0, n - 2)
    w = np.clip((tn - tt[i]) / (tt[i + 1] - tt[i]), 0.0, 1.0)[:, None, None]
    out = np.empty((len(tn), m, 7))
    out[..., :3] = p[i, :, :3] * (1.0 - w) + p[i + 1, :, :3] * w
    for j in range(m):
        out[:, j, 3:] = Slerp(tt, Rotation.from_quat(p[:, j, 3:]))(np.clip(tn, tt[0], tt[-1])).as_quat()
    return out

"""The expert-trajectory data model: :class:`Demo` and :class:`Segment`, and their validation.

Every reader in :mod:`fte.io` ends in :func:`make_demo`, so all formats get the same checks.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import input_error
from .rotations import fix_quat_signs

__all__ = ["Demo", "Segment", "make_demo", "marks_to_indices"]

#: A quaternion whose norm is further than this from 1 is rejected rather than renormalised.
QUAT_NORM_TOL = 0.1
#: Below this norm a quaternion is treated as zero (no rotation can be recovered).
QUAT_ZERO_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class Demo:
    """One end-effector trajectory in the robot base frame.

    Attributes
    ----------
    t : (T,) float64, s
        Strictly increasing timestamps (the first need not be zero).
    pos : (T, 3) float64, task frame, m (fte's tool frame; files may store another frame, converted
        when read: :mod:`fte.io.conventions`)
        End-effector positions.
    quat_xyzw : (T, 4) float64
        End-effector orientations, unit, scalar-last, sign-continuous.
    gripper : (T,) float64
        Gripper command/state as recorded (teleop convention: larger means more closed,
        but only its changes matter to segmentation).
    marks : tuple of int
        Operator split points: sample indices where a new segment starts (0 < i < T).
    joints : (T, J) float64 or None
        Arm joint positions when the source has them.
    joint_names : tuple of str
        Names of the ``J`` joints (empty when unknown).
    source : str
        Where the demo came from (file and key), for messages.
    extras : dict
        Other per-step arrays the reader kept (e.g. images), keyed by their dataset name.
    """

    t: np.ndarray
    pos: np.ndarray
    quat_xyzw: np.ndarray
    gripper: np.ndarray
    marks: tuple[int, ...] = ()
    joints: np.ndarray | None = None
    joint_names: tuple[str, ...] = ()
    source: str = "<memory>"
    extras: dict = field(default_factory=dict)

    @property
    def arm_q(self) -> np.ndarray | None:
        """The arm's joint states (T, J) as recorded (teleop ``obs/arm_q``), or None; alias of ``joints``."""
        return self.joints

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        """Names of the ``arm_q`` columns (teleop root ``arm_joint_names``); alias of ``joint_names``."""
        return self.joint_names

    @property
    def n(self) -> int:
        """Number of samples ``T``."""
        return int(len(self.t))

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]``, s."""
        return float(self.t[-1] - self.t[0])

    def slice(self, start: int, stop: int) -> "Demo":
        """Samples ``start`` to ``stop`` inclusive, as a new Demo (marks re-based)."""
        sl = slice(start, stop + 1)
        return replace(
            self,
            t=self.t[sl],
            pos=self.pos[sl],
            quat_xyzw=self.quat_xyzw[sl],
            gripper=self.gripper[sl],
            marks=tuple(m - start for m in self.marks if start < m <= stop),
            joints=None if self.joints is None else self.joints[sl],
            extras={k: v[sl] for k, v in self.extras.items()},
        )


@dataclass(frozen=True)
class Segment:
    """A contiguous part of a demo, modelled by one pose DMP.

    Consecutive segments share their boundary sample: segment k covers samples
    ``start..stop`` inclusive and segment k+1 starts at ``stop``.

    Attributes
    ----------
    index : int
        Position in the demo's segment list.
    start, stop : int
        First and last sample index (inclusive).
    gripper : float
        Median gripper value over the segment.
    reason : str
        Why the segment starts here: ``"start"``, ``"mark"``, ``"gripper"`` or ``"pause"``.
    label : str
        Human-readable name (from the task config when given).
    """

    index: int
    start: int
    stop: int
    gripper: float
    reason: str = "start"
    label: str = ""

    @property
    def n(self) -> int:
        """Number of samples, both boundaries included."""
        return self.stop - self.start + 1


def marks_to_indices(marks: np.ndarray | list | tuple | None, n: int, source: str = "marks") -> tuple[int, ...]:
    """Normalise operator marks to sorted split indices.

    Parameters
    ----------
    marks : sequence of int, or (T,) bool/flag array, or None
        Either split indices, or a per-step array that is non-zero where the operator pressed
        the mark button (a run of non-zero samples counts once, at its first sample).
    n : int
        Number of samples ``T`` of the demo.

    Returns
    -------
    tuple of int, each in ``1..T-2``, sorted and unique.
    """
    if marks is None:
        return ()
    m = np.asarray(marks)
    if m.size == 0:
        return ()
    if m.ndim == 2 and m.shape[1] == 1:
        m = m[:, 0]
    if m.ndim != 1:
        raise input_error(source, None, f"expected split indices or a per-step flag array, got shape {m.shape}")
    if m.dtype == bool and len(m) != n:
        raise input_error(source, None, f"per-step mark flags have length {len(m)}, expected {n}")
    if len(m) == n:
        # A per-step flag array (any non-zero value is a press); an index list has at most n - 2 entries.
        flags = np.asarray(m != 0)
        idx = np.flatnonzero(flags & ~np.concatenate([[False], flags[:-1]]))
    else:
        if m.dtype.kind not in "biuf" or not np.all(np.isfinite(m)) or not np.allclose(m, np.round(m)):
            raise input_error(source, None, "split indices must be whole numbers")
        idx = np.round(m).astype(np.int64)
        if np.any(idx < 0) or np.any(idx >= n):
            raise input_error(source, None, f"split index out of range 0..{n - 1}: {idx[(idx < 0) | (idx >= n)].tolist()}")
    idx = np.unique(idx)
    idx = idx[(idx > 0) & (idx < n - 1)]
    return tuple(int(i) for i in idx)


def make_demo(
    t: np.ndarray,
    pos: np.ndarray,
    quat_xyzw: np.ndarray,
    gripper: np.ndarray | None = None,
    *,
    marks=None,
    joints: np.ndarray | None = None,
    joint_names=(),
    source: str = "<memory>",
    extras: dict | None = None,
    min_samples: int = 4,
) -> Demo:
    """Validate raw arrays and build a :class:`Demo`.

    Checks (each failure raises :class:`fte.FteError` naming ``source`` and the field):
    matching lengths, finite values, strictly increasing timestamps, non-zero quaternions
    within ``QUAT_NORM_TOL`` of unit length. Near-unit quaternions are renormalised and
    sign flips between steps are undone (with a warning).

    Parameters
    ----------
    t : (T,) or (T, 1) array, s
    pos : (T, 3) array, robot base frame, m
    quat_xyzw : (T, 4) array, scalar-last
    gripper : (T,) or (T, 1) array, optional (zeros when missing)
    marks : split indices or per-step flags, optional
    joints : (T, J) array, optional
    joint_names : sequence of str
    source : str
        File (and key) for error messages.
    extras : dict of per-step arrays, optional
    min_samples : int
        Fewest samples accepted.
    """
    def arr(x, name, width=None):
        a = np.asarray(x)
        if a.dtype.kind not in "biuf":
            raise input_error(source, name, f"expected numbers, got dtype {a.dtype}")
        a = a.astype(np.float64)
        if width is None:
            if a.ndim == 2 and a.shape[1] == 1:
                a = a[:, 0]
            if a.ndim != 1:
                raise input_error(source, name, f"expected shape (T,) or (T, 1), got {a.shape}")
        elif a.ndim != 2 or a.shape[1] != width:
            raise input_error(source, name, f"expected shape (T, {width}), got {a.shape}")
        return a

    t = arr(t, "t")
    pos = arr(pos, "pos", 3)
    q = arr(quat_xyzw, "quat_xyzw", 4)
    g = np.zeros(len(t)) if gripper is None else arr(gripper, "gripper")
    n = len(t)
    for name, a in (("pos", pos), ("quat_xyzw", q), ("gripper", g)):
        if len(a) != n:
            raise input_error(source, name, f"length {len(a)} does not match the {n} timestamps")
    joint_names = tuple(str(x) for x in np.asarray(joint_names).ravel()) if joint_names is not None else ()
    if joints is not None:
        joints = np.asarray(joints)
        if joints.dtype.kind not in "biuf":
            raise input_error(source, "joints", f"expected numbers, got dtype {joints.dtype}")
        joints = joints.astype(np.float64)
        if joints.ndim != 2 or len(joints) != n:
            raise input_error(source, "joints", f"expected shape ({n}, J), got {joints.shape}")
        if joint_names and len(joint_names) != joints.shape[1]:
            raise input_error(source, "joint_names", f"{len(joint_names)} names for {joints.shape[1]} joints")
    if n < min_samples:
        raise input_error(source, "t", f"only {n} samples; at least {min_samples} are needed")
    for name, a in (("t", t), ("pos", pos), ("quat_xyzw", q), ("gripper", g)):
        bad = ~np.isfinite(a)
        if bad.any():
            rows = np.flatnonzero(bad.reshape(n, -1).any(axis=1))
            raise input_error(source, name, f"NaN or inf at sample(s) {rows[:5].tolist()}{' ...' if len(rows) > 5 else ''}")
    if joints is not None and not np.all(np.isfinite(joints)):
        raise input_error(source, "joints", "NaN or inf values")
    dt = np.diff(t)
    bad_dt = np.flatnonzero(dt <= 0)
    if len(bad_dt):
        i = int(bad_dt[0])
        a, b = float(t[i]), float(t[i + 1])
        if dt[i] == 0:
            raise input_error(source, "t", f"duplicate timestamp {a!r} at samples {i} and {i + 1}; expected strictly increasing")
        raise input_error(source, "t", f"timestamps go backwards at sample {i + 1} ({a!r} -> {b!r}); expected strictly increasing")
    for k, v in (extras or {}).items():
        if len(v) != n:
            raise input_error(source, k, f"length {len(v)} does not match the {n} timestamps")
    norms = np.linalg.norm(q, axis=1)
    zero = norms < QUAT_ZERO_TOL
    if zero.any():
        raise input_error(source, "quat_xyzw", f"zero quaternion at sample(s) {np.flatnonzero(zero)[:5].tolist()}")
    off = np.abs(norms - 1.0) > QUAT_NORM_TOL
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise input_error(
            source, "quat_xyzw",
            f"quaternion at sample {i} has norm {norms[i]:.4g}; expected unit (within {QUAT_NORM_TOL}); is the order xyzw?",
        )
    q = q / norms[:, None]
    q, flips = fix_quat_signs(q)
    if flips:
        warnings.warn(f"{source}: quat_xyzw: undid {flips} quaternion sign flip(s)", stacklevel=2)
    mk = marks_to_indices(marks, n, source=f"{source}: marks")
    return Demo(
        t=t, pos=pos, quat_xyzw=q, gripper=g, marks=mk, joints=joints,
        joint_names=joint_names, source=source, extras=dict(extras or {}),
    )

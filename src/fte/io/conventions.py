"""How a file stores the end effector and the gripper: the robot's own conventions.

Inside fte every pose is fte's: positions in the *task frame*, orientations of fte's *tool frame*
(z along the tool axis, y along the closing direction), and the gripper as a *closed fraction*
(0 open, 1 closed). A robot stores its data in its own conventions, and a policy trained on the
files sees at deployment what the robot reports. For the Spot (the paper's robot, its recorder
and its Diffusion Policy rollout):

* positions in the ``body`` frame (the URDF root), ``get_a_tform_b(snapshot, "body", "hand")``;
* the orientation of the ``hand`` frame (x out of the gripper), rigid with the tool frame;
* the gripper as ``gripper_open_percentage / 100`` (1 = open), a linear function of the finger
  joint: ``(q - q_closed) / (q_full_open - q_closed)``.

:class:`Conventions` holds those as plain numbers (built from a robot by
:func:`fte.robot.robot_conventions`); :meth:`Conventions.to_file` / :meth:`Conventions.from_file`
convert, :meth:`Conventions.attrs` records them in every file written and
:meth:`Conventions.from_attrs` reads them back, so a file fte wrote is read in the conventions it
records. The identity (:data:`FTE_CONVENTIONS`) is fte's own frames, the layout of files written
without a robot.

For a pose ``task_from_tool`` of fte's tool, the file stores ``frame_from_task @ task_from_tool @
tool_from_ee``; for a gripper value ``g`` (closed fraction) a robot whose gripper value is the
open fraction stores ``(q(g) - q_closed) / (q_full_open - q_closed)`` with ``q(g) = q_open + g
(q_closed - q_open)`` the joint value of :attr:`fte.robot.RobotOptions.gripper_map`. Reading
inverts both (a stored opening wider than the robot's configured ``open`` reads as open, 0).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..rotations import fix_quat_signs_batch

__all__ = ["Conventions", "FTE_CONVENTIONS", "GRIPPER_VALUES", "CHANNEL_ORDERS", "CONVENTIONS_ATTR"]

#: What a stored gripper value means: fte's closed fraction, or the open fraction (the Spot's).
GRIPPER_VALUES = ("closed_fraction", "open_fraction")
#: Channel order of stored images.
CHANNEL_ORDERS = ("rgb", "bgr")
#: The attribute every fte file records its conventions in (a JSON string).
CONVENTIONS_ATTR = "fte_conventions"


def _mat(m, name: str) -> np.ndarray:
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise FteError(f"Conventions.{name}: expected a finite (4, 4) rigid transform, got shape {a.shape}")
    r = a[:3, :3]
    if np.abs(r @ r.T - np.eye(3)).max() > 1e-6 or np.abs(a[3] - (0, 0, 0, 1)).max() > 1e-9:
        raise FteError(f"Conventions.{name}: not a rigid transform")
    return a


@dataclass(frozen=True, eq=False)
class Conventions:
    """The frames and gripper value of a file.

    Attributes
    ----------
    frame : str
        Name of the frame positions are stored in (``task``: fte's task frame; a robot's base link
        name, e.g. ``body``).
    ee_frame : str
        Name of the end-effector frame whose pose is stored (``tool``: fte's tool frame; e.g. ``hand``).
    gripper : {"closed_fraction", "open_fraction"}
    frame_from_task : (4, 4) float64
        The stored frame's pose of the task frame (``inv(task_from_base)`` for ``body``).
    tool_from_ee : (4, 4) float64
        The stored end-effector frame in fte's tool frame (constant: the two are rigid).
    gripper_q : (3,) float64
        Joint values ``(q_open, q_closed, q_full_open)``: fte's 0 and 1 (``gripper_map``) and the
        joint's widest opening (its URDF limit); used for ``open_fraction`` only.
    """

    frame: str = "task"
    ee_frame: str = "tool"
    gripper: str = "closed_fraction"
    frame_from_task: np.ndarray = field(default_factory=lambda: np.eye(4))
    tool_from_ee: np.ndarray = field(default_factory=lambda: np.eye(4))
    gripper_q: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))

    def __post_init__(self) -> None:
        if self.gripper not in GRIPPER_VALUES:
            raise FteError(f"Conventions.gripper: expected one of {list(GRIPPER_VALUES)}, got {self.gripper!r}")
        object.__setattr__(self, "frame_from_task", _mat(self.frame_from_task, "frame_from_task"))
        object.__setattr__(self, "tool_from_ee", _mat(self.tool_from_ee, "tool_from_ee"))
        gq = np.asarray(self.gripper_q, dtype=np.float64).reshape(-1)
        if gq.shape != (3,) or not np.all(np.isfinite(gq)):
            raise FteError(f"Conventions.gripper_q: expected 3 finite joint values, got {self.gripper_q!r}")
        if self.gripper == "open_fraction" and (abs(gq[2] - gq[1]) < 1e-9 or abs(gq[1] - gq[0]) < 1e-9):
            raise FteError("Conventions.gripper_q: the open fraction needs q_full_open != q_closed != q_open")
        object.__setattr__(self, "gripper_q", gq)

    @property
    def is_identity(self) -> bool:
        """True for fte's own frames and gripper value (nothing to convert)."""
        return (self.gripper == "closed_fraction" and np.array_equal(self.frame_from_task, np.eye(4))
                and np.array_equal(self.tool_from_ee, np.eye(4)))

    # -- poses ---------------------------------------------------------------------------------

    def ee_from_tool_matrices(self, task_from_tool: np.ndarray) -> np.ndarray:
        """``frame_from_ee`` (..., 4, 4) for fte tool poses ``task_from_tool`` (..., 4, 4)."""
        return self.frame_from_task @ np.asarray(task_from_tool, dtype=np.float64) @ self.tool_from_ee

    def poses_to_file(self, pos: np.ndarray, quat_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """fte tool poses (task frame) to stored end-effector poses.

        Parameters
        ----------
        pos : (..., 3) m, task frame
        quat_xyzw : (..., 4) fte tool orientation, scalar-last

        Returns
        -------
        pos : (..., 3) m, stored frame ; quat_xyzw : (..., 4) the stored end-effector frame's
        orientation (sign-continuous along the second-to-last axis when there is one).
        """
        return self._apply(pos, quat_xyzw, self.frame_from_task, self.tool_from_ee)

    def poses_from_file(self, pos: np.ndarray, quat_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stored end-effector poses back to fte tool poses in the task frame (inverse of
        :meth:`poses_to_file`)."""
        return self._apply(pos, quat_xyzw, _inv(self.frame_from_task), _inv(self.tool_from_ee))

    def objects_to_file(self, xyzw: np.ndarray) -> np.ndarray:
        """Object poses ``(..., 7)`` ``[x, y, z, qx, qy, qz, qw]`` from the task frame to the stored frame."""
        return self._objects(xyzw, self.frame_from_task)

    def objects_from_file(self, xyzw: np.ndarray) -> np.ndarray:
        """Stored object poses ``(..., 7)`` back to the task frame."""
        return self._objects(xyzw, _inv(self.frame_from_task))

    @staticmethod
    def _apply(pos, quat_xyzw, left: np.ndarray, right: np.ndarray):
        p = np.asarray(pos, dtype=np.float64)
        q = np.asarray(quat_xyzw, dtype=np.float64)
        if p.shape[-1:] != (3,) or q.shape[-1:] != (4,) or p.shape[:-1] != q.shape[:-1]:
            raise FteError(f"Conventions: expected pos (..., 3) and quat_xyzw (..., 4), got {p.shape} and {q.shape}")
        if np.array_equal(left, np.eye(4)) and np.array_equal(right, np.eye(4)):
            return p.copy(), q.copy()
        lead = p.shape[:-1]
        r = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(lead + (3, 3))
        r_out = left[:3, :3] @ r @ right[:3, :3]
        p_out = p @ left[:3, :3].T + left[:3, 3] + np.einsum("...ij,j->...i", left[:3, :3] @ r, right[:3, 3])
        q_out = Rotation.from_matrix(r_out.reshape(-1, 3, 3)).as_quat().reshape(lead + (4,))
        if q_out.ndim >= 2:
            q_out = fix_quat_signs_batch(q_out.reshape(-1, q_out.shape[-2], 4)).reshape(q_out.shape)
        return p_out, q_out

    @staticmethod
    def _objects(xyzw, m: np.ndarray) -> np.ndarray:
        x = np.asarray(xyzw, dtype=np.float64)
        if x.shape[-1:] != (7,):
            raise FteError(f"Conventions: expected object poses (..., 7), got {x.shape}")
        if np.array_equal(m, np.eye(4)):
            return x.copy()
        p, q = Conventions._apply(x[..., :3], x[..., 3:], m, np.eye(4))
        return np.concatenate([p, q], axis=-1)

    # -- gripper -------------------------------------------------------------------------------

    def gripper_to_file(self, g: np.ndarray) -> np.ndarray:
        """fte gripper values (closed fraction) to stored values, same shape."""
        g = np.asarray(g, dtype=np.float64)
        if self.gripper == "closed_fraction":
            return g.copy()
        q_open, q_closed, q_full = self.gripper_q
        q = q_open + np.clip(g, 0.0, 1.0) * (q_closed - q_open)
        return (q - q_closed) / (q_full - q_closed) + 0.0  # + 0.0: no -0.0 in the files

    def gripper_from_file(self, v: np.ndarray) -> np.ndarray:
        """Stored gripper values back to fte's closed fraction in [0, 1], same shape."""
        v = np.asarray(v, dtype=np.float64)
        if self.gripper == "closed_fraction":
            return v.copy()
        q_open, q_closed, q_full = self.gripper_q
        q = q_closed + v * (q_full - q_closed)
        return np.clip((q - q_open) / (q_closed - q_open), 0.0, 1.0)

    def gripper_from_joint(self, q: np.ndarray) -> np.ndarray:
        """The stored gripper value of a gripper joint value ``q`` (as the robot reports it)."""
        q = np.asarray(q, dtype=np.float64)
        q_open, q_closed, q_full = self.gripper_q
        if self.gripper == "open_fraction":
            return (q - q_closed) / (q_full - q_closed) + 0.0
        return np.clip((q - q_open) / (q_closed - q_open), 0.0, 1.0)

    # -- records -------------------------------------------------------------------------------

    def record(self) -> dict:
        """The conventions as a JSON-able mapping (what :meth:`attrs` stores)."""
        return {
            "frame": self.frame, "ee_frame": self.ee_frame, "gripper": self.gripper,
            "frame_from_task": np.round(self.frame_from_task, 12).tolist(),
            "tool_from_ee": np.round(self.tool_from_ee, 12).tolist(),
            "gripper_q": self.gripper_q.tolist(),
            "text": self.describe(),
        }

    def describe(self) -> str:
        """One line for people: what the stored numbers are."""
        g = ("gripper = open fraction (1 = open)" if self.gripper == "open_fraction"
             else "gripper = closed fraction (0 = open, 1 = closed)")
        return f"positions in the {self.frame!r} frame, orientation of the {self.ee_frame!r} frame, {g}"

    def attrs(self) -> dict[str, str]:
        """File attributes: ``fte_conventions`` (JSON), ``fte_frame``, ``fte_ee_frame``, ``fte_gripper``."""
        return {CONVENTIONS_ATTR: json.dumps(self.record()), "fte_frame": self.frame, "fte_ee_frame": self.ee_frame,
                "fte_gripper": self.gripper}

    @classmethod
    def from_record(cls, rec: Mapping) -> "Conventions":
        """Inverse of :meth:`record`."""
        try:
            return cls(frame=str(rec["frame"]), ee_frame=str(rec["ee_frame"]), gripper=str(rec["gripper"]),
                       frame_from_task=np.asarray(rec["frame_from_task"], dtype=np.float64),
                       tool_from_ee=np.asarray(rec["tool_from_ee"], dtype=np.float64),
                       gripper_q=np.asarray(rec["gripper_q"], dtype=np.float64))
        except (KeyError, TypeError, ValueError) as e:
            raise FteError(f"{CONVENTIONS_ATTR}: not a conventions record ({e})") from None

    @classmethod
    def from_attrs(cls, attrs: Mapping) -> "Conventions | None":
        """The conventions a file records (None when it records none: not written by fte)."""
        v = attrs.get(CONVENTIONS_ATTR)
        if v is None:
            return None
        if isinstance(v, bytes):
            v = v.decode()
        try:
            rec = json.loads(v) if isinstance(v, str) else dict(v)
        except (TypeError, ValueError) as e:
            raise FteError(f"{CONVENTIONS_ATTR}: not JSON ({e})") from None
        return cls.from_record(rec)


def _inv(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


#: fte's own frames and gripper value: what files written without a robot store.
FTE_CONVENTIONS = Conventions()
